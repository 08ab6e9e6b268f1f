"""Cross-section measurement: centroid, equivalent ellipse/rectangle, gating, no measurement."""

from __future__ import annotations

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.shape.segmentation import SegmentationOptions, measure_cross_section


def disc(shape, centre, radius, value=200):
    img = np.zeros(shape, np.uint8)
    vv, uu = np.mgrid[: shape[0], : shape[1]]
    img[(uu - centre[0]) ** 2 + (vv - centre[1]) ** 2 <= radius**2] = value
    return img


def test_centroid_of_a_symmetric_disc_is_exact():
    cs = measure_cross_section(disc((100, 120), (40, 55), 8))
    np.testing.assert_allclose(cs.centre_px, [40, 55], atol=1e-9)
    # equivalent ellipse of a digital disc: diameters 2 r within a pixel
    np.testing.assert_allclose(cs.axes_px, [16.0, 16.0], atol=0.6)
    assert cs.contour_px.shape[1] == 2 and len(cs.contour_px) > 20


def test_equivalent_ellipse_and_rectangle_of_a_rectangle():
    img = np.zeros((80, 80), np.uint8)
    img[20:30, 10:50] = 255  # 40 x 10 px; no opening (it rounds the corners)
    cs = measure_cross_section(img, SegmentationOptions(open_radius_px=0))
    np.testing.assert_allclose(cs.rectangle_sides_px, [40.0, 10.0], atol=1e-6)
    np.testing.assert_allclose(cs.centre_px, [29.5, 24.5])
    assert abs(np.sin(cs.angle_rad)) < 1e-9


def test_largest_blob_wins_without_a_gate_and_the_gate_rejects_it():
    img = np.maximum(disc((120, 160), (30, 30), 6), disc((120, 160), (120, 80), 14))
    assert np.allclose(measure_cross_section(img, SegmentationOptions(gate_px=None)).centre_px,
                       [120, 80])
    near = measure_cross_section(img, SegmentationOptions(gate_px=20), prediction_px=(33, 28))
    np.testing.assert_allclose(near.centre_px, [30, 30])


def test_no_measurement_when_nothing_plausible():
    img = np.zeros((50, 50), np.uint8)
    assert measure_cross_section(img) is None
    img[10, 10] = 255  # one bright speck: removed by the opening
    assert measure_cross_section(img) is None
    far = disc((100, 100), (80, 80), 6)
    gated = SegmentationOptions(gate_px=10)
    assert measure_cross_section(far, gated, prediction_px=(20, 20)) is None
    small = SegmentationOptions(max_area_px=50.0)
    assert measure_cross_section(disc((60, 60), (30, 30), 8), small) is None


def test_otsu_and_float_images():
    rng = np.random.default_rng(3)
    img = disc((90, 90), (45, 40), 10, value=180).astype(float) + rng.normal(20, 5, (90, 90))
    img = np.clip(img, 0, 255)
    cs = measure_cross_section(img.astype(np.uint8), SegmentationOptions(threshold="otsu"))
    np.testing.assert_allclose(cs.centre_px, [45, 40], atol=0.3)
    cs = measure_cross_section(img / 255.0, SegmentationOptions(threshold=0.5))
    np.testing.assert_allclose(cs.centre_px, [45, 40], atol=0.3)


def test_bad_options():
    with pytest.raises(InputError, match="threshold must be a number or 'otsu'"):
        SegmentationOptions(threshold="median")
    with pytest.raises(InputError, match="gate_px must be > 0"):
        SegmentationOptions(gate_px=0)
    with pytest.raises(InputError, match=r"image must have shape \(H, W\)"):
        measure_cross_section(np.zeros((2, 3, 4)))


def test_the_window_around_the_prediction_gives_the_whole_image_answer():
    rng = np.random.default_rng(8)
    img = np.clip(disc((300, 400), (210, 150), 12).astype(float) + rng.normal(30, 15, (300, 400)),
                  0, 255).astype(np.uint8)
    # a long bright band through the gate: it reaches beyond the window (2 x gate)
    img[170:176, 20:380] = 220
    whole = measure_cross_section(img, SegmentationOptions(gate_px=None))
    window = measure_cross_section(img, SegmentationOptions(gate_px=30), prediction_px=(200, 150))
    np.testing.assert_allclose(window.centre_px, whole.centre_px)
    assert window.area_px == whole.area_px  # the band, measured on the whole image
    small = measure_cross_section(img, SegmentationOptions(gate_px=30, max_area_px=1000),
                                  prediction_px=(205, 155))
    np.testing.assert_allclose(small.centre_px, [210, 150], atol=0.1)


def test_a_larger_blob_at_the_edge_of_the_gate_does_not_win():
    img = np.maximum(disc((200, 200), (100, 100), 8), disc((200, 200), (100, 135), 12))
    opts = SegmentationOptions(gate_px=40)
    # 2.25 times the area, 35 px away: weight exp(-0.5 (35 / 20)^2) = 0.22
    cs = measure_cross_section(img, opts, prediction_px=(101, 99))
    np.testing.assert_allclose(cs.centre_px, [100, 100])
    # halfway between them, the larger one wins
    cs = measure_cross_section(img, opts, prediction_px=(100, 118))
    np.testing.assert_allclose(cs.centre_px, [100, 135])
