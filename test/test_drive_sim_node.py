"""DriveSimulator on real python-can buses, and the drive_sim ROS node.

- In one process over the ``virtual`` interface (no network, always runs).
- The ROS node through rclpy (``ros`` marker: private network namespace only).
- Across processes over ``udp_multicast``, with the simulator as its own executable
  (``netns`` marker: private network namespace only).

The drives start from their factory defaults (silent); the test master configures them
over SDO with the writes of the bridge's boot plan (:meth:`TestMaster.configure`), with the
layout TPDO1 = statusword + position, TPDO2 = velocity + torque unless a test says otherwise.
"""
from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

import harness
from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.can_bus import FrameDispatcher, multicast_group_for, open_bus
from canfield_ros.fieldbus.canopen_protocol import Cia402State as S
from canfield_ros.ros.config import load_parameters
from canfield_ros.fieldbus.drive_simulator import DriveSimulator, DriveSimulatorConfig

REPO = Path(__file__).resolve().parent.parent
MASTER = 127
UNITS = cp.MotorUnits(1048576, 100.0)
LEGACY_LAYOUT = dd.PdoLayout.from_strings([['0x6040', '0x607A']],
                                          [['0x6041', '0x6064'], ['0x606C', '0x6077']])


def boot_settings(units: cp.MotorUnits = UNITS, **overrides) -> dd.BootSettings:
    values = dict(master_node_id=MASTER, master_heartbeat_timeout_ms=300,
                  heartbeat_period_ms=100, sync_period=0.01,
                  following_error_window=round(0.1 / units.radians_per_count),
                  following_error_timeout_ms=100,
                  position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))
    values.update(overrides)
    return dd.BootSettings(**values)


def unique_channel() -> str:
    return harness.unique_channel('drive-sim-test')


class TestMaster:
    """Bus master for tests: collects frames by COB-ID through a FrameDispatcher."""

    __test__ = False

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.frames: list[can.Message] = []
        self.dispatcher = FrameDispatcher(bus)
        self.dispatcher.add_fallback(self.frames.append)
        self.dispatcher.start()

    def send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def wait_for(self, predicate, timeout: float = 2.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.005)
        return predicate()

    def of(self, cob_id: int) -> list[bytes]:
        return [bytes(m.data) for m in list(self.frames) if m.arbitration_id == cob_id]

    def sdo(self, node: int, request: bytes, timeout: float = 2.0) -> cp.SdoFrame:
        """One expedited SDO request to ``node``; its decoded response."""
        before = len(self.of(cp.sdo_tx_cob_id(node)))
        self.send(cp.sdo_rx_cob_id(node), request)
        assert self.wait_for(lambda: len(self.of(cp.sdo_tx_cob_id(node))) > before, timeout), \
            f'no SDO response from node {node}'
        return cp.decode_sdo_response(self.of(cp.sdo_tx_cob_id(node))[before])

    def configure(self, nodes=(1, 2, 3), layout: dd.PdoLayout = LEGACY_LAYOUT,
                  settings: dd.BootSettings | None = None) -> None:
        """Write the bridge's boot plan into each drive over SDO (expedited)."""
        settings = settings or boot_settings()
        for node in nodes:
            od = dd.load_object_dictionary('', node)
            for write in dd.boot_plan(od, node, settings, layout).writes:
                reply = self.sdo(node, cp.encode_sdo_download_request(
                    write.address.index, write.address.subindex, write.data()))
                assert reply.kind is cp.SdoKind.DOWNLOAD_RESPONSE, (node, write, reply)

    def sync_cycle(self, node_targets: dict[int, tuple[int, int | None]]) -> dict[int, tuple]:
        """SYNC, wait for TPDO1 of every node, then send RPDO1 (controlword, target)."""
        before = {node: len(self.of(cp.tpdo1_cob_id(node))) for node in node_targets}
        self.send(cp.heartbeat_cob_id(MASTER), b'\x05')
        self.send(cp.SYNC_COB_ID, b'')
        assert self.wait_for(lambda: all(len(self.of(cp.tpdo1_cob_id(n))) > before[n]
                                         for n in node_targets))
        feedback = {}
        for node, (controlword, target) in node_targets.items():
            statusword, position = cp.decode_tpdo1(self.of(cp.tpdo1_cob_id(node))[-1])
            feedback[node] = (cp.state_from_statusword(statusword), position)
            self.send(cp.rpdo1_cob_id(node), cp.encode_rpdo1(
                controlword, position if target is None else target))
        return feedback

    def enable(self, nodes=(1, 2, 3)) -> dict[int, tuple]:
        self.configure(nodes)
        self.send(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START))
        controlwords = dict.fromkeys(nodes, 0)
        feedback = {}
        for _ in range(8):
            feedback = self.sync_cycle({n: (controlwords[n], None) for n in nodes})
            for n in nodes:
                controlwords[n] = cp.controlword_toward(feedback[n][0],
                                                        previous_controlword=controlwords[n])
            time.sleep(0.005)
        assert all(feedback[n][0] is S.OPERATION_ENABLED for n in nodes), feedback
        return feedback

    def close(self) -> None:
        self.dispatcher.stop()
        self.bus.shutdown()


@pytest.fixture
def virtual_pair(drive_simulator):
    simulator, channel = drive_simulator(start=False)
    master = TestMaster(open_bus('virtual', channel))
    simulator.start()  # once the master hears the boot-up frames
    try:
        yield master, simulator
    finally:
        master.close()


def test_bootup_heartbeats_and_tpdos_on_virtual_bus(virtual_pair):
    master, simulator = virtual_pair
    assert master.wait_for(lambda: all(b'\x00' in master.of(0x700 + n) for n in (1, 2, 3)))
    time.sleep(0.3)
    assert master.of(0x701) == [b'\x00']  # factory default: no heartbeat producer
    master.configure()
    assert master.wait_for(lambda: b'\x7f' in master.of(0x701), timeout=0.5)  # pre-op, 100 ms
    master.send(cp.SYNC_COB_ID, b'')
    time.sleep(0.05)
    assert not master.of(0x181)  # no PDOs before NMT start
    master.configure()
    master.send(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START))
    feedback = master.sync_cycle({1: (0, None), 2: (0, None), 3: (0, None)})
    expected = cp.MotorUnits(1048576, 100.0).counts_from_angle(2.0)
    assert feedback == {n: (S.SWITCH_ON_DISABLED, expected) for n in (1, 2, 3)}
    assert master.wait_for(lambda: len(master.of(0x283)) >= 1)
    assert cp.decode_tpdo2(master.of(0x283)[-1]) == (0, 0)


def test_enable_and_follow_targets_on_virtual_bus(virtual_pair):
    master, simulator = virtual_pair
    units = simulator.config.units[1]
    master.enable()
    goal = units.counts_from_angle(2.03)
    for _ in range(40):
        feedback = master.sync_cycle({1: (0x0F, None), 2: (0x0F, goal), 3: (0x0F, None)})
        time.sleep(0.005)
    assert abs(feedback[2][1] - goal) <= 2
    assert simulator.drive(2).true_angle == pytest.approx(2.03, abs=1e-3)
    assert simulator.drive(1).true_angle == pytest.approx(2.0, abs=1e-3)


def test_fault_injection_through_handles(virtual_pair):
    master, simulator = virtual_pair
    master.enable()
    simulator.drive(3).inject_blockage(reported=True)
    assert master.wait_for(lambda: master.of(cp.emcy_cob_id(3)))
    assert cp.decode_emcy(master.of(0x83)[0]).error_code == cp.EMCY_MOTOR_BLOCKED
    assert simulator.drive(3).state is S.FAULT and simulator.drive(3).blocked
    # Heartbeat loss: drive 1 goes silent, the others keep answering.
    simulator.drive(1).inject_heartbeat_loss(True)
    count = len(master.of(0x181))
    master.send(cp.SYNC_COB_ID, b'')
    assert master.wait_for(lambda: len(master.of(0x182)) > count)
    time.sleep(0.05)
    assert len(master.of(0x181)) == count
    # Power cycle drive 2: silence, then boot-up, pre-operational.
    boots = master.of(0x702).count(b'\x00')
    simulator.drive(2).power_cycle(0.05)
    assert not simulator.drive(2).powered
    assert master.wait_for(lambda: master.of(0x702).count(b'\x00') > boots)
    assert simulator.drive(2).nmt_state is cp.NmtState.PRE_OPERATIONAL
    simulator.drive(2).inject_emcy(0x4310)
    assert master.wait_for(lambda: any(cp.decode_emcy(d).error_code == 0x4310
                                       for d in master.of(0x82)))
    with pytest.raises(ValueError, match='motor'):
        simulator.drive(4)


def test_master_heartbeat_loss_faults_drives_in_time(virtual_pair):
    master, simulator = virtual_pair
    master.enable()
    lost = time.monotonic()
    assert master.wait_for(lambda: len(master.of(0x81)) >= 1, timeout=2.0)
    elapsed = time.monotonic() - lost
    assert 0.25 < elapsed < 1.0  # consumer time 300 ms; loose upper bound for a busy CI
    assert cp.decode_emcy(master.of(0x81)[0]).error_code == cp.EMCY_HEARTBEAT_ERROR
    # Fault reaction (brake to rest), then FAULT.
    assert master.wait_for(lambda: simulator.drive(1).state is S.FAULT, timeout=0.5)
    assert simulator.drive(1).true_velocity == 0.0


def test_sdo_on_virtual_bus(virtual_pair):
    master, simulator = virtual_pair
    reply = master.sdo(2, cp.encode_sdo_upload_request(0x6065, 0))
    assert reply.kind is cp.SdoKind.UPLOAD_RESPONSE
    assert int.from_bytes(reply.data, 'little') == 20000  # the factory default
    master.configure()
    reply = master.sdo(2, cp.encode_sdo_upload_request(0x6065, 0))
    window = round(0.1 / simulator.config.units[1].radians_per_count)
    assert int.from_bytes(reply.data, 'little') == window
    assert simulator.drive(2).object_value(0x6065) == window


def test_remapped_drive_streams_its_new_layout_on_virtual_bus(virtual_pair):
    """The routing follows COB-IDs and mappings changed over SDO: the default layout (one
    8-byte TPDO1), then RPDO1 moved to another COB-ID."""
    master, simulator = virtual_pair
    master.configure(layout=dd.DEFAULT_PDO_LAYOUT)
    master.send(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START))
    master.send(cp.SYNC_COB_ID, b'')
    assert master.wait_for(lambda: all(master.of(0x180 + n) for n in (1, 2, 3)))
    time.sleep(0.05)
    assert not any(master.of(0x280 + n) for n in (1, 2, 3))  # TPDO2 off
    assert {len(d) for n in (1, 2, 3) for d in master.of(0x180 + n)} == {8}
    # RPDO1 of drive 2 on COB-ID 0x333 (in PRE-OPERATIONAL: SDO still served).
    master.send(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.PRE_OPERATIONAL, 2))
    for value in (0x8000_0202, 0x8000_0333, 0x0000_0333):
        assert master.sdo(2, cp.encode_sdo_download_request(
            0x1400, 1, value.to_bytes(4, 'little'))).kind is cp.SdoKind.DOWNLOAD_RESPONSE
    master.send(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START, 2))
    controlword = 0
    for _ in range(8):
        master.send(cp.heartbeat_cob_id(MASTER), b'\x05')
        before = len(master.of(0x182))
        master.send(cp.SYNC_COB_ID, b'')
        assert master.wait_for(lambda: len(master.of(0x182)) > before)
        statusword, position, _torque = struct.unpack('<Hih', master.of(0x182)[-1])
        controlword = cp.controlword_toward(cp.state_from_statusword(statusword),
                                            previous_controlword=controlword)
        master.send(0x333, cp.encode_rpdo1(controlword, position))
        time.sleep(0.005)
    assert simulator.drive(2).state is S.OPERATION_ENABLED
    assert simulator.drive(1).state is S.SWITCH_ON_DISABLED


def test_simulator_config_validation():
    with pytest.raises(ValueError, match='duplicates'):
        DriveSimulatorConfig(node_ids=(1, 1, 2))
    with pytest.raises(ValueError, match='device_files'):
        DriveSimulatorConfig(device_files=('', ''))
    with pytest.raises(ValueError, match='incremental_encoder'):
        DriveSimulatorConfig(incremental_encoder=(0, 1, 0))
    with pytest.raises(ValueError, match='home_switch_angles'):
        DriveSimulatorConfig(home_switch_angles=(math.inf, 0.0, 0.0))
    with pytest.raises(dd.DeviceFileError, match='missing.eds'):
        DriveSimulatorConfig(device_files=('', '/nonexistent/missing.eds', '')).make_drives(0.0)
    with pytest.raises(ValueError, match='initial_angles'):
        DriveSimulatorConfig(initial_angles=(2.0, 2.0))
    with pytest.raises(ValueError, match='can_interface'):
        DriveSimulator(interface='pcan').start()


# ------------------------------------------------------------------------------ can_bus
def test_open_bus_validation():
    with pytest.raises(ValueError, match='can_interface'):
        open_bus('pcan', 'x')
    with pytest.raises(ValueError, match='can_channel'):
        open_bus('virtual', '')
    with pytest.raises(ValueError, match='can_bitrate'):
        open_bus('virtual', 'x', 0)
    with pytest.raises(ValueError, match='multicast'):
        multicast_group_for('10.0.0.1')
    assert multicast_group_for('239.1.2.3') == '239.1.2.3'
    group = multicast_group_for('canfield')
    assert group.startswith('239.255.') and group == multicast_group_for('canfield')
    assert group != multicast_group_for('canfield2')


def test_dispatcher_routes_counts_and_survives_bad_handlers():
    channel = unique_channel()
    sender, receiver = open_bus('virtual', channel), open_bus('virtual', channel)
    got, fallback = [], []

    def broken(msg):
        raise RuntimeError('handler bug')

    dispatcher = FrameDispatcher(receiver)
    dispatcher.add_handler(0x181, broken)
    dispatcher.add_handler(0x181, got.append)
    dispatcher.add_fallback(fallback.append)
    try:
        with dispatcher:
            for message in (
                    can.Message(arbitration_id=0x181, data=b'\x01', is_extended_id=False),
                    can.Message(arbitration_id=0x7FF, data=b'', is_extended_id=False),
                    can.Message(arbitration_id=0x181, data=b'', is_extended_id=True),
                    can.Message(arbitration_id=0x701, is_remote_frame=True,
                                is_extended_id=False)):
                sender.send(message)
            deadline = time.monotonic() + 2.0
            while sum(dispatcher.counts().values()) < 6 and time.monotonic() < deadline:
                time.sleep(0.005)
        counts = dispatcher.counts()
        assert [m.data for m in got] == [b'\x01']
        assert [m.arbitration_id for m in fallback] == [0x7FF]
        assert counts == {'tpdo1': 1, 'unknown': 1, 'unhandled': 1, 'handler_error': 1,
                          'extended': 1, 'remote': 1}
        assert not dispatcher.running
        dispatcher.remove_handler(0x181, broken)
        with pytest.raises(ValueError, match='0x181'):
            dispatcher.remove_handler(0x181, broken)
    finally:
        sender.shutdown()
        receiver.shutdown()


@pytest.mark.netns
def test_udp_multicast_bus_drops_only_its_own_frames():
    channel = unique_channel()
    first, second = open_bus('udp_multicast', channel), open_bus('udp_multicast', channel)
    try:
        first.send(can.Message(arbitration_id=0x080, data=b'', is_extended_id=False))
        second.send(can.Message(arbitration_id=0x181, data=b'\x02', is_extended_id=False))
        message = first.recv(1.0)
        assert message is not None and message.arbitration_id == 0x181
        assert first.recv(0.1) is None
        message = second.recv(1.0)
        assert message is not None and message.arbitration_id == 0x080
        assert second.recv(0.1) is None
    finally:
        first.shutdown()
        second.shutdown()


# ------------------------------------------------------------------------------ ROS node
def yaml_defaults() -> dict:
    parameters = load_parameters(REPO / 'config' / 'drives.yaml', '/canfield/drive_sim')
    parameters.update(load_parameters(REPO / 'config' / 'can_bus.yaml', '/canfield/drive_sim'))
    parameters.update(load_parameters(REPO / 'config' / 'drive_sim.yaml', '/canfield/drive_sim'))
    return parameters


def test_node_defaults_equal_config_files(ros_context):
    from canfield_ros.nodes.drive_sim import DriveSimulatorNode

    node = DriveSimulatorNode(context=ros_context)
    try:
        assert node.get_fully_qualified_name() == '/canfield/drive_sim'
        checked = 0
        for name, value in yaml_defaults().items():
            if not node.has_parameter(name):
                continue  # shared drives.yaml entries for the bridge only
            actual = node.get_parameter(name).value
            if isinstance(value, list):
                actual = list(actual)
                assert len(actual) == len(value), name
                for a, v in zip(actual, value):
                    both_nan = isinstance(v, float) and math.isnan(v) and math.isnan(a)
                    assert a == v or both_nan, name
            else:
                assert actual == value, name
            checked += 1
        assert checked >= 30
        descriptor = node.describe_parameter('can_interface')
        assert descriptor.read_only and descriptor.description
        assert not node.describe_parameter('fault.blockage').read_only
    finally:
        node.destroy_node()


def test_node_fault_parameters_and_services(ros_context, ros_executor, spin_until):
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from canfield_ros.nodes.drive_sim import DriveSimulatorNode

    channel = unique_channel()
    master = TestMaster(open_bus('virtual', channel))
    node = DriveSimulatorNode(context=ros_context, parameter_overrides=[
        Parameter('can_channel', value=channel),
        Parameter('initial_angles', value=[1.5, 2.0, 2.5])])
    probe = rclpy.create_node('probe', context=ros_context)
    ros_executor.add_node(node)
    ros_executor.add_node(probe)
    try:
        truth: list[JointState] = []
        probe.create_subscription(JointState, '/canfield/drive_sim/ground_truth', truth.append,
                                  qos_profile_sensor_data)
        assert spin_until(ros_executor, lambda: truth, timeout=5.0)
        assert list(truth[-1].name) == ['theta1', 'theta2', 'theta3']
        assert list(truth[-1].position) == pytest.approx([1.5, 2.0, 2.5])

        sim = node.simulator
        master.enable()
        result = node.set_parameters([Parameter('fault.blockage', value=[0, 2, 1])])
        assert result[0].successful
        assert sim.drive(2).blocked and sim.drive(3).blocked and not sim.drive(1).blocked
        assert master.wait_for(lambda: master.of(0x83))  # reported one: EMCY 0x7121
        assert not master.of(0x82)                        # silent one: nothing
        assert sim.drive(2).state is S.OPERATION_ENABLED
        assert node.set_parameters([Parameter('fault.blockage', value=[0, 0, 0])])[0].successful
        assert not sim.drive(2).blocked

        bad = node.set_parameters([Parameter('fault.blockage', value=[0, 3, 0])])[0]
        assert not bad.successful and '0 (none)' in bad.reason
        assert not node.set_parameters([Parameter('fault.encoder_noise', value=[1.0])])[0] \
            .successful
        assert not node.set_parameters([Parameter('can_channel', value='x')])[0].successful

        assert node.set_parameters([Parameter('fault.heartbeat_loss',
                                              value=[True, False, False])])[0].successful
        assert sim.drive(1).object_value(0x1017) == 100
        count = len(master.of(0x701))
        time.sleep(0.25)
        assert len(master.of(0x701)) == count

        assert node.set_parameters([Parameter('fault.power_off',
                                              value=[False, True, False])])[0].successful
        assert not sim.drive(2).powered
        assert node.set_parameters([Parameter('fault.power_off',
                                              value=[False, False, False])])[0].successful
        assert sim.drive(2).powered and sim.drive(2).nmt_state is cp.NmtState.PRE_OPERATIONAL

        node.set_parameters([Parameter('fault.power_off_time', value=0.05)])
        client = probe.create_client(Trigger, '/canfield/drive_sim/power_cycle_motor3')
        assert client.wait_for_service(timeout_sec=5.0)
        boots = master.of(0x703).count(b'\x00')
        future = client.call_async(Trigger.Request())
        assert spin_until(ros_executor, future.done, timeout=5.0)
        assert future.result().success
        assert master.wait_for(lambda: master.of(0x703).count(b'\x00') > boots)
        assert sim.drive(3).powered

        assert node.set_parameters([Parameter('fault.emcy_code',
                                              value=[-1, 0x5000, -1])])[0].successful
        assert master.wait_for(lambda: any(cp.decode_emcy(d).error_code == 0x5000
                                           for d in master.of(0x82)))
    finally:
        master.close()


def test_node_sdo_and_identity_fault_parameters(ros_context, ros_executor, spin_until):
    from rclpy.parameter import Parameter

    from canfield_ros.nodes.drive_sim import DriveSimulatorNode

    channel = unique_channel()
    master = TestMaster(open_bus('virtual', channel))
    node = DriveSimulatorNode(context=ros_context, parameter_overrides=[
        Parameter('can_channel', value=channel), Parameter('publish_ground_truth', value=False),
        Parameter('incremental_encoder', value=[False, True, False]),
        Parameter('home_switch_angles', value=[1.0, math.nan, 3.0])])
    ros_executor.add_node(node)
    try:
        sim = node.simulator
        assert sim.drive(2).object_value(0x6064) == 0            # incremental: 0 at power-up
        assert sim.drive(1).object_value(0x6064) == UNITS.counts_from_angle(2.0)
        assert [sim.drive(m).object_value(0x2002) for m in (1, 2, 3)] == \
            [1_000_000, 0, 3_000_000]                             # µrad; NaN: the file's

        def set_(name, value):
            return node.set_parameters([Parameter(name, value=value)])[0]

        assert set_('fault.sdo_abort_object', ['', '0x6060', '0x1018:2']).successful
        reply = master.sdo(2, cp.encode_sdo_upload_request(0x6060, 0))
        assert reply.kind is cp.SdoKind.ABORT and reply.abort_code == 0x0800_0020
        assert master.sdo(3, cp.encode_sdo_upload_request(0x1018, 2)).kind is cp.SdoKind.ABORT
        assert master.sdo(3, cp.encode_sdo_upload_request(0x1018, 1)).kind is \
            cp.SdoKind.UPLOAD_RESPONSE
        assert set_('fault.sdo_abort_code', [1, 0x0606_0000, 1]).successful
        assert master.sdo(2, cp.encode_sdo_upload_request(0x6060, 0)).abort_code == 0x0606_0000
        assert set_('fault.sdo_abort_object', ['', '', '']).successful
        assert master.sdo(2, cp.encode_sdo_upload_request(0x6060, 0)).data == b'\x01'

        assert set_('fault.sdo_silent_object', ['*', '0x1017', '']).successful
        before = len(master.of(0x581)), len(master.of(0x582))
        master.send(0x601, cp.encode_sdo_upload_request(0x1000, 0))
        master.send(0x602, cp.encode_sdo_upload_request(0x1017, 0))
        time.sleep(0.2)
        assert (len(master.of(0x581)), len(master.of(0x582))) == before
        assert master.sdo(2, cp.encode_sdo_upload_request(0x1000, 0)).kind is \
            cp.SdoKind.UPLOAD_RESPONSE
        assert set_('fault.sdo_silent_object', ['', '', '']).successful
        assert master.sdo(1, cp.encode_sdo_upload_request(0x1000, 0)).kind is \
            cp.SdoKind.UPLOAD_RESPONSE

        assert set_('fault.identity_product_code', [-1, -1, 0x1234]).successful
        assert master.sdo(3, cp.encode_sdo_upload_request(0x1018, 2)).data == \
            (0x1234).to_bytes(4, 'little')
        assert set_('fault.identity_vendor_id', [7, -1, -1]).successful
        assert master.sdo(1, cp.encode_sdo_upload_request(0x1018, 1)).data == \
            (7).to_bytes(4, 'little')
        assert set_('fault.identity_product_code', [-1, -1, -1]).successful
        assert master.sdo(3, cp.encode_sdo_upload_request(0x1018, 2)).data == \
            dd.SIMULATED_DRIVE_IDENTITY.product_code.to_bytes(4, 'little')

        for name, value, reason in (
                ('fault.sdo_abort_object', ['', 'x', ''], 'is not of the form'),
                ('fault.sdo_abort_object', ['*', '', ''], 'is not of the form'),
                ('fault.sdo_silent_object', ['', '0x10000', ''], 'is not of the form'),
                ('fault.sdo_abort_code', [0, 1, 1], 'abort code'),
                ('fault.identity_product_code', [-2, -1, -1], '-1'),
                ('fault.identity_vendor_id', [-1, -1], '3 entries')):
            result = set_(name, value)
            assert not result.successful and reason in result.reason, (name, result.reason)
        assert not set_('device_files', ['a.eds', '', '']).successful   # read-only
    finally:
        node.destroy_node()
        master.close()


# ------------------------------------------------------------------------------ processes
@pytest.mark.netns
def test_drive_sim_executable_over_udp_multicast(tmp_path):
    """The simulator as its own process (``python -m canfield_ros.nodes.drive_sim``, with the
    package's parameter files) answers a master in this process over udp_multicast."""
    channel = unique_channel()
    env = dict(os.environ, ROS_LOG_DIR=str(tmp_path), PYTHONUNBUFFERED='1')
    # A node's own section beats '-p' (which is '/**'), so override with a later file.
    overrides = tmp_path / 'overrides.yaml'
    overrides.write_text('/canfield/drive_sim:\n  ros__parameters:\n'
                         '    can_interface: udp_multicast\n'
                         f'    can_channel: {channel}\n'
                         '    publish_ground_truth: false\n')
    process = subprocess.Popen(
        [sys.executable, '-m', 'canfield_ros.nodes.drive_sim', '--ros-args',
         '--params-file', str(REPO / 'config' / 'drives.yaml'),
         '--params-file', str(REPO / 'config' / 'drive_sim.yaml'),
         '--params-file', str(overrides)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    master = TestMaster(open_bus('udp_multicast', channel))
    try:
        if not master.wait_for(lambda: all(master.of(0x700 + n) for n in (1, 2, 3)),
                               timeout=15.0):
            process.terminate()
            pytest.fail(f'no heartbeats from the drive_sim process: {process.communicate()[0]}')
        feedback = master.enable()
        units = cp.MotorUnits(1048576, 100.0)
        goal = units.counts_from_angle(2.02)
        for _ in range(40):
            feedback = master.sync_cycle({1: (0x0F, goal), 2: (0x0F, None), 3: (0x0F, None)})
            time.sleep(0.005)
        assert abs(feedback[1][1] - goal) <= 2
        # No frame of the master came back to the master itself.
        assert not master.of(cp.SYNC_COB_ID) and not master.of(0x201)
    finally:
        master.close()
        process.terminate()
        try:
            output, _ = process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            output, _ = process.communicate()
    assert 'Traceback' not in output, output
