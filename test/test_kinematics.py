"""Kinematics core: invariants, round trips on every branch, edge cases, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from canfield_ros import kinematics as kin

GEOMETRY = kin.Geometry(0.08, 0.12)
LIMITS = kin.Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)
ROUND_TRIP = 1e-12
PROPERTY = settings(derandomize=True, max_examples=300, deadline=None)

geometries = st.builds(
    kin.Geometry,
    b=st.floats(0.5, 5.0),
    l=st.floats(0.5, 8.0),
)
angles = st.floats(0.2, 3.1)


def _base_angles(draw_tuple) -> np.ndarray:
    return np.array(draw_tuple, dtype=float)


def assert_same_pointing(actual, desired, atol):
    """Compare (tilt, azimuth, plunge) as direction and plunge (azimuth is undefined at 0)."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    np.testing.assert_allclose(
        kin.direction_from_tilt_azimuth(actual[..., 0], actual[..., 1]),
        kin.direction_from_tilt_azimuth(desired[..., 0], desired[..., 1]),
        atol=atol,
    )
    np.testing.assert_allclose(actual[..., 2], desired[..., 2], atol=atol)


# ------------------------------------------------------------------------------ invariants


@PROPERTY
@given(geometry=geometries, theta=st.tuples(angles, angles, angles))
def test_conventions_invariants_hold_for_every_pose(geometry, theta):
    fk = kin.forward_kinematics(geometry, _base_angles(theta))
    assume(bool(fk.valid))
    d = math.sqrt(float(fk.plunge) ** 2 + geometry.r**2)
    centre = fk.joint_center
    scale = geometry.l + geometry.b
    for i in range(3):
        assert abs(np.linalg.norm(centre - fk.base_hinges[i]) - d) <= 1e-12 * scale
        assert abs(np.linalg.norm(centre - fk.distal_hinges[i]) - d) <= 1e-12 * scale
        assert abs(np.linalg.norm(fk.midpoints[i] - fk.base_hinges[i]) - geometry.l) <= 1e-12 * scale
        assert abs(np.linalg.norm(fk.midpoints[i] - fk.distal_hinges[i]) - geometry.l) <= 1e-12 * scale
    # The distal plate is congruent to the base plate and centred on P = C + p a.
    distal = fk.distal_hinges
    for i, j in ((0, 1), (1, 2), (2, 0)):
        assert abs(np.linalg.norm(distal[i] - distal[j]) - geometry.b) <= 1e-12 * scale
    np.testing.assert_allclose(distal.mean(axis=0), fk.distal_center, atol=1e-12 * scale)
    np.testing.assert_allclose(fk.distal_center, centre + fk.plunge * fk.pointing, atol=1e-12 * scale)
    # Distal frame: orthonormal, right-handed, z_D = a, x_D toward D_1.
    rotation = fk.distal_rotation
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(rotation[:, 2], fk.pointing, atol=1e-12)
    assert fk.normal[2] > 0.0
    assert math.cos(float(fk.tilt)) == pytest.approx(fk.pointing[2], abs=1e-12)
    assert math.cos(float(fk.tilt) / 2) == pytest.approx(fk.normal[2], abs=1e-12)


@PROPERTY
@given(geometry=geometries, plunge=st.floats(0.0, 10.0), angle=st.floats(-math.pi, math.pi))
def test_every_d_sphere_passes_through_the_base_circle(geometry, plunge, angle):
    point = geometry.r * np.array([math.cos(angle), math.sin(angle), 0.0])
    d = math.sqrt(plunge**2 + geometry.r**2)
    assert np.linalg.norm(point - np.array([0.0, 0.0, plunge])) == pytest.approx(d, rel=1e-14)


def test_symmetric_pose_points_straight_up():
    for theta in (math.pi / 2, 2.0, 2.5):
        fk = kin.forward_kinematics(GEOMETRY, [theta] * 3)
        assert float(fk.tilt) == pytest.approx(0.0, abs=1e-15)
        assert float(fk.plunge) == pytest.approx(GEOMETRY.l * math.sin(theta), rel=1e-14)
        np.testing.assert_allclose(fk.distal_center, [0, 0, 2 * GEOMETRY.l * math.sin(theta)],
                                   atol=1e-15)


def test_fast_pointing_matches_forward_kinematics():
    rng = np.random.default_rng(7)
    theta = rng.uniform(0.5, 3.0, size=(500, 3))
    fk = kin.forward_kinematics(GEOMETRY, theta)
    fast = kin.pointing_from_base_angles(GEOMETRY, theta)
    ok = fk.valid
    np.testing.assert_allclose(fast[ok], fk.tilt_azimuth_plunge[ok], atol=1e-12)
    for row in range(0, 500, 25):  # one pose at a time takes the scalar path
        np.testing.assert_allclose(kin.pointing_from_base_angles(GEOMETRY, theta[row]), fast[row],
                                   atol=1e-12)
        np.testing.assert_allclose(kin.pointing_from_base_angles(GEOMETRY, list(theta[row])),
                                   fast[row], atol=1e-12)


def test_vectorised_calls_equal_scalar_calls():
    rng = np.random.default_rng(3)
    pose = np.column_stack([rng.uniform(0, 1.2, 50), rng.uniform(-3, 3, 50), rng.uniform(0.04, 0.12, 50)])
    batch = kin.base_angles_from_pointing(GEOMETRY, pose.reshape(5, 10, 3), limits=LIMITS)
    assert batch.base_angles.shape == (5, 10, 3)
    for index, row in enumerate(pose):
        single = kin.base_angles_from_pointing(GEOMETRY, row, limits=LIMITS)
        np.testing.assert_array_equal(single.failure, batch.failure.reshape(50, 3)[index])
        np.testing.assert_allclose(single.base_angles, batch.base_angles.reshape(50, 3)[index])


# ------------------------------------------------------------------------------ round trips

pointing_poses = st.tuples(
    st.floats(0.0, 2.0), st.floats(-math.pi, math.pi), st.floats(0.005, 0.12)
)


@PROPERTY
@given(pose=pointing_poses)
def test_pointing_round_trip_on_every_branch(pose):
    solutions = kin.all_base_angle_branches(GEOMETRY, np.array(pose))
    for row in np.flatnonzero(solutions.reachable):
        theta = solutions.base_angles[row]
        margin = kin.reach_margin(GEOMETRY, theta)
        assume(np.all(margin > 1e-3))
        back = kin.pointing_from_base_angles(GEOMETRY, theta)
        assert abs(back[0] - pose[0]) <= ROUND_TRIP
        # The azimuth is ill-conditioned near tilt 0 (undefined at 0): compare directions.
        np.testing.assert_allclose(
            kin.direction_from_tilt_azimuth(back[0], back[1]),
            kin.direction_from_tilt_azimuth(pose[0], pose[1]),
            atol=ROUND_TRIP,
        )
        assert abs(back[2] - pose[2]) <= ROUND_TRIP
        again = kin.base_angles_from_pointing(GEOMETRY, back, branches=solutions.branches[row])
        diff = np.abs(np.angle(np.exp(1j * (again.base_angles - theta))))
        assert np.all(diff <= ROUND_TRIP)


@PROPERTY
@given(theta=st.tuples(angles, angles, angles), arm=st.sampled_from([1, 2, 3]))
def test_tpp_round_trip_for_every_reference_arm(theta, arm):
    theta = _base_angles(theta)
    fk = kin.forward_kinematics(GEOMETRY, theta)
    assume(bool(fk.valid))
    tpp = kin.tpp_from_base_angles(GEOMETRY, theta, arm=arm)
    assume(int(tpp.degeneracy) == 0)
    assume(np.all(kin.reach_margin(GEOMETRY, theta) > 1e-3))
    assume(abs(tpp.tpp[2]) < math.pi - 1e-6)
    configurations = kin.base_angles_from_tpp(GEOMETRY, tpp.tpp, arm=arm)
    assert int(configurations.degeneracy) == 0
    wrapped = np.mod(theta, 2 * math.pi)
    errors = np.abs(np.angle(np.exp(1j * (configurations.base_angles - wrapped))))
    errors = np.where(configurations.valid[:, None], errors, np.inf).max(axis=-1)
    assert errors.min() <= ROUND_TRIP
    # Every configuration found has the same (theta, p, phi) and the same pointing.
    for row in np.flatnonzero(configurations.valid):
        again = kin.tpp_from_base_angles(GEOMETRY, configurations.base_angles[row], arm=arm)
        np.testing.assert_allclose(again.tpp, tpp.tpp, atol=ROUND_TRIP)
        back = kin.pointing_from_base_angles(GEOMETRY, configurations.base_angles[row])
        assert_same_pointing(back, fk.tilt_azimuth_plunge, atol=1e-11)
    # (theta, p, phi) <-> pointing.
    pointing = kin.pointing_from_tpp(GEOMETRY, tpp.tpp, arm=arm)
    assert_same_pointing(pointing.tpp, fk.tilt_azimuth_plunge, atol=ROUND_TRIP)
    knee_in = kin.base_angles_from_pointing(GEOMETRY, fk.tilt_azimuth_plunge, kin.KNEE_IN)
    on_knee_in = abs(math.remainder(knee_in.base_angles[arm - 1] - theta[arm - 1], 2 * math.pi)) < 1e-9
    branch = kin.KNEE_IN if on_knee_in else kin.KNEE_OUT
    from_pointing = kin.tpp_from_pointing(GEOMETRY, fk.tilt_azimuth_plunge, arm=arm, branch=branch)
    np.testing.assert_allclose(from_pointing.tpp, tpp.tpp, atol=1e-11)


def test_tpp_gives_up_to_four_configurations():
    configurations = kin.base_angles_from_tpp(GEOMETRY, [2.0, 0.09, 0.2])
    assert configurations.base_angles.shape == (4, 3)
    assert configurations.valid.sum() == 4
    np.testing.assert_array_equal(configurations.branches[:, 0], -1)
    # The four differ only in the branches of arms 2 and 3.
    assert len({tuple(np.round(row, 9)) for row in configurations.base_angles}) == 4


def test_knee_out_is_the_root_farther_from_the_axis():
    rng = np.random.default_rng(11)
    pose = np.column_stack([rng.uniform(0, 1.2, 400), rng.uniform(-3, 3, 400), rng.uniform(0.02, 0.12, 400)])
    out = kin.base_angles_from_pointing(GEOMETRY, pose, kin.KNEE_OUT)
    inner = kin.base_angles_from_pointing(GEOMETRY, pose, kin.KNEE_IN)
    both = out.reachable & inner.reachable
    assert both.sum() > 100
    assert np.all(-np.cos(out.base_angles[both]) >= -np.cos(inner.base_angles[both]) - 1e-12)


# ------------------------------------------------------------------------------ edge cases


def test_full_reach_merges_branches_and_is_singular():
    pose = [0.0, 0.0, GEOMETRY.l]  # straight up at p = l: every link vertical
    out = kin.base_angles_from_pointing(GEOMETRY, pose, kin.KNEE_OUT)
    inner = kin.base_angles_from_pointing(GEOMETRY, pose, kin.KNEE_IN)
    np.testing.assert_allclose(out.base_angles, [math.pi / 2] * 3, atol=1e-7)
    np.testing.assert_allclose(inner.base_angles, out.base_angles, atol=1e-7)
    np.testing.assert_allclose(out.reach_margin, 0.0, atol=1e-7)
    assert np.isinf(kin.condition_number(GEOMETRY, [math.pi / 2] * 3))
    beyond = kin.base_angles_from_pointing(GEOMETRY, [0.0, 0.0, GEOMETRY.l * 1.01])
    assert not bool(beyond.reachable)
    np.testing.assert_array_equal(beyond.failure, [kin.Failure.FULL_REACH] * 3)
    assert np.all(np.isnan(beyond.base_angles))
    assert "beyond full reach" in beyond.reason()


def test_plunge_towards_zero_folds_the_plates():
    for plunge in (1e-3, 1e-6, 1e-9):
        ik = kin.base_angles_from_pointing(GEOMETRY, [0.3, 1.0, plunge])
        assert bool(ik.reachable)
        back = kin.pointing_from_base_angles(GEOMETRY, ik.base_angles)
        np.testing.assert_allclose(back, [0.3, 1.0, plunge], atol=1e-12)
    limited = kin.base_angles_from_pointing(GEOMETRY, [0.3, 1.0, 1e-3], limits=LIMITS)
    np.testing.assert_array_equal(limited.failure, [kin.Failure.PLUNGE_LIMIT] * 3)
    assert limited.reason() == "plunge outside the plunge limits"


def test_tilt_towards_180_degrees():
    straight_down = kin.base_angles_from_pointing(GEOMETRY, [math.pi, 0.0, 0.05])
    assert not bool(straight_down.reachable)
    np.testing.assert_array_equal(straight_down.failure, [kin.Failure.TILT_RANGE] * 3)
    near = kin.base_angles_from_pointing(GEOMETRY, [math.pi - 1e-3, 0.4, 0.05])
    assert np.all(np.isfinite(near.reach_margin) | (near.failure != 0))
    with pytest.raises(ValueError, match="tilt"):
        kin.base_angles_from_pointing(GEOMETRY, [math.pi + 0.1, 0.0, 0.05])


def test_motor_limit_failure_names_the_arm():
    result = kin.base_angles_from_pointing(GEOMETRY, [1.4, 0.0, 0.1], limits=LIMITS)
    assert not bool(result.reachable)
    assert "arm" in result.reason()
    failing = np.flatnonzero(result.failure)
    assert failing.size >= 1
    for index in failing:
        assert f"arm {index + 1}" in result.reason()


def _circle_is_point_theta(plunge: float) -> float:
    d = math.hypot(plunge, GEOMETRY.r)
    return math.pi + math.asin(plunge / d)  # M_1 on the line C-B_1, beyond B_1


def test_tpp_degenerate_cases_are_reported_not_returned():
    plunge = 0.07
    point = kin.base_angles_from_tpp(GEOMETRY, [_circle_is_point_theta(plunge), plunge, 0.3])
    assert kin.TppDegeneracy(int(point.degeneracy)) is kin.TppDegeneracy.CIRCLE_IS_POINT
    assert not point.valid.any() and np.all(np.isnan(point.base_angles))
    # Internal tangency: M_1 on the segment C-B_1 side: theta = asin(p / d).
    d = math.hypot(plunge, GEOMETRY.r)
    inner = kin.base_angles_from_tpp(GEOMETRY, [math.asin(plunge / d), plunge, 0.3])
    assert kin.TppDegeneracy(int(inner.degeneracy)) is kin.TppDegeneracy.CIRCLE_IS_POINT
    # d = l with M_1 = C: the two spheres coincide.
    plunge_equal = math.sqrt(GEOMETRY.l**2 - GEOMETRY.r**2)
    coincide = kin.base_angles_from_tpp(
        GEOMETRY, [math.asin(plunge_equal / GEOMETRY.l), plunge_equal, 0.3]
    )
    assert kin.TppDegeneracy(int(coincide.degeneracy)) is kin.TppDegeneracy.SPHERES_COINCIDE
    assert np.all(np.isnan(coincide.pointing))
    for phi in (math.pi, -math.pi):
        at_hinge = kin.base_angles_from_tpp(GEOMETRY, [2.0, 0.09, phi])
        assert kin.TppDegeneracy(int(at_hinge.degeneracy)) is kin.TppDegeneracy.PHI_AT_HINGE
        assert not at_hinge.valid.any()
    # The same poses seen from the base angles side.
    folded = kin.tpp_from_base_angles(GEOMETRY, [math.pi, math.pi, math.pi])
    assert int(folded.degeneracy) != 0 and np.all(np.isnan(folded.tpp))


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    theta = rng.uniform(1.7, 2.8, size=(40, 3))
    jacobian = kin.pointing_jacobian(GEOMETRY, theta)
    step = 1e-6
    numeric = np.stack(
        [
            (kin.pointing_from_base_angles(GEOMETRY, theta + step * e)
             - kin.pointing_from_base_angles(GEOMETRY, theta - step * e)) / (2 * step)
            for e in np.eye(3)
        ],
        axis=-1,
    )
    numeric[..., 1, :] = np.angle(np.exp(1j * numeric[..., 1, :] * 2 * step)) / (2 * step)
    np.testing.assert_allclose(jacobian, numeric, atol=1e-6)
    cond = kin.condition_number(GEOMETRY, theta)
    assert np.all(cond >= 1.0) and np.all(np.isfinite(cond))
    # The tilt-vector form has no coordinate singularity straight up.
    assert np.isfinite(kin.condition_number(GEOMETRY, [2.0, 2.0, 2.0]))
    assert np.all(np.isnan(kin.pointing_jacobian(GEOMETRY, [2.0, 2.0, 2.0])))


def test_condition_number_is_that_of_the_tilt_vector_jacobian():
    rng = np.random.default_rng(9)
    theta = rng.uniform(1.8, 2.7, size=(20, 3))

    def coordinates(t):
        pose = kin.pointing_from_base_angles(GEOMETRY, t)
        return np.stack([pose[..., 0] * np.cos(pose[..., 1]), pose[..., 0] * np.sin(pose[..., 1]),
                         pose[..., 2] / GEOMETRY.l], axis=-1)

    step = 1e-6
    numeric = np.stack([(coordinates(theta + step * e) - coordinates(theta - step * e)) / (2 * step)
                        for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(kin.condition_number(GEOMETRY, theta), np.linalg.cond(numeric),
                               rtol=1e-5)
    margin, cond = kin.singularity_measures(GEOMETRY, theta, kin.pointing_from_base_angles(GEOMETRY, theta))
    np.testing.assert_allclose(cond, kin.condition_number(GEOMETRY, theta), rtol=1e-12)
    np.testing.assert_allclose(margin, kin.reach_margin(GEOMETRY, theta), atol=1e-12)


def test_condition_number_grows_toward_full_reach():
    values = [kin.condition_number(GEOMETRY, [math.pi / 2 + e] * 3) for e in (0.3, 0.1, 0.01, 0.001)]
    assert all(a < b for a, b in zip(values, values[1:]))


def test_constant_plunge_path_is_a_great_circle():
    start = kin.direction_from_tilt_azimuth(0.4, -1.0)
    end = kin.direction_from_tilt_azimuth(1.0, 2.0)
    path = kin.constant_plunge_path(start, end, 0.09, 50)
    assert path.shape == (50, 3)
    np.testing.assert_allclose(path[:, 2], 0.09)
    directions = kin.direction_from_tilt_azimuth(path[:, 0], path[:, 1])
    np.testing.assert_allclose(directions[0], start, atol=1e-12)
    np.testing.assert_allclose(directions[-1], end, atol=1e-12)
    normal = np.cross(start, end)
    np.testing.assert_allclose(directions @ normal, 0.0, atol=1e-12)
    steps = np.arccos(np.clip(np.sum(directions[1:] * directions[:-1], axis=-1), -1, 1))
    np.testing.assert_allclose(steps, steps[0], rtol=1e-6)
    with pytest.raises(ValueError, match="antipodal"):
        kin.constant_plunge_path([1, 0, 0], [-1, 0, 0], 0.09, 10)
    with pytest.raises(ValueError, match="samples"):
        kin.constant_plunge_path(start, end, 0.09, 1)


# ------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_raises_naming_the_value(bad):
    with pytest.raises(ValueError, match="base_angles"):
        kin.forward_kinematics(GEOMETRY, [2.0, bad, 2.0])
    with pytest.raises(ValueError, match="pointing"):
        kin.base_angles_from_pointing(GEOMETRY, [0.1, bad, 0.05])
    with pytest.raises(ValueError, match="tpp"):
        kin.base_angles_from_tpp(GEOMETRY, [2.0, 0.05, bad])


@pytest.mark.parametrize("shape", [(2,), (4,), (3, 2), ()])
def test_wrong_shape_raises(shape):
    with pytest.raises(ValueError, match="shape"):
        kin.forward_kinematics(GEOMETRY, np.ones(shape))


@pytest.mark.parametrize("b, l", [(0.0, 1.0), (-1.0, 1.0), (1.0, 0.0), (math.nan, 1.0), (1.0, math.inf)])
def test_bad_geometry_raises(b, l):
    with pytest.raises(ValueError, match="must be finite and > 0"):
        kin.Geometry(b, l)


@pytest.mark.parametrize("arm", [0, 4, -1, 1.5, True, "1"])
def test_bad_arm_index_raises(arm):
    with pytest.raises(ValueError, match="arm must be 1, 2 or 3"):
        kin.tpp_from_base_angles(GEOMETRY, [2.0, 2.0, 2.0], arm=arm)


def test_bad_limits_and_branches_raise():
    with pytest.raises(ValueError, match="motor limits"):
        kin.Limits((1.0, 1.0, 1.0), (0.5, 2.0, 2.0), 0.01, 0.1)
    with pytest.raises(ValueError, match="plunge_lower"):
        kin.Limits((0.1,) * 3, (3.0,) * 3, 0.1, 0.05)
    with pytest.raises(ValueError, match="exceeds the link length"):
        kin.Limits((0.1,) * 3, (3.0,) * 3, 0.01, 0.5).check_geometry(GEOMETRY)
    with pytest.raises(ValueError, match="branches"):
        kin.base_angles_from_pointing(GEOMETRY, [0.1, 0.0, 0.05], branches=[0, 2, 0])
    with pytest.raises(ValueError, match="phi"):
        kin.base_angles_from_tpp(GEOMETRY, [2.0, 0.05, 4.0])
