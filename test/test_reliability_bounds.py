"""Issue 11, item 4: the work one message may cost is bounded (pure, no ROS).

The bridge validates every trajectory with ``setpoint_stream.make_trajectory`` under the
lock its SYNC thread takes, so that validation must refuse an oversized or unsafe
payload at the cost of a size check, and its reasons must name the problem without
echoing the payload (item 7). The controller's planner must refuse a plan with more
points than the bridge accepts, and never "accept" a plan that does nothing.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from canfield_ros.core.setpoint_stream import (MAX_TRAJECTORY_DURATION, MAX_TRAJECTORY_POINTS,
                                          MotionLimits, SetpointStream, make_trajectory)

LIMITS = MotionLimits.uniform(0.35, 3.05, 2.0, 10.0)


def ramp(count: int, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points from 1.0 to 1.5 rad (all motors) over ``duration`` s."""
    times = np.linspace(0.0, duration, count)
    positions = np.repeat(np.linspace(1.0, 1.5, count)[:, None], 3, axis=1)
    return times, positions


# ------------------------------------------------------------------ size and duration
@pytest.mark.parametrize('count', [MAX_TRAJECTORY_POINTS + 1, 100_000])
def test_too_many_points_are_refused_with_the_count(count):
    times, positions = ramp(count, 50.0)
    with pytest.raises(ValueError, match=f'{count} points') as error:
        make_trajectory(0.0, times.tolist(), positions.tolist(), None, LIMITS)
    assert 'MAX_TRAJECTORY_POINTS' in str(error.value)
    assert len(str(error.value)) < 200  # names the problem, not the payload


def test_the_largest_trajectory_is_accepted_and_validated_in_bounded_time():
    times, positions = ramp(MAX_TRAJECTORY_POINTS, 90.0)
    velocities = np.full_like(positions, 0.5 / 90.0)
    started = time.perf_counter()
    trajectory = make_trajectory(0.0, times, positions, velocities, LIMITS)
    elapsed = time.perf_counter() - started
    assert trajectory.times.size == MAX_TRAJECTORY_POINTS
    # Vectorised: a per-point Python loop over 5000 points takes tens of milliseconds
    # (the SYNC period is 10 ms). Generous bound for a loaded 2-core machine.
    assert elapsed < 0.05, f'{elapsed * 1e3:.1f} ms'


def test_an_oversized_payload_is_refused_before_it_is_converted():
    class Exploding(list):
        def __array__(self, *args, **kwargs):  # pragma: no cover - must not be reached
            raise AssertionError('converted an oversized payload')

    times = Exploding(range(MAX_TRAJECTORY_POINTS + 1))
    with pytest.raises(ValueError, match='MAX_TRAJECTORY_POINTS'):
        make_trajectory(0.0, times, times, None, LIMITS)


def test_too_long_a_trajectory_is_refused():
    times, positions = ramp(10, MAX_TRAJECTORY_DURATION * 1.5)
    with pytest.raises(ValueError, match='MAX_TRAJECTORY_DURATION'):
        make_trajectory(0.0, times, positions, None, LIMITS)
    times, positions = ramp(10, MAX_TRAJECTORY_DURATION)
    assert make_trajectory(0.0, times, positions, None, LIMITS).times[-1] \
        == MAX_TRAJECTORY_DURATION


# ------------------------------------------------------------------ Hermite velocities
@pytest.mark.parametrize('speed', [50.0, 1e300, 2.0 * (1.0 + 1e-3)])
def test_hermite_velocity_above_the_limit_is_refused(speed):
    times, positions = ramp(3, 1.0)
    velocities = np.zeros_like(positions)
    velocities[1, 2] = -speed
    with pytest.raises(ValueError, match='point 1 velocity of theta3') as error:
        make_trajectory(0.0, times, positions, velocities, LIMITS)
    assert 'max_velocity = 2 rad/s' in str(error.value)


def test_hermite_velocity_at_the_limit_is_accepted():
    times, positions = ramp(3, 1.0)
    velocities = np.full_like(positions, 2.0 * (1.0 + 1e-9))
    assert make_trajectory(0.0, times, positions, velocities, LIMITS).velocities is not None


def test_a_refused_velocity_leaves_the_stream_on_its_path():
    """1e300 rad/s at one Hermite point used to swing the sampled goal far off its points."""
    stream = SetpointStream(LIMITS, 0.01)
    stream.reset([1.0, 1.0, 1.0])
    times, positions = ramp(3, 1.0)
    velocities = np.zeros_like(positions)
    velocities[1, 0] = 1e300
    with pytest.raises(ValueError):
        stream.set_trajectory(make_trajectory(0.0, times, positions, velocities, LIMITS), 0.0)
    assert stream.trajectory is None
    np.testing.assert_array_equal(stream.goal_position, [1.0, 1.0, 1.0])


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_named_by_point_without_the_payload(bad):
    times, positions = ramp(MAX_TRAJECTORY_POINTS, 100.0)
    velocities = np.zeros_like(positions)
    velocities[4321, 1] = bad
    with pytest.raises(ValueError, match='point 4321 velocity') as error:
        make_trajectory(0.0, times, positions, velocities, LIMITS)
    assert len(str(error.value)) < 200
    positions[1234, 0] = bad
    with pytest.raises(ValueError, match='point 1234 position') as error:
        make_trajectory(0.0, times, positions, None, LIMITS)
    assert len(str(error.value)) < 200
    times = times.copy()
    times[77] = bad
    with pytest.raises(ValueError, match='point 77') as error:
        make_trajectory(0.0, times, positions, None, LIMITS)
    assert len(str(error.value)) < 200


def test_points_outside_the_limits_are_named_and_counted():
    times, positions = ramp(1000, 10.0)
    positions[500:, 1] = 3.5
    with pytest.raises(ValueError, match=r'point 500 position outside the motor limits: '
                                         r'theta2 = 3.5 rad not in \[0.35, 3.05\] '
                                         r'\(500 points outside\)'):
        make_trajectory(0.0, times, positions, None, LIMITS)


# ------------------------------------------------------------------ the planner
from canfield_ros.core.kinematics import Geometry, Limits, base_angles_from_pointing  # noqa: E402
from canfield_ros.core.motion_planner import (MAX_JOINT_VELOCITY, MAX_PLAN_POINTS,  # noqa: E402
                                         CommandRejected, MotionPlanner, MotionState,
                                         PlannerSettings)

GEOMETRY = Geometry(0.08, 0.12)
PLAN_LIMITS = Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)
HOME = base_angles_from_pointing(GEOMETRY, [0.0, 0.0, 0.09], limits=PLAN_LIMITS).base_angles


def planner_settings(**overrides) -> PlannerSettings:
    values = dict(geometry=GEOMETRY, limits=PLAN_LIMITS, max_velocity=[2.0] * 3,
                  max_acceleration=[10.0] * 3, max_slew_rate=1.0)
    values.update(overrides)
    return PlannerSettings(**values)


def test_the_bridge_accepts_every_plan_the_planner_may_make():
    assert MAX_PLAN_POINTS == MAX_TRAJECTORY_POINTS


@pytest.mark.parametrize('overrides', [
    # 2.7 rad at 0.01 rad/s in 1 ms points: a 270,000-point plan.
    dict(max_velocity=[0.01] * 3, point_period=0.001),
    dict(max_acceleration=[1e-4] * 3),
    dict(max_slew_rate=1e-3, point_period=0.001),
])
def test_settings_that_make_a_huge_plan_are_refused_with_the_reason(overrides):
    with pytest.raises(ValueError, match='MAX_PLAN_POINTS') as error:
        planner_settings(**overrides)
    assert 'trajectory points' in str(error.value)


@pytest.mark.parametrize('name, value', [('max_velocity', [1e308] * 3),
                                         ('max_velocity', [MAX_JOINT_VELOCITY * 1.01] * 3),
                                         ('max_acceleration', [1e308] * 3),
                                         ('max_velocity', [math.inf] * 3)])
def test_overflowing_limits_are_refused(name, value):
    with pytest.raises(ValueError, match=name):
        planner_settings(**{name: value})


def test_the_fastest_settings_still_plan_a_motion_that_moves():
    """At the top of the ranges the time law must not overflow into a plan that stays put."""
    planner = MotionPlanner(planner_settings(max_velocity=[MAX_JOINT_VELOCITY] * 3,
                                             max_acceleration=[1e4] * 3, max_slew_rate=100.0))
    target = HOME + np.array([0.3, -0.2, 0.25])
    plan = planner.plan_base_angles(MotionState(HOME.copy()), target, 0.0)
    np.testing.assert_allclose(plan.trajectory.positions[-1], target, atol=1e-12)
    assert plan.trajectory.times.size >= 2 and plan.trajectory.duration > 0.0
    assert np.max(np.abs(plan.trajectory.velocities)) <= MAX_JOINT_VELOCITY * (1 + 1e-6)


def test_a_plan_with_more_points_than_the_bridge_takes_is_refused(monkeypatch):
    """The settings check estimates; the planner itself refuses any plan beyond the bound."""
    import canfield_ros.core.motion_planner as motion_planner

    planner = MotionPlanner(planner_settings())
    target = HOME + np.array([0.5, -0.3, 0.4])
    assert planner.plan_base_angles(MotionState(HOME.copy()), target, 0.0).trajectory.times.size > 10
    monkeypatch.setattr(motion_planner, 'MAX_PLAN_POINTS', 10)
    with pytest.raises(CommandRejected, match='MAX_PLAN_POINTS = 10') as error:
        planner.plan_base_angles(MotionState(HOME.copy()), target, 0.0)
    assert 'trajectory points' in str(error.value)


def test_a_1_ms_point_period_keeps_every_point_of_a_pointing_move():
    """The merge of knots and uniform times used to drop every interior point at 1 ms
    (they were not more than a millisecond apart), leaving one cubic from start to end,
    off the validated great circle."""
    planner = MotionPlanner(planner_settings(point_period=0.001))
    start = base_angles_from_pointing(GEOMETRY, [1.0, 0.0, 0.11], limits=PLAN_LIMITS).base_angles
    plan = planner.plan_pointing(MotionState(start), [1.2, -3.0, 0.11], 0.0)
    times = plan.trajectory.times
    assert times.size >= plan.trajectory.duration / 0.001
    assert np.max(np.diff(times)) <= 0.001 * (1 + 1e-9)
