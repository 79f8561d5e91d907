"""Tests of canfield_ros.core.time_law (the trapezoid, the brake, the sample times) and
canfield_ros.core.planning_paths (the joint paths and the great circle), through their public API.

Each law is checked against what it must be independently of its code: the derivatives
against finite differences of the positions, the end points, the caps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canfield_ros.core.kinematics import (
    Geometry,
    Limits,
    base_angles_from_pointing,
    direction_from_tilt_azimuth,
    tilt_azimuth_from_direction,
)
from canfield_ros.core.planning_paths import (
    CURVED_PATH_HEADROOM,
    JointPath,
    great_circle_poses,
    slerp,
    uniform_derivative,
    unit_vector,
)
from canfield_ros.core.time_law import Brake, TrapezoidTimeLaw, trajectory_sample_times

DERANDOMIZED = settings(derandomize=True, max_examples=40, deadline=None)
GEOMETRY = Geometry(0.08, 0.12)
LIMITS = Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)


# ----------------------------------------------------------------------------------------
# TrapezoidTimeLaw
# ----------------------------------------------------------------------------------------


@DERANDOMIZED
@given(st.floats(0.01, 50.0), st.floats(0.01, 500.0), st.floats(0.0, 2.0))
def test_trapezoid_goes_from_rest_at_0_to_rest_at_1_within_its_caps(rate, acceleration, delay):
    law = TrapezoidTimeLaw.fastest(rate, acceleration, delay)
    assert law.rate <= rate and law.rate <= math.sqrt(acceleration) * (1 + 1e-12)
    t = np.linspace(0.0, delay + law.duration, 4001)
    s, s_rate, s_accel = law.evaluate(t)
    assert s[0] == 0.0 and s_rate[0] == 0.0
    # The last time is delay + duration up to the rounding of that sum.
    assert s[-1] == pytest.approx(1.0, abs=1e-12) and s_rate[-1] == pytest.approx(0.0, abs=1e-12)
    assert law.evaluate(np.array([delay + law.duration + 1.0]))[0][0] == 1.0
    assert np.all(np.diff(s) >= -1e-15)
    assert np.max(s_rate) <= law.rate * (1 + 1e-12)
    assert np.max(np.abs(s_accel)) <= law.acceleration
    # The rate is the derivative of s: the trapezoid rule is exact for the piecewise-linear
    # rate except in the steps that hold a knot (a slope change of up to 2 a there: error at
    # most 2 a step^2 / 8).
    step = t[1] - t[0]
    np.testing.assert_allclose(np.diff(s), 0.5 * (s_rate[1:] + s_rate[:-1]) * step,
                               rtol=0, atol=1e-12 + 0.25 * law.acceleration * step**2)
    np.testing.assert_allclose(np.diff(s_rate), 0.5 * (s_accel[1:] + s_accel[:-1]) * step,
                               rtol=0, atol=1e-12 + law.acceleration * step)
    # The knots: start, end of the ramp, start of the deceleration, end.
    knots = law.knots
    assert knots[0] == delay and knots[-1] == pytest.approx(delay + law.duration)
    assert knots == sorted(knots)
    assert law.duration == pytest.approx(2 * law.ramp + law.cruise)


def test_trapezoid_that_cannot_move_is_at_its_end():
    for rate, acceleration in [(0.0, 1.0), (1.0, 0.0), (1.0, math.inf), (-1.0, 1.0)]:
        law = TrapezoidTimeLaw.fastest(rate, acceleration, 0.5)
        assert law.rate == 0.0 and law.duration == 0.0
        s, s_rate, s_accel = law.evaluate(np.array([0.0, 1.0]))
        np.testing.assert_array_equal(s, [1.0, 1.0])
        np.testing.assert_array_equal(s_rate, 0.0)


def test_huge_rate_cap_gives_the_triangle():
    law = TrapezoidTimeLaw.fastest(1e300, 4.0)
    assert law.rate == 2.0 and law.cruise == 0.0 and law.duration == pytest.approx(1.0)


# ----------------------------------------------------------------------------------------
# Brake
# ----------------------------------------------------------------------------------------


def test_brake_stops_each_motor_at_its_travel():
    velocity = np.array([1.0, -0.5, 0.0])
    deceleration = np.array([2.0, 4.0, 3.0])
    brake = Brake(velocity, deceleration)
    np.testing.assert_allclose(brake.stop_times, [0.5, 0.125, 0.0])
    assert brake.stop_time_list == brake.stop_times.tolist()
    # v^2 / (2 a), signed.
    np.testing.assert_allclose(brake.travel, [0.25, -0.03125, 0.0])
    t = np.linspace(0.0, 1.0, 2001)
    offset, rate, accel = brake.evaluate(t)
    assert offset.shape == rate.shape == accel.shape == (t.size, 3)
    np.testing.assert_allclose(offset[-1], brake.travel)
    np.testing.assert_array_equal(rate[-1], 0.0)
    np.testing.assert_allclose(rate[0], velocity)
    step = t[1] - t[0]
    np.testing.assert_allclose(np.diff(offset, axis=0), 0.5 * (rate[1:] + rate[:-1]) * step, atol=1e-6)
    assert np.all(np.abs(accel) <= deceleration)


# ----------------------------------------------------------------------------------------
# trajectory_sample_times
# ----------------------------------------------------------------------------------------


def test_sample_times_are_uniform_plus_the_knots():
    times = trajectory_sample_times(0.1, [0.0315, 0.2], 0.02, 100, 10.0)
    assert times[0] == 0.0 and times[-1] == 0.1
    assert 0.0315 in times.tolist()  # the knot inside the motion
    assert np.all(np.diff(times) > 0.0)
    np.testing.assert_array_equal(trajectory_sample_times(0.0, [0.3], 0.02, 100, 10.0), [0.0])


def test_sample_times_refuse_a_motion_beyond_the_limits():
    with pytest.raises(ValueError, match="MAX_PLAN_DURATION"):
        trajectory_sample_times(11.0, [], 0.02, 10_000, 10.0)
    with pytest.raises(ValueError, match="MAX_PLAN_DURATION"):
        trajectory_sample_times(math.nan, [], 0.02, 10_000, 10.0)
    with pytest.raises(ValueError, match="MAX_PLAN_POINTS = 5"):
        trajectory_sample_times(1.0, [], 0.02, 5, 10.0)


# ----------------------------------------------------------------------------------------
# The great circle and the paths
# ----------------------------------------------------------------------------------------


def test_slerp_is_uniform_in_arc_length_on_the_unit_sphere():
    a = unit_vector([1.0, 0.2, 0.5])
    b = unit_vector([-0.3, 1.0, 0.8])
    assert np.linalg.norm(a) == pytest.approx(1.0)
    s = np.linspace(0.0, 1.0, 11)
    points = slerp(a, b, s)
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), 1.0)
    np.testing.assert_allclose(points[0], a, atol=1e-15)
    np.testing.assert_allclose(points[-1], b, atol=1e-15)
    steps = np.arccos(np.clip(np.sum(points[1:] * points[:-1], axis=1), -1.0, 1.0))
    np.testing.assert_allclose(steps, math.acos(a @ b) / 10, rtol=1e-9)
    np.testing.assert_array_equal(slerp(a, a, s), np.broadcast_to(a, (11, 3)))


def test_great_circle_poses_equal_slerp_and_the_tilt_azimuth_of_each_direction():
    a = direction_from_tilt_azimuth(0.3, 0.4)
    b = direction_from_tilt_azimuth(0.9, -2.0)
    angle = float(np.arccos(a @ b))
    s = np.linspace(0.0, 1.0, 17)
    poses = great_circle_poses(a, b, angle, math.sin(angle), s, 0.09, -0.01)
    tilt, azimuth = tilt_azimuth_from_direction(slerp(a, b, s))
    np.testing.assert_allclose(poses[:, 0], tilt, atol=1e-12)
    np.testing.assert_allclose(poses[:, 1], azimuth, atol=1e-12)
    np.testing.assert_allclose(poses[:, 2], 0.09 - 0.01 * s)


def test_uniform_derivative_is_exact_for_quadratics():
    x = np.linspace(0.0, 2.0, 9)
    values = np.stack([3 * x**2 - x, x], axis=-1)
    np.testing.assert_allclose(uniform_derivative(values, x[1] - x[0]), np.stack([6 * x - 1, np.ones_like(x)], axis=-1))


def _linear_path(start, target, samples=5):
    grid_s = np.linspace(0.0, 1.0, samples)
    grid_q = start + grid_s[:, None] * (target - start)
    return JointPath(grid_s, grid_q, np.zeros(3), 0.0, True, None, 1.0, 1.0)


def test_linear_path_has_exact_derivatives_and_caps_at_the_slowest_motor():
    start, target = np.array([1.0, 1.5, 2.0]), np.array([1.4, 1.3, 2.0])
    path = _linear_path(start, target)
    q, first, second = path.derivatives(np.array([0.0, 0.25, 1.0]))
    np.testing.assert_allclose(q, [start, start + 0.25 * (target - start), target])
    np.testing.assert_allclose(first, np.broadcast_to(target - start, (3, 3)))
    np.testing.assert_array_equal(second, 0.0)
    rate, accel = path.rate_caps(np.array([2.0, 1.0, 1.0]), np.array([10.0, 10.0, 10.0]), 1.0)
    # Motor 1 moves 0.4 rad at 2 rad/s, motor 2 0.2 rad at 1 rad/s: 5 1/s either way.
    assert rate == pytest.approx(5.0) and accel == pytest.approx(25.0)
    assert not path.stationary
    still = _linear_path(start, start)
    assert still.stationary and still.rate_caps(np.ones(3), np.ones(3), 1.0) == (math.inf, math.inf)


def test_curved_path_derivatives_follow_its_exact_solution_and_its_caps_keep_the_limits():
    a = direction_from_tilt_azimuth(0.1, 0.0)
    b = direction_from_tilt_azimuth(0.8, 1.5)
    angle = float(np.arccos(a @ b))

    def solve(s):
        poses = great_circle_poses(a, b, angle, math.sin(angle), s, 0.09, 0.0)
        return base_angles_from_pointing(GEOMETRY, poses, limits=LIMITS).base_angles

    grid_s = np.linspace(0.0, 1.0, 60)
    path = JointPath(grid_s, solve(grid_s), np.zeros(3), angle, False, solve, 1.0, 1.0)
    s = np.linspace(0.05, 0.95, 40)
    q, first, second = path.derivatives(s)
    np.testing.assert_array_equal(q, solve(s))
    h = 1e-5
    numeric = (solve(s + h) - solve(s - h)) / (2 * h)
    np.testing.assert_allclose(first, numeric, rtol=1e-3, atol=1e-4)
    vmax, amax = np.array([2.0, 1.5, 2.5]), np.array([10.0, 8.0, 12.0])
    rate, accel = path.rate_caps(vmax, amax, 1.0)
    assert rate <= 1.0 / angle  # the slew-rate cap
    # At the capped rate no motor exceeds the headroom of its velocity limit.
    fine = np.linspace(0.0, 1.0, 2001)
    _, fine_first, fine_second = path.derivatives(fine)
    assert np.all(np.abs(fine_first) * rate <= vmax * CURVED_PATH_HEADROOM)
    demand = np.abs(fine_second) * rate**2 + np.abs(fine_first) * accel
    assert np.all(demand <= amax * CURVED_PATH_HEADROOM * (1 + 1e-9))
