"""Tracking core (canfield_ros.core.tracking): targets, feed-forward rates, limits, degraded mode.

Pure numpy, no ROS. The maths is checked against independent methods: the analytic great
circle, finite differences of the closed-form inverse kinematics, and a brute-force search
of the reduced workspace.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings as hypothesis_settings, strategies as st

from canfield_ros.nodes.controller import DEFAULT_PARAMETERS, settings_from_parameters
from canfield_ros.core.kinematics import (
    base_angles_from_pointing,
    direction_from_tilt_azimuth,
    forward_kinematics,
    tilt_azimuth_from_direction,
)
from canfield_ros.core.motion_planner import CommandRejected, MotionState
from canfield_ros.core.tracking import (
    MAX_TRACK_DURATION,
    MAX_TRACK_POINTS,
    Tracker,
    base_angle_rates,
    make_target_track,
    pointing_error,
)
from canfield_ros.apps.tracking_scenario import GreatCircle, sky_pass
from canfield_ros.core.workspace import pointing_with_stuck_motor

SETTINGS = settings_from_parameters(dict(DEFAULT_PARAMETERS))
GEOMETRY = SETTINGS.geometry
PLUNGE = 0.09


def circle_track(circle: GreatCircle, duration: float, period: float, start: float = 0.0,
                 extrapolation: float = 0.5):
    times = np.arange(0.0, duration + 1e-9, period)
    return make_target_track(start, times, circle.poses(start + times, PLUNGE), extrapolation)


def start_on(track, t: float) -> MotionState:
    direction, _, plunge, _ = track.sample([t])
    tilt, azimuth = tilt_azimuth_from_direction(direction[0])
    return MotionState(base_angles_from_pointing(GEOMETRY, [float(tilt), float(azimuth), float(plunge[0])]).base_angles)


# --------------------------------------------------------------------------------------
# Target validation
# --------------------------------------------------------------------------------------

@pytest.mark.parametrize("times, poses, match", [
    ([0.0, 1.0, 0.5], [[0.1, 0, PLUNGE]] * 3, "must increase: point 2"),
    ([0.0, 1.0, 1.0], [[0.1, 0, PLUNGE]] * 3, "must increase: point 2"),
    ([0.0, math.nan], [[0.1, 0, PLUNGE]] * 2, "time_from_start must be finite"),
    ([0.0, 1.0], [[0.1, math.nan, PLUNGE], [0.1, 0, PLUNGE]], "target point must be finite"),
    ([0.0, 1.0], [[0.1, 0, math.inf], [0.1, 0, PLUNGE]], "target point must be finite"),
    ([-0.5, 1.0], [[0.1, 0, PLUNGE]] * 2, "negative"),
    ([0.0, MAX_TRACK_DURATION + 1.0], [[0.1, 0, PLUNGE]] * 2, "longer than"),
    ([0.0, 1.0], [[-0.1, 0, PLUNGE], [0.1, 0, PLUNGE]], r"tilt of point 0 .* outside \[0, pi\)"),
    ([0.0, 1.0], [[0.1, 0, PLUNGE], [3.2, 0, PLUNGE]], "tilt of point 1"),
    ([0.0, 1.0], [[0.1, 0, 0.0], [0.1, 0, PLUNGE]], "plunge of point 0"),
    ([0.0, 1.0], [[0.1, 0, PLUNGE], [0.1, 0, PLUNGE, 1.0]], "must be numbers|shape"),
    ([], [], "no points"),
])
def test_bad_targets_are_refused_with_the_reason(times, poses, match):
    with pytest.raises(ValueError, match=match):
        make_target_track(0.0, times, poses, 0.5)


def test_too_many_points_are_refused_before_they_are_read():
    class Exploding:
        def __array__(self, *args, **kwargs):  # pragma: no cover - must not be reached
            raise AssertionError("read")

    times = np.arange(MAX_TRACK_POINTS + 1, dtype=float)
    with pytest.raises(ValueError, match=f"more than {MAX_TRACK_POINTS}"):
        make_target_track(0.0, times, Exploding(), 0.5)


def test_opposite_consecutive_directions_have_no_great_circle():
    with pytest.raises(ValueError, match="opposite"):
        make_target_track(0.0, [0.0, 1.0], [[0.5, 0.0, PLUNGE], [math.pi - 0.5, math.pi, PLUNGE]], 0.5)


def test_bad_extrapolation_is_refused():
    with pytest.raises(ValueError, match="extrapolation"):
        make_target_track(0.0, [0.0], [[0.1, 0.0, PLUNGE]], -1.0)


# --------------------------------------------------------------------------------------
# The target between and past its points
# --------------------------------------------------------------------------------------

@hypothesis_settings(max_examples=40, deadline=None)
@given(tilt=st.floats(0.05, 1.0), azimuth=st.floats(-math.pi, math.pi), heading=st.floats(0, 2 * math.pi),
       rate=st.floats(0.001, 0.5), period=st.floats(0.05, 2.0))
def test_samples_of_a_great_circle_are_reproduced_between_and_past_the_points(tilt, azimuth, heading, rate, period):
    circle = GreatCircle.through(tilt, azimuth, heading, rate)
    duration = 4.0 * period
    track = circle_track(circle, duration, period, extrapolation=1.0)
    t = np.linspace(0.0, duration + 1.0, 97)  # into the extrapolation
    direction, direction_rate, plunge, plunge_rate = track.sample(t)
    assert np.max(pointing_error(direction, circle.directions(t))) < 1e-9
    # The rate is the circle's tangent times its angular rate (independent: the analytic one).
    phase = circle.rate * t
    expected_rate = circle.rate * (-np.sin(phase)[:, None] * circle.e1 + np.cos(phase)[:, None] * circle.e2)
    inside = t < duration + 1.0 - 1e-9
    assert np.allclose(direction_rate[inside], expected_rate[inside], atol=1e-9 * max(1.0, rate))
    assert np.allclose(plunge, PLUNGE) and np.allclose(plunge_rate, 0.0)


def test_the_target_holds_before_its_first_point_and_after_its_extrapolation():
    circle = GreatCircle.through(0.3, 0.0, 0.0, 0.1)
    track = make_target_track(10.0, [1.0, 2.0], circle.poses([1.0, 2.0], PLUNGE), 0.5)
    before, before_rate, _, _ = track.sample([5.0, 10.5])
    assert np.max(pointing_error(before, circle.directions([1.0, 1.0]))) < 1e-12
    assert np.all(before_rate == 0.0)
    after, after_rate, _, _ = track.sample([12.5, 20.0])
    assert np.max(pointing_error(after, circle.directions([2.5, 2.5]))) < 1e-9
    assert np.all(after_rate == 0.0)
    assert track.end_time == pytest.approx(12.5)


def test_a_zenith_pass_does_not_spin_the_azimuth():
    # Points every second straight over the zenith: tilt/azimuth interpolation would swing
    # the azimuth by pi between two points; on the great circle the direction moves at
    # the circle's rate, through tilt 0.
    circle = sky_pass(20.0, horizon_tilt=1.0, closest_tilt=0.0)
    track = circle_track(circle, 20.0, 1.0)
    t = np.linspace(9.0, 11.0, 2001)
    direction, direction_rate, _, _ = track.sample(t)
    speed = np.linalg.norm(direction_rate, axis=-1)
    assert np.allclose(speed, circle.rate, rtol=1e-9)
    assert np.max(pointing_error(direction, circle.directions(t))) < 1e-9
    tilt, _ = tilt_azimuth_from_direction(direction)
    assert tilt.min() < 1e-3


def test_azimuth_wrap_is_a_small_move():
    # Azimuth 3.1 to -3.1 (the same as 3.1832): 0.083 rad of azimuth, not 6.2.
    track = make_target_track(0.0, [0.0, 1.0], [[0.5, 3.1, PLUNGE], [0.5, -3.1, PLUNGE]], 0.0)
    _, direction_rate, _, _ = track.sample([0.5])
    expected = float(pointing_error(direction_from_tilt_azimuth(0.5, 3.1), direction_from_tilt_azimuth(0.5, -3.1)))
    assert np.linalg.norm(direction_rate[0]) == pytest.approx(expected, rel=1e-9)
    assert expected < 0.05


# --------------------------------------------------------------------------------------
# Feed-forward rates
# --------------------------------------------------------------------------------------

@hypothesis_settings(max_examples=60, deadline=None)
@given(tilt=st.floats(0.0, 1.0), azimuth=st.floats(-math.pi, math.pi), heading=st.floats(0, 2 * math.pi),
       rate=st.floats(0.01, 1.0), plunge_rate=st.floats(-0.01, 0.01))
def test_base_angle_rates_match_finite_differences_of_the_inverse_kinematics(tilt, azimuth, heading, rate,
                                                                           plunge_rate):
    circle = GreatCircle.through(max(tilt, 1e-9), azimuth, heading, rate)
    step = 1e-5

    def pose(t):
        direction = circle.directions([t])[0]
        t_, a_ = tilt_azimuth_from_direction(direction)
        return np.array([float(t_), float(a_), PLUNGE + plunge_rate * t])

    q = base_angles_from_pointing(GEOMETRY, pose(0.0)).base_angles
    q_minus = base_angles_from_pointing(GEOMETRY, pose(-step)).base_angles
    q_plus = base_angles_from_pointing(GEOMETRY, pose(step)).base_angles
    numeric = (q_plus - q_minus) / (2 * step)
    direction = circle.directions([0.0])
    direction_rate = circle.rate * circle.e2[None]
    analytic = base_angle_rates(GEOMETRY, q[None], direction, direction_rate, np.array([PLUNGE]),
                                np.array([plunge_rate]))[0]
    assert np.allclose(analytic, numeric, rtol=1e-5, atol=1e-7)


# --------------------------------------------------------------------------------------
# Tracker: normal mode
# --------------------------------------------------------------------------------------

def test_the_window_points_where_the_target_is_at_every_instant_between_its_points():
    circle = GreatCircle.through(0.4, 0.3, 0.7, math.radians(3.0))
    track = circle_track(circle, 20.0, 1.0)
    tracker = Tracker(SETTINGS, track, start_on(track, 0.0), 0.0)
    assert tracker.blend_duration < 0.1   # from rest onto a moving target: the rate only
    window = tracker.window(2.0, 4.0)
    t = np.linspace(2.0, 4.0, 173)
    q = np.array([window.state_at(float(x)).position for x in t])
    achieved = forward_kinematics(GEOMETRY, q).pointing
    assert np.max(pointing_error(achieved, circle.directions(t))) < 1e-8
    # Velocities are the positions' derivative (central differences, independent).
    h = 1e-4
    for x in (2.5, 3.33):
        numeric = (window.state_at(x + h).position - window.state_at(x - h).position) / (2 * h)
        assert np.allclose(window.state_at(x).velocity, numeric, atol=1e-7)


def test_acquisition_from_rest_is_continuous_and_within_the_limits():
    circle = GreatCircle.through(0.4, 0.3, 0.7, math.radians(3.0))
    track = circle_track(circle, 20.0, 1.0)
    # Start 0.05 rad away from the target, at rest.
    offset = base_angles_from_pointing(GEOMETRY, [0.45, 0.3, PLUNGE]).base_angles
    start = MotionState(offset)
    tracker = Tracker(SETTINGS, track, start, 0.0)
    first = tracker.state_at(0.0)
    assert np.allclose(first.position, start.position, atol=1e-12)
    # The rate steps to the target's own (the bridge's stream takes that step under the
    # acceleration limit): the blend itself starts at rest.
    target_rate = tracker.state_at(tracker.blend_duration + 1.0)
    assert np.linalg.norm(first.velocity) < 2.0 * np.linalg.norm(target_rate.velocity) + 1e-9
    window = tracker.window(0.0, tracker.blend_duration + 1.0)
    assert np.all(np.abs(window.velocities) <= SETTINGS.max_velocity)
    accelerations = np.abs(np.diff(window.velocities, axis=0)) / np.diff(window.times)[:, None]
    assert np.all(accelerations <= SETTINGS.max_acceleration)
    after = tracker.blend_duration + 0.1
    q = tracker.state_at(after).position
    assert float(pointing_error(forward_kinematics(GEOMETRY, q).pointing, circle.directions([after])[0])) < 1e-9


def test_a_replacement_keeps_position_and_velocity_continuous():
    circle = GreatCircle.through(0.4, 0.3, 0.7, math.radians(3.0))
    first = Tracker(SETTINGS, circle_track(circle, 0.3, 0.05), start_on(circle_track(circle, 0.3, 0.05), 0.0), 0.0)
    # The next short trajectory, overlapping, of the same target.
    later = circle_track(circle, 0.3, 0.05, start=0.1)
    state = first.state_at(0.12)
    second = Tracker(SETTINGS, later, state, 0.12)
    again = second.state_at(0.12)
    assert np.allclose(again.position, state.position, atol=1e-12)
    assert np.allclose(again.velocity, state.velocity, atol=1e-9)
    # Same target: nothing to blend.
    assert second.blend_duration < 0.06


def test_a_target_beyond_max_tilt_is_followed_at_the_largest_admissible_tilt():
    # Sweeps from tilt 1.0 out to 1.4 (max_tilt 1.2) and back.
    times = np.linspace(0.0, 8.0, 9)
    tilt = 1.0 + 0.4 * np.sin(np.pi * times / 8.0)
    # At azimuth pi/3 max_tilt is what binds (elsewhere a motor limit comes first).
    poses = np.stack([tilt, np.full_like(tilt, math.pi / 3), np.full_like(tilt, PLUNGE)], axis=-1)
    track = make_target_track(0.0, times, poses, 0.0)
    tracker = Tracker(SETTINGS, track, start_on(track, 0.0), 0.0)
    status = tracker.status_at(4.0)
    assert not status.reachable
    assert status.tracked[0] <= SETTINGS.max_tilt
    assert status.tracked[0] > SETTINGS.max_tilt - 0.01
    assert status.projection_error == pytest.approx(status.target[0] - status.tracked[0], abs=1e-9)
    window = tracker.window(0.0, 8.0)
    tracked_tilt = forward_kinematics(GEOMETRY, window.positions).tilt
    assert np.max(tracked_tilt) <= SETTINGS.max_tilt
    # Continuous: no step between points beyond what the target's own motion covers.
    assert np.max(np.abs(np.diff(tracked_tilt))) < 0.4 * np.pi / 8.0 * window.times[1] * 1.01 + 1e-9


def test_a_target_faster_than_the_motors_is_clipped_and_reported():
    # 3 rad/s toward and over the zenith (heading pi: decreasing tilt), inside the workspace
    # for the first 0.25 s: beyond what 2 rad/s motors can follow.
    circle = GreatCircle.through(0.5, 0.3, math.pi, 3.0)
    track = circle_track(circle, 0.25, 0.05)
    tracker = Tracker(SETTINGS, track, start_on(track, 0.0), 0.0)
    window = tracker.window(0.0, 0.25)
    assert np.all(np.abs(window.velocities) <= SETTINGS.max_velocity)
    status = tracker.status_at(0.1)
    assert status.reachable
    assert not status.within_limits
    assert "above max_velocity" in status.limit_note and "np." not in status.limit_note


def test_two_stuck_motors_cannot_track():
    circle = GreatCircle.through(0.4, 0.3, 0.7, 0.05)
    track = circle_track(circle, 2.0, 0.5)
    with pytest.raises(CommandRejected, match="cannot track"):
        Tracker(SETTINGS, track, start_on(track, 0.0), 0.0, {1: 2.0, 2: 2.0})


# --------------------------------------------------------------------------------------
# Tracker: degraded mode
# --------------------------------------------------------------------------------------

def _degraded_setup(duration=20.0):
    stuck_angle = 2.0
    circle = sky_pass(duration, horizon_tilt=0.9, closest_tilt=0.05)
    track = circle_track(circle, duration, 1.0, extrapolation=0.0)
    return circle, track, stuck_angle


def _brute_force_nearest(target, stuck_motor, stuck_angle):
    """Reachable direction nearest to ``target`` on a fine grid (independent of the tracker)."""
    tilt = np.linspace(0.0, SETTINGS.max_tilt - 2e-3, 400)
    azimuth = np.linspace(-np.pi, np.pi, 1440, endpoint=False)
    tt, aa = np.meshgrid(tilt, azimuth, indexing="ij")
    solution = pointing_with_stuck_motor(GEOMETRY, SETTINGS.limits, stuck_motor, stuck_angle, tt, aa,
                                         SETTINGS.min_reach_margin + 2e-3)
    directions = direction_from_tilt_azimuth(tt, aa)[solution.reachable]
    errors = pointing_error(directions, target)
    return float(errors.min())


def test_degraded_mode_pins_the_stuck_motor_and_moves_without_jumps():
    circle, track, stuck_angle = _degraded_setup()
    q0 = base_angles_from_pointing(GEOMETRY, [0.3, 0.0, PLUNGE]).base_angles
    q0[1] = stuck_angle
    tracker = Tracker(SETTINGS, track, MotionState(q0), 0.0, {2: stuck_angle})
    window = tracker.window(0.0, 20.0)
    assert np.all(window.positions[:, 1] == stuck_angle)
    assert np.all(window.velocities[:, 1] == 0.0)
    after = window.times >= tracker.blend_duration + 0.1
    directions = forward_kinematics(GEOMETRY, window.positions[after]).pointing
    steps = pointing_error(directions[1:], directions[:-1])
    # The target moves rate * period per step; a jump between two parts of the reachable
    # set would be far more.
    assert np.max(steps) < 3.0 * circle.rate * SETTINGS.point_period + 1e-6
    projected = [tracker.status_at(float(t)) for t in np.linspace(2.0, 18.0, 9)]
    assert any(not s.reachable for s in projected)


def test_degraded_projection_is_as_near_as_a_brute_force_search():
    circle, track, stuck_angle = _degraded_setup()
    q0 = base_angles_from_pointing(GEOMETRY, [0.3, 0.0, PLUNGE]).base_angles
    q0[1] = stuck_angle
    tracker = Tracker(SETTINGS, track, MotionState(q0), 0.0, {2: stuck_angle})
    tracker.window(0.0, 20.0)   # follow it in order, as the controller does
    checked = 0
    for t in np.linspace(3.0, 17.0, 8):
        status = tracker.status_at(float(t))
        if status.reachable:
            continue
        best = _brute_force_nearest(status.target_direction, 2, stuck_angle)
        # The grid's own resolution (~0.2 deg) bounds how much better it could be found.
        assert status.projection_error <= best + 2e-3
        checked += 1
    assert checked >= 2


def test_the_degraded_admissibility_check_is_the_workspace_module_s():
    _, track, stuck_angle = _degraded_setup()
    q0 = base_angles_from_pointing(GEOMETRY, [0.3, 0.0, PLUNGE]).base_angles
    q0[1] = stuck_angle
    tracker = Tracker(SETTINGS, track, MotionState(q0), 0.0, {2: stuck_angle})
    rng = np.random.default_rng(3)
    directions = rng.normal(size=(20000, 3))
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    directions[:, 2] = np.abs(directions[:, 2])
    tilt, azimuth = tilt_azimuth_from_direction(directions)
    clearance = 1e-3
    solution = pointing_with_stuck_motor(GEOMETRY, SETTINGS.limits, 2, stuck_angle, tilt, azimuth,
                                         SETTINGS.min_reach_margin + clearance)
    expected = np.asarray(solution.reachable) & (tilt <= SETTINGS.max_tilt - clearance)
    assert 1000 < expected.sum() < 19000
    assert np.array_equal(tracker.admissible_with_stuck_motor(directions), expected)


def test_a_replacement_in_degraded_mode_searches_from_the_seed():
    circle, track, stuck_angle = _degraded_setup()
    q0 = base_angles_from_pointing(GEOMETRY, [0.3, 0.0, PLUNGE]).base_angles
    q0[1] = stuck_angle
    first = Tracker(SETTINGS, track, MotionState(q0), 0.0, {2: stuck_angle})
    first.window(0.0, 6.0)
    status = first.status_at(6.0)
    assert not status.reachable
    second = Tracker(SETTINGS, track, first.state_at(6.0), 6.0, {2: stuck_angle},
                     seed_direction=status.tracked_direction)
    again = second.status_at(6.0)
    assert float(pointing_error(again.tracked_direction, status.tracked_direction)) < 1e-6
    assert second.blend_duration < 0.06


def test_degraded_points_before_the_ones_known_are_projected_too():
    # A measurement stamped before the tracker started asks for grid points before every
    # projected one (it raised KeyError in the demo).
    _, track, stuck_angle = _degraded_setup()
    q0 = base_angles_from_pointing(GEOMETRY, [0.3, 0.0, PLUNGE]).base_angles
    q0[1] = stuck_angle
    tracker = Tracker(SETTINGS, track, MotionState(q0), 1.0, {2: stuck_angle})
    tracker.window(1.0, 1.5)
    early = tracker.status_at(0.95)
    later = tracker.status_at(1.2)
    assert np.all(np.isfinite(early.tracked_direction)) and np.all(np.isfinite(later.tracked_direction))
    assert np.all(np.isfinite(tracker.state_at(0.97).position))
