"""The bridge boots its drives over SDO (issue 10, item 8): from the simulator's factory
defaults, every failure class of item 3, a reboot mid-operation, a remapped PDO layout and
homing; the node-level view through /diagnostics and the ``~/home_drives`` service.

Master tests run in process on python-can's ``virtual`` bus, each on a fresh channel with
a recorder bus that sees every frame. Nothing sleeps and hopes: every wait is on a
condition with a deadline. Faults the simulator cannot inject through its API are made on
the wire (:class:`TamperingBus`: the simulator's own bus rewrites what it sends) or by
patching one simulated drive's object write (a drive whose object clamps).

Node tests (``ros_context``) need the private network namespace::

    CANFIELD_RUN_HIL=0 bash scripts/run_tests.sh test/test_drive_boot.py -q -x
"""
from __future__ import annotations

import math
import statistics
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import canopen
import pytest
from can.interfaces.virtual import VirtualBus

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig
from canfield_ros.fieldbus.drive_description import HomingSettings, ObjectAddress, PdoLayout
from canfield_ros.fieldbus.drive_simulator import DriveSimulator, DriveSimulatorConfig
from canfield_ros.core.setpoint_stream import MotionLimits

UNITS = cp.MotorUnits(1048576, 100.0, 1, 0.0)   # config/drives.yaml
NODES = (1, 2, 3)
PERIOD = 0.01
LIMITS = MotionLimits.uniform(0.35, 3.05, 2.0, 10.0)
MASTER_NODE = 0x7F
#: Following error window of 0.1 rad (the master's default) in counts.
DEFAULT_WINDOW_COUNTS = round(0.1 * UNITS.counts_per_radian)
#: The rigs' window, 0.5 rad, unless ``defaults=True`` (see :class:`Rig`).
WINDOW_COUNTS = round(0.5 * UNITS.counts_per_radian)
NMT_RESET_COMMUNICATION, NMT_START = 0x82, 0x01
HEARTBEAT_IDS = range(0x700, 0x780)
FAULTY = 2   # the node the failure tests break


# ====================================================================== helpers
def wait_until(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``predicate`` until it is truthy; fail naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(0.005)


class TamperingBus(VirtualBus):
    """The simulator's bus: ``tamper(msg) -> msg`` rewrites each frame it sends."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self.tamper: Callable[[can.Message], can.Message] | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        tamper = self.tamper
        super().send(tamper(msg) if tamper is not None else msg, timeout)


class Recorder:
    """Every frame on the channel, in bus order.

    The virtual bus puts a frame into every other bus's queue before its ``send``
    returns, so draining the queue on each look sees everything sent so far."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface='virtual', channel=channel)
        self._frames: list[can.Message] = []
        self._lock = threading.Lock()

    def frames(self) -> list[can.Message]:
        with self._lock:
            while (msg := self.bus.recv(timeout=0.0)) is not None:
                self._frames.append(msg)
            return list(self._frames)

    def __len__(self) -> int:
        return len(self.frames())

    def send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def close(self) -> None:
        self.bus.shutdown()


class Rig:
    """Simulator (started), master (not started yet) and recorder on one virtual channel."""

    def __init__(self, *, sim_config: DriveSimulatorConfig | None = None,
                 drives: list[DriveConfig] | None = None, defaults: bool = False,
                 **master_kwargs: Any) -> None:
        self.channel = f'boot-{uuid.uuid4().hex[:10]}'
        self.recorder = Recorder(self.channel)
        self.sim_bus = TamperingBus(self.channel)
        self.sim = DriveSimulator(sim_config or DriveSimulatorConfig(), bus=self.sim_bus)
        self.sim.start()
        kwargs: dict[str, Any] = dict(
            interface='virtual', channel=self.channel, bitrate=1_000_000,
            drives=drives or [DriveConfig(n, UNITS) for n in NODES], limits=LIMITS,
            sync_period=PERIOD)
        if not defaults:
            # What is tested here is neither the drives' watch of the master nor their
            # following error monitor: on a loaded 2-core machine the SYNC thread or the
            # simulator can stall for a large part of a second.
            kwargs.update(master_heartbeat_timeout_ms=3000, following_error_window=0.5,
                          following_error_timeout_ms=500)
        kwargs.update(master_kwargs)
        self.master = BridgeMaster(**kwargs)

    def close(self) -> None:
        self.master.stop()
        self.sim.stop()
        self.sim_bus.shutdown()
        self.recorder.close()

    # -- views -------------------------------------------------------------------------
    def snap(self, node: int):
        return next(s for s in self.master.drive_snapshots() if s.node_id == node)

    def frames(self, start: int = 0) -> list[can.Message]:
        return self.recorder.frames()[start:]

    def nmt_count(self, command: int, node: int) -> int:
        return sum(1 for f in self.frames() if is_nmt(f, command, node))

    def wait_cycles(self, cycles: int, timeout: float = 5.0) -> None:
        first = self.master.bus_snapshot().sync_cycles
        wait_until(lambda: self.master.bus_snapshot().sync_cycles >= first + cycles,
                   timeout, f'{cycles} more SYNC cycles')

    def boot(self, timeout: float = 5.0) -> None:
        self.master.start()
        assert self.master.wait_for_boot(timeout), [
            (s.node_id, s.boot_state, s.boot_message) for s in self.master.drive_snapshots()]

    def enable(self) -> None:
        outcome = self.master.enable(3.0)
        assert outcome.success, outcome.message

    def at_rest(self) -> bool:
        return all(abs(self.sim.drive(n).true_velocity) < 1e-6 for n in NODES)


@pytest.fixture
def make_rig():
    rigs: list[Rig] = []

    def make(**kwargs: Any) -> Rig:
        rig = Rig(**kwargs)
        rigs.append(rig)
        return rig
    yield make
    for rig in rigs:
        rig.close()


def is_nmt(frame: can.Message, command: int, node: int) -> bool:
    return frame.arbitration_id == cp.NMT_COB_ID and bytes(frame.data) == bytes([command, node])


def is_bootup(frame: can.Message, node: int) -> bool:
    return frame.arbitration_id == 0x700 + node and bytes(frame.data) == b'\x00'


def sdo_request(frame: can.Message) -> tuple[int, int, int]:
    """(command byte, index, sub-index) of an SDO request frame."""
    data = bytes(frame.data)
    return data[0], int.from_bytes(data[1:3], 'little'), data[3]


def counts(theta: float) -> int:
    return round((theta - UNITS.zero_offset) * UNITS.counts_per_radian)


def expected_plan(node: int, layout: PdoLayout = dd.DEFAULT_PDO_LAYOUT) -> dd.BootPlan:
    """The boot plan the master's defaults call for, computed here from first principles."""
    settings = dd.BootSettings(
        master_node_id=MASTER_NODE, master_heartbeat_timeout_ms=1000, heartbeat_period_ms=100,
        sync_period=PERIOD, following_error_window=DEFAULT_WINDOW_COUNTS,
        following_error_timeout_ms=100, position_limits_counts=(counts(0.35), counts(3.05)),
        identity=dd.SIMULATED_DRIVE_IDENTITY)
    return dd.boot_plan(dd.load_object_dictionary('', node), node, settings, layout)


def steady_cycles(frames: list[can.Message]) -> tuple[int, dict[int, list[int]]]:
    """Between the first and the last SYNC of ``frames``: the number of SYNC intervals and,
    per COB-ID other than heartbeats, the data lengths seen."""
    syncs = [i for i, f in enumerate(frames) if f.arbitration_id == cp.SYNC_COB_ID]
    seen: dict[int, list[int]] = {}
    for f in frames[syncs[0]:syncs[-1]]:
        if f.arbitration_id in HEARTBEAT_IDS:
            continue
        seen.setdefault(f.arbitration_id, []).append(f.dlc)
    return len(syncs) - 1, seen


# ====================================================================== 1. factory defaults
def test_boot_from_factory_defaults(make_rig):
    rig = make_rig(defaults=True)
    # Before the bridge: factory defaults, silent on SYNC, no heartbeat. SDO answers come
    # from the same thread as the TPDOs would, after them: once every drive has answered,
    # any TPDO for the SYNCs before would be on the recording.
    for _ in range(3):
        rig.recorder.send(cp.SYNC_COB_ID, b'')
    for node in NODES:
        rig.recorder.send(0x600 + node, cp.encode_sdo_upload_request(0x1017, 0))
    wait_until(lambda: {f.arbitration_id for f in rig.frames()} >= {0x581, 0x582, 0x583},
               2.0, 'SDO answers of the unconfigured drives')
    before = rig.frames()
    assert not [f for f in before if 0x180 < f.arbitration_id < 0x500], \
        'unconfigured drives must be silent on SYNC'
    assert [bytes(f.data) for f in before if f.arbitration_id in HEARTBEAT_IDS] == \
        [b'\x00'] * 3, 'only the boot-up frames: no heartbeat producer at factory defaults'
    for f in before:
        if f.arbitration_id in (0x581, 0x582, 0x583):
            assert int.from_bytes(bytes(f.data)[4:6], 'little') == 0   # 0x1017 = 0
    assert all(rig.sim.drive(n).object_value(0x6060) == dd.MODE_PROFILE_POSITION
               for n in NODES)
    mark = len(before)

    rig.boot()
    plans = {n: expected_plan(n) for n in NODES}
    for node in NODES:
        snap = rig.snap(node)
        assert snap.configured and snap.boot_state == 'configured', snap.boot_message
        assert 'configured over SDO' in snap.boot_message
        assert snap.boot_transfers == plans[node].transfers
        assert math.isfinite(snap.boot_duration) and snap.boot_duration > 0
        drive = rig.sim.drive(node)
        assert drive.object_value(0x6060) == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION
        assert drive.mode_of_operation == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION
        assert drive.object_value(0x1017) == 100
        assert drive.object_value(0x1016, 1) == (MASTER_NODE << 16) | 1000
        assert drive.object_value(0x60C2, 1) == 1 and drive.object_value(0x60C2, 2) == -2
        assert drive.object_value(0x6065) == DEFAULT_WINDOW_COUNTS
        assert drive.object_value(0x607D, 1) == counts(0.35)
        assert drive.object_value(0x607D, 2) == counts(3.05)
        assert drive.nmt_state is cp.NmtState.OPERATIONAL
    wait_until(lambda: all(s.position_counts is not None for s in rig.master.drive_snapshots()),
               2.0, 'TPDO1 of every drive')

    # Frame order per node: reset communication, boot-up, SDO (0x1000 first, exactly the
    # plan in CiA 301 order), NMT start last; no RPDO before the start.
    frames = rig.frames(mark)
    for node in NODES:
        reset = next(i for i, f in enumerate(frames) if is_nmt(f, NMT_RESET_COMMUNICATION, node))
        bootup = next(i for i, f in enumerate(frames) if is_bootup(f, node))
        start = next(i for i, f in enumerate(frames) if is_nmt(f, NMT_START, node))
        requests = [i for i, f in enumerate(frames) if f.arbitration_id == 0x600 + node]
        responses = [i for i, f in enumerate(frames) if f.arbitration_id == 0x580 + node]
        assert reset < bootup < requests[0] and requests[-1] < start, node
        assert responses[-1] < start and len(requests) == len(responses), node
        assert not [f for f in frames[:start] if f.arbitration_id == 0x200 + node]
        assert not [f for f in frames if is_nmt(f, NMT_START, 0)], 'no broadcast start'
        assert sdo_request(frames[requests[0]]) == (0x40, 0x1000, 0)
        plan = plans[node]
        expected = ([('read', r.address.index, r.address.subindex, None) for r in plan.checks]
                    + [('write', w.address.index, w.address.subindex, w.value)
                       for w in plan.writes]
                    + [('read', r.address.index, r.address.subindex, None) for r in plan.verify])
        recorded = []
        sizes = {(w.address.index, w.address.subindex): (w.size, w.signed) for w in plan.writes}
        for i in requests:
            command, index, sub = sdo_request(frames[i])
            if command == 0x40:
                recorded.append(('read', index, sub, None))
            else:
                assert command & 0xE3 == 0x23, f'expedited download expected: 0x{command:02X}'
                size, signed = sizes[(index, sub)]
                assert 4 - ((command >> 2) & 3) == size
                value = int.from_bytes(bytes(frames[i].data)[4:4 + size], 'little',
                                       signed=signed)
                recorded.append(('write', index, sub, value))
        assert recorded == expected, node
        assert len(requests) == rig.snap(node).boot_transfers
    # Cyclic exchange: SYNC + 3 RPDO1 (6 bytes) + 3 RPDO2 (velocity offset, 4 bytes)
    # + 3 TPDO1 (8 bytes) = 10 frames per cycle.
    rig.enable()
    mark = len(rig.recorder)
    rig.wait_cycles(40)
    intervals, seen = steady_cycles(rig.frames(mark))
    assert set(seen) == {cp.SYNC_COB_ID, 0x181, 0x182, 0x183, 0x201, 0x202, 0x203,
                         0x301, 0x302, 0x303}, seen
    for cob_id, lengths in seen.items():
        assert abs(len(lengths) - intervals) <= 2, (hex(cob_id), len(lengths), intervals)
        if 0x181 <= cob_id <= 0x183:
            assert set(lengths) == {8}
        if 0x201 <= cob_id <= 0x203:
            assert set(lengths) == {6}
        if 0x301 <= cob_id <= 0x303:
            assert set(lengths) == {4}
    total = sum(len(v) for v in seen.values())
    assert abs(total - 10 * intervals) <= 10
    # Heartbeats of the producer time written to 0x1017 (100 ms), state OPERATIONAL.
    wait_until(lambda: all(sum(1 for f in rig.frames(mark) if f.arbitration_id == 0x700 + n)
                           >= 5 for n in NODES), 3.0, 'five heartbeats of each drive')
    for node in NODES:
        beats = [f for f in rig.frames(mark) if f.arbitration_id == 0x700 + node]
        assert {bytes(f.data) for f in beats} == {bytes([cp.NmtState.OPERATIONAL.value])}
        gaps = [b.timestamp - a.timestamp for a, b in zip(beats, beats[1:])]
        assert 0.07 <= statistics.median(gaps) <= 0.13, gaps

    # Enabled, a target is followed.
    target = [2.3, 2.2, 2.1]
    rig.master.submit_target(target)
    wait_until(lambda: all(abs(rig.sim.drive(n).true_angle - t) < 1e-3
                           for n, t in zip(NODES, target)), 5.0, 'the drives at the target')
    assert rig.master.bus_snapshot().bad_frames['unexpected_sdo'] == 0


def test_dcf_values_and_extra_writes_follow_ours_in_order(make_rig, tmp_path):
    """Node 2 from a DCF with stored values of vendor objects, plus extra writes (which
    come last and win); node 3 with its identity check switched off (0) boots although it
    reports another product code."""
    od = dd.simulated_drive_object_dictionary()
    od[0x2000].value = 2500
    od[0x2001].value = 250
    dcf = tmp_path / 'motor2.dcf'
    canopen.export_od(od, str(dcf), doc_type='dcf')
    extra = ((ObjectAddress(0x2001), 300), (ObjectAddress(0x2002), -1_000_000))
    drives = [DriveConfig(1, UNITS),
              DriveConfig(2, UNITS, device_file=str(dcf), extra_writes=extra),
              DriveConfig(3, UNITS, expected_identity=(-1, 0, -1))]
    rig = make_rig(drives=drives)
    rig.sim.drive(3).override_identity(product_code=0xBAD)
    mark = len(rig.recorder)
    rig.boot()
    drive = rig.sim.drive(2)
    assert drive.object_value(0x2000) == 2500
    assert drive.object_value(0x2001) == 300 and drive.object_value(0x2002) == -1_000_000
    writes = [sdo_request(f)[1:] for f in rig.frames(mark)
              if f.arbitration_id == 0x602 and sdo_request(f)[0] & 0xE0 == 0x20]
    limits = writes.index((0x607D, 2))
    assert writes[limits + 1:] == [(0x2000, 0), (0x2001, 0), (0x2001, 0), (0x2002, 0)]
    assert rig.snap(3).configured
    # The product code is not even read when not checked.
    reads = [sdo_request(f)[1:] for f in rig.frames(mark)
             if f.arbitration_id == 0x603 and sdo_request(f)[0] == 0x40]
    assert (0x1018, 2) not in reads and (0x1018, 1) in reads


def test_drives_boot_in_parallel(make_rig):
    """Node 1 answers no SDO request until nodes 2 and 3 are configured and started: one
    boot after the other would fail node 1 (or start it only after them)."""
    rig = make_rig(sdo_timeout=0.3, sdo_attempts=6)
    rig.sim.drive(1).inject_sdo_silence()

    def release() -> None:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (
                rig.nmt_count(NMT_START, 2) and rig.nmt_count(NMT_START, 3)):
            time.sleep(0.005)
        rig.sim.drive(1).clear_sdo_faults()
    releaser = threading.Thread(target=release)
    releaser.start()
    rig.boot()
    releaser.join()
    frames = rig.frames()
    first_request = next(i for i, f in enumerate(frames) if f.arbitration_id == 0x601)
    starts = {n: next(i for i, f in enumerate(frames) if is_nmt(f, NMT_START, n))
              for n in NODES}
    # Node 1's boot was under way (waiting for its first answer) while 2 and 3 booted.
    assert first_request < starts[2] and first_request < starts[3]
    assert starts[1] > max(starts[2], starts[3])
    assert sdo_request(frames[first_request]) == (0x40, 0x1000, 0)
    assert all(rig.snap(n).configured for n in NODES)


def test_enable_during_the_start_up_boot_waits_for_it(make_rig):
    rig = make_rig()
    rig.master.start()
    outcome = rig.master.enable(5.0)     # the drives are booting now
    assert outcome.success, outcome.message
    for node in NODES:
        assert rig.snap(node).configured and rig.snap(node).enabled
        assert rig.sim.drive(node).state is cp.Cia402State.OPERATION_ENABLED
        assert rig.sim.drive(node).mode_of_operation == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION


# ====================================================================== 2. failure classes
def _no_60c2_eds(path: Path) -> None:
    od = dd.simulated_drive_object_dictionary()
    del od[0x60C2]
    canopen.export_od(od, str(path), doc_type='eds')


def _tamper_device_type(rig: Rig, on: bool) -> None:
    """Node FAULTY answers the upload of 0x1000 with CiA 401 (an I/O module)."""
    def tamper(msg: can.Message) -> can.Message:
        data = bytes(msg.data)
        if msg.arbitration_id == 0x580 + FAULTY and data[0] == 0x43 and \
                data[1:4] == b'\x00\x10\x00':
            return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                               data=data[:4] + (0x0002_0191).to_bytes(4, 'little'))
        return msg
    rig.sim_bus.tamper = tamper if on else None


def _clamp_window(rig: Rig, on: bool) -> None:
    """Node FAULTY stores at most 1000 in 0x6065 (a drive whose object clamps)."""
    def apply(drive: Any, now: float) -> None:
        if on:
            original = type(drive)._write_object.__get__(drive)

            def clamped(index: int, sub: int, value: Any) -> int:
                if (index, sub) == (0x6065, 0):
                    value = min(value, 1000)
                return original(index, sub, value)
            drive._write_object = clamped
        else:
            drive.__dict__.pop('_write_object', None)
    rig.sim.drive(FAULTY)._call(apply)


def _handle(rig: Rig):
    return rig.sim.drive(FAULTY)


# name: (inject(rig, tmp_path), clear(rig, tmp_path), key words, master kwargs)
FAILURES: dict[str, tuple[Callable, Callable, tuple[str, ...], dict[str, Any]]] = {
    'no_boot': (lambda rig, p: _handle(rig).power_loss(),
                lambda rig, p: _handle(rig).reboot(),
                ('did not boot', '0x702'), {'boot_timeout': 0.5}),
    'device_type': (lambda rig, p: _tamper_device_type(rig, True),
                    lambda rig, p: _tamper_device_type(rig, False),
                    ('not a CiA 402 drive', '0x1000', '0x00020191', '401'), {}),
    'identity': (lambda rig, p: _handle(rig).override_identity(product_code=0xBAD),
                 lambda rig, p: _handle(rig).clear_identity_override(),
                 ('wrong device', 'product code', '0x1018:02', '0x00000BAD', '0x00000402'),
                 {}),
    'sdo_abort': (lambda rig, p: _handle(rig).inject_sdo_abort(0x6065),
                  lambda rig, p: _handle(rig).clear_sdo_faults(),
                  ('0x6065:00', str(WINDOW_COUNTS), '0x08000020',
                   'data cannot be transferred or stored to the application'), {}),
    'sdo_silence': (lambda rig, p: _handle(rig).inject_sdo_silence(0x6066),
                    lambda rig, p: _handle(rig).clear_sdo_faults(),
                    ('0x6066:00', 'no SDO answer', '2 attempt(s)'),
                    {'sdo_timeout': 0.2, 'sdo_attempts': 2}),
    'read_back': (lambda rig, p: _clamp_window(rig, True),
                  lambda rig, p: _clamp_window(rig, False),
                  ('reads back', '0x6065:00', 'reads back 1000', f'{WINDOW_COUNTS} was written'),
                  {}),
    'file_lacks_object': (lambda rig, p: None,
                          lambda rig, p: dd.write_eds(p),
                          ('does not exist', '0x60C2', 'no_60c2.eds'), {}),
}


@pytest.mark.parametrize('failure', list(FAILURES))
def test_boot_failure_is_reported_not_started_and_retried(make_rig, tmp_path, failure):
    inject, clear, words, master_kwargs = FAILURES[failure]
    eds = tmp_path / 'no_60c2.eds'
    drives = [DriveConfig(n, UNITS) for n in NODES]
    if failure == 'file_lacks_object':
        _no_60c2_eds(eds)
        drives[FAULTY - 1] = DriveConfig(FAULTY, UNITS, device_file=str(eds))
    rig = make_rig(drives=drives, **master_kwargs)
    uses_bus = failure != 'file_lacks_object'   # a bad file fails before any frame
    inject(rig, eds)
    rig.master.start()
    assert not rig.master.wait_for_boot(5.0)

    def assert_failed(stage: str, since: int = 0) -> None:
        snap = rig.snap(FAULTY)
        assert snap.boot_state == 'error', (stage, snap.boot_state, snap.boot_message)
        for word in words:
            assert word in snap.boot_message, (stage, word, snap.boot_message)
        assert not snap.configured and snap.nmt_state is not cp.NmtState.OPERATIONAL
        assert rig.sim.drive(FAULTY).nmt_state is cp.NmtState.PRE_OPERATIONAL, stage
        frames = rig.frames(since)
        assert not [f for f in frames if is_nmt(f, NMT_START, FAULTY) or is_nmt(f, NMT_START, 0)]
        assert not [f for f in frames if f.arbitration_id == 0x200 + FAULTY], \
            f'{stage}: RPDO sent to a drive that is not configured'
        for node in set(NODES) - {FAULTY}:
            assert rig.snap(node).configured, (stage, node, rig.snap(node).boot_message)
        outcome = rig.master.enable(1.0)
        assert not outcome.success
        assert f'theta2 (node {FAULTY}) failed to boot' in outcome.message, outcome.message
        assert words[0] in outcome.message
        # The master runs on: SYNC continues, the others stream.
        assert rig.master.running
        rig.wait_cycles(5)

    assert_failed('start')
    if uses_bus:
        assert rig.nmt_count(NMT_RESET_COMMUNICATION, FAULTY) == 1

    # recover tries the boot again (and fails again while the fault is there).
    resets = rig.nmt_count(NMT_RESET_COMMUNICATION, FAULTY)
    outcome = rig.master.recover(5.0)
    assert not outcome.success and words[0] in outcome.message, outcome.message
    if uses_bus:
        assert rig.nmt_count(NMT_RESET_COMMUNICATION, FAULTY) == resets + 1
    assert_failed('recover with the fault present')

    if failure != 'no_boot':
        # So does the drive's next boot-up.
        boots, resets = rig.snap(FAULTY).boot_count, rig.nmt_count(NMT_RESET_COMMUNICATION,
                                                                    FAULTY)
        rig.sim.drive(FAULTY).power_cycle(0.05)
        if uses_bus:
            wait_until(lambda: rig.nmt_count(NMT_RESET_COMMUNICATION, FAULTY) > resets, 3.0,
                       'a boot after the power cycle')
        else:
            wait_until(lambda: rig.snap(FAULTY).boot_count > boots, 3.0, 'the boot-up')
        wait_until(lambda: rig.snap(FAULTY).boot_state != 'booting', 5.0, 'the boot to end')
        assert_failed('power cycle with the fault present')

    # Fault cleared: recover boots it and enables the joint.
    boots = rig.snap(FAULTY).boot_count
    clear(rig, eds)
    if failure == 'no_boot':
        # Powered on: its boot-up alone makes the bridge configure it, without recover.
        wait_until(lambda: rig.snap(FAULTY).boot_count > boots
                   and rig.snap(FAULTY).configured, 5.0, 'the powered-on drive configured')
    outcome = rig.master.recover(5.0)
    assert outcome.success, outcome.message
    snap = rig.snap(FAULTY)
    assert snap.configured and snap.enabled and 'configured over SDO' in snap.boot_message
    assert rig.sim.drive(FAULTY).nmt_state is cp.NmtState.OPERATIONAL
    assert rig.sim.drive(FAULTY).object_value(0x6060) == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION
    assert rig.sim.drive(FAULTY).object_value(0x6065) == WINDOW_COUNTS
    assert all(s.enabled for s in rig.master.drive_snapshots())

    if failure not in ('no_boot', 'file_lacks_object'):
        # Configured and enabled, it reboots with the fault back: not started again, no
        # RPDO to it after its new boot began.
        inject(rig, eds)
        resets = rig.nmt_count(NMT_RESET_COMMUNICATION, FAULTY)
        rig.sim.drive(FAULTY).power_cycle(0.05)
        wait_until(lambda: rig.nmt_count(NMT_RESET_COMMUNICATION, FAULTY) > resets, 3.0,
                   'a boot after the power cycle')
        wait_until(lambda: rig.snap(FAULTY).boot_state != 'booting', 5.0, 'the boot to end')
        since = max(i for i, f in enumerate(rig.frames())
                    if is_nmt(f, NMT_RESET_COMMUNICATION, FAULTY))
        assert_failed('reboot while enabled, with the fault back', since)
        assert rig.snap(FAULTY).dropped_out
        clear(rig, eds)

    # Fault cleared, its next boot-up (a power cycle): configured again without recover,
    # and disabled (dropped out) until recovered.
    resets = rig.nmt_count(NMT_RESET_COMMUNICATION, FAULTY)
    rig.sim.drive(FAULTY).power_cycle(0.05)
    wait_until(lambda: rig.nmt_count(NMT_RESET_COMMUNICATION, FAULTY) > resets, 3.0,
               'a boot after the power cycle')
    wait_until(lambda: rig.snap(FAULTY).configured, 5.0, 'the drive configured again')
    snap = rig.snap(FAULTY)
    assert snap.dropped_out and not snap.enable_requested, snap
    wait_until(lambda: rig.sim.drive(FAULTY).nmt_state is cp.NmtState.OPERATIONAL, 2.0,
               'NMT start after the reboot')
    assert rig.sim.drive(FAULTY).object_value(0x6060) == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION
    outcome = rig.master.recover(5.0)
    assert outcome.success, outcome.message
    assert rig.master.bus_snapshot().bad_frames['handler_error'] == 0


# ====================================================================== 3. reboot mid-operation
def test_drive_rebooted_while_moving_is_reconfigured_before_it_is_enabled(make_rig):
    rig = make_rig()
    rig.boot()
    rig.enable()
    rig.master.submit_target([2.9, 2.9, 2.9])
    wait_until(lambda: rig.sim.drive(2).true_velocity > 0.5, 3.0, 'motor 2 moving')
    boots = rig.snap(2).boot_count
    resets = rig.nmt_count(NMT_RESET_COMMUNICATION, 2)
    rig.sim.drive(2).power_cycle(0.1)
    wait_until(lambda: rig.snap(2).boot_count > boots, 3.0, 'the boot-up of motor 2')
    mark_reboot = len(rig.recorder)
    # Dropped out at once; the others go on.
    snap = rig.snap(2)
    assert snap.dropped_out and 'rebooted' in snap.dropped_out and not snap.enable_requested
    assert rig.snap(1).enabled and rig.snap(3).enabled
    wait_until(lambda: rig.snap(2).configured and rig.nmt_count(
        NMT_RESET_COMMUNICATION, 2) > resets, 5.0, 'motor 2 reconfigured')
    assert rig.sim.drive(2).object_value(0x6060) == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION
    assert rig.sim.drive(2).object_value(0x1017) == 100
    # Configured but not enabled: it still reports the drop-out until recover.
    wait_until(lambda: rig.sim.drive(2).nmt_state is cp.NmtState.OPERATIONAL
               and rig.snap(2).position_counts is not None, 2.0, 'motor 2 streaming again')
    rig.wait_cycles(5)
    snap = rig.snap(2)
    assert snap.dropped_out and not snap.enabled
    assert rig.sim.drive(2).state is not cp.Cia402State.OPERATION_ENABLED
    wait_until(rig.at_rest, 5.0, 'the joint at rest')   # the others reach their target
    stopped_at = rig.sim.drive(2).true_angle

    mark = len(rig.recorder)
    outcome = rig.master.recover(3.0)
    assert outcome.success, outcome.message
    snap = rig.snap(2)
    assert snap.enabled and not snap.dropped_out
    # Enabled from its measured position: no jump, and the first enabled RPDO after the
    # reboot came after the new NMT start.
    assert abs(rig.sim.drive(2).true_angle - stopped_at) < 1e-4
    assert abs(snap.setpoint - snap.position) < 1e-4
    frames = rig.frames(mark_reboot)
    start = next(i for i, f in enumerate(frames) if is_nmt(f, NMT_START, 2))
    enabled_rpdos = [i for i, f in enumerate(frames)
                     if f.arbitration_id == 0x202 and bytes(f.data)[0] & 0x0F == 0x0F]
    assert enabled_rpdos and enabled_rpdos[0] > start
    first = next(f for f in rig.frames(mark) if f.arbitration_id == 0x202
                 and bytes(f.data)[0] & 0x0F == 0x0F)
    assert abs(int.from_bytes(bytes(first.data)[2:6], 'little', signed=True)
               - counts(stopped_at)) <= 2
    rig.master.submit_target([2.5, 2.5, 2.5])
    wait_until(lambda: all(abs(rig.sim.drive(n).true_angle - 2.5) < 1e-3 for n in NODES),
               5.0, 'every drive at the new target')


def test_boot_superseded_by_a_reboot_ends_configured(make_rig):
    """The drive reboots while its boot waits for an SDO answer: the old boot is dropped,
    the new one configures it, and the old one's outcome never shows."""
    rig = make_rig(sdo_timeout=0.4, sdo_attempts=2)
    rig.sim.drive(2).inject_sdo_silence(0x6066)
    rig.master.start()
    wait_until(lambda: any(f.arbitration_id == 0x602 and sdo_request(f)[1] == 0x6066
                           for f in rig.frames()), 3.0, 'the boot of node 2 at 0x6066')
    assert rig.snap(2).boot_state == 'booting'
    rig.sim.drive(2).clear_sdo_faults()
    rig.sim.drive(2).reboot()
    assert rig.master.wait_for_boot(5.0), rig.snap(2).boot_message
    snap = rig.snap(2)
    assert snap.configured and 'configured over SDO' in snap.boot_message
    assert snap.boot_transfers == expected_plan(2).transfers
    rig.wait_cycles(int(0.8 / PERIOD))      # longer than the old boot's SDO time-outs
    assert rig.snap(2).configured and rig.snap(2).boot_message == snap.boot_message
    rig.enable()


def test_enable_right_after_a_reboot_waits_for_its_boot(make_rig, monkeypatch):
    """An enable that arrives between a drive's boot-up frame and the start of its boot
    must not NMT-start (and enable) the unconfigured drive: it waits for the boot."""
    rig = make_rig()
    rig.boot()
    rig.enable()
    master = rig.master
    gate, entered = threading.Event(), threading.Event()
    original = master._start_boot

    def held_boot(d: Any, reason: str) -> None:
        if reason == 'the drive rebooted' and not gate.is_set():
            entered.set()          # the boot-up is in, the boot not started yet
            gate.wait(5.0)
        original(d, reason)
    monkeypatch.setattr(master, '_start_boot', held_boot)
    mark = len(rig.recorder)
    rig.sim.drive(2).reboot()
    wait_until(entered.is_set, 3.0, 'the boot-up of node 2 handled')
    outcomes: list[Any] = []

    def enable() -> None:
        outcome = master.enable(5.0)
        # What holds when the enable answers.
        outcomes.append((outcome, rig.sim.drive(2).state, rig.sim.drive(2).mode_of_operation))
    enabling = threading.Thread(target=enable)
    enabling.start()
    rig.wait_cycles(5)              # the enable is being carried out meanwhile
    assert rig.sim.drive(2).nmt_state is cp.NmtState.PRE_OPERATIONAL, \
        'the rebooted, unconfigured drive was NMT-started'
    assert not outcomes or not outcomes[0][0].success, \
        f'enable answered while node 2 was rebooted and not configured: {outcomes}'
    gate.set()
    enabling.join(10.0)
    assert outcomes, 'enable did not answer'
    outcome, state, mode = outcomes[0]
    assert outcome.success, outcome.message
    assert state is cp.Cia402State.OPERATION_ENABLED and mode == 8
    frames = rig.frames(mark)
    reset = next(i for i, f in enumerate(frames) if is_nmt(f, NMT_RESET_COMMUNICATION, 2))
    starts = [i for i, f in enumerate(frames) if is_nmt(f, NMT_START, 2)]
    writes = [i for i, f in enumerate(frames) if f.arbitration_id == 0x602]
    assert starts and reset < writes[0] and starts[0] > writes[-1], (reset, starts)
    assert rig.snap(2).enabled and rig.snap(2).configured


# ====================================================================== 4. PDO layouts
A = ObjectAddress
REMAPPED = PdoLayout(rpdos=((A(0x6040), A(0x607A)),),
                     tpdos=((A(0x6041), A(0x6064), A(0x6077)), (A(0x606C),)))


def test_remapped_layout_streams_velocity_in_tpdo2(make_rig):
    rig = make_rig(pdo_layout=REMAPPED)
    rig.boot()
    for node in NODES:
        assert rig.snap(node).boot_transfers == expected_plan(node, REMAPPED).transfers
        assert rig.sim.drive(node).object_value(0x1A01, 1) == 0x606C_0020
        assert rig.sim.drive(node).object_value(0x1A01, 0) == 1
        assert rig.sim.drive(node).object_value(0x1801, 2) == 1
    rig.enable()
    mark = len(rig.recorder)
    rig.wait_cycles(30)
    intervals, seen = steady_cycles(rig.frames(mark))
    assert set(seen) == {cp.SYNC_COB_ID, 0x181, 0x182, 0x183, 0x281, 0x282, 0x283,
                         0x201, 0x202, 0x203}, seen
    for node in NODES:
        assert set(seen[0x180 + node]) == {8} and set(seen[0x280 + node]) == {4}
        assert abs(len(seen[0x280 + node]) - intervals) <= 2
    # The reported velocity is the drive's 0x606C (each one a value of a TPDO2 on the
    # bus), and those values integrated over the SYNC intervals give the distance the
    # motor truly moved. Compared directly with the true velocity too, loosely: the
    # drive's position loop makes it ripple within each SYNC period (0x606C is sampled at
    # the SYNC), and a late SYNC makes a report stale.
    start_angles = {n: rig.sim.drive(n).true_angle for n in NODES}
    mark = len(rig.recorder)
    target = [3.0, 2.8, 2.6]
    rig.master.submit_target(target)
    reported: dict[int, list[float]] = {n: [] for n in NODES}
    pairs: list[tuple[float, float]] = []

    def sample() -> bool:
        for snap in rig.master.drive_snapshots():
            reported[snap.node_id].append(snap.velocity)
            truth = rig.sim.drive(snap.node_id).true_velocity
            if truth > 1.0:
                pairs.append((snap.velocity, truth))
        return all(abs(rig.sim.drive(n).true_angle - t) < 1e-3 for n, t in zip(NODES, target))
    wait_until(sample, 10.0, 'the drives at the target')
    rig.wait_cycles(3)
    frames = rig.frames(mark)
    for node in NODES:
        # The k-th TPDO2 answers the k-th SYNC (a loaded simulator may answer two SYNCs
        # in one interval; at rest before the move, one off is harmless).
        values = [float(UNITS.rad_s_from_velocity_counts(
            int.from_bytes(bytes(f.data), 'little', signed=True)))
            for f in frames if f.arbitration_id == 0x280 + node]
        samples = {v for v in reported[node] if v != 0.0}
        assert samples and samples <= set(values), node
        assert 1.0 < max(values) < 2.1, (node, max(values))   # moving, never above 2 rad/s
        # (Integrating these values over the SYNC intervals is no check: on a loaded
        # machine a SYNC gap weights one sample by several periods while the drive slows
        # down; the units are checked against the true velocity below.)
        assert rig.sim.drive(node).true_angle - start_angles[node] > 0.5, node
    assert len(pairs) >= 5
    assert abs(statistics.median(v - truth for v, truth in pairs)) < 0.15, pairs
    sample = rig.master.wait_for_cycle(rig.master.bus_snapshot().sync_cycles, 1.0)
    assert sample is not None
    assert all(math.isfinite(t) for t in sample.torque_per_mille)


def test_layout_without_torque_reports_nan_torque(make_rig):
    layout = PdoLayout(rpdos=((A(0x6040), A(0x607A)),), tpdos=((A(0x6041), A(0x6064)),))
    rig = make_rig(pdo_layout=layout)
    rig.boot()
    for node in NODES:
        # TPDO2 of the factory defaults (velocity + torque) is switched off.
        assert rig.sim.drive(node).object_value(0x1801, 1) & 0x8000_0000
    mark = len(rig.recorder)
    rig.wait_cycles(20)
    intervals, seen = steady_cycles(rig.frames(mark))
    assert {0x181, 0x182, 0x183} <= set(seen) and not {0x281, 0x282, 0x283} & set(seen)
    assert set(seen[0x181]) == {6}
    sample = rig.master.wait_for_cycle(rig.master.bus_snapshot().sync_cycles, 1.0)
    assert sample is not None
    assert all(math.isnan(t) for t in sample.torque_per_mille)
    assert all(s.torque_per_mille is None for s in rig.master.drive_snapshots())
    # Velocity without 0x606C: estimated from the positions, finite (at rest: 0).
    assert all(math.isfinite(v) and abs(v) < 1e-3 for v in sample.measured_velocity)


def test_invalid_layouts_are_refused_at_construction():
    kwargs = dict(interface='virtual', channel=f'never-{uuid.uuid4().hex[:8]}',
                  bitrate=1_000_000, drives=[DriveConfig(n, UNITS) for n in NODES],
                  limits=LIMITS, sync_period=PERIOD)
    bad = PdoLayout(rpdos=((A(0x6040), A(0x607A), A(0x6060)),),
                    tpdos=((A(0x6041), A(0x6064)),))
    with pytest.raises(ValueError, match=r'RPDO object 0x6060:00'):
        BridgeMaster(pdo_layout=bad, **kwargs)
    with pytest.raises(ValueError, match=r'0x607A'):
        PdoLayout(rpdos=((A(0x6040),),), tpdos=((A(0x6041), A(0x6064)),))


# ====================================================================== 5. homing
HOME_1 = counts(2.0)            # position actual of motor 1 where it stands (method 35)
HOME_2 = counts(2.05)           # position actual of motor 2 at its home switch (method 19)
SPEED = round(0.2 * UNITS.counts_per_radian)
ACCELERATION = round(2.0 * UNITS.counts_per_radian)


def homing_rig(make_rig) -> Rig:
    config = DriveSimulatorConfig(incremental_encoder=(True, True, False),
                                  home_switch_angles=(math.nan, 2.05, math.nan))
    drives = [DriveConfig(1, UNITS, homing=HomingSettings(method=35, offset=HOME_1)),
              DriveConfig(2, UNITS, homing=HomingSettings(
                  method=19, offset=HOME_2, speed_switch=SPEED, speed_zero=SPEED // 4,
                  acceleration=ACCELERATION)),
              DriveConfig(3, UNITS)]
    return make_rig(sim_config=config, drives=drives)


def test_homing_incremental_drives(make_rig):
    rig = homing_rig(make_rig)
    rig.boot()
    wait_until(lambda: all(s.position_counts is not None for s in rig.master.drive_snapshots()),
               2.0, 'TPDO1 of every drive')
    assert rig.snap(1).position_counts == 0 == rig.snap(2).position_counts  # not homed yet
    outcome = rig.master.home_drives(5.0)
    assert not outcome.success and 'not all enabled' in outcome.message, outcome.message
    # Enabling an unhomed drive must not move it (its counts mean nothing yet), and no
    # command is taken until it is homed.
    rig.enable()
    rig.wait_cycles(20)
    for node in NODES:
        assert abs(rig.sim.drive(node).true_angle - 2.0) < 1e-4, node
        assert rig.sim.drive(node).state is cp.Cia402State.OPERATION_ENABLED
    assert [s.homed for s in rig.master.drive_snapshots()] == [False, False, True]
    with pytest.raises(ValueError, match=r'theta1 \(node 1\), theta2 \(node 2\) not homed'):
        rig.master.submit_target([2.1, 2.1, 2.1])
    outcome = rig.master.home_drives(10.0)
    assert outcome.success, outcome.message
    assert all(s.homed for s in rig.master.drive_snapshots())
    assert 'homed nodes [1, 2]' in outcome.message
    for node in (1, 2):
        drive = rig.sim.drive(node)
        assert drive.homing_attained and drive.mode_of_operation == 8, node
        assert drive.object_value(0x6060) == 8
    assert rig.sim.drive(3).mode_of_operation == 8
    # Method 35: where it stood is the home offset, exactly.
    assert rig.sim.drive(1).object_value(0x6064) == HOME_1
    assert abs(rig.sim.drive(1).true_angle - 2.0) < 1e-6
    # Method 19: stopped just past the switch; the switch edge is the home offset.
    past = rig.sim.drive(2).true_angle
    assert 2.05 < past < 2.05 + 0.02
    # (0x6064 is refreshed at the drive's last update: a few counts of settling.)
    assert abs(rig.sim.drive(2).object_value(0x6064) - counts(past)) <= 50
    wait_until(lambda: rig.snap(1).position_counts == HOME_1 and rig.snap(1).enabled
               and rig.snap(2).enabled, 2.0, 'homed positions reported, re-enabled')
    # Setpoints re-seated at the homed positions: no jump.
    rig.wait_cycles(10)
    for node, angle in ((1, 2.0), (2, past), (3, 2.0)):
        snap = rig.snap(node)
        assert abs(snap.setpoint - snap.position) < 1e-4, node
        assert abs(rig.sim.drive(node).true_angle - angle) < 1e-4, node
    # Homed: the software position limits are those of the motor limits now.
    assert rig.sim.drive(1).object_value(0x607D, 1) == counts(0.35)
    assert rig.sim.drive(2).object_value(0x607D, 2) == counts(3.05)
    # A following target is followed in the homed frame (true angles).
    target = [2.2, 2.3, 2.1]
    rig.master.submit_target(target)
    wait_until(lambda: rig.sim.drive(1).true_velocity > 0.1, 2.0, 'the joint moving')
    outcome = rig.master.home_drives(5.0)
    assert not outcome.success and 'moving' in outcome.message, outcome.message
    wait_until(lambda: all(abs(rig.sim.drive(n).true_angle - t) < 1e-3
                           for n, t in zip(NODES, target)), 5.0, 'the drives at the target')


def test_homing_error_is_reported_and_the_drive_back_in_csp(make_rig):
    """Method 19 without a search speed: the drive reports a homing error (bit 13)."""
    config = DriveSimulatorConfig(incremental_encoder=(False, True, False))
    drives = [DriveConfig(1, UNITS), DriveConfig(2, UNITS, homing=HomingSettings(method=19)),
              DriveConfig(3, UNITS)]
    rig = make_rig(sim_config=config, drives=drives)
    rig.boot()
    rig.enable()
    before = rig.sim.drive(2).true_angle
    outcome = rig.master.home_drives(5.0)
    assert not outcome.success
    assert 'theta2 (node 2)' in outcome.message and 'homing error' in outcome.message
    assert rig.sim.drive(2).mode_of_operation == cp.MODE_CYCLIC_SYNCHRONOUS_POSITION
    assert not rig.sim.drive(2).homing_attained
    # Not homed: still no software position limits.
    assert rig.sim.drive(2).object_value(0x607D, 1) == cp.INT32_MIN
    wait_until(lambda: rig.snap(2).enabled, 2.0, 'node 2 enabled again')
    rig.wait_cycles(10)
    assert abs(rig.sim.drive(2).true_angle - before) < 1e-6
    assert rig.sim.drive(2).state is cp.Cia402State.OPERATION_ENABLED


def test_homing_with_absolute_encoders_only(make_rig):
    rig = make_rig()
    rig.boot()
    rig.enable()
    outcome = rig.master.home_drives(5.0)
    assert outcome.success and 'no drive needs homing' in outcome.message, outcome.message
    assert all(rig.sim.drive(n).object_value(0x6060) == 8 for n in NODES)


# ====================================================================== node level
class NodeHarness:
    """Simulator, can_bridge node and a probe node (services, /diagnostics)."""

    def __init__(self, context: Any, sim_config: DriveSimulatorConfig | None = None,
                 overrides: dict[str, Any] | None = None) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter
        from std_srvs.srv import Trigger

        from canfield_ros.nodes.can_bridge import CanBridgeNode

        self.channel = f'boot-node-{uuid.uuid4().hex[:10]}'
        self.sim = DriveSimulator(sim_config or DriveSimulatorConfig(), interface='virtual',
                                  channel=self.channel)
        self.executor = MultiThreadedExecutor(num_threads=4, context=context)
        self.probe = rclpy.create_node('probe', namespace='/canfield', context=context)
        self.lock = threading.Lock()
        self.diagnostics: dict[str, Any] = {}
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                       10)
        self.clients = {name: self.probe.create_client(Trigger, f'can_bridge/{name}')
                        for name in ('enable', 'recover', 'home_drives')}
        self.executor.add_node(self.probe)
        self.sim.start()
        self.bridge = None
        self._context = context
        self._overrides = {'can_interface': 'virtual', 'can_channel': self.channel,
                           **(overrides or {})}
        self._parameter = Parameter
        self._bridge_class = CanBridgeNode
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)

    def start_bridge(self) -> None:
        self.bridge = self._bridge_class(
            context=self._context,
            parameter_overrides=[self._parameter(k, value=v) for k, v in self._overrides.items()])
        self.executor.add_node(self.bridge)
        self.thread.start()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=2.0)
        if self.bridge is not None:
            self.bridge.destroy_node()
        self.probe.destroy_node()
        self.sim.stop()

    def _on_diagnostics(self, msg: Any) -> None:
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name] = status

    def status(self, key: str) -> Any:
        with self.lock:
            return next((s for name, s in self.diagnostics.items()
                         if name.endswith(f': {key}')), None)

    def value(self, key: str, field: str) -> str | None:
        status = self.status(key)
        if status is None:
            return None
        return next((kv.value for kv in status.values if kv.key == field), None)

    def call(self, name: str, timeout: float = 15.0) -> Any:
        from std_srvs.srv import Trigger

        client = self.clients[name]
        assert client.wait_for_service(timeout_sec=5.0), f'service {name} not available'
        future = client.call_async(Trigger.Request())
        wait_until(future.done, timeout, f'the answer of {name}')
        return future.result()


@pytest.fixture
def node_harness(ros_context):
    harnesses: list[NodeHarness] = []

    def make(**kwargs: Any) -> NodeHarness:
        harness = NodeHarness(ros_context, **kwargs)
        harnesses.append(harness)
        return harness
    yield make
    for harness in harnesses:
        harness.close()


@pytest.mark.ros
def test_node_boot_failure_in_diagnostics_and_enable_refused(node_harness):
    from diagnostic_msgs.msg import DiagnosticStatus

    harness = node_harness()
    harness.sim.drive(2).override_identity(product_code=0xBAD)
    harness.start_bridge()
    wait_until(lambda: harness.value('motor2', 'boot') == 'error', 10.0,
               "motor2's diagnostics with boot = error")
    status = harness.status('motor2')
    assert status.level == DiagnosticStatus.ERROR
    assert 'not configured' in status.message and 'product code' in status.message
    assert '0x00000BAD' in status.message
    assert 'product code' in harness.value('motor2', 'boot message')
    wait_until(lambda: harness.value('motor1', 'boot') == 'configured'
               and harness.value('motor3', 'boot') == 'configured', 5.0, 'motors 1, 3 booted')
    assert int(harness.value('motor1', 'boot SDO transfers')) == expected_plan(1).transfers
    assert float(harness.value('motor1', 'boot time (s)')) > 0
    answer = harness.call('enable')
    assert not answer.success
    assert 'failed to boot' in answer.message and 'product code' in answer.message
    # The fault cleared, recover boots it and enables the joint.
    harness.sim.drive(2).clear_identity_override()
    answer = harness.call('recover')
    assert answer.success, answer.message
    wait_until(lambda: harness.value('motor2', 'boot') == 'configured'
               and harness.status('motor2').level == DiagnosticStatus.OK, 5.0,
               'motor2 configured and OK')


@pytest.mark.ros
def test_node_home_drives_service(node_harness):
    harness = node_harness(
        sim_config=DriveSimulatorConfig(incremental_encoder=(True, False, False)),
        overrides={'homing.method': [35, 0, 0], 'homing.offset': [HOME_1, 0, 0]})
    harness.start_bridge()
    wait_until(lambda: all(harness.value(f'motor{i}', 'boot') == 'configured'
                           for i in (1, 2, 3)), 10.0, 'every drive configured')
    answer = harness.call('home_drives')
    assert not answer.success and 'enable' in answer.message, answer.message
    answer = harness.call('enable')
    assert answer.success, answer.message
    answer = harness.call('home_drives')
    assert answer.success, answer.message
    assert 'homed nodes [1]' in answer.message
    drive = harness.sim.drive(1)
    assert drive.homing_attained and drive.mode_of_operation == 8
    assert drive.object_value(0x6064) == HOME_1
    assert abs(drive.true_angle - 2.0) < 1e-6
