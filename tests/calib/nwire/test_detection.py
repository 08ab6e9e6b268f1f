"""N-fiducial detection: parameters, real capture, mirrored/cropped/resized images, reasons."""

from __future__ import annotations

import dataclasses
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest

from uscal._errors import ConfigError, InputError
from uscal.calib.nwire import _dots, _labelling
from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.capture_detection import detect_sequence, estimate_pixel_spacing
from uscal.calib.nwire.detection import FrameFiducials, detect_fiducials
from uscal.calib.nwire.segmentation import (
    SegmentationParameters,
    segmentation_parameters_from_config,
    segmentation_parameters_from_element,
)
from uscal.calib.validation import validate_against_truth
from uscal.phantoms.model import NWirePattern, PhantomDefinition, Wire
from uscal.simulate.nwire import (
    segmentation_attributes,
    simulate_nwire_capture,
    simulate_nwire_geometry,
)
from uscal.trackers.io import read_sequence

FULL_IMAGE = {"clip_rectangle_origin_px": (0, 0), "clip_rectangle_size_px": None}


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def fcal20(fcal20_phantom: PhantomDefinition) -> PhantomDefinition:
    return fcal20_phantom


@pytest.fixture(scope="module")
def real_images(real_capture_path: Path) -> np.ndarray:
    return read_sequence(real_capture_path).images


@pytest.fixture(scope="module")
def config_params(fcal20_config_path: Path) -> SegmentationParameters:
    return segmentation_parameters_from_config(fcal20_config_path)


@pytest.fixture(scope="module")
def real_detections(real_images, fcal20, config_params) -> list[FrameFiducials]:
    return detect_sequence(real_images, fcal20, config_params)


@pytest.fixture(scope="module")
def real_points(real_detections) -> np.ndarray:
    return np.array([f.points_px for f in real_detections])


@pytest.fixture(scope="module")
def real_ok(real_detections) -> np.ndarray:
    return np.array([f.ok for f in real_detections])


def _wire(name: str, x_front: float, x_back: float, z: float) -> Wire:
    return Wire(name, np.array([x_front, 0.0, z]), np.array([x_back, 40.0, z]))


def _paint_dots(shape: tuple[int, int], points_px: np.ndarray, *, radius: int = 4) -> np.ndarray:
    image = np.zeros(shape, np.uint8)
    for u, v in points_px:
        cv2.circle(image, (round(u), round(v)), radius, 200, -1)
    return image


# ----------------------------------------------------------------------------- parameters


def test_defaults_are_plus_defaults():
    p = SegmentationParameters()
    assert p.approximate_spacing_mm_per_pixel == 0.078
    assert p.morphological_opening_circle_radius_mm == 0.27
    assert p.morphological_opening_bar_size_mm == 2.0
    assert p.max_line_pair_distance_error_percent == 10
    assert p.angle_tolerance_degrees == 10
    assert (p.min_theta_degrees, p.max_theta_degrees) == (-70, 70)
    assert p.max_line_shift_mm == 10
    assert p.threshold_image_percent == 10
    assert p.collinear_points_max_distance_from_line_mm == 0.6
    assert p.use_original_image_intensity_for_dot_intensity_score is False
    assert p.number_of_maximum_fiducial_point_candidates == 20
    # the region of interest is the whole image by default
    assert p.clip_rectangle_origin_px == (0, 0) and p.clip_rectangle_size_px is None


def test_config_segmentation_element(config_params):
    assert config_params.clip_rectangle_origin_px == (27, 27)
    assert config_params.clip_rectangle_size_px == (766, 562)
    assert config_params.approximate_spacing_mm_per_pixel == 0.078
    assert config_params.collinear_points_max_distance_from_line_mm == 0.6


def test_fcal3_config_reads(fcal3_config_path):
    params = segmentation_parameters_from_config(fcal3_config_path)
    assert params.approximate_spacing_mm_per_pixel > 0


def test_missing_attributes_take_defaults(tmp_path):
    path = tmp_path / "config.xml"
    path.write_text(
        '<PlusConfiguration><Segmentation ApproximateSpacingMmPerPixel="0.2" '
        'ThresholdImagePercent="15" UseOriginalImageIntensityForDotIntensityScore="TRUE"/>'
        "</PlusConfiguration>"
    )
    params = segmentation_parameters_from_config(path)
    assert params.approximate_spacing_mm_per_pixel == 0.2
    assert params.threshold_image_percent == 15
    assert params.use_original_image_intensity_for_dot_intensity_score is True
    assert params.morphological_opening_bar_size_mm == 2.0
    assert params.clip_rectangle_size_px is None


def test_config_without_segmentation_gives_defaults(tmp_path):
    path = tmp_path / "config.xml"
    path.write_text("<PlusConfiguration><DataCollection/></PlusConfiguration>")
    assert segmentation_parameters_from_config(path) == SegmentationParameters()


def test_zero_clip_size_means_whole_image():
    element = ET.Element("Segmentation", {"ClipRectangleSize": "0 0"})
    assert segmentation_parameters_from_element(element).clip_rectangle_size_px is None


@pytest.mark.parametrize(
    ("attribute", "value", "expected"),
    [
        (
            "ApproximateSpacingMmPerPixel",
            "abc",
            "ApproximateSpacingMmPerPixel='abc' is not a number",
        ),
        ("ClipRectangleOrigin", "27", "ClipRectangleOrigin='27' is not two integers"),
        ("UseOriginalImageIntensityForDotIntensityScore", "maybe", "is not TRUE or FALSE"),
        ("NumberOfMaximumFiducialPointCandidates", "2.5", "is not an integer"),
        ("ApproximateSpacingMmPerPixel", "-1", "must be a positive number"),
        ("ThresholdImagePercent", "nan", "is not a number"),
    ],
)
def test_bad_attribute_is_config_error(tmp_path, attribute, value, expected):
    path = tmp_path / "bad.xml"
    path.write_text(f'<PlusConfiguration><Segmentation {attribute}="{value}"/></PlusConfiguration>')
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(path))}: .*{expected}"):
        segmentation_parameters_from_config(path)


def test_unreadable_config(tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.xml: no such file"):
        segmentation_parameters_from_config(tmp_path / "missing.xml")
    path = tmp_path / "broken.xml"
    path.write_text("<PlusConfiguration><Segmentation")
    with pytest.raises(ConfigError, match=r"broken\.xml: not a valid XML file"):
        segmentation_parameters_from_config(path)


def test_bad_parameters_raise():
    with pytest.raises(InputError, match="labelling must be one of geometry, image-position"):
        SegmentationParameters(labelling="sorted")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="min_theta_degrees"):
        SegmentationParameters(min_theta_degrees=10, max_theta_degrees=-10)


# ----------------------------------------------------------------------------- real capture


def test_real_capture_segments_at_least_as_plus(real_ok, real_detections):
    # PLUS segments 184 of the 190 frames; the 6 others lose one small echo to
    # the disk opening, which the retry with a smaller disk recovers
    assert real_ok.sum() >= 184
    assert all(f.status == "ok" for f in real_detections if f.ok)
    assert all(np.isfinite(f.points_px).all() for f in real_detections if f.ok)


def test_real_capture_frame0_labels_as_plus(real_points, fcal20):
    names = fcal20.wire_names
    p = dict(zip(names, real_points[0]))
    assert p["7:G1_g1"][0] == pytest.approx(592, abs=2)
    assert p["8:L1_h1"][0] == pytest.approx(498, abs=2)
    assert p["9:M1_m1"][0] == pytest.approx(208, abs=2)


def test_real_capture_geometry_labels_equal_plus_rule(
    real_images, fcal20, config_params, real_points, real_ok
):
    plus_rule = dataclasses.replace(config_params, labelling="image-position")
    sorted_ = detect_sequence(real_images, fcal20, plus_rule)
    ok = np.array([f.ok for f in sorted_])
    assert np.array_equal(ok, real_ok)
    np.testing.assert_allclose(
        np.array([f.points_px for f in sorted_])[ok], real_points[ok], atol=1e-9
    )


def test_real_capture_labelling_scores(real_detections):
    ok = [f for f in real_detections if f.ok]
    assert all(f.labelled_by == "geometry" for f in ok)
    scores = np.array([f.labelling_score_mm for f in ok])
    runner_up = np.array([f.labelling_runner_up_mm for f in ok])
    # dots sit within a few tenths of a mm of their wires under one orthogonal map;
    # every other labelling is off by more than a mm (pattern 3's 25 mm span breaks
    # the phantom's 180-degree symmetry)
    assert np.max(scores) < 0.4
    assert np.min(runner_up / scores) > 3
    # the per-image map has roughly the true spacing (0.0803 x 0.0745 mm/px)
    cols = np.array([np.linalg.norm(f.image_to_phantom[:3, :2], axis=0) for f in ok])
    np.testing.assert_allclose(np.median(cols, axis=0), [0.080, 0.0745], atol=0.003)


@pytest.mark.parametrize("flip", ["left-right", "up-down", "both"])
def test_mirrored_images_keep_labels_on_the_geometry(
    real_images, fcal20, config_params, real_points, real_ok, flip
):
    images = real_images[::3]
    height, width = images.shape[1:]
    if flip in ("left-right", "both"):
        images = images[:, :, ::-1]
    if flip in ("up-down", "both"):
        images = images[:, ::-1, :]
    params = dataclasses.replace(config_params, **FULL_IMAGE)
    found = detect_sequence(np.ascontiguousarray(images), fcal20, params)
    expected = real_points[::3].copy()
    if flip in ("left-right", "both"):
        expected[..., 0] = width - 1 - expected[..., 0]
    if flip in ("up-down", "both"):
        expected[..., 1] = height - 1 - expected[..., 1]
    ok = np.array([f.ok for f in found])
    assert np.array_equal(ok, real_ok[::3])
    # the same wire names at the mirrored positions
    np.testing.assert_allclose(np.array([f.points_px for f in found])[ok], expected[ok], atol=1e-6)


def test_image_position_rule_mislabels_mirrored_images(real_images, fcal20, config_params):
    params = dataclasses.replace(config_params, labelling="image-position", **FULL_IMAGE)
    image = np.ascontiguousarray(real_images[0, :, ::-1])
    plus_rule = detect_fiducials(image, fcal20, params)
    geometry = detect_fiducials(image, fcal20, dataclasses.replace(params, labelling="geometry"))
    assert plus_rule.ok and geometry.ok
    assert not np.allclose(plus_rule.points_px, geometry.points_px)


def test_cropped_images(real_images, fcal20, real_points, real_ok):
    images = np.ascontiguousarray(real_images[::4, 40:600, 100:760])
    found = detect_sequence(images, fcal20, SegmentationParameters())
    ok = np.array([f.ok for f in found])
    assert np.array_equal(ok, real_ok[::4])
    expected = real_points[::4] - [100, 40]
    np.testing.assert_allclose(np.array([f.points_px for f in found])[ok], expected[ok], atol=1e-6)


@pytest.mark.parametrize("scale", [0.75, 1.5])
def test_resized_images(real_images, fcal20, real_points, real_ok, scale):
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    images = np.array(
        [
            cv2.resize(f, None, fx=scale, fy=scale, interpolation=interpolation)
            for f in real_images[::4]
        ]
    )
    params = SegmentationParameters(approximate_spacing_mm_per_pixel=0.078 / scale)
    found = detect_sequence(images, fcal20, params)
    ok = np.array([f.ok for f in found])
    assert ok.sum() >= real_ok[::4].sum() - 1
    both = ok & real_ok[::4]
    expected = (real_points[::4] + 0.5) * scale - 0.5
    error = np.linalg.norm(np.array([f.points_px for f in found]) - expected, axis=2)[both] / scale
    # same labels everywhere (a wrong label would be >= 200 px off); the dots move
    # by resampling, by a fraction of a pixel typically
    assert np.max(error) < 10
    assert np.median(error) < 0.4


# ----------------------------------------------------------------------------- simulated truth


@pytest.mark.parametrize(
    "options",
    [
        {"image_size_px": (640, 480), "spacing_mm_per_px": (0.1, 0.093)},
        {"image_size_px": (820, 616), "spacing_mm_per_px": (0.08, 0.075), "flip_probe": True},
        {"image_size_px": (500, 420), "spacing_mm_per_px": (0.12, 0.11)},
    ],
)
def test_simulated_dots_match_truth(fcal20, options):
    capture = simulate_nwire_capture(fcal20, seed=11, n_frames=12, **options)
    geometry = capture.geometry
    attributes = segmentation_attributes(geometry.spacing_mm_per_px, geometry.image_size_px)
    params = segmentation_parameters_from_element(ET.Element("Segmentation", attributes))
    found = detect_sequence(capture.images, fcal20, params)
    ok = np.array([f.ok for f in found])
    assert ok.sum() >= 10
    error = np.linalg.norm(np.array([f.points_px for f in found]) - geometry.points_px, axis=2)[ok]
    assert np.median(error) <= 0.5
    # every label right: a wrong label is at least a wire spacing (>= 5 mm) away
    assert np.max(error) < 2.5 / max(geometry.spacing_mm_per_px)


def test_simulated_fcal3_and_lost_wires(fcal3_phantom):
    # fCal 3.x Triple-N: the diagonals share holes with the side wires, spans 30/30/20 mm;
    # a third of the capture slides off the wires: frames missing a wire must not be "ok"
    fcal3 = fcal3_phantom
    capture = simulate_nwire_capture(
        fcal3,
        seed=4,
        n_frames=16,
        image_size_px=(640, 480),
        spacing_mm_per_px=(0.12, 0.11),
        lose_wires_fraction=0.35,
    )
    geometry = capture.geometry
    attributes = segmentation_attributes(geometry.spacing_mm_per_px, geometry.image_size_px)
    params = segmentation_parameters_from_element(ET.Element("Segmentation", attributes))
    found = detect_sequence(capture.images, fcal3, params)
    ok = np.array([f.ok for f in found])
    visible = geometry.visible.all(axis=1)
    assert ok.sum() >= visible.sum() - 2
    assert not np.any(ok & ~visible)
    error = np.linalg.norm(np.array([f.points_px for f in found]) - geometry.points_px, axis=2)[ok]
    assert np.median(error) <= 0.5
    assert np.max(error) < 2.5 / max(geometry.spacing_mm_per_px)
    assert all(f.status != "ok" and f.status for f in np.array(found, dtype=object)[~ok])


@pytest.mark.parametrize("config", ["fcal20_phantom", "fcal3_phantom"])
@pytest.mark.parametrize("flip_probe", [False, True])
def test_geometric_labels_over_many_poses(request, config, flip_probe):
    # exact crossings of many simulated poses (tilt, yaw, roll up to 25 deg), 0.5 px
    # noise, lines handed over in a random order with random end order
    phantom = request.getfixturevalue(config)
    geometry = _labelling.WireGeometry.from_phantom(phantom)
    hypotheses = geometry.hypotheses()
    sim = simulate_nwire_geometry(
        phantom,
        n_frames=120,
        seed=2,
        flip_probe=flip_probe,
        max_tilt_deg=25,
        max_yaw_deg=25,
        max_roll_deg=20,
        image_size_px=(820, 616),
        spacing_mm_per_px=(0.08, 0.075),
    )
    rng = np.random.default_rng(8)
    frames = np.flatnonzero(sim.visible.all(axis=1))
    assert len(frames) > 100
    for i in frames:
        truth = sim.points_px[i].reshape(3, 3, 2) + rng.normal(0.0, 0.5, (3, 3, 2))
        lines = [t if rng.random() < 0.5 else t[::-1] for t in truth[rng.permutation(3)]]
        d = lines[0][2] - lines[0][0]
        across = [float(line.mean(axis=0) @ (-d[1], d[0])) for line in lines]
        ordered = np.array([lines[j] for j in np.argsort(across)])
        labelled = _labelling.label_lines(ordered, geometry, hypotheses, 0.0775)
        np.testing.assert_allclose(labelled.points_px, truth, atol=1e-9)
        assert labelled.score_mm < 0.2
        assert labelled.runner_up_mm > 5 * labelled.score_mm


# ----------------------------------------------------------------------------- reasons


def test_blank_image_reason(fcal20):
    found = detect_fiducials(np.zeros((616, 820), np.uint8), fcal20)
    assert not found.ok
    assert found.status == "0 candidate dots, need 9"
    assert found.points_px.shape == (9, 2) and np.isnan(found.points_px).all()
    assert found.candidates_px.shape == (0, 2)


def test_missing_dot_reason(real_images, fcal20, real_detections):
    image = real_images[0].copy()
    u, v = real_detections[0].points_px[4]
    cv2.circle(image, (round(u), round(v)), 25, 0, -1)
    found = detect_fiducials(image, fcal20)
    assert found.status == "8 candidate dots, need 9"


def test_candidate_cap_reason(real_images, fcal20):
    found = detect_fiducials(
        real_images[0],
        fcal20,
        SegmentationParameters(number_of_maximum_fiducial_point_candidates=7),
    )
    assert found.status == "7 candidate dots, need 9"
    assert len(found.candidates_px) == 7


def test_region_of_interest_cuts_dots(real_images, fcal20):
    # the bottom line (v ~ 440-460 px) is outside this region
    params = SegmentationParameters(
        clip_rectangle_origin_px=(0, 0), clip_rectangle_size_px=(820, 400)
    )
    found = detect_fiducials(real_images[0], fcal20, params)
    assert found.status == "6 candidate dots, need 9"
    assert np.all(found.candidates_px[:, 1] < 400 - 8)


def _dot_rows(spacing_mm: float, rows_mm: list[float]) -> np.ndarray:
    """Dots of an fCal 2.0 image at y = 20 mm, 0.1 mm/px, one row per pattern at ``rows_mm``."""
    xs = [(30, 45, 60), (30, 45, 60), (35, 47.5, 60)]
    return np.array(
        [[700 - x / spacing_mm, 40 + row / spacing_mm] for xr, row in zip(xs, rows_mm) for x in xr]
    )


def test_line_distance_reason(fcal20):
    image = _paint_dots((700, 700), _dot_rows(0.1, [0.0, 25.0, 50.0]))
    found = detect_fiducials(
        image, fcal20, SegmentationParameters(approximate_spacing_mm_per_pixel=0.1)
    )
    assert found.status == "no pair of lines 9-22 mm apart"
    assert len(found.candidates_px) == 9


def test_no_lines_reason(fcal20):
    # nine dots in a column: every pair is steeper than the allowed +-70 deg
    points = np.column_stack([np.full(9, 300.0), 40 + 60 * np.arange(9)])
    image = _paint_dots((600, 700), points)
    found = detect_fiducials(
        image, fcal20, SegmentationParameters(approximate_spacing_mm_per_pixel=0.1)
    )
    assert found.status == "no 3 collinear dots spanning 21-34 mm"


def test_synthetic_image_labels(fcal20):
    points = _dot_rows(0.1, [0.0, 10.0, 20.0])
    found = detect_fiducials(
        _paint_dots((600, 700), points),
        fcal20,
        SegmentationParameters(approximate_spacing_mm_per_pixel=0.1),
    )
    assert found.ok, found.status
    assert found.labelled_by == "geometry"
    np.testing.assert_allclose(found.points_px, points, atol=0.01)
    np.testing.assert_allclose(found.line_fits[:, 3], 0.0, atol=1e-9)  # horizontal lines
    np.testing.assert_allclose(found.line_fits[:, 1], [40, 140, 240], atol=0.01)


def _symmetric_pattern(name: str, z: float, rising: bool) -> NWirePattern:
    """An N whose diagonal runs corner to corner: the same after a half turn."""
    x0, x1 = (30, 60) if rising else (60, 30)
    return NWirePattern(
        (_wire(f"{name}1", 30, 30, z), _wire(f"{name}2", x0, x1, z), _wire(f"{name}3", 60, 60, z))
    )


def _rows_image(rows_mm: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Dots of symmetric patterns cut at y = 20 mm (x = 30, 45, 60), 0.1 mm/px."""
    points = np.array([[700 - 10 * x, 40 + 10 * row] for row in rows_mm for x in (30, 45, 60)])
    return _paint_dots((400, 700), points), points


def test_symmetric_phantom_takes_image_position_labels():
    # like fCal 1.0: two N-wires, each unchanged by a half turn, so the geometry
    # cannot tell the two ends apart; PLUS's image-position labels fit and are taken
    symmetric = PhantomDefinition(
        (_symmetric_pattern("a", 10, True), _symmetric_pattern("b", 0, False))
    )
    image, points = _rows_image([0.0, 10.0])
    found = detect_fiducials(
        image, symmetric, SegmentationParameters(approximate_spacing_mm_per_pixel=0.1)
    )
    assert found.ok, found.status
    assert found.labelled_by == "geometry+image-position"
    np.testing.assert_allclose(found.points_px, points, atol=0.01)


def test_ambiguous_labelling_reason():
    # symmetric patterns listed out of depth order: the geometry admits two
    # labellings and PLUS's rule (pattern 0 = top line) fits neither
    phantom = PhantomDefinition(
        (
            _symmetric_pattern("a", 10, True),
            _symmetric_pattern("b", 20, False),
            _symmetric_pattern("c", 0, False),
        )
    )
    image, _ = _rows_image([0.0, 10.0, 20.0])
    found = detect_fiducials(
        image, phantom, SegmentationParameters(approximate_spacing_mm_per_pixel=0.1)
    )
    assert found.status.startswith("ambiguous labelling (")
    assert not found.ok and np.isnan(found.points_px).all()


def test_labelling_misfit_reason(real_images, fcal20):
    # the same images with a phantom whose middle pattern is 4 mm off sideways
    offset = np.array([4.0, 0.0, 0.0])
    w = fcal20.patterns[1].wires
    shifted = tuple(Wire(x.name, x.front_mm + offset, x.back_mm + offset) for x in w)
    wrong = PhantomDefinition((fcal20.patterns[0], NWirePattern(shifted), fcal20.patterns[2]))
    found = detect_fiducials(real_images[0], wrong)
    assert found.status.startswith("no labelling fits the phantom (best ")
    assert found.labelling_score_mm > 1.0


def test_input_errors(fcal20):
    with pytest.raises(InputError, match=r"image must be a 2-D uint8 array \(H, W\), got float64"):
        detect_fiducials(np.zeros((10, 10)), fcal20)
    with pytest.raises(InputError, match="images must be a 3-D uint8 array"):
        detect_sequence(np.zeros((10, 10), np.uint8), fcal20)
    with pytest.raises(InputError, match="at least one N-wire pattern"):
        detect_fiducials(np.zeros((10, 10), np.uint8), PhantomDefinition(()))


def test_results_are_read_only(real_detections):
    with pytest.raises(ValueError, match="read-only"):
        real_detections[0].points_px[0, 0] = 1.0


def test_original_intensity_score(real_images, fcal20, config_params, real_detections):
    params = dataclasses.replace(
        config_params, use_original_image_intensity_for_dot_intensity_score=True
    )
    found = detect_fiducials(real_images[0], fcal20, params)
    assert found.ok
    np.testing.assert_allclose(found.points_px, real_detections[0].points_px, atol=1e-9)
    assert not np.allclose(
        np.sort(found.candidate_scores), np.sort(real_detections[0].candidate_scores)
    )


# ----------------------------------------------------------------------------- internals


def test_support_crop_is_exact(real_images):
    rng = np.random.default_rng(3)
    image = real_images[50].copy()
    image[rng.integers(0, 616, 80), rng.integers(0, 820, 80)] = 180  # speckle far from the dots
    roi = (27, 27, 793, 589)
    fast = _dots.enhance_dots(image, bar_half_length_px=26, disk_radius_px=3, roi=roi)
    work = image.copy()
    for kernel in _dots._line_kernels(26):
        work = cv2.subtract(work, cv2.morphologyEx(work, cv2.MORPH_OPEN, kernel))
    work = cv2.morphologyEx(work, cv2.MORPH_OPEN, _dots._disk_kernel(3))
    reference = np.zeros_like(work)
    reference[27:589, 27:793] = work[27:589, 27:793]
    np.testing.assert_array_equal(fast, reference)


def test_orthogonal_fit_meets_constraint(rng):
    a = rng.normal(size=(5, 18, 9))
    b = rng.normal(size=18)
    m = np.swapaxes(a, 1, 2) @ a
    x = _labelling.fit_orthogonal_affine(m, np.swapaxes(a, 1, 2) @ b)
    lin = x[:, :6].reshape(-1, 3, 2)
    np.testing.assert_allclose(np.einsum("hi,hi->h", lin[:, :, 0], lin[:, :, 1]), 0.0, atol=1e-8)
    # it is the constrained minimum: no feasible perturbation does better
    cost = np.sum((np.einsum("hri,hi->hr", a, x) - b) ** 2, axis=1)
    for _ in range(20):
        y = x + 1e-3 * rng.normal(size=x.shape)
        ly = y[:, :6].reshape(-1, 3, 2)
        # project back onto c0 . c1 = 0 by removing c1's component along c0
        c0, c1 = ly[:, :, 0], ly[:, :, 1]
        c1 = c1 - (np.einsum("hi,hi->h", c0, c1) / np.einsum("hi,hi->h", c0, c0))[:, None] * c0
        y[:, 1:6:2] = c1
        assert np.all(np.sum((np.einsum("hri,hi->hr", a, y) - b) ** 2, axis=1) >= cost - 1e-9)


def test_orthogonal_fit_hard_case():
    # |x - 1|^2 subject to c0 . c1 = 0: the data have no part along the extreme
    # eigenvector (c0 = c1), so the multiplier sits on a pole. The minimum is 3:
    # c0 . c1 = |u|^2 - |w|^2 with u = (c0 + c1)/2, w = (c1 - c0)/2, and the
    # nearest point of |u| = |w| to u = (1, 1, 1), w = 0 is |u| = |w| = sqrt(3)/2
    x = _labelling.fit_orthogonal_affine(np.eye(9)[None], np.ones((1, 9)))
    lin = x[0, :6].reshape(3, 2)
    assert abs(lin[:, 0] @ lin[:, 1]) < 1e-12
    assert np.sum((x[0] - 1.0) ** 2) == pytest.approx(3.0, abs=1e-9)
    # a singular system gives no fit (NaN, scored as no labelling) rather than an error
    assert np.isnan(_labelling.fit_orthogonal_affine(np.zeros((1, 9, 9)), np.ones((1, 9)))).all()


# ----------------------------------------------------------------------------- non-square pixels


def test_real_capture_spacing_estimate(real_images, fcal20, config_params, real_points, real_ok):
    # the config says 0.078 mm/px on both axes; the calibrated spacing is 0.0803 x 0.0745
    estimate = estimate_pixel_spacing(real_images, fcal20, config_params)
    assert estimate.frames_used == estimate.frames_tried == 10
    np.testing.assert_allclose(estimate.spacing_mm_per_px, (0.0803, 0.0745), rtol=0.03)
    assert max(estimate.spread_percent) < 2.0
    # PLUS's single spacing finds the very same dots: the default changes nothing here
    plus_rule = detect_sequence(real_images, fcal20, config_params, estimate_spacing=False)
    assert np.array_equal([f.ok for f in plus_rule], real_ok)
    np.testing.assert_allclose(np.array([f.points_px for f in plus_rule]), real_points, atol=1e-9)


@pytest.fixture(scope="module", params=[(1.3, 1.0), (1.0, 1.3)], ids=["sx=1.3sy", "sy=1.3sx"])
def anisotropic_capture(request, fcal20):
    fx, fy = request.param
    return simulate_nwire_capture(
        fcal20,
        seed=5,
        n_frames=30,
        tracker_noise_mm=0.05,  # 30 frames: the truth target needs a quiet tracker
        image_size_px=(400, 300),
        spacing_mm_per_px=(0.16 * fx, 0.16 * fy),
    )


@pytest.mark.parametrize("config", ["mean", "sx"])
def test_anisotropic_pixels_segment_and_calibrate(anisotropic_capture, fcal20, config):
    # pixels 30 % longer on one axis, and the config's approximate spacing the mean of
    # sx and sy or sx alone: the side-wire distance (along x) and the plane spacing
    # (along y) are then off by 13-30 % in px, beyond the checks' ~10 % tolerance
    geometry = anisotropic_capture.geometry
    sx, sy = geometry.spacing_mm_per_px
    attributes = segmentation_attributes((sx, sy), geometry.image_size_px)
    params = segmentation_parameters_from_element(ET.Element("Segmentation", attributes))
    if config == "sx":
        params = dataclasses.replace(params, approximate_spacing_mm_per_pixel=sx)
    plus_rule = detect_sequence(anisotropic_capture.images, fcal20, params, estimate_spacing=False)
    assert sum(f.ok for f in plus_rule) <= 15
    estimate = estimate_pixel_spacing(anisotropic_capture.images, fcal20, params)
    np.testing.assert_allclose(estimate.spacing_mm_per_px, (sx, sy), rtol=0.01)
    found = detect_sequence(anisotropic_capture.images, fcal20, params)
    ok = np.array([f.ok for f in found])
    assert ok.sum() >= 27  # 90 %
    error = np.linalg.norm(np.array([f.points_px for f in found]) - geometry.points_px, axis=2)[ok]
    assert np.median(error) <= 0.3
    # every label right: a wrong label is at least a wire spacing (>= 5 mm) away
    assert np.max(error) < 2.5 / max(sx, sy)
    result = calibrate_nwire(
        anisotropic_capture.to_sequence(), fcal20, geometry.phantom_to_reference, fiducials=found
    )
    truth = validate_against_truth(
        result.image_to_probe, geometry.image_to_probe, geometry.image_size_px
    )
    assert truth.mapped_mean_mm <= 0.1
    # and the detection costs next to nothing against the simulator's exact dots
    exact = calibrate_nwire(
        anisotropic_capture.to_sequence(),
        fcal20,
        geometry.phantom_to_reference,
        fiducials=np.where(ok[:, None, None], geometry.points_px, np.nan),
    )
    exact_truth = validate_against_truth(
        exact.image_to_probe, geometry.image_to_probe, geometry.image_size_px
    )
    assert abs(truth.mapped_mean_mm - exact_truth.mapped_mean_mm) <= 0.02


def test_single_frame_spacing(anisotropic_capture, fcal20):
    geometry = anisotropic_capture.geometry
    sx, sy = geometry.spacing_mm_per_px
    frame = int(np.flatnonzero(geometry.visible.all(axis=1))[1])
    image = anisotropic_capture.images[frame]
    attributes = segmentation_attributes((sx, sy), geometry.image_size_px)
    params = segmentation_parameters_from_element(ET.Element("Segmentation", attributes))
    assert not detect_fiducials(image, fcal20, params).ok  # one spacing for both axes
    for found in (
        detect_fiducials(image, fcal20, params, search_spacing=True),
        detect_fiducials(image, fcal20, dataclasses.replace(params, spacing_mm_per_px=(sx, sy))),
    ):
        assert found.ok
        np.testing.assert_allclose(found.points_px, geometry.points_px[frame], atol=1.0)
        spacing = np.linalg.norm(found.image_to_phantom[:3, :2], axis=0)
        np.testing.assert_allclose(spacing, (sx, sy), rtol=0.03)
        # the line fits are in px: each line's dots lie on it
        for k, (cu, cv, du, dv) in enumerate(found.line_fits):
            offsets = (found.points_px[3 * k : 3 * k + 3] - (cu, cv)) @ (-dv, du)
            assert np.max(np.abs(offsets)) < 1.0


def test_spacing_estimate_without_dots(fcal20):
    blank = np.zeros((4, 120, 160), np.uint8)
    estimate = estimate_pixel_spacing(blank, fcal20, SegmentationParameters())
    assert estimate.spacing_mm_per_px is None
    assert (estimate.frames_used, estimate.frames_tried) == (0, 4)
    found = detect_sequence(blank, fcal20, SegmentationParameters())  # falls back to PLUS's rule
    assert [f.status for f in found] == ["0 candidate dots, need 9"] * 4
    with pytest.raises(InputError, match="max_frames must be >= 1"):
        estimate_pixel_spacing(blank, fcal20, max_frames=0)


@pytest.mark.parametrize("spacing", [(0.1,), (0.1, 0.0), (0.1, float("nan"))])
def test_bad_spacing_raises(spacing):
    with pytest.raises(InputError, match=r"spacing_mm_per_px must be \(sx, sy\) > 0 or None"):
        SegmentationParameters(spacing_mm_per_px=spacing)
