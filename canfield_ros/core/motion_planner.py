"""Motion planning and command validation for the controller, pure numpy (no ROS).

The controller node turns a pointing command in any of the three schemes into a
time-stamped trajectory of the base angles ``(theta_1, theta_2, theta_3)``. Everything it
decides lives here, so it can be tested without ROS:

* **Validation.** A command is checked at the boundary (finite, in range, reachable on the
  operating knee-out branch within the motor and plunge limits, tilt at most ``max_tilt``,
  reach margin at least ``min_reach_margin`` and condition number at most
  ``max_condition_number``) and along the whole planned motion. A refused command raises
  :class:`CommandRejected` (a ``ValueError``) whose message names the arm, the limit and
  the value.
* **Paths.** Base-angle and ``(theta, p, phi)`` commands move on the straight line in base
  angles. Pointing and direction commands move along the great circle between the current
  and the commanded direction, with the plunge interpolated linearly (constant when the
  plunge does not change: the paper's "move while holding p fixed"); every sample is
  solved in closed form by :mod:`canfield_ros.core.kinematics`. A path is a
  :class:`~canfield_ros.core.planning_paths.JointPath`.
* **Timing.** One trapezoidal time law ``s(t)`` for the path parameter ``s`` in ``[0, 1]``
  drives all three motors, so they start and finish together. Its peak rate and
  acceleration are the largest that keep every motor within its velocity and acceleration
  limits (including the path's curvature term) and the pointing direction within the
  slew-rate limit (:class:`~canfield_ros.core.time_law.TrapezoidTimeLaw`).
* **Replacement.** A new command starts from the current setpoint ``(q0, v0)``. When the
  joint is moving, a per-motor braking motion from ``v0`` is superposed on the new path,
  which starts where the brake (:class:`~canfield_ros.core.time_law.Brake`) would stop, so
  position and velocity are continuous. With
  half of each limit given to the brake and half to the path the sum provably stays within
  the limits; a full-budget blend is tried first and kept only if it stays within them, and
  a brake-then-go sequence is the last resort.
* **Degraded mode.** :meth:`MotionPlanner.set_stuck_motor` freezes a motor: it is never
  commanded to move, pointing commands are solved with its angle fixed (the plunge follows
  from the constraint) and projected onto the reduced workspace when unreachable, and
  ``(theta, p, phi)`` commands are taken relative to the stuck arm.

Conventions (frames, angles, branches, arm numbers 1..3) follow
``docs/kinematics-conventions.md``. Angles are radians, lengths are in the geometry's unit
(metres in ``config/``), times are seconds on one clock chosen by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from canfield_ros.core.validation import show
from canfield_ros.core import validation
from canfield_ros.core.kinematics import (
    ARM_COUNT,
    Failure,
    Geometry,
    Limits,
    TppDegeneracy,
    base_angles_from_pointing,
    base_angles_from_tpp,
    constant_plunge_path,
    direction_from_tilt_azimuth,
    pointing_from_base_angles,
    tilt_azimuth_from_direction,
)

# The unvalidated array cores of the kinematics, for inputs the planner has already
# checked: the public wrappers' validation costs more than the maths on small stacks.
from canfield_ros.core.kinematics import (
    inspect_base_angles_scalar,
    knee_out_base_angles_from_tpp_scalar,
    knee_out_base_angles_unchecked,
    pointing_rows_unchecked,
    singularity_measures_unchecked,
)
from canfield_ros.core.planning_paths import JointPath, great_circle_poses, slerp, unit_vector
from canfield_ros.core.setpoint_stream import MAX_TRAJECTORY_DURATION, MAX_TRAJECTORY_POINTS
from canfield_ros.core.time_law import Brake, TrapezoidTimeLaw, trajectory_sample_times
from canfield_ros.core.workspace import nearest_reachable_direction, pointing_with_stuck_motor

__all__ = [
    "JOINT_NAMES",
    "TPP_NAMES",
    "POINTING_NAMES",
    "MAX_PLAN_POINTS",
    "MAX_PLAN_DURATION",
    "MAX_JOINT_VELOCITY",
    "MAX_JOINT_ACCELERATION",
    "CommandRejected",
    "PlannerSettings",
    "MotionState",
    "Trajectory",
    "Plan",
    "MotionPlanner",
]

JOINT_NAMES: tuple[str, str, str] = ("theta1", "theta2", "theta3")
"""Field names of a base-angle command and of the trajectory's joints."""
TPP_NAMES: tuple[str, str, str] = ("theta", "p", "phi")
"""Field names of a ``(theta, p, phi)`` command."""
POINTING_NAMES: tuple[str, str, str] = ("tilt", "azimuth", "plunge")
"""Field names of a pointing command."""

MAX_PLAN_POINTS: int = MAX_TRAJECTORY_POINTS
"""Most points of a planned trajectory: as many as the CAN bridge accepts in one message
(:data:`canfield_ros.core.setpoint_stream.MAX_TRAJECTORY_POINTS`). A motion that would need more
is refused, and settings whose longest motion would need more are invalid."""
MAX_PLAN_DURATION: float = MAX_TRAJECTORY_DURATION
"""Longest planned trajectory, s (the bridge's
:data:`~canfield_ros.core.setpoint_stream.MAX_TRAJECTORY_DURATION`)."""
MAX_JOINT_VELOCITY: float = 100.0
"""Largest ``max_velocity`` setting, rad/s: far above any drive of the joint, low enough
that the planner's products of rates and accelerations stay finite."""
MAX_JOINT_ACCELERATION: float = 1.0e4
"""Largest ``max_acceleration`` setting, rad/s^2."""

# Spacing of the validation samples along a path: pointing direction (rad) and base
# angles (rad). Fine enough that no limit can be crossed unseen between two samples of a
# motion whose joints move by at most this much between them.
_PATH_RESOLUTION = 0.02
# Step of the path parameter for the finite differences of IK-solved paths: small against
# every path's curvature scale, large against round-off of the closed forms (~1e-15).
_DIFF_STEP = 1e-4
# A motor counts as moving above this speed (rad/s); below it the replacement starts
# from rest.
_MOVING_SPEED = 1e-9
# Relative tolerance of the final limit checks, for floating-point round-off only.
_ROUND_OFF = 1e-9
# A full-budget blend is kept only below these fractions of the limits (between two
# trajectory points the sum of two motions may peak a little above the sampled values).
_BLEND_ACCEPT = 0.995
# Up to this many rows without poses are inspected in plain floats row by row (cheaper
# than the array code's fixed cost of some fifty numpy calls).
_SCALAR_ROWS = 6


class CommandRejected(ValueError):
    """A command that is refused; the message is the reason shown to the user."""


def _vector(name: str, value: ArrayLike, length: int = ARM_COUNT) -> NDArray[np.float64]:
    try:
        array = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be {length} numbers, got {show(value)}") from error
    if array.shape != (length,):
        raise ValueError(f"{name} must hold {length} numbers, got {array.size}: {show(value)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {show(array)}")
    return array


def _positive(name: str, value: float) -> float:
    return validation.positive(name, value)


@dataclass(frozen=True)
class PlannerSettings:
    """Everything the planner needs to know about the joint and its limits.

    Parameters
    ----------
    geometry : Geometry
        Plate and link dimensions.
    limits : Limits
        Motor limits (rad) and plunge limits (length unit); checked against the geometry.
    max_velocity, max_acceleration : array_like, shape (3,)
        Per-motor limits of ``|d theta_i / dt|`` (rad/s) and ``|d^2 theta_i / dt^2|``
        (rad/s^2), all > 0.
    max_slew_rate : float
        Largest angular speed of the pointing direction along a pointing or direction
        move, rad/s, > 0.
    max_tilt : float
        Largest tilt accepted, rad, in ``(0, pi)``.
    min_reach_margin : float
        Smallest per-arm reach margin (``kinematics.reach_margin``, rad, 0 at full reach)
        accepted anywhere along a motion, in ``[0, pi/2)``.
    max_condition_number : float
        Largest condition number of the pointing Jacobian (``kinematics.condition_number``)
        accepted anywhere along a motion, ``>= 1``.
    reference_arm : int
        Reference arm k of the ``(theta, p, phi)`` scheme, 1, 2 or 3.
    point_period : float
        Time between trajectory points, s, in ``[0.001, 0.5]``.
    stuck_angle_tolerance : float
        In degraded mode, how far (rad) a commanded angle of the stuck motor may differ
        from its stuck angle, ``>= 0``.
    """

    geometry: Geometry
    limits: Limits
    max_velocity: NDArray[np.float64]
    max_acceleration: NDArray[np.float64]
    max_slew_rate: float
    max_tilt: float = 1.2
    min_reach_margin: float = 0.05
    max_condition_number: float = 20.0
    reference_arm: int = 1
    point_period: float = 0.02
    stuck_angle_tolerance: float = 0.02

    def __post_init__(self) -> None:
        if not isinstance(self.geometry, Geometry):
            raise ValueError(f"geometry must be a Geometry, got {type(self.geometry).__name__}")
        if not isinstance(self.limits, Limits):
            raise ValueError(f"limits must be Limits, got {type(self.limits).__name__}")
        self.limits.check_geometry(self.geometry)
        for name, high, unit in (("max_velocity", MAX_JOINT_VELOCITY, "rad/s"),
                                 ("max_acceleration", MAX_JOINT_ACCELERATION, "rad/s^2")):
            vector = _vector(name, getattr(self, name))
            if np.any(vector <= 0.0) or np.any(vector > high):
                raise ValueError(f"{name} must lie in (0, {high:g}] {unit} for every motor, "
                                 f"got {show(vector)}")
            vector.setflags(write=False)
            object.__setattr__(self, name, vector)
        object.__setattr__(self, "max_slew_rate", _positive("max_slew_rate", self.max_slew_rate))
        max_tilt = float(self.max_tilt)
        if not 0.0 < max_tilt < math.pi:
            raise ValueError(f"max_tilt must lie in (0, pi) rad, got {show(self.max_tilt)}")
        object.__setattr__(self, "max_tilt", max_tilt)
        margin = float(self.min_reach_margin)
        if not 0.0 <= margin < 0.5 * math.pi:
            raise ValueError(f"min_reach_margin must lie in [0, pi/2) rad, got {show(self.min_reach_margin)}")
        object.__setattr__(self, "min_reach_margin", margin)
        cond = float(self.max_condition_number)
        if not (math.isfinite(cond) and cond >= 1.0):
            raise ValueError(f"max_condition_number must be finite and >= 1, got {show(self.max_condition_number)}")
        object.__setattr__(self, "max_condition_number", cond)
        arm = self.reference_arm
        if isinstance(arm, bool) or not isinstance(arm, (int, np.integer)) or not 1 <= int(arm) <= 3:
            raise ValueError(f"reference_arm must be 1, 2 or 3, got {show(arm)}")
        object.__setattr__(self, "reference_arm", int(arm))
        period = float(self.point_period)
        if not 0.001 <= period <= 0.5:
            raise ValueError(f"point_period must lie in [0.001, 0.5] s, got {show(self.point_period)}")
        object.__setattr__(self, "point_period", period)
        tolerance = float(self.stuck_angle_tolerance)
        if not (math.isfinite(tolerance) and tolerance >= 0.0):
            raise ValueError(f"stuck_angle_tolerance must be finite and >= 0, got {show(self.stuck_angle_tolerance)}")
        object.__setattr__(self, "stuck_angle_tolerance", tolerance)
        duration = self.longest_motion
        points = math.ceil(duration / period) + 1
        if duration > MAX_PLAN_DURATION or points > MAX_PLAN_POINTS:
            raise ValueError(
                f"these limits make a full-range motion last about {duration:.4g} s, "
                f"{points} trajectory points at point_period {period:g} s: more than "
                f"MAX_PLAN_POINTS = {MAX_PLAN_POINTS} points or MAX_PLAN_DURATION = "
                f"{MAX_PLAN_DURATION:g} s (raise max_velocity, max_acceleration, max_slew_rate "
                "or point_period)")

    @property
    def longest_motion(self) -> float:
        """Estimated duration of the longest motion these settings plan, s.

        A full-range base-angle move of the slowest motor at its trapezoid's cruise rate
        (``range / v + v / a`` bounds the trapezoid and the triangle), or a slew across the
        whole tilt range at ``max_slew_rate``, whichever is longer, plus the longest brake
        from full speed (``v / a``) that a replacement may put in front of it. Curved
        pointing paths may take longer; the planner refuses those beyond
        :data:`MAX_PLAN_POINTS` when it meets them.
        """
        span = np.asarray(self.limits.upper, dtype=float) - np.asarray(self.limits.lower, dtype=float)
        ramp = self.max_velocity / self.max_acceleration
        joint = float(np.max(span / self.max_velocity + ramp))
        slew = 2.0 * self.max_tilt / self.max_slew_rate
        return max(joint, slew) + float(np.max(ramp))


@dataclass(frozen=True)
class MotionState:
    """Base angles and their rates at one instant.

    Attributes
    ----------
    position : ndarray, shape (3,)
        ``theta_i``, rad.
    velocity : ndarray, shape (3,)
        ``d theta_i / dt``, rad/s.
    """

    position: NDArray[np.float64]
    velocity: NDArray[np.float64] = field(default_factory=lambda: np.zeros(ARM_COUNT))

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vector("position", self.position))
        object.__setattr__(self, "velocity", _vector("velocity", self.velocity))


@dataclass(frozen=True)
class Trajectory:
    """A base-angle trajectory: points with positions, velocities and accelerations.

    Between points it is the cubic Hermite spline of the positions and velocities (as the
    CAN bridge samples it); before the first point the first position holds, after the
    last one the last position.

    Attributes
    ----------
    start_time : float
        Clock time (s) at which ``times`` is zero.
    times : ndarray, shape (N,)
        Strictly increasing times from the start, s, ``times[0] == 0``.
    positions, velocities, accelerations : ndarray, shape (N, 3)
        ``theta_i`` (rad), rates (rad/s) and accelerations (rad/s^2) at each point.
    """

    start_time: float
    times: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    accelerations: NDArray[np.float64]

    @property
    def end_time(self) -> float:
        """Clock time (s) of the last point."""
        return self.start_time + float(self.times[-1])

    @property
    def duration(self) -> float:
        """Time from the first to the last point, s."""
        return float(self.times[-1])

    def state_at(self, t: float) -> MotionState:
        """Position and velocity at clock time ``t`` (s) on the Hermite spline."""
        tau = float(t) - self.start_time
        times = self.times
        if tau <= times[0]:
            return MotionState(self.positions[0].copy(), self.velocities[0].copy())
        if tau >= times[-1]:
            return MotionState(self.positions[-1].copy(), np.zeros(ARM_COUNT))
        k = int(np.searchsorted(times, tau, side="right")) - 1
        h = times[k + 1] - times[k]
        s = (tau - times[k]) / h
        p0, p1 = self.positions[k], self.positions[k + 1]
        v0, v1 = self.velocities[k] * h, self.velocities[k + 1] * h
        s2, s3 = s * s, s * s * s
        position = (
            (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * v0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * v1
        )
        rate = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * v0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * v1) / h
        return MotionState(position, rate)


@dataclass(frozen=True)
class Plan:
    """A planned, validated motion.

    Attributes
    ----------
    scheme : str
        ``"base_angles"``, ``"tpp"``, ``"pointing"``, ``"direction"``, ``"stop"``.
    trajectory : Trajectory
    target_base_angles : ndarray, shape (3,)
        Where the motion ends, rad.
    target_pointing : ndarray, shape (3,)
        ``(tilt, azimuth, plunge)`` at the end, rad, rad, length unit.
    reach_margin : float
        Smallest per-arm reach margin along the motion, rad.
    condition_number : float
        Largest condition number along the motion.
    pointing_error : float
        Angle between the requested and the executed direction, rad (non-zero only when
        degraded mode projected an unreachable direction onto the reduced workspace).
    replacement : str
        ``"rest"`` (started at rest), ``"blend"`` or ``"blend-half"`` (brake superposed on
        the new path), ``"brake-then-go"``.
    note : str
        Anything the user should know about the plan (e.g. the projection), or ``""``.
    """

    scheme: str
    trajectory: Trajectory
    target_base_angles: NDArray[np.float64]
    target_pointing: NDArray[np.float64]
    reach_margin: float
    condition_number: float
    pointing_error: float = 0.0
    replacement: str = "rest"
    note: str = ""


_Samples = tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]
]
"""``(times, s, ds/dt, d^2s/dt^2, path solved at s)`` of one timing of a path."""


_PROJECTION_CLEARANCE = 0.01
"""Extra distance (rad) from the thresholds for a projected degraded-mode direction."""


def _fmt(values: ArrayLike) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in np.asarray(values, dtype=float).reshape(-1)) + "]"


# --------------------------------------------------------------------------------------
# The planner
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Bounds:
    """Whole-array bounds of a clear inspection (see :meth:`MotionPlanner._inspect_clear`)."""

    q_low: NDArray[np.float64]  # (3,) motor lower limits minus the round-off tolerance
    q_high: NDArray[np.float64]  # (3,)
    pose_low: NDArray[np.float64]  # (3,) (tilt, azimuth, plunge)
    pose_high: NDArray[np.float64]  # (3,)


class MotionPlanner:
    """Validates commands and plans coordinated base-angle motions.

    Parameters
    ----------
    settings : PlannerSettings

    Notes
    -----
    Every ``plan_*`` method takes the current setpoint ``start`` (position and velocity of
    the motion in progress at ``start_time``, or the measured position at rest) and returns
    a :class:`Plan` whose trajectory starts at ``start_time`` exactly at ``start``, or
    raises :class:`CommandRejected` with the reason. Nothing is stored between calls except
    the settings and the stuck motors, so the caller decides what the current setpoint is.
    """

    def __init__(self, settings: PlannerSettings) -> None:
        if not isinstance(settings, PlannerSettings):
            raise ValueError(f"settings must be PlannerSettings, got {type(settings).__name__}")
        self._settings = settings
        self._stuck: dict[int, float] = {}
        self._bounds_cache: tuple[PlannerSettings, _Bounds] | None = None

    # ------------------------------------------------------------------ configuration
    @property
    def settings(self) -> PlannerSettings:
        """The current settings; assign a new :class:`PlannerSettings` to change them."""
        return self._settings

    @settings.setter
    def settings(self, settings: PlannerSettings) -> None:
        if not isinstance(settings, PlannerSettings):
            raise ValueError(f"settings must be PlannerSettings, got {type(settings).__name__}")
        self._settings = settings

    @property
    def stuck_motors(self) -> dict[int, float]:
        """Stuck motors (1..3) and their angles (rad); empty in normal mode."""
        return dict(self._stuck)

    def set_stuck_motor(self, motor: int, angle: float) -> None:
        """Enter degraded mode: motor ``motor`` is stuck at ``angle`` and never moved.

        Parameters
        ----------
        motor : int
            1, 2 or 3.
        angle : float
            Its measured base angle, rad.

        Raises
        ------
        ValueError
            Bad motor number or non-finite angle.
        """
        if isinstance(motor, bool) or not isinstance(motor, (int, np.integer)) or not 1 <= int(motor) <= 3:
            raise ValueError(f"motor must be 1, 2 or 3, got {show(motor)}")
        angle = float(angle)
        if not math.isfinite(angle):
            raise ValueError(f"stuck angle must be finite, got {show(angle)}")
        self._stuck[int(motor)] = angle

    def clear_stuck_motor(self, motor: int | None = None) -> None:
        """Leave degraded mode for ``motor`` (default: every motor)."""
        if motor is None:
            self._stuck.clear()
        else:
            self._stuck.pop(int(motor), None)

    # ------------------------------------------------------------------ public planning
    def plan_base_angles(self, start: MotionState, target: ArrayLike, start_time: float) -> Plan:
        """Move to base angles ``target`` = ``(theta_1, theta_2, theta_3)`` (rad).

        In degraded mode the stuck motor's entry must equal its stuck angle (within
        ``stuck_angle_tolerance``).
        """
        target = self._finite("base angles", target)
        start = self._pin_stuck(start)
        if self._stuck:
            (motor, angle), = self._stuck.items()
            wanted = target[motor - 1]
            if abs(wanted - angle) > self._settings.stuck_angle_tolerance:
                raise CommandRejected(
                    f"motor {motor} is stuck at {angle:.4f} rad: the command would move it to "
                    f"theta{motor} = {wanted:.4f} rad (tolerance {self._settings.stuck_angle_tolerance:g} rad)"
                )
            target[motor - 1] = angle
        self._check_motor_limits(target, "target base angles")
        return self._plan(start, start_time, "base_angles", lambda q: self._joint_path(q, target))

    def plan_tpp(self, start: MotionState, tpp: ArrayLike, start_time: float) -> Plan:
        """Move to ``(theta, p, phi)`` relative to the reference arm, interpolating the base
        angles. In degraded mode the reference is the stuck arm and ``theta`` must equal
        its stuck angle: only ``(p, phi)`` are free, the paper's scheme."""
        theta, plunge, phi = self._finite("(theta, p, phi)", tpp)
        settings = self._settings
        start = self._pin_stuck(start)
        arm = settings.reference_arm
        if self._stuck:
            (arm, angle), = self._stuck.items()
            if abs(theta - angle) > settings.stuck_angle_tolerance:
                raise CommandRejected(
                    f"degraded mode: (theta, p, phi) is taken relative to stuck arm {arm}; "
                    f"theta = {theta:.4f} rad must equal its stuck angle {angle:.4f} rad "
                    f"(tolerance {settings.stuck_angle_tolerance:g} rad)"
                )
            theta = angle
        if not -math.pi < phi < math.pi:
            raise CommandRejected(f"phi = {phi:.4g} rad must lie in (-pi, pi)")
        lower, upper = settings.limits.lower[arm - 1], settings.limits.upper[arm - 1]
        if not lower <= theta <= upper:
            raise CommandRejected(self._limit_text(arm, theta))
        if not settings.limits.plunge_lower <= plunge <= settings.limits.plunge_upper:
            raise CommandRejected(self._plunge_text(plunge))
        fast = knee_out_base_angles_from_tpp_scalar(settings.geometry, (theta, plunge, phi), arm, settings.limits)
        if fast is not None:
            # The regular case in plain floats; anything else is explained by the full
            # function below.
            target = np.array(fast)
            target[arm - 1] = theta
            return self._plan(start, start_time, "tpp", lambda q: self._joint_path(q, target))
        configurations = base_angles_from_tpp(settings.geometry, [theta, plunge, phi], arm, settings.limits)
        degeneracy = int(configurations.degeneracy)
        if degeneracy:
            raise CommandRejected(
                f"(theta, p, phi) = {_fmt([theta, plunge, phi])} relative to arm {arm} is degenerate: "
                f"{TppDegeneracy(degeneracy).name.lower().replace('_', ' ')} (phi undefined)"
            )
        if not bool(configurations.valid[0]):
            unlimited = base_angles_from_tpp(settings.geometry, [theta, plunge, phi], arm).base_angles[0]
            raise CommandRejected(
                f"(theta, p, phi) = {_fmt([theta, plunge, phi])} relative to arm {arm} is unreachable on "
                "the operating branch: " + self._failure_text(configurations.failure[0], unlimited)
            )
        target = configurations.base_angles[0].copy()
        target[arm - 1] = theta
        return self._plan(start, start_time, "tpp", lambda q: self._joint_path(q, target))

    def plan_pointing(self, start: MotionState, pointing: ArrayLike, start_time: float) -> Plan:
        """Move to ``(tilt, azimuth, plunge)`` along the great circle, plunge interpolated
        linearly (constant when unchanged).

        In degraded mode the plunge is set by the stuck arm and the commanded one is
        ignored; an unreachable direction is replaced by the nearest reachable one.
        """
        tilt, azimuth, plunge = self._finite("pointing", pointing)
        self._check_tilt(tilt)
        direction = direction_from_tilt_azimuth(tilt, azimuth)
        start = self._pin_stuck(start)
        if self._stuck:
            return self._plan_degraded_direction(start, direction, start_time, "pointing")
        limits = self._settings.limits
        if not limits.plunge_lower <= plunge <= limits.plunge_upper:
            raise CommandRejected(self._plunge_text(plunge))
        return self._plan(
            start, start_time, "pointing", lambda q: self._pointing_path(q, direction, plunge, None, (tilt, azimuth))
        )

    def plan_direction(self, start: MotionState, direction: ArrayLike, start_time: float) -> Plan:
        """Slew to ``direction`` (base frame, any non-zero length) at the current plunge."""
        vector = self._finite("direction", direction)
        # Scale by the largest component before the norm: (0.1, 0, 1e200) would overflow
        # the sum of squares and (1e-201, 0, 1e-200) underflow it, yet both are valid.
        scale = float(np.max(np.abs(vector)))
        if scale == 0.0:
            raise CommandRejected("direction must be non-zero, got [0, 0, 0]")
        vector = vector / scale
        vector = vector / float(np.linalg.norm(vector))
        tilt = math.acos(max(-1.0, min(1.0, float(vector[2]))))
        self._check_tilt(tilt)
        start = self._pin_stuck(start)
        if self._stuck:
            return self._plan_degraded_direction(start, vector, start_time, "direction")
        return self._plan(start, start_time, "direction", lambda q: self._pointing_path(q, vector, None, None))

    def plan_stop(self, start: MotionState, start_time: float) -> Plan:
        """Brake every motor to rest at its acceleration limit and hold there.

        Braking at the limit stops each motor in the shortest distance, so it never passes
        a motor limit that the motion in progress respected.
        """
        start = self._pin_stuck(start) if len(self._stuck) < 2 else start
        brake = Brake(start.velocity, self._settings.max_acceleration.copy())
        duration = float(np.max(brake.stop_times))
        times = self._sample_times(duration, brake.stop_time_list)
        offset, rate, accel = brake.evaluate(times)
        positions = start.position + offset
        for motor, angle in self._stuck.items():
            positions[:, motor - 1] = angle
            rate[:, motor - 1] = 0.0
            accel[:, motor - 1] = 0.0
        trajectory = Trajectory(start_time, times, positions, rate, accel)
        end = positions[-1]
        pose = pointing_from_base_angles(self._settings.geometry, end)
        return Plan("stop", trajectory, end.copy(), pose, float("nan"), float("nan"), replacement="brake")

    # ------------------------------------------------------------------ validation
    def validate_trajectory_positions(self, positions: ArrayLike, from_start: bool = True) -> str | None:
        """Reason why base angles ``positions`` are unsafe, or None when all are safe.

        Parameters
        ----------
        positions : array_like, shape (N, 3)
            Base angles along a motion, rad.
        from_start : bool
            When true, ``positions[0]`` is where the joint is now, and the reach-margin
            and condition-number thresholds apply only to samples worse than it (a motion
            may always move away from a near-singular start); otherwise to every sample.

        Returns
        -------
        str or None
            The first violation of: the motor limits, a pose exists, the plunge limits,
            ``max_tilt``, ``min_reach_margin``, ``max_condition_number``.
        """
        return self._inspect(np.asarray(positions, dtype=float).reshape(-1, 3), None, from_start)[0]

    # ------------------------------------------------------------------ internals
    def _inspect(
        self,
        q: NDArray[np.float64],
        poses: NDArray[np.float64] | None,
        from_start: bool,
        target: Callable[[], str] | None = None,
    ) -> tuple[str | None, float, float]:
        """``(reason or None, smallest reach margin, largest condition number)``.

        With ``target`` (returns a description of the command; called only to word a
        reason), the last row is the target: it must meet the thresholds even when the
        start does not, and a reason about it starts with the description.
        """
        reason, margin, cond = self._inspect_rows(q, poses, from_start, target is not None)
        if reason is not None and target is not None and reason[0] == q.shape[0] - 1:
            return f"{target()} rejected: " + reason[1].replace("motion ", "target "), margin, cond
        return (reason[1] if reason is not None else None), margin, cond

    def _inspect_rows(
        self, q: NDArray[np.float64], poses: NDArray[np.float64] | None, from_start: bool, strict_last: bool
    ) -> tuple[tuple[int, str] | None, float, float]:
        """Like :meth:`_inspect`, the reason as (row, text).

        The common case, every row clear of every limit, is decided by a few whole-array
        comparisons (:meth:`_inspect_clear`); any doubt falls through to the row-by-row
        checks below, which find and word the first violation.
        """
        settings = self._settings
        if poses is None and q.shape[0] > 0:
            clear, poses = self._inspect_clear(q, None, from_start, strict_last)
        else:
            clear, _ = self._inspect_clear(q, poses, from_start, strict_last)
        if clear is not None:
            return None, clear[0], clear[1]
        nan = float("nan")

        def pick(bad: NDArray[np.bool_]) -> int:
            # Name the target's own problem before one on the way to it.
            if strict_last and bool(bad[-1]):
                return bad.shape[0] - 1
            return int(np.flatnonzero(bad)[0])

        if not np.all(np.isfinite(q)):
            k = pick(~np.all(np.isfinite(q), axis=-1))
            return (k, "non-finite base angle in the motion"), nan, nan
        below = q < settings.limits.lower - _ROUND_OFF
        above = q > settings.limits.upper + _ROUND_OFF
        if np.any(below | above):
            k = pick(np.any(below | above, axis=-1))
            arm = int(np.flatnonzero((below | above)[k])[0])
            return (int(k), "motion leaves the motor limits: " + self._limit_text(arm + 1, q[k, arm])), nan, nan
        if poses is None:
            poses = pointing_from_base_angles(settings.geometry, q)
        if not np.all(np.isfinite(poses)):
            k = pick(~np.all(np.isfinite(poses), axis=-1))
            return (k, f"motion passes base angles {_fmt(q[k])} rad where no pose exists "
                       "(collinear midpoints or vertical plane)"), nan, nan
        plunge = poses[:, 2]
        tol = _ROUND_OFF * settings.geometry.l
        bad = (plunge < settings.limits.plunge_lower - tol) | (plunge > settings.limits.plunge_upper + tol)
        if np.any(bad):
            k = pick(bad)
            return (k, "motion leaves the plunge limits: " + self._plunge_text(float(plunge[k]))), nan, nan
        steep = poses[:, 0] > settings.max_tilt + 1e-9
        if np.any(steep):
            k = pick(steep)
            return (k, f"motion reaches tilt {float(poses[k, 0]):.4f} rad "
                       f"above max_tilt {settings.max_tilt:.4f} rad"), nan, nan
        margin, cond = singularity_measures_unchecked(settings.geometry, q, poses)
        floor = np.full(q.shape[0], settings.min_reach_margin)
        ceiling = np.full(q.shape[0], settings.max_condition_number)
        if from_start:
            floor = np.minimum(floor, float(np.min(margin[0])))
            ceiling = np.maximum(ceiling, float(cond[0]))
        if strict_last:
            floor[-1] = settings.min_reach_margin
            ceiling[-1] = settings.max_condition_number
        low = margin < floor[:, None] - 1e-9
        if np.any(low):
            k = pick(np.any(low, axis=-1))
            arm = int(np.flatnonzero(low[k])[0])
            return (int(k), (
                f"arm {arm + 1}: reach margin {margin[k, arm]:.4f} rad below min_reach_margin "
                f"{settings.min_reach_margin:.4f} rad (too close to full reach, a singularity)"
            )), nan, nan
        high = ~(cond <= ceiling * (1.0 + 1e-9))
        if np.any(high):
            k = pick(high)
            return (k, (
                f"condition number {cond[k]:.4g} above max_condition_number "
                f"{settings.max_condition_number:.4g} at base angles {_fmt(q[k])} rad (too close to a singularity)"
            )), nan, nan
        return None, float(np.min(margin)), float(np.max(cond))

    def _inspect_clear(
        self, q: NDArray[np.float64], poses: NDArray[np.float64] | None, from_start: bool, strict_last: bool
    ) -> tuple[tuple[float, float] | None, NDArray[np.float64] | None]:
        """``((margin, cond), poses)`` when every row passes every check of
        :meth:`_inspect_rows`, else ``(None, poses or None)``.

        Each comparison is the negation of a violation test there with the same bounds, so
        "clear" here implies no violation there; ``nan`` fails every comparison and falls
        through. ``poses`` is computed when not given (once past the motor limits).
        """
        if q.shape[0] == 0:
            return None, poses
        if poses is None and q.shape[0] <= _SCALAR_ROWS:
            return self._inspect_clear_scalar(q, from_start, strict_last), None
        bounds = self._bounds()
        if not ((q >= bounds.q_low) & (q <= bounds.q_high)).all():
            return None, poses
        settings = self._settings
        if poses is None:
            poses = pointing_rows_unchecked(settings.geometry, q)
        if not ((poses >= bounds.pose_low) & (poses <= bounds.pose_high)).all():
            return None, poses
        margin, cond = singularity_measures_unchecked(settings.geometry, q, poses)
        return self._clear_of_singularities(margin.min(axis=1).tolist(), cond.tolist(), from_start, strict_last), poses

    def _inspect_clear_scalar(
        self, q: NDArray[np.float64], from_start: bool, strict_last: bool
    ) -> tuple[float, float] | None:
        """:meth:`_inspect_clear` of a few rows without poses, in plain floats per row."""
        bounds = self._bounds()
        q_low, q_high = bounds.q_low.tolist(), bounds.q_high.tolist()
        (_, _, plunge_low), (_, _, plunge_high) = bounds.pose_low.tolist(), bounds.pose_high.tolist()
        tilt_high = float(bounds.pose_high[0])
        geometry = self._settings.geometry
        row_margin, matrices = [], []
        for row in q.tolist():
            if not all(low <= angle <= high for low, angle, high in zip(q_low, row, q_high)):
                return None
            inspected = inspect_base_angles_scalar(geometry, row)
            if inspected is None:
                return None
            (tilt, _, plunge), margins, matrix = inspected
            if not (tilt <= tilt_high and plunge_low <= plunge <= plunge_high):
                return None
            row_margin.append(min(margins))
            matrices.append(matrix)
        stacked = np.array(matrices)
        if not math.isfinite(float(stacked.sum())):
            return None
        singular_values = np.linalg.svd(stacked, compute_uv=False)
        smallest = singular_values[:, -1]
        if not smallest.min() > 0.0:
            return None
        return self._clear_of_singularities(row_margin, (singular_values[:, 0] / smallest).tolist(),
                                            from_start, strict_last)

    def _clear_of_singularities(
        self, row_margin: list[float], row_cond: list[float], from_start: bool, strict_last: bool
    ) -> tuple[float, float] | None:
        """``(smallest margin, largest condition number)`` when every row meets the
        thresholds of :meth:`_inspect_rows` (smallest margin and condition number per row
        given), else None."""
        settings = self._settings
        if not math.isfinite(sum(row_margin) + sum(row_cond)):
            return None
        floor, ceiling = settings.min_reach_margin, settings.max_condition_number
        if from_start:
            floor, ceiling = min(floor, row_margin[0]), max(ceiling, row_cond[0])
        body = len(row_margin) - 1 if strict_last else len(row_margin)
        if body > 0 and not (
            min(row_margin[:body]) >= floor - 1e-9 and max(row_cond[:body]) <= ceiling * (1.0 + 1e-9)
        ):
            return None
        if strict_last and not (
            row_margin[-1] >= settings.min_reach_margin - 1e-9
            and row_cond[-1] <= settings.max_condition_number * (1.0 + 1e-9)
        ):
            return None
        return min(row_margin), max(row_cond)

    def _bounds(self) -> "_Bounds":
        """The inspection bounds of the current settings (cached per settings object)."""
        cached = self._bounds_cache
        if cached is not None and cached[0] is self._settings:
            return cached[1]
        settings = self._settings
        limits = settings.limits
        tol = _ROUND_OFF * settings.geometry.l
        big = np.finfo(float).max
        bounds = _Bounds(
            q_low=limits.lower - _ROUND_OFF,
            q_high=limits.upper + _ROUND_OFF,
            # (tilt, azimuth, plunge): azimuth only finite.
            pose_low=np.array([-big, -big, limits.plunge_lower - tol]),
            pose_high=np.array([settings.max_tilt + 1e-9, big, limits.plunge_upper + tol]),
        )
        self._bounds_cache = (settings, bounds)
        return bounds

    def _finite(self, name: str, values: ArrayLike) -> NDArray[np.float64]:
        try:
            return _vector(name, values).copy()
        except ValueError as error:
            raise CommandRejected(str(error)) from None

    def _require_movable(self) -> None:
        if len(self._stuck) >= 2:
            motors = " and ".join(str(m) for m in sorted(self._stuck))
            raise CommandRejected(f"motors {motors} are stuck: the joint is fixed, no motion is possible")

    def _pin_stuck(self, start: MotionState) -> MotionState:
        """The start with every stuck motor at its stuck angle and at rest."""
        if not self._stuck:
            return start
        self._require_movable()
        position, velocity = start.position.copy(), start.velocity.copy()
        for motor, angle in self._stuck.items():
            position[motor - 1] = angle
            velocity[motor - 1] = 0.0
        return MotionState(position, velocity)

    def _check_tilt(self, tilt: float) -> None:
        if tilt < 0.0:
            raise CommandRejected(f"tilt = {tilt:.4g} rad must be >= 0")
        if tilt > self._settings.max_tilt:
            raise CommandRejected(f"tilt = {tilt:.4f} rad exceeds max_tilt {self._settings.max_tilt:.4f} rad")

    def _check_motor_limits(self, target: NDArray[np.float64], what: str) -> None:
        limits = self._settings.limits
        outside = (target < limits.lower) | (target > limits.upper)
        if np.any(outside):
            arm = int(np.flatnonzero(outside)[0]) + 1
            raise CommandRejected(f"{what} {_fmt(target)} rad rejected: "
                                  + self._limit_text(arm, float(target[arm - 1])))

    def _limit_text(self, arm: int, angle: float) -> str:
        limits = self._settings.limits
        lower, upper = limits.lower[arm - 1], limits.upper[arm - 1]
        if angle < lower:
            return f"arm {arm}: theta{arm} = {angle:.4f} rad below the lower motor limit {lower:.4f} rad"
        if angle > upper:
            return f"arm {arm}: theta{arm} = {angle:.4f} rad above the upper motor limit {upper:.4f} rad"
        return f"arm {arm}: theta{arm} = {angle:.4f} rad within its motor limits"

    def _plunge_text(self, plunge: float) -> str:
        limits = self._settings.limits
        return f"plunge = {plunge:.5g} outside the plunge limits [{limits.plunge_lower:.5g}, {limits.plunge_upper:.5g}]"

    def _failure_text(self, failure: ArrayLike, unlimited: NDArray[np.float64]) -> str:
        """Per-arm reasons, with the offending angle and limit for motor-limit failures."""
        codes = np.asarray(failure, dtype=np.int64).reshape(-1)
        unlimited = np.asarray(unlimited, dtype=float).reshape(-1)
        parts = []
        for index, code in enumerate(codes):
            if code == Failure.MOTOR_LIMIT and np.isfinite(unlimited[index]):
                parts.append(self._limit_text(index + 1, float(unlimited[index])))
            elif code == Failure.MOTOR_LIMIT:
                parts.append(f"arm {index + 1}: outside the motor limits")
            elif code == Failure.FULL_REACH:
                parts.append(f"arm {index + 1}: beyond full reach")
            elif code == Failure.PLUNGE_LIMIT:
                return "plunge outside the plunge limits"
            elif code == Failure.TILT_RANGE:
                return "tilt of 180 deg has no mirror plane"
        return "; ".join(parts) if parts else "unreachable"

    def _require_operating_branch(self, start: NDArray[np.float64], solved: NDArray[np.float64]) -> None:
        """Pointing paths are solved on the knee-out branch: the start must lie on it."""
        if not np.all(np.abs(solved - start) <= 1e-6):
            raise CommandRejected(
                f"the current base angles {_fmt(start)} rad are not on the operating (knee-out) branch "
                f"(which gives {_fmt(solved)} rad for the same pose): use a base-angle command to return to it"
            )

    def _joint_path(self, start: NDArray[np.float64], target: NDArray[np.float64]) -> JointPath:
        """Straight line in base angles, validated at every ``_PATH_RESOLUTION`` rad."""
        samples = max(2, int(math.ceil(float(np.max(np.abs(target - start))) / _PATH_RESOLUTION)) + 1)
        grid_s = np.linspace(0.0, 1.0, samples)
        grid_q = start + grid_s[:, None] * (target - start)
        grid_q[-1] = target
        # Finite by construction (start and target are), so the unvalidated core applies.
        poses = pointing_rows_unchecked(self._settings.geometry, grid_q)
        reason, margin, cond = self._inspect(grid_q, poses, True, lambda: f"target base angles {_fmt(target)} rad")
        if reason is not None:
            raise CommandRejected(reason)
        return JointPath(grid_s, grid_q, poses[-1].copy(), 0.0, True, None, margin, cond)

    def _pointing_path(
        self,
        start: NDArray[np.float64],
        direction: NDArray[np.float64],
        plunge: float | None,
        stuck: tuple[int, float] | None,
        target_angles: tuple[float, float] | None = None,
    ) -> JointPath:
        """Great circle from the pose of ``start`` to unit ``direction``.

        The plunge is interpolated linearly to ``plunge`` (None: held), or follows from
        the stuck arm when ``stuck`` = (motor, angle). ``target_angles`` = (tilt, azimuth)
        of the command, reported in reasons.
        """
        settings = self._settings
        start_pose = pointing_from_base_angles(settings.geometry, start)
        if not np.all(np.isfinite(start_pose)):
            raise CommandRejected(f"the current base angles {_fmt(start)} rad have no pose")
        start_tilt, start_azimuth, start_plunge = start_pose.tolist()
        sin_tilt = math.sin(start_tilt)
        start_direction = np.array(
            [sin_tilt * math.cos(start_azimuth), sin_tilt * math.sin(start_azimuth), math.cos(start_tilt)]
        )
        end_plunge = start_plunge if plunge is None else float(plunge)
        # numpy's arccos, not math.acos: they differ in the last bit, and the original
        # arithmetic is kept bit for bit where it is cheap to.
        angle = float(np.arccos(max(-1.0, min(1.0, float(start_direction @ direction)))))
        plunge_change = abs(end_plunge - start_plunge) / settings.geometry.l
        samples = max(3, int(math.ceil(max(angle, plunge_change) / _PATH_RESOLUTION)) + 1)
        grid_s = np.linspace(0.0, 1.0, samples)
        # Clear of antipodal directions the great circle is well defined and every
        # interpolated direction is a finite unit vector, so the kinematics' validation
        # cannot fail and is skipped; near-antipodal paths keep the validating calls.
        regular = math.pi - angle >= 1e-9
        sin_angle = math.sin(angle)

        if stuck is None:
            if not regular:
                if end_plunge == start_plunge:
                    grid_poses = constant_plunge_path(start_direction, direction, start_plunge, samples)
                else:
                    tilt, azimuth = tilt_azimuth_from_direction(slerp(start_direction, direction, grid_s))
                    grid_poses = np.stack([tilt, azimuth, start_plunge + grid_s * (end_plunge - start_plunge)], axis=-1)
            elif end_plunge == start_plunge:
                # constant_plunge_path without its validation: it normalises both ends and
                # takes the angle between them with numpy's sin.
                a, e = unit_vector(start_direction), unit_vector(direction)
                unit_angle = float(np.arccos(max(-1.0, min(1.0, float(a @ e)))))
                grid_poses = great_circle_poses(a, e, unit_angle, float(np.sin(unit_angle)), grid_s, start_plunge, 0.0)
            else:
                grid_poses = great_circle_poses(
                    start_direction, direction, angle, math.sin(angle), grid_s, start_plunge, end_plunge - start_plunge
                )
            if target_angles is not None:
                # The commanded azimuth (any turn), so the status shows what was asked.
                grid_poses[-1, :2] = target_angles
            # Every pose is finite with tilt in [0, pi]: the unvalidated IK applies; the
            # full one explains a failure.
            grid_q, reachable = knee_out_base_angles_unchecked(settings.geometry, grid_poses, settings.limits)
            if not reachable.all():
                ik = base_angles_from_pointing(settings.geometry, grid_poses, limits=settings.limits)
                bad = np.flatnonzero(~ik.reachable)
                k = samples - 1 if not ik.reachable[-1] else int(bad[0])
                unlimited = base_angles_from_pointing(settings.geometry, grid_poses[k]).base_angles
                where = (
                    f"pointing {_fmt(grid_poses[k])} unreachable on the operating branch"
                    if k == samples - 1
                    else f"the great circle leaves the workspace at {100.0 * grid_s[k]:.0f}% "
                    f"(pointing {_fmt(grid_poses[k])})"
                )
                raise CommandRejected(f"{where}: " + self._failure_text(ik.failure[k], unlimited))

            def solve(s: NDArray[np.float64]) -> NDArray[np.float64]:
                if not regular:
                    t, a = tilt_azimuth_from_direction(slerp(start_direction, direction, s))
                    poses = np.stack([t, a, start_plunge + s * (end_plunge - start_plunge)], axis=-1)
                    return base_angles_from_pointing(settings.geometry, poses, limits=settings.limits).base_angles
                poses = great_circle_poses(
                    start_direction, direction, angle, sin_angle, s, start_plunge, end_plunge - start_plunge
                )
                return knee_out_base_angles_unchecked(settings.geometry, poses, settings.limits)[0]

        else:
            motor, stuck_angle = stuck
            tilt, azimuth = tilt_azimuth_from_direction(slerp(start_direction, direction, grid_s))
            solved = pointing_with_stuck_motor(settings.geometry, settings.limits, motor, stuck_angle, tilt, azimuth)
            if not np.all(solved.reachable):
                k = int(np.flatnonzero(~solved.reachable)[0])
                raise CommandRejected(
                    f"degraded mode (motor {motor} stuck at {stuck_angle:.4f} rad): the great circle leaves the "
                    f"reduced workspace at {100.0 * grid_s[k]:.0f}% (tilt {float(tilt[k]):.4f}, azimuth "
                    f"{float(azimuth[k]):.4f} rad): " + self._failure_text(solved.failure[k], np.full(3, np.nan))
                )
            grid_q = solved.base_angles
            grid_poses = np.stack([tilt, azimuth, solved.plunge], axis=-1)

            def solve(s: NDArray[np.float64]) -> NDArray[np.float64]:
                t, a = tilt_azimuth_from_direction(slerp(start_direction, direction, s))
                return pointing_with_stuck_motor(settings.geometry, settings.limits, motor, stuck_angle,
                                                 t, a).base_angles

        self._require_operating_branch(start, grid_q[0])
        # The path starts at the current base angles exactly, not at their IK image.
        grid_q[0] = start
        reason, margin, cond = self._inspect(grid_q, grid_poses, True,
                                             lambda: f"target pointing {_fmt(grid_poses[-1])}")
        if reason is not None:
            raise CommandRejected(reason)
        return JointPath(grid_s, grid_q, grid_poses[-1].copy(), angle, False, solve, margin, cond)

    def _plan_degraded_direction(
        self, start: MotionState, direction: NDArray[np.float64], start_time: float, scheme: str
    ) -> Plan:
        settings = self._settings
        (motor, angle), = self._stuck.items()
        # Project onto the part of the reduced workspace that the path checks accept:
        # inside max_tilt and clear of the full-reach boundary by a little more than the
        # reach-margin threshold.
        nearest = nearest_reachable_direction(
            settings.geometry, settings.limits, motor, angle, direction,
            min_reach_margin=settings.min_reach_margin + _PROJECTION_CLEARANCE,
            max_tilt=settings.max_tilt - _PROJECTION_CLEARANCE,
        )
        if nearest is None:
            raise CommandRejected(f"degraded mode: with motor {motor} stuck at {angle:.4f} rad "
                                  "no direction is reachable")
        executed, error = np.asarray(nearest[0], dtype=float), float(nearest[1])
        tilt = math.acos(max(-1.0, min(1.0, float(executed[2]))))
        if tilt > settings.max_tilt:
            raise CommandRejected(
                f"degraded mode: the nearest reachable direction has tilt {tilt:.4f} rad above max_tilt "
                f"{settings.max_tilt:.4f} rad"
            )
        plan = self._plan(start, start_time, scheme, lambda q: self._pointing_path(q, executed, None, (motor, angle)))
        note = ""
        if error > 0.0:
            note = (
                f"degraded mode: direction unreachable with motor {motor} stuck at {angle:.4f} rad; executing the "
                f"nearest reachable direction {_fmt(executed)}, pointing error {error:.4f} rad"
            )
        return replace(plan, pointing_error=error, note=note)

    def _sample_times(self, duration: float, knots: Sequence[float]) -> NDArray[np.float64]:
        """Uniform times every ``point_period`` or less plus the knots, 0 to ``duration``
        (:func:`~canfield_ros.core.time_law.trajectory_sample_times` within the plan limits)."""
        try:
            return trajectory_sample_times(
                duration, knots, self._settings.point_period, MAX_PLAN_POINTS, MAX_PLAN_DURATION)
        except ValueError as error:
            raise CommandRejected(str(error)) from None

    def _plan(
        self,
        start: MotionState,
        start_time: float,
        scheme: str,
        make_path: Callable[[NDArray[np.float64]], JointPath],
    ) -> Plan:
        settings = self._settings
        moving = bool(np.any(np.abs(start.velocity) > _MOVING_SPEED))
        # Every attempt brakes at the full acceleration limit and gives the path the full
        # budget, so the brake, its check, the path and its rate caps are shared.
        brake = Brake(start.velocity if moving else np.zeros(ARM_COUNT), settings.max_acceleration)
        path_start = start.position + brake.travel
        if moving:
            reason = self.validate_trajectory_positions(np.vstack([start.position, path_start]))
            if reason is not None:
                raise CommandRejected(f"braking from the current motion: {reason}")
            # (label, overlapped)
            attempts = [("blend", True), ("brake-then-go", False)]
        else:
            attempts = [("rest", False)]
        path = make_path(path_start)
        rate, accel = path.rate_caps(settings.max_velocity, settings.max_acceleration, settings.max_slew_rate)
        if not (rate > 0.0 and accel > 0.0):
            raise CommandRejected("the path cannot be timed within the velocity and acceleration limits")
        brake_time = float(np.max(brake.stop_times)) if moving else 0.0
        last_reason = ""
        laws = [TrapezoidTimeLaw.fastest(rate, accel, delay=0.0 if overlap else brake_time) for _, overlap in attempts]
        if not path.stationary and not all(law.rate > 0.0 for law in laws):
            # Never an "accepted" plan that does not move.
            raise CommandRejected(
                f"the path cannot be timed: rate cap {rate:.6g} 1/s, acceleration cap {accel:.6g} 1/s^2")
        prepared: list[_Samples | None] = [None] * len(attempts)
        # Most blends are refused at their first point already (the brake decelerates at
        # the full limit and the path starts accelerating): decide that from the exact
        # values of that point before building the whole blend. A refused blend's reason
        # is never shown (the brake-then-go attempt always follows and sets its own).
        blend_refused = moving and self._refused_at_start(path, laws[0], brake)
        if len(attempts) > 1 and not path.linear and path.solve is not None:
            # The blend is refused more often than not, so the brake-then-go timing usually
            # runs too: solve the samples of both in one IK call (its cost is mostly per
            # call, not per sample, and each sample's result does not depend on the batch).
            timings = [self._law_samples(law, brake, brake_time) for law in laws]
            solved = path.solve(np.concatenate([timing[1] for timing in timings]))
            first_count = timings[0][1].size
            prepared = [(*timings[0], solved[:first_count]), (*timings[1], solved[first_count:])]
        for (label, overlap), law, samples in zip(attempts, laws, prepared):
            if label == "blend" and blend_refused:
                # The full blend would still have been refused for samples off the exact
                # path; a linear path's samples are always finite.
                if samples is not None and not np.isfinite(samples[4]).all():
                    raise CommandRejected("the path leaves the workspace between its validation samples")
                continue
            trajectory = self._timed(path, law, brake, start, path_start, start_time, brake_time, samples)
            if trajectory is None:
                raise CommandRejected("the path leaves the workspace between its validation samples")
            ratio = self._limit_ratio(trajectory)
            accept = _BLEND_ACCEPT if label == "blend" else 1.0 + 1e-6
            if ratio > accept and not overlap:
                # A curved path whose sampled derivatives underestimated the peak (the
                # brake alone is within the limits by construction and ends before the
                # path starts): slow the path down by the excess and evaluate again.
                for _ in range(3):
                    stretch = ratio * 1.01
                    law = TrapezoidTimeLaw.fastest(law.rate / stretch, law.acceleration / stretch**2, law.delay)
                    trajectory = self._timed(path, law, brake, start, path_start, start_time, brake_time)
                    if trajectory is None:
                        raise CommandRejected("the path leaves the workspace between its validation samples")
                    ratio = self._limit_ratio(trajectory)
                    if ratio <= accept:
                        break
            if ratio > accept:
                last_reason = f"replacing the current motion would exceed the limits ({ratio:.3f} of the limit)"
                continue
            margin, cond = path.reach_margin, path.condition_number
            if moving and brake_time > 0.0:
                # Off the validated path while the brake and the path overlap.
                window = trajectory.positions[trajectory.times <= brake_time + 1e-9]
                reason, window_margin, window_cond = self._inspect(window, None, from_start=True)
                if reason is not None:
                    last_reason = f"replacing the current motion: {reason}"
                    continue
                margin, cond = min(margin, window_margin), max(cond, window_cond)
            return Plan(
                scheme=scheme,
                trajectory=trajectory,
                target_base_angles=trajectory.positions[-1].copy(),
                target_pointing=path.end_pose,
                reach_margin=margin,
                condition_number=cond,
                replacement=label,
            )
        raise CommandRejected(last_reason or "cannot plan the motion")

    def _refused_at_start(self, path: JointPath, law: TrapezoidTimeLaw, brake: Brake) -> bool:
        """True when the overlapped (blend) timing ``law`` of ``path`` with ``brake`` is
        refused by its first trajectory point alone.

        Bit for bit the values that :meth:`_timed` gives the point at ``t = 0`` (where
        ``s = ds/dt = 0``, ``d^2s/dt^2`` is the law's acceleration and the brake rate is
        the start velocity) and the ratio :meth:`_limit_ratio` takes of them; a lower
        bound of the whole trajectory's ratio, so True implies that the full blend is
        refused. False (build the blend) whenever the law is not a regular one from 0.
        """
        if not (law.rate > 0.0 and law.delay == 0.0 and law.ramp > 0.0 and law.duration > 0.0):
            return False
        settings = self._settings
        stuck = self._stuck
        acceleration = law.acceleration
        ratio = 0.0
        for arm, (first, velocity, deceleration, max_velocity, max_acceleration, stop) in enumerate(
            zip(
                path.first[0].tolist(),
                brake.velocity.tolist(),
                brake.deceleration.tolist(),
                settings.max_velocity.tolist(),
                settings.max_acceleration.tolist(),
                brake.stop_times.tolist(),
            )
        ):
            if arm + 1 in stuck:
                continue  # its column is zeroed
            path_accel = first * acceleration
            if stop > 0.0:
                signed = math.copysign(deceleration, velocity) if velocity != 0.0 else 0.0
                rate, accel = velocity, path_accel - signed
            else:
                rate, accel = 0.0, path_accel
            ratio = max(ratio, abs(rate) / max_velocity, abs(accel) / max_acceleration)
        return ratio > _BLEND_ACCEPT

    def _limit_ratio(self, trajectory: Trajectory) -> float:
        """Largest fraction of a velocity limit or sqrt of an acceleration limit used."""
        settings = self._settings
        ratio_v = float(np.max(np.abs(trajectory.velocities) / settings.max_velocity))
        ratio_a = float(np.max(np.abs(trajectory.accelerations) / settings.max_acceleration))
        return max(ratio_v, ratio_a)

    def _law_samples(
        self, law: TrapezoidTimeLaw, brake: Brake, brake_time: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Trajectory times (s, from 0) of ``law`` with ``brake``, and ``s, ds/dt, d^2s/dt^2``
        there."""
        duration = max(law.delay + law.duration, brake_time)
        times = self._sample_times(duration, law.knots + brake.stop_time_list)
        s, s_rate, s_accel = law.evaluate(times)
        return times, s, s_rate, s_accel

    def _timed(
        self,
        path: JointPath,
        law: TrapezoidTimeLaw,
        brake: Brake,
        start: MotionState,
        path_start: NDArray[np.float64],
        start_time: float,
        brake_time: float,
        samples: "_Samples | None" = None,
    ) -> Trajectory | None:
        """The trajectory ``path(s(t))`` plus the brake's remaining travel; None if the exact
        path leaves the limits between validation samples.

        ``samples`` are the law's samples and the path solved there when the caller already
        has them (see :meth:`_law_samples`).
        """
        if samples is None:
            times, s, s_rate, s_accel = self._law_samples(law, brake, brake_time)
            solved = None
        else:
            times, s, s_rate, s_accel, solved = samples
        q, first, second = path.derivatives(s, solved)
        if not np.all(np.isfinite(q)):
            return None
        velocities = first * s_rate[:, None]
        accelerations = second * (s_rate**2)[:, None] + first * s_accel[:, None]
        offset, brake_rate, brake_accel = brake.evaluate(times)
        # q0 at t = 0, exactly on the path once the brake has stopped.
        positions = q + (start.position + offset - path_start)
        positions[0] = start.position
        velocities = velocities + brake_rate
        accelerations = accelerations + brake_accel
        for motor, angle in self._stuck.items():
            positions[:, motor - 1] = angle
            velocities[:, motor - 1] = 0.0
            accelerations[:, motor - 1] = 0.0
        if times.size == 1:
            velocities = np.zeros_like(positions)
            accelerations = np.zeros_like(positions)
        else:
            # The motion ends at rest.
            velocities[-1] = 0.0
            accelerations[-1] = 0.0
        return Trajectory(start_time, times, positions, velocities, accelerations)
