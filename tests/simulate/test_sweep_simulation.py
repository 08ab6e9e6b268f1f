"""Simulations: the thesis's configurations as appendix B.1 codes them, tracked 3D sweeps."""

from __future__ import annotations

import numpy as np
import pytest
from shape_helpers import small_sweep

from uscal._errors import InputError
from uscal.shape.cmm import _Polylines
from uscal.simulate.catheter import thesis_configuration, thesis_noise


def test_thesis_configuration_1_as_coded():
    cfg = thesis_configuration(1)
    assert cfg.images.shape == (223, 231, 447)
    np.testing.assert_allclose(cfg.centres_px[:194], [[59.0, 39.0]] * 194)
    # frame 195 (MATLAB) is v = floor(40 + 1.5^1) = 41; the last has j = 1 + 0.4 * 28
    assert cfg.nominal_px[194].tolist() == [59.0, 40.0]
    assert cfg.nominal_px[-1, 1] == np.floor(40 + 1.5 ** (1 + 0.4 * 28)) - 1
    assert cfg.images[0].sum() == np.sum(np.hypot(*np.mgrid[-10:11, -10:11]) <= 10)


def test_thesis_configuration_3_runs_to_the_last_row():
    cfg = thesis_configuration(3)
    assert cfg.nominal_px[191].tolist() == [250.0, 230.0]  # v = 231 (1-based): the last row
    # the disc is cut by the border: the truth is the centroid of what is left
    assert cfg.centres_px[191, 1] < cfg.nominal_px[191, 1] - 3
    assert cfg.images[191].sum() < cfg.images[0].sum()
    with pytest.raises(InputError, match="must be 1, 2 or 3"):
        thesis_configuration(4)


def test_thesis_noise_statistics():
    clean = np.zeros((2, 231, 447))
    clean[:, 100:140, 200:260] = 1.0
    noisy = thesis_noise(clean, seed=1)
    background = noisy[:, :50, :100]
    # Gaussian noise of mean 0.2 and sd 0.1 (clipped at 0)
    assert abs(background.mean() - 0.2) < 0.01 and abs(background.std() - 0.1) < 0.01
    # false detections at the 0.5 threshold: P(N(0.2, 0.1) > 0.5) = 0.00135
    assert 0.0005 < np.mean(background > 0.5) < 0.003
    assert np.all((noisy >= 0) & (noisy <= 1))
    np.testing.assert_array_equal(noisy, thesis_noise(clean, seed=1))


def test_tracked_sweep_truth_is_consistent(sweep):
    truth, seq = sweep.truth, sweep.sequence
    n = seq.n_frames
    assert seq.images.shape == (n, 200, 240) and seq.images.dtype == np.uint8
    # the true centres map through ImageToReference onto the catheter's centreline
    p = np.einsum("nij,nj->ni", truth.image_to_reference[:, :3, :2], truth.centres_px)
    p += truth.image_to_reference[:, :3, 3]
    np.testing.assert_allclose(p, truth.points_mm, atol=1e-9)
    d, _ = _Polylines([truth.centreline_mm]).distance(truth.points_mm)
    assert d.max() < 1e-6
    # the recorded poses compose to ImageToReference through the calibration (lag 0)
    p2r = np.linalg.inv(seq.transforms["ReferenceToTracker"]) @ seq.transforms["ProbeToTracker"]
    np.testing.assert_allclose(p2r @ truth.image_to_probe, truth.image_to_reference, atol=1e-9)
    # the cross-section is drawn where the truth says
    k = n // 2
    u, v = np.rint(truth.centres_px[k]).astype(int)
    assert seq.images[k, v, u] > 180


def test_tracked_sweep_lag_dropouts_distractors():
    sim = small_sweep(tracker_lag_s=0.04, dropout_rate=0.1, distractor_rate=0.1, seed=2)
    truth, seq = sim.truth, sim.sequence
    assert len(truth.dropout_frames) >= 4 and len(truth.distractor_frames) >= 4
    assert truth.dropout_frames.min() >= 3
    # frame k stores the pose of t_k - lag: with a 40 ms lag at 25 Hz, frame k + 1 holds frame k's
    p2r = np.linalg.inv(seq.transforms["ReferenceToTracker"]) @ seq.transforms["ProbeToTracker"]
    np.testing.assert_allclose(p2r[11] @ truth.image_to_probe, truth.image_to_reference[10],
                               atol=1e-6)
    k = int(truth.dropout_frames[0])
    u, v = np.rint(truth.centres_px[k]).astype(int)
    assert seq.images[k, v, u] < 100
