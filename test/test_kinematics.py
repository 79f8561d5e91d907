"""Kinematics core: invariants, round trips on every branch, edge cases, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from canfield_ros.core import kinematics as kin

GEOMETRY = kin.Geometry(0.08, 0.12)
LIMITS = kin.Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)
ROUND_TRIP = 1e-12
# Rounding of a closed-form solve, per unit of the condition number of the map solved.
CONDITIONED_ROUNDING = 64 * np.finfo(float).eps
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


def tpp_condition_number(theta: np.ndarray, arm: int) -> float:
    """Condition number of (theta1, theta2, theta3) -> (theta, p, phi) at ``theta``, from
    a central-difference Jacobian (its order of magnitude is all that is needed)."""
    jacobian = np.empty((3, 3))
    step = 1e-6
    for i in range(3):
        delta = np.zeros(3)
        delta[i] = step
        jacobian[:, i] = (kin.tpp_from_base_angles(GEOMETRY, theta + delta, arm=arm).tpp
                          - kin.tpp_from_base_angles(GEOMETRY, theta - delta, arm=arm).tpp
                          ) / (2 * step)
    return float(np.linalg.cond(jacobian))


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
    # Exact to rounding, amplified by the conditioning of the (theta, p, phi) map there
    # (near-singular configurations have condition numbers of 1e4-1e7: the few dozen
    # roundings of the closed form then move the base angles by up to ~35 eps * cond over
    # 2e4 sampled configurations; a property of the map, not of the code).
    tolerance = ROUND_TRIP + CONDITIONED_ROUNDING * tpp_condition_number(theta, arm)
    wrapped = np.mod(theta, 2 * math.pi)
    errors = np.abs(np.angle(np.exp(1j * (configurations.base_angles - wrapped))))
    errors = np.where(configurations.valid[:, None], errors, np.inf).max(axis=-1)
    assert errors.min() <= tolerance
    # Every configuration found has the same (theta, p, phi) and the same pointing.
    for row in np.flatnonzero(configurations.valid):
        found = configurations.base_angles[row]
        again = kin.tpp_from_base_angles(GEOMETRY, found, arm=arm)
        here = ROUND_TRIP + CONDITIONED_ROUNDING * tpp_condition_number(found, arm)
        np.testing.assert_allclose(again.tpp, tpp.tpp, atol=max(tolerance, here))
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


# ---------------------------------------------------------------------------------------
# An independent oracle (issue 11): numerical loop closure from the conventions' words,
# not the closed forms and not a round trip through the core.
# ---------------------------------------------------------------------------------------
from scipy.optimize import brentq, minimize_scalar  # noqa: E402

ORACLE = settings(derandomize=True, max_examples=60, deadline=None)
ORACLE_TOL = 1e-9


def oracle_hinges(geometry: kin.Geometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``u_i``, ``B_i = r u_i`` and ``t_i = z x u_i`` straight from the conventions."""
    r = geometry.b / math.sqrt(3.0)
    alpha = np.radians([0.0, 120.0, 240.0])
    u = np.stack([np.cos(alpha), np.sin(alpha), np.zeros(3)], axis=1)
    t = np.cross([0.0, 0.0, 1.0], u)
    return u, r * u, t


def oracle_midpoint(geometry: kin.Geometry, arm: int, theta: float) -> np.ndarray:
    """``M_i = B_i + l (-cos theta u_i + sin theta z)``."""
    u, hinges, _ = oracle_hinges(geometry)
    return hinges[arm] + geometry.l * (-math.cos(theta) * u[arm] + math.sin(theta) *
                                       np.array([0.0, 0.0, 1.0]))


def oracle_mirror_plane(tilt: float, azimuth: float, plunge: float) -> tuple[np.ndarray, float]:
    """``Pi = {x : n.x = c}`` from the pointing: ``a = 2 n_z n - z`` makes ``n`` the unit
    bisector of ``a`` and ``z``; C = (0, 0, p) lies on it."""
    a = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth),
                  math.cos(tilt)])
    n = a + np.array([0.0, 0.0, 1.0])
    n /= np.linalg.norm(n)
    return n, float(n[2] * plunge)


def oracle_knee_out_angles(geometry: kin.Geometry, tilt: float, azimuth: float,
                           plunge: float) -> np.ndarray | None:
    """Each arm's knee-out base angle, by root finding on the loop closure.

    Arm i closes when the link from its midpoint reaches the mirror image of its base
    hinge: ``|M_i(theta) - D_i| = l`` with ``D_i = B_i - 2 (n.B_i - c) n``. Its roots in
    [0, 2 pi) are bracketed on a fine grid and refined with Brent's method; knee-out is
    the root with the larger -cos theta_i (the conventions' definition). None when an arm
    cannot close.
    """
    n, c = oracle_mirror_plane(tilt, azimuth, plunge)
    _, hinges, _ = oracle_hinges(geometry)
    result = []
    for arm in range(3):
        distal = hinges[arm] - 2.0 * (n @ hinges[arm] - c) * n

        def closure(theta: float, arm: int = arm, distal: np.ndarray = distal) -> float:
            return float(np.sum((oracle_midpoint(geometry, arm, theta) - distal) ** 2)
                         - geometry.l ** 2)

        # Fine enough to separate the two roots of an arm 1e-3 rad from full reach.
        grid = np.linspace(0.0, 2.0 * math.pi, 20001)
        u, base, _ = oracle_hinges(geometry)
        along = (base[arm] + geometry.l * (-np.cos(grid)[:, None] * u[arm]
                                           + np.sin(grid)[:, None] * [0.0, 0.0, 1.0]))
        values = np.sum((along - distal) ** 2, axis=1) - geometry.l ** 2
        roots = [brentq(closure, grid[k], grid[k + 1], xtol=1e-15, rtol=1e-15)
                 for k in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)]
        if not roots:
            return None
        # "Farther from the z axis (larger -cos theta_i)": the signed radial coordinate
        # r - l cos theta of the midpoint along u_i (a midpoint past the axis is not
        # farther out).
        result.append(max(roots, key=lambda x: -math.cos(x)))
    return np.array(result)


reachable_poses = st.tuples(st.floats(0.0, 1.0), st.floats(-math.pi, math.pi),
                            st.floats(0.05, 0.11))


@ORACLE
@given(reachable_poses)
def test_inverse_kinematics_equals_a_numerical_loop_closure_solve(pose):
    tilt, azimuth, plunge = pose
    oracle = oracle_knee_out_angles(GEOMETRY, tilt, azimuth, plunge)
    ik = kin.base_angles_from_pointing(GEOMETRY, [tilt, azimuth, plunge])
    if oracle is None:
        assert not bool(ik.reachable)
        return
    # Well away from full reach (where the two roots merge) the knee-out root is unique.
    assume(np.all(ik.reach_margin > 1e-3))
    np.testing.assert_allclose(ik.base_angles, np.mod(oracle, 2.0 * math.pi), rtol=0,
                               atol=ORACLE_TOL)


def test_the_oracle_covers_the_workspace():
    """Most of the drawn poses are solved (the property test does not pass on rejects)."""
    rng = np.random.default_rng(11)
    poses = np.column_stack([rng.uniform(0.0, 1.0, 40), rng.uniform(-math.pi, math.pi, 40),
                             rng.uniform(0.05, 0.11, 40)])
    solved = sum(oracle_knee_out_angles(GEOMETRY, *pose) is not None for pose in poses)
    assert solved >= 30


@ORACLE
@given(st.tuples(angles, angles, angles))
def test_midpoints_equal_the_conventions_formula(theta):
    fk = kin.forward_kinematics(GEOMETRY, theta)
    expected = np.array([oracle_midpoint(GEOMETRY, arm, theta[arm]) for arm in range(3)])
    np.testing.assert_allclose(kin.midpoints(GEOMETRY, theta), expected, rtol=0, atol=1e-15)
    if bool(fk.valid):
        np.testing.assert_allclose(fk.midpoints, expected, rtol=0, atol=1e-15)


def oracle_phi(geometry: kin.Geometry, arm: int, theta: np.ndarray, plunge: float,
               distal: np.ndarray) -> float:
    """φ of the distal hinge ``distal`` of arm ``arm`` on the circle K, found numerically.

    K is the intersection of the sphere of radius l about M_k and the sphere of radius
    d = sqrt(p^2 + r^2) about C: subtracting the two sphere equations gives K's plane;
    its centre q is C's projection on that plane. φ = 0 is the point of K farthest from
    B_k (a bounded scalar maximisation), and the second axis is t_k.
    """
    u, hinges, axes = oracle_hinges(geometry)
    r = geometry.b / math.sqrt(3.0)
    centre = np.array([0.0, 0.0, plunge])
    midpoint = oracle_midpoint(geometry, arm, float(theta[arm]))
    d2, l2 = plunge ** 2 + r ** 2, geometry.l ** 2
    # |x - M|^2 - l^2 = |x - C|^2 - d^2  <=>  2 (C - M).x = l^2 - d^2 + |C|^2 - |M|^2
    normal = 2.0 * (centre - midpoint)
    offset = l2 - d2 + centre @ centre - midpoint @ midpoint
    q = centre - (normal @ centre - offset) / (normal @ normal) * normal
    rho = math.sqrt(d2 - np.sum((q - centre) ** 2))
    e2 = axes[arm]
    e1_guess = np.cross(e2, normal / np.linalg.norm(normal))

    def point(angle: float) -> np.ndarray:
        return q + rho * (math.cos(angle) * e1_guess + math.sin(angle) * e2)

    # The point of a circle farthest from a point lies opposite that point's projection
    # on the circle's plane, seen from the centre; a bounded search over the circle
    # confirms it (its maximiser is only sqrt(eps)-accurate, so it is not used directly).
    unit_normal = normal / np.linalg.norm(normal)
    toward = hinges[arm] - q
    toward -= (toward @ unit_normal) * unit_normal
    e1 = -toward / np.linalg.norm(toward)
    best = minimize_scalar(lambda x: -np.linalg.norm(point(x) - hinges[arm]),
                           bounds=(-math.pi, math.pi), method='bounded',
                           options={'xatol': 1e-12})
    assert np.linalg.norm(q + rho * e1 - hinges[arm]) >= -best.fun - 1e-12
    offset_vector = distal - q
    return math.atan2(offset_vector @ e2, offset_vector @ e1)


@ORACLE
@given(st.tuples(angles, angles, angles), st.sampled_from([1, 2, 3]))
def test_tpp_equals_a_numerical_construction_of_the_circle(theta, arm):
    theta = np.array(theta)
    fk = kin.forward_kinematics(GEOMETRY, theta)
    assume(bool(fk.valid) and np.all(kin.reach_margin(GEOMETRY, theta) > 1e-3))
    tpp = kin.tpp_from_base_angles(GEOMETRY, theta, arm)
    assume(int(tpp.degeneracy) == 0 and abs(float(tpp.tpp[2])) < math.pi - 1e-6)
    plunge = float(fk.plunge)
    distal = np.asarray(fk.distal_hinges)[arm - 1]
    # D_k lies on both spheres of K ...
    midpoint = oracle_midpoint(GEOMETRY, arm - 1, float(theta[arm - 1]))
    r = GEOMETRY.b / math.sqrt(3.0)
    assert np.linalg.norm(distal - midpoint) == pytest.approx(GEOMETRY.l, abs=1e-12)
    assert np.linalg.norm(distal - [0.0, 0.0, plunge]) == pytest.approx(
        math.hypot(plunge, r), abs=1e-12)
    # ... and its angle there is the core's phi; theta and p are theta_k and the plunge.
    phi = oracle_phi(GEOMETRY, arm - 1, theta, plunge, distal)
    np.testing.assert_allclose(tpp.tpp, [theta[arm - 1], plunge, phi], rtol=0, atol=1e-8)
    # The inverse scheme lands on the same base angles (one of its configurations).
    configurations = kin.base_angles_from_tpp(GEOMETRY, [theta[arm - 1], plunge, phi], arm)
    found = np.nanmin(np.max(np.abs(configurations.base_angles - theta), axis=-1))
    assert found < 1e-7
