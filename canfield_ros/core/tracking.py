"""Tracking a moving target: continuous pointing with feed-forward, pure numpy (no ROS).

A slew (:class:`~canfield_ros.core.motion_planner.MotionPlanner`) brakes toward its own end
point; a moving target must be *followed*. This module turns a time-stamped target in
pointing space into a base-angle trajectory that the CAN bridge can stream without
stopping:

* **Target.** :func:`make_target_track` validates a trajectory of ``(tilt, azimuth,
  plunge)`` points on one clock (the controller's). Between points the direction moves on
  the great circle between them (slerp), so a target given as samples of a great circle is
  reproduced exactly and the zenith is no special case: tilt near 0 never spins the
  azimuth, and azimuths that wrap are the same direction. Past the last point the target
  goes on along the last segment's great circle at its rate for a bounded
  ``extrapolation`` time, then holds, so a stream of short overlapping trajectories (10 to
  100 Hz) never stops between updates.
* **Base angles with feed-forward.** :class:`Tracker` solves the target on a fixed time
  grid (``point_period`` apart) in closed form and gives every point its base-angle rates
  from the differentiated closure equations (:func:`base_angle_rates`, the pointing
  Jacobian of the mechanism, well defined at tilt 0), so the streamed setpoints carry
  velocities and the drive path can feed them forward.
* **Limits.** A target that is not admissible (beyond ``max_tilt``, outside the motor or
  plunge limits, too close to full reach or to a singularity) is replaced by the nearest
  admissible direction on the same azimuth (normal mode); a target faster than the motors
  is followed as closely as their velocity limit allows (the rates are clipped, the bridge
  limits acceleration), and :class:`TrackingStatus` says so.
* **Degraded mode.** With one motor stuck the target is projected onto the reduced
  workspace; the projection is followed *locally* from one sample to the next (a search in
  the neighbourhood of the previous projection), so it moves continuously and never jumps
  between two parts of the reachable set.
* **Acquisition and replacement.** A tracker starts from the current setpoint ``(q0,
  v0)``: the difference to the target's base angles and rates decays to zero along a cubic
  Hermite blend whose duration keeps the blend within half of each motor's velocity and
  acceleration limits. A new target replaces the old one the same way, so position and
  velocity stay continuous.

Conventions follow ``docs/kinematics-conventions.md``: angles in radians, the plunge in the
geometry's unit (metres in ``config/``), base angles ``theta_1..3`` of the knee-out branch,
times in seconds on one clock chosen by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from canfield_ros.core.kinematics import (
    ARM_COUNT,
    arm_sine,
    base_angles_from_pointing,
    direction_from_tilt_azimuth,
    forward_kinematics,
    hinge_directions,
    midpoints,
    singularity_measures,
    tilt_azimuth_from_direction,
)
from canfield_ros.core.motion_planner import CommandRejected, MotionState, PlannerSettings, Trajectory
from canfield_ros.core.workspace import nearest_reachable_direction, pointing_with_stuck_motor

__all__ = [
    "MAX_TRACK_POINTS",
    "MAX_TRACK_DURATION",
    "MAX_EXTRAPOLATION",
    "TargetTrack",
    "TrackingStatus",
    "Tracker",
    "make_target_track",
    "base_angle_rates",
    "admissible_poses",
    "pointing_error",
]

MAX_TRACK_POINTS: int = 1000
"""Most points of one target trajectory (``command/track``). A pass of 10 min at one
point per second fits; a message with more is refused before it is read further."""
MAX_TRACK_DURATION: float = 600.0
"""Longest target trajectory, s, from its first to its last point."""
MAX_EXTRAPOLATION: float = 5.0
"""Largest ``track_extrapolation`` setting, s."""

# Step of the central differences of projected samples (s): small against the target's
# time scales, large against the round-off of the closed forms.
_RATE_STEP = 1e-3
# Local search of the degraded-mode projection (see Tracker._project_locally): _PSI_SCAN
# rays from the target over the half-plane toward the previous projection, then rays
# +-_PSI_SPREAD rad around the best, shrunk by _PSI_SHRINK in each of _PSI_ROUNDS
# parabolic steps; each ray's entry into the
# admissible set in _RAY_LEVELS levels of _RAY_SAMPLES samples between the target and
# _RAY_SLACK rad beyond the previous projection's distance (32^-4 of ~0.1 rad: ~1e-7 rad).
_PSI_SCAN = 9
_PSI_SPREAD = 0.5 * math.pi / (_PSI_SCAN - 1)
_PSI_SHRINK = 0.3
_PSI_ROUNDS = 2
_RAY_SAMPLES = 33
_RAY_LEVELS = 4
_RAY_SLACK = 0.05
# Bisection steps of the normal-mode projection (tilt scaled toward the zenith): 2^-40 of
# the tilt, far below the encoder resolution.
_BISECTIONS = 40
# Kept inside the checks that the motion planner applies, so that a projected direction is
# also accepted by a slew.
_CLEARANCE = 1e-3
_ZENITH = np.array([0.0, 0.0, 1.0])
_HINGES = hinge_directions()
# Shortest acquisition or replacement blend, s.
_MIN_BLEND = 0.05
# Relative margin below the velocity limit of clipped rates (the bridge refuses Hermite
# velocities above it).
_RATE_MARGIN = 1e-6


def _finite_array(name: str, value: ArrayLike, shape_text: str) -> NDArray[np.float64]:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers ({shape_text})") from None
    if not np.all(np.isfinite(array)):
        bad = int(np.flatnonzero(~np.isfinite(array.reshape(-1)))[0])
        raise ValueError(f"{name} must be finite: value {bad} is {float(array.reshape(-1)[bad])}")
    return array


def _unit(vectors: NDArray[np.float64]) -> NDArray[np.float64]:
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def pointing_error(direction_a: ArrayLike, direction_b: ArrayLike) -> NDArray[np.float64]:
    """Angle between two pointing directions (any non-zero lengths), rad, shape (...).

    Computed as ``atan2(|a x b|, a . b)``: accurate at small angles, where ``acos`` of the
    dot product loses half the digits.
    """
    a = _unit(np.asarray(direction_a, dtype=float))
    b = _unit(np.asarray(direction_b, dtype=float))
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


# --------------------------------------------------------------------------------------
# The target
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TargetTrack:
    """A validated target trajectory in pointing space (see :func:`make_target_track`).

    Attributes
    ----------
    start_time : float
        Clock time (s) at which ``times`` is zero.
    times : ndarray, shape (N,)
        Strictly increasing times of the points from ``start_time``, s, ``>= 0``.
    directions : ndarray, shape (N, 3)
        Unit target directions in the base frame.
    plunges : ndarray, shape (N,)
        Target plunge at each point (length unit).
    extrapolation : float
        How long past the last point the target goes on along its last great circle, s.
    """

    start_time: float
    times: NDArray[np.float64]
    directions: NDArray[np.float64]
    plunges: NDArray[np.float64]
    extrapolation: float

    @property
    def last_point_time(self) -> float:
        """Clock time of the last point, s."""
        return self.start_time + float(self.times[-1])

    @property
    def end_time(self) -> float:
        """Clock time after which the target holds still, s."""
        return self.last_point_time + (self.extrapolation if self.times.size > 1 else 0.0)

    def sample(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                            NDArray[np.float64], NDArray[np.float64]]:
        """Target at clock times ``t``.

        Parameters
        ----------
        t : array_like, shape (M,)
            Clock times, s.

        Returns
        -------
        direction : ndarray, shape (M, 3)
            Unit direction.
        direction_rate : ndarray, shape (M, 3)
            Its time derivative, 1/s (tangent to the sphere).
        plunge, plunge_rate : ndarray, shape (M,)
            Plunge (length unit) and its rate (length unit / s).
        """
        tau = np.atleast_1d(np.asarray(t, dtype=float)) - self.start_time
        times = self.times
        n = times.size
        if n == 1:
            m = tau.size
            return (np.broadcast_to(self.directions[0], (m, 3)).copy(), np.zeros((m, 3)),
                    np.full(m, self.plunges[0]), np.zeros(m))
        # Segment k covers [times[k], times[k+1]]; before the first point the target holds
        # its first point, past the last it extrapolates on the last segment.
        k = np.clip(np.searchsorted(times, tau, side="right") - 1, 0, n - 2)
        t0, t1 = times[k], times[k + 1]
        h = t1 - t0
        moving = (tau >= times[0]) & (tau < times[-1] + self.extrapolation)
        local = np.clip(tau, times[0], times[-1] + self.extrapolation) - t0
        a, b = self.directions[k], self.directions[k + 1]
        cos_angle = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
        angle = np.arccos(cos_angle)
        # Orthonormal pair (a, e) spanning the segment's great circle; e is undefined for a
        # segment without motion (rate 0 then).
        e = b - cos_angle[:, None] * a
        e_norm = np.linalg.norm(e, axis=-1)
        still = e_norm < 1e-15
        e = np.where(still[:, None], 0.0, e / np.where(still, 1.0, e_norm)[:, None])
        rate = np.where(still, 0.0, angle / h)
        phase = rate * local
        direction = np.cos(phase)[:, None] * a + np.sin(phase)[:, None] * e
        direction_rate = (rate * moving)[:, None] * (-np.sin(phase)[:, None] * a + np.cos(phase)[:, None] * e)
        p0, p1 = self.plunges[k], self.plunges[k + 1]
        plunge_rate = (p1 - p0) / h
        plunge = p0 + plunge_rate * local
        return direction, direction_rate, plunge, plunge_rate * moving


def make_target_track(start_time: float, times: ArrayLike, pointing: ArrayLike,
                      extrapolation: float) -> TargetTrack:
    """Validate a target trajectory of ``(tilt, azimuth, plunge)`` points.

    Parameters
    ----------
    start_time : float
        Clock time (s) of ``times`` zero.
    times : array_like, shape (N,)
        Point times from ``start_time``, s: ``>= 0``, strictly increasing, the last at most
        :data:`MAX_TRACK_DURATION`.
    pointing : array_like, shape (N, 3)
        ``(tilt, azimuth, plunge)`` per point: tilt in ``[0, pi)`` rad, any azimuth (rad;
        wraps are the same direction), plunge > 0 (length unit). Reachability is not
        checked here: an unreachable target is followed as closely as the limits allow.
    extrapolation : float
        Time past the last point during which the target goes on, s, in
        ``[0, MAX_EXTRAPOLATION]``.

    Returns
    -------
    TargetTrack

    Raises
    ------
    ValueError
        Naming the first bad value: too many or no points, non-finite numbers, times
        negative, not increasing or too long, tilt out of range, two consecutive
        directions opposite each other (no unique great circle).
    """
    start = float(start_time)
    if not math.isfinite(start):
        raise ValueError(f"the trajectory's start time must be finite, got {start}")
    extrapolation = float(extrapolation)
    if not 0.0 <= extrapolation <= MAX_EXTRAPOLATION:
        raise ValueError(f"extrapolation must lie in [0, {MAX_EXTRAPOLATION:g}] s, got {extrapolation:g}")
    count = np.size(times)
    if count == 0:
        raise ValueError("the target trajectory has no points")
    if count > MAX_TRACK_POINTS:
        raise ValueError(f"the target trajectory has {count} points, more than {MAX_TRACK_POINTS}")
    t = _finite_array("time_from_start", times, "N seconds").reshape(-1)
    poses = _finite_array("target point", pointing, "N x (tilt, azimuth, plunge)")
    if poses.shape != (count, 3):
        raise ValueError(f"target points must be {count} x (tilt, azimuth, plunge), got shape {poses.shape}")
    if t[0] < 0.0:
        raise ValueError(f"time_from_start of point 0 is negative ({t[0]:g} s)")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise ValueError(f"time_from_start must increase: point {k + 1} at {t[k + 1]:g} s "
                         f"follows point {k} at {t[k]:g} s")
    if t[-1] - t[0] > MAX_TRACK_DURATION:
        raise ValueError(f"the target trajectory lasts {t[-1] - t[0]:g} s, longer than {MAX_TRACK_DURATION:g} s")
    if t[-1] > MAX_TRACK_DURATION + 60.0:
        raise ValueError(f"the last point is {t[-1]:g} s after the start, more than "
                         f"{MAX_TRACK_DURATION + 60.0:g} s")
    tilt, azimuth, plunge = poses[:, 0], poses[:, 1], poses[:, 2]
    bad_tilt = (tilt < 0.0) | (tilt >= math.pi)
    if np.any(bad_tilt):
        k = int(np.flatnonzero(bad_tilt)[0])
        raise ValueError(f"tilt of point {k} is {tilt[k]:g} rad, outside [0, pi)")
    if np.any(plunge <= 0.0):
        k = int(np.flatnonzero(plunge <= 0.0)[0])
        raise ValueError(f"plunge of point {k} is {plunge[k]:g}, not > 0")
    directions = direction_from_tilt_azimuth(tilt, azimuth)
    if count > 1:
        cosines = np.sum(directions[:-1] * directions[1:], axis=-1)
        if np.any(cosines < -1.0 + 1e-9):
            k = int(np.flatnonzero(cosines < -1.0 + 1e-9)[0])
            raise ValueError(f"points {k} and {k + 1} point in opposite directions: no unique great circle")
    for array in (t, directions, plunge):
        array.setflags(write=False)
    return TargetTrack(start, t, directions, plunge.copy(), extrapolation)


# --------------------------------------------------------------------------------------
# Base-angle rates from pointing rates
# --------------------------------------------------------------------------------------


def base_angle_rates(geometry, base_angles: ArrayLike, direction: ArrayLike, direction_rate: ArrayLike,
                     plunge: ArrayLike, plunge_rate: ArrayLike) -> NDArray[np.float64]:
    """Base-angle rates that move the pointing direction and plunge at given rates.

    Differentiates the closure equations ``F_i = n . M_i(theta_i) - p n_z = 0`` (``n`` the
    unit mirror normal ``unit(a + z)`` of the direction ``a``, ``M_i`` the spherical
    joints, see ``docs/kinematics-conventions.md``) in time:
    ``theta_i' = -(n' . M_i - p' n_z - p n_z') / (n . dM_i/dtheta_i)``. Unlike the
    Jacobian of ``(tilt, azimuth, plunge)`` it has no coordinate singularity at tilt 0.

    Parameters
    ----------
    geometry : Geometry
    base_angles : array_like, shape (M, 3)
        A solution of the pose, rad.
    direction, direction_rate : array_like, shape (M, 3)
        Unit direction and its time derivative (1/s, tangent to the sphere).
    plunge, plunge_rate : array_like, shape (M,)
        Plunge and its rate (length unit, length unit / s).

    Returns
    -------
    ndarray, shape (M, 3)
        ``d theta_i / dt``, rad/s; ``nan`` where an arm is at full reach (the rate is
        unbounded there).
    """
    theta = np.asarray(base_angles, dtype=float)
    a = np.asarray(direction, dtype=float)
    a_dot = np.asarray(direction_rate, dtype=float)
    p = np.asarray(plunge, dtype=float)
    p_dot = np.asarray(plunge_rate, dtype=float)
    bisector = a + np.array([0.0, 0.0, 1.0])
    length = np.linalg.norm(bisector, axis=-1, keepdims=True)
    n = bisector / length
    n_dot = (a_dot - np.sum(n * a_dot, axis=-1, keepdims=True) * n) / length
    mid = midpoints(geometry, theta)  # (M, arm, xyz)
    u = hinge_directions()
    d_mid = geometry.l * (np.sin(theta)[..., None] * u + np.cos(theta)[..., None] * np.array([0.0, 0.0, 1.0]))
    f_theta = np.einsum("mij,mj->mi", d_mid, n)
    f_time = (np.einsum("mij,mj->mi", mid, n_dot) - (p_dot * n[:, 2])[:, None]
              - (p * n_dot[:, 2])[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        rates = -f_time / f_theta
    return np.where(np.abs(f_theta) > 1e-12, rates, np.nan)


def admissible_poses(settings: PlannerSettings, poses: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Knee-out base angles of poses and whether each is admissible in normal mode.

    Admissible: reachable within the motor and plunge limits, tilt at most ``max_tilt``,
    every arm's reach margin at least ``min_reach_margin`` and the condition number at most
    ``max_condition_number``, each with a small clearance, so that a slew from there is
    accepted too.

    Parameters
    ----------
    settings : PlannerSettings
    poses : array_like, shape (M, 3)
        ``(tilt, azimuth, plunge)``.

    Returns
    -------
    base_angles : ndarray, shape (M, 3)
        rad, ``nan`` where unreachable.
    admissible : ndarray of bool, shape (M,)
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    ik = base_angles_from_pointing(settings.geometry, poses, limits=settings.limits)
    theta = np.array(ik.base_angles, dtype=float)
    ok = np.array(ik.reachable, dtype=bool) & (poses[:, 0] <= settings.max_tilt - _CLEARANCE)
    if np.any(ok):
        margin, cond = singularity_measures(settings.geometry, theta[ok], poses[ok])
        passed = (np.min(margin, axis=-1) >= settings.min_reach_margin + _CLEARANCE) & (
            cond <= settings.max_condition_number * (1.0 - _CLEARANCE))
        ok[np.flatnonzero(ok)[~passed]] = False
    return theta, ok


# --------------------------------------------------------------------------------------
# Tracker
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackingStatus:
    """What the tracker does at one instant.

    Attributes
    ----------
    target : ndarray, shape (3,)
        The target's ``(tilt, azimuth, plunge)`` (rad, rad, length unit).
    tracked : ndarray, shape (3,)
        What the joint is commanded to point at: the target, or its projection.
    target_direction, tracked_direction : ndarray, shape (3,)
        The same as unit vectors.
    reachable : bool
        The target itself is admissible (not projected).
    projection_error : float
        Angle between the target and the tracked direction, rad (0 when reachable).
    within_limits : bool
        The motors can follow at the target's rate (no rate clipped, no acceleration
        above the limit) around this instant.
    limit_note : str
        Which motor outruns which limit, or ``""``.
    acquiring : bool
        Still inside the acquisition or replacement blend.
    ended : bool
        Past the target's last point and extrapolation: holding.
    """

    target: NDArray[np.float64]
    tracked: NDArray[np.float64]
    target_direction: NDArray[np.float64]
    tracked_direction: NDArray[np.float64]
    reachable: bool
    projection_error: float
    within_limits: bool
    limit_note: str
    acquiring: bool
    ended: bool


@dataclass
class _Sample:
    position: NDArray[np.float64]   # base angles of the target (projected), rad
    velocity: NDArray[np.float64]   # their rates, rad/s (not clipped)
    target: NDArray[np.float64]     # (tilt, azimuth, plunge) of the target
    tracked: NDArray[np.float64]    # (tilt, azimuth, plunge) commanded
    target_direction: NDArray[np.float64]
    tracked_direction: NDArray[np.float64]
    reachable: bool


class Tracker:
    """Follows one :class:`TargetTrack` from a start setpoint (see the module docstring).

    Parameters
    ----------
    settings : PlannerSettings
        Geometry, limits and checks (``max_tilt``, ``min_reach_margin``,
        ``max_condition_number``, ``point_period`` = grid spacing).
    track : TargetTrack
    start : MotionState
        Setpoint (base angles and rates) at ``start_time``.
    start_time : float
        Clock time of ``start``, s.
    stuck_motors : dict of int to float
        Motor (1..3) -> stuck angle (rad); at most one (with two stuck nothing can be
        tracked).
    seed_direction : array_like, shape (3,), optional
        Degraded mode: where the projection of the first point is looked for (the
        direction the joint is commanded to now, e.g. the tracker this one replaces);
        None: the nearest reachable direction anywhere.

    Raises
    ------
    CommandRejected
        When the target cannot be tracked at all: two motors stuck, nothing reachable, or
        the blend from the current setpoint onto it leaves the workspace.
    """

    def __init__(self, settings: PlannerSettings, track: TargetTrack, start: MotionState,
                 start_time: float, stuck_motors: dict[int, float] | None = None,
                 seed_direction: ArrayLike | None = None) -> None:
        self._settings = settings
        self._track = track
        self._stuck = dict(stuck_motors or {})
        if len(self._stuck) > 1:
            raise CommandRejected(f"motors {sorted(self._stuck)} are stuck: the joint cannot track")
        self._period = settings.point_period
        self._grid_start = float(start_time)
        self._cache: dict[int, _Sample] = {}
        self._projections: dict[int, _Sample] = {}   # degraded mode, rates not yet set
        self._initial_seed = None if seed_direction is None else _unit(np.asarray(seed_direction, dtype=float))
        position = start.position.copy()
        velocity = start.velocity.copy()
        for motor, angle in self._stuck.items():
            position[motor - 1] = angle
            velocity[motor - 1] = 0.0
        first = self._samples(np.array([0]))[0]
        if not np.all(np.isfinite(first.position)):
            raise CommandRejected(self._unreachable_text(first))
        self._blend_start = float(start_time)
        # Only the position difference is blended: a difference of rates is a step that
        # the bridge's setpoint stream takes under the acceleration limits (blending it
        # here too would swing the joint out by about T |dv| / 7 when a target outruns the
        # motors).
        self._blend_offset = position - first.position
        self._blend_duration = self._blend_time(self._blend_offset)
        self._check_blend()

    # ------------------------------------------------------------------ properties
    @property
    def track(self) -> TargetTrack:
        """The target followed."""
        return self._track

    @property
    def settings(self) -> PlannerSettings:
        """The settings it was made with."""
        return self._settings

    @property
    def blend_duration(self) -> float:
        """Duration of the acquisition (or replacement) blend, s."""
        return self._blend_duration

    @property
    def end_time(self) -> float:
        """Clock time from which the setpoint holds still, s (the target has ended and the
        blend is over)."""
        return max(self._track.end_time, self._blend_start + self._blend_duration)

    # ------------------------------------------------------------------ sampling
    def state_at(self, t: float) -> MotionState:
        """Setpoint (base angles and their clipped rates) at clock time ``t``.

        In normal mode solved at ``t`` itself; in degraded mode (where each projection is
        seeded by the previous grid point's) the cubic Hermite spline between the grid
        points around ``t``, as the bridge samples the published trajectory.
        """
        t = float(t)
        if not self._stuck:
            position, velocity = self._blended(np.array([t]), self._solve(np.array([t])))
            return MotionState(position[0], self._clipped(velocity[0]))
        index = math.floor((t - self._grid_start) / self._period + 1e-9)
        indices = np.array([index, index + 1])
        times = self._grid_start + indices * self._period
        positions, velocities = self._blended(times, self._samples(indices))
        velocities = self._clipped(velocities)
        pair = Trajectory(float(times[0]), times - times[0], positions, velocities, np.zeros_like(velocities))
        return pair.state_at(t)

    def window(self, t_from: float, t_to: float) -> Trajectory:
        """Base-angle trajectory on the grid, covering ``[t_from, t_to]`` (clock times).

        The first point is the last grid time at or before ``t_from``; the last is the
        first grid time at or after ``min(t_to, end_time)`` (at least two points). Points
        carry the feed-forward rates (clipped to the velocity limits) and accelerations
        from the rates' differences.
        """
        period = self._period
        first = math.floor((t_from - self._grid_start) / period + 1e-9)
        stop = min(t_to, self.end_time)
        last = max(first + 1, math.ceil((stop - self._grid_start) / period - 1e-9))
        indices = np.arange(first, last + 1)
        times = self._grid_start + indices.astype(np.float64) * period
        samples = self._samples(indices)
        positions, velocities = self._blended(times, samples)
        velocities = self._clipped(velocities)
        if times[-1] >= self.end_time:
            velocities[-1] = 0.0
        accelerations = np.zeros_like(velocities)
        accelerations[1:] = np.diff(velocities, axis=0) / period
        return Trajectory(float(times[0]), times - times[0], positions, velocities, accelerations)

    def status_at(self, t: float) -> TrackingStatus:
        """What the tracker does at clock time ``t``."""
        period = self._period
        index = math.floor((t - self._grid_start) / period + 1e-9)
        indices = np.array([index - 1, index, index + 1, index + 2])
        samples = self._samples(indices)
        times = self._grid_start + indices * period
        now = self._solve(np.array([float(t)]))[0] if not self._stuck else self._between(samples[1], samples[2], t,
                                                                                          float(times[1]))
        _, velocities = self._blended(times, samples, clip=False)
        note = self._limit_note(velocities)
        error = float(pointing_error(now.target_direction, now.tracked_direction))
        return TrackingStatus(now.target, now.tracked, now.target_direction, now.tracked_direction,
                              now.reachable, error, not note, note,
                              t < self._blend_start + self._blend_duration, t >= self._track.end_time)

    # ------------------------------------------------------------------ internals
    def _between(self, before: _Sample, after: _Sample, t: float, t_before: float) -> _Sample:
        """Degraded mode at ``t`` between two grid points: the target exactly, the commanded
        direction interpolated (the bridge's spline runs between the same points)."""
        weight = min(max((t - t_before) / self._period, 0.0), 1.0)
        blended = (1.0 - weight) * before.tracked_direction + weight * after.tracked_direction
        direction = _unit(blended)
        tilt, azimuth = tilt_azimuth_from_direction(direction)
        plunge = (1.0 - weight) * before.tracked[2] + weight * after.tracked[2]
        target_direction, _, target_plunge, _ = self._track.sample(np.array([t]))
        target_tilt, target_azimuth = tilt_azimuth_from_direction(target_direction[0])
        return _Sample(before.position, before.velocity,
                       np.array([float(target_tilt), float(target_azimuth), float(target_plunge[0])]),
                       np.array([float(tilt), float(azimuth), float(plunge)]), target_direction[0], direction,
                       before.reachable and after.reachable)


    def _samples(self, indices: NDArray[np.int64]) -> list[_Sample]:
        """Grid points by index (cached). In degraded mode each new point is seeded by the
        previous one, so they are solved in order from the last one known."""
        if self._stuck:
            return [self._degraded_sample(int(i)) for i in indices]
        missing = sorted({int(i) for i in indices if int(i) not in self._cache})
        if missing:
            times = self._grid_start + np.asarray(missing, dtype=float) * self._period
            for index, sample in zip(missing, self._solve(times)):
                self._cache[index] = sample
            self._trim(self._cache)
        return [self._cache[int(i)] for i in indices]

    @staticmethod
    def _trim(cache: dict) -> None:
        if len(cache) > 20000:
            # A long track: keep the recent part (older points are never asked again).
            keep = max(cache) - 10000
            for stale in [i for i in cache if i < keep]:
                del cache[stale]

    def _project_grid_point(self, index: int) -> None:
        """Make sure grid point ``index`` is projected (degraded mode). Forward from the
        nearest projected point before it, each seeded by the one before; a point before
        every projected one (a measurement stamped before the tracker started) is seeded by
        its successor, or by the initial seed."""
        projections = self._projections
        if index in projections:
            return
        before = [i for i in projections if i < index]
        if before:
            first = max(before) + 1
        else:
            first = index
        for i in range(first, index + 1):
            neighbour = projections.get(i - 1) or projections.get(i + 1)
            seed = self._initial_seed if neighbour is None else neighbour.tracked_direction
            if seed is not None and not np.all(np.isfinite(seed)):
                seed = None
            projections[i] = self._solve_degraded_at(self._grid_start + i * self._period, seed)
        self._trim(projections)

    def _degraded_sample(self, index: int) -> _Sample:
        """Grid point ``index`` in degraded mode: its projection and, for the rates, central
        differences with its neighbours' projections (solved in order, each seeded by the
        one before)."""
        projections = self._projections
        for wanted in (index, index + 1):
            self._project_grid_point(wanted)
        here = projections[index]
        after = projections[index + 1]
        before = projections.get(index - 1)
        if before is not None:
            velocity = (after.position - before.position) / (2.0 * self._period)
        else:
            velocity = (after.position - here.position) / self._period
        velocity = np.where(np.isfinite(velocity), velocity, 0.0)
        (motor, _), = self._stuck.items()
        velocity[motor - 1] = 0.0
        return _Sample(here.position, velocity, here.target, here.tracked, here.target_direction,
                       here.tracked_direction, here.reachable)

    def _clipped(self, velocity: NDArray[np.float64]) -> NDArray[np.float64]:
        limit = self._settings.max_velocity * (1.0 - _RATE_MARGIN)
        return np.clip(np.nan_to_num(velocity), -limit, limit)

    def _blended(self, times: NDArray[np.float64], samples: list[_Sample],
                 clip: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        positions = np.array([s.position for s in samples])
        velocities = np.array([s.velocity for s in samples])
        if clip:
            velocities = self._clipped(velocities)
        duration = self._blend_duration
        if duration > 0.0:
            s = np.clip((times - self._blend_start) / duration, 0.0, 1.0)[:, None]
            h00 = 2 * s**3 - 3 * s**2 + 1
            d00 = (6 * s**2 - 6 * s) / duration
            positions = positions + h00 * self._blend_offset
            velocities = velocities + d00 * self._blend_offset
        for motor, angle in self._stuck.items():
            positions[:, motor - 1] = angle
            velocities[:, motor - 1] = 0.0
        return positions, velocities

    def _blend_time(self, offset: NDArray[np.float64]) -> float:
        """Shortest blend within half of each motor's velocity and acceleration limit.

        The cubic Hermite blend ``(2 s^3 - 3 s^2 + 1) d`` of an offset ``d`` over ``T``
        peaks at ``1.5 |d| / T`` in velocity and ``6 |d| / T^2`` in acceleration.
        """
        d = np.abs(offset)
        if not np.any(d > 1e-12):
            return 0.0
        v_half = 0.5 * self._settings.max_velocity
        a_half = 0.5 * self._settings.max_acceleration
        return float(max(_MIN_BLEND, np.max(1.5 * d / v_half), np.max(np.sqrt(6.0 * d / a_half))))

    def _check_blend(self) -> None:
        duration = self._blend_duration
        if duration <= 0.0:
            return
        times = self._blend_start + np.linspace(0.0, duration, max(3, int(duration / self._period) + 2))
        positions = np.array([self.state_at(float(t)).position for t in times])
        settings = self._settings
        limits = settings.limits
        outside = (positions < limits.lower - 1e-9) | (positions > limits.upper + 1e-9)
        fk = forward_kinematics(settings.geometry, positions)
        margin, _ = singularity_measures(settings.geometry, positions)
        near_singular = ~(np.nanmin(margin, axis=-1) >= 0.5 * settings.min_reach_margin)
        bad = outside.any(axis=-1) | ~np.asarray(fk.valid) | near_singular
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise CommandRejected(
                f"the target is too far from the current pointing to acquire it directly: the blend onto it "
                f"leaves the workspace {times[k] - self._blend_start:.2f} s in (base angles "
                f"{', '.join(f'{float(v):.4f}' for v in positions[k])} rad); slew near it first "
                "(command/pointing)")

    def _limit_note(self, velocities: NDArray[np.float64]) -> str:
        settings = self._settings
        speed = np.abs(velocities)
        over = speed > settings.max_velocity * (1.0 + 1e-6)
        if np.any(over):
            m = int(np.argmax(np.max(speed / settings.max_velocity, axis=0)))
            return (f"motor {m + 1} would need {float(np.max(speed[:, m])):.3f} rad/s, above max_velocity "
                    f"{float(settings.max_velocity[m]):g} rad/s: following as closely as the limits allow")
        accel = np.abs(np.diff(velocities, axis=0)) / self._period
        over = accel > settings.max_acceleration * (1.0 + 1e-6)
        if np.any(over):
            m = int(np.argmax(np.max(accel / settings.max_acceleration, axis=0)))
            return (f"motor {m + 1} would need {float(np.max(accel[:, m])):.3f} rad/s^2, above max_acceleration "
                    f"{float(settings.max_acceleration[m]):g} rad/s^2: following as closely as the limits allow")
        return ""

    def _unreachable_text(self, sample: _Sample) -> str:
        tilt, azimuth, plunge = (float(v) for v in sample.target)
        if self._stuck:
            (motor, angle), = self._stuck.items()
            return (f"degraded mode: with motor {motor} stuck at {angle:.4f} rad no direction near the target "
                    f"(tilt {tilt:.4f}, azimuth {azimuth:.4f}) is reachable")
        return (f"no admissible pose near the target tilt {tilt:.4f} rad, azimuth {azimuth:.4f} rad, plunge "
                f"{plunge:.4f}: even the zenith at that plunge is outside the limits")

    # ------------------------------------------------------------------ solving
    def _solve(self, times: NDArray[np.float64]) -> list[_Sample]:
        """Normal mode: the target at ``times`` solved in closed form (a function of time)."""
        direction, direction_rate, plunge, plunge_rate = self._track.sample(times)
        tilt, azimuth = tilt_azimuth_from_direction(direction)
        target = np.stack([tilt, azimuth, plunge], axis=-1)
        limits = self._settings.limits
        clamped = np.clip(plunge, limits.plunge_lower, limits.plunge_upper)
        plunge_rate = np.where(clamped == plunge, plunge_rate, 0.0)
        theta, ok = self._admissible(tilt, azimuth, clamped)
        rates = base_angle_rates(self._settings.geometry, np.nan_to_num(theta), direction, direction_rate,
                                 clamped, plunge_rate)
        tracked_tilt = tilt.copy()
        if not np.all(ok):
            bad = ~ok
            tracked_tilt[bad] = self._largest_admissible_tilt(tilt[bad], azimuth[bad], clamped[bad])
            # The projection is a function of time: its rates by central differences.
            step = _RATE_STEP
            around = np.concatenate([times[bad] - step, times[bad] + step])
            d2, _, p2, _ = self._track.sample(around)
            t2, a2 = tilt_azimuth_from_direction(d2)
            p2 = np.clip(p2, limits.plunge_lower, limits.plunge_upper)
            t2 = self._largest_admissible_tilt(t2, a2, p2)
            q2, _ = self._admissible(t2, a2, p2, checks=False)
            count = int(bad.sum())
            q_now, _ = self._admissible(tracked_tilt[bad], azimuth[bad], clamped[bad], checks=False)
            theta[bad] = q_now
            rates[bad] = (q2[count:] - q2[:count]) / (2.0 * step)
        tracked_direction = direction_from_tilt_azimuth(tracked_tilt, azimuth)
        tracked = np.stack([tracked_tilt, azimuth, clamped], axis=-1)
        return [_Sample(theta[i], rates[i], target[i], tracked[i], direction[i], tracked_direction[i], bool(ok[i]))
                for i in range(times.size)]

    def _admissible(self, tilt: NDArray[np.float64], azimuth: NDArray[np.float64], plunge: NDArray[np.float64],
                    checks: bool = True) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Knee-out base angles and whether each pose passes every check of a slew."""
        if not checks:
            poses = np.stack([tilt, azimuth, plunge], axis=-1)
            ik = base_angles_from_pointing(self._settings.geometry, poses, limits=self._settings.limits)
            return np.array(ik.base_angles, dtype=float), np.array(ik.reachable, dtype=bool)
        return admissible_poses(self._settings, np.stack([tilt, azimuth, plunge], axis=-1))

    def _largest_admissible_tilt(self, tilt: NDArray[np.float64], azimuth: NDArray[np.float64],
                                 plunge: NDArray[np.float64]) -> NDArray[np.float64]:
        """Largest ``lambda * tilt`` (lambda in [0, 1]) on the same azimuth that is admissible
        (bisection; the admissible set of the joint is a cap around the zenith)."""
        low = np.zeros_like(tilt)
        high = np.ones_like(tilt)
        _, zenith_ok = self._admissible(np.zeros_like(tilt), azimuth, plunge)
        for _ in range(_BISECTIONS):
            middle = 0.5 * (low + high)
            _, ok = self._admissible(middle * tilt, azimuth, plunge)
            low = np.where(ok, middle, low)
            high = np.where(ok, high, middle)
        return np.where(zenith_ok, low * tilt, np.nan)

    def _solve_degraded_at(self, t: float, seed: NDArray[np.float64] | None) -> _Sample:
        """Degraded mode: the target at ``t`` projected near ``seed`` (the previous grid
        point's projection; None: the global nearest reachable direction). Rates are set
        by :meth:`_degraded_sample`."""
        settings = self._settings
        (motor, angle), = self._stuck.items()
        direction, _, plunge, _ = self._track.sample(np.array([t]))
        tilt, azimuth = tilt_azimuth_from_direction(direction[0])
        target = np.array([float(tilt), float(azimuth), float(plunge[0])])
        for _ in range(2):
            if seed is None:
                nearest = nearest_reachable_direction(
                    settings.geometry, settings.limits, motor, angle, direction[0],
                    min_reach_margin=settings.min_reach_margin + _CLEARANCE,
                    max_tilt=settings.max_tilt - _CLEARANCE)
                if nearest is None:
                    break
                seed = np.asarray(nearest[0], dtype=float)
            projected, reachable = self._project_locally(direction, seed)
            solution = pointing_with_stuck_motor(settings.geometry, settings.limits, motor, angle,
                                                 *tilt_azimuth_from_direction(projected[0]))
            q = np.asarray(solution.base_angles, dtype=float).reshape(ARM_COUNT)
            if np.all(np.isfinite(q)):
                t_tilt, t_az = tilt_azimuth_from_direction(projected[0])
                tracked = np.array([float(t_tilt), float(t_az), float(np.asarray(solution.plunge).reshape(-1)[0])])
                return _Sample(q, np.zeros(ARM_COUNT), target, tracked, direction[0], projected[0],
                               bool(reachable[0]))
            seed = None   # lost the reachable set locally: search globally once
        return _Sample(np.full(ARM_COUNT, np.nan), np.zeros(ARM_COUNT), target, np.full(3, np.nan), direction[0],
                       np.full(3, np.nan), False)

    def admissible_with_stuck_motor(self, directions: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether each direction is admissible with the stuck motor (degraded mode only).

        Parameters
        ----------
        directions : ndarray, shape (M, 3)
            Unit directions in the base frame.

        Returns
        -------
        ndarray of bool, shape (M,)

        What :func:`~canfield_ros.core.workspace.pointing_with_stuck_motor` decides (with the
        reach margin) plus ``max_tilt``, computed from the directions themselves: the
        projection asks this some dozen times per grid point, and the public function's
        validation and angle conversions would cost more than the maths (the tests check
        the two agree).
        """
        if len(self._stuck) != 1:
            raise ValueError("admissible_with_stuck_motor: no motor is stuck")
        settings = self._settings
        geometry, limits = settings.geometry, settings.limits
        (motor, angle), = self._stuck.items()
        index = motor - 1
        bisector = directions + _ZENITH
        normal = bisector / np.linalg.norm(bisector, axis=-1, keepdims=True)
        mid_k = (geometry.r - geometry.l * math.cos(angle)) * _HINGES[index] + geometry.l * math.sin(angle) * _ZENITH
        offset = normal @ mid_k
        with np.errstate(invalid="ignore", divide="ignore"):
            plunge = offset / normal[:, 2]
            delta, sine = arm_sine(geometry, normal, offset)
            magnitude = np.abs(sine)
            reach_ok = magnitude <= math.cos(settings.min_reach_margin + _CLEARANCE)
            theta = np.pi + delta - np.arcsin(np.clip(sine, -1.0, 1.0))
        ok = reach_ok & (theta >= limits.lower) & (theta <= limits.upper)
        ok[:, index] = True
        return (np.all(ok, axis=-1) & (plunge >= limits.plunge_lower) & (plunge <= limits.plunge_upper)
                & (directions[:, 2] >= math.cos(settings.max_tilt - _CLEARANCE)))

    def _project_locally(self, targets: NDArray[np.float64], seed: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Nearest admissible direction to each target in the neighbourhood of ``seed``
        (shape (3,), admissible); returns (directions (M, 3), target reachable (M,)).

        For an unreachable target ``T`` the nearest admissible direction lies where a ray
        from ``T`` first enters the admissible set: along the ray at angle ``psi`` in
        ``T``'s tangent plane that entry is found by bisection (precise and smooth in
        ``psi``), and ``psi`` is minimised by parabolic steps starting from the direction
        of the seed. Starting there keeps the projection on the part of the boundary it
        was on: it moves continuously and never jumps to another part.
        """
        reachable = self.admissible_with_stuck_motor(targets)
        result = targets.copy()
        todo = np.flatnonzero(~reachable)
        if todo.size == 0:
            return result, reachable
        target = targets[todo]                                   # (m, 3)
        toward = seed[None, :] - np.sum(seed * target, axis=-1, keepdims=True) * target
        norm = np.linalg.norm(toward, axis=-1, keepdims=True)
        fallback = np.cross(target, np.where(np.abs(target[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]]))
        e_a = np.where(norm > 1e-12, toward / np.maximum(norm, 1e-300), _unit(fallback))
        e_b = np.cross(target, e_a)
        start_radius = pointing_error(target, np.broadcast_to(seed, target.shape))
        # A scan of the half-plane toward the seed first (the nearest boundary point can
        # lie at any angle from there when the target is about as far from the boundary
        # as it moved since the seed), then parabolic steps.
        scan = np.linspace(-0.5 * math.pi, 0.5 * math.pi, _PSI_SCAN)
        angles = np.broadcast_to(scan, (todo.size, scan.size))
        radius = self._entry_radius(target, e_a, e_b, angles, start_radius)
        pick = np.argmin(radius, axis=1)
        best_radius = radius[np.arange(todo.size), pick]
        psi = scan[pick]
        best_psi = psi.copy()
        spread = np.full(todo.size, _PSI_SPREAD)
        for _ in range(_PSI_ROUNDS):
            offsets = np.array([-1.0, 0.0, 1.0])
            angles = psi[:, None] + spread[:, None] * offsets[None, :]            # (m, 3)
            radius = self._entry_radius(target, e_a, e_b, angles, start_radius)   # (m, 3)
            # Parabola through the three (inf where a ray never entered: take the best).
            r_minus, r_mid, r_plus = radius[:, 0], radius[:, 1], radius[:, 2]
            curvature = r_minus - 2.0 * r_mid + r_plus
            with np.errstate(invalid="ignore", divide="ignore"):
                vertex = 0.5 * (r_minus - r_plus) / curvature
            finite = np.all(np.isfinite(radius), axis=1) & (curvature > 0.0)
            pick = np.argmin(radius, axis=1)
            fallback_angle = angles[np.arange(todo.size), pick]
            candidate = np.where(finite, psi + np.clip(vertex, -1.0, 1.0) * spread, fallback_angle)
            smallest = radius[np.arange(todo.size), pick]
            improved = smallest < best_radius
            best_radius = np.where(improved, smallest, best_radius)
            best_psi = np.where(improved, fallback_angle, best_psi)
            psi = candidate
            spread = spread * _PSI_SHRINK
        final = self._entry_radius(target, e_a, e_b, psi[:, None], start_radius)[:, 0]
        use_final = final <= best_radius
        radius = np.where(use_final, final, best_radius)
        psi = np.where(use_final, psi, best_psi)
        lost = ~np.isfinite(radius)
        radius = np.where(lost, start_radius, radius)
        psi = np.where(lost, 0.0, psi)
        direction = np.cos(psi)[:, None] * e_a + np.sin(psi)[:, None] * e_b
        result[todo] = _unit(np.cos(radius)[:, None] * target + np.sin(radius)[:, None] * direction)
        if np.any(lost):
            result[todo[lost]] = seed
        return result, reachable

    def _entry_radius(self, target: NDArray[np.float64], e_a: NDArray[np.float64], e_b: NDArray[np.float64],
                      angles: NDArray[np.float64], start_radius: NDArray[np.float64]) -> NDArray[np.float64]:
        """Angle (rad) from each target along the rays at ``angles`` (shape (m, k)) to where
        they enter the admissible set, sampled at ever finer steps; ``inf`` where a ray does not enter
        within a quarter turn."""
        m, k = angles.shape
        direction = (np.cos(angles)[..., None] * e_a[:, None, :] + np.sin(angles)[..., None] * e_b[:, None, :])
        base = np.broadcast_to(target[:, None, :], direction.shape)

        def admissible(radius: NDArray[np.float64]) -> NDArray[np.bool_]:
            """Radii of shape (m, k) or (m, k, S) along the rays."""
            extra = radius.ndim - 2
            b = base.reshape(base.shape[:2] + (1,) * extra + (3,))
            d = direction.reshape(direction.shape[:2] + (1,) * extra + (3,))
            points = np.cos(radius)[..., None] * b + np.sin(radius)[..., None] * d
            return self.admissible_with_stuck_motor(points.reshape(-1, 3)).reshape(radius.shape)

        high = np.broadcast_to((start_radius + _RAY_SLACK)[:, None], (m, k)).copy()
        inside = admissible(high)
        for _ in range(4):   # widen the bracket where the ray has not entered yet
            if np.all(inside):
                break
            high = np.where(inside, high, np.minimum(2.0 * high, 0.5 * math.pi))
            inside = admissible(high)
        low = np.zeros_like(high)
        fractions = np.linspace(0.0, 1.0, _RAY_SAMPLES)
        for _ in range(_RAY_LEVELS):
            # The first admissible sample of each ray brackets its entry (the target
            # itself, at 0, is not admissible).
            radii = low[..., None] + (high - low)[..., None] * fractions
            ok = admissible(radii)
            ok[..., -1] = True
            first = np.argmax(ok, axis=-1)
            first = np.maximum(first, 1)
            high = np.take_along_axis(radii, first[..., None], axis=-1)[..., 0]
            low = np.take_along_axis(radii, (first - 1)[..., None], axis=-1)[..., 0]
        return np.where(inside, high, np.inf)
