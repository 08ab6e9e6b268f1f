"""Landmark registration: TRE formula, wrong-divot flag, touch detection, matching, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.rigid import register_rigid
from uscal.calib.stylus.landmarks import (
    DetectionParameters,
    LandmarkOptions,
    detect_touches,
    expected_tre_mm,
    match_touches,
    register_landmarks,
)
from uscal.calib.stylus.phantom_registration import register_phantom
from uscal.calib.validation import phantom_to_reference_error as volume_error
from uscal.cli import main
from uscal.phantoms.builtin import builtin_phantom
from uscal.phantoms.plus_xml import read_phantom_definition
from uscal.simulate.stylus import simulate_landmark_recording
from uscal.trackers.io import write_sequence

LANDMARK_CONFIG = "PlusDeviceSet_fCal_Sim_RecordPhantomLandmarks.xml"


def _apply(t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ t[:3, :3].T + t[:3, 3]


@pytest.fixture(scope="module")
def fcal20():
    return builtin_phantom("fcal-2.0").definition


# ------------------------------------------------------------------------ TRE formula


def test_expected_tre_matches_monte_carlo(rng, random_rigid):
    # Fitzpatrick 1998: the formula is the RMS TRE over FLE realisations
    fiducials = np.array(
        [
            [104.3, 5, 20],
            [104.3, 45, 20],
            [104.3, 45, 0],
            [104.3, -5, 0],
            [-34.3, 45, 15],
            [-34.3, -5, 20],
            [-34.3, -5, 0],
            [-34.3, 45, 0],
        ]
    )
    targets = np.array([[35.0, 20.0, 10.0], [60.0, 0.0, 20.0], [200.0, 20.0, 10.0]])
    fle = 0.5
    truth = random_rigid()
    errors = []
    for _ in range(3000):
        noisy = _apply(truth, fiducials) + rng.normal(0, fle / np.sqrt(3), fiducials.shape)
        reg = register_rigid(fiducials, noisy)
        errors.append(
            np.linalg.norm(_apply(reg.source_to_target, targets) - _apply(truth, targets), axis=1)
        )
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    predicted = expected_tre_mm(fiducials, targets, fle)
    # 3000 trials: the RMS is known to about 1.5 %; the formula is first order
    np.testing.assert_allclose(rms, predicted, rtol=0.06)
    assert predicted[2] > predicted[0]  # far from the fiducials' centroid it grows


# ------------------------------------------------------------------- register_landmarks


def test_register_landmarks_flags_and_drops_wrong_divot(rng, random_rigid, fcal20):
    truth = random_rigid()
    lms = fcal20.landmark_positions_mm
    pts = _apply(truth, lms) + rng.normal(0, 0.1, lms.shape)
    pts[2] += [0.0, 5.0, 0.0]  # the wrong divot, 5 mm off
    names = [lm.name for lm in fcal20.landmarks]
    reg = register_landmarks(lms, pts, names=names)
    assert reg.flagged.tolist() == [i == 2 for i in range(8)]
    assert not reg.used[2] and reg.used.sum() == 7
    assert reg.residuals_mm[2] == pytest.approx(5.0, abs=0.5)
    assert reg.fre_max_mm < 0.5  # over the landmarks used
    assert "landmark #3" in reg.warnings[0] and "wrong divot" in reg.warnings[0]
    err, ang = volume_error(fcal20, reg.phantom_to_reference, truth)
    assert err < 0.3 and ang < 0.3
    kept = register_landmarks(lms, pts, names=names, options=LandmarkOptions(reject_outliers=False))
    assert kept.flagged[2] and kept.used.all()
    assert volume_error(fcal20, kept.phantom_to_reference, truth)[0] > err


def test_register_landmarks_fle_and_tre(rng, random_rigid, fcal20):
    truth = random_rigid()
    lms = fcal20.landmark_positions_mm
    pts = _apply(truth, lms) + rng.normal(0, 0.2, lms.shape)
    wires = np.array([w.front_mm for w in fcal20.wires])
    reg = register_landmarks(lms, pts, targets_mm=wires, target_names=fcal20.wire_names)
    assert not reg.flagged.any() and reg.used.all()
    assert reg.fle_estimated
    # FLE = FRE_rms sqrt(N / (N - 2)), FLE is 0.35 mm RMS here; 8 points: a rough estimate
    assert reg.fle_mm == pytest.approx(reg.fre_rms_mm * np.sqrt(8 / 6))
    assert 0.15 < reg.fle_mm < 0.6
    np.testing.assert_allclose(reg.tre_mm, expected_tre_mm(lms, wires, reg.fle_mm))
    given = register_landmarks(lms, pts, options=LandmarkOptions(fle_mm=0.5), targets_mm=wires)
    assert not given.fle_estimated and given.fle_mm == 0.5
    d = reg.to_dict()
    assert d["error_mm"] == reg.fre_mean_mm
    assert set(d["tre_mm"]["targets"]) == set(fcal20.wire_names)


def test_register_landmarks_refuses_few_or_coplanar(fcal20):
    lms = fcal20.landmark_positions_mm
    with pytest.raises(DegenerateDataError, match="at least 4 landmarks, got 3"):
        register_landmarks(lms[:3], lms[:3])
    z0 = lms[lms[:, 2] == 0.0]  # #3, #4, #7, #8 lie in the plane z = 0
    assert len(z0) == 4
    with pytest.raises(DegenerateDataError, match="coplanar"):
        register_landmarks(z0, z0)
    with pytest.raises(InputError, match="same shape"):
        register_landmarks(lms, lms[:5])


# ----------------------------------------------------------------------- matching


def test_match_touches_any_order_and_subset(rng, random_rigid, fcal20):
    lms = fcal20.landmark_positions_mm
    truth = random_rigid()
    order = np.array([6, 1, 4, 0, 3])
    pts = _apply(truth, lms[order]) + rng.normal(0, 0.2, (5, 3))
    stray = _apply(truth, np.array([[40.0, 120.0, -60.0]]))  # the stylus resting elsewhere
    assignment = match_touches(np.r_[pts, stray], lms)
    assert assignment.tolist() == [*order.tolist(), -1]


def test_match_touches_refuses_foreign_geometry(rng):
    lms = np.array([[0, 0, 0], [100, 0, 0], [0, 60, 0], [0, 0, 40], [100, 60, 40]], float)
    points = rng.uniform(-300, 300, (5, 3))
    with pytest.raises(DegenerateDataError, match="match no part of the phantom's landmark"):
        match_touches(points, lms)


def test_match_touches_refuses_symmetric_subset(random_rigid):
    # four corners of a rectangle: a 180-degree turn matches them just as well
    lms = np.array([[0, 0, 0], [80, 0, 0], [80, 40, 0], [0, 40, 0], [30, 70, 25]], float)
    points = _apply(random_rigid(), lms[:4])
    with pytest.raises(DegenerateDataError, match="more than one way"):
        match_touches(points, lms)


# ----------------------------------------------------------------- detection, workflow


@pytest.fixture(scope="module")
def recording(fcal20):
    """Five landmarks in a shuffled order, the third touch in the wrong divot."""
    return simulate_landmark_recording(
        fcal20,
        order=["#7", "#2", "#5", "#1", "#4"],
        wrong_touch=2,
        dwell_s=3.0,
        swing_deg=40.0,
        position_noise_mm=0.2,
        seed=21,
    )


def test_detect_touches_finds_every_dwell(recording):
    poses = recording.stylus_to_reference
    det = detect_touches(
        poses, recording.sequence.timestamps_s, recording.tip_mm + np.array([0.4, -0.3, 0.6])
    )
    assert len(det.touches) == 5
    assert det.tip_refined
    assert np.linalg.norm(det.tip_mm - recording.tip_mm) < 0.4
    for touch, (start, stop), truth in zip(
        det.touches, recording.touch_frames, recording.touch_points_mm
    ):
        assert start <= touch.frames[0] and touch.frames[-1] < stop  # inside the true dwell
        assert len(touch.frames) > 0.6 * (stop - start)
        assert np.linalg.norm(touch.pivot_mm - truth) < 0.5
        assert touch.shaft_motion_mm > 30.0


def test_register_phantom_from_recording(recording, fcal20):
    rec = recording
    n = rec.sequence.n_frames
    res = register_phantom(
        rec.stylus_to_reference,
        np.ones(n, bool),
        rec.sequence.timestamps_s,
        fcal20,
        tip_mm=rec.tip_mm + np.array([0.4, -0.3, 0.6]),
        tip_sd_mm=np.full(3, 0.4),  # reported with the given tip
    )
    assert res.touch_landmarks == rec.touch_names
    # both tips went through the registration; the kept one is named and first
    assert [c.source for c in res.candidates] == [
        res.tip_source, "refined" if res.tip_source == "given" else "given"
    ]
    given = next(c for c in res.candidates if c.source == "given")
    np.testing.assert_allclose(given.tip_sd_mm, 0.4)
    reg = res.registration
    assert reg.names == tuple(sorted(rec.touch_names, key=lambda s: int(s[1:])))
    assert reg.flagged.tolist() == [name == "#5" for name in reg.names]
    assert reg.used.sum() == 4
    # four landmarks left (#1 #2 #4 #7): the error over the volume is larger than with all 8
    err, ang = volume_error(fcal20, res.phantom_to_reference, rec.phantom_to_reference)
    assert err < 1.0 and ang < 0.5
    assert any("landmarks not touched: #3, #6, #8" in w for w in res.warnings)
    data = res.to_dict()
    assert data["schema"] == "uscal.phantom_registration/1"
    assert [t["landmark"] for t in data["touches"]] == list(rec.touch_names)


def test_short_touches_keep_the_given_tip(fcal20):
    # 2 s dwells with a 25 degree swing fix the tip to ~0.4 mm: worse than a pivot calibration
    rec = simulate_landmark_recording(
        fcal20, dwell_s=2.0, swing_deg=25.0, position_noise_mm=0.25, seed=2
    )
    n = rec.sequence.n_frames
    given = rec.tip_mm + np.array([0.05, -0.05, 0.1])
    res = register_phantom(
        rec.stylus_to_reference, np.ones(n, bool), rec.sequence.timestamps_s, fcal20, tip_mm=given
    )
    assert res.tip_source == "given"
    np.testing.assert_array_equal(res.tip_mm, given)
    refined = res.candidates[1]
    assert refined.source == "refined" and np.linalg.norm(refined.tip_mm - given) > 0.1
    assert res.decision.loo_improvement < 0.2  # not 20 % better held out
    assert res.decision.reason.startswith("kept the given tip: LOO ")
    assert res.touch_landmarks == rec.touch_names


def test_register_phantom_without_stylus_calibration(fcal20):
    rec = simulate_landmark_recording(fcal20, dwell_s=3.0, swing_deg=40.0, seed=3)
    n = rec.sequence.n_frames
    res = register_phantom(
        rec.stylus_to_reference, np.ones(n, bool), rec.sequence.timestamps_s, fcal20
    )
    assert res.tip_source == "estimated"
    assert np.linalg.norm(res.tip_mm - rec.tip_mm) < 0.4
    assert sorted(res.registration.names) == sorted(lm.name for lm in fcal20.landmarks)
    err, ang = volume_error(fcal20, res.phantom_to_reference, rec.phantom_to_reference)
    assert err < 0.3 and ang < 0.3


def test_register_phantom_too_few_touches(fcal20):
    rec = simulate_landmark_recording(fcal20, order=[0, 1, 4], dwell_s=2.5, seed=5)
    n = rec.sequence.n_frames
    with pytest.raises(
        DegenerateDataError, match="found 3 landmark touches in the recording, need at least 4"
    ):
        register_phantom(
            rec.stylus_to_reference,
            np.ones(n, bool),
            rec.sequence.timestamps_s,
            fcal20,
            tip_mm=rec.tip_mm,
        )


def test_detection_parameters_checked():
    with pytest.raises(InputError, match="tip_box_mm must be a positive number"):
        DetectionParameters(tip_box_mm=0.0)
    with pytest.raises(InputError, match="must exceed filter_window_s"):
        DetectionParameters(detection_time_s=0.1)


# ------------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def files(tmp_path_factory, recording):
    folder = tmp_path_factory.mktemp("landmarks")
    path = folder / "landmarks.igs.mha"
    write_sequence(recording.sequence, path)
    stylus = folder / "stylus.json"
    from uscal.calib.stylus.pivot import stylus_tip_to_stylus

    stylus.write_text(
        json.dumps(
            {
                "schema": "uscal.pivot/1",
                "StylusTipToStylus": stylus_tip_to_stylus(
                    recording.tip_mm + np.array([0.2, 0.1, -0.3])
                ).tolist(),
                "error_mm": 0.4,
                "tip_sd_mm": [0.2, 0.2, 0.2],
            }
        )
    )
    return path, stylus


def test_cli_register_phantom_builtin_then_nwire_config(files, recording, tmp_path, fcal20):
    from uscal.calib.nwire.config import read_calibration_config

    path, stylus = files
    out, xml = tmp_path / "phantom.json", tmp_path / "phantom.xml"
    argv = [
        "register-phantom",
        str(path),
        "--phantom",
        "fcal-2.0",
        "--stylus-calibration",
        str(stylus),
        "-o",
        str(out),
        "--plus-xml",
        str(xml),
    ]
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["schema"] == "uscal.phantom_registration/1"
    candidates = data["stylus"]["candidates"]
    assert sorted(c["source"] for c in candidates) == ["given", "refined"]
    assert candidates[0]["kept"] and not candidates[1]["kept"]
    assert data["stylus"]["StylusTipToStylus_source"] == candidates[0]["source"]
    flagged = [lm["name"] for lm in data["landmarks"] if lm["flagged"]]
    assert flagged == ["#5"]
    config = read_calibration_config(xml)  # what uscal nwire --config reads
    np.testing.assert_allclose(config.phantom_to_reference, data["PhantomToReference"], rtol=1e-12)
    assert config.phantom_to_reference_error_mm == pytest.approx(data["error_mm"])
    assert config.phantom == fcal20
    err, _ = volume_error(fcal20, config.phantom_to_reference, recording.phantom_to_reference)
    assert err < 1.0  # four landmarks used, as above


def test_cli_register_phantom_copies_plus_config(files, recording, plus_dir, tmp_path):
    import xml.etree.ElementTree as ET

    from uscal.calib.nwire.config import read_calibration_config

    path, stylus = files
    source = plus_dir / LANDMARK_CONFIG
    out, xml = tmp_path / "phantom.json", tmp_path / "config.xml"
    argv = [
        "register-phantom",
        str(path),
        "--config",
        str(source),
        "--stylus-calibration",
        str(stylus),
        "-o",
        str(out),
        "--plus-xml",
        str(xml),
    ]
    assert main(argv) == 0
    root = ET.parse(xml).getroot()
    assert root.find("DataCollection/Device").get("SequenceFile") == (
        "EightLandmarkPointsTrackedForPhantomRegistration.igs.mha"
    )
    transforms = [(t.get("From"), t.get("To")) for t in root.iter("Transform")]
    assert sorted(transforms) == [("Phantom", "Reference"), ("StylusTip", "Stylus")]
    config = read_calibration_config(xml)
    assert config.phantom == read_phantom_definition(source)
    np.testing.assert_allclose(
        config.phantom_to_reference, json.loads(out.read_text())["PhantomToReference"]
    )


def test_cli_register_phantom_errors(files, real_capture_path, plus_dir, tmp_path, capsys):
    path, stylus = files
    out, xml = tmp_path / "phantom.json", tmp_path / "phantom.xml"
    # the config's own stylus (tip along x, 108 mm) is not the simulated one: no touch fits
    argv = [
        "register-phantom",
        str(path),
        "--config",
        str(plus_dir / LANDMARK_CONFIG),
        "-o",
        str(out),
        "--plus-xml",
        str(xml),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("uscal: error: found 0 landmark touches") and "\n" not in err
    # a real PLUS capture whose stylus lies still
    argv = [
        "register-phantom",
        str(real_capture_path),
        "--config",
        str(plus_dir / LANDMARK_CONFIG),
        "-o",
        str(out),
        "--plus-xml",
        str(xml),
    ]
    assert main(argv) == 2
    assert "found 0 landmark touches" in capsys.readouterr().err
    # a recording without the named stylus
    argv = [
        "register-phantom",
        str(path),
        "--phantom",
        "fcal-2.0",
        "--stylus",
        "Pointer",
        "--stylus-calibration",
        str(stylus),
        "-o",
        str(out),
    ]
    assert main(argv) == 2
    assert "no PointerToReference in the recording" in capsys.readouterr().err
    assert not out.exists() and not xml.exists()
    assert list(tmp_path.iterdir()) == []


def test_cli_needs_a_phantom(files, capsys):
    path, _ = files
    with pytest.raises(SystemExit) as exc:
        main(["register-phantom", str(path), "-o", "x.json"])
    assert exc.value.code == 2
    assert "one of the arguments --config --phantom is required" in capsys.readouterr().err


def test_landmark_config_is_real_plus_data(plus_dir, fcal20):
    # the PLUS landmark config's phantom is the built-in fCal 2.0
    assert read_phantom_definition(Path(plus_dir) / LANDMARK_CONFIG).landmarks == fcal20.landmarks


def test_cli_wrong_phantom(files, tmp_path, capsys):
    # an fCal 2.0 session registered against the fCal 3.1 landmarks
    path, stylus = files
    out = tmp_path / "phantom.json"
    argv = ["register-phantom", str(path), "--phantom", "fcal-3.1",
            "--stylus-calibration", str(stylus), "-o", str(out)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "match no part of the phantom's landmark geometry" in err
    assert not out.exists()


def test_noise_free_recording_is_exact(fcal20):
    # the simulator's frames and the whole chain agree exactly without noise
    rec = simulate_landmark_recording(
        fcal20,
        order=[2, 0, 6, 5, 1],
        dwell_s=2.0,
        position_noise_mm=0.0,
        divot_error_mm=0.0,
        seed=8,
    )
    n = rec.sequence.n_frames
    res = register_phantom(
        rec.stylus_to_reference,
        np.ones(n, bool),
        rec.sequence.timestamps_s,
        fcal20,
        tip_mm=rec.tip_mm,
    )
    np.testing.assert_allclose(res.phantom_to_reference, rec.phantom_to_reference, atol=1e-6)
    np.testing.assert_allclose(res.tip_mm, rec.tip_mm, atol=1e-6)
    assert res.registration.fre_max_mm < 1e-6
    assert res.touch_landmarks == rec.touch_names


def test_cli_uses_the_configs_stylus_and_keeps_its_axes(plus_dir, fcal20, tmp_path):
    # a stylus like the one of PLUS's landmark config (tip along the marker's x axis, 2009)
    import xml.etree.ElementTree as ET

    from uscal.trackers.repository import read_coordinate_definitions

    source = plus_dir / LANDMARK_CONFIG
    plus_tip, _ = read_coordinate_definitions(source).get_transform("StylusTipToStylus")
    rec = simulate_landmark_recording(
        fcal20, tip_mm=plus_tip[:3, 3], dwell_s=3.0, swing_deg=40.0, position_noise_mm=0.1, seed=12
    )
    path = tmp_path / "touches.igs.mha"
    write_sequence(rec.sequence, path)
    out, xml = tmp_path / "phantom.json", tmp_path / "config.xml"
    argv = ["register-phantom", str(path), "--config", str(source), "-o", str(out),
            "--plus-xml", str(xml)]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert data["stylus"]["calibration_file"] == str(source)
    assert data["stylus"]["StylusTipToStylus_source"] in ("given", "refined")
    err, ang = volume_error(fcal20, np.array(data["PhantomToReference"]), rec.phantom_to_reference)
    assert err < 0.3 and ang < 0.3
    written = ET.parse(xml).getroot().find("CoordinateDefinitions")
    tips = [t for t in written.findall("Transform") if t.get("From") == "StylusTip"]
    assert len(tips) == 1
    matrix = np.array([float(v) for v in tips[0].get("Matrix").split()]).reshape(4, 4)
    # the config's axes kept as written (the repository holds them projected to a rotation)
    raw = next(
        t for t in ET.parse(source).getroot().iter("Transform") if t.get("From") == "StylusTip"
    )
    raw_matrix = np.array([float(v) for v in raw.get("Matrix").split()]).reshape(4, 4)
    np.testing.assert_array_equal(matrix[:3, :3], raw_matrix[:3, :3])
    np.testing.assert_allclose(matrix[:3, :3], plus_tip[:3, :3], atol=1e-6)
    np.testing.assert_allclose(matrix[:3, 3], data["stylus"]["tip_mm"])
