"""The unvalidated kinematics cores the planner calls equal the validated public functions.

``pointing_rows_unchecked``, ``knee_out_base_angles_unchecked``,
``singularity_measures_unchecked``, ``inspect_base_angles_scalar`` and
``knee_out_base_angles_from_tpp_scalar`` skip the input checks for speed; each is checked
here against the validating function it stands for (forward kinematics, the full IK, the
SVD of the pointing Jacobian, the full tpp solve).
"""

from __future__ import annotations

import numpy as np
import pytest

import canfield_ros.core.kinematics as kin

GEOMETRY = kin.Geometry(0.08, 0.12)
LIMITS = kin.Limits((0.35,) * 3, (3.05,) * 3, 0.036, 0.12)


def random_base_angles(count: int, seed: int = 5) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.4, 3.0, size=(count, 3))


def test_public_names_are_exported():
    for name in ("pointing_rows_unchecked", "knee_out_base_angles_unchecked", "singularity_measures_unchecked",
                 "inspect_base_angles_scalar", "knee_out_base_angles_from_tpp_scalar"):
        assert name in kin.__all__ and callable(getattr(kin, name))


def test_pointing_rows_equal_forward_kinematics():
    theta = random_base_angles(300)
    got = kin.pointing_rows_unchecked(GEOMETRY, theta)
    fk = kin.forward_kinematics(GEOMETRY, theta)
    want = np.stack([fk.tilt, fk.azimuth, fk.plunge], axis=-1)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    ok = np.isfinite(want).all(axis=-1)
    assert ok.sum() > 200
    np.testing.assert_allclose(got[ok], want[ok], rtol=0, atol=1e-12)


def test_knee_out_rows_equal_the_full_inverse_kinematics():
    rng = np.random.default_rng(9)
    poses = np.stack([rng.uniform(0.0, 1.6, 400), rng.uniform(-np.pi, np.pi, 400), rng.uniform(0.02, 0.14, 400)],
                     axis=-1)
    angles, reachable = kin.knee_out_base_angles_unchecked(GEOMETRY, poses, LIMITS)
    full = kin.base_angles_from_pointing(GEOMETRY, poses, kin.KNEE_OUT, limits=LIMITS)
    np.testing.assert_array_equal(reachable, full.reachable)
    assert 50 < reachable.sum() < 400  # both outcomes occur
    np.testing.assert_array_equal(np.isnan(angles), np.isnan(full.base_angles))
    np.testing.assert_allclose(angles[reachable], full.base_angles[reachable], rtol=0, atol=1e-12)


def test_singularity_measures_equal_reach_margin_and_the_jacobian_condition_number():
    theta = random_base_angles(200)
    pose = kin.pointing_rows_unchecked(GEOMETRY, theta)
    margin, cond = kin.singularity_measures_unchecked(GEOMETRY, theta, pose)
    assert margin.shape == (200, 3) and cond.shape == (200,)
    ok = np.isfinite(pose).all(axis=-1)
    np.testing.assert_allclose(margin[ok], kin.reach_margin(GEOMETRY, theta[ok]), atol=1e-9)
    finite = np.isfinite(cond[ok]) & (cond[ok] < 1e6)
    assert finite.sum() > 100
    np.testing.assert_allclose(cond[ok][finite], kin.condition_number(GEOMETRY, theta[ok])[finite], rtol=1e-9)
    assert np.all(np.isnan(margin[~ok])) and np.all(np.isnan(cond[~ok]))


@pytest.mark.parametrize("seed", range(3))
def test_scalar_inspection_equals_the_array_functions(seed):
    for row in random_base_angles(50, seed).tolist():
        inspected = kin.inspect_base_angles_scalar(GEOMETRY, row)
        pose = kin.pointing_from_base_angles(GEOMETRY, row)
        if inspected is None:
            continue
        got_pose, margins, matrix = inspected
        np.testing.assert_allclose(got_pose, pose, atol=1e-12)
        margin, cond = kin.singularity_measures(GEOMETRY, row, pose)
        np.testing.assert_allclose(margins, margin, atol=1e-12)
        singular = np.linalg.svd(np.array(matrix), compute_uv=False)
        assert singular[0] / singular[-1] == pytest.approx(float(cond), rel=1e-9)


@pytest.mark.parametrize("arm", [1, 2, 3])
def test_tpp_scalar_equals_the_full_tpp_solve(arm):
    rng = np.random.default_rng(arm)
    found = 0
    for _ in range(200):
        tpp = [rng.uniform(0.4, 3.0), rng.uniform(0.04, 0.115), rng.uniform(-3.0, 3.0)]
        fast = kin.knee_out_base_angles_from_tpp_scalar(GEOMETRY, tpp, arm, LIMITS)
        full = kin.base_angles_from_tpp(GEOMETRY, tpp, arm, LIMITS)
        if fast is None:
            continue  # not the regular case: the planner asks the full solve for the reason
        found += 1
        assert int(full.degeneracy) == 0 and bool(full.valid[0])
        np.testing.assert_allclose(fast, full.base_angles[0], atol=1e-12)
    assert found > 10
