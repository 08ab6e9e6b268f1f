"""Closed-form ImageToProbe: PLUS's trimmed affine fit and the Besl/Horn rigid fit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.nwire.closed_form import affine_lsq, besl_fit
from uscal.calib.nwire.middle_wire import middle_wire_points
from uscal.simulate.nwire import simulate_nwire_geometry
from uscal.trackers.se3 import invert


def _image_to_probe(rng, sx=0.08, sy=0.075):
    m = np.eye(4)
    rot = Rotation.random(random_state=rng).as_matrix()
    m[:3, :3] = rot @ np.diag([sx, sy, 1.0])
    m[:3, 3] = rng.normal(0, 30, 3)
    return m


def _pairs(rng, m, n_frames=20, per_frame=3):
    uv = rng.uniform([0, 0], [800, 600], (n_frames * per_frame, 2))
    xyz = uv @ m[:3, :2].T + m[:3, 3]
    return uv, xyz, np.repeat(np.arange(n_frames), per_frame)


def test_affine_recovers_an_exact_affine_map(rng):
    m = _image_to_probe(rng)
    m[:3, 1] += 0.002 * m[:3, 0] / np.linalg.norm(m[:3, 0])  # a small shear
    uv, xyz, frames = _pairs(rng, m)
    fit = affine_lsq(uv, xyz, frames)
    np.testing.assert_allclose(fit.image_to_probe[:3, [0, 1, 3]], m[:3, [0, 1, 3]], atol=1e-9)
    assert np.linalg.norm(fit.image_to_probe[:3, 2]) == pytest.approx(1.0)
    assert fit.axes_angle_deg != pytest.approx(90.0, abs=1e-3)
    assert fit.inlier_rows.all() and not fit.frame_outlier.any()


def test_affine_trims_outliers_and_flags_their_frames(rng):
    m = _image_to_probe(rng)
    uv, xyz, frames = _pairs(rng, m, n_frames=40)
    xyz += rng.normal(0, 0.1, xyz.shape)
    bad = [5, 50, 100]
    xyz[bad] += [[4.0, 0, 0], [0, -5.0, 0], [0, 0, 6.0]]
    fit = affine_lsq(uv, xyz, frames)
    for k, row in zip(bad, (0, 1, 2), strict=True):
        assert not fit.inlier_rows[row, k]
    assert set(np.unique(frames[fit.frame_outlier])) >= set(frames[bad])
    grid = np.array([[0, 0, 0, 1], [800, 600, 0, 1], [400, 300, 0, 1.0]]).T
    err = np.linalg.norm((fit.image_to_probe @ grid - m @ grid)[:3], axis=0)
    assert err.max() < 0.15  # 0.1 mm noise on 120 equations


def test_affine_refuses_too_few_frames_and_collinear_points(rng):
    m = _image_to_probe(rng)
    uv, xyz, frames = _pairs(rng, m, n_frames=9)
    with pytest.raises(DegenerateDataError, match=r"at least 10 frames.*got 9"):
        affine_lsq(uv, xyz, frames)
    uv, xyz, frames = _pairs(rng, m, n_frames=12)
    uv[:, 1] = 2.0 * uv[:, 0] + 5.0
    xyz = uv @ m[:3, :2].T + m[:3, 3]
    with pytest.raises(DegenerateDataError, match="condition number"):
        affine_lsq(uv, xyz, frames)
    with pytest.raises(InputError, match="same length"):
        affine_lsq(uv, xyz[:-1], frames)


def test_besl_recovers_a_rigid_map_with_known_spacing(rng):
    m = _image_to_probe(rng)
    uv, xyz, _ = _pairs(rng, m, n_frames=1, per_frame=5)
    fit = besl_fit(uv, xyz, spacing_mm_per_px=[0.08, 0.075])
    np.testing.assert_allclose(fit.image_to_probe, m, atol=1e-9)
    rot = fit.image_to_probe[:3, :3] @ np.diag([1 / 0.08, 1 / 0.075, 1.0])
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    assert fit.registration.rms_mm == pytest.approx(0.0, abs=1e-9)
    # eq. 4.13's "RMSE" is a mean squared residual
    noisy = xyz + rng.normal(0, 0.3, xyz.shape)
    fit = besl_fit(uv, noisy, spacing_mm_per_px=[0.08, 0.075])
    assert fit.registration.mean_squared_mm2 == pytest.approx(fit.registration.rms_mm**2)


def test_besl_refuses_collinear_points_and_bad_spacing(rng):
    m = _image_to_probe(rng)
    uv = np.column_stack([np.linspace(0, 800, 6), np.full(6, 300.0)])
    xyz = uv @ m[:3, :2].T + m[:3, 3]
    with pytest.raises(DegenerateDataError, match=r"collinear \(condition number inf"):
        besl_fit(uv, xyz, spacing_mm_per_px=[0.08, 0.075])
    uv[0, 1] += 1e-4  # nearly collinear
    xyz = uv @ m[:3, :2].T + m[:3, 3]
    with pytest.raises(DegenerateDataError, match=r"condition number [0-9.e+]+ > 1e\+06"):
        besl_fit(uv, xyz, spacing_mm_per_px=[0.08, 0.075])
    with pytest.raises(InputError, match="spacing_mm_per_px"):
        besl_fit(uv, xyz, spacing_mm_per_px=[0.08, -1.0])


def test_closed_forms_on_a_simulated_capture(fcal20_definition):
    """Middle-wire points of an exact capture (no tracker noise, no jitter) give the truth."""
    phantom = fcal20_definition
    sim = simulate_nwire_geometry(
        phantom, n_frames=40, seed=11, tracker_noise_mm=0.0, timestamp_jitter_s=0.0
    )
    ok = sim.all_visible
    p2p = invert(sim.probe_to_reference_true[ok]) @ sim.phantom_to_reference
    mw = middle_wire_points(sim.points_px[ok], phantom)
    probe = np.einsum("fij,fkj->fki", p2p[:, :3, :3], mw.phantom_mm) + p2p[:, None, :3, 3]
    frames = np.repeat(np.arange(ok.sum()), 3)
    fit = affine_lsq(mw.image_px.reshape(-1, 2), probe.reshape(-1, 3), frames)
    np.testing.assert_allclose(fit.image_to_probe, sim.image_to_probe, atol=1e-6)
    np.testing.assert_allclose(fit.spacing_mm_per_px, sim.spacing_mm_per_px, rtol=1e-8)
    besl = besl_fit(
        mw.image_px.reshape(-1, 2), probe.reshape(-1, 3), spacing_mm_per_px=fit.spacing_mm_per_px
    )
    np.testing.assert_allclose(besl.image_to_probe, sim.image_to_probe, atol=1e-6)
