"""Feed-forward in the drive path (issue 12): the simulated drive's velocity offset 0x60B1
and linear interpolation over 0x60C2, and the bridge that streams the offset and leads its
setpoints by the drive path's delay.

The first part is pure: one :class:`SimulatedDrive` fed a hand-made SYNC/RPDO sequence in
simulated time, checked against the analytic lag of a first-order position loop behind a
ramp. The second part runs a :class:`BridgeMaster` and a :class:`DriveSimulator` on a
python-can ``virtual`` bus (in-process: no traffic leaves the machine).
"""
from __future__ import annotations

import math
import struct
import time
import uuid

import can
import numpy as np
import pytest

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.canopen_protocol import Cia402State as S
from canfield_ros.fieldbus.canopen_protocol import NmtState
from canfield_ros.fieldbus.drive_model import MotorModelParameters, SimulatedDrive

NODE = 1
MASTER = 127
UNITS = cp.MotorUnits(1048576, 100.0, 1, 0.0)      # config/drives.yaml
PERIOD = 0.01                                       # SYNC period, s
TAU = MotorModelParameters().lag_time_constant      # the drive's position-loop lag, s
RAMP = 0.05                                         # rad/s
THETA0 = 2.0


def boot_settings(period: float = PERIOD) -> dd.BootSettings:
    return dd.BootSettings(
        master_node_id=MASTER, master_heartbeat_timeout_ms=300, heartbeat_period_ms=100,
        sync_period=period,
        following_error_window=round(0.1 * UNITS.counts_per_radian),
        following_error_timeout_ms=100, position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))


class CspMaster:
    """A bus master for one SimulatedDrive in simulated time: heartbeat, SYNC, TPDOs, then
    every RPDO of the boot plan (controlword, target position, velocity offset)."""

    def __init__(self, layout: dd.PdoLayout = dd.DEFAULT_PDO_LAYOUT) -> None:
        self.drive = SimulatedDrive(NODE, UNITS, initial_angle=THETA0)
        self.plan = dd.boot_plan(self.drive.object_dictionary, NODE, boot_settings(), layout)
        for write in self.plan.writes:
            self.drive.write_object(write.address.index, write.address.subindex, write.value)
        self.now = 0.0
        self.controlword = 0
        self.feedback: dict[tuple[int, int], int] = {}
        self.drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START, NODE), self.now)
        assert self.drive.nmt_state is NmtState.OPERATIONAL

    def sync(self) -> float:
        """Advance one period and send SYNC; returns the SYNC time."""
        self.now = round(self.now + PERIOD, 9)
        self.drive.poll(self.now)
        self.drive.on_frame(cp.heartbeat_cob_id(MASTER), b'\x05', self.now)
        for cob_id, data in self.drive.on_frame(cp.SYNC_COB_ID, b'', self.now):
            for tpdo in self.plan.tpdos:
                if cob_id == tpdo.cob_id(NODE):
                    self.feedback.update(zip(((a.index, a.subindex) for a in tpdo.addresses),
                                             tpdo.decode(data)))
        return self.now

    @property
    def state(self) -> S:
        return cp.state_from_statusword(self.feedback.get((0x6041, 0), 0))

    def send(self, target: int | None = None, velocity_offset: int = 0, *,
             halt: bool = False) -> None:
        """The RPDOs of this cycle (after the SYNC): they take effect at the next SYNC."""
        self.controlword = cp.controlword_toward(
            self.state, S.OPERATION_ENABLED,
            previous_controlword=self.controlword & ~cp.CW_HALT_BIT)
        if halt:
            self.controlword |= cp.CW_HALT_BIT
        values = {(0x6040, 0): self.controlword,
                  (0x607A, 0): self.feedback.get((0x6064, 0), 0) if target is None else target,
                  (0x60B1, 0): velocity_offset}
        for rpdo in self.plan.rpdos:
            self.drive.on_frame(rpdo.cob_id(NODE), rpdo.encode(
                [values[(a.index, a.subindex)] for a in rpdo.addresses]), self.now)

    def enable(self) -> None:
        for _ in range(10):
            self.sync()
            self.send()
        self.sync()
        assert self.state is S.OPERATION_ENABLED


def ramp_errors(*, lead: float, feed_forward: bool, seconds: float = 3.0,
                layout: dd.PdoLayout = dd.DEFAULT_PDO_LAYOUT) -> np.ndarray:
    """θ_true − θ_ramp(t) at every SYNC of the last second of a ramp at RAMP rad/s that
    starts at the first SYNC; the master sends at the SYNC at D the ramp at D + ``lead``
    (and its velocity as velocity offset with ``feed_forward``)."""
    master = CspMaster(layout)
    master.enable()
    start = master.now

    def ramp(t: float) -> float:
        return THETA0 + RAMP * max(0.0, t - start)

    errors = []
    for _ in range(round(seconds / PERIOD)):
        sample = master.now + lead
        offset = round(RAMP * UNITS.counts_per_radian) if feed_forward and sample > start else 0
        master.send(UNITS.counts_from_angle(ramp(sample)), offset)
        now = master.sync()
        errors.append(master.drive.true_angle - ramp(now))
    assert master.state is S.OPERATION_ENABLED
    return np.array(errors[-round(1.0 / PERIOD):])



def test_a_master_that_stops_leaves_the_motor_on_the_demand_not_running_on():
    """The velocity offset belongs to the segment it came with: a master that stops (SIGSTOP,
    SYNC lost) in mid-ramp leaves the drive holding its demand, at rest, with no torque
    against it (a motor standing off the demand by offset x tau under torque would look
    stuck to the monitor once the master is back)."""
    master = CspMaster()
    master.enable()
    start = master.now
    offset = round(RAMP * UNITS.counts_per_radian)
    for _ in range(50):
        master.send(UNITS.counts_from_angle(THETA0 + RAMP * (master.now + 2 * PERIOD - start)), offset)
        master.sync()
    last_target = UNITS.angle_from_counts(UNITS.counts_from_angle(THETA0 + RAMP * (master.now + PERIOD - start)))
    # No SYNC for 0.5 s: the drive runs on its own (poll), as it would on a bus.
    for _ in range(50):
        master.now = round(master.now + PERIOD, 9)
        master.drive.poll(master.now)
        master.drive.on_frame(cp.heartbeat_cob_id(MASTER), b'\x05', master.now)
    assert abs(master.drive.true_angle - last_target) < 1e-6
    assert abs(master.drive.true_velocity) < 1e-6
    assert abs(master.drive.object_value(0x6077)) <= 1   # torque actual, per mille

def test_velocity_offset_interpolation_and_lead_track_a_ramp_without_lag():
    # Without feed-forward (today's bridge: the ramp at the next SYNC, no velocity offset)
    # the demand, interpolated over one period, is the ramp one period late, and a
    # first-order loop lags a ramp by v·τ more: v·(τ + T) in all (1.5 mrad here).
    baseline = ramp_errors(lead=PERIOD, feed_forward=False)
    assert np.allclose(baseline, -RAMP * (TAU + PERIOD), rtol=0, atol=1e-6), baseline
    # With the velocity offset and the lead of the drive path (next SYNC + interpolation
    # period), the motor is on the ramp.
    tracked = ramp_errors(lead=2 * PERIOD, feed_forward=True)
    assert np.max(np.abs(tracked)) < 1e-6, tracked
    # A drive without 0x60B1: leading by the position loop's lag as well cancels it.
    no_offset = dd.PdoLayout.from_strings([['0x6040', '0x607A']],
                                          [['0x6041', '0x6064', '0x6077']])
    led = ramp_errors(lead=2 * PERIOD + TAU, feed_forward=False, layout=no_offset)
    assert np.max(np.abs(led)) < 1e-6, led
    # The lead alone (no offset, no lag term) leaves exactly the loop's v·τ.
    assert np.allclose(ramp_errors(lead=2 * PERIOD, feed_forward=False), -RAMP * TAU,
                       rtol=0, atol=1e-6)


def sdo(drive: SimulatedDrive, request: bytes) -> cp.SdoFrame:
    replies = [f for f in drive.on_frame(cp.sdo_rx_cob_id(NODE), request, 0.0)
               if f.cob_id == cp.sdo_tx_cob_id(NODE)]
    assert len(replies) == 1
    return cp.decode_sdo_response(replies[0].data)


def test_velocity_offset_is_an_sdo_readable_writable_mappable_integer32():
    drive = SimulatedDrive(NODE, UNITS)
    for od in (drive.object_dictionary, dd.simulated_drive_object_dictionary(NODE)):
        var = dd.variable(od, 0x60B1)
        assert (var.data_type, var.access_type, bool(var.pdo_mappable), var.default) == \
            (0x0004, 'rww', True, 0)            # INTEGER32
        demand = dd.variable(od, 0x6062)
        assert (demand.data_type, demand.access_type, bool(demand.pdo_mappable)) == \
            (0x0004, 'ro', True)
    assert sdo(drive, cp.encode_sdo_upload_request(0x60B1, 0)).data == b'\x00' * 4
    reply = sdo(drive, cp.encode_sdo_download_request(0x60B1, 0, struct.pack('<i', -834468)))
    assert reply.kind is cp.SdoKind.DOWNLOAD_RESPONSE
    assert struct.unpack('<i', sdo(drive, cp.encode_sdo_upload_request(0x60B1, 0)).data) == \
        (-834468,)
    # 0x6062 is read-only.
    assert sdo(drive, cp.encode_sdo_download_request(0x6062, 0, b'\0\0\0\0')).abort_code == \
        cp.SDO_ABORT_READ_ONLY
    # Mapped into RPDO2 by the default layout's boot plan: 32 bits of 0x60B1:00.
    master = CspMaster()
    assert master.drive.object_value(0x1601, 0) == 1
    assert master.drive.object_value(0x1601, 1) == 0x60B1_0020
    assert [m.addresses for m in master.plan.rpdos][1] == (dd.ObjectAddress(0x60B1),)
    master.enable()
    master.send(velocity_offset=1234)
    master.sync()
    assert master.drive.object_value(0x60B1) == 1234


def test_the_demand_moves_linearly_over_the_interpolation_period():
    master = CspMaster()
    master.enable()
    drive = master.drive
    held = drive.object_value(0x6064)
    assert drive.object_value(0x6062) == held
    master.send(held + 10_000)
    t0 = master.sync()                       # the target takes effect here
    assert drive.object_value(0x6062) == held
    drive.poll(t0 + PERIOD / 2)
    assert abs(drive.object_value(0x6062) - (held + 5_000)) <= 1
    drive.poll(t0 + PERIOD / 4 * 3)
    assert abs(drive.object_value(0x6062) - (held + 7_500)) <= 1
    drive.poll(t0 + PERIOD)
    assert drive.object_value(0x6062) == held + 10_000
    drive.poll(t0 + 1.5 * PERIOD)
    assert drive.object_value(0x6062) == held + 10_000
    # The period is the object's: 4 ms (value 4, index -3) puts the midpoint at 2 ms.
    drive.write_object(0x60C2, 1, 4)
    drive.write_object(0x60C2, 2, -3)
    t1 = round(t0 + 2 * PERIOD, 9)
    drive.poll(t1)
    drive.write_object(0x607A, 0, held)
    drive.poll(t1 + 0.002)
    assert abs(drive.object_value(0x6062) - (held + 5_000)) <= 1
    drive.poll(t1 + 0.004)
    assert drive.object_value(0x6062) == held


def test_a_mode_change_resets_the_demand_and_the_velocity_offset():
    master = CspMaster()
    master.enable()
    drive = master.drive
    held = drive.object_value(0x6064)
    master.send(held + 100_000, velocity_offset=50_000)
    t0 = master.sync()
    drive.poll(t0 + PERIOD / 2)
    assert drive.object_value(0x60B1) == 50_000
    drive.write_object(0x6060, 0, dd.MODE_PROFILE_POSITION)
    assert drive.object_value(0x60B1) == 0
    assert drive.object_value(0x607A) == drive.object_value(0x6064)
    drive.write_object(0x6060, 0, cp.MODE_CYCLIC_SYNCHRONOUS_POSITION)
    drive.poll(t0 + PERIOD / 2 + 1e-4)
    assert drive.object_value(0x6062) == drive.object_value(0x607A)


def test_after_a_halt_the_demand_starts_where_the_motor_stands():
    # A halt stops the motor short of the target it had; released with its actual position
    # as target (what the bridge sends on enable), the motor does not move.
    master = CspMaster()
    master.enable()
    drive = master.drive
    start = drive.object_value(0x6064)
    step = round(0.5 * PERIOD * UNITS.counts_per_radian)          # 0.5 rad/s
    for k in range(1, 31):
        master.send(start + k * step, round(0.5 * UNITS.counts_per_radian))
        master.sync()
    for _ in range(30):
        master.send(start + 40 * step, halt=True)   # a target the motor never reaches
        master.sync()
    assert abs(drive.true_velocity) < 1e-9
    standing = drive.true_angle
    assert standing < UNITS.angle_from_counts(start + 40 * step) - 0.01
    assert drive.object_value(0x6062) == drive.object_value(0x6064)
    for _ in range(20):
        master.send(drive.object_value(0x6064))
        master.sync()
        assert master.state is S.OPERATION_ENABLED
        assert abs(drive.true_angle - standing) <= 2 * UNITS.radians_per_count


# ====================================================================== the bridge
class BridgeOnVirtualBus:
    """A BridgeMaster and a DriveSimulator on one virtual channel, a recorder bus, and a
    record of each cycle's deadline and the stream time it sampled."""

    def __init__(self, **master_kwargs) -> None:
        from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig
        from canfield_ros.fieldbus.drive_simulator import DriveSimulator
        from canfield_ros.core.setpoint_stream import MotionLimits

        channel = f'ff-{uuid.uuid4().hex[:8]}'
        self.sim = DriveSimulator(interface='virtual', channel=channel).start()
        self.recorder = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
        self.master = BridgeMaster(interface='virtual', channel=channel, bitrate=1_000_000,
                                   drives=[DriveConfig(n, UNITS) for n in (1, 2, 3)],
                                   limits=MotionLimits.uniform(0.35, 3.05, 2.0, 10.0),
                                   sync_period=PERIOD, **master_kwargs)
        self.samples: list[tuple[float, float, np.ndarray]] = []   # deadline, t, velocity
        compute, stream = self.master._compute_cycle, self.master._stream
        step = stream.step
        deadlines: list[float] = []

        def record_compute(deadline):
            deadlines.append(deadline)
            return compute(deadline)

        def record_step(t):
            position, velocity = step(t)
            self.samples.append((deadlines[-1], t, np.array(velocity)))
            return position, velocity

        self.master._compute_cycle = record_compute
        stream.step = record_step
        self.master.start()
        assert self.master.wait_for_boot(5.0), [d.boot_message
                                                for d in self.master.drive_snapshots()]

    def frames(self, seconds: float) -> list[can.Message]:
        received, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.recorder.recv(0.01)
            if msg is not None:
                received.append(msg)
        return received

    def close(self) -> None:
        self.master.stop()
        self.recorder.shutdown()
        self.sim.stop()


@pytest.fixture
def bridge():
    made = []

    def make(**kwargs):
        made.append(BridgeOnVirtualBus(**kwargs))
        return made[-1]
    yield make
    for item in made:
        item.close()


def velocity_offsets(frames: list[can.Message], node: int) -> list[int]:
    out = [struct.unpack('<i', bytes(m.data))[0] for m in frames
           if m.arbitration_id == 0x300 + node]
    assert all(len(m.data) == 4 for m in frames if m.arbitration_id == 0x300 + node)
    return out


def test_rpdo2_carries_the_setpoint_velocity_and_the_stream_leads_two_periods(bridge):
    b = bridge()
    master = b.master
    assert master.feedforward and master.streams_velocity_offset
    assert master.setpoint_lead == pytest.approx(2 * PERIOD)
    while b.recorder.recv(0) is not None:
        pass
    assert master.enable(2.0).success
    master.submit_target([2.9, 1.1, 2.0])
    frames = b.frames(0.8)                   # accelerates to 2 rad/s and cruises
    for deadline, t, _ in list(b.samples):
        assert t - deadline == pytest.approx(2 * PERIOD, abs=1e-9)
    counts_per_rad = UNITS.counts_per_radian
    expected = [{round(float(v[i]) * counts_per_rad) for _, _, v in list(b.samples)} | {0}
                for i in range(3)]
    cruise = round(2.0 * counts_per_rad)
    for node, sign in ((1, 1), (2, -1)):
        offsets = velocity_offsets(frames, node)
        assert len(offsets) > 40
        assert set(offsets) <= expected[node - 1]
        assert sign * cruise in offsets           # 2 rad/s = 33.4e6 counts/s
        # Each RPDO2 goes with its RPDO1: in cruise the targets step by v·T.
        targets = [struct.unpack('<Hi', bytes(m.data))[1] for m in frames
                   if m.arbitration_id == 0x200 + node]
        steps = {b_ - a for a, b_ in zip(targets, targets[1:])}
        assert any(abs(s - sign * cruise * PERIOD) <= 1 for s in steps)
    # Motor 3 holds (the stream settles the few counts between its reset and the target).
    offsets = velocity_offsets(frames, 3)
    assert set(offsets) <= expected[2] and max(map(abs, offsets)) < 1e-4 * counts_per_rad


def test_without_feedforward_the_offset_is_zero_and_the_sample_is_the_next_sync(bridge):
    b = bridge(feedforward=False, drive_lag_time=0.02)
    master = b.master
    assert not master.streams_velocity_offset
    assert master.setpoint_lead == pytest.approx(PERIOD)
    assert master.enable(2.0).success
    master.submit_target([2.9, 1.1, 2.0])
    frames = b.frames(0.5)
    assert b.samples
    for deadline, t, _ in list(b.samples):
        assert t - deadline == pytest.approx(PERIOD, abs=1e-9)
    moving = [v for _, _, v in list(b.samples) if abs(v[0]) > 1.0]
    assert moving                             # the stream did move...
    for node in (1, 2, 3):
        offsets = velocity_offsets(frames, node)   # ... but RPDO2 (still mapped) is 0
        assert len(offsets) > 20 and set(offsets) == {0}


def test_a_drive_lag_time_leads_only_without_a_velocity_offset():
    from canfield_ros.fieldbus.bridge_master import BridgeMaster, DriveConfig
    from canfield_ros.core.setpoint_stream import MotionLimits

    without_offset = dd.PdoLayout.from_strings([['0x6040', '0x607A']],
                                               [['0x6041', '0x6064', '0x6077']])
    arguments = dict(interface='virtual', channel='unused', bitrate=1_000_000,
                     drives=[DriveConfig(n, UNITS) for n in (1, 2, 3)],
                     limits=MotionLimits.uniform(0.35, 3.05, 2.0, 10.0), sync_period=PERIOD)
    assert BridgeMaster(**arguments, drive_lag_time=0.02).setpoint_lead == \
        pytest.approx(2 * PERIOD)
    master = BridgeMaster(**arguments, drive_lag_time=0.02, pdo_layout=without_offset)
    assert not master.streams_velocity_offset
    assert master.setpoint_lead == pytest.approx(2 * PERIOD + 0.02)
    for bad in (-0.01, math.nan, True):
        with pytest.raises(ValueError, match='drive_lag_time'):
            BridgeMaster(**arguments, drive_lag_time=bad)
    with pytest.raises(ValueError, match='feedforward'):
        BridgeMaster(**arguments, feedforward=1)


def test_a_starved_simulator_catching_up_is_no_following_error():
    """The simulator process not scheduled for 150 ms in mid-slew at 1.5 rad/s: its tick
    runs first on wake-up (the motor moves on with the old target, then holds it), then the
    queued SYNCs and targets come in a burst, and the demand runs 0.2 rad ahead of the motor
    while it catches up. A real drive had each target in time: no EMCY 0x8611, no FAULT."""
    speed = 1.5
    master = CspMaster()
    master.enable()
    start = master.now
    offset = round(speed * UNITS.counts_per_radian)

    def ramp(t: float) -> float:
        return THETA0 + speed * max(0.0, t - start)

    for _ in range(20):
        master.send(UNITS.counts_from_angle(ramp(master.now + 2 * PERIOD)), offset)
        master.sync()
    # Starved: no frame handled for 150 ms; on wake-up the tick thread runs first.
    stalled_from = master.now
    master.drive.poll(stalled_from + 0.15)
    # Then the queued cycles, all at once (their RPDOs and SYNCs handled now).
    for k in range(1, 16):
        master.send(UNITS.counts_from_angle(ramp(stalled_from + k * PERIOD + 2 * PERIOD)), offset)
        master.drive.on_frame(cp.SYNC_COB_ID, b'', stalled_from + 0.15)
    master.now = round(stalled_from + 0.15, 9)
    for _ in range(60):
        master.send(UNITS.counts_from_angle(ramp(master.now + 2 * PERIOD)), offset)
        master.sync()
        assert master.state is S.OPERATION_ENABLED, f'the drive faulted: 0x{master.drive.object_value(0x603F):04X}'
    assert abs(master.drive.true_angle - ramp(master.now)) < 1e-3
