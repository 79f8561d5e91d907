"""HIL: the bridge boots three simulated drives from their factory defaults on vcan0.

``drive_sim`` and ``can_bridge`` run as separate processes on SocketCAN vcan0, started as
a user starts them (``python -m canfield_ros.nodes.<node> --ros-args --params-file config/...
-p can_interface:=socketcan -p can_channel:=vcan0``). The test watches ``/diagnostics``
until every drive's ``boot`` is ``configured``, power-cycles drive 2
(``/canfield/drive_sim/power_cycle_motor2``) and waits until the bridge has configured it
again, then reads the tier's ``candump -L vcan0`` log and checks, for each drive:

- at factory defaults the drive is silent: after its power-on boot-up ``0x70n 00`` it
  sends nothing (no heartbeat, no PDO) until the bridge has configured and started it;
- NMT reset communication ``0x000 82 0n``, then the boot-up ``0x70n 00``, and only then
  SDO: requests on ``0x60n``, each answered on ``0x58n`` before the next one, no abort;
- the first request is the upload of the device type 0x1000 (a CiA 402 device answers
  profile 402), then the identity 0x1018 sub 1..3;
- the downloads in CiA 301 order: consumer heartbeat 0x1016 (master 127, the consumer time
  of this test's parameter file), producer heartbeat 0x1017, the RPDOs, the TPDOs (each
  used PDO disabled, transmission type 1, mapping cleared, entries, count, enabled; the
  default layout RPDO1 = 0x6040 + 0x607A, TPDO1 = 0x6041 + 0x6064 + 0x6077, every other
  PDO disabled), mode of operation 0x6060 = 8, interpolation period 0x60C2 = 1·10^-2 s,
  following error window 0x6065 and time-out 0x6066, software position limits 0x607D;
- then the read-back: every object written is uploaded after the last download and the
  drive answers the value last written, ending with 0x6061 = 8;
- NMT start ``0x000 01 0n`` after the last SDO response of that drive, no SDO after it;
  then heartbeats ``05`` (operational) and TPDO1 ``0x18n`` of 8 bytes, never before;
- the number of SDO transfers on the bus equals the ``boot SDO transfers`` the bridge
  reports on ``/diagnostics``;
- after the power cycle drive 2 boots again the same way, with the same SDO requests,
  byte for byte.

Nothing here depends on timing: every assertion is about the order of frames on the
bus, which the protocol makes causal (a request is answered before the next is sent, the
start follows the last response), or about values. The deadlines are only upper bounds
for a starved guest, and the SDO time-out and boot time-out are widened (see
:data:`HIL_PARAMETERS`) so that a guest that stalls for a second does not make the
bridge retry or give up: a retried request would show as a request answered twice or
not at all, and the test says so.
"""
from __future__ import annotations

import math
import pathlib
import subprocess
import threading
import time
from dataclasses import dataclass, field

import pytest

import harness

REPO = pathlib.Path(__file__).resolve().parents[2]
CONFIG = REPO / 'config'
NODE_IDS = (1, 2, 3)
MASTER_NODE_ID = 127
NMT_COB_ID = 0x000
NMT_START, NMT_RESET_COMMUNICATION = 0x01, 0x82
#: config/drives.yaml: counts per θ radian (1048576 counts/rev × gear 100, zero 0, dir +1).
COUNTS_PER_RAD = 1048576 * 100.0 / (2.0 * math.pi)
MOTOR_LIMITS = (0.35, 3.05)            # config/can_bridge.yaml motor_limits [rad]
FOLLOWING_ERROR_WINDOW = 0.1           # config/drives.yaml [rad]
FOLLOWING_ERROR_TIMEOUT_MS = 100       # config/drives.yaml
HEARTBEAT_PERIOD_MS = 100              # config/drives.yaml heartbeat_period_ms (0x1017)
#: This test's consumer time of the master heartbeat (0x1016), as in the scenario test: a
#: guest on a busy host stalls for hundreds of milliseconds.
MASTER_HEARTBEAT_TIMEOUT_MS = 2000
#: The longest SDO and boot-up time-outs the bridge accepts, so a stalled guest makes it
#: wait rather than retry or fail (a 6 s stall of the guest was seen with the host's cores
#: saturated): the sequence on the bus is then the same on every run.
SDO_TIMEOUT = 10.0
BOOT_TIMEOUT = 30.0
HIL_PARAMETERS = f"""\
# test/hil/test_drive_boot_on_vcan0.py: time-outs for the UML guest (one starved CPU)
/**:
  ros__parameters:
    master_heartbeat_timeout_ms: {MASTER_HEARTBEAT_TIMEOUT_MS}
/**/can_bridge:
  ros__parameters:
    sdo_timeout: {SDO_TIMEOUT}
    boot_timeout: {BOOT_TIMEOUT}
"""
#: Process start-up in the UML guest (one CPU, imports ~3.5x slower than on the host).
STARTUP_TIMEOUT = 40.0
#: Default PDO layout (config/can_bridge.yaml): mapping entries 0xIIIISSLL.
RPDO1_ENTRIES = (0x60400010, 0x607A0020)             # controlword, target position
RPDO2_ENTRIES = (0x60B10020,)                         # velocity offset (feed-forward)
TPDO1_ENTRIES = (0x60410010, 0x60640020, 0x60770010)  # statusword, position, torque
COB_ID_INVALID = 0x80000000
#: What a drive sends: EMCY, TPDO1..4, SDO responses, heartbeat (+ node id).
DRIVE_COB_BASES = (0x080, 0x180, 0x280, 0x380, 0x480, 0x580, 0x700)

# A starved guest may take minutes; the deadlines bound each step.
pytestmark = [pytest.mark.netns, pytest.mark.timeout(600)]


def node_command(module: str, channel: str, hil_params: pathlib.Path) -> list[str]:
    """``-m canfield_ros.nodes.<module> --ros-args ...`` as documented for vcan0 (README)."""
    args = ['-m', f'canfield_ros.nodes.{module}', '--ros-args']
    for path in (*(CONFIG / name for name in ('geometry.yaml', 'drives.yaml', 'can_bus.yaml',
                                              f'{module}.yaml')), hil_params):
        args += ['--params-file', str(path)]
    args += ['-p', 'can_interface:=socketcan', '-p', f'can_channel:={channel}']
    return args


# ====================================================================== SDO decoding
@dataclass
class SdoTransfer:
    """One SDO transfer read from the bus: an upload or a download of one object."""

    kind: str                 # 'upload' or 'download'
    index: int
    subindex: int
    data: bytes = b''         # downloaded data, or the uploaded answer
    first: int = 0            # position of its first request in the frame list
    last: int = 0             # position of its last response
    aborted: int | None = None  # abort code
    frames: list[bytes] = field(default_factory=list)  # its requests, in order

    @property
    def address(self) -> tuple[int, int]:
        return self.index, self.subindex

    def __str__(self) -> str:
        return (f'{self.kind} 0x{self.index:04X}:{self.subindex}'
                + (f' = {self.data.hex(" ")}' if self.data else ''))

    def value(self, signed: bool = False) -> int:
        return int.from_bytes(self.data, 'little', signed=signed)


def _expedited_data(command: int, data: bytes) -> bytes:
    """Data of an expedited initiate frame (bytes 4..7, less the unused ones if sized)."""
    unused = (command >> 2) & 3 if command & 1 else 0
    return data[4:8 - unused]


def sdo_transfers(frames, node: int) -> list[SdoTransfer]:
    """Decode the SDO client/server exchange of ``node`` (frames: CandumpFrame list).

    Requests (0x600 + node) and responses (0x580 + node) must alternate: each request is
    answered before the next is sent (the bridge's SDO client waits for every answer).
    Expedited and segmented transfers; an abort ends its transfer.
    """
    request_id, response_id = 0x600 + node, 0x580 + node
    exchange = [(k, f.arbitration_id == request_id, bytes(f.data))
                for k, f in enumerate(frames) if f.arbitration_id in (request_id, response_id)]
    transfers: list[SdoTransfer] = []
    current: SdoTransfer | None = None
    expect_request = True
    for position, (k, is_request, data) in enumerate(exchange):
        where = f'node {node}, SDO frame {position} (0x{frames[k].arbitration_id:03X} ' \
                f'{data.hex(" ")})'
        assert len(data) == 8, f'{where}: SDO frames have 8 bytes'
        if is_request != expect_request:
            previous = exchange[position - 1][2].hex(' ') if position else '-'
            raise AssertionError(
                f'{where}: expected a {"request" if expect_request else "response"} '
                f'(previous frame {previous}); a request sent twice is a retry after the '
                f'SDO time-out ({SDO_TIMEOUT:g} s), an extra answer a late reply to one')
        command = data[0]
        if is_request:
            ccs = command >> 5
            if ccs in (1, 2):                           # initiate download / upload
                assert current is None, f'{where}: new transfer before {current} ended'
                current = SdoTransfer('download' if ccs == 1 else 'upload',
                                      int.from_bytes(data[1:3], 'little'), data[3], first=k)
                if ccs == 1 and command & 2:            # expedited download
                    current.data = _expedited_data(command, data)
            elif ccs in (0, 3):                         # download / upload segment
                assert current is not None, f'{where}: segment outside a transfer'
                if ccs == 0:
                    unused = (command >> 1) & 7
                    current.data += data[1:8 - unused]
            else:
                raise AssertionError(f'{where}: unexpected client command specifier {ccs}'
                                     ' (abort or block transfer)')
            current.frames.append(data)
            expect_request = False
            continue
        # Response.
        assert current is not None, f'{where}: response without a request'
        scs = command >> 5
        current.last = k
        expect_request = True
        if scs == 4:                                    # abort
            current.aborted = int.from_bytes(data[4:8], 'little')
            transfers.append(current)
            current = None
            continue
        if scs in (2, 3):                               # initiate upload / download response
            assert int.from_bytes(data[1:3], 'little') == current.index \
                and data[3] == current.subindex, f'{where}: answers another object than {current}'
        if scs == 3:                                    # download initiated
            if current.frames[0][0] & 2:                # expedited: done
                transfers.append(current)
                current = None
        elif scs == 1:                                  # download segment acknowledged
            if current.frames[-1][0] & 1:               # that was the last segment
                transfers.append(current)
                current = None
        elif scs == 2:                                  # upload initiated
            if command & 2:                             # expedited: the data is here
                current.data = _expedited_data(command, data)
                transfers.append(current)
                current = None
        elif scs == 0:                                  # upload segment
            unused = (command >> 1) & 7
            current.data += data[1:8 - unused]
            if command & 1:
                transfers.append(current)
                current = None
        else:
            raise AssertionError(f'{where}: unexpected server command specifier {scs}')
    assert current is None, f'node {node}: transfer {current} never finished'
    return transfers


# ====================================================================== boot checks
def to_counts(theta: float) -> int:
    return round(theta * COUNTS_PER_RAD)


def drive_pdos() -> tuple[list[int], list[int]]:
    """Numbers of the RPDOs and TPDOs the simulated drive has (its built-in EDS)."""
    from canfield_ros.fieldbus.drive_description import simulated_drive_object_dictionary

    od = simulated_drive_object_dictionary()
    return ([n for n in range(1, 513) if 0x1400 + n - 1 in od],
            [n for n in range(1, 513) if 0x1800 + n - 1 in od])


def expected_pdo_writes(node: int) -> list[tuple[tuple[int, int], int]]:
    """(address, value) of the PDO block of the boot, for the default layout: the used
    PDOs mapped, every other PDO of the drive disabled."""
    rpdos, tpdos = drive_pdos()
    writes = []
    for numbers, comm, mapping, bases, used in (
            (rpdos, 0x1400, 0x1600, (0x200, 0x300, 0x400, 0x500),
             {1: RPDO1_ENTRIES, 2: RPDO2_ENTRIES}),
            (tpdos, 0x1800, 0x1A00, (0x180, 0x280, 0x380, 0x480), {1: TPDO1_ENTRIES})):
        for number in numbers:
            cob_id = bases[number - 1] + node
            c, m = comm + number - 1, mapping + number - 1
            writes.append(((c, 1), cob_id | COB_ID_INVALID))    # off
            entries = used.get(number)
            if entries is None:
                continue
            writes += [((c, 2), 1),                              # every SYNC
                       ((m, 0), 0)]                              # mapping cleared
            writes += [((m, i), entry) for i, entry in enumerate(entries, start=1)]
            writes += [((m, 0), len(entries)), ((c, 1), cob_id)]  # count, on
    return writes


def expected_writes(node: int) -> list[tuple[tuple[int, int], int]]:
    """Every download of one boot, in CiA 301 order (config/*.yaml, this test's timing)."""
    low, high = (to_counts(theta) for theta in MOTOR_LIMITS)
    return [((0x1016, 1), (MASTER_NODE_ID << 16) | MASTER_HEARTBEAT_TIMEOUT_MS),
            ((0x1017, 0), HEARTBEAT_PERIOD_MS),
            *expected_pdo_writes(node),
            ((0x6060, 0), 8),                                    # cyclic synchronous position
            ((0x60C2, 1), 1), ((0x60C2, 2), -2),                 # 1·10^-2 s = sync_period
            ((0x6065, 0), to_counts(FOLLOWING_ERROR_WINDOW)),
            ((0x6066, 0), FOLLOWING_ERROR_TIMEOUT_MS),
            ((0x607D, 1), low), ((0x607D, 2), high)]


SIGNED_OBJECTS = {(0x60C2, 2), (0x607D, 1), (0x607D, 2), (0x6060, 0), (0x6061, 0)}


def value_of(transfer: SdoTransfer) -> int:
    return transfer.value(signed=transfer.address in SIGNED_OBJECTS)


def check_boot(frames, node: int, reset: int) -> tuple[list[SdoTransfer], int]:
    """Check one boot of ``node`` whose NMT reset is ``frames[reset]``.

    Returns its SDO transfers and the position of its NMT start.
    """
    heartbeat_id, tpdo1_id = 0x700 + node, 0x180 + node
    assert frames[reset].arbitration_id == NMT_COB_ID \
        and bytes(frames[reset].data) == bytes([NMT_RESET_COMMUNICATION, node])
    start = next((k for k in range(reset + 1, len(frames))
                  if frames[k].arbitration_id == NMT_COB_ID
                  and bytes(frames[k].data) == bytes([NMT_START, node])), None)
    assert start is not None, f'node {node}: no NMT start (000#01{node:02X}) after its reset'
    bootup = next((k for k in range(reset + 1, start)
                   if frames[k].arbitration_id == heartbeat_id), None)
    assert bootup is not None and bytes(frames[bootup].data) == b'\x00', \
        f'node {node}: the first frame on 0x{heartbeat_id:03X} after the NMT reset is not ' \
        f'the boot-up 00: {frames[bootup].data.hex() if bootup is not None else "none"}'
    window = frames[reset:start + 1]
    transfers = sdo_transfers(window, node)
    assert transfers, f'node {node}: no SDO between its NMT reset and start'
    sdo_positions = [k + reset for k, f in enumerate(window)
                     if f.arbitration_id in (0x600 + node, 0x580 + node)]
    assert sdo_positions[0] > bootup, \
        f'node {node}: SDO request before its boot-up frame (frame {sdo_positions[0]})'
    # The last frame of the node's SDO exchange before the start is a response (0x58n):
    # the bridge starts the drive only once the drive has answered everything.
    assert frames[sdo_positions[-1]].arbitration_id == 0x580 + node, \
        f'node {node}: its last SDO frame before the NMT start is a request, not an answer'
    aborted = [f'{t}: abort 0x{t.aborted:08X}' for t in transfers if t.aborted is not None]
    assert not aborted, f'node {node}: SDO aborts during the boot: {aborted}'

    # Checks first: device type (CiA 402), then the identity.
    first = transfers[0]
    assert (first.kind, first.address) == ('upload', (0x1000, 0)), \
        f'node {node}: first SDO is {first}, not the upload of the device type 0x1000'
    assert first.value() & 0xFFFF == 402, f'node {node}: device type 0x{first.value():08X}'
    identity = [t.address for t in transfers[1:4]]
    assert identity == [(0x1018, 1), (0x1018, 2), (0x1018, 3)] \
        and all(t.kind == 'upload' for t in transfers[1:4]), \
        f'node {node}: identity not read after the device type: {[str(t) for t in transfers[1:4]]}'

    # The writes, in CiA 301 order, with the values of the configuration.
    downloads = [t for t in transfers if t.kind == 'download']
    wanted = expected_writes(node)
    seen = [(t.address, value_of(t)) for t in downloads]

    def show(items):
        return [f'0x{i:04X}:{s}={v:#x}' if v >= 0 else f'0x{i:04X}:{s}={v}'
                for (i, s), v in items]
    assert seen == wanted, (
        f'node {node}: boot writes differ from the expected CiA 301 sequence\n'
        f'  on the bus: {show(seen)}\n  expected:   {show(wanted)}')
    # Checks, then every write, then the read-back: nothing read between the writes.
    kinds = [t.kind for t in transfers]
    assert kinds == (['upload'] * 4 + ['download'] * len(wanted)
                     + ['upload'] * (len(kinds) - 4 - len(wanted))), \
        f'node {node}: checks, writes and read-back interleave: {[str(t) for t in transfers]}'
    last_download = 3 + len(wanted)

    # The read-back: after the last write, each object written is read and holds the
    # value written last; 0x6061 (mode display) says 8 at the end.
    final = {}
    for t in downloads:
        final[t.address] = t.data
    readback = transfers[last_download + 1:]
    assert all(t.kind == 'upload' for t in readback), \
        f'node {node}: not only uploads after the last write: {[str(t) for t in readback]}'
    read = {t.address: t.data for t in readback}
    missing = sorted(set(final) - set(read))
    assert not missing, f'node {node}: written but never read back: ' \
        + ', '.join(f'0x{i:04X}:{s}' for i, s in missing)
    differing = [f'0x{i:04X}:{s} wrote {final[(i, s)].hex()} read {read[(i, s)].hex()}'
                 for i, s in final if read[(i, s)] != final[(i, s)]]
    assert not differing, f'node {node}: read-back differs: {differing}'
    assert readback[-1].address == (0x6061, 0) and value_of(readback[-1]) == 8, \
        f'node {node}: the boot does not end with 0x6061 = 8: {readback[-1]}'

    # Before the start: no PDO at all; no heartbeat until the producer heartbeat 0x1017
    # is written (the factory default is 0: none; the drive may send its first one before
    # its answer), then pre-operational (7F) ones.
    producer = next(t for t in downloads if t.address == (0x1017, 0))
    producing = reset + producer.first
    early = [f'{f.arbitration_id:03X}#{f.data.hex()}'
             for k, f in enumerate(frames[bootup + 1:start], start=bootup + 1)
             if f.arbitration_id in (tpdo1_id, 0x280 + node)
             or (f.arbitration_id == heartbeat_id
                 and (k < producing or bytes(f.data) != b'\x7f'))]
    assert not early, (f'node {node}: sent before its NMT start (other than pre-operational '
                       f'heartbeats once 0x1017 is set): {early[:5]}')
    return transfers, start


def first_operational(frames, node: int, start: int) -> int | None:
    """Position of the first heartbeat 05 (operational) of ``node`` after ``start``."""
    return next((k for k in range(start + 1, len(frames))
                 if frames[k].arbitration_id == 0x700 + node
                 and bytes(frames[k].data) == b'\x05'), None)


def check_started(frames, node: int, start: int, until: int | None = None) -> None:
    """After the NMT start at ``frames[start]``: operational heartbeats, 8-byte TPDO1,
    no TPDO2 (velocity is not in the default layout) and no SDO.

    A pre-operational heartbeat 7F may still follow the start: the drive's heartbeat timer
    can fire before it has taken the NMT command from its receive queue. From the first 05
    on, every heartbeat is 05."""
    after = frames[start + 1:until]
    beats = [bytes(f.data) for f in after if f.arbitration_id == 0x700 + node]
    assert b'\x05' in beats, f'node {node}: no operational heartbeat (05) after NMT start'
    operational = beats.index(b'\x05')
    assert set(beats[:operational]) <= {b'\x7f'} and set(beats[operational:]) == {b'\x05'}, \
        f'node {node}: heartbeats after start {[b.hex() for b in beats]}'
    tpdo1 = [f for f in after if f.arbitration_id == 0x180 + node]
    assert tpdo1 and all(len(f.data) == 8 for f in tpdo1), \
        f'node {node}: TPDO1 after start: {[f.data.hex() for f in tpdo1[:3]]}'
    assert not [f for f in after if f.arbitration_id == 0x280 + node], \
        f'node {node}: TPDO2 sent although the layout maps no TPDO2'
    assert not [f for f in after if f.arbitration_id in (0x600 + node, 0x580 + node)], \
        f'node {node}: SDO after its NMT start'


# ====================================================================== the test
def test_bridge_boots_drives_on_vcan0(can_channel, candump_records, python_process,
                                      stop_python_process, ros_context, tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger

    t_test = time.time()
    hil_params = tmp_path / 'hil_boot.yaml'
    hil_params.write_text(HIL_PARAMETERS)
    env = {'ROS_LOG_DIR': str(tmp_path / 'ros_log'), 'RCUTILS_LOGGING_BUFFERED_STREAM': '0'}
    logs = {module: tmp_path / f'{module}.log' for module in ('drive_sim', 'can_bridge')}
    procs: dict[str, subprocess.Popen] = {}

    def start(module: str) -> None:
        with open(logs[module], 'w') as out:
            procs[module] = python_process(node_command(module, can_channel, hil_params),
                                           env=env, stdout=out, stderr=subprocess.STDOUT)

    def output(module: str) -> str:
        return logs[module].read_text(errors='replace')

    def tails() -> str:
        return ''.join(f'\n--- {m} (exit {procs[m].poll()}) ---\n'
                       + '\n'.join(output(m).splitlines()[-25:]) for m in procs)

    def frames_now():
        return [f for f in candump_records()
                if f.timestamp >= t_test and f.channel == can_channel]

    # The drives first, at factory defaults: each sends its boot-up 0x70n 00 and then
    # nothing. The bridge once all three have booted.
    start('drive_sim')
    deadline = time.monotonic() + STARTUP_TIMEOUT
    while not {0x701, 0x702, 0x703} <= {f.arbitration_id for f in frames_now()}:
        assert procs['drive_sim'].poll() is None, output('drive_sim')
        assert time.monotonic() < deadline, f'no drive boot-up on {can_channel}{tails()}'
        time.sleep(0.1)
    start('can_bridge')

    reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    probe = rclpy.create_node('hil_boot_probe', namespace='/canfield', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    lock = threading.Lock()
    boot: dict[int, dict[str, str]] = {}           # node -> the latest diagnostic values

    def on_diagnostics(msg: DiagnosticArray) -> None:
        with lock:
            for status in msg.status:
                if status.name.startswith('canfield/can_bridge: motor'):
                    motor = int(status.name.rsplit('motor', 1)[1])
                    boot[motor] = {kv.key: kv.value for kv in status.values}

    probe.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, reliable)
    power_cycle = probe.create_client(Trigger, 'drive_sim/power_cycle_motor2')

    def spin_until(predicate, timeout: float, what: str) -> None:
        def alive() -> None:
            dead = [m for m, p in procs.items() if p.poll() is not None]
            if dead:
                pytest.fail(f'{what}: {dead} exited early{tails()}')
        if not harness.spin_until(executor, predicate, timeout, period=0.02, check=alive):
            pytest.fail(f'{what}: not within {timeout:g} s; /diagnostics {boot}{tails()}')

    def values(motor: int) -> dict[str, str]:
        with lock:
            return dict(boot.get(motor, {}))

    def all_configured() -> bool:
        return all(values(m).get('boot') == 'configured' for m in (1, 2, 3))

    def operational_seen(since: float, nodes=NODE_IDS) -> bool:
        # An operational heartbeat can come before the first SYNC after the NMT start:
        # wait for a TPDO1 too, which check_log looks for before the power cycle.
        frames = [f for f in frames_now() if f.timestamp >= since]
        beats = {f.arbitration_id for f in frames if bytes(f.data) == b'\x05'}
        tpdos = {f.arbitration_id for f in frames}
        return all(0x700 + n in beats and 0x180 + n in tpdos for n in nodes)

    bridge_exit = sim_exit = None
    try:
        spin_until(all_configured, STARTUP_TIMEOUT + BOOT_TIMEOUT,
                   "every drive's boot 'configured' on /diagnostics")
        first = {m: values(m) for m in (1, 2, 3)}
        for motor, v in first.items():
            assert int(v['boot SDO transfers']) > 0 and float(v['boot time (s)']) > 0, v
            assert v['boot message'].startswith('configured over SDO'), v
        spin_until(lambda: operational_seen(t_test), 10.0, 'operational heartbeats (05)')

        # Power cycle of drive 2: its boot-up makes the bridge boot it again.
        spin_until(power_cycle.service_is_ready, STARTUP_TIMEOUT, 'power_cycle_motor2')
        marked = time.time()
        future = power_cycle.call_async(Trigger.Request())
        spin_until(future.done, 10.0, 'power_cycle_motor2 answer')
        assert future.result().success, future.result().message
        boot_ups = int(first[2]['boot-ups seen'])

        def reconfigured() -> bool:
            v = values(2)
            # Seen: its own boot-up after the power cycle and the one after the reset.
            return (v.get('boot') == 'configured' and int(v.get('boot-ups seen', 0))
                    >= boot_ups + 2)
        spin_until(reconfigured, 10.0 + BOOT_TIMEOUT, 'drive 2 configured again')
        spin_until(lambda: operational_seen(marked, (2,)), 10.0,
                   'drive 2 operational again after the power cycle')
        second = values(2)
    finally:
        executor.shutdown(timeout_sec=1.0)
        probe.destroy_node()
        bridge_exit = stop_python_process(procs['can_bridge'])
        sim_exit = stop_python_process(procs['drive_sim'])
    for module, code in (('can_bridge', bridge_exit), ('drive_sim', sim_exit)):
        assert code == 0, f'{module} exit code {code} after SIGINT{tails()}'
        assert 'Traceback' not in output(module), output(module)

    time.sleep(0.2)  # candump flushes per line; let it catch up
    frames = frames_now()
    try:
        check_log(frames, first, second, marked)
    except AssertionError as error:
        raise AssertionError(f'{error}{tails()}') from None


def check_log(frames, first: dict[int, dict[str, str]], second: dict[str, str],
              power_cycled: float) -> None:
    """The boot sequences in the candump log (see the module docstring)."""
    ids = [f.arbitration_id for f in frames]
    for node in NODE_IDS:
        resets = [k for k, f in enumerate(frames) if f.arbitration_id == NMT_COB_ID
                  and bytes(f.data) == bytes([NMT_RESET_COMMUNICATION, node])]
        assert resets, f'node {node}: no NMT reset communication (000#82{node:02X})'
        # Factory defaults: from its power-on boot-up to the bridge's reset, the drive is
        # silent (no heartbeat producer, PDOs not configured).
        power_on = ids.index(0x700 + node)
        assert bytes(frames[power_on].data) == b'\x00', \
            f'node {node}: first frame {frames[power_on].data.hex()} is not a boot-up'
        noise = [f'{f.arbitration_id:03X}#{f.data.hex()}' for f in frames[power_on + 1:resets[0]]
                 if f.arbitration_id in {base + node for base in DRIVE_COB_BASES}]
        assert not noise, f'node {node}: not silent at factory defaults: {noise[:5]}'

        transfers, start = check_boot(frames, node, resets[0])
        assert len(transfers) == int(first[node]['boot SDO transfers']), (
            f'node {node}: {len(transfers)} SDO transfers on the bus, /diagnostics says '
            f"{first[node]['boot SDO transfers']}")
        later = [k for k in resets if k > start]
        if node != 2:
            assert not later, f'node {node}: reset again although it was not power-cycled'
            check_started(frames, node, start)
            continue
        # Drive 2, power-cycled: its own boot-up 00 (the first frame on 0x702 after it was
        # operational that is not a heartbeat 05), then the bridge resets and boots it again.
        assert len(later) == 1, f'node 2: {len(later)} NMT resets after its first boot'
        operational = first_operational(frames, node, start)
        assert operational is not None and operational < later[0], \
            'node 2: not operational before the power cycle'
        spontaneous = next((k for k in range(operational + 1, later[0]) if ids[k] == 0x702
                            and bytes(frames[k].data) != b'\x05'), None)
        assert spontaneous is not None and bytes(frames[spontaneous].data) == b'\x00' \
            and frames[spontaneous].timestamp >= power_cycled, \
            'node 2: no boot-up of its own after the power cycle, before the NMT reset'
        check_started(frames, node, start, spontaneous)
        again, restart = check_boot(frames, node, later[0])
        assert [t.frames for t in again] == [t.frames for t in transfers], \
            'node 2: the second boot sends other SDO requests than the first'
        assert len(again) == int(second['boot SDO transfers']), second
        check_started(frames, node, restart)
