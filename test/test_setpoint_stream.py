"""Setpoint streaming of the CAN bridge: sampling, limits, continuity (pure, no ROS)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canfield_ros.core.setpoint_stream import (JOINT_NAMES, MotionLimits, SetpointStream,
                                          braking_velocity, make_trajectory,
                                          order_by_joint_names, validate_positions)

PERIOD = 0.01
LIMITS = MotionLimits.uniform(0.35, 3.05, 2.0, 10.0)


def make_stream(start=(2.0, 2.0, 2.0), limits=LIMITS, period=PERIOD) -> SetpointStream:
    stream = SetpointStream(limits, period)
    stream.reset(start)
    return stream


def run(stream: SetpointStream, t0: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Step ``steps`` times from t0; positions and velocities, shape (steps + 1, 3)."""
    positions = [stream.position]
    velocities = [stream.velocity]
    for k in range(1, steps + 1):
        p, v = stream.step(t0 + k * stream.period)
        positions.append(p)
        velocities.append(v)
    return np.array(positions), np.array(velocities)


def assert_within_limits(positions, velocities, limits=LIMITS, period=PERIOD):
    tol = 1e-9
    assert np.all(np.abs(velocities) <= limits.max_velocity + tol)
    assert np.all(np.abs(np.diff(velocities, axis=0))
                  <= limits.max_acceleration * period * (1 + 1e-9) + tol)
    # The position moves by exactly velocity * period each step (no hidden jumps).
    np.testing.assert_allclose(np.diff(positions, axis=0), velocities[1:] * period,
                               atol=1e-12)


# ------------------------------------------------------------------ validation
def test_validate_positions_accepts_inside_and_names_the_bad_motor():
    assert validate_positions([0.35, 2.0, 3.05], LIMITS).tolist() == [0.35, 2.0, 3.05]
    with pytest.raises(ValueError, match='theta2 = 3.2'):
        validate_positions([1.0, 3.2, 1.0], LIMITS)
    with pytest.raises(ValueError, match='not finite'):
        validate_positions([1.0, math.nan, 1.0], LIMITS)
    with pytest.raises(ValueError, match='not finite'):
        validate_positions([1.0, math.inf, 1.0], LIMITS)
    with pytest.raises(ValueError, match='3 values'):
        validate_positions([1.0, 1.0], LIMITS)


def test_order_by_joint_names():
    order = order_by_joint_names(['theta3', 'theta1', 'theta2'])
    assert np.array([30.0, 10.0, 20.0])[order].tolist() == [10.0, 20.0, 30.0]
    for bad in (['theta1', 'theta2'], ['theta1', 'theta2', 'theta2'], ['a', 'b', 'c'],
                ['theta1', 'theta2', 'theta3', 'theta4']):
        with pytest.raises(ValueError, match='joint_names'):
            order_by_joint_names(bad)


def test_motion_limits_reject_bad_values():
    with pytest.raises(ValueError, match='below'):
        MotionLimits.uniform(2.0, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match='max_velocity'):
        MotionLimits.uniform(0.0, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match='max_acceleration'):
        MotionLimits.uniform(0.0, 1.0, 1.0, -1.0)
    with pytest.raises(ValueError, match='not finite'):
        MotionLimits.uniform(0.0, math.inf, 1.0, 1.0)


@pytest.mark.parametrize('times, positions, match', [
    ([], np.zeros((0, 3)), 'at least one point'),
    ([0.5, 0.5], [[1.0] * 3, [1.1] * 3], 'increase strictly'),
    ([0.5, 0.4], [[1.0] * 3, [1.1] * 3], 'increase strictly'),
    ([-0.1], [[1.0] * 3], 'negative'),
    ([math.nan], [[1.0] * 3], 'not finite'),
    ([0.5], [[1.0, 1.0]], 'shape'),
    ([0.5], [[1.0, math.inf, 1.0]], 'not finite'),
    ([0.5, 1.0], [[1.0] * 3, [1.0, 1.0, 0.1]], 'point 1 position outside the motor limits'),
])
def test_make_trajectory_rejects(times, positions, match):
    with pytest.raises(ValueError, match=match):
        make_trajectory(0.0, times, positions, None, LIMITS)


def test_make_trajectory_rejects_bad_velocities():
    with pytest.raises(ValueError, match='velocities'):
        make_trajectory(0.0, [0.5], [[1.0] * 3], [[1.0, 1.0]], LIMITS)
    with pytest.raises(ValueError, match='not finite'):
        make_trajectory(0.0, [0.5], [[1.0] * 3], [[1.0, math.nan, 1.0]], LIMITS)


# ------------------------------------------------------------------ interpolation
def test_linear_interpolation_between_points():
    trajectory = make_trajectory(10.0, [0.0, 1.0, 3.0],
                                 [[1.0, 2.0, 3.0], [2.0, 2.0, 1.0], [2.0, 1.0, 1.0]],
                                 None, LIMITS)
    np.testing.assert_allclose(trajectory.sample(10.5), [1.5, 2.0, 2.0])
    np.testing.assert_allclose(trajectory.sample(12.0), [2.0, 1.5, 1.0])
    np.testing.assert_allclose(trajectory.sample(9.0), [1.0, 2.0, 3.0])    # before: first
    np.testing.assert_allclose(trajectory.sample(99.0), [2.0, 1.0, 1.0])   # after: last


def test_hermite_interpolation_matches_endpoint_values_and_slopes():
    p = [[1.0, 1.0, 1.0], [2.0, 1.5, 0.5]]
    v = [[0.0, 1.0, -1.0], [0.5, 0.0, 0.0]]
    trajectory = make_trajectory(0.0, [0.0, 2.0], np.clip(p, 0.4, 3.0), v,
                                 MotionLimits.uniform(0.3, 3.05, 2.0, 10.0))
    h = 1e-6
    np.testing.assert_allclose(trajectory.sample(0.0), np.clip(p[0], 0.4, 3.0))
    np.testing.assert_allclose(trajectory.sample(2.0), np.clip(p[1], 0.4, 3.0))
    np.testing.assert_allclose((trajectory.sample(h) - trajectory.sample(0.0)) / h, v[0],
                               atol=1e-4)
    np.testing.assert_allclose((trajectory.sample(2.0) - trajectory.sample(2.0 - h)) / h, v[1],
                               atol=1e-4)


def test_hermite_reproduces_a_cubic_exactly():
    # x(t) = 1 + 0.1 t + 0.2 t^2 - 0.05 t^3 on [0, 2]; Hermite with exact slopes is exact.
    def x(t):
        return 1 + 0.1 * t + 0.2 * t ** 2 - 0.05 * t ** 3

    def dx(t):
        return 0.1 + 0.4 * t - 0.15 * t ** 2

    trajectory = make_trajectory(0.0, [0.0, 2.0], [[x(0.0)] * 3, [x(2.0)] * 3],
                                 [[dx(0.0)] * 3, [dx(2.0)] * 3], LIMITS)
    for t in np.linspace(0.0, 2.0, 17):
        np.testing.assert_allclose(trajectory.sample(t), [x(t)] * 3, atol=1e-12)


def test_feasible_linear_trajectory_is_streamed_exactly():
    stream = make_stream((1.0, 1.0, 1.0))
    # 0.5 rad/s after a gentle start: within every limit, so tracked sample for sample.
    stream.set_trajectory(make_trajectory(0.0, [0.0, 1.0, 3.0], [[1.0] * 3, [1.0] * 3,
                                                                 [2.0] * 3], None, LIMITS), 0.0)
    positions, _ = run(stream, 0.0, 300)
    trajectory = stream.trajectory
    # After the initial acceleration transient (0 -> 0.5 rad/s) it follows exactly.
    for k in (150, 200, 250):
        np.testing.assert_allclose(positions[k], [1.0 + 0.5 * (k * PERIOD - 1.0)] * 3,
                                   atol=1e-9)
    np.testing.assert_allclose(positions[-1], [2.0] * 3, atol=1e-9)
    assert trajectory is None or np.allclose(trajectory.positions[-1], 2.0)


# ------------------------------------------------------------------ first setpoint, no jumps
def test_first_setpoint_is_the_measured_position():
    stream = SetpointStream(LIMITS, PERIOD)
    assert not stream.initialized
    with pytest.raises(ValueError, match='not initialized'):
        stream.set_target([1.0, 1.0, 1.0])
    measured = [0.7, 2.9, 1.234567]
    stream.reset(measured)
    p, v = stream.step(PERIOD)
    np.testing.assert_array_equal(p, measured)
    np.testing.assert_array_equal(v, 0.0)
    # A target far away: the first step moves by at most a·dt² (from rest).
    stream.set_target([3.0, 0.4, 1.0])
    p, v = stream.step(2 * PERIOD)
    assert np.all(np.abs(p - measured) <= LIMITS.max_acceleration * PERIOD ** 2 + 1e-12)


def test_reset_motor_slaves_one_motor_and_keeps_the_goal():
    stream = make_stream((2.0, 2.0, 2.0))
    stream.set_target([2.5, 2.5, 2.5])
    run(stream, 0.0, 10)
    stream.reset_motor(1, 1.0)
    assert stream.position[1] == 1.0 and stream.velocity[1] == 0.0
    positions, velocities = run(stream, 0.1, 400)
    np.testing.assert_allclose(positions[-1], [2.5, 2.5, 2.5], atol=1e-9)
    assert np.all(np.abs(np.diff(velocities[:, 1])) <= 10.0 * PERIOD + 1e-9)


def test_replacement_trajectory_continues_from_the_current_setpoint():
    stream = make_stream((1.0, 1.0, 1.0))
    stream.set_trajectory(make_trajectory(0.0, [2.0], [[3.0, 3.0, 3.0]], None, LIMITS), 0.0)
    positions, velocities = run(stream, 0.0, 50)
    before_p, before_v = positions[-1], velocities[-1]
    assert np.all(before_v > 0.5)  # moving up
    # Replace by a trajectory back down, first point later than now.
    stream.set_trajectory(make_trajectory(0.5, [1.0], [[1.0, 1.0, 1.0]], None, LIMITS), 0.5)
    after_p, after_v = run(stream, 0.5, 200)
    # First new setpoint is one bounded step from the old one: no jump.
    assert np.all(np.abs(after_p[1] - before_p) <= (np.abs(before_v) + 10.0 * PERIOD) * PERIOD
                  + 1e-12)
    all_p = np.vstack((positions, after_p[1:]))
    all_v = np.vstack((velocities, after_v[1:]))
    assert_within_limits(all_p, all_v)
    np.testing.assert_allclose(after_p[-1], [1.0, 1.0, 1.0], atol=1e-9)


def test_trajectory_in_the_future_holds_the_current_setpoint_until_it_starts():
    stream = make_stream((1.0, 1.0, 1.0))
    stream.set_trajectory(make_trajectory(1.0, [1.0], [[2.0, 2.0, 2.0]], None, LIMITS), 0.0)
    positions, _ = run(stream, 0.0, 100)        # until t = 1.0: not started yet
    np.testing.assert_allclose(positions, 1.0)
    positions, _ = run(stream, 1.0, 150)
    assert np.all(positions[-1] > 1.5)


def test_halt_brakes_under_the_acceleration_limit_and_refuses_goals():
    stream = make_stream((1.0, 1.0, 1.0))
    stream.set_target([3.0, 3.0, 3.0])
    p1, v1 = run(stream, 0.0, 40)
    stream.halt()
    assert stream.halted
    with pytest.raises(ValueError, match='halted'):
        stream.set_target([2.0, 2.0, 2.0])
    with pytest.raises(ValueError, match='halted'):
        stream.set_trajectory(make_trajectory(0.0, [1.0], [[2.0] * 3], None, LIMITS), 0.4)
    p2, v2 = run(stream, 0.4, 60)
    assert_within_limits(np.vstack((p1, p2[1:])), np.vstack((v1, v2[1:])))
    np.testing.assert_array_equal(v2[-1], 0.0)
    np.testing.assert_array_equal(p2[-1], p2[-2])  # holds
    stream.reset(p2[-1])
    assert not stream.halted
    stream.set_target([2.0, 2.0, 2.0])


def braking_distance(v: float, a: float, dt: float) -> float:
    """Distance a discrete stream covers braking from v by a·dt per step."""
    distance = 0.0
    while v > 0:
        distance += v * dt
        v -= a * dt
    return distance


@pytest.mark.parametrize('distance', [1e-6, 1e-4, 1.55e-5, 0.003, 0.05, 0.2, 1.0])
def test_braking_velocity_is_the_largest_speed_that_stops_in_time(distance):
    a, dt = 10.0, 0.01
    v = float(braking_velocity(distance, a, dt))
    assert braking_distance(v, a, dt) <= distance * (1 + 1e-9)
    assert braking_distance(v * 1.001 + 1e-9, a, dt) > distance
    assert float(braking_velocity(-1.0, a, dt)) == 0.0


def test_measured_outside_the_limits_is_held_and_brought_back_by_a_command():
    stream = make_stream((3.2, 2.0, 0.2))   # measured outside: allowed, held
    p, _ = stream.step(PERIOD)
    np.testing.assert_array_equal(p, [3.2, 2.0, 0.2])
    stream.set_target([3.0, 2.0, 0.5])
    positions, velocities = run(stream, PERIOD, 300)
    np.testing.assert_allclose(positions[-1], [3.0, 2.0, 0.5], atol=1e-9)
    assert_within_limits(positions, velocities)


# ------------------------------------------------------------------ properties
finite_angle = st.floats(0.35, 3.05, allow_nan=False)
angles = st.lists(finite_angle, min_size=3, max_size=3)
limits_strategy = st.builds(
    lambda v, a: MotionLimits.uniform(0.35, 3.05, v, a),
    st.lists(st.floats(0.1, 5.0), min_size=3, max_size=3),
    st.lists(st.floats(0.5, 50.0), min_size=3, max_size=3))


@st.composite
def command_sequences(draw):
    """A start position and a sequence of (step index, command) pairs."""
    start = draw(angles)
    commands = []
    for _ in range(draw(st.integers(1, 6))):
        at = draw(st.integers(0, 150))
        if draw(st.booleans()):
            commands.append((at, 'target', draw(angles), None))
        else:
            count = draw(st.integers(1, 4))
            times = np.cumsum(draw(st.lists(st.floats(0.01, 0.8), min_size=count,
                                            max_size=count)))
            points = [draw(angles) for _ in range(count)]
            velocities = None
            if draw(st.booleans()):
                velocities = [draw(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
                              for _ in range(count)]
            commands.append((at, 'trajectory', (times.tolist(), points), velocities))
    return start, sorted(commands, key=lambda c: c[0])


@settings(max_examples=150)
@given(limits=limits_strategy, sequence=command_sequences(),
       period=st.sampled_from([0.001, 0.002, 0.01]))
def test_limits_are_never_exceeded(limits, sequence, period):
    start, commands = sequence
    stream = make_stream(start, limits=limits, period=period)
    positions, velocities = [stream.position], [stream.velocity]
    pending = list(commands)
    for k in range(1, 400):
        t = k * period
        while pending and pending[0][0] <= k:
            _, kind, value, velocity = pending.pop(0)
            if kind == 'target':
                stream.set_target(value)
            elif velocity is not None and np.any(np.abs(velocity) > limits.max_velocity):
                # A Hermite velocity above the limit is refused (it would swing the
                # sampled goal off its points); the stream keeps its goal.
                goal = stream.goal_position
                with pytest.raises(ValueError, match='exceeds max_velocity'):
                    make_trajectory(t, value[0], value[1], velocity, limits)
                np.testing.assert_array_equal(stream.goal_position, goal)
            else:
                stream.set_trajectory(make_trajectory(t, value[0], value[1], velocity, limits), t)
        p, v = stream.step(t)
        positions.append(p)
        velocities.append(v)
    positions, velocities = np.array(positions), np.array(velocities)
    assert_within_limits(positions, velocities, limits, period)
    # Never beyond the motor limits (the start lies inside them).
    assert np.all(positions >= limits.lower - 1e-9)
    assert np.all(positions <= limits.upper + 1e-9)


@settings(max_examples=80)
@given(limits=limits_strategy, start=angles, target=angles)
def test_a_held_target_is_reached_exactly_and_without_overshoot(limits, start, target):
    stream = make_stream(start, limits=limits)
    stream.set_target(target)
    # Long enough for the slowest motor: cruise, plus accelerating and braking.
    duration = np.max(np.abs(np.subtract(target, start)) / limits.max_velocity
                      + limits.max_velocity / limits.max_acceleration)
    positions, velocities = run(stream, 0.0, int(duration / PERIOD) + 20)
    np.testing.assert_allclose(positions[-1], target, atol=1e-9)
    np.testing.assert_array_equal(velocities[-1], 0.0)
    low = np.minimum(start, target) - 1e-9
    high = np.maximum(start, target) + 1e-9
    assert np.all((positions >= low) & (positions <= high)), 'overshoot'


@settings(max_examples=60)
@given(start=angles, first=angles, second=angles, switch=st.integers(1, 100))
def test_replacing_a_goal_never_jumps(start, first, second, switch):
    stream = make_stream(start)
    stream.set_trajectory(make_trajectory(0.0, [1.0], [first], None, LIMITS), 0.0)
    p1, v1 = run(stream, 0.0, switch)
    t = switch * PERIOD
    stream.set_trajectory(make_trajectory(t, [0.5], [second], None, LIMITS), t)
    p2, v2 = run(stream, t, 100)
    assert_within_limits(np.vstack((p1, p2[1:])), np.vstack((v1, v2[1:])))


def test_joint_names_constant():
    assert JOINT_NAMES == ('theta1', 'theta2', 'theta3')
