"""Setpoint streaming for the CAN bridge: sampling, limiting and validation, no ROS.

The bridge streams one target position per motor at every SYNC (CiA 402 cyclic
synchronous position mode). This module computes that stream from what the user asked
for, and nothing else: it knows neither messages nor buses, so every rule is unit-tested
in isolation.

Angles are the base angles θ_i of ``docs/kinematics-conventions.md`` in radians, ordered
θ1, θ2, θ3 (shape ``(3,)``); times are seconds on one monotonic clock chosen by the
caller (the bridge uses :func:`time.monotonic`).

Rules
-----
- A goal is either a single held position (:meth:`SetpointStream.set_target`) or a
  trajectory (:meth:`SetpointStream.set_trajectory`), sampled at every step: cubic
  Hermite between points when the points carry velocities, linear otherwise.
- Whatever the goal, the streamed setpoint never exceeds the per-motor velocity and
  acceleration limits, and brakes in time not to cross the motor limits.
- The first setpoint after :meth:`SetpointStream.reset` is the measured position: the
  stream never jumps. A new trajectory starts from the current setpoint.
- Commands are validated at the boundary (:func:`validate_positions`,
  :func:`make_trajectory`): NaN, inf, wrong shapes, positions outside the motor limits
  and non-increasing times raise ValueError naming the bad value, and the stream keeps
  its last good goal.
- The work of one command is bounded: a trajectory has at most
  :data:`MAX_TRAJECTORY_POINTS` points over at most :data:`MAX_TRAJECTORY_DURATION`, and
  Hermite velocities at most ``max_velocity``; anything larger is refused before it costs
  more than its size check. Messages name the problem, never the whole payload.
- :meth:`SetpointStream.halt` drops the goal and brakes to a stop under the acceleration
  limit; until :meth:`SetpointStream.reset` the stream refuses new goals.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from canfield_ros.core import validation

__all__ = [
    'JOINT_NAMES', 'NUM_MOTORS', 'MAX_TRAJECTORY_POINTS', 'MAX_TRAJECTORY_DURATION',
    'VELOCITY_TOLERANCE',
    'MotionLimits', 'Trajectory', 'SetpointStream',
    'validate_positions', 'make_trajectory', 'order_by_joint_names', 'braking_velocity',
]

#: Joint (motor) names in stream order: θ1, θ2, θ3 of the kinematics conventions.
JOINT_NAMES: tuple[str, str, str] = ('theta1', 'theta2', 'theta3')
NUM_MOTORS = 3

#: Most points one trajectory may have. Bounds the work one message costs the bridge
#: (its validation runs under the lock of the SYNC thread): 5000 points are 100 s of
#: motion at the controller's 20 ms point period.
MAX_TRAJECTORY_POINTS = 5000

#: Longest trajectory accepted, from ``time_from_start`` 0 to the last point (s).
MAX_TRAJECTORY_DURATION = 600.0

#: Relative round-off allowed on a Hermite velocity at the limit (a planner that times a
#: motion at exactly ``max_velocity`` may land a few ulps above it).
VELOCITY_TOLERANCE = 1e-6


def _as_vector(name: str, value: npt.ArrayLike, length: int = NUM_MOTORS) -> np.ndarray:
    """Return ``value`` as a finite float vector of ``length`` or raise ValueError."""
    return validation.vector(name, value, length)


@dataclass(frozen=True)
class MotionLimits:
    """Per-motor limits of the streamed setpoint.

    Attributes
    ----------
    lower, upper : numpy.ndarray, shape (3,)
        Motor limits of θ_i, radians; ``lower < upper``.
    max_velocity : numpy.ndarray, shape (3,)
        Largest |dθ_i/dt| of the setpoint, rad/s, > 0.
    max_acceleration : numpy.ndarray, shape (3,)
        Largest |d²θ_i/dt²| of the setpoint, rad/s², > 0.
    """

    lower: np.ndarray
    upper: np.ndarray
    max_velocity: np.ndarray
    max_acceleration: np.ndarray

    def __post_init__(self) -> None:
        for name in ('lower', 'upper', 'max_velocity', 'max_acceleration'):
            vector = _as_vector(name, getattr(self, name))
            vector.setflags(write=False)
            object.__setattr__(self, name, vector)
        if np.any(self.lower >= self.upper):
            raise ValueError(f'motor limits lower = {self.lower.tolist()} must be below '
                             f'upper = {self.upper.tolist()} for every motor')
        if np.any(self.max_velocity <= 0.0):
            raise ValueError(f'max_velocity = {self.max_velocity.tolist()} must be > 0')
        if np.any(self.max_acceleration <= 0.0):
            raise ValueError(f'max_acceleration = {self.max_acceleration.tolist()} must be > 0')

    @classmethod
    def uniform(cls, lower: float | Sequence[float], upper: float | Sequence[float],
                max_velocity: float | Sequence[float],
                max_acceleration: float | Sequence[float]) -> MotionLimits:
        """Build limits from scalars (same for every motor) or 3-sequences."""
        return cls(*(np.broadcast_to(np.asarray(v, dtype=np.float64), (NUM_MOTORS,)).copy()
                     for v in (lower, upper, max_velocity, max_acceleration)))


def validate_positions(positions: npt.ArrayLike, limits: MotionLimits,
                       name: str = 'position') -> np.ndarray:
    """Check a setpoint against the motor limits.

    Parameters
    ----------
    positions : array_like, shape (3,)
        θ1, θ2, θ3 in radians.
    limits : MotionLimits
        Motor limits.
    name : str
        What to call the value in the error message.

    Returns
    -------
    numpy.ndarray, shape (3,)
        The positions as floats.

    Raises
    ------
    ValueError
        If the shape is wrong, a value is NaN or infinite, or outside
        ``[limits.lower, limits.upper]``.
    """
    vector = _as_vector(name, positions)
    outside = (vector < limits.lower) | (vector > limits.upper)
    if np.any(outside):
        bad = ', '.join(f'{JOINT_NAMES[i]} = {vector[i]:.6g} rad not in '
                        f'[{limits.lower[i]:.6g}, {limits.upper[i]:.6g}]'
                        for i in np.flatnonzero(outside))
        raise ValueError(f'{name} outside the motor limits: {bad}')
    return vector


def order_by_joint_names(joint_names: Sequence[str]) -> np.ndarray:
    """Index array that reorders values given in ``joint_names`` order into stream order.

    Parameters
    ----------
    joint_names : sequence of str
        A permutation of :data:`JOINT_NAMES`.

    Returns
    -------
    numpy.ndarray of int, shape (3,)
        ``values[order]`` is ordered θ1, θ2, θ3.

    Raises
    ------
    ValueError
        If the names are not exactly the three joint names.
    """
    names = list(joint_names)
    if len(names) != NUM_MOTORS or sorted(names) != sorted(JOINT_NAMES):
        raise ValueError(f'joint_names = {validation.show(names)} must be the three names '
                         f'{list(JOINT_NAMES)} in any order')
    return np.array([names.index(name) for name in JOINT_NAMES], dtype=np.intp)


@dataclass(frozen=True)
class Trajectory:
    """A validated joint trajectory in stream order.

    Attributes
    ----------
    start_time : float
        Stream-clock time (s) at which ``times`` is zero.
    times : numpy.ndarray, shape (N,)
        Strictly increasing times from start, seconds, ``times[0] >= 0``.
    positions : numpy.ndarray, shape (N, 3)
        θ_i at each time, radians.
    velocities : numpy.ndarray, shape (N, 3) or None
        dθ_i/dt at each time, rad/s; None means linear interpolation.
    """

    start_time: float
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None

    @property
    def end_time(self) -> float:
        """Stream-clock time of the last point (s)."""
        return self.start_time + float(self.times[-1])

    def sample(self, t: float) -> np.ndarray:
        """Position of the trajectory at stream time ``t``.

        Before the first point the first position holds; after the last point the last
        one holds.

        Parameters
        ----------
        t : float
            Stream-clock time, seconds.

        Returns
        -------
        numpy.ndarray, shape (3,)
            θ_i in radians.
        """
        tau = t - self.start_time
        times = self.times
        if tau <= times[0]:
            return self.positions[0].copy()
        if tau >= times[-1]:
            return self.positions[-1].copy()
        k = int(np.searchsorted(times, tau, side='right')) - 1
        h = times[k + 1] - times[k]
        s = (tau - times[k]) / h
        p0, p1 = self.positions[k], self.positions[k + 1]
        if self.velocities is None:
            return p0 + s * (p1 - p0)
        v0, v1 = self.velocities[k], self.velocities[k + 1]
        s2, s3 = s * s, s * s * s
        h00 = 2.0 * s3 - 3.0 * s2 + 1.0
        h10 = s3 - 2.0 * s2 + s
        h01 = -2.0 * s3 + 3.0 * s2
        h11 = s3 - s2
        return h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1


def _describe_values(values: np.ndarray, limit: int = 4) -> str:
    """At most ``limit`` values of an array and its size: a message must not echo a payload."""
    flat = np.asarray(values, dtype=np.float64).reshape(-1)
    shown = ', '.join(f'{v:.6g}' for v in flat[:limit].tolist())
    more = f', ... ({flat.size} values)' if flat.size > limit else ''
    return f'[{shown}{more}]'


def make_trajectory(start_time: float, times: npt.ArrayLike, positions: npt.ArrayLike,
                    velocities: npt.ArrayLike | None, limits: MotionLimits) -> Trajectory:
    """Validate a trajectory given in stream order.

    The work is bounded by the size limits, checked first: at most
    :data:`MAX_TRAJECTORY_POINTS` points spanning at most :data:`MAX_TRAJECTORY_DURATION`,
    every check vectorised (the bridge calls this under the lock its SYNC thread takes).
    Error messages name the problem and at most a few values, never the whole payload.

    Parameters
    ----------
    start_time : float
        Stream-clock time (s) of ``times`` = 0.
    times : array_like, shape (N,)
        Times from start, seconds: finite, ``>= 0``, strictly increasing, the last at
        most :data:`MAX_TRAJECTORY_DURATION`; ``1 <= N <= MAX_TRAJECTORY_POINTS``.
    positions : array_like, shape (N, 3)
        θ_i per point, radians, inside the motor limits.
    velocities : array_like, shape (N, 3), or None
        dθ_i/dt per point (rad/s), finite and at most ``limits.max_velocity`` in
        magnitude (relative round-off :data:`VELOCITY_TOLERANCE`), or None for linear
        interpolation. A Hermite velocity above the limit would swing the sampled path
        away from its points.
    limits : MotionLimits
        Motor limits every point must respect.

    Returns
    -------
    Trajectory

    Raises
    ------
    ValueError
        Naming the bad value: empty or too many points, wrong shapes, NaN/inf, negative
        or non-increasing times, too long, a point outside the motor limits, a velocity
        above the limit.
    """
    if not math.isfinite(start_time):
        raise ValueError(f'trajectory start time {validation.show(start_time)} is not finite')
    for name, value in (('times', times), ('positions', positions), ('velocities', velocities)):
        # Refuse an oversized payload before converting it (the conversion alone grows
        # with the message).
        try:
            size = len(value)  # type: ignore[arg-type]
        except TypeError:
            continue
        if size > MAX_TRAJECTORY_POINTS:
            raise ValueError(f'trajectory has {size} points ({name}): more than '
                             f'MAX_TRAJECTORY_POINTS = {MAX_TRAJECTORY_POINTS}')
    try:
        times_array = np.asarray(times, dtype=np.float64)
        positions_array = np.asarray(positions, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError('trajectory times and positions must be numbers') from None
    if times_array.ndim != 1 or times_array.size == 0:
        raise ValueError(f'trajectory needs at least one point, got times shape '
                         f'{times_array.shape}')
    count = times_array.size
    if count > MAX_TRAJECTORY_POINTS:
        raise ValueError(f'trajectory has {count} points: more than MAX_TRAJECTORY_POINTS = '
                         f'{MAX_TRAJECTORY_POINTS}')
    if positions_array.shape != (count, NUM_MOTORS):
        raise ValueError(f'trajectory positions must have shape ({count}, {NUM_MOTORS}), '
                         f'got {positions_array.shape}')
    finite_times = np.isfinite(times_array)
    if not finite_times.all():
        k = int(np.flatnonzero(~finite_times)[0])
        raise ValueError(f'trajectory time_from_start of point {k} = {validation.show(times_array[k])} is '
                         'not finite')
    if times_array[0] < 0.0:
        raise ValueError(f'trajectory time_from_start[0] = {times_array[0]} is negative')
    steps = np.diff(times_array)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise ValueError(f'trajectory times must increase strictly: point {k + 1} at '
                         f'{times_array[k + 1]} s follows point {k} at {times_array[k]} s')
    if times_array[-1] > MAX_TRAJECTORY_DURATION:
        raise ValueError(f'trajectory lasts {times_array[-1]:.6g} s: longer than '
                         f'MAX_TRAJECTORY_DURATION = {MAX_TRAJECTORY_DURATION:g} s')
    finite_positions = np.isfinite(positions_array)
    if not finite_positions.all():
        k = int(np.flatnonzero(~finite_positions.all(axis=1))[0])
        raise ValueError(f'trajectory point {k} position = '
                         f'{_describe_values(positions_array[k])} is not finite')
    outside = (positions_array < limits.lower) | (positions_array > limits.upper)
    if outside.any():
        rows = np.flatnonzero(outside.any(axis=1))
        k = int(rows[0])
        bad = ', '.join(f'{JOINT_NAMES[i]} = {positions_array[k, i]:.6g} rad not in '
                        f'[{limits.lower[i]:.6g}, {limits.upper[i]:.6g}]'
                        for i in np.flatnonzero(outside[k]))
        also = f' ({rows.size} points outside)' if rows.size > 1 else ''
        raise ValueError(f'trajectory point {k} position outside the motor limits: '
                         f'{bad}{also}')
    velocities_array = None
    if velocities is not None:
        try:
            velocities_array = np.asarray(velocities, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError('trajectory velocities must be numbers') from None
        if velocities_array.shape != (count, NUM_MOTORS):
            raise ValueError(f'trajectory velocities must have shape ({count}, {NUM_MOTORS}), '
                             f'got {velocities_array.shape}')
        finite_velocities = np.isfinite(velocities_array)
        if not finite_velocities.all():
            k = int(np.flatnonzero(~finite_velocities.all(axis=1))[0])
            raise ValueError(f'trajectory point {k} velocity = '
                             f'{_describe_values(velocities_array[k])} is not finite')
        allowed = limits.max_velocity * (1.0 + VELOCITY_TOLERANCE)
        fast = np.abs(velocities_array) > allowed
        if fast.any():
            k, i = (int(x) for x in np.argwhere(fast)[0])
            raise ValueError(f'trajectory point {k} velocity of {JOINT_NAMES[i]} = '
                             f'{velocities_array[k, i]:.6g} rad/s exceeds max_velocity = '
                             f'{limits.max_velocity[i]:.6g} rad/s')
    for array in (times_array, positions_array, velocities_array):
        if array is not None:
            array.setflags(write=False)
    return Trajectory(float(start_time), times_array, positions_array, velocities_array)


def braking_velocity(distance: npt.ArrayLike, max_acceleration: npt.ArrayLike,
                     period: float) -> np.ndarray:
    """Largest speed from which a discrete stream still stops within ``distance``.

    A stream that steps every ``period`` and slows down by ``max_acceleration·period``
    per step, starting at speed ``v = (m + f)·a·period`` (integer m, 0 <= f < 1), covers
    ``a·period²·(m + 1)·(m/2 + f)`` before it stands still (its last step is the
    fraction f). This inverts that exact relation, so that braking at the returned speed
    ends on ``distance`` without overshoot.

    Parameters
    ----------
    distance : array_like, shape (...)
        Remaining distance, radians; values <= 0 give 0.
    max_acceleration : array_like, shape (...)
        Deceleration available, rad/s² (> 0).
    period : float
        Step period, seconds (> 0).

    Returns
    -------
    numpy.ndarray, shape (...)
        Speed in rad/s, >= 0.
    """
    d = np.maximum(np.asarray(distance, dtype=np.float64), 0.0)
    a_dt = np.asarray(max_acceleration, dtype=np.float64) * period
    u = d / (a_dt * period)                   # distance in units of a·period²
    m = np.floor((np.sqrt(1.0 + 8.0 * u) - 1.0) / 2.0)
    f = np.clip(u / (m + 1.0) - m / 2.0, 0.0, 1.0)
    return (m + f) * a_dt


def _braking_speed(distance: float, max_acceleration: float, period: float) -> float:
    """Scalar :func:`braking_velocity`."""
    if distance <= 0.0:
        return 0.0
    a_dt = max_acceleration * period
    u = distance / (a_dt * period)
    m = math.floor((math.sqrt(1.0 + 8.0 * u) - 1.0) / 2.0)
    f = min(max(u / (m + 1.0) - m / 2.0, 0.0), 1.0)
    return (m + f) * a_dt


class SetpointStream:
    """Per-SYNC setpoint generator under velocity, acceleration and position limits.

    Not thread-safe: the owner serialises calls (the bridge holds a lock).

    Parameters
    ----------
    limits : MotionLimits
        Motor limits and velocity/acceleration limits.
    period : float
        Step (SYNC) period, seconds, > 0.

    Notes
    -----
    Each :meth:`step` samples the goal, then moves the setpoint toward it: the velocity
    is the goal's own velocity plus a correction that closes the remaining gap as fast
    as braking at ``max_acceleration`` allows, clipped to ``max_velocity`` and to the
    braking velocity toward each motor limit, and finally rate-limited so the velocity
    changes by at most ``max_acceleration·period`` per step. A goal that the limits let
    the setpoint follow is followed exactly.
    """

    def __init__(self, limits: MotionLimits, period: float) -> None:
        self._limits = limits
        self._period = self._checked_period(period)
        self._position = np.full(NUM_MOTORS, np.nan)
        self._initialized = False
        self._velocity = np.zeros(NUM_MOTORS)
        self._hold: np.ndarray | None = None
        self._trajectory: Trajectory | None = None
        self._halted = False
        # goal_at(t) of the last step, reused as goal_at(t - period) by the next one.
        self._last_goal: np.ndarray | None = None
        self._last_goal_time = math.nan

    @staticmethod
    def _checked_period(period: float) -> float:
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0.0):
            raise ValueError(f'period = {validation.show(period)} must be a finite number of seconds > 0')
        return float(period)

    # ---------------------------------------------------------------- properties
    @property
    def limits(self) -> MotionLimits:
        """The limits in force."""
        return self._limits

    @limits.setter
    def limits(self, limits: MotionLimits) -> None:
        self._limits = limits

    @property
    def period(self) -> float:
        """Step period, seconds."""
        return self._period

    @property
    def initialized(self) -> bool:
        """True once every motor's setpoint is known (after :meth:`reset`)."""
        return self._initialized

    @property
    def position(self) -> np.ndarray:
        """Current setpoint θ_i (radians), shape (3,); NaN before :meth:`reset`."""
        return self._position.copy()

    @property
    def velocity(self) -> np.ndarray:
        """Current setpoint velocity dθ_i/dt (rad/s), shape (3,)."""
        return self._velocity.copy()

    @property
    def halted(self) -> bool:
        """True between :meth:`halt` and the next :meth:`reset`."""
        return self._halted

    @property
    def trajectory(self) -> Trajectory | None:
        """The trajectory being streamed, if any."""
        return self._trajectory

    @property
    def goal_position(self) -> np.ndarray:
        """Where the stream is heading: the held target or the trajectory's last point."""
        if self._trajectory is not None:
            return self._trajectory.positions[-1].copy()
        if self._hold is not None:
            return self._hold.copy()
        return self._position.copy()

    # ---------------------------------------------------------------- state changes
    def reset(self, measured: npt.ArrayLike) -> None:
        """Restart from the measured position: setpoint = measured, at rest, holding.

        Clears a halt and drops any trajectory. Call it before the drives are enabled
        (and after recovery) so that the first streamed setpoint is where the motors are.

        Parameters
        ----------
        measured : array_like, shape (3,)
            Measured θ_i, radians (may lie outside the motor limits).
        """
        position = _as_vector('measured position', measured)
        self._position = position.copy()
        self._initialized = True
        self._velocity = np.zeros(NUM_MOTORS)
        self._hold = position.copy()
        self._trajectory = None
        self._halted = False
        self._last_goal = None

    def reset_motor(self, motor: int, measured: float, velocity: float = 0.0) -> None:
        """Slave one motor's setpoint to its measured position (the drive is not enabled).

        The goal stays; when the motor is enabled again the stream takes it from here to
        the goal under the limits.

        Parameters
        ----------
        motor : int
            0, 1 or 2.
        measured : float
            Measured θ of that motor, radians.
        velocity : float
            Setpoint velocity to go on from, rad/s (e.g. the drive's measured velocity),
            clipped to ``max_velocity``; 0 (at rest) by default.
        """
        if motor not in range(NUM_MOTORS):
            raise ValueError(f'motor index {validation.show(motor)} is not 0, 1 or 2')
        if not math.isfinite(measured):
            raise ValueError(f'measured position {validation.show(measured)} of {JOINT_NAMES[motor]} '
                             'is not finite')
        if not math.isfinite(velocity):
            raise ValueError(f'velocity {validation.show(velocity)} of {JOINT_NAMES[motor]} is not finite')
        limit = float(self._limits.max_velocity[motor])
        self._position[motor] = measured
        self._velocity[motor] = min(max(float(velocity), -limit), limit)
        if not self._initialized:
            self._initialized = all(math.isfinite(x) for x in self._position)
        if self._hold is not None and not math.isfinite(self._hold[motor]):
            self._hold[motor] = measured

    def stopping_position(self) -> np.ndarray:
        """Where the setpoint comes to rest when braking at full deceleration from now.

        Returns
        -------
        numpy.ndarray, shape (3,)
            θ_i, radians.
        """
        v = self._velocity
        a = self._limits.max_acceleration
        return self._position + np.sign(v) * (v * v / (2.0 * a) + np.abs(v) * self._period / 2.0)

    def hold(self) -> None:
        """Drop the goal and come to rest as soon as the acceleration limit allows."""
        self._require_initialized()
        self._trajectory = None
        self._hold = np.clip(self.stopping_position(),
                             np.minimum(self._limits.lower, self._position),
                             np.maximum(self._limits.upper, self._position))
        self._last_goal = None

    def halt(self) -> None:
        """Brake to rest and refuse new goals until :meth:`reset`."""
        self.hold()
        self._halted = True

    def set_target(self, positions: npt.ArrayLike) -> np.ndarray:
        """Move to one position and hold it.

        Parameters
        ----------
        positions : array_like, shape (3,)
            θ1, θ2, θ3 in radians, inside the motor limits.

        Returns
        -------
        numpy.ndarray, shape (3,)
            The accepted target.

        Raises
        ------
        ValueError
            If the target is invalid (the previous goal stays), the stream is halted, or
            not initialized.
        """
        self._require_accepting()
        target = validate_positions(positions, self._limits, name='joint_command position')
        self._trajectory = None
        self._hold = target.copy()
        self._last_goal = None
        return target

    def set_trajectory(self, trajectory: Trajectory, now: float) -> Trajectory:
        """Stream a validated trajectory, starting from the current setpoint.

        If the first point lies after the start time, the current setpoint (with its
        velocity when the trajectory is Hermite) is prepended at time zero, so the
        setpoint moves from where it is instead of jumping.

        Parameters
        ----------
        trajectory : Trajectory
            From :func:`make_trajectory`.
        now : float
            Current stream-clock time, seconds.

        Returns
        -------
        Trajectory
            The trajectory actually streamed (possibly with the prepended point).

        Raises
        ------
        ValueError
            If the stream is halted or not initialized.
        """
        self._require_accepting()
        if trajectory.times[0] > 0.0:
            start = max(trajectory.start_time, now)
            lead = start - trajectory.start_time
            if lead < trajectory.times[0]:
                times = np.concatenate(([lead], trajectory.times))
                positions = np.vstack((self._position, trajectory.positions))
                velocities = None
                if trajectory.velocities is not None:
                    velocities = np.vstack((self._velocity, trajectory.velocities))
                trajectory = Trajectory(trajectory.start_time, times, positions, velocities)
        self._trajectory = trajectory
        self._hold = trajectory.positions[-1].copy()
        self._last_goal = None
        return trajectory

    def _require_initialized(self) -> None:
        if not self.initialized:
            raise ValueError('no measured position yet: the stream is not initialized')

    def _require_accepting(self) -> None:
        self._require_initialized()
        if self._halted:
            raise ValueError('halted: new goals are refused until the drives are enabled again')

    # ---------------------------------------------------------------- stepping
    def goal_at(self, t: float) -> np.ndarray:
        """Goal position at stream time ``t`` (trajectory sample or held target)."""
        if self._trajectory is not None:
            return self._trajectory.sample(t)
        if self._hold is not None:
            return self._hold.copy()
        return self._position.copy()

    def step(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance the setpoint by one period toward the goal at time ``t``.

        Parameters
        ----------
        t : float
            Stream-clock time at which the new setpoint takes effect, seconds.

        Returns
        -------
        position : numpy.ndarray, shape (3,)
            New setpoint θ_i, radians.
        velocity : numpy.ndarray, shape (3,)
            Its velocity, rad/s.
        """
        self._require_initialized()
        dt = self._period
        limits = self._limits
        goal = self.goal_at(t)
        previous_goal = self._last_goal
        if previous_goal is None or abs(self._last_goal_time - (t - dt)) > 1e-6 * dt:
            previous_goal = self.goal_at(t - dt)
        self._last_goal, self._last_goal_time = goal, t
        # Per motor in plain floats: this runs in the SYNC thread every cycle, and numpy's
        # per-call overhead on 3-vectors costs more than the arithmetic.
        lower, upper = limits.lower, limits.upper
        v_max, a_max = limits.max_velocity, limits.max_acceleration
        positions = [0.0] * NUM_MOTORS
        velocities = [0.0] * NUM_MOTORS
        all_settled = True
        for i in range(NUM_MOTORS):
            g, p, v_prev = float(goal[i]), float(self._position[i]), float(self._velocity[i])
            a, vm = float(a_max[i]), float(v_max[i])
            goal_velocity = (g - float(previous_goal[i])) / dt
            # Lag beyond what the goal's own motion covers this step.
            lag = g - p - goal_velocity * dt
            correction = min(abs(lag) / dt, _braking_speed(abs(lag), a, dt))
            velocity = goal_velocity + math.copysign(correction, lag)
            # Never faster than allowed, and always able to stop before a motor limit.
            high = min(vm, _braking_speed(float(upper[i]) - p, a, dt))
            low = max(-vm, -_braking_speed(p - float(lower[i]), a, dt))
            velocity = min(max(velocity, low), high)
            dv = a * dt
            velocity = min(max(velocity, v_prev - dv), v_prev + dv)
            # A stream at rest on its goal stays bit-exact there (no drift from rounding).
            if abs(g - p) <= 1e-12 and abs(velocity) <= 1e-12:
                positions[i], velocities[i] = g, 0.0
            else:
                positions[i], velocities[i] = p + velocity * dt, velocity
                all_settled = False
        self._position = np.array(positions)
        self._velocity = np.array(velocities)
        if self._trajectory is not None and t >= self._trajectory.end_time + dt \
                and all_settled:
            self._trajectory = None
        return self._position.copy(), self._velocity.copy()
