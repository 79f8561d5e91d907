"""Tracking runs against a started system: targets, ground truth and figures of merit.

Used by the demo's tracking act, by ``scripts/bench_tracking.py`` and by the end-to-end
tracking tests. The targets are analytic (:class:`GreatCircle`), so the error is measured
against the target itself, not against what the controller made of it; the achieved
pointing is the simulator's ground truth (true motor angles through the forward
kinematics) sampled at every SYNC.

Times are ROS times (s) on the system clock, which is the controller's clock.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from numpy.typing import NDArray

from canfield_ros.core import kinematics as kin
from canfield_ros.fieldbus.drive_simulator import DriveSimulator
from canfield_ros.apps.scenario import ScenarioClient, call_until_success
from canfield_ros.core.motion_planner import PlannerSettings
from canfield_ros.core.tracking import admissible_poses, pointing_error

__all__ = [
    "GreatCircle",
    "sky_pass",
    "GroundTruthRecorder",
    "TrackingRun",
    "point_at",
    "track_with_one_trajectory",
    "track_with_stream",
    "TrackingActReport",
    "run_tracking_act",
]


@dataclass(frozen=True)
class GreatCircle:
    """A target moving at a constant rate on a great circle.

    ``direction(t) = cos(phase) e1 + sin(phase) e2`` with ``phase = rate (t - t0)``.

    Attributes
    ----------
    e1, e2 : ndarray, shape (3,)
        Orthonormal; ``e1`` is the direction at ``t0``, ``e2`` the direction of motion.
    rate : float
        Angular rate, rad/s.
    t0 : float
        Clock time of ``e1``, s.
    """

    e1: NDArray[np.float64]
    e2: NDArray[np.float64]
    rate: float
    t0: float = 0.0

    @classmethod
    def through(cls, tilt: float, azimuth: float, heading: float, rate: float, t0: float = 0.0) -> "GreatCircle":
        """The great circle through ``(tilt, azimuth)`` at ``t0``, moving toward ``heading``
        (rad, measured in the tangent plane from the direction of increasing tilt toward
        increasing azimuth)."""
        e1 = kin.direction_from_tilt_azimuth(tilt, azimuth)
        toward_tilt = np.array([math.cos(tilt) * math.cos(azimuth), math.cos(tilt) * math.sin(azimuth),
                                -math.sin(tilt)])
        toward_azimuth = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])
        e2 = math.cos(heading) * toward_tilt + math.sin(heading) * toward_azimuth
        return cls(e1, e2 / np.linalg.norm(e2), float(rate), float(t0))

    def at(self, t: float | NDArray[np.float64]) -> "GreatCircle":
        """The same circle with ``t0`` moved to ``t`` (a copy)."""
        return GreatCircle(self.e1, self.e2, self.rate, float(t))

    def directions(self, t: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
        """Unit directions at clock times ``t`` (shape (M,)), shape (M, 3)."""
        phase = self.rate * (np.asarray(t, dtype=float) - self.t0)
        return np.cos(phase)[..., None] * self.e1 + np.sin(phase)[..., None] * self.e2

    def poses(self, t: Sequence[float] | NDArray[np.float64], plunge: float) -> NDArray[np.float64]:
        """``(tilt, azimuth, plunge)`` at clock times ``t``, shape (M, 3)."""
        tilt, azimuth = kin.tilt_azimuth_from_direction(self.directions(t))
        return np.stack([tilt, azimuth, np.full(np.shape(tilt), float(plunge))], axis=-1)


def sky_pass(duration: float, horizon_tilt: float = 1.05, closest_tilt: float = 0.03,
             azimuth: float = 0.4) -> GreatCircle:
    """A pass across the sky: rises at ``horizon_tilt``, passes ``closest_tilt`` from the
    zenith at ``duration / 2``, sets at ``horizon_tilt`` on the other side at ``duration``
    (times from ``t0 = 0``; move it with :meth:`GreatCircle.at`).

    The circle's closest point to the zenith lies at ``azimuth`` + pi/2 side; the pass
    moves along ``azimuth``.
    """
    if not 0.0 <= closest_tilt < horizon_tilt < math.pi / 2:
        raise ValueError(f"need 0 <= closest_tilt < horizon_tilt < pi/2, got {closest_tilt}, {horizon_tilt}")
    if not duration > 0.0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    # Closest point c (tilt closest_tilt) and direction of motion m (horizontal, along
    # `azimuth`): direction(s) = cos s c + sin s m.
    c = kin.direction_from_tilt_azimuth(closest_tilt, azimuth + math.pi / 2)
    m = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    m = m - (m @ c) * c
    m /= np.linalg.norm(m)
    half = math.acos(math.cos(horizon_tilt) / c[2])
    rate = 2.0 * half / duration
    start = math.cos(-half) * c + math.sin(-half) * m
    motion = -math.sin(-half) * c + math.cos(-half) * m
    return GreatCircle(start, motion / np.linalg.norm(motion), rate, 0.0)


class GroundTruthRecorder:
    """The simulator's true base angles at every SYNC, on the ROS clock.

    Parameters
    ----------
    simulator : DriveSimulator
        In this process (its clock is ``time.monotonic``).
    """

    def __init__(self, simulator: DriveSimulator) -> None:
        self._lock = threading.Lock()
        self._times: list[float] = []
        self._angles: list[tuple[float, ...]] = []
        self._recording = False
        # The simulator stamps SYNCs on the monotonic clock; the ROS clock is the system clock.
        self._offset = time.time() - time.monotonic()
        simulator.add_sync_listener(self._on_sync)

    def _on_sync(self, now: float, angles: tuple[float, ...]) -> None:
        if self._recording:
            with self._lock:
                self._times.append(now + self._offset)
                self._angles.append(angles)

    def start(self) -> None:
        """Start (again) from an empty record."""
        with self._lock:
            self._times.clear()
            self._angles.clear()
            self._offset = time.time() - time.monotonic()
        self._recording = True

    def stop(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Stop; returns (times (M,) s, true base angles (M, 3) rad)."""
        self._recording = False
        with self._lock:
            return np.array(self._times), np.array(self._angles, dtype=float).reshape(-1, 3)


@dataclass(frozen=True)
class TrackingRun:
    """One tracking run on the ground truth.

    Attributes
    ----------
    times : ndarray, shape (M,)
        SYNC times, s (ROS clock).
    target : ndarray, shape (M, 3)
        Target direction then.
    achieved : ndarray, shape (M, 3)
        Pointing direction of the true motor angles then.
    base_angles : ndarray, shape (M, 3)
        True base angles, rad.
    error : ndarray, shape (M,)
        Angle between them, rad.
    start : float
        When the target started moving, s.
    admissible : ndarray of bool, shape (M,)
        Whether the target was admissible in normal mode then
        (:func:`~canfield_ros.core.tracking.admissible_poses`); elsewhere the controller tracks
        its nearest admissible direction.
    commanded : ndarray, shape (M, 3)
        What the controller commanded then (``state/tracking``'s ``tracked_*``, the latest
        before each sample; ``nan`` before the first).
    """

    times: NDArray[np.float64]
    target: NDArray[np.float64]
    achieved: NDArray[np.float64]
    base_angles: NDArray[np.float64]
    error: NDArray[np.float64]
    start: float
    admissible: NDArray[np.bool_]
    commanded: NDArray[np.float64]

    def after(self, delay: float, admissible_only: bool = True) -> NDArray[np.float64]:
        """Errors from ``delay`` s after the start on (the steady state), rad; by default
        only where the target was admissible."""
        keep = self.times >= self.start + delay
        if admissible_only:
            keep &= self.admissible
        return self.error[keep]

    def steady_state(self, delay: float = 2.0) -> tuple[float, float]:
        """(max, RMS) error from ``delay`` s after the start on, where the target was
        admissible, rad."""
        errors = self.after(delay)
        if errors.size == 0:
            return math.nan, math.nan
        return float(np.max(errors)), float(np.sqrt(np.mean(errors**2)))

    def acquisition_time(self, threshold: float = 1e-3) -> float:
        """Time from the start until the error stays below ``threshold`` (rad), s
        (``inf`` if it never does)."""
        after = self.times >= self.start
        times, errors = self.times[after], self.error[after]
        above = np.flatnonzero(errors >= threshold)
        if above.size == 0:
            return 0.0 if times.size else math.inf
        if above[-1] == errors.size - 1:
            return math.inf
        return float(times[above[-1] + 1] - self.start)


def point_at(client: ScenarioClient, pose: Sequence[float]) -> None:
    """Slew to ``pose`` (tilt, azimuth, plunge) and wait until the joint is still."""
    client.command("pointing", list(pose))
    status = client.wait_status()
    if status.get("result") != "accepted":
        raise RuntimeError(f"slew to {list(pose)} rejected: {status.get('reason')}")
    client.settle(status)


def _finish(client: ScenarioClient, recorder: GroundTruthRecorder, settings: PlannerSettings,
            circle: GreatCircle, start: float, plunge: float) -> TrackingRun:
    times, angles = recorder.stop()
    if times.size == 0:
        raise RuntimeError("no ground truth recorded: is the simulator running?")
    target = circle.directions(times)
    fk = kin.forward_kinematics(settings.geometry, angles)
    achieved = np.asarray(fk.pointing, dtype=float)
    _, admissible = admissible_poses(settings, circle.poses(times, plunge))
    commanded = np.full((times.size, 3), np.nan)
    log = [(t, values) for t, values in client.tracking_states() if t >= times[0] - 1.0]
    if len(log) >= 2:
        # state/tracking comes at state_rate: interpolate between its samples (directions,
        # renormalised), or the staleness of the last one would be taken for an error.
        stamps = np.array([t for t, _ in log])
        tracked = np.array([values[3:5] for _, values in log], dtype=float)
        directions = kin.direction_from_tilt_azimuth(tracked[:, 0], tracked[:, 1])
        index = np.searchsorted(stamps, times, side="right") - 1
        known = (index >= 0) & (index < stamps.size - 1)
        k = index[known]
        weight = ((times[known] - stamps[k]) / (stamps[k + 1] - stamps[k]))[:, None]
        blended = (1.0 - weight) * directions[k] + weight * directions[k + 1]
        commanded[known] = blended / np.linalg.norm(blended, axis=-1, keepdims=True)
    return TrackingRun(times, target, achieved, angles, pointing_error(target, achieved), start, admissible,
                       commanded)


def _wait_until(clock_time: float) -> None:
    while True:
        remaining = clock_time - time.time()
        if remaining <= 0.0:
            return
        time.sleep(min(remaining, 0.05))


def track_with_one_trajectory(client: ScenarioClient, recorder: GroundTruthRecorder,
                              settings: PlannerSettings, circle: GreatCircle, duration: float,
                              plunge: float = 0.09, point_period: float = 0.5,
                              lead: float = 0.3, during: Callable[[float], None] | None = None
                              ) -> TrackingRun:
    """Track ``circle`` (its ``t0`` is moved to the start) for ``duration`` s, sent as one
    ``command/track`` trajectory with a point every ``point_period`` s, starting ``lead``
    s after it is sent (the joint holds the first point until then).

    ``during(elapsed)`` is called about every 50 ms while it runs (e.g. to inject a fault).
    """
    start = time.time() + lead
    circle = circle.at(start)
    count = int(math.ceil(duration / point_period)) + 1
    times = np.arange(count) * point_period
    recorder.start()
    client.command_track(start, times, circle.poses(start + times, plunge))
    status = client.wait_status()
    if status.get("result") != "accepted":
        recorder.stop()
        raise RuntimeError(f"track rejected: {status.get('reason')}")
    end = start + duration
    while time.time() < end:
        if during is not None:
            during(time.time() - start)
        time.sleep(0.05)
    return _finish(client, recorder, settings, circle, start, plunge)


def track_with_stream(client: ScenarioClient, recorder: GroundTruthRecorder, settings: PlannerSettings,
                      circle: GreatCircle, duration: float, plunge: float = 0.09,
                      update_period: float = 0.1, segment: float = 0.3, point_period: float = 0.05,
                      lead: float = 0.3) -> TrackingRun:
    """Track ``circle`` for ``duration`` s as a stream of short overlapping trajectories:
    every ``update_period`` s one covering the next ``segment`` s with a point every
    ``point_period`` s, stamped with the time it is sent."""
    start = time.time() + lead
    circle = circle.at(start)
    recorder.start()
    first = True
    next_send = time.time()
    end = start + duration
    while time.time() < end:
        now = time.time()
        stamp = max(now, start)
        times = np.arange(0.0, segment + 1e-9, point_period)
        if first:
            # The first one starts at the target's start and covers the lead as well.
            stamp = start
        client.command_track(stamp, times, circle.poses(stamp + times, plunge))
        if first:
            status = client.wait_status()
            if status.get("result") != "accepted":
                recorder.stop()
                raise RuntimeError(f"track rejected: {status.get('reason')}")
            first = False
        next_send += update_period
        _wait_until(max(next_send, time.time()))
    return _finish(client, recorder, settings, circle, start, plunge)


# --------------------------------------------------------------------------------------
# The demo's tracking act
# --------------------------------------------------------------------------------------

@dataclass
class TrackingActReport:
    """Figures of the tracking act (``tracking`` in the demo's ``--report``).

    Attributes
    ----------
    pass_duration : float
        Duration of each pass, s.
    rate : float
        The target's angular rate, rad/s.
    normal : dict
        ``max_error_rad`` and ``rms_error_rad`` after ``settle_s`` where the target is
        admissible, ``fraction_beyond_workspace`` of the pass.
    degraded : dict
        ``max_error_rad`` / ``rms_error_rad`` to the target and ``max_tracking_error_rad``
        / ``rms_tracking_error_rad`` to what was commanded (its nearest reachable
        direction) from 1 s after the fault was detected, ``stuck_motor``, ``jam_time_s``
        and ``detected_time_s`` (from the pass start) and ``stuck_motor_motion_rad`` after
        the jam.
    runs : dict of str to TrackingRun
        ``normal`` and ``degraded``, for the figure.
    """

    pass_duration: float
    rate: float
    normal: dict
    degraded: dict
    runs: dict

    def as_dict(self) -> dict:
        """The figures as JSON-ready values, the report's ``tracking`` keys."""
        return {"pass_duration_s": self.pass_duration, "rate_rad_s": self.rate,
                "normal": self.normal, "degraded": self.degraded}


def run_tracking_act(client: ScenarioClient, recorder: GroundTruthRecorder, injector,
                     settings: PlannerSettings, pass_duration: float = 20.0, stuck_motor: int = 2,
                     jam_fraction: float = 0.2, plunge: float = 0.09,
                     log: Callable[[str], None] = lambda line: None) -> TrackingActReport:
    """A target passes across the sky (rises near the horizon, passes near the zenith,
    sets), tracked in normal mode; then the same pass, with ``stuck_motor`` jamming (silent)
    after ``jam_fraction`` of it: the monitor detects it and the controller goes on tracking
    the nearest reachable direction with two motors. Finally the drive is recovered, the
    fault cleared and the joint homed.

    ``injector`` is a :class:`~canfield_ros.apps.scenario.FaultInjector`; the system is enabled.
    """
    circle = sky_pass(pass_duration)
    start_pose = circle.poses([0.0], plunge)[0]
    settle = 2.0

    point_at(client, start_pose)
    normal = track_with_one_trajectory(client, recorder, settings, circle, pass_duration, plunge)
    normal_max, normal_rms = normal.steady_state(settle)
    outside = float(np.mean(~normal.admissible[normal.times >= normal.start]))
    log(f"tracking pass ({pass_duration:.0f} s at {math.degrees(circle.rate):.2f} deg/s, through "
        f"{math.degrees(0.03):.1f} deg from the zenith): max error {normal_max:.2e} rad, RMS {normal_rms:.2e} rad "
        f"after {settle:.0f} s where the target is admissible ({100 * outside:.0f}% of the pass is beyond the "
        f"workspace's edge near the horizon: its nearest admissible direction is tracked there)")
    time.sleep(1.0)   # the end of the pass: extrapolation, then holding

    point_at(client, start_pose)
    faults_before = len(client.faults)
    state = {"jammed": None, "detected": None}

    def jam_when_due(elapsed: float) -> None:
        if state["jammed"] is None and elapsed >= jam_fraction * pass_duration:
            injector.inject_blockage(stuck_motor, math.nan, False)
            state["jammed"] = elapsed
        if state["jammed"] is not None and state["detected"] is None and any(
                f.level == b"\x02" or (isinstance(f.level, int) and f.level == 2)
                for _, f in client.faults[faults_before:]):
            state["detected"] = elapsed

    degraded = track_with_one_trajectory(client, recorder, settings, circle, pass_duration, plunge,
                                         during=jam_when_due)
    if state["jammed"] is None:
        raise RuntimeError("the pass ended before the motor was jammed")
    detected = state["detected"] if state["detected"] is not None else math.nan
    after = degraded.times >= degraded.start + (detected if math.isfinite(detected) else pass_duration) + 1.0
    errors = degraded.error[after]
    jam_index = np.searchsorted(degraded.times, degraded.start + state["jammed"])
    stuck_motion = float(np.ptp(degraded.base_angles[jam_index:, stuck_motor - 1])) if jam_index < degraded.times.size \
        else math.nan
    tracking_errors = pointing_error(degraded.commanded[after], degraded.achieved[after])
    tracking_errors = tracking_errors[np.isfinite(tracking_errors)]
    degraded_figures = {
        "stuck_motor": stuck_motor,
        "jam_time_s": state["jammed"],
        "detected_time_s": detected,
        "max_error_rad": float(np.max(errors)) if errors.size else math.nan,
        "rms_error_rad": float(np.sqrt(np.mean(errors ** 2))) if errors.size else math.nan,
        "max_tracking_error_rad": float(np.max(tracking_errors)) if tracking_errors.size else math.nan,
        "rms_tracking_error_rad": (float(np.sqrt(np.mean(tracking_errors ** 2))) if tracking_errors.size
                                   else math.nan),
        "stuck_motor_motion_rad": stuck_motion,
    }
    log(f"the same pass, motor {stuck_motor} jamming {state['jammed']:.1f} s in (silent): detected "
        f"{detected - state['jammed']:.2f} s later, then tracked with two motors: error to the target max "
        f"{degraded_figures['max_error_rad']:.3f} rad, RMS {degraded_figures['rms_error_rad']:.3f} rad (it leaves "
        f"the reduced workspace), to the nearest reachable direction commanded RMS "
        f"{degraded_figures['rms_tracking_error_rad']:.1e} rad; motor {stuck_motor} moved {stuck_motion:.1e} rad")

    injector.clear_blockage(stuck_motor)
    client.call("can_bridge/recover", timeout=10.0)
    call_until_success(client, "clear_fault", timeout=3.0)
    client.wait_for(lambda: client.faults[-1][1].level == DiagnosticStatus.OK, 3.0, "the fault to clear")
    time.sleep(0.2)
    client.call("home")
    client.wait_status()
    client.wait_still()
    log("recovered and homed")
    return TrackingActReport(
        pass_duration, circle.rate,
        {"max_error_rad": normal_max, "rms_error_rad": normal_rms, "settle_s": settle,
         "fraction_beyond_workspace": outside},
        degraded_figures, {"normal": normal, "degraded": degraded})
