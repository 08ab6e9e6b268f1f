"""Closed-form rigid registration (Horn / Besl-McKay unit quaternions)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.rigid import (
    _quaternion_from_cross_covariance,
    quaternion_to_matrix,
    register_rigid,
)


def _apply(t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ t[:3, :3].T + t[:3, 3]


def _rotation_angle_deg(r: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(r).magnitude()))


@pytest.mark.parametrize("n", [3, 4, 8, 50])
def test_exact_recovery_generic_transform(n, rng, random_rigid):
    truth = random_rigid()
    source = rng.uniform(-60, 60, (n, 3))
    reg = register_rigid(source, _apply(truth, source))
    np.testing.assert_allclose(reg.source_to_target, truth, atol=1e-9)
    assert reg.rms_mm < 1e-9 and reg.max_mm < 1e-9
    assert np.linalg.det(reg.rotation) == pytest.approx(1.0, abs=1e-12)
    assert reg.residuals_mm.shape == (n,)


def test_coplanar_points_are_enough(rng, random_rigid):
    # the thesis's target points all have z = 0 (image plane)
    truth = random_rigid()
    source = np.c_[rng.uniform(0, 50, (10, 2)), np.zeros(10)]
    reg = register_rigid(source, _apply(truth, source))
    np.testing.assert_allclose(reg.source_to_target, truth, atol=1e-9)


def test_matches_independent_kabsch_with_noise(rng, random_rigid):
    truth = random_rigid()
    source = rng.uniform(-50, 50, (30, 3))
    target = _apply(truth, source) + rng.normal(0, 0.5, source.shape)
    weights = rng.uniform(0.2, 2.0, 30)
    reg = register_rigid(source, target, weights=weights)
    w = weights / weights.sum()
    mu_s, mu_t = w @ source, w @ target
    rot, _ = Rotation.align_vectors(target - mu_t, source - mu_s, weights=w)
    np.testing.assert_allclose(reg.rotation, rot.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(reg.translation_mm, mu_t - rot.as_matrix() @ mu_s, atol=1e-7)


def test_noise_statistics(rng, random_rigid):
    # isotropic noise sigma per coordinate on the target; 3N - 6 residual degrees of freedom
    sigma, n = 0.25, 400
    truth = random_rigid()
    source = rng.uniform(-50, 50, (n, 3))
    target = _apply(truth, source) + rng.normal(0, sigma, (n, 3))
    reg = register_rigid(source, target)
    expected = 3 * sigma**2 * (n - 2) / n
    # chi-square with 3N-6 dof: relative sd sqrt(2 / 1194) = 4 %; allow 4 sd
    assert reg.mean_squared_mm2 == pytest.approx(expected, rel=0.16)
    assert reg.rms_mm == pytest.approx(np.sqrt(reg.mean_squared_mm2))
    # rotation error ~ sigma / (spread sqrt(N)) = 0.25 / (29 * 20) rad ~ 0.025 deg
    err = reg.rotation @ truth[:3, :3].T
    assert _rotation_angle_deg(err) < 0.1
    # translation error ~ sigma / sqrt(N) at the centroid, plus rotation lever arm
    centroid = source.mean(axis=0)
    moved = _apply(reg.source_to_target, centroid[None])[0] - _apply(truth, centroid[None])[0]
    assert np.linalg.norm(moved) < 5 * sigma * np.sqrt(3 / n)


def test_reflection_is_never_returned(rng):
    source = rng.uniform(-50, 50, (12, 3))
    mirrored = source * np.array([1.0, 1.0, -1.0])
    reg = register_rigid(source, mirrored)
    assert np.linalg.det(reg.rotation) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(reg.rotation.T @ reg.rotation, np.eye(3), atol=1e-12)
    assert reg.rms_mm > 1.0  # a mirror image cannot be fitted by a rotation


def test_reproduces_thesis_quaternion_and_rotation():
    # seed thesis: cross-covariance after eq. 4.16, quaternion and R after eq. 4.19
    s = np.array([[-56.2376, -1.5682, 0.0], [-126.6650, 8.0770, 0.0], [1.6400, -62.8150, 0.0]])
    q, _ = _quaternion_from_cross_covariance(s)
    np.testing.assert_allclose(q, [0.3776, 0.3915, -0.6198, 0.5656], atol=1e-4)
    r_thesis = np.array(
        [[-0.4082, -0.9125, -0.0252], [-0.0581, 0.0535, -0.9969], [0.9110, -0.4055, -0.0749]]
    )
    np.testing.assert_allclose(quaternion_to_matrix(q), r_thesis, atol=1e-4)


def test_quaternion_matches_scipy(rng):
    rot = Rotation.random(random_state=rng)
    x, y, z, w = rot.as_quat()
    np.testing.assert_allclose(quaternion_to_matrix([w, x, y, z]), rot.as_matrix(), atol=1e-12)


def test_zero_weight_excludes_an_outlier(rng, random_rigid):
    truth = random_rigid()
    source = rng.uniform(-50, 50, (6, 3))
    target = _apply(truth, source)
    target[2] += [0.0, 8.0, 0.0]
    weights = np.ones(6)
    weights[2] = 0.0
    reg = register_rigid(source, target, weights=weights)
    np.testing.assert_allclose(reg.source_to_target, truth, atol=1e-9)
    assert reg.residuals_mm[2] == pytest.approx(8.0, abs=1e-9)
    assert reg.max_mm < 1e-9  # max over the points that were fitted


def test_mean_and_dict(rng, random_rigid):
    truth = random_rigid()
    source = rng.uniform(-50, 50, (8, 3))
    target = _apply(truth, source) + rng.normal(0, 0.3, (8, 3))
    reg = register_rigid(source, target)
    assert reg.mean_mm == pytest.approx(reg.residuals_mm.mean())
    d = reg.to_dict()
    assert np.array(d["source_to_target"]).shape == (4, 4)
    np.testing.assert_allclose(reg.apply(source), _apply(reg.source_to_target, source))


@settings(deadline=None, max_examples=30)
@given(
    angles=st.lists(st.floats(-180, 180), min_size=3, max_size=3),
    shift=st.lists(st.floats(-500, 500), min_size=3, max_size=3),
    seed=st.integers(0, 2**31),
)
def test_equivariance_under_a_change_of_target_frame(angles, shift, seed):
    local = np.random.default_rng(seed)
    source = local.uniform(-50, 50, (7, 3))
    target = source @ Rotation.random(random_state=local).as_matrix().T + local.normal(0, 1, (7, 3))
    change = np.eye(4)
    change[:3, :3] = Rotation.from_euler("zyx", angles, degrees=True).as_matrix()
    change[:3, 3] = shift
    base = register_rigid(source, target)
    moved = register_rigid(source, _apply(change, target))
    np.testing.assert_allclose(moved.source_to_target, change @ base.source_to_target, atol=1e-7)
    np.testing.assert_allclose(moved.residuals_mm, base.residuals_mm, atol=1e-7)


def test_too_few_points():
    with pytest.raises(DegenerateDataError, match=r"at least 3 point pairs.*got 2"):
        register_rigid(np.eye(3)[:2], np.eye(3)[:2])


def test_collinear_points_refused(rng, random_rigid):
    line = np.outer(np.linspace(0, 100, 6), [0.3, 0.5, 0.8])
    with pytest.raises(DegenerateDataError, match=r"source points are collinear.*rank 1"):
        register_rigid(line, _apply(random_rigid(), line))
    square = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [10, 10, 0]], float)
    with pytest.raises(DegenerateDataError, match=r"target points are collinear.*rank 0"):
        register_rigid(square, np.ones((4, 3)))


def test_input_errors():
    pts = np.arange(12.0).reshape(4, 3)
    with pytest.raises(InputError, match=r"source_mm must have shape \(N, 3\), got \(4, 2\)"):
        register_rigid(pts[:, :2], pts)
    with pytest.raises(InputError, match="same shape"):
        register_rigid(pts, pts[:3])
    bad = pts.copy()
    bad[1, 1] = np.nan
    with pytest.raises(InputError, match="target_mm must be finite"):
        register_rigid(pts, bad)
    with pytest.raises(InputError, match="non-negative"):
        register_rigid(pts, pts, weights=[1, -1, 1, 1])
    with pytest.raises(InputError, match=r"weights must have shape \(4,\)"):
        register_rigid(pts, pts, weights=[1, 1])
