"""Detection on another scanner and phantom: the USTC capture of the iCal 1.0 double-N.

PLUS segments all 200 frames of ``USTC_FrameGrabber_ProbeRotationData.igs.mha``
(its baseline XML is shared); uscal must segment at least as many, with every
labelled dot within 2 px of PLUS's. Also: PLUS's segmentation-baseline reader,
the double-N's free tilt (the fit's two solutions, the fit at the known
spacing), image-position labels of the symmetric double-N, and the rule that
keeps the pixel spacing segmenting more frames.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from uscal._errors import ConfigError, InputError
from uscal.calib.nwire import _labelling
from uscal.calib.nwire.capture_detection import (
    SpacingEstimate,
    detect_capture,
    estimate_pixel_spacing,
)
from uscal.calib.nwire.config import DetectionConfig, read_calibration_config, read_detection_config
from uscal.calib.nwire.detection import detect_fiducials
from uscal.calib.nwire.dots_io import PlusSegmentationBaseline, read_plus_segmentation_baseline
from uscal.calib.nwire.segmentation import (
    SegmentationParameters,
    segmentation_parameters_from_element,
)
from uscal.phantoms.plus_xml import read_phantom_definition
from uscal.trackers.io import read_sequence

USTC = "USTC_FrameGrabber_ProbeRotationData.igs.mha"
ICAL = "PlusDeviceSet_iCal_CalibrationOnly_FrameGrabber.xml"
BASELINE = "USTC_FrameGrabber_ProbeRotationData_Segmentation_baseline.xml"

PLUS_AGREEMENT_PX = 2.0
"""Largest distance of a uscal dot from PLUS's (the wires are >= 20 px apart, so a
wrong label is far beyond it; the measured largest distance is 0.22 px)."""


@pytest.fixture(scope="module")
def ical(plus_dir: Path) -> DetectionConfig:
    return read_detection_config(plus_dir / ICAL)


@pytest.fixture(scope="module")
def ustc_images(plus_dir: Path) -> np.ndarray:
    return read_sequence(plus_dir / USTC).images


@pytest.fixture(scope="module")
def baseline(plus_dir: Path) -> PlusSegmentationBaseline:
    return read_plus_segmentation_baseline(plus_dir / BASELINE)


@pytest.fixture(scope="module")
def ustc_detection(ustc_images, ical):
    return detect_capture(ustc_images, ical.phantom, ical.segmentation)


# ----------------------------------------------------------------------------- PLUS baseline XML


def test_baseline_reader(baseline):
    assert baseline.sequence_file == USTC
    np.testing.assert_array_equal(baseline.frame_index, np.arange(200))
    assert baseline.success.all()
    assert baseline.points_px.shape == (200, 6, 2)
    # frame 0 as written in the file
    np.testing.assert_allclose(
        baseline.points_px[0],
        [[361.78, 183.461], [276.916, 184.106], [211.081, 187.67],
         [365.311, 258.914], [298.117, 260.534], [213.077, 263.789]],
    )  # fmt: skip
    assert baseline.quality[0] == pytest.approx(224.471)
    assert baseline.candidates_px[0].shape == (17, 2)
    np.testing.assert_allclose(baseline.candidates_px[0][0], [213.077, 263.789])
    assert baseline.candidate_intensities[0][0] == pytest.approx(54.3176)
    np.testing.assert_array_equal(baseline.points_for(200), baseline.points_px)
    with pytest.raises(InputError, match="do not fit a capture of 100 frames"):
        baseline.points_for(100)
    assert not baseline.points_px.flags.writeable


def _case(index: int, output: str, points: str = "") -> str:
    return (
        f'<TestCase id="c{index}"><Input ImageSeqFileName="x.mha" ImageSeqFrameIndex="{index}"/>'
        f"<Output {output}/><FiducialPointCandidates>{points}</FiducialPointCandidates></TestCase>"
    )


def test_baseline_reader_failed_frames_and_spellings(tmp_path):
    path = tmp_path / "b.xml"
    path.write_text(
        "<TestResults>"
        + _case(0, 'SegmentationSuccess="1" SegmentationPoints="1 2 3 4 5 6"',
                '<Point id="0" Intensity="2.5" Position="7 8"/>')
        + _case(2, 'SegmentationSuccess="0"')
        + "</TestResults>"
    )  # fmt: skip
    read = read_plus_segmentation_baseline(path)
    np.testing.assert_array_equal(read.success, [True, False])
    np.testing.assert_allclose(read.points_px[0], [[1, 2], [3, 4], [5, 6]])
    assert np.isnan(read.points_px[1]).all() and np.isnan(read.quality).all()
    np.testing.assert_allclose(read.candidates_px[0], [[7, 8]])  # "Position" read too
    by_frame = read.points_for(3)
    assert np.isnan(by_frame[1]).all() and np.isnan(by_frame[2]).all()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<TestResults", "not a valid XML file"),
        ("<TestResults/>", "no <TestCase> element"),
        ("<TestResults>" + _case(0, 'SegmentationSuccess="1" SegmentationPoints="1 2 3"')
         + "</TestResults>", "odd count"),
        ("<TestResults>" + _case(0, 'SegmentationSuccess="1" SegmentationPoints="1 a"')
         + "</TestResults>", "is not a list of numbers"),
        ("<TestResults>" + _case(0, 'SegmentationSuccess="1" SegmentationPoints="1 2"')
         + _case(1, 'SegmentationSuccess="1" SegmentationPoints="1 2 3 4"')
         + "</TestResults>", "different numbers of points"),
    ],
)  # fmt: skip
def test_baseline_reader_errors(tmp_path, text, message):
    path = tmp_path / "bad.xml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_plus_segmentation_baseline(path)
    with pytest.raises(InputError, match="no such file"):
        read_plus_segmentation_baseline(tmp_path / "missing.xml")


# ----------------------------------------------------------------------------- the USTC capture


def test_ustc_config_needs_no_phantom_to_reference(plus_dir, ical):
    # a segmentation-only config: the calibration refuses it, detection does not
    with pytest.raises(ConfigError, match="no Phantom -> Reference transform"):
        read_calibration_config(plus_dir / ICAL)
    assert ical.phantom.wire_names == tuple(f"Wire{i}" for i in range(1, 7))
    assert ical.segmentation.clip_rectangle_size_px == (550, 300)
    assert ical.segmentation.approximate_spacing_mm_per_pixel == 0.26


def _plus_deviation(detection, baseline) -> tuple[np.ndarray, np.ndarray]:
    ok = np.array([f.ok for f in detection.frames])
    points = np.array([f.points_px for f in detection.frames])
    plus = baseline.points_for(len(ok))
    both = ok & np.isfinite(plus).all(axis=(1, 2))
    return ok, np.linalg.norm(points - plus, axis=2)[both]


def test_ustc_segments_at_least_as_plus_with_its_dots(ustc_detection, baseline):
    ok, deviation = _plus_deviation(ustc_detection, baseline)
    assert ok.sum() >= baseline.success.sum() == 200
    assert deviation.size == 6 * 200
    assert deviation.max() <= PLUS_AGREEMENT_PX
    # the two N patterns are alike: the geometry cannot tell them apart, PLUS's
    # image-position rule names them, and it fits the phantom in every frame
    assert {f.labelled_by for f in ustc_detection.frames} == {"geometry+image-position"}
    assert all(f.labelling_score_mm < 0.5 for f in ustc_detection.frames)


def test_ustc_spacing_kept(ustc_detection):
    choice = ustc_detection.spacing
    assert choice.kept == "estimated"
    assert choice.segmented_estimated == 200
    assert choice.segmented_approximate is None  # nothing to gain: not run
    assert choice.reason == "the estimate segments every frame"
    # the config says 0.26 mm/px; the estimate from the dots is within a few per cent of it
    np.testing.assert_allclose(choice.spacing_mm_per_px, 0.26, rtol=0.05)
    assert choice.estimate is not None and max(choice.estimate.spread_percent) < 2.0


def test_ustc_approximate_spacing_segments_every_frame_too(ustc_images, ical, ustc_detection):
    # PLUS's rule (one approximate spacing): the same 200 frames and the same dots
    plus_rule = detect_capture(ustc_images, ical.phantom, ical.segmentation, estimate_spacing=False)
    assert plus_rule.spacing.kept == "approximate"
    assert plus_rule.spacing.spacing_mm_per_px == (0.26, 0.26)
    assert plus_rule.segmented == plus_rule.spacing.segmented_approximate == 200
    np.testing.assert_allclose(
        np.array([f.points_px for f in plus_rule.frames]),
        np.array([f.points_px for f in ustc_detection.frames]),
        atol=1e-9,
    )


# ----------------------------------------------------------------------------- the free tilt


def test_double_n_leaves_a_direction_free(ical, fcal20_definition, fcal3_config_path):
    # a double-N with all side wires along one axis: the tilt about it is seen by
    # two diagonal dots only; three N-wires (fCal 2.0, 3.x) fix it
    assert _labelling.WireGeometry.from_phantom(ical.phantom).free_direction
    assert not _labelling.WireGeometry.from_phantom(fcal20_definition).free_direction
    fcal3 = read_phantom_definition(fcal3_config_path)
    assert not _labelling.WireGeometry.from_phantom(fcal3).free_direction


def _transverse_dots(phantom, z_mm: float, spacing: float) -> np.ndarray:
    """Where the plane z = z_mm cuts the wires, as MF pixels like the USTC images (6, 2)."""
    points = []
    for wire in (w for p in phantom.patterns for w in p.wires):
        s = (z_mm - wire.front_mm[2]) / wire.direction[2]
        x, y, _ = wire.front_mm + s * wire.direction
        points.append((320 + (x - 29.86) / spacing, 220 - (y - 44.385) / spacing))
    return np.array(points)


def _system(phantom, points_px, spacing):
    """A, b, A^T A of the identity hypothesis (wires in pattern order) in label_lines' units."""
    geometry = _labelling.WireGeometry.from_phantom(phantom)
    q = (points_px - points_px.mean(axis=0)) * spacing
    k = len(phantom.patterns)
    lines = q.reshape(1, k, 3, 2)
    a_l = np.einsum("kwbr,hkwc->hkwbrc", geometry.normals, lines).reshape(1, 6 * k, 6)
    a = np.concatenate([a_l, geometry.normals.reshape(1, 6 * k, 3)], axis=2)
    return a, geometry.offsets_mm.reshape(-1), np.swapaxes(a, 1, 2) @ a


def _noisy_system(phantom, rng, z_mm=92.0, spacing=0.26, noise_px=0.3):
    points = _transverse_dots(phantom, z_mm, spacing) + noise_px * rng.normal(size=(6, 2))
    a, b, m = _system(phantom, points, spacing)
    m_reg = m + 1e-9 * np.trace(m[0]) * np.eye(9)  # as label_lines conditions it
    return a, b, m, m_reg


def test_double_n_fit_has_two_alike_solutions(ical, rng):
    a, b, m, m_reg = _noisy_system(ical.phantom, rng)
    eig = np.linalg.eigvalsh(m[0])
    assert eig[0] < 1e-10 * eig[-1]  # one direction is free
    x = _labelling.fit_orthogonal_affine(m_reg, np.swapaxes(a, 1, 2) @ b)
    other = _labelling._second_solution(m_reg, x)
    costs, norms = [], []
    for sol in (x, other):
        lin = sol[0, :6].reshape(3, 2)
        assert abs(lin[:, 0] @ lin[:, 1]) < 1e-6  # both meet the constraint
        costs.append(np.sum((a[0] @ sol[0] - b) ** 2))
        norms.append(np.linalg.norm(lin, axis=0))
    assert costs[1] == pytest.approx(costs[0], rel=1e-6)  # ... fit alike
    # ... but tilt the image plane about the wires' axis differently (row 2 of L: the
    # components along the wires), and so give it different spacings
    assert np.abs(x[0, 4:6] - other[0, 4:6]).max() > 0.01
    assert np.abs(norms[0] - norms[1]).max() > 1e-4


def test_fit_at_spacing_recovers_the_pose_with_orthonormal_axes(ical, rng):
    a, b, _, m_reg = _noisy_system(ical.phantom, rng)
    start = _labelling.fit_orthogonal_affine(m_reg, np.swapaxes(a, 1, 2) @ b)
    x = _labelling.fit_at_spacing(a, b, start)
    lin = x[0, :6].reshape(3, 2)
    np.testing.assert_allclose(lin.T @ lin, np.eye(2), atol=1e-12)
    # the true map at this spacing: u along +x, v along -y, no tilt (0.3 px noise)
    np.testing.assert_allclose(lin, [[1, 0], [0, -1], [0, 0]], atol=0.05)
    cost = np.sum((a[0] @ x[0] - b) ** 2)
    for _ in range(20):  # a minimum over the orthonormal maps: no nearby one fits better
        w = 1e-3 * rng.normal(size=3)
        y = x[0].copy()
        y[:6] = (cv2.Rodrigues(w)[0] @ lin).reshape(6)
        y[6:] += 1e-3 * rng.normal(size=3)
        assert np.sum((a[0] @ y - b) ** 2) >= cost - 1e-12
    assert np.isnan(_labelling.fit_at_spacing(a, b, np.full((1, 9), np.nan))).all()


@pytest.mark.parametrize("frame", [95, 96, 143, 148])
def test_known_spacing_labels_the_free_tilt_frames(ustc_images, ical, frame, monkeypatch):
    # At the capture's spacing these frames used to give "no labelling fits": the
    # orthogonal fit's minimiser tilted the image plane about the wires' axis and
    # lengthened u by 35-90 %, beyond the 15 % a known spacing allows.
    params = dataclasses.replace(ical.segmentation, spacing_mm_per_px=(0.2662, 0.2644))
    found = detect_fiducials(ustc_images[frame], ical.phantom, params)
    assert found.ok, found.status
    spacing = np.linalg.norm(found.image_to_phantom[:3, :2], axis=0)
    np.testing.assert_allclose(spacing, (0.2662, 0.2644), rtol=0.15)
    # without the second solution and the fit at the known spacing they fail again
    nan = lambda *args: np.full_like(args[-1], np.nan)  # noqa: E731
    monkeypatch.setattr(_labelling, "_second_solution", nan)
    monkeypatch.setattr(_labelling, "fit_at_spacing", nan)
    assert detect_fiducials(ustc_images[frame], ical.phantom, params).status.startswith(
        "no labelling fits the phantom"
    )


def _paint(points_px: np.ndarray, shape=(480, 640)) -> np.ndarray:
    image = np.zeros(shape, np.uint8)
    for u, v in points_px:
        cv2.circle(image, (round(u * 16), round(v * 16)), 4 * 16, 200, -1, cv2.LINE_AA, 4)
    return image


@pytest.mark.parametrize("z_mm", [70.0, 102.05, 130.0])
def test_double_n_labelled_by_image_position(ical, z_mm):
    # synthetic transverse cuts of the iCal phantom at 0.26 mm/px: every labelling
    # that maps one N onto the other fits alike; PLUS's image-position labels are
    # among them and name the wires as they are
    spacing = 0.26
    truth = _transverse_dots(ical.phantom, z_mm, spacing)
    params = SegmentationParameters(approximate_spacing_mm_per_pixel=spacing)
    found = detect_fiducials(_paint(truth), ical.phantom, params)
    assert found.ok, found.status
    assert found.labelled_by == "geometry+image-position"
    assert found.labelling_runner_up_mm < 2 * found.labelling_score_mm + 1e-6
    np.testing.assert_allclose(found.points_px, truth, atol=0.3)
    # turned by half a turn in the image, the labels follow PLUS's rule again: the
    # phantom is the same after a half turn about its axis, so they still fit
    turned = _paint(np.array([639, 479]) - truth)
    again = detect_fiducials(turned, ical.phantom, params)
    assert again.ok and again.labelled_by == "geometry+image-position"
    np.testing.assert_allclose(again.points_px, np.array([639, 479]) - truth[::-1], atol=0.3)


# ----------------------------------------------------------------------------- the spacing rule


@pytest.fixture(scope="module")
def ustc_part(ustc_images) -> np.ndarray:
    return np.ascontiguousarray(ustc_images[::5])  # 40 frames over the rotation


def test_spacing_rule_keeps_the_approximate_spacing_when_it_segments_more(ustc_part, ical):
    # an estimate 12 % off along u (e.g. taken from another depth setting) loses
    # frames; the approximate spacing is tried and kept
    wrong = SpacingEstimate((0.2662 * 1.12, 0.2644), (0.0, 0.0), 10, 10)
    found = detect_capture(ustc_part, ical.phantom, ical.segmentation, spacing_estimate=wrong)
    choice = found.spacing
    assert choice.kept == "approximate"
    assert choice.spacing_mm_per_px == (0.26, 0.26)
    assert choice.segmented_estimated < choice.segmented_approximate == found.segmented == 40
    assert choice.reason.startswith("the approximate spacing segments more frames (40 vs ")
    plus_rule = detect_capture(ustc_part, ical.phantom, ical.segmentation, estimate_spacing=False)
    np.testing.assert_array_equal(
        np.array([f.points_px for f in found.frames]),
        np.array([f.points_px for f in plus_rule.frames]),
    )


def test_spacing_rule_tie_keeps_the_estimate(ustc_part, ical):
    # three blank frames fail at either spacing: a tie, and the estimate is kept
    images = np.concatenate([ustc_part, np.zeros((3, *ustc_part.shape[1:]), np.uint8)])
    found = detect_capture(images, ical.phantom, ical.segmentation)
    choice = found.spacing
    assert choice.kept == "estimated"
    assert choice.segmented_estimated == found.segmented == 40
    assert choice.segmented_approximate is None  # stopped once it could not do better
    assert choice.reason == (
        "the approximate spacing does not segment more frames than the estimate (40 of 43)"
    )
    assert [f.status for f in found.frames[-3:]] == ["0 candidate dots, need 6"] * 3


def test_spacing_given_or_not_estimated(ustc_part, ical):
    given = dataclasses.replace(ical.segmentation, spacing_mm_per_px=(0.266, 0.264))
    found = detect_capture(ustc_part, ical.phantom, given)
    assert (found.spacing.kept, found.spacing.spacing_mm_per_px) == ("given", (0.266, 0.264))
    assert found.spacing.estimate is None and found.segmented == 40
    estimate = estimate_pixel_spacing(ustc_part, ical.phantom, ical.segmentation)
    assert estimate.frames_used == 10
    reused = detect_capture(ustc_part, ical.phantom, ical.segmentation, spacing_estimate=estimate)
    assert reused.spacing.estimate == estimate and reused.spacing.kept == "estimated"


def test_fcal20_spacing_rule_changes_nothing(real_capture_path, fcal20_definition,
                                             fcal20_config_path):  # fmt: skip
    from uscal.calib.nwire.segmentation import segmentation_parameters_from_config

    images = read_sequence(real_capture_path).images
    params = segmentation_parameters_from_config(fcal20_config_path)
    found = detect_capture(images, fcal20_definition, params)
    assert found.segmented == 190 and found.spacing.kept == "estimated"
    assert {f.labelled_by for f in found.frames} == {"geometry"}
    plus_rule = detect_capture(
        images, fcal20_definition, dataclasses.replace(params, labelling="image-position")
    )
    np.testing.assert_allclose(
        np.array([f.points_px for f in found.frames]),
        np.array([f.points_px for f in plus_rule.frames]),
        atol=1e-9,
    )


def test_three_n_phantom_keeps_rejecting_implausible_fits(fcal20_definition):
    # fCal 2.0 leaves no direction free: an implausible spacing means a misfit.
    # In this capture (pixels 1.44x longer along u) frame 4's strongest line set
    # has a clutter dot 19 px off wire 6; its fit stretches u by more than the
    # 15 % guard. Forced to the known spacing it would fit at 0.85 mm, under the
    # 1 mm limit: that fit is not tried, and every labelled dot is a true one.
    from uscal.simulate.nwire import device_set_config, simulate_nwire_capture

    capture = simulate_nwire_capture(
        fcal20_definition, seed=11, n_frames=60, tracker_noise_mm=0.1,
        image_size_px=(640, 480), spacing_mm_per_px=(0.144, 0.1),
    )  # fmt: skip
    params = segmentation_parameters_from_element(device_set_config(capture).find("Segmentation"))
    found = detect_capture(capture.images, fcal20_definition, params)
    assert found.spacing.kept == "estimated" and found.segmented >= 57
    ok = np.array([f.ok for f in found.frames])
    error = np.linalg.norm(
        np.array([f.points_px for f in found.frames]) - capture.geometry.points_px, axis=2
    )[ok]
    assert error.max() < 5.0
    assert found.frames[4].status.startswith("no labelling fits the phantom")
