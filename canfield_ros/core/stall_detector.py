"""Stall detection for the three base motors: pure logic over per-SYNC samples; no ROS.

A motor counts as **stuck** (stalled) on any of these kinds of evidence:

- **Following error at standstill** (trusts nothing the drive says about itself):
  ``|setpoint - measured| > following_error_window`` while
  ``|measured velocity| < stall_velocity`` for at least ``following_error_timeout``.
  A drive that reports almost no torque (``|effort| < following_error_min_effort``)
  while standing off its setpoint is not pushing against anything -- it is halted,
  braking on a quick stop or not controlling -- so that evidence is discounted then, as
  it is while the latest drive report shows the halt bit.
- **Saturated torque at standstill**: ``|effort| >= stall_effort`` while
  ``|velocity| < stall_velocity`` for at least ``torque_timeout``. A position loop
  pushing against an obstacle saturates its torque even when the setpoint stands still,
  so this also catches a blockage at rest.
- **The drive's own blockage report** (:class:`DriveReport`, from the bridge's
  diagnostics): an active EMCY 0x7121 (motor blocked); or its following-error report
  (EMCY 0x8611) within ``REPORT_ONSET_LOOKBACK`` of a feedback sample that showed the
  motor standing off its setpoint and pushing (mechanical evidence, however short its
  run: the drive's fault cut it, or an observer's stall did).

Everything else a drive or the bus says is **not** evidence of a stuck motor, but a
:class:`DriveFault` of its own kind (:class:`DriveFaultKind`), held while the latest
report shows it: a drive in FAULT or FAULT REACTION ACTIVE (its EMCY, if any, says why:
0x8130 lost master heartbeat and 0x8140 bus-off are communication faults), a drive that
rebooted or dropped out of operation while enabled (the bridge keeps saying so until
``recover``), an active EMCY, statusword bit 13, and a heartbeat older than
``heartbeat_timeout``. The controller stops and holds on a drive fault; the remedy is the
bridge's ``recover``, not a reduced workspace.

**An observer's own stall is never evidence against a drive.** A heartbeat age grows for
every drive while the bridge itself is stalled (its receive thread does not run), so a
heartbeat age counts only when the bridge's feedback (one sample per SYNC) was seen
without a gap longer than :attr:`StallThresholds.observer_gap` over the whole
``heartbeat_timeout`` before the report, and up to the report. A gap in the feedback --
the bridge stalled, or this process stalled and lost samples -- restarts every run of
mechanical evidence (``max_sample_gap``), and :meth:`StallDetector.restart_evidence`
lets the node do the same when it notices its own lateness; the bridge's own report of its
lateness (:meth:`StallDetector.note_bridge_lateness`) counts like a gap.

Debouncing comes from the conditions themselves: a slew lags its setpoint but moves
(velocity far above ``stall_velocity``); start-up samples carry NaN and restart every
run of evidence, as does a gap in the samples longer than ``max_sample_gap``; enable and
recovery restart the setpoint from the measured position; a halt is covered by the
torque rule and the halt bit.

A detected stall is latched (:class:`Stall`: motor, stuck angle, cause, onset estimate,
detection time) until :meth:`StallDetector.clear`. Times are seconds on whatever clock
the samples are stamped with (the nodes use ROS time); angles are the base angles
θ_i of ``docs/kinematics-conventions.md`` in radians; effort is in N·m as the bridge
publishes it; motors are numbered 1, 2, 3.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from canfield_ros.core import drive_signals as cp
from canfield_ros.core.validation import in_range, show

__all__ = [
    "MOTOR_COUNT",
    "BLOCKING_EMCY_CODES",
    "StallCause",
    "DriveFaultKind",
    "DriveFault",
    "StallThresholds",
    "FeedbackSample",
    "DriveReport",
    "drive_report_from_values",
    "Stall",
    "StallDetector",
]

MOTOR_COUNT = 3

#: EMCY error codes that are the drive's own report of a stuck motor: motor blocked. (A
#: following error, 0x8611, says the drive could not follow, not why: a drive fault.)
BLOCKING_EMCY_CODES = frozenset({cp.EMCY_MOTOR_BLOCKED})

#: CiA 402 states (as the bridge names them) in which a drive does not move its motor.
_FAULT_STATES = frozenset({"FAULT", "FAULT_REACTION_ACTIVE"})

#: How far back before a drive report a standstill may have begun and still count as
#: the onset of the fault the report announces (s): the bridge reports every 0.1 s.
REPORT_ONSET_LOOKBACK = 0.25

#: A drive report of a fault may arrive before the feedback shows the motor stopped; the
#: stall is then latched at the first standstill sample (so that the stuck angle is where
#: the motor stands), or after this long in any case (s).
REPORT_SETTLE_TIMEOUT = 0.5

# Floating-point slack when comparing elapsed times against time-outs (s).
_TIME_EPSILON = 1e-9


class StallCause(enum.Enum):
    """Which evidence latched a stall (a stuck motor)."""

    FOLLOWING_ERROR = "following error"
    TORQUE = "torque saturated"
    EMCY = "EMCY"


class DriveFaultKind(enum.Enum):
    """What kind of drive fault (not a stuck motor) a drive report shows."""

    COMMUNICATION = "communication"
    REBOOT = "reboot"
    DRIVE_FAULT = "drive fault"


#: EMCY codes of communication errors (CiA 301 class 0x81xx: heartbeat/life guard,
#: bus-off, CAN overrun...).
_COMMUNICATION_EMCY_MASK = 0xFF00
_COMMUNICATION_EMCY_CLASS = 0x8100


@dataclass(frozen=True)
class StallThresholds:
    """Thresholds of :class:`StallDetector` (defaults equal config/fault_monitor.yaml).

    Attributes
    ----------
    following_error_window : float
        |setpoint - measured| beyond which the following error counts, rad, (0, 10].
    following_error_timeout : float
        How long the following error must persist at standstill, s, [0, 10]; at least
        ``feedback_period`` (two samples).
    stall_velocity : float
        |measured velocity| below which the motor counts as standing still, rad/s, (0, 100].
    stall_effort : float
        |effort| at or above which the torque counts as saturated, N·m, (0, 1000].
    torque_timeout : float
        How long saturated torque must persist at standstill, s, [0, 10]; at least
        ``feedback_period`` (two samples).
    following_error_min_effort : float
        Following-error evidence counts only while |effort| is at least this (or effort
        is unknown), N·m, [0, 1000]; 0 disables the rule.
    heartbeat_timeout : float
        Heartbeat age beyond which a drive that has been heard from has a communication
        fault, s, (0, 60]; at least twice ``drive_heartbeat_period``.
    max_sample_gap : float
        A gap between samples longer than this restarts every run of evidence, s, (0, 10];
        at least twice ``feedback_period``.
    drive_heartbeat_period : float
        The drives' heartbeat producer time (config/drives.yaml ``heartbeat_period_ms``
        / 1000), s.
    feedback_period : float
        The period of the bridge's feedback (can_bridge ``sync_period``), s.
    """

    following_error_window: float = 0.05
    following_error_timeout: float = 0.03
    stall_velocity: float = 0.05
    stall_effort: float = 3.8
    torque_timeout: float = 0.01
    following_error_min_effort: float = 0.4
    heartbeat_timeout: float = 0.35
    max_sample_gap: float = 0.05
    drive_heartbeat_period: float = 0.1
    feedback_period: float = 0.01

    _RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "following_error_window": (1e-6, 10.0),
        "following_error_timeout": (0.0, 10.0),
        "stall_velocity": (1e-6, 100.0),
        "stall_effort": (1e-6, 1000.0),
        "torque_timeout": (0.0, 10.0),
        "following_error_min_effort": (0.0, 1000.0),
        "heartbeat_timeout": (1e-3, 60.0),
        "max_sample_gap": (1e-3, 10.0),
        "drive_heartbeat_period": (1e-3, 10.0),
        "feedback_period": (1e-4, 1.0),
    }

    def __post_init__(self) -> None:
        for item in fields(self):
            low, high = self._RANGES[item.name]
            object.__setattr__(self, item.name, in_range(item.name, getattr(self, item.name),
                                                         low, high))
        if self.following_error_min_effort >= self.stall_effort:
            raise ValueError(
                f"following_error_min_effort = {show(self.following_error_min_effort)} N m must "
                f"be below stall_effort = {show(self.stall_effort)} N m")
        if self.heartbeat_timeout < 2.0 * self.drive_heartbeat_period:
            raise ValueError(
                f"heartbeat_timeout = {show(self.heartbeat_timeout)} s must be at least twice the "
                f"drives' heartbeat period drive_heartbeat_period = "
                f"{show(self.drive_heartbeat_period)} s (a heartbeat may come a period late)")
        for name in ("following_error_timeout", "torque_timeout"):
            if getattr(self, name) < self.feedback_period - _TIME_EPSILON:
                raise ValueError(
                    f"{name} = {show(getattr(self, name))} s must be at least the bridge's "
                    f"feedback_period = {show(self.feedback_period)} s (evidence from a single "
                    "sample is no evidence)")
        if self.max_sample_gap < 2.0 * self.feedback_period:
            raise ValueError(
                f"max_sample_gap = {show(self.max_sample_gap)} s must be at least twice the "
                f"bridge's feedback_period = {show(self.feedback_period)} s (else every sample "
                "restarts the evidence and no stall is ever seen)")

    @property
    def observer_gap(self) -> float:
        """Longest gap in the bridge's feedback that keeps its heartbeat ages trusted, s.

        A stall of the bridge (or of this process) of ``g`` inflates the heartbeat ages it
        reports by up to ``g``; the normal age reaches ``drive_heartbeat_period`` (plus the
        drive's own jitter, up to half a period allowed), so the margin that leaves to
        ``heartbeat_timeout`` (at least ``max_sample_gap``).
        """
        return max(self.max_sample_gap,
                   self.heartbeat_timeout - 1.5 * self.drive_heartbeat_period)

    @classmethod
    def ranges(cls) -> dict[str, tuple[float, float]]:
        """Allowed closed range of each threshold (for parameter descriptors)."""
        return dict(cls._RANGES)

    def updated(self, **changes: float) -> StallThresholds:
        """A copy with some thresholds changed (validated; ValueError names the bad one)."""
        unknown = sorted(set(changes) - {item.name for item in fields(self)})
        if unknown:
            raise ValueError(f"unknown stall thresholds {unknown}")
        return replace(self, **changes)



def _vector(name: str, values: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.shape != (MOTOR_COUNT,):
        raise ValueError(f"{name} must have {MOTOR_COUNT} values, got {array.size}")
    return array


@dataclass(frozen=True)
class FeedbackSample:
    """Feedback of one SYNC cycle (arrays of shape (3,), motor 1 first; NaN = unknown).

    Attributes
    ----------
    time : float
        When the cycle was sampled, s.
    position : ndarray
        Measured θ_i, rad.
    velocity : ndarray
        Measured velocity, rad/s.
    effort : ndarray
        Measured torque, N·m (NaN where the drive reports none).
    setpoint : ndarray
        Target streamed to each drive in the same cycle, rad.
    """

    time: float
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    effort: NDArray[np.float64]
    setpoint: NDArray[np.float64]

    @classmethod
    def from_arrays(cls, time: float, position: ArrayLike, velocity: ArrayLike,
                    setpoint: ArrayLike, effort: ArrayLike | None = None) -> FeedbackSample:
        """Validate shapes (ValueError naming the bad one); effort defaults to unknown."""
        time = float(time)
        if not math.isfinite(time):
            raise ValueError(f"sample time = {show(time)} must be finite")
        return cls(time, _vector("position", position), _vector("velocity", velocity),
                   _vector("effort", np.full(MOTOR_COUNT, np.nan) if effort is None
                           else effort),
                   _vector("setpoint", setpoint))


@dataclass(frozen=True)
class DriveReport:
    """What one drive says about itself (parsed from the bridge's diagnostics).

    Attributes
    ----------
    cia402_state : str or None
        CiA 402 state name as the bridge writes it (``"OPERATION_ENABLED"``, ``"FAULT"``...).
    statusword, controlword : int or None
    emcy_code : int or None
        Last EMCY error code received.
    emcy_active : bool
        Whether that EMCY is still active (not cleared by a recovery).
    heartbeat_age : float
        Seconds since the drive's last heartbeat; ``inf`` when never heard.
    position : float
        Measured θ, rad (NaN when unknown).
    enable_requested : bool or None
        The bridge wants the drive in OPERATION ENABLED (None: not reported).
    dropped_out : str
        Why the drive left operation while enabled (the bridge's ``dropped out``, held
        until recover), or "".
    boot_count : int or None
        Boot-ups the bridge has seen from the drive.
    """

    cia402_state: str | None = None
    statusword: int | None = None
    controlword: int | None = None
    emcy_code: int | None = None
    emcy_active: bool = False
    heartbeat_age: float = math.inf
    position: float = math.nan
    enable_requested: bool | None = None
    dropped_out: str = ""
    boot_count: int | None = None

    @property
    def faulted(self) -> bool:
        """FAULT or FAULT REACTION ACTIVE."""
        return self.cia402_state in _FAULT_STATES

    @property
    def halted(self) -> bool:
        """The halt bit (8) of the controlword is set: a commanded stop."""
        return self.controlword is not None and bool(self.controlword & cp.CW_HALT_BIT)

    @property
    def following_error_bit(self) -> bool:
        """Statusword bit 13 (CSP following error)."""
        return self.statusword is not None and bool(self.statusword & cp.SW_FOLLOWING_ERROR)

    @property
    def blocking_emcy(self) -> bool:
        """An active EMCY 0x7121: the drive reports its motor blocked."""
        return self.emcy_active and self.emcy_code in BLOCKING_EMCY_CODES

    @property
    def operation_enabled(self) -> bool:
        """The drive is in OPERATION ENABLED."""
        return self.cia402_state == "OPERATION_ENABLED"

    def fault(self, heartbeat_timeout: float | None = None) -> tuple[StallCause, str] | None:
        """Why this report says the motor is stuck (only EMCY 0x7121), or None.

        Parameters
        ----------
        heartbeat_timeout : float, optional
            Unused; kept so that callers of the former signature still work.

        Returns
        -------
        (StallCause, str) or None
        """
        if self.blocking_emcy:
            return StallCause.EMCY, f"EMCY 0x{self.emcy_code:04X} motor blocked"
        return None

    def drive_fault(self, heartbeat_timeout: float, heartbeat_trusted: bool = True
                    ) -> tuple[DriveFaultKind, str] | None:
        """The drive fault (not a stuck motor) this report shows, or None.

        Parameters
        ----------
        heartbeat_timeout : float
            Heartbeat age beyond which the drive has a communication fault, s.
        heartbeat_trusted : bool
            Whether the heartbeat age may count (false while the reporting bridge was seen
            stalled: its ages then grow for every drive).

        Returns
        -------
        (DriveFaultKind, str) or None
            The first that applies: a reboot while enabled, a FAULT state, a drop out of
            operation, an active EMCY, statusword bit 13, a lost heartbeat.
        """
        if self.blocking_emcy:
            return None  # the drive reports its motor blocked: a stuck motor, not this
        emcy = None
        if self.emcy_active and self.emcy_code is not None and self.emcy_code != 0:
            emcy = self.emcy_code
        communication = emcy is not None and \
            emcy & _COMMUNICATION_EMCY_MASK == _COMMUNICATION_EMCY_CLASS
        if self.dropped_out.startswith("rebooted"):
            return DriveFaultKind.REBOOT, f"drive rebooted while enabled ({self.dropped_out})"
        if self.faulted:
            if emcy is None:
                return DriveFaultKind.DRIVE_FAULT, (f"drive in {self.cia402_state} "
                                                    "(no EMCY received)")
            kind = DriveFaultKind.COMMUNICATION if communication else DriveFaultKind.DRIVE_FAULT
            return kind, f"drive in {self.cia402_state} (EMCY 0x{emcy:04X})"
        if self.dropped_out:
            return DriveFaultKind.DRIVE_FAULT, f"dropped out of operation ({self.dropped_out})"
        if emcy is not None and emcy not in BLOCKING_EMCY_CODES:
            kind = DriveFaultKind.COMMUNICATION if communication else DriveFaultKind.DRIVE_FAULT
            return kind, f"active EMCY 0x{emcy:04X}"
        if self.following_error_bit:
            return DriveFaultKind.DRIVE_FAULT, "following error reported (statusword bit 13)"
        if heartbeat_trusted and math.isfinite(self.heartbeat_age) \
                and self.heartbeat_age > heartbeat_timeout:
            return DriveFaultKind.COMMUNICATION, (f"heartbeat lost ({self.heartbeat_age:.2f} s "
                                                  "old)")
        return None


def _parse_int(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        return int(text.strip(), 0)
    except ValueError:
        return None


def _parse_float(text: str | None, default: float) -> float:
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        return default


def drive_report_from_values(values: Mapping[str, str]) -> DriveReport:
    """Parse one drive status of the CAN bridge's ``/diagnostics`` (key → value).

    Keys used (as ``canfield_ros.nodes.can_bridge`` writes them): ``CiA 402 state``,
    ``statusword`` and ``controlword`` (hex), ``last EMCY`` (``"0x7121 motor blocked"``,
    with ``" (cleared)"`` once recovered, or ``"none"``), ``heartbeat age (s)`` (or
    ``"never"``), ``position (rad)``, ``enable requested`` (``true``/``false``),
    ``dropped out`` (``no`` or why), ``boot-ups seen``. Missing or unreadable values are
    unknown.

    Parameters
    ----------
    values : mapping of str to str

    Returns
    -------
    DriveReport
    """
    state = values.get("CiA 402 state")
    if state is not None and state in ("unknown", "-", ""):
        state = None
    emcy_text = (values.get("last EMCY") or "none").strip()
    emcy_code = None
    emcy_active = False
    if emcy_text and emcy_text != "none":
        emcy_code = _parse_int(emcy_text.split()[0])
        emcy_active = emcy_code is not None and not emcy_text.endswith("(cleared)")
    age_text = values.get("heartbeat age (s)")
    age = math.inf if age_text in (None, "never") else _parse_float(age_text, math.inf)
    requested = values.get("enable requested")
    dropped = (values.get("dropped out") or "").strip()
    return DriveReport(
        enable_requested=None if requested is None else requested.strip().lower() == "true",
        dropped_out="" if dropped in ("", "no") else dropped,
        boot_count=_parse_int(values.get("boot-ups seen")),
        cia402_state=state,
        statusword=_parse_int(values.get("statusword")),
        controlword=_parse_int(values.get("controlword")),
        emcy_code=emcy_code,
        emcy_active=emcy_active,
        heartbeat_age=age,
        position=_parse_float(values.get("position (rad)"), math.nan),
    )


@dataclass(frozen=True)
class Stall:
    """A latched stall of one motor.

    Attributes
    ----------
    motor : int
        1, 2 or 3.
    angle : float
        Stuck angle: the last measured θ, rad.
    cause : StallCause
    description : str
        Human-readable cause, e.g. ``"following error 0.052 rad for 0.030 s at zero
        velocity"``.
    onset : float
        Estimated start of the condition (the first sample showing it), s.
    detected : float
        Time of the sample or report that latched it, s.
    """

    motor: int
    angle: float
    cause: StallCause
    description: str
    onset: float
    detected: float

    @property
    def latency(self) -> float:
        """``detected - onset``, s."""
        return self.detected - self.onset


@dataclass(frozen=True)
class DriveFault:
    """A drive fault that is not a stuck motor (held while the drive's report shows it).

    Attributes
    ----------
    motor : int
        1, 2 or 3.
    kind : DriveFaultKind
    description : str
        Human-readable, e.g. ``"drive in FAULT (EMCY 0x8130)"``.
    since : float
        Time of the first report that showed it, s.
    """

    motor: int
    kind: DriveFaultKind
    description: str
    since: float


@dataclass
class _MotorTrack:
    last_time: float = math.nan
    position: float = math.nan
    error: float = math.nan
    velocity: float = math.nan
    effort: float = math.nan
    standstill_since: float | None = None
    # The current standstill began right after the motor was seen moving (not at start-up).
    stopped_from_motion: bool = False
    moving: bool = False
    error_since: float | None = None
    torque_since: float | None = None
    report: DriveReport | None = None
    report_time: float = math.nan
    # A reported fault waiting for the motor to stand still: (cause, description, time).
    pending: tuple[StallCause, str, float] | None = None
    # The last sample with mechanical evidence (standstill with following error and torque,
    # or saturated torque), however short its run: (time, |error| rad). Kept across
    # restarts: it corroborates a following-error report of the drive itself.
    evidence: tuple[float, float] | None = None
    # The last sample read a standstill velocity although the position had moved.
    still_but_moved: bool = False

    def restart(self) -> None:
        self.standstill_since = self.error_since = self.torque_since = None
        self.moving = self.stopped_from_motion = False


@dataclass
class StallDetector:
    """Detects and latches stalls of the three motors (see the module docstring).

    Feed it :meth:`update_feedback` every SYNC cycle and :meth:`update_drive_report`
    whenever a drive report arrives; both return the stalls they newly latched.

    Parameters
    ----------
    thresholds : StallThresholds
        May be replaced at any time (``detector.thresholds = ...``).
    """

    thresholds: StallThresholds = field(default_factory=StallThresholds)
    _tracks: list[_MotorTrack] = field(
        default_factory=lambda: [_MotorTrack() for _ in range(MOTOR_COUNT)], repr=False)
    _stalls: dict[int, Stall] = field(default_factory=dict, repr=False)
    _drive_faults: dict[int, DriveFault] = field(default_factory=dict, repr=False)
    # The bridge's feedback: time of the last sample, and the start of the current run of
    # samples without a gap longer than thresholds.observer_gap.
    _feedback_time: float = field(default=math.nan, repr=False)
    _live_since: float = field(default=math.nan, repr=False)

    # ------------------------------------------------------------------ state
    @property
    def stalls(self) -> tuple[Stall, ...]:
        """Latched stalls in the order they were detected."""
        return tuple(self._stalls.values())

    @property
    def drive_faults(self) -> tuple[DriveFault, ...]:
        """Drive faults (not stuck motors) the latest reports show, motor order."""
        return tuple(self._drive_faults[m] for m in sorted(self._drive_faults))

    def drive_fault(self, motor: int) -> DriveFault | None:
        """The drive fault of ``motor`` (1..3) the latest report shows, or None."""
        return self._drive_faults.get(_check_motor(motor))

    def heartbeat_trusted(self, time: float) -> bool:
        """Whether a heartbeat age reported at ``time`` counts as evidence.

        Only when the bridge's feedback ran without a gap longer than
        ``thresholds.observer_gap`` for the whole ``heartbeat_timeout`` before ``time`` and
        up to it (the report and its feedback come on different topics, so up to that gap
        apart): a stalled bridge, or a stalled monitor that lost samples, inflates every
        drive's heartbeat age.
        """
        limits = self.thresholds
        if not (math.isfinite(self._live_since) and math.isfinite(self._feedback_time)):
            return False
        return (self._live_since <= time - limits.heartbeat_timeout
                and time - self._feedback_time <= limits.observer_gap)

    def note_bridge_lateness(self, lateness: float, time: float) -> None:
        """The bridge's own report that it was late (its SYNC thread's worst wake-up
        lateness since its previous report), at ``time``.

        Beyond :attr:`StallThresholds.observer_gap` its heartbeat ages are inflated: they
        count again only after ``heartbeat_timeout`` of undisturbed feedback from ``time``.

        Parameters
        ----------
        lateness : float
            s; NaN or negative is ignored.
        time : float
            When the bridge made the report, s (the samples' clock).
        """
        if lateness > self.thresholds.observer_gap and math.isfinite(time):
            self._live_since = max(time, self._live_since) \
                if math.isfinite(self._live_since) else time

    def restart_evidence(self, stall: float = math.inf) -> None:
        """Restart the runs of mechanical evidence, and of the bridge's liveness when the
        stall is long enough to inflate heartbeat ages.

        For an observer that noticed its own lateness: what it measured across its stall
        is no evidence against a drive.

        Parameters
        ----------
        stall : float
            How long the observer was stalled, s (default: long).
        """
        for track in self._tracks:
            track.restart()
            track.last_time = math.nan
        if stall > self.thresholds.observer_gap:
            self._live_since = math.nan

    def stall(self, motor: int) -> Stall | None:
        """The latched stall of ``motor`` (1..3), or None."""
        return self._stalls.get(_check_motor(motor))

    def last_position(self, motor: int) -> float:
        """Last measured θ of ``motor`` (rad; NaN before any)."""
        track = self._tracks[_check_motor(motor) - 1]
        if math.isfinite(track.position):
            return track.position
        return track.report.position if track.report is not None else math.nan

    def latest_report(self, motor: int) -> tuple[DriveReport | None, float]:
        """Latest drive report of ``motor`` and its time (NaN when none)."""
        track = self._tracks[_check_motor(motor) - 1]
        return track.report, track.report_time

    def evidence(self, motor: int) -> str | None:
        """Why ``motor`` would count as stuck right now (None: no evidence at all).

        The latest drive report is checked first, then any running following-error or
        torque evidence (even if shorter than its time-out).
        """
        track = self._tracks[_check_motor(motor) - 1]
        if track.report is not None:
            fault = track.report.fault()
            if fault is not None:
                return fault[1]
        drive_fault = self._drive_faults.get(_check_motor(motor))
        if drive_fault is not None:
            return f"{drive_fault.kind.value}: {drive_fault.description}"
        if track.error_since is not None:
            return f"following error {track.error:.3f} rad at zero velocity"
        if track.torque_since is not None:
            return f"torque saturated ({track.effort:.2f} N m) at zero velocity"
        return None

    def clear(self, motors: list[int] | None = None) -> None:
        """Unlatch ``motors`` (default all) and restart their evidence."""
        for motor in (list(self._stalls) if motors is None else motors):
            motor = _check_motor(motor)
            self._stalls.pop(motor, None)
            track = self._tracks[motor - 1]
            track.error_since = track.torque_since = track.pending = track.evidence = None

    # ------------------------------------------------------------------ inputs
    def update_feedback(self, sample: FeedbackSample) -> list[Stall]:
        """Process one SYNC cycle's feedback.

        Parameters
        ----------
        sample : FeedbackSample

        Returns
        -------
        list of Stall
            Stalls latched by this sample (motor order).
        """
        limits = self.thresholds
        t = float(sample.time)
        if not t - self._feedback_time <= limits.observer_gap:  # also the first (NaN)
            self._live_since = t
        self._feedback_time = t
        latched: list[Stall] = []
        for index, track in enumerate(self._tracks):
            position = float(sample.position[index])
            velocity = float(sample.velocity[index])
            setpoint = float(sample.setpoint[index])
            effort = float(sample.effort[index])
            gap = t - track.last_time
            track.last_time = t
            if not (math.isfinite(position) and math.isfinite(velocity)
                    and math.isfinite(setpoint)):
                track.restart()  # start-up, or a drive that has not reported yet
                continue
            if not gap <= limits.max_sample_gap:  # also true for the first sample (NaN)
                track.restart()
            # Two samples in a row that read a standstill velocity while the position kept
            # moving are no standstill (a velocity estimated from late, bunched TPDOs can
            # read 0 while the motor runs); one alone is a motor that stopped within the
            # period.
            moved = math.isfinite(track.position) and gap <= limits.max_sample_gap and \
                abs(position - track.position) > 2.0 * limits.stall_velocity * max(
                    gap, limits.feedback_period)
            slow = abs(velocity) < limits.stall_velocity
            contradicted = slow and moved and track.still_but_moved
            track.still_but_moved = slow and moved
            track.position = position
            track.velocity = velocity
            track.effort = effort
            track.error = abs(setpoint - position)
            standstill = slow and not contradicted
            if not standstill:
                track.restart()
                track.moving = True
                if track.pending is not None and index + 1 not in self._stalls and \
                        t - track.pending[2] >= REPORT_SETTLE_TIMEOUT - _TIME_EPSILON:
                    latched.append(self._latch_report(index + 1, t))
                continue
            if track.standstill_since is None:
                track.standstill_since = t
                track.stopped_from_motion = track.moving
                track.moving = False
            halted = track.report is not None and track.report.halted
            effort_known = math.isfinite(effort)
            pushing = not effort_known or abs(effort) >= limits.following_error_min_effort
            if track.error > limits.following_error_window and pushing and not halted:
                if track.error_since is None:
                    track.error_since = t
            else:
                track.error_since = None
            if effort_known and abs(effort) >= limits.stall_effort:
                if track.torque_since is None:
                    track.torque_since = t
            else:
                track.torque_since = None
            if track.error_since is not None or track.torque_since is not None:
                track.evidence = (t, track.error)
            motor = index + 1
            if motor in self._stalls:
                continue
            if track.pending is not None:
                latched.append(self._latch_report(motor, t))
                continue
            stall = None
            if track.error_since is not None and \
                    t - track.error_since >= limits.following_error_timeout - _TIME_EPSILON:
                stall = Stall(motor, position, StallCause.FOLLOWING_ERROR,
                              f"following error {track.error:.3f} rad for "
                              f"{t - track.error_since:.3f} s at zero velocity "
                              f"({abs(velocity):.3f} rad/s)",
                              track.error_since, t)
            elif track.torque_since is not None and \
                    t - track.torque_since >= limits.torque_timeout - _TIME_EPSILON:
                stall = Stall(motor, position, StallCause.TORQUE,
                              f"torque saturated ({abs(effort):.2f} N m) for "
                              f"{t - track.torque_since:.3f} s at zero velocity "
                              f"({abs(velocity):.3f} rad/s)",
                              track.torque_since, t)
            if stall is not None:
                self._stalls[motor] = stall
                latched.append(stall)
        return latched

    def update_drive_report(self, motor: int, report: DriveReport, time: float) -> list[Stall]:
        """Process a drive's own report.

        Parameters
        ----------
        motor : int
            1, 2 or 3.
        report : DriveReport
        time : float
            When the report was made, s (same clock as the samples).

        Returns
        -------
        list of Stall
            The stall this report latched, if any (only EMCY 0x7121 makes one). A
            blockage reported while the latest feedback still shows the motor moving (the
            report overtook the feedback, or the drive is braking) is latched by
            :meth:`update_feedback` at the first standstill sample, so that the stuck
            angle is where the motor stands, or after ``REPORT_SETTLE_TIMEOUT`` at the
            latest. Any other fault the report shows is held in :attr:`drive_faults`
            (replaced by every report of the drive: it clears once the drive is healthy).
        """
        motor = _check_motor(motor)
        time = float(time)
        if not math.isfinite(time):
            raise ValueError(f"report time = {show(time)} must be finite")
        track = self._tracks[motor - 1]
        track.report = report
        track.report_time = time
        drive_fault = report.drive_fault(self.thresholds.heartbeat_timeout,
                                         self.heartbeat_trusted(time))
        if drive_fault is None:
            self._drive_faults.pop(motor, None)
        else:
            kind, description = drive_fault
            held = self._drive_faults.get(motor)
            since = held.since if held is not None and held.kind is kind else time
            self._drive_faults[motor] = DriveFault(motor, kind, description, since)
        if motor in self._stalls:
            return []
        fault = report.fault()
        if fault is None and report.emcy_active and \
                report.emcy_code == cp.EMCY_FOLLOWING_ERROR and track.evidence is not None \
                and 0.0 <= time - track.evidence[0] <= REPORT_ONSET_LOOKBACK:
            # The drive's own following error, right after the feedback showed it standing
            # off its setpoint and pushing: mechanical evidence corroborated by the drive
            # (the run of evidence may have been cut short by an observer's stall, or by
            # the drive faulting and no longer pushing).
            self._drive_faults.pop(motor, None)
            fault = (StallCause.EMCY, f"EMCY 0x{cp.EMCY_FOLLOWING_ERROR:04X} following error "
                                      f"after {track.evidence[1]:.3f} rad at zero velocity")
        if fault is None:
            return []
        cause, description = fault
        if track.pending is None:
            track.pending = (cause, description, time)
        moving = math.isfinite(track.velocity) and \
            abs(track.velocity) >= self.thresholds.stall_velocity
        recent = time - track.last_time <= self.thresholds.max_sample_gap
        if moving and recent:
            return []  # latched at the first standstill sample
        return [self._latch_report(motor, time)]

    def _latch_report(self, motor: int, detected: float) -> Stall:
        """Latch the pending reported fault of ``motor`` at its current position."""
        track = self._tracks[motor - 1]
        assert track.pending is not None
        cause, description, time = track.pending
        track.pending = None
        candidates = [time]
        candidates += [since for since in (track.error_since, track.torque_since)
                       if since is not None]
        if track.standstill_since is not None and track.stopped_from_motion and \
                track.standstill_since >= time - REPORT_ONSET_LOOKBACK:
            candidates.append(track.standstill_since)  # e.g. jammed during a slew
        onset = min(candidates)
        stall = Stall(motor, self.last_position(motor), cause, description, onset,
                      max(detected, time))
        self._stalls[motor] = stall
        return stall


def _check_motor(motor: int) -> int:
    if isinstance(motor, bool) or not isinstance(motor, (int, np.integer)) \
            or not 1 <= motor <= MOTOR_COUNT:
        raise ValueError(f"motor = {show(motor)} must be 1, 2 or 3")
    return int(motor)
