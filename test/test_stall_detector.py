"""Stall detector (pure): synthetic per-SYNC streams from the real setpoint stream and the
simulator's own drives (drive_model.SimulatedDrive: its lag, acceleration limit and torque
law), driven over RPDO1 and SYNC as the bridge drives them."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canfield_ros.fieldbus import canopen_protocol as cp
from canfield_ros.fieldbus import drive_description as dd
from canfield_ros.fieldbus.drive_model import MotorModelParameters, SimulatedDrive
from canfield_ros.core.setpoint_stream import MotionLimits, SetpointStream
from canfield_ros.core.stall_detector import (DriveFaultKind, DriveReport, FeedbackSample,
                                         StallCause, StallDetector, StallThresholds,
                                         drive_report_from_values)

PERIOD = 0.01            # 100 Hz SYNC
RATED_TORQUE = 2.0       # N m per 1000 per mille (config/drives.yaml)
LOWER, UPPER = 0.35, 3.05
DETECTION_TARGET = 0.05  # s after onset (issue 5)
UNITS = cp.MotorUnits(4096, 100.0, 1, 0.0)
MASTER = 127
# The drive's own monitors are off: what the detector sees comes from the motor alone, and
# a test says when the drive faults (``enabled = False``).
BOOT_SETTINGS = dd.BootSettings(master_node_id=MASTER, master_heartbeat_timeout_ms=0,
                                heartbeat_period_ms=0, sync_period=PERIOD,
                                following_error_window=0xFFFFFFFF,
                                following_error_timeout_ms=0,
                                position_limits_counts=(cp.INT32_MIN, cp.INT32_MAX))


@functools.lru_cache(maxsize=None)
def _dictionary_and_plan(node: int):
    """The simulated drive's object dictionary and the bridge's boot plan for it (both
    read-only here: parsed once, shared by every axis of that node)."""
    od = dd.load_object_dictionary('', node)
    return od, dd.boot_plan(od, node, BOOT_SETTINGS)


class DriveAxis:
    """One axis: a simulated drive (drive_model.SimulatedDrive) booted with the bridge's
    boot plan and enabled in cyclic synchronous position mode.

    The test's switches act on the drive as the real causes would: ``blocked`` and
    ``blockage_angle`` are silent mechanical blockages (``inject_blockage``), ``halted``
    is controlword bit 8, ``enabled = False`` a disabled (faulted) drive: no torque.
    """

    def __init__(self, node: int, theta: float) -> None:
        self.node = node
        od, plan = _dictionary_and_plan(node)
        self.drive = SimulatedDrive(node, UNITS, MotorModelParameters(), od=od, initial_angle=theta)
        for write in plan.writes:
            self.drive.write_object(write.address.index, write.address.subindex, write.value)
        self.drive.on_frame(cp.NMT_COB_ID, cp.encode_nmt(cp.NmtCommand.START, node), 0.0)
        self._halted = False
        self.controlword = 0
        self._enable()
        assert self.drive.state is cp.Cia402State.OPERATION_ENABLED

    def _enable(self) -> None:
        for _ in range(6):
            state = self.drive.state
            if state is cp.Cia402State.OPERATION_ENABLED:
                break
            self.controlword = cp.controlword_toward(state, previous_controlword=self.controlword)
            self.drive.write_object(0x6040, 0, self.controlword)

    def sync(self, target: float, now: float) -> tuple[float, float, float]:
        """RPDO1 (controlword, ``target`` rad) then SYNC at ``now``; the drive's position
        (rad), velocity (rad/s) and torque (N m) at that SYNC."""
        controlword = self.controlword | (cp.CW_HALT_BIT if self._halted else 0)
        self.drive.on_frame(cp.rpdo1_cob_id(self.node),
                            cp.encode_rpdo1(controlword, UNITS.counts_from_angle(target)), now)
        self.drive.on_sync(now)
        torque = self.drive.object_value(0x6077) * RATED_TORQUE / 1000
        return self.theta, self.velocity, torque

    @property
    def theta(self) -> float:
        return self.drive.true_angle

    @property
    def velocity(self) -> float:
        return self.drive.true_velocity

    @property
    def blocked(self) -> bool:
        return self.drive.blocked

    @blocked.setter
    def blocked(self, value: bool) -> None:
        if value:
            self.drive.inject_blockage(None, reported=False)
        else:
            self.drive.clear_blockage()

    @property
    def blockage_angle(self) -> float | None:
        raise AttributeError('write-only')

    @blockage_angle.setter
    def blockage_angle(self, angle: float) -> None:
        self.drive.inject_blockage(angle, reported=False)

    @property
    def halted(self) -> bool:
        return self._halted

    @halted.setter
    def halted(self, value: bool) -> None:
        self._halted = value

    @property
    def enabled(self) -> bool:
        return self.drive.state is cp.Cia402State.OPERATION_ENABLED

    @enabled.setter
    def enabled(self, value: bool) -> None:
        if value:
            self._enable()
        else:
            self.controlword = cp.CW_SHUTDOWN
            self.drive.write_object(0x6040, 0, self.controlword)


class Rig:
    """Setpoint stream + three motor models, sampled like the bridge publishes them.

    A cycle's sample pairs the position measured at the previous SYNC (the TPDO the
    bridge has when it computes the cycle) with the setpoint it streams for the next.
    """

    def __init__(self, start=(2.0, 2.0, 2.0), max_velocity=2.0, max_acceleration=10.0,
                 report_effort=True):
        self.stream = SetpointStream(MotionLimits([LOWER] * 3, [UPPER] * 3,
                                                  [max_velocity] * 3,
                                                  [max_acceleration] * 3), PERIOD)
        self.stream.reset(np.array(start, dtype=float))
        self.motors = [DriveAxis(node, a) for node, a in enumerate(start, start=1)]
        self.target = np.array(start, dtype=float)  # what the drives work on now
        self.previous = [(m.theta, m.velocity, 0.0) for m in self.motors]
        self.t = 0.0
        self.report_effort = report_effort
        self.detector = StallDetector()
        self.stalls = []

    def cycle(self) -> FeedbackSample:
        setpoint, _ = self.stream.step(self.t + PERIOD)
        measured = self.previous
        sample = FeedbackSample.from_arrays(
            self.t, [m[0] for m in measured], [m[1] for m in measured], setpoint,
            [m[2] for m in measured] if self.report_effort else None)
        # The drives work on the setpoint of the cycle before from this SYNC on.
        self.previous = [m.sync(self.target[i], self.t) for i, m in enumerate(self.motors)]
        self.target = setpoint.copy()
        self.t += PERIOD
        return sample

    def run(self, seconds: float, feed: bool = True) -> None:
        for _ in range(int(round(seconds / PERIOD))):
            sample = self.cycle()
            if feed:
                self.stalls += self.detector.update_feedback(sample)

    def run_until_reached(self, timeout: float = 5.0) -> None:
        goal = self.stream.goal_position
        end = self.t + timeout
        while self.t < end:
            self.run(PERIOD)
            if np.allclose([m.theta for m in self.motors], goal, atol=1e-3) and \
                    all(abs(m.velocity) < 1e-3 for m in self.motors):
                return


angles = st.floats(LOWER + 0.1, UPPER - 0.1)
motors = st.sampled_from([1, 2, 3])


# ---------------------------------------------------------------------- thresholds
def test_thresholds_validate_and_name_the_bad_value():
    with pytest.raises(ValueError, match='following_error_window'):
        StallThresholds(following_error_window=-0.1)
    with pytest.raises(ValueError, match='stall_velocity'):
        StallThresholds(stall_velocity=math.nan)
    with pytest.raises(ValueError, match='torque_timeout'):
        StallThresholds(torque_timeout='0.1')
    with pytest.raises(ValueError, match='following_error_min_effort'):
        StallThresholds(following_error_min_effort=5.0, stall_effort=4.0)
    with pytest.raises(ValueError, match='unknown'):
        StallThresholds().updated(window=0.1)
    # Issue 11, item 6: in range, but faster than the heartbeats and the feedback the
    # detector watches (instant false alarms, or no evidence ever).
    with pytest.raises(ValueError, match=r'heartbeat_timeout = 0.001 s must be at least '
                                         r'twice .* drive_heartbeat_period = 0.1 s'):
        StallThresholds(heartbeat_timeout=0.001)
    with pytest.raises(ValueError, match='heartbeat_timeout'):
        StallThresholds().updated(drive_heartbeat_period=0.2)
    with pytest.raises(ValueError, match=r'max_sample_gap = 0.015 s must be at least twice'):
        StallThresholds(max_sample_gap=0.015)
    for name in ('torque_timeout', 'following_error_timeout'):
        with pytest.raises(ValueError, match=f'{name} = 0.0 s must be at least the bridge'):
            StallThresholds(**{name: 0.0})
    assert StallThresholds(torque_timeout=0.01, feedback_period=0.01).torque_timeout == 0.01
    assert StallThresholds().updated(stall_velocity=0.1).stall_velocity == 0.1


def test_feedback_sample_needs_three_values():
    with pytest.raises(ValueError, match='setpoint'):
        FeedbackSample.from_arrays(0.0, [1, 2, 3], [0, 0, 0], [1, 2])
    with pytest.raises(ValueError, match='time'):
        FeedbackSample.from_arrays(math.inf, [1, 2, 3], [0, 0, 0], [1, 2, 3])
    with pytest.raises(ValueError, match='motor'):
        StallDetector().update_drive_report(4, DriveReport(), 0.0)


# ---------------------------------------------------------------------- drive reports
BRIDGE_VALUES = {
    'joint': 'theta2', 'NMT state': 'OPERATIONAL', 'CiA 402 state': 'OPERATION_ENABLED',
    'statusword': '0x1237', 'controlword': '0x000F', 'enable requested': 'true',
    'last EMCY': 'none', 'following error (rad)': '0.000100', 'heartbeat age (s)': '0.042',
    'position (rad)': '1.234500', 'velocity (rad/s)': '0.000000',
}


def test_drive_report_parses_the_bridge_values():
    report = drive_report_from_values(BRIDGE_VALUES)
    assert report == DriveReport('OPERATION_ENABLED', 0x1237, 0x000F, None, False, 0.042,
                                 1.2345, enable_requested=True)
    assert not report.faulted and not report.halted and not report.following_error_bit
    assert report.fault() is None and report.drive_fault(0.35) is None
    blocked = drive_report_from_values({**BRIDGE_VALUES, 'CiA 402 state': 'FAULT',
                                        'last EMCY': '0x7121 motor blocked'})
    assert blocked.emcy_code == 0x7121 and blocked.emcy_active and blocked.blocking_emcy
    assert blocked.fault() == (StallCause.EMCY, 'EMCY 0x7121 motor blocked')
    cleared = drive_report_from_values({**BRIDGE_VALUES,
                                        'last EMCY': '0x7121 motor blocked (cleared)'})
    assert cleared.emcy_code == 0x7121 and not cleared.emcy_active
    assert cleared.fault() is None and cleared.drive_fault(0.35) is None
    never = drive_report_from_values({**BRIDGE_VALUES, 'heartbeat age (s)': 'never',
                                      'statusword': '-', 'controlword': 'garbage'})
    assert never.heartbeat_age == math.inf and never.statusword is None
    assert never.controlword is None and never.fault() is None
    rebooted = drive_report_from_values({**BRIDGE_VALUES, 'boot-ups seen': '2',
                                         'dropped out': 'rebooted while enabled'})
    assert rebooted.boot_count == 2 and rebooted.dropped_out == 'rebooted while enabled'
    assert drive_report_from_values({**BRIDGE_VALUES, 'dropped out': 'no'}).dropped_out == ''
    assert drive_report_from_values({}) == DriveReport()


@pytest.mark.parametrize('values, kind, words', [
    # Issue 11, item 2: the drives fault on a lost master heartbeat; no stuck motor.
    ({'CiA 402 state': 'FAULT', 'last EMCY': '0x8130 heartbeat'}, DriveFaultKind.COMMUNICATION,
     'EMCY 0x8130'),
    ({'CiA 402 state': 'FAULT'}, DriveFaultKind.DRIVE_FAULT, 'no EMCY received'),
    ({'CiA 402 state': 'FAULT_REACTION_ACTIVE'}, DriveFaultKind.DRIVE_FAULT,
     'FAULT_REACTION_ACTIVE'),
    ({'CiA 402 state': 'FAULT', 'last EMCY': '0x8611 following error'},
     DriveFaultKind.DRIVE_FAULT, 'EMCY 0x8611'),
    ({'last EMCY': '0x8611 following error'}, DriveFaultKind.DRIVE_FAULT, 'active EMCY 0x8611'),
    ({'last EMCY': '0x8140 recovered from bus-off'}, DriveFaultKind.COMMUNICATION, '0x8140'),
    ({'statusword': '0x2237'}, DriveFaultKind.DRIVE_FAULT, 'statusword bit 13'),
    ({'heartbeat age (s)': '0.500'}, DriveFaultKind.COMMUNICATION, 'heartbeat lost'),
    # Issue 11, item 3: a quick reboot drops the drive out of control in the bridge.
    ({'CiA 402 state': 'unknown', 'enable requested': 'false', 'boot-ups seen': '1',
      'dropped out': 'rebooted while enabled (power loss?): call recover'},
     DriveFaultKind.REBOOT, 'rebooted while enabled'),
    ({'CiA 402 state': 'SWITCH_ON_DISABLED', 'enable requested': 'false',
      'dropped out': 'left OPERATION ENABLED (SWITCH_ON_DISABLED): call recover'},
     DriveFaultKind.DRIVE_FAULT, 'dropped out of operation'),
])
def test_each_drive_fault_kind_is_a_drive_fault_not_a_stuck_motor(values, kind, words):
    report = drive_report_from_values({**BRIDGE_VALUES, **values})
    assert report.fault() is None
    detector = StallDetector()
    # The bridge's feedback has run for longer than the heartbeat time-out: its heartbeat
    # ages count.
    for k in range(100):
        detector.update_feedback(FeedbackSample.from_arrays(9.0 + k * PERIOD, [1.0, 1.5, 2.0],
                                                            [0, 0, 0], [1.0, 1.5, 2.0],
                                                            [0, 0, 0]))
    assert detector.update_drive_report(2, report, 10.0) == []
    assert detector.stalls == ()
    (fault,) = detector.drive_faults
    assert (fault.motor, fault.kind, fault.since) == (2, kind, 10.0)
    assert words in fault.description
    assert detector.evidence(2) == f'{kind.value}: {fault.description}'
    # Held while the reports show it (since the first), cleared by a healthy report.
    detector.update_drive_report(2, report, 10.1)
    assert detector.drive_fault(2).since == 10.0
    detector.update_drive_report(2, drive_report_from_values(BRIDGE_VALUES), 10.2)
    assert detector.drive_faults == () and detector.evidence(2) is None


def test_a_reported_blockage_is_a_stuck_motor():
    report = drive_report_from_values({**BRIDGE_VALUES, 'CiA 402 state': 'FAULT',
                                       'last EMCY': '0x7121 motor blocked'})
    detector = StallDetector()
    detector.update_feedback(FeedbackSample.from_arrays(9.99, [1.0, 1.5, 2.0], [0, 0, 0],
                                                        [1.0, 1.5, 2.0], [0, 0, 0]))
    assert report.drive_fault(0.35) is None  # never a drive fault meanwhile (a hold)
    (stall,) = detector.update_drive_report(2, report, 10.0)
    assert stall.motor == 2 and stall.cause is StallCause.EMCY and stall.angle == 1.5
    assert stall.detected == 10.0 and stall.onset == 10.0  # at rest since start-up
    assert detector.drive_faults == ()
    assert detector.update_drive_report(2, report, 10.1) == []  # latched once


def test_report_overtaking_the_feedback_latches_at_standstill():
    detector = StallDetector()
    moving = dict(position=[1.00, 2.0, 2.0], velocity=[2.0, 0, 0], setpoint=[1.04, 2.0, 2.0])
    assert detector.update_feedback(FeedbackSample.from_arrays(0.0, **moving)) == []
    report = DriveReport('FAULT', emcy_code=0x7121, emcy_active=True, heartbeat_age=0.05)
    assert detector.update_drive_report(1, report, 0.005) == []
    assert detector.update_drive_report(1, report, 0.008) == []  # repeated: still waiting
    stopped = dict(position=[1.02, 2.0, 2.0], velocity=[0, 0, 0], setpoint=[1.02, 2.0, 2.0])
    (stall,) = detector.update_feedback(FeedbackSample.from_arrays(0.01, **stopped))
    assert stall.angle == 1.02 and stall.cause is StallCause.EMCY
    assert stall.onset == 0.005 and stall.detected == 0.01
    # A drive still moving long after it reported (braking, or a bad report): latched anyway.
    detector = StallDetector()
    detector.update_feedback(FeedbackSample.from_arrays(0.0, **moving))
    assert detector.update_drive_report(1, report, 0.005) == []
    stalls = []
    for k in range(1, 60):
        stalls += detector.update_feedback(FeedbackSample.from_arrays(k * PERIOD, **moving))
    assert [s.detected for s in stalls] == [pytest.approx(0.51)]


def feed(detector: StallDetector, start: float, end: float) -> None:
    """Feedback every SYNC period from ``start`` to ``end`` (s), at rest."""
    for k in range(int(round((end - start) / PERIOD)) + 1):
        detector.update_feedback(FeedbackSample.from_arrays(
            start + k * PERIOD, [1.0, 1.5, 2.0], [0, 0, 0], [1.0, 1.5, 2.0], [0, 0, 0]))


def test_heartbeat_never_heard_and_fresh_are_not_faults():
    detector = StallDetector()
    feed(detector, 0.0, 1.2)
    detector.update_drive_report(1, DriveReport(heartbeat_age=math.inf), 1.0)
    detector.update_drive_report(1, DriveReport(heartbeat_age=0.3), 1.1)
    assert detector.drive_faults == ()
    detector.update_drive_report(1, DriveReport(heartbeat_age=0.36), 1.2)
    assert detector.drive_fault(1).kind is DriveFaultKind.COMMUNICATION
    assert detector.stalls == ()


@pytest.mark.parametrize('stall', [0.3, 0.9])
def test_a_stalled_bridge_is_no_evidence_against_its_drives(stall):
    """Issue 11, item 1: while the bridge is stalled its heartbeat ages grow for every
    drive; they count only after its feedback has run without a gap for the time-out."""
    detector = StallDetector()
    feed(detector, 0.0, 2.0)
    # The bridge stops at 2.0 s and resumes: its first report has every age grown.
    resumed = 2.0 + stall
    for motor in (1, 2, 3):
        detector.update_drive_report(motor, DriveReport('OPERATION_ENABLED',
                                                        heartbeat_age=stall + 0.05), resumed)
    assert detector.drive_faults == () and detector.stalls == ()
    feed(detector, resumed, resumed + 0.2)
    for motor in (1, 2, 3):  # the queue not yet drained: still old ages
        detector.update_drive_report(motor, DriveReport('OPERATION_ENABLED',
                                                        heartbeat_age=stall), resumed + 0.2)
    assert detector.drive_faults == ()
    # A drive that is really silent is reported once the bridge has run long enough.
    feed(detector, resumed + 0.2, resumed + 0.5)
    detector.update_drive_report(2, DriveReport('OPERATION_ENABLED', heartbeat_age=0.5),
                                 resumed + 0.5)
    assert [f.motor for f in detector.drive_faults] == [2]
    assert detector.stalls == ()


def test_the_bridges_own_lateness_discounts_its_heartbeat_ages():
    detector = StallDetector()
    feed(detector, 0.0, 2.0)
    assert detector.heartbeat_trusted(2.0)
    detector.note_bridge_lateness(0.1, 2.0)  # within observer_gap: nothing to discount
    assert detector.heartbeat_trusted(2.0)
    detector.note_bridge_lateness(0.45, 2.0)  # its SYNC thread woke 0.45 s late
    detector.update_drive_report(1, DriveReport('OPERATION_ENABLED', heartbeat_age=0.5), 2.0)
    assert detector.drive_faults == ()
    feed(detector, 2.0, 2.4)
    detector.update_drive_report(1, DriveReport('OPERATION_ENABLED', heartbeat_age=0.9), 2.4)
    assert [f.motor for f in detector.drive_faults] == [1]
    detector.note_bridge_lateness(math.nan, 2.4)  # 'never' or unreadable: ignored
    assert detector.heartbeat_trusted(2.4)


def test_a_report_without_current_feedback_does_not_count_its_heartbeat():
    detector = StallDetector()
    detector.update_drive_report(1, DriveReport('OPERATION_ENABLED', heartbeat_age=5.0), 1.0)
    assert detector.drive_faults == ()  # nothing seen of the bridge's feedback yet
    feed(detector, 1.0, 2.0)
    detector.update_drive_report(1, DriveReport('OPERATION_ENABLED', heartbeat_age=5.0), 2.5)
    assert detector.drive_faults == ()  # the feedback stopped 0.5 s before the report
    assert detector.heartbeat_trusted(2.0) and not detector.heartbeat_trusted(2.5)
    detector.restart_evidence()  # the observer's own stall
    assert not detector.heartbeat_trusted(2.0)


FOLLOWING_ERROR_FAULT = DriveReport('FAULT', emcy_code=0x8611, emcy_active=True,
                                    heartbeat_age=0.05)


def test_a_following_error_report_right_after_mechanical_evidence_is_a_stuck_motor():
    """A silent blockage mid-slew whose run of evidence an observer's stall cut short
    (restart_evidence) before its time-out; the drive then faults on its own following
    error: that is the blockage, a stuck motor (not only a drive fault)."""
    rig = Rig()
    rig.stream.set_target([3.0, 2.0, 2.0])
    rig.run(0.3)
    rig.motors[0].blocked = True
    for _ in range(20):  # up to the first sample of evidence: standstill, off, pushing
        rig.run(PERIOD)
        if rig.detector.evidence(1) is not None:
            break
    assert rig.detector.evidence(1) is not None and rig.stalls == []
    rig.detector.restart_evidence(0.3)  # the monitor was stalled
    rig.motors[0].enabled = False  # the drive faults: no torque, setpoint slaved
    rig.run(0.05)
    (stall,) = rig.detector.update_drive_report(1, FOLLOWING_ERROR_FAULT, rig.t)
    assert stall.motor == 1 and stall.cause is StallCause.EMCY
    assert 'EMCY 0x8611 following error after' in stall.description
    assert stall.angle == pytest.approx(rig.motors[0].theta)
    assert rig.detector.drive_faults == ()


def test_a_following_error_report_without_mechanical_evidence_is_a_drive_fault():
    rig = Rig()
    rig.stream.set_target([3.0, 2.0, 2.0])
    rig.run(0.3)  # a healthy slew: no evidence ever
    assert rig.detector.update_drive_report(1, FOLLOWING_ERROR_FAULT, rig.t) == []
    assert rig.detector.drive_fault(1).kind is DriveFaultKind.DRIVE_FAULT
    # Evidence older than REPORT_ONSET_LOOKBACK does not count either.
    rig = Rig()
    rig.stream.set_target([3.0, 2.0, 2.0])
    rig.run(0.3)
    rig.motors[0].blocked = True
    for _ in range(20):
        rig.run(PERIOD)
        if rig.detector.evidence(1) is not None:
            break
    rig.detector.restart_evidence(0.3)
    rig.motors[0].enabled = False
    rig.run(0.4)
    assert rig.detector.update_drive_report(1, FOLLOWING_ERROR_FAULT, rig.t) == []
    assert rig.detector.stalls == () and rig.detector.drive_fault(1) is not None


def test_report_onset_is_the_standstill_that_began_just_before():
    rig = Rig()
    rig.stream.set_target([3.0, 2.0, 2.0])
    rig.run(0.3)
    rig.motors[0].blocked = True  # jammed; the drive faults: no torque, setpoint slaved
    rig.motors[0].enabled = False
    jam = rig.t
    rig.run(0.08)
    (stall,) = rig.detector.update_drive_report(
        1, DriveReport('FAULT', emcy_code=0x7121, emcy_active=True, heartbeat_age=0.05), rig.t)
    assert stall.cause is StallCause.EMCY
    assert jam <= stall.onset <= jam + 2 * PERIOD + 1e-9
    assert stall.angle == pytest.approx(rig.motors[0].theta)


# ---------------------------------------------------------------------- blockages
@settings(max_examples=60)
@given(motor=motors, start=angles, target=angles, fraction=st.floats(0.15, 0.85))
def test_silent_blockage_during_a_slew_is_detected_within_target(motor, start, target,
                                                                 fraction):
    if abs(target - start) < 0.3:
        target = start + 0.5 if start < 1.7 else start - 0.5
    begin = [2.0, 2.0, 2.0]
    begin[motor - 1] = start
    rig = Rig(start=begin)
    goal = list(begin)
    goal[motor - 1] = target
    rig.stream.set_target(goal)
    # Block it somewhere along the way (a silent blockage: torque saturates).
    rig.motors[motor - 1].blockage_angle = start + fraction * (target - start)
    while not rig.motors[motor - 1].blocked and rig.t < 5.0:
        rig.run(PERIOD)
    jam = rig.t - PERIOD  # blocked during the last cycle
    rig.run(0.2)
    assert [s.motor for s in rig.stalls] == [motor]
    stall = rig.stalls[0]
    assert stall.cause in (StallCause.TORQUE, StallCause.FOLLOWING_ERROR)
    assert stall.detected - jam <= DETECTION_TARGET + 1e-9
    assert stall.angle == pytest.approx(rig.motors[motor - 1].theta, abs=1e-9)
    assert stall.onset <= stall.detected


@settings(max_examples=40)
@given(motor=motors, start=angles, direction=st.sampled_from([-1.0, 1.0]))
def test_blockage_without_torque_feedback_is_detected_by_following_error(motor, start,
                                                                         direction):
    begin = [2.0, 2.0, 2.0]
    begin[motor - 1] = start
    rig = Rig(start=begin, report_effort=False)
    rig.run(0.1)
    rig.motors[motor - 1].blocked = True
    jam = rig.t
    goal = list(begin)
    moved = start + direction
    goal[motor - 1] = moved if LOWER < moved < UPPER else start - direction
    rig.stream.set_target(goal)
    rig.run(0.6)
    assert [s.motor for s in rig.stalls] == [motor]
    stall = rig.stalls[0]
    assert stall.cause is StallCause.FOLLOWING_ERROR
    assert 'following error' in stall.description and 'zero velocity' in stall.description
    # The setpoint needs time to move more than the window away from a blockage that
    # starts before the motion; after that, the time-out.
    window = StallThresholds().following_error_window
    assert stall.onset - jam <= math.sqrt(2 * window / 10.0) + 3 * PERIOD
    assert stall.detected - stall.onset == pytest.approx(
        StallThresholds().following_error_timeout, abs=1e-6)


@settings(max_examples=30)
@given(motor=motors, angle=angles)
def test_silent_blockage_at_rest_is_detected_by_saturated_torque(motor, angle):
    begin = [2.0, 2.0, 2.0]
    begin[motor - 1] = angle
    rig = Rig(start=begin)
    rig.run(0.3)
    assert rig.stalls == []
    rig.motors[motor - 1].blocked = True
    onset = rig.t
    rig.run(0.1)
    (stall,) = rig.stalls
    assert stall.motor == motor and stall.cause is StallCause.TORQUE
    # At rest on its target, which the bus carries in whole counts.
    assert stall.angle == pytest.approx(UNITS.angle_from_counts(UNITS.counts_from_angle(angle)))
    assert stall.detected - onset <= DETECTION_TARGET
    assert 'torque saturated' in stall.description


def test_two_blocked_motors_are_both_latched_and_clear_rearms():
    rig = Rig()
    rig.motors[0].blocked = rig.motors[2].blocked = True
    rig.run(0.2)
    assert sorted(s.motor for s in rig.stalls) == [1, 3]
    assert [s.motor for s in rig.detector.stalls] == [1, 3]
    assert rig.detector.evidence(1).startswith('torque saturated')
    assert rig.detector.evidence(2) is None
    rig.detector.clear([1])
    assert [s.motor for s in rig.detector.stalls] == [3]
    rig.stalls.clear()
    rig.run(0.1)  # still blocked: latched again
    assert [s.motor for s in rig.stalls] == [1]
    rig.motors[0].blocked = False
    rig.detector.clear()
    rig.stalls.clear()
    rig.run(0.1)
    assert [s.motor for s in rig.stalls] == [3]


# ---------------------------------------------------------------------- no false alarms
@settings(max_examples=200)
@given(start=st.lists(angles, min_size=3, max_size=3),
       target=st.lists(angles, min_size=3, max_size=3),
       retarget=st.one_of(st.none(), st.tuples(st.floats(0.05, 1.0),
                                               st.lists(angles, min_size=3, max_size=3))))
def test_random_full_speed_slews_raise_no_alarm(start, target, retarget):
    rig = Rig(start=start)
    rig.stream.set_target(target)
    if retarget is not None:  # a new goal mid-slew: reversals at full speed
        rig.run(retarget[0])
        rig.stream.set_target(retarget[1])
    rig.run_until_reached()
    rig.run(0.2)
    assert rig.stalls == []


def test_200_back_to_back_full_speed_slews_raise_no_alarm():
    rng = np.random.default_rng(5)
    rig = Rig(start=rng.uniform(LOWER, UPPER, 3))
    peak_error = 0.0
    for _ in range(200):
        rig.stream.set_target(rng.uniform(LOWER, UPPER, 3))
        for _ in range(int(rng.uniform(0.05, 1.5) / PERIOD)):
            sample = rig.cycle()
            rig.stalls += rig.detector.update_feedback(sample)
            peak_error = max(peak_error, float(np.max(np.abs(sample.setpoint
                                                              - sample.position))))
    assert rig.stalls == []
    # The slews did lag by more than the window: only the velocity tells them apart.
    assert peak_error > StallThresholds().following_error_window


def test_start_up_enable_and_recovery_raise_no_alarm():
    rig = Rig()
    detector = rig.detector
    nan = [math.nan] * 3
    # Start-up: nothing reported yet, then drives disabled (setpoint slaved, no torque).
    for k in range(5):
        assert detector.update_feedback(FeedbackSample.from_arrays(
            k * PERIOD, nan, nan, nan)) == []
    for motor in rig.motors:
        motor.enabled = False
    rig.t = 0.05
    rig.run(0.2)
    # Enable: the stream restarts from the measured position and moves off.
    for motor in rig.motors:
        motor.enabled = True
    rig.stream.reset([m.theta for m in rig.motors])
    rig.stream.set_target([3.0, 0.5, 1.0])
    rig.run(0.5)
    # Recovery after a silent blockage: the bridge restarts the motor from where it is.
    rig.motors[1].blocked = True
    rig.run(0.3)
    assert [s.motor for s in rig.stalls] == [2]
    rig.motors[1].blocked = False
    rig.stream.reset([m.theta for m in rig.motors])
    rig.run(0.1)
    assert detector.evidence(2) is None  # what clear_fault checks first
    detector.clear()
    rig.stalls.clear()
    rig.stream.set_target([1.0, 2.5, 2.0])
    rig.run_until_reached()
    assert rig.stalls == []


def test_samples_after_a_gap_restart_the_evidence():
    detector = StallDetector()
    stuck = dict(position=[1.0, 1.0, 1.0], velocity=[0, 0, 0], setpoint=[1.2, 1.0, 1.0],
                 effort=[1.0, 0.0, 0.0])
    assert detector.update_feedback(FeedbackSample.from_arrays(0.0, **stuck)) == []
    assert detector.update_feedback(FeedbackSample.from_arrays(0.02, **stuck)) == []
    # 0.1 s without feedback: the evidence starts again from here.
    assert detector.update_feedback(FeedbackSample.from_arrays(0.12, **stuck)) == []
    assert detector.update_feedback(FeedbackSample.from_arrays(0.13, **stuck)) == []
    assert detector.update_feedback(FeedbackSample.from_arrays(0.14, **stuck)) == []
    (stall,) = detector.update_feedback(FeedbackSample.from_arrays(0.15, **stuck))
    assert stall.onset == pytest.approx(0.12) and stall.cause is StallCause.FOLLOWING_ERROR


@pytest.mark.parametrize('report_halt', [False, True])
def test_halt_during_a_full_speed_slew_raises_no_alarm(report_halt):
    rig = Rig(start=[0.5, 3.0, 1.0])
    rig.stream.set_target([3.0, 0.5, 2.5])
    rig.run(0.5)
    assert all(abs(m.velocity) > 1.5 for m in rig.motors[:2])
    # Halt: the drives brake at their own (larger) deceleration, the setpoint at the
    # stream's, so the setpoint ends up past the motor -- at rest, without torque.
    rig.stream.halt()
    for motor in rig.motors:
        motor.halted = True
    halted_report = DriveReport('OPERATION_ENABLED', controlword=0x010F, heartbeat_age=0.05)
    for step in range(100):
        rig.run(PERIOD)
        if report_halt and step == 10:  # the bridge reports the halt bit 0.1 s later
            for motor in (1, 2, 3):
                rig.detector.update_drive_report(motor, halted_report, rig.t)
    errors = [abs(rig.stream.position[i] - rig.motors[i].theta) for i in range(3)]
    assert max(errors) > StallThresholds().following_error_window
    assert rig.stalls == []


def test_without_the_torque_rule_a_halt_would_be_a_false_alarm():
    """The check above is meaningful: the following error alone cannot tell a halt."""
    rig = Rig(start=[0.5, 3.0, 1.0])
    rig.detector.thresholds = rig.detector.thresholds.updated(following_error_min_effort=0.0)
    rig.stream.set_target([3.0, 0.5, 2.5])
    rig.run(0.5)
    rig.stream.halt()
    for motor in rig.motors:
        motor.halted = True
    rig.run(1.0)
    assert rig.stalls and rig.stalls[0].cause is StallCause.FOLLOWING_ERROR


def test_halt_bit_in_the_report_suppresses_following_error_without_torque_feedback():
    detector = StallDetector()
    detector.update_drive_report(1, DriveReport('OPERATION_ENABLED', controlword=0x010F,
                                                heartbeat_age=0.01), 0.0)
    for k in range(20):
        assert detector.update_feedback(FeedbackSample.from_arrays(
            k * PERIOD, [1.0, 1.0, 1.0], [0, 0, 0], [1.2, 1.0, 1.0])) == []
    detector.update_drive_report(1, DriveReport('OPERATION_ENABLED', controlword=0x000F,
                                                heartbeat_age=0.01), 0.2)
    stalls = []
    for k in range(20, 30):
        stalls += detector.update_feedback(FeedbackSample.from_arrays(
            k * PERIOD, [1.0, 1.0, 1.0], [0, 0, 0], [1.2, 1.0, 1.0]))
    assert [s.motor for s in stalls] == [1]


def test_a_moving_motor_whose_velocity_reads_zero_is_not_stuck():
    # Soak, slew 235: the motor ran at about -0.9 rad/s (its positions advanced every
    # cycle) while the velocity, estimated from late and bunched TPDOs, read about 0; with
    # the setpoint 0.07 rad ahead that was "following error at zero velocity": stuck.
    detector = StallDetector()
    stalls = []
    for k in range(40):
        position = 2.0 - 0.009 * k
        stalls += detector.update_feedback(FeedbackSample.from_arrays(
            k * PERIOD, [position, 2.0, 2.0], [-0.03, 0.0, 0.0],
            [position - 0.073, 2.0, 2.0], [0.5, 0.0, 0.0]))
    assert stalls == []
    # The same error with the position truly still is evidence, and latches.
    for k in range(40, 80):
        stalls += detector.update_feedback(FeedbackSample.from_arrays(
            k * PERIOD, [1.64, 2.0, 2.0], [0.0, 0.0, 0.0], [1.567, 2.0, 2.0],
            [0.5, 0.0, 0.0]))
    assert [s.motor for s in stalls] == [1]
