"""Workspace: nominal plunge intervals, reduced workspace with a stuck motor, (p, phi)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canfield_ros.core import kinematics as kin
from canfield_ros.core import workspace as ws

GEOMETRY = kin.Geometry(0.08, 0.12)
LIMITS = kin.Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)
PROPERTY = settings(derandomize=True, max_examples=150, deadline=None)


def test_grid_solid_angle_covers_the_hemisphere():
    grid = ws.direction_grid(45, 90)
    assert grid.solid_angle.sum() == pytest.approx(2 * math.pi, rel=1e-12)
    np.testing.assert_allclose(np.linalg.norm(grid.directions, axis=-1), 1.0)


@PROPERTY
@given(tilt=st.floats(0.0, 1.5), azimuth=st.floats(-math.pi, math.pi))
def test_plunge_interval_ends_are_the_reachability_edges(tilt, azimuth):
    lower, upper = ws.plunge_interval(GEOMETRY, LIMITS, tilt, azimuth)
    if np.isnan(lower):
        samples = np.linspace(LIMITS.plunge_lower, LIMITS.plunge_upper, 200)
        pose = np.column_stack([np.full(200, tilt), np.full(200, azimuth), samples])
        assert not kin.base_angles_from_pointing(GEOMETRY, pose, limits=LIMITS).reachable.any()
        return
    inside = np.linspace(lower, upper, 25)
    pose = np.column_stack([np.full(25, tilt), np.full(25, azimuth), inside])
    # Ends sit exactly on a limit: nudge them in by round-off.
    pose[0, 2] += 1e-12
    pose[-1, 2] -= 1e-12
    assert kin.base_angles_from_pointing(GEOMETRY, pose, limits=LIMITS).reachable.all()
    outside = np.array([[tilt, azimuth, lower - 1e-6], [tilt, azimuth, upper + 1e-6]])
    assert not kin.base_angles_from_pointing(GEOMETRY, outside, limits=LIMITS).reachable.any()


@pytest.mark.parametrize("motor", [1, 2, 3])
@pytest.mark.parametrize("stuck_deg", [80, 100, 120, 140, 160])
def test_reduced_workspace_poses_are_consistent(motor, stuck_deg):
    stuck = math.radians(stuck_deg)
    grid = ws.direction_grid(30, 72)
    reduced = ws.reduced_workspace(GEOMETRY, LIMITS, motor, stuck, grid)
    nominal = ws.nominal_workspace(GEOMETRY, LIMITS, grid)
    assert 0.0 < reduced.reachable_fraction < nominal.reachable_fraction <= 1.0
    assert not np.any(reduced.reachable & ~nominal.reachable)  # a subset of the nominal
    tilt, azimuth = grid.tilt_azimuth
    ok = reduced.reachable
    theta = reduced.base_angles[ok]
    np.testing.assert_allclose(theta[:, motor - 1], stuck)
    back = kin.pointing_from_base_angles(GEOMETRY, theta)
    np.testing.assert_allclose(back[:, 0], tilt[ok], atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back[:, 1] - azimuth[ok]))), 0.0, atol=1e-11)
    np.testing.assert_allclose(back[:, 2], reduced.plunge[ok], atol=1e-12)
    healthy = [i for i in range(3) if i != motor - 1]
    assert np.all(theta[:, healthy] >= LIMITS.lower[healthy])
    assert np.all(theta[:, healthy] <= LIMITS.upper[healthy])
    fk = kin.forward_kinematics(GEOMETRY, theta)
    np.testing.assert_allclose(fk.distal_center, reduced.distal_center[ok], atol=1e-12)
    # Boundary cells are reachable; interior cells have four reachable neighbours.
    assert np.all(reduced.reachable[reduced.boundary])
    assert reduced.boundary.sum() < ok.sum()


def test_reduced_workspace_unreachable_directions_have_a_reason():
    solved = ws.pointing_with_stuck_motor(GEOMETRY, LIMITS, 2, math.radians(120),
                                          np.linspace(0, 1.5, 40), 2.5)
    assert (~solved.reachable).any()
    assert np.all(solved.failure[~solved.reachable].max(axis=-1) > 0)
    assert np.all(np.isnan(solved.base_angles[~solved.reachable]))


def test_nearest_reachable_direction():
    stuck = math.radians(120)
    inside = kin.direction_from_tilt_azimuth(0.1, 2.0)
    found, error = ws.nearest_reachable_direction(GEOMETRY, LIMITS, 1, stuck, inside)
    assert error == 0.0
    np.testing.assert_allclose(found, inside)
    request = np.array([1.0, 0.0, 0.2])
    found, error = ws.nearest_reachable_direction(GEOMETRY, LIMITS, 1, stuck, request)
    assert error > 0.1
    tilt, azimuth = kin.tilt_azimuth_from_direction(found)
    assert bool(ws.pointing_with_stuck_motor(GEOMETRY, LIMITS, 1, stuck, tilt, azimuth).reachable)
    grid = ws.direction_grid(90, 360)
    reduced = ws.reduced_workspace(GEOMETRY, LIMITS, 1, stuck, grid)
    unit = request / np.linalg.norm(request)
    angles = np.arccos(np.clip(grid.directions[reduced.reachable] @ unit, -1, 1))
    assert error <= angles.min() + 1e-6  # no reachable grid point is closer


@pytest.mark.parametrize("theta_deg", [90, 120, 150])
def test_phi_intervals_match_sampled_feasibility(theta_deg):
    region = ws.tpp_feasible_region(GEOMETRY, LIMITS, math.radians(theta_deg), 1, 20, 1440)
    assert region.feasible.any()
    for row, intervals in enumerate(region.intervals):
        inside = np.zeros(region.phi.size, dtype=bool)
        for low, high in intervals:
            assert low < high
            inside |= (region.phi >= low) & (region.phi <= high)
        np.testing.assert_array_equal(inside, region.feasible[row])


def test_tpp_region_is_the_reduced_workspace_in_the_papers_terms():
    stuck = math.radians(110)
    region = ws.tpp_feasible_region(GEOMETRY, LIMITS, stuck, 3, 15, 90)
    pose = region.pointing[region.feasible]
    assert pose.shape[0] > 20
    solved = ws.pointing_with_stuck_motor(GEOMETRY, LIMITS, 3, stuck, pose[:, 0], pose[:, 1])
    assert solved.reachable.all()
    np.testing.assert_allclose(solved.plunge, pose[:, 2], atol=1e-12)


def test_workspace_bad_input():
    with pytest.raises(ValueError, match="stuck_motor"):
        ws.reduced_workspace(GEOMETRY, LIMITS, 0, 1.0)
    with pytest.raises(ValueError, match="stuck_angle"):
        ws.reduced_workspace(GEOMETRY, LIMITS, 1, math.nan)
    with pytest.raises(ValueError, match="tilt_samples"):
        ws.direction_grid(0, 10)
    with pytest.raises(ValueError, match="tilt"):
        ws.plunge_interval(GEOMETRY, LIMITS, -0.1, 0.0)


def test_azimuth_extent_is_the_smallest_covering_arc():
    cell = 2.0 * np.pi / 360
    assert ws.azimuth_extent(np.array([]), cell) is None
    start, end = ws.azimuth_extent(np.array([3.0, -3.0, 3.1]), cell)  # across +-pi
    assert start == pytest.approx(3.0) and end == pytest.approx(-3.0)
    start, end = ws.azimuth_extent(np.array([0.1, 0.5, 0.3]), cell)
    assert (start, end) == (pytest.approx(0.1), pytest.approx(0.5))
    full = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    assert ws.azimuth_extent(full, cell) == (-np.pi, np.pi)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 2.5), st.floats(-np.pi, np.pi), st.integers(1, 3), st.floats(0.4, 2.8))
def test_public_kinematics_helpers_agree_with_the_mechanism(tilt, azimuth, arm, theta):
    """mirror_normal bisects a and z; arm_sine's angle puts M_i on the mirror plane;
    arm_circle's points lie at l from M_k and at d from C."""
    geometry = kin.Geometry(b=0.08, l=0.12)
    normal = kin.mirror_normal(np.array(tilt), np.array(azimuth))
    bisector = kin.direction_from_tilt_azimuth(tilt, azimuth) + np.array([0.0, 0.0, 1.0])
    assert np.allclose(normal, bisector / np.linalg.norm(bisector), atol=1e-12)
    offset = np.array(0.5 * 0.07 * normal[2])  # plane through plunge n / 2, plunge 0.07
    delta, sine = kin.arm_sine(geometry, normal, offset)
    for i in np.flatnonzero(np.abs(sine) <= 1.0):
        angle = delta[i] + np.arcsin(sine[i])
        mid = kin.midpoints(geometry, np.full(3, angle))[i]
        assert normal @ mid == pytest.approx(float(offset), abs=1e-12)
    plunge = np.array(0.07)
    circle = kin.arm_circle(geometry, arm - 1, np.array(theta), plunge)
    mid = kin.midpoints(geometry, np.full(3, theta))[arm - 1]
    for phi in (0.0, 1.0, 4.0):
        point = circle.center + circle.radius * (np.cos(phi) * circle.e1 + np.sin(phi) * circle.e2)
        if circle.degeneracy == 0:
            assert np.linalg.norm(point - mid) == pytest.approx(geometry.l, abs=1e-9)
            assert np.linalg.norm(point - [0, 0, plunge]) == pytest.approx(
                math.hypot(float(plunge), geometry.r), abs=1e-9)
