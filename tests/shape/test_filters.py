"""KF / AKF / PF / RTS on numpy arrays: forward-model tests with seeded noise."""

from __future__ import annotations

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.shape.filters import (
    AdaptiveKalmanFilter,
    KalmanFilter,
    ParticleFilter,
    regularize_covariance,
    rts_smooth,
    transition_matrix,
)
from uscal.shape.segmentation import measure_cross_section


def noisy_path(rng, n=200, sd=1.0, curve=False):
    k = np.arange(n, dtype=float)
    truth = np.c_[60 + 0.5 * k, 40 + (0.03 * k**2 if curve else 0.2 * k)]
    return truth, truth + rng.normal(0, sd, truth.shape)


def test_thesis_defaults_and_the_regularised_measurement_noise():
    kf = KalmanFilter()
    np.testing.assert_allclose(kf.measurement_noise, [[2.5, 1.5], [1.5, 2.5]])
    assert np.all(np.linalg.eigvalsh(kf.measurement_noise) > 0)
    np.testing.assert_allclose(kf.initial_process_noise, 0.01 * np.eye(4))
    np.testing.assert_allclose(kf.transition, transition_matrix(0.04))
    lifted = regularize_covariance([[2, 2], [2, 2]], 0.5)
    np.testing.assert_allclose(lifted, [[2.25, 1.75], [1.75, 2.25]])


def test_kf_reduces_noise_on_a_straight_path(rng):
    truth, meas = noisy_path(rng)
    track = KalmanFilter(process_noise=np.diag([0.01, 0.01, 1.0, 1.0]),
                         measurement_noise=np.eye(2), initial_px=truth[0]).run(list(meas))
    err = np.linalg.norm(track.positions_px - truth, axis=1)[50:]
    raw = np.linalg.norm(meas - truth, axis=1)[50:]
    assert np.sqrt(np.mean(err**2)) < 0.6 * np.sqrt(np.mean(raw**2))
    assert track.measured.all()
    # covariances stay symmetric positive definite (Joseph form)
    assert np.all(np.linalg.eigvalsh(track.covariances) > 0)


def test_missing_measurements_keep_the_prediction(rng):
    truth, meas = noisy_path(rng, n=40, sd=0.1)
    ms = [tuple(m) for m in meas]
    ms[20] = None
    kf = KalmanFilter(process_noise=0.1 * np.eye(4), measurement_noise=0.01 * np.eye(2))
    track = kf.run(ms)
    assert not track.measured[20] and track.measured[21]
    np.testing.assert_allclose(track.means[20], track.prior_means[20])
    assert np.linalg.norm(track.positions_px[20] - truth[20]) < 1.0
    assert track.covariances[20, 0, 0] > track.covariances[19, 0, 0]


def test_akf_follows_a_curve_that_the_thesis_kf_lags_on(rng):
    truth, meas = noisy_path(rng, n=150, sd=0.5, curve=True)
    kf = KalmanFilter(initial_px=truth[0]).run(list(meas))
    akf = AdaptiveKalmanFilter(initial_px=truth[0]).run(list(meas))
    e_kf = np.linalg.norm(kf.positions_px - truth, axis=1)
    e_akf = np.linalg.norm(akf.positions_px - truth, axis=1)
    assert e_kf.max() > 5.0  # Sigma_p = 0.01 I: the KF trusts its straight-line model
    assert e_akf.max() < 2.0
    # the estimated process noise is positive semi-definite and adapted
    assert np.all(np.linalg.eigvalsh(akf.process_noise) >= -1e-9)
    assert not np.allclose(akf.process_noise[-1], akf.process_noise[0])


def test_akf_window_fills_before_estimation(rng):
    meas = np.cumsum(rng.normal(0, 20.0, (12, 2)), axis=0)  # jumps far beyond Sigma_p
    akf = AdaptiveKalmanFilter(window=5)
    q0 = akf.process_noise.copy()
    for m in meas[:5]:
        akf.step(m)
    assert akf.n_samples == 4  # the first measurement starts the filter: no sample
    np.testing.assert_array_equal(akf.process_noise, q0)
    akf.step(meas[5])
    assert akf.n_samples == 5
    assert akf.process_noise[0, 0] > 10 * q0[0, 0]
    akf.step(None)  # a frame without a measurement adds no sample
    assert akf.n_samples == 5
    with pytest.raises(InputError, match="window must be an integer >= 2"):
        AdaptiveKalmanFilter(window=1)


def test_rts_smoother_beats_the_filter(rng):
    truth, meas = noisy_path(rng, sd=1.0)
    track = KalmanFilter(process_noise=np.diag([0.01, 0.01, 1.0, 1.0]),
                         measurement_noise=np.eye(2)).run(list(meas))
    smooth = rts_smooth(track)
    e_f = np.linalg.norm(track.positions_px - truth, axis=1)[20:]
    e_s = np.linalg.norm(smooth.positions_px - truth, axis=1)[20:]
    assert np.sqrt(np.mean(e_s**2)) < 0.8 * np.sqrt(np.mean(e_f**2))
    assert smooth.method == "kf+rts"
    np.testing.assert_allclose(smooth.means[-1], track.means[-1])


def moving_disc_images(n=40):
    images, centres = [], []
    vv, uu = np.mgrid[:120, :160]
    for k in range(n):
        c = (40 + 1.5 * k, 50 + 0.02 * k**2)
        centres.append(c)
        images.append(np.where((uu - c[0]) ** 2 + (vv - c[1]) ** 2 <= 64, 200, 10).astype(np.uint8))
    return np.array(images), np.array(centres)


def test_particle_filter_tracks_a_moving_disc_and_is_reproducible():
    images, centres = moving_disc_images()
    ms = [measure_cross_section(img) for img in images]
    a = ParticleFilter(seed=5).run(ms)
    b = ParticleFilter(seed=5).run(ms)
    np.testing.assert_array_equal(a.means, b.means)
    err = np.linalg.norm(a.positions_px - centres, axis=1)
    assert err.max() < 1.0  # ellipse through contour points of a digital disc
    pf = ParticleFilter(seed=1)
    pf.step(ms[0])
    assert pf.particles.shape == (400, 4)
    with pytest.raises(InputError, match="needs cross-sections with contour_px"):
        pf.step((10.0, 20.0))
    with pytest.raises(InputError, match="applies to kf and akf"):
        rts_smooth(a)
