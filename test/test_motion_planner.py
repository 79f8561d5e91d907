"""Tests of canfield_ros.core.motion_planner: validation, paths, timing, replacement, degraded mode.

Pure numpy, no ROS. Property tests are seeded (the conftest's hypothesis profile is
derandomized, and every @settings here says so too).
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
    base_angles_from_tpp,
    condition_number,
    direction_from_tilt_azimuth,
    forward_kinematics,
    reach_margin,
    singularity_measures,
)
from canfield_ros.core.motion_planner import (
    CommandRejected,
    MotionPlanner,
    MotionState,
    PlannerSettings,
    Trajectory,
)
from canfield_ros.core.setpoint_stream import Trajectory as BridgeTrajectory
from canfield_ros.core.time_law import Brake, TrapezoidTimeLaw, trajectory_sample_times
from canfield_ros.core.workspace import pointing_with_stuck_motor

GEOMETRY = Geometry(0.08, 0.12)
LIMITS = Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)
VMAX = np.array([2.0, 1.5, 2.5])
AMAX = np.array([10.0, 8.0, 12.0])
SLEW = 1.0
HOME = base_angles_from_pointing(GEOMETRY, [0.0, 0.0, 0.09], limits=LIMITS).base_angles
# Sampling of the Hermite spline (as the bridge does at every 10 ms SYNC, finer here).
DT = 0.002
TOL = 1.02  # finite differences of a spline: a little slack over the exact limits

DERANDOMIZED = settings(derandomize=True, max_examples=40, deadline=None)


def make_settings(**overrides) -> PlannerSettings:
    values = dict(
        geometry=GEOMETRY, limits=LIMITS, max_velocity=VMAX, max_acceleration=AMAX, max_slew_rate=SLEW,
    )
    values.update(overrides)
    return PlannerSettings(**values)


@pytest.fixture
def planner() -> MotionPlanner:
    return MotionPlanner(make_settings())


def at_rest(position=HOME) -> MotionState:
    return MotionState(np.asarray(position, dtype=float).copy())


def bridge_samples(trajectory: Trajectory, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Times and positions as the CAN bridge's Hermite sampler produces them."""
    bridge = BridgeTrajectory(0.0, trajectory.times, trajectory.positions, trajectory.velocities)
    times = np.arange(0.0, trajectory.duration + 2 * dt, dt)
    return times, np.array([bridge.sample(t) for t in times])


def assert_within_limits(trajectory: Trajectory, vmax=VMAX, amax=AMAX) -> None:
    """Every point and every sampled step within the velocity and acceleration limits."""
    assert np.all(np.abs(trajectory.velocities) <= vmax * (1 + 1e-6))
    assert np.all(np.abs(trajectory.accelerations) <= amax * (1 + 1e-6))
    _, q = bridge_samples(trajectory)
    velocity = np.diff(q, axis=0) / DT
    assert np.all(np.abs(velocity) <= vmax * TOL), np.max(np.abs(velocity) / vmax)
    # Accelerations over 10 ms windows (a SYNC period), as the drives see them.
    step = 5
    coarse = q[::step]
    acceleration = np.diff(coarse, 2, axis=0) / (step * DT) ** 2
    assert np.all(np.abs(acceleration) <= amax * TOL), np.max(np.abs(acceleration) / amax)


def assert_within_workspace(trajectory: Trajectory) -> None:
    q = trajectory.positions
    assert np.all(q >= LIMITS.lower - 1e-9) and np.all(q <= LIMITS.upper + 1e-9)
    fk = forward_kinematics(GEOMETRY, q)
    assert np.all(fk.valid)
    assert np.all((fk.plunge >= LIMITS.plunge_lower - 1e-9) & (fk.plunge <= LIMITS.plunge_upper + 1e-9))


def assert_synchronized(trajectory: Trajectory) -> None:
    """Every motor that moves starts with the first step and finishes at the end."""
    q = trajectory.positions
    moved = np.abs(q[-1] - q[0]) > 1e-3
    times = trajectory.times
    for motor in np.flatnonzero(moved):
        column = q[:, motor]
        still_at_start = np.abs(column - column[0]) < 1e-9
        not_at_end = np.abs(column - column[-1]) > 1e-9
        started = times[np.argmax(~still_at_start)]
        finished = times[len(column) - 1 - np.argmax(not_at_end[::-1])]
        assert started <= times[1] + 1e-12, (motor, started)
        assert finished >= times[-2] - 1e-12, (motor, finished)


reachable_pointing = st.tuples(
    st.floats(0.0, 0.7), st.floats(-math.pi, math.pi), st.floats(0.06, 0.11)
).filter(lambda pose: bool(base_angles_from_pointing(GEOMETRY, pose, limits=LIMITS).reachable))


# ----------------------------------------------------------------------------------------
# The fast singularity measures agree with the kinematics core
# ----------------------------------------------------------------------------------------


@DERANDOMIZED
@given(st.lists(st.tuples(st.floats(0.0, 1.1), st.floats(-math.pi, math.pi), st.floats(0.04, 0.115)),
                min_size=1, max_size=20))
def test_singularity_metrics_equal_the_core(poses):
    poses = np.asarray(poses)
    ik = base_angles_from_pointing(GEOMETRY, poses)
    keep = ik.reachable
    if not np.any(keep):
        return
    q, poses = ik.base_angles[keep], poses[keep]
    margin, cond = singularity_measures(GEOMETRY, q, poses)
    np.testing.assert_allclose(margin, reach_margin(GEOMETRY, q), atol=1e-9)
    np.testing.assert_allclose(cond, condition_number(GEOMETRY, q), rtol=1e-7)


def test_singularity_metrics_at_full_reach_and_tilt_zero():
    # Arm 1 at full reach: the plunge where its two roots merge, tilt 0.
    pose = np.array([[0.0, 0.0, 0.09]])
    q = base_angles_from_pointing(GEOMETRY, pose).base_angles
    margin, cond = singularity_measures(GEOMETRY, q, pose)
    np.testing.assert_allclose(cond, condition_number(GEOMETRY, q), rtol=1e-9)
    np.testing.assert_allclose(margin, reach_margin(GEOMETRY, q), atol=1e-12)


# ----------------------------------------------------------------------------------------
# Each scheme ends at the core's answer, within the limits, synchronized
# ----------------------------------------------------------------------------------------


@DERANDOMIZED
@given(reachable_pointing)
def test_pointing_ends_at_the_core_ik_within_limits(pose):
    planner = MotionPlanner(make_settings())
    plan = planner.plan_pointing(at_rest(), pose, 10.0)
    expected = base_angles_from_pointing(GEOMETRY, pose, limits=LIMITS).base_angles
    np.testing.assert_allclose(plan.trajectory.positions[-1], expected, atol=1e-9)
    np.testing.assert_allclose(plan.trajectory.positions[0], HOME, atol=0)
    assert plan.trajectory.start_time == 10.0
    assert np.all(plan.trajectory.velocities[[0, -1]] == 0.0)
    assert_within_limits(plan.trajectory)
    assert_within_workspace(plan.trajectory)
    assert_synchronized(plan.trajectory)


@DERANDOMIZED
@given(reachable_pointing, reachable_pointing)
def test_base_angle_commands_end_at_the_target(start_pose, end_pose):
    planner = MotionPlanner(make_settings())
    start = base_angles_from_pointing(GEOMETRY, start_pose, limits=LIMITS).base_angles
    target = base_angles_from_pointing(GEOMETRY, end_pose, limits=LIMITS).base_angles
    try:
        plan = planner.plan_base_angles(at_rest(start), target, 0.0)
    except CommandRejected as error:
        # The straight line in base angles may leave the workspace; then it says where.
        assert "motion" in str(error) or "arm" in str(error)
        return
    np.testing.assert_allclose(plan.trajectory.positions[-1], target, atol=1e-12)
    assert_within_limits(plan.trajectory)
    assert_within_workspace(plan.trajectory)
    assert_synchronized(plan.trajectory)
    # Straight line in base angles: every point on the segment.
    q = plan.trajectory.positions
    fraction = (q - start) @ (target - start) / max(float((target - start) @ (target - start)), 1e-300)
    np.testing.assert_allclose(q, start + fraction[:, None] * (target - start), atol=1e-9)


def test_synchronized_trapezoid_limiting_motor_reaches_its_limits(planner):
    target = HOME + np.array([0.6, -0.3, 0.1])
    plan = planner.plan_base_angles(at_rest(), target, 0.0)
    trajectory = plan.trajectory
    # Motor 1 needs the longest time: it alone reaches its limits.
    np.testing.assert_allclose(np.max(np.abs(trajectory.velocities[:, 0])), VMAX[0], rtol=1e-9)
    np.testing.assert_allclose(np.max(np.abs(trajectory.accelerations[:, 0])), AMAX[0], rtol=1e-9)
    # Trapezoid time for 0.6 rad at 2 rad/s and 10 rad/s^2: 0.6/2 + 2/10.
    np.testing.assert_allclose(trajectory.duration, 0.6 / 2.0 + 2.0 / 10.0, rtol=1e-9)


@DERANDOMIZED
@given(st.floats(0.5, 2.6), st.floats(0.07, 0.1), st.floats(-2.5, 2.5))
def test_tpp_ends_at_the_core_configuration(theta, plunge, phi):
    planner = MotionPlanner(make_settings())
    configurations = base_angles_from_tpp(GEOMETRY, [theta, plunge, phi], 1, LIMITS)
    try:
        plan = planner.plan_tpp(at_rest(), [theta, plunge, phi], 0.0)
    except CommandRejected as error:
        if bool(configurations.valid[0]):
            # Reachable within the motor limits but refused by a controller threshold.
            assert any(word in str(error) for word in ("max_tilt", "motion", "reach margin", "condition"))
        return
    assert bool(configurations.valid[0])
    np.testing.assert_allclose(plan.trajectory.positions[-1], configurations.base_angles[0], atol=1e-12)
    assert_within_limits(plan.trajectory)
    assert_synchronized(plan.trajectory)


def test_tpp_relative_to_another_reference_arm():
    planner = MotionPlanner(make_settings(reference_arm=2))
    tpp = [2.3, 0.09, 0.4]
    plan = planner.plan_tpp(at_rest(), tpp, 0.0)
    expected = base_angles_from_tpp(GEOMETRY, tpp, 2, LIMITS).base_angles[0]
    np.testing.assert_allclose(plan.trajectory.positions[-1], expected, atol=1e-12)
    assert plan.trajectory.positions[-1][1] == pytest.approx(2.3)


@DERANDOMIZED
@given(st.floats(0.0, 0.6), st.floats(-math.pi, math.pi), st.floats(0.1, 5.0))
def test_direction_slews_at_constant_plunge(tilt, azimuth, length):
    planner = MotionPlanner(make_settings())
    start = base_angles_from_pointing(GEOMETRY, [0.3, 2.0, 0.095], limits=LIMITS).base_angles
    direction = length * direction_from_tilt_azimuth(tilt, azimuth)
    plan = planner.plan_direction(at_rest(start), direction, 0.0)
    trajectory = plan.trajectory
    fk = forward_kinematics(GEOMETRY, trajectory.positions)
    np.testing.assert_allclose(fk.plunge, 0.095, atol=1e-9)
    # Between points too, as the bridge interpolates.
    _, q = bridge_samples(trajectory, 0.005)
    np.testing.assert_allclose(forward_kinematics(GEOMETRY, q).plunge, 0.095, atol=2e-6)
    np.testing.assert_allclose(fk.pointing[-1], direction / np.linalg.norm(direction), atol=1e-9)
    expected = base_angles_from_pointing(GEOMETRY, [tilt, azimuth, 0.095], limits=LIMITS).base_angles
    np.testing.assert_allclose(trajectory.positions[-1], expected, atol=1e-9)
    # On the great circle: every direction in the plane of start and end.
    normal = np.cross(fk.pointing[0], fk.pointing[-1])
    if np.linalg.norm(normal) > 1e-6:
        np.testing.assert_allclose(fk.pointing @ (normal / np.linalg.norm(normal)), 0.0, atol=1e-9)
    # The slew rate holds: angle between consecutive directions over the time step.
    step_angle = np.arccos(np.clip(np.einsum("ij,ij->i", fk.pointing[1:], fk.pointing[:-1]), -1, 1))
    assert np.all(step_angle / np.diff(trajectory.times) <= SLEW * 1.01)
    assert_within_limits(trajectory)


def test_pointing_with_a_plunge_change_interpolates_plunge(planner):
    plan = planner.plan_pointing(at_rest(), [0.4, 1.0, 0.07], 0.0)
    fk = forward_kinematics(GEOMETRY, plan.trajectory.positions)
    assert np.all(np.diff(fk.plunge) <= 1e-12)  # monotonic from 0.09 down to 0.07
    assert fk.plunge[-1] == pytest.approx(0.07, abs=1e-9)
    assert_within_limits(plan.trajectory)


def test_already_there_gives_a_single_hold_point(planner):
    plan = planner.plan_pointing(at_rest(), [0.0, 0.0, 0.09], 3.0)
    assert plan.trajectory.times.tolist() == [0.0]
    np.testing.assert_allclose(plan.trajectory.positions[0], HOME)


# ----------------------------------------------------------------------------------------
# Replacement mid-motion
# ----------------------------------------------------------------------------------------


@DERANDOMIZED
@given(reachable_pointing, reachable_pointing, st.floats(0.05, 0.95))
def test_replacement_is_continuous_and_within_limits(first, second, fraction):
    planner = MotionPlanner(make_settings())
    plan = planner.plan_pointing(at_rest(), first, 0.0)
    t_switch = fraction * plan.trajectory.duration
    state = plan.trajectory.state_at(t_switch)
    # Every example is planned (a refusal here would be a failure, not a pass: between two
    # reachable poses on the operating branch a replacement is always possible).
    replacement = planner.plan_pointing(state, second, t_switch)
    trajectory = replacement.trajectory
    np.testing.assert_allclose(trajectory.positions[0], state.position, atol=1e-12)
    np.testing.assert_allclose(trajectory.velocities[0], state.velocity, atol=1e-12)
    expected = base_angles_from_pointing(GEOMETRY, second, limits=LIMITS).base_angles
    np.testing.assert_allclose(trajectory.positions[-1], expected, atol=1e-9)
    assert_within_limits(trajectory)
    assert_within_workspace(trajectory)
    # No jump across the switch: the spline just before equals the spline just after.
    before = plan.trajectory.state_at(t_switch - 1e-6)
    after = trajectory.state_at(t_switch + 1e-6)
    np.testing.assert_allclose(after.position, before.position, atol=1e-5)
    np.testing.assert_allclose(after.velocity, before.velocity, atol=0.05)


def test_replacement_reversing_brakes_first(planner):
    plan = planner.plan_base_angles(at_rest(), HOME + 0.5, 0.0)
    state = plan.trajectory.state_at(0.2)
    assert np.all(state.velocity > 0.5)
    back = planner.plan_base_angles(state, HOME, 0.2)
    assert back.replacement in ("blend", "brake-then-go")
    np.testing.assert_allclose(back.trajectory.velocities[0], state.velocity)
    assert_within_limits(back.trajectory)
    np.testing.assert_allclose(back.trajectory.positions[-1], HOME)


def test_stop_brakes_at_the_limit_and_holds(planner):
    plan = planner.plan_base_angles(at_rest(), HOME + np.array([0.5, -0.4, 0.3]), 0.0)
    state = plan.trajectory.state_at(0.2)
    stop = planner.plan_stop(state, 0.2)
    trajectory = stop.trajectory
    np.testing.assert_allclose(trajectory.positions[0], state.position)
    np.testing.assert_allclose(trajectory.velocities[0], state.velocity)
    np.testing.assert_allclose(trajectory.velocities[-1], 0.0)
    np.testing.assert_allclose(trajectory.duration, np.max(np.abs(state.velocity) / AMAX), rtol=1e-9)
    assert_within_limits(trajectory)


# ----------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "method, values, words",
    [
        ("plan_pointing", [math.nan, 0.0, 0.09], ["finite"]),
        ("plan_pointing", [0.1, math.inf, 0.09], ["finite"]),
        ("plan_pointing", [0.1, 0.0], ["3 numbers"]),
        ("plan_pointing", [1.3, 0.0, 0.09], ["max_tilt"]),
        ("plan_pointing", [-0.1, 0.0, 0.09], ["tilt"]),
        ("plan_pointing", [0.3, 0.0, 0.2], ["plunge limits"]),
        ("plan_pointing", [0.9, 0.0, 0.05], ["arm 1", "upper motor limit"]),
        ("plan_base_angles", [0.2, 2.0, 2.0], ["arm 1", "lower motor limit"]),
        ("plan_base_angles", [2.0, 3.2, 2.0], ["arm 2", "upper motor limit"]),
        ("plan_base_angles", [2.9, 2.9, 2.9], ["target", "plunge limits"]),
        ("plan_tpp", [2.2, 0.09, 3.2], ["phi"]),
        ("plan_tpp", [0.2, 0.09, 0.3], ["arm 1", "lower motor limit"]),
        ("plan_tpp", [2.2, 0.11, 2.5], ["arm 2", "upper motor limit"]),
        ("plan_direction", [0.0, 0.0, 0.0], ["non-zero"]),
        ("plan_direction", [1.0, 0.0, 0.1], ["max_tilt"]),
    ],
)
def test_bad_commands_are_rejected_with_the_reason(planner, method, values, words):
    with pytest.raises(CommandRejected) as raised:
        getattr(planner, method)(at_rest(), values, 0.0)
    for word in words:
        assert word in str(raised.value)
    assert isinstance(raised.value, ValueError)


def test_too_close_to_full_reach_is_rejected():
    planner = MotionPlanner(make_settings(min_reach_margin=0.7))
    # Home has margin 0.72; a plunge of 0.1 has 0.59 on every arm.
    with pytest.raises(CommandRejected, match="reach margin 0.58.* below min_reach_margin"):
        planner.plan_pointing(at_rest(), [0.0, 0.0, 0.1], 0.0)
    # Moving away from a bad start is allowed; deeper is not.
    start = base_angles_from_pointing(GEOMETRY, [0.0, 0.0, 0.1]).base_angles
    planner.plan_pointing(at_rest(start), [0.0, 0.0, 0.09], 0.0)


def test_too_high_condition_number_is_rejected():
    planner = MotionPlanner(make_settings(max_condition_number=2.75))
    with pytest.raises(CommandRejected, match="condition number .* above max_condition_number"):
        planner.plan_pointing(at_rest(), [0.5, 0.0, 0.09], 0.0)


def test_path_through_the_unreachable_is_rejected_with_where():
    # With motor 1 stuck the reduced workspace is not convex: both ends are reachable, the
    # great circle between them is not.
    planner = MotionPlanner(make_settings())
    angle = float(HOME[0])
    planner.set_stuck_motor(1, angle)
    start = pointing_with_stuck_motor(GEOMETRY, LIMITS, 1, angle, 0.702, 1.941).base_angles
    end = pointing_with_stuck_motor(GEOMETRY, LIMITS, 1, angle, 0.643, 2.937)
    assert np.all(np.isfinite(start)) and bool(end.reachable)
    with pytest.raises(CommandRejected, match="leaves the reduced workspace at .*%"):
        planner.plan_pointing(at_rest(start), [0.643, 2.937, 0.09], 0.0)


def test_knee_in_start_is_refused_for_pointing(planner):
    from canfield_ros.core.kinematics import KNEE_IN
    knee_in = base_angles_from_pointing(GEOMETRY, [0.0, 0.0, 0.06], branches=[KNEE_IN, 0, 0]).base_angles
    with pytest.raises(CommandRejected, match="knee-out"):
        planner.plan_pointing(at_rest(knee_in), [0.1, 0.0, 0.06], 0.0)


@pytest.mark.parametrize(
    "overrides, words",
    [
        (dict(max_velocity=[1.0, -1.0, 1.0]), ["max_velocity", "-1.0"]),
        (dict(max_acceleration=[1.0, 1.0]), ["max_acceleration"]),
        (dict(max_slew_rate=0.0), ["max_slew_rate"]),
        (dict(max_tilt=4.0), ["max_tilt"]),
        (dict(min_reach_margin=2.0), ["min_reach_margin"]),
        (dict(max_condition_number=0.5), ["max_condition_number"]),
        (dict(reference_arm=4), ["reference_arm"]),
        (dict(point_period=0.0), ["point_period"]),
        (dict(limits=Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.2)), ["plunge_upper"]),
    ],
)
def test_bad_settings_raise_value_error_naming_the_value(overrides, words):
    with pytest.raises(ValueError) as raised:
        make_settings(**overrides)
    for word in words:
        assert word in str(raised.value)


# ----------------------------------------------------------------------------------------
# Degraded mode (one motor stuck)
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("motor", [1, 2, 3])
def test_stuck_motor_never_moves_and_plunge_follows(motor):
    planner = MotionPlanner(make_settings())
    start = base_angles_from_pointing(GEOMETRY, [0.2, 0.5, 0.09], limits=LIMITS).base_angles
    angle = float(start[motor - 1])
    planner.set_stuck_motor(motor, angle)
    solved = pointing_with_stuck_motor(GEOMETRY, LIMITS, motor, angle, 0.3, 1.0)
    assert bool(solved.reachable)
    # The commanded plunge (0.05) is ignored: the stuck arm sets it.
    plan = planner.plan_pointing(at_rest(start), [0.3, 1.0, 0.05], 0.0)
    trajectory = plan.trajectory
    assert np.all(trajectory.positions[:, motor - 1] == angle)
    assert np.all(trajectory.velocities[:, motor - 1] == 0.0)
    assert plan.pointing_error == 0.0
    np.testing.assert_allclose(trajectory.positions[-1], solved.base_angles, atol=1e-9)
    np.testing.assert_allclose(plan.target_pointing[2], solved.plunge, atol=1e-12)
    fk = forward_kinematics(GEOMETRY, trajectory.positions)
    assert np.all(fk.valid)
    assert_within_limits(trajectory)


def test_unreachable_direction_is_projected_with_the_error():
    planner = MotionPlanner(make_settings())
    planner.set_stuck_motor(1, float(HOME[0]))
    assert not bool(pointing_with_stuck_motor(GEOMETRY, LIMITS, 1, float(HOME[0]), 0.9, math.pi).reachable)
    plan = planner.plan_pointing(at_rest(), [0.9, math.pi, 0.09], 0.0)
    assert plan.pointing_error > 0.01
    requested = direction_from_tilt_azimuth(0.9, math.pi)
    executed = forward_kinematics(GEOMETRY, plan.trajectory.positions[-1]).pointing
    assert math.acos(min(1.0, float(requested @ executed))) == pytest.approx(plan.pointing_error, abs=1e-3)
    assert np.all(plan.trajectory.positions[:, 0] == HOME[0])


def test_degraded_tpp_and_base_angle_rules():
    planner = MotionPlanner(make_settings())
    planner.set_stuck_motor(2, float(HOME[1]))
    with pytest.raises(CommandRejected, match="stuck arm 2.*must equal its stuck angle"):
        planner.plan_tpp(at_rest(), [2.0, 0.09, 0.2], 0.0)
    plan = planner.plan_tpp(at_rest(), [float(HOME[1]), 0.085, 0.3], 0.0)
    expected = base_angles_from_tpp(GEOMETRY, [float(HOME[1]), 0.085, 0.3], 2, LIMITS).base_angles[0]
    np.testing.assert_allclose(plan.trajectory.positions[-1], expected, atol=1e-12)
    assert np.all(plan.trajectory.positions[:, 1] == HOME[1])
    with pytest.raises(CommandRejected, match="motor 2 is stuck"):
        planner.plan_base_angles(at_rest(), HOME + np.array([0.0, 0.1, 0.0]), 0.0)
    planner.plan_base_angles(at_rest(), HOME + np.array([0.05, 0.0, 0.05]), 0.0)
    planner.set_stuck_motor(3, float(HOME[2]))
    with pytest.raises(CommandRejected, match="joint is fixed"):
        planner.plan_pointing(at_rest(), [0.1, 0.0, 0.09], 0.0)
    planner.clear_stuck_motor()
    assert planner.stuck_motors == {}
    planner.plan_base_angles(at_rest(), HOME + 0.1, 0.0)


def test_set_stuck_motor_validates():
    planner = MotionPlanner(make_settings())
    with pytest.raises(ValueError, match="motor must be 1, 2 or 3"):
        planner.set_stuck_motor(4, 1.0)
    with pytest.raises(ValueError, match="finite"):
        planner.set_stuck_motor(1, math.nan)


# ----------------------------------------------------------------------------------------
# The fast inspection paths agree with the row-by-row checks
# ----------------------------------------------------------------------------------------


@DERANDOMIZED
@given(reachable_pointing, st.lists(st.tuples(*[st.floats(-0.4, 0.4)] * 3), min_size=1, max_size=12),
       st.booleans(), st.booleans())
def test_fast_inspection_agrees_with_the_full_checks(pose, offsets, from_start, strict_last):
    planner = MotionPlanner(make_settings(min_reach_margin=0.3, max_condition_number=4.0))
    start = base_angles_from_pointing(GEOMETRY, pose, limits=LIMITS).base_angles
    q = start + np.asarray(offsets)
    clear, _ = planner._inspect_clear(q, None, from_start, strict_last)
    # The full checks alone: the fast path disabled.
    planner._inspect_clear = lambda *args: (None, None)
    reason, margin, cond = planner._inspect_rows(q, None, from_start, strict_last)
    # "Clear" must imply no violation with the same measures; the fast path may defer
    # (None) on any doubt, which the full checks then decide.
    if clear is not None:
        assert reason is None
        assert clear[0] == pytest.approx(margin, abs=1e-12)
        assert clear[1] == pytest.approx(cond, rel=1e-9)


# The plain-float time law, sample times and blend pre-check agree with the array code
# ----------------------------------------------------------------------------------------


def _vector_law(law, t):
    """The vectorised time law that the plain-float one replaces."""
    tau = np.clip(t - law.delay, 0.0, law.duration)
    a, v, ramp = law.acceleration, law.rate, law.ramp
    in_ramp, in_decel = tau < ramp, tau > ramp + law.cruise
    back = law.duration - tau
    s = np.where(in_ramp, 0.5 * a * tau**2,
                 np.where(in_decel, 1.0 - 0.5 * a * back**2, 0.5 * a * ramp**2 + v * (tau - ramp)))
    rate = np.where(in_ramp, a * tau, np.where(in_decel, a * back, v))
    accel = np.where(in_ramp, a, np.where(in_decel, -a, 0.0))
    before, after = t < law.delay, t - law.delay >= law.duration
    still = before | after
    return np.where(before, 0.0, np.where(after, 1.0, s)), np.where(still, 0.0, rate), np.where(still, 0.0, accel)


@DERANDOMIZED
@given(st.floats(0.01, 50.0), st.floats(0.01, 500.0), st.floats(0.0, 2.0), st.lists(st.floats(-1.0, 5.0), max_size=4),
       st.sampled_from([0.001, 0.002, 0.02, 0.5]))
def test_sample_times_cover_the_motion_and_the_law_equals_the_array_code(rate, acceleration, delay, knots, period):
    from canfield_ros.core.motion_planner import MAX_PLAN_DURATION, MAX_PLAN_POINTS

    law = TrapezoidTimeLaw.fastest(rate, acceleration, delay)
    duration = law.delay + law.duration
    if duration / period + 1 + len(law.knots + knots) > MAX_PLAN_POINTS:
        with pytest.raises(ValueError, match="MAX_PLAN_POINTS"):
            trajectory_sample_times(duration, law.knots + knots, period, MAX_PLAN_POINTS, MAX_PLAN_DURATION)
        return
    times = trajectory_sample_times(duration, law.knots + knots, period, MAX_PLAN_POINTS, MAX_PLAN_DURATION)
    # From 0 to the end, strictly increasing, never more than a point period apart (plus
    # the merge distance: a uniform point just after a knot gives way to the knot).
    close = min(1e-3, 0.25 * period)
    assert times[0] == 0.0 and times[-1] == duration
    gaps = np.diff(times)
    assert np.all(gaps > 0.0)
    assert np.all(gaps <= (period + close) * (1 + 1e-9))
    # Every knot inside the motion is a point, or within a millisecond (a quarter period
    # for short periods) of one.
    for knot in law.knots + knots:
        if 0.0 <= knot <= duration:
            assert np.min(np.abs(times - knot)) <= close * (1 + 1e-9) + 1e-12
    for got, want in zip(law.evaluate(times), _vector_law(law, times)):
        np.testing.assert_array_equal(got, want)


@DERANDOMIZED
@given(reachable_pointing, reachable_pointing, st.floats(0.05, 0.95))
def test_blend_refused_at_start_implies_the_full_blend_is_refused(first, second, fraction):
    from canfield_ros.core.motion_planner import _BLEND_ACCEPT

    planner = MotionPlanner(make_settings())
    plan = planner.plan_pointing(at_rest(), first, 0.0)
    state = plan.trajectory.state_at(fraction * plan.trajectory.duration)
    brake = Brake(state.velocity, AMAX)
    path_start = state.position + brake.travel
    try:
        path = planner._pointing_path(path_start, direction_from_tilt_azimuth(*second[:2]), second[2], None)
    except CommandRejected:
        return
    rate, accel = path.rate_caps(VMAX, AMAX, SLEW)
    law = TrapezoidTimeLaw.fastest(rate, accel)
    brake_time = float(np.max(brake.stop_times))
    blend = planner._timed(path, law, brake, state, path_start, 0.0, brake_time)
    if planner._refused_at_start(path, law, brake):
        assert blend is None or planner._limit_ratio(blend) > _BLEND_ACCEPT
