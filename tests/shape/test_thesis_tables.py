"""The thesis's Table 3 on its synthetic configuration 2: AKF and PF within 2 px, KF lags."""

from __future__ import annotations

import numpy as np
import pytest

from uscal.shape.cmm import hausdorff
from uscal.shape.segmentation import SegmentationOptions
from uscal.shape.tracking import track_images
from uscal.simulate.catheter import THESIS_INSERTION_PX, thesis_configuration, thesis_noise


@pytest.fixture(scope="module")
def configuration_2():
    cfg = thesis_configuration(2)
    return cfg, thesis_noise(cfg.images, seed=2)


@pytest.mark.parametrize(("method", "smooth", "limit_px"), [("akf", False, 2.0),
                                                             ("akf", True, 2.0),
                                                             ("pf", False, 2.0)])
def test_adaptive_and_particle_filters_within_2_px(configuration_2, method, smooth, limit_px):
    cfg, noisy = configuration_2
    seg = SegmentationOptions(threshold=0.5, gate_px=None)
    track = track_images(noisy, method=method, segmentation=seg, initial_px=THESIS_INSERTION_PX,
                         smooth=smooth)
    assert (track.status == "measured").all()
    # the measurement noise: blob centroids after blur, speckle and Gaussian noise (about 1 px)
    assert hausdorff(track.positions_px, cfg.centres_px) < limit_px
    rmse = np.sqrt(np.mean(np.sum((track.positions_px - cfg.centres_px) ** 2, axis=1)))
    assert rmse < 1.0


def test_the_thesis_kf_lags_on_the_curve(configuration_2):
    cfg, noisy = configuration_2
    seg = SegmentationOptions(threshold=0.5, gate_px=None)
    track = track_images(noisy, method="kf", segmentation=seg, initial_px=THESIS_INSERTION_PX)
    err = np.linalg.norm(track.positions_px - cfg.centres_px, axis=1)
    assert err[:190].max() < 2.0  # straight part: fine
    assert hausdorff(track.positions_px, cfg.centres_px) > 20.0  # curve: far behind
