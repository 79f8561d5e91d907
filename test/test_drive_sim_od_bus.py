"""The drive simulator on a bus with its object dictionary: the ``canopen`` library's own SDO
client (what the bridge uses) against the simulator, boot from factory defaults to one
8-byte TPDO per SYNC, node parameters of the dictionary, and drive_sim's command line
(``--write-eds``, a CAN interface that cannot be opened)."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import canopen
import pytest

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.drive_simulator import DriveSimulatorConfig

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def network_and_simulator(drive_simulator):
    simulator, channel = drive_simulator(DriveSimulatorConfig(home_switch_angles=(2.1, 2.2, 2.3)))
    network = canopen.Network()
    network.connect(interface='virtual', channel=channel)
    try:
        yield network, simulator
    finally:
        network.disconnect()


def test_canopen_sdo_client_against_the_simulator(network_and_simulator):
    network, simulator = network_and_simulator
    node = network.add_node(2, dd.load_object_dictionary('', 2))
    # Segmented upload and download, expedited ones, through the library.
    assert node.sdo.upload(0x1008, 0) == b'canfield simulated CiA 402 servo drive'
    node.sdo.download(0x2003, 0, b'a rather long label for motor 2')
    assert simulator.drive(2).object_value(0x2003) == 'a rather long label for motor 2'
    assert node.sdo[0x2003].raw == 'a rather long label for motor 2'
    node.sdo[0x6060].raw = 8
    assert node.sdo[0x6061].raw == 8
    assert node.sdo[0x1018][2].raw == dd.SIMULATED_DRIVE_IDENTITY.product_code
    assert node.sdo[0x2002].raw == 2_200_000          # home switch of motor 2, µrad
    with pytest.raises(canopen.SdoAbortedError) as error:
        node.sdo[0x6060].raw = 3
    assert error.value.code == cp.SDO_ABORT_VALUE_RANGE
    with pytest.raises(canopen.SdoAbortedError) as error:
        node.sdo.upload(0x2100, 0)
    assert error.value.code == cp.SDO_ABORT_OBJECT_DOES_NOT_EXIST
    # Injected faults, through the thread-safe handle.
    simulator.drive(2).override_identity(product_code=0xBAD)
    assert node.sdo[0x1018][2].raw == 0xBAD
    simulator.drive(2).inject_sdo_abort(0x1017)
    with pytest.raises(canopen.SdoAbortedError) as error:
        node.sdo[0x1017].raw = 100
    assert error.value.code == 0x0800_0020
    simulator.drive(2).inject_sdo_silence()
    node.sdo.RESPONSE_TIMEOUT = 0.2
    node.sdo.MAX_RETRIES = 1
    with pytest.raises(canopen.SdoCommunicationError):
        node.sdo.upload(0x1000, 0)
    simulator.drive(2).clear_sdo_faults()
    assert node.sdo[0x1017].raw == 0


def test_boot_from_factory_defaults_over_the_bus(network_and_simulator):
    """The boot plan written with the canopen client: the drives then answer every SYNC
    with one 8-byte TPDO1 (statusword, position, torque) and nothing else."""
    network, simulator = network_and_simulator
    settings = dd.BootSettings(master_node_id=127, master_heartbeat_timeout_ms=0,
                               heartbeat_period_ms=100, sync_period=0.01,
                               following_error_window=100_000, following_error_timeout_ms=100,
                               position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))
    received: list[tuple[int, bytes]] = []
    network.subscribe(0x181, lambda cob_id, data, ts: received.append((cob_id, bytes(data))))
    network.subscribe(0x281, lambda cob_id, data, ts: received.append((cob_id, bytes(data))))
    node = network.add_node(1, dd.load_object_dictionary('', 1))
    plan = dd.boot_plan(node.object_dictionary, 1, settings)
    for write in plan.writes:
        node.sdo.download(write.address.index, write.address.subindex, write.data())
    for read in plan.verify:
        value = read.value(node.sdo.upload(read.address.index, read.address.subindex))
        assert read.expected is None or value == read.expected, read
    network.send_message(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START, 1))
    for _ in range(5):
        network.send_message(cp.SYNC_COB_ID, b'')
        time.sleep(0.02)
    deadline = time.monotonic() + 2.0
    while len(received) < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert {c for c, _ in received} == {0x181}
    (tpdo1,) = plan.tpdos
    statusword, position, torque = tpdo1.decode(received[-1][1])
    assert position == simulator.config.units[0].counts_from_angle(2.0)
    assert cp.state_from_statusword(statusword) is cp.Cia402State.SWITCH_ON_DISABLED
    assert torque == 0


def run_drive_sim(arguments: list[str], tmp_path: Path,
                  timeout: float = 60.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_LOG_DIR=str(tmp_path), PYTHONUNBUFFERED='1')
    return subprocess.run([sys.executable, '-m', 'canfield_ros.nodes.drive_sim', *arguments],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


def test_write_eds_command_line(tmp_path):
    path = tmp_path / 'drive.eds'
    result = run_drive_sim(['--write-eds', str(path)], tmp_path)
    assert result.returncode == 0, result.stderr
    assert dd.dictionary_signature(canopen.import_od(str(path), 5)) == \
        dd.dictionary_signature(dd.simulated_drive_object_dictionary(5))
    result = run_drive_sim(['--write-eds', str(tmp_path / 'missing' / 'x.eds')], tmp_path)
    assert result.returncode != 0
    assert 'cannot write the EDS' in result.stderr and 'Traceback' not in result.stderr
    result = run_drive_sim(['--bogus'], tmp_path)
    assert result.returncode == 2 and 'unrecognized arguments' in result.stderr


@pytest.mark.netns
@pytest.mark.parametrize('overrides, expected', [
    (['-p', 'can_interface:=socketcan', '-p', 'can_channel:=nocan7'],
     "cannot open CAN interface 'socketcan' channel 'nocan7'"),
    (['-p', "device_files:=['', '/nonexistent/drive2.eds', '']"],
     "/nonexistent/drive2.eds' does not exist"),
])
def test_drive_sim_that_cannot_start_exits_with_one_clear_error(tmp_path, overrides, expected):
    """Issue 11 item 8: no traceback, a non-zero exit status, the reason."""
    result = run_drive_sim(['--ros-args', '-p', 'publish_ground_truth:=false', *overrides],
                           tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode == 1, output
    assert expected in output, output
    assert 'Traceback' not in output, output
