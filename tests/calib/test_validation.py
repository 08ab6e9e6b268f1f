"""Tests of uscal.calib.validation and `uscal validate` (truth, capture and points modes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.config import read_calibration_config
from uscal.calib.nwire.options import NWireOptions
from uscal.calib.validation import (
    phantom_to_reference_error,
    read_truth_json,
    read_validation_points,
    validate_against_truth,
    validate_on_sequence,
    validate_points,
)
from uscal.cli import main
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.nwire import simulate_nwire_capture, write_simulated_capture
from uscal.trackers.io import read_sequence

SMALL = {"image_size_px": (400, 300), "spacing_mm_per_px": (0.16, 0.15)}


def _image_to_probe(rng: np.random.Generator, spacing=(0.16, 0.15)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.uniform(-50, 50, 3)
    m[:3, 0] *= spacing[0]
    m[:3, 1] *= spacing[1]
    return m


def _result_json(path: Path, image_to_probe: np.ndarray, **extra) -> Path:
    data = {"schema": "uscal.nwire/1", "ImageToProbe": image_to_probe.tolist(), **extra}
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


# ------------------------------------------------------------------- truth mode


def test_exact_calibration_has_zero_error(rng: np.random.Generator) -> None:
    true = _image_to_probe(rng)
    r = validate_against_truth(true, true, (400, 300))
    assert r.mapped_max_mm == pytest.approx(0.0, abs=1e-12)
    assert r.rotation_error_deg == pytest.approx(0.0, abs=1e-6)
    assert r.spacing_error_percent == pytest.approx((0.0, 0.0), abs=1e-12)


def test_translation_rotation_and_spacing_errors(rng: np.random.Generator) -> None:
    true = _image_to_probe(rng)
    # a pure shift of 0.2 mm: every grid point moves 0.2 mm
    shifted = true.copy()
    shifted[:3, 3] += [0.2, 0.0, 0.0] @ Rotation.random(random_state=rng).as_matrix()
    r = validate_against_truth(shifted, true, (400, 300))
    assert (r.mapped_mean_mm, r.mapped_max_mm) == pytest.approx((0.2, 0.2), rel=1e-9)
    assert r.translation_error_mm == pytest.approx(0.2, rel=1e-9)
    # a rotation by 0.1 deg about the image normal through the first pixel:
    # the farthest grid point (the far corner) moves by angle x its distance
    angle = np.deg2rad(0.1)
    normal = true[:3, 2] / np.linalg.norm(true[:3, 2])
    turned = true.copy()
    turned[:3, :3] = Rotation.from_rotvec(angle * normal).as_matrix() @ true[:3, :3]
    r = validate_against_truth(turned, true, (400, 300))
    corner_mm = np.hypot(399 * 0.16, 299 * 0.15)
    assert r.mapped_max_mm == pytest.approx(2 * np.sin(angle / 2) * corner_mm, rel=1e-9)
    assert r.rotation_error_deg == pytest.approx(0.1, rel=1e-6)
    assert r.translation_error_mm == pytest.approx(0.0, abs=1e-12)
    # 1 % too large along u only
    scaled = true.copy()
    scaled[:3, 0] *= 1.01
    r = validate_against_truth(scaled, true, (400, 300))
    assert r.spacing_error_percent == pytest.approx((1.0, 0.0), abs=1e-9)
    assert r.mapped_max_mm == pytest.approx(0.01 * 399 * 0.16, rel=1e-9)
    assert r.rotation_error_deg == pytest.approx(0.0, abs=1e-6)


def test_sheared_estimate_uses_the_nearest_rotation(rng: np.random.Generator) -> None:
    true = _image_to_probe(rng)
    sheared = true.copy()
    sheared[:3, 1] += 0.001 * true[:3, 0] / np.linalg.norm(true[:3, 0])
    r = validate_against_truth(sheared, true, (400, 300))
    assert 0.0 < r.rotation_error_deg < 0.5
    assert np.isfinite(r.mapped_mean_mm)


def test_lag_error(rng: np.random.Generator) -> None:
    true = _image_to_probe(rng)
    r = validate_against_truth(true, true, (400, 300), tracker_lag_s=0.03, true_tracker_lag_s=0.02)
    assert r.tracker_lag_error_s == pytest.approx(0.01)
    assert validate_against_truth(true, true, (400, 300)).tracker_lag_error_s is None


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory: pytest.TempPathFactory):
    """A small simulated fCal 2.0 capture written to files, and its calibration."""
    folder = tmp_path_factory.mktemp("capture")
    capture = simulate_nwire_capture(
        builtin_phantom("fcal-2.0"), seed=3, n_frames=50, tracker_noise_mm=0.1, **SMALL
    )
    files = write_simulated_capture(capture, folder)
    config = read_calibration_config(files.config)
    result = calibrate_nwire(
        read_sequence(files.capture),
        config.phantom,
        config.phantom_to_reference,
        options=NWireOptions(segmentation=config.segmentation),
    )
    result_path = folder / "result.json"
    result_path.write_text(json.dumps(result.to_dict()), encoding="utf-8")
    return capture, files, result, result_path


def test_read_truth_json_round_trip(small_capture) -> None:
    capture, files, _, _ = small_capture
    truth = read_truth_json(files.truth)
    g = capture.geometry
    np.testing.assert_allclose(truth.image_to_probe, g.image_to_probe)
    np.testing.assert_allclose(truth.phantom_to_reference, g.phantom_to_reference)
    assert truth.image_size == (400, 300)
    assert truth.wires == g.wire_names
    np.testing.assert_allclose(truth.points_px, g.points_px)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("not json", "not JSON"),
        ('{"schema": "uscal.nwire/1"}', "schema must be 'uscal.truth/1'"),
        ('{"schema": "uscal.truth/1"}', "no ImageToProbe"),
        (
            '{"schema": "uscal.truth/1", "ImageToProbe": [[1, 0], [0, 1]]}',
            r"ImageToProbe must have shape \(4, 4\)",
        ),
    ],
)
def test_read_truth_json_errors(tmp_path: Path, content: str, match: str) -> None:
    path = tmp_path / "truth.json"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(InputError, match=match):
        read_truth_json(path)
    with pytest.raises(InputError, match="no such file"):
        read_truth_json(tmp_path / "missing.json")


def test_read_truth_json_bad_points(small_capture, tmp_path: Path) -> None:
    data = json.loads(small_capture[1].truth.read_text(encoding="utf-8"))
    data["points"][0] = data["points"][0][:3]
    path = tmp_path / "truth.json"
    path.write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(InputError, match=r"points\[0\] must hold one \[u, v\] or null per wire"):
        read_truth_json(path)


# ------------------------------------------------------------ the main accuracy claim


def _calibrate_simulated(phantom: str, seed: int, **options) -> tuple[float, float, float]:
    capture = simulate_nwire_capture(builtin_phantom(phantom), seed=seed, **SMALL, **options)
    g = capture.geometry
    from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
    from uscal.simulate.nwire import device_set_config

    element = device_set_config(capture).find("Segmentation")
    result = calibrate_nwire(
        capture.to_sequence(),
        g.phantom,
        g.phantom_to_reference,
        options=NWireOptions(segmentation=segmentation_parameters_from_element(element)),
    )
    v = validate_against_truth(result.image_to_probe, g.image_to_probe, g.image_size_px)
    return v.mapped_mean_mm, v.mapped_max_mm, result.calibration.segmented / g.n_frames


@pytest.mark.parametrize(("phantom", "seed"), [("fcal-2.0", 0), ("fcal-2.0", 1), ("fcal-3.1", 2)])
def test_nwire_recovers_the_truth_with_realistic_noise(phantom: str, seed: int) -> None:
    """Polaris-like marker noise (0.1 mm) on both tools, 0.5 ms jitter, 150 frames."""
    mean, worst, segmented = _calibrate_simulated(
        phantom, seed, n_frames=150, tracker_noise_mm=0.1, timestamp_jitter_s=0.0005
    )
    assert segmented > 0.9
    assert mean <= 0.1
    assert worst <= 0.3


@pytest.mark.parametrize("phantom", ["fcal-2.0", "fcal-3.1"])
def test_nwire_recovers_the_truth_with_image_noise_only(phantom: str) -> None:
    mean, worst, _ = _calibrate_simulated(
        phantom, 4, n_frames=60, tracker_noise_mm=0.0, timestamp_jitter_s=0.0
    )
    assert mean <= 0.02
    assert worst <= 0.05


# ---------------------------------------------------------------- capture mode


def test_validation_on_an_independent_capture(small_capture) -> None:
    capture, files, result, _ = small_capture
    # a second capture of the same setup (same truth chain), another motion
    other = simulate_nwire_capture(
        builtin_phantom("fcal-2.0"),
        seed=30,
        n_frames=30,
        tracker_noise_mm=0.1,
        image_to_probe=capture.geometry.image_to_probe,
        phantom_to_reference=capture.geometry.phantom_to_reference,
        reference_to_tracker=capture.geometry.reference_to_tracker,
        **SMALL,
    )
    config = read_calibration_config(files.config)
    good = validate_on_sequence(
        result.image_to_probe,
        other.to_sequence(),
        config.phantom,
        config.phantom_to_reference,
        segmentation=config.segmentation,
    )
    assert good.metrics.segmented >= 25
    assert good.metrics.pre3d.mean_mm < 0.5
    # a calibration 1 mm off along the image normal is seen by PRE3D
    off = result.image_to_probe.copy()
    off[:3, 3] += 1.0 * off[:3, 2]
    bad = validate_on_sequence(
        off,
        other.to_sequence(),
        config.phantom,
        config.phantom_to_reference,
        segmentation=config.segmentation,
    )
    assert bad.metrics.pre3d.mean_mm > good.metrics.pre3d.mean_mm + 0.3
    d = good.to_dict()
    assert d["segmented"] == good.metrics.segmented and "pre3d_mm" in d


# ----------------------------------------------------------------- points mode


def _pra_points(rng: np.random.Generator, image_to_probe: np.ndarray, n: int = 20):
    uv = np.column_stack([rng.uniform(0, 399, n), rng.uniform(0, 299, n)])
    p2r = np.array([np.eye(4) for _ in range(n)])
    p2r[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    p2r[:, :3, 3] = rng.normal(0, 100, (n, 3))
    image = np.column_stack([uv, np.zeros(n), np.ones(n)])
    reference = np.einsum("nij,nj->ni", p2r @ image_to_probe, image)[:, :3]
    return uv, p2r, reference


def test_point_reconstruction_accuracy(rng: np.random.Generator) -> None:
    m = _image_to_probe(rng)
    uv, p2r, reference = _pra_points(rng, m)
    exact = validate_points(m, uv, p2r, reference)
    assert exact.distances_mm.max() < 1e-9
    offset = rng.normal(0, 1, 3)
    offset *= 0.5 / np.linalg.norm(offset)
    shifted = validate_points(m, uv, p2r, reference + offset)
    np.testing.assert_allclose(shifted.distances_mm, 0.5, rtol=1e-9)
    d = shifted.to_dict()
    assert d["n"] == 20 and d["pra_mm"]["mean"] == pytest.approx(0.5)
    with pytest.raises(InputError, match="must describe the same N"):
        validate_points(m, uv[:3], p2r, reference)


def _write_points_csv(path: Path, uv, p2r, reference, form: str) -> Path:
    import pandas as pd

    table = pd.DataFrame(
        {
            "u_px": uv[:, 0],
            "v_px": uv[:, 1],
            "x_mm": reference[:, 0],
            "y_mm": reference[:, 1],
            "z_mm": reference[:, 2],
        }
    )
    if form == "matrix":
        for r in range(3):
            for c in range(4):
                table[f"m{r}{c}"] = p2r[:, r, c]
    else:
        q = Rotation.from_matrix(p2r[:, :3, :3]).as_quat()  # xyzw
        for i, name in enumerate(("tx_mm", "ty_mm", "tz_mm")):
            table[name] = p2r[:, i, 3]
        table["qw"], table["qx"], table["qy"], table["qz"] = q[:, 3], q[:, 0], q[:, 1], q[:, 2]
    table.to_csv(path, index=False, float_format="%.12g")
    return path


@pytest.mark.parametrize("form", ["matrix", "quaternion"])
def test_read_validation_points(rng: np.random.Generator, tmp_path: Path, form: str) -> None:
    m = _image_to_probe(rng)
    uv, p2r, reference = _pra_points(rng, m)
    path = _write_points_csv(tmp_path / "points.csv", uv, p2r, reference, form)
    uv2, p2r2, ref2 = read_validation_points(path)
    np.testing.assert_allclose(uv2, uv)
    np.testing.assert_allclose(p2r2, p2r, atol=1e-9)
    np.testing.assert_allclose(ref2, reference)


def test_read_validation_points_errors(rng: np.random.Generator, tmp_path: Path) -> None:
    m = _image_to_probe(rng)
    uv, p2r, reference = _pra_points(rng, m, n=3)
    path = tmp_path / "p.csv"
    path.write_text("u_px,v_px,x_mm\n1,2,3\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"p\.csv: needs columns"):
        read_validation_points(path)
    bad = p2r.copy()
    bad[1, :3, :3] *= 1.01
    _write_points_csv(path, uv, bad, reference, "matrix")
    with pytest.raises(InputError, match="row 3: the ProbeToReference is not rigid"):
        read_validation_points(path)
    text = path.read_text(encoding="utf-8").splitlines()
    text[1] = "a" + text[1]
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    with pytest.raises(InputError, match="must be numbers"):
        read_validation_points(path)
    with pytest.raises(InputError, match="no such file"):
        read_validation_points(tmp_path / "none.csv")


# ----------------------------------------------------------------------- CLI


def test_cli_truth_mode(small_capture, capsys: pytest.CaptureFixture[str]) -> None:
    _, files, _, result_path = small_capture
    code = main(["validate", str(result_path), "--truth", str(files.truth)])
    out = capsys.readouterr().out
    assert code == 0
    assert "mapped image points over a 9x9 grid of 400x300 px" in out
    assert (
        main(["validate", str(result_path), "--truth", str(files.truth), "--tolerance-mm", "1.0"])
        == 0
    )
    assert "PASS: mean mapped-point error" in capsys.readouterr().out
    code = main(
        [
            "validate",
            str(result_path),
            "--truth",
            str(files.truth),
            "--tolerance-mm",
            "0.0001",
            "--statistic",
            "max",
            "--json",
        ]
    )
    data = json.loads(capsys.readouterr().out)
    assert code == 1
    assert data["schema"] == "uscal.validation/1" and data["mode"] == "truth"
    assert data["check"]["pass"] is False
    assert data["check"]["value_mm"] == pytest.approx(data["mapped_points_mm"]["max"])


def test_cli_capture_mode(small_capture, capsys: pytest.CaptureFixture[str]) -> None:
    _, files, _, result_path = small_capture
    code = main(
        [
            "validate",
            str(result_path),
            "--capture",
            str(files.capture),
            "--config",
            str(files.config),
            "--tolerance-mm",
            "2",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    assert "PRE3D" in out and "PASS: mean PRE3D" in out


def test_cli_points_mode(rng, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = _image_to_probe(rng)
    uv, p2r, reference = _pra_points(rng, m)
    points = _write_points_csv(
        tmp_path / "points.csv", uv, p2r, reference + np.array([0.3, 0, 0]), "matrix"
    )
    result = _result_json(tmp_path / "result.json", m)
    assert main(["validate", str(result), "--points", str(points), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["mode"] == "points"
    assert data["pra_mm"]["mean"] == pytest.approx(0.3, rel=1e-6)
    assert main(["validate", str(result), "--points", str(points), "--tolerance-mm", "0.2"]) == 1
    assert "FAIL: mean PRA 0.300 mm > 0.2 mm" in capsys.readouterr().out


def test_cli_bad_input(small_capture, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, files, _, result_path = small_capture
    assert main(["validate", str(result_path), "--capture", str(files.capture)]) == 2
    assert "--capture needs --config" in capsys.readouterr().err
    assert main(["validate", str(tmp_path / "none.json"), "--truth", str(files.truth)]) == 2
    assert "none.json: no such file" in capsys.readouterr().err
    other = _result_json(tmp_path / "r.json", np.diag([0.16, 0.15, 1, 1]), image_size=[640, 480])
    assert main(["validate", str(other), "--truth", str(files.truth)]) == 2
    assert "image_size is 640x480 px but the images of" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["validate", str(result_path)])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["validate", str(result_path), "--truth", str(files.truth), "--tolerance-mm", "-1"])
    assert exc.value.code == 2


def test_simulated_lag_is_recovered_with_its_sign() -> None:
    """The simulator's and the solver's lag conventions agree (DESIGN.md: > 0 = tracker late)."""
    from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
    from uscal.simulate.nwire import device_set_config

    capture = simulate_nwire_capture(
        builtin_phantom("fcal-2.0"),
        seed=3,
        n_frames=100,
        tracker_noise_mm=0.1,
        tracker_lag_s=0.05,
        **SMALL,
    )
    g = capture.geometry
    params = segmentation_parameters_from_element(device_set_config(capture).find("Segmentation"))
    result = calibrate_nwire(
        capture.to_sequence(),
        g.phantom,
        g.phantom_to_reference,
        options=NWireOptions(segmentation=params, estimate_lag=True),
    )
    assert result.tracker_lag_s == pytest.approx(0.05, abs=0.005)
    v = validate_against_truth(
        result.image_to_probe,
        g.image_to_probe,
        g.image_size_px,
        tracker_lag_s=result.tracker_lag_s,
        true_tracker_lag_s=0.05,
    )
    assert abs(v.tracker_lag_error_s) < 0.005
    assert v.mapped_mean_mm < 0.15


def test_capture_mode_on_the_real_plus_capture(
    real_capture_path: Path, fcal20_config_path: Path
) -> None:
    """On the calibration capture itself, validation reproduces the calibration-set figures."""
    sequence = read_sequence(real_capture_path)
    config = read_calibration_config(fcal20_config_path)
    result = calibrate_nwire(
        sequence,
        config.phantom,
        config.phantom_to_reference,
        options=NWireOptions(segmentation=config.segmentation),
    )
    check = validate_on_sequence(
        result.image_to_probe,
        sequence,
        config.phantom,
        config.phantom_to_reference,
        segmentation=config.segmentation,
        tracker_lag_s=result.tracker_lag_s,
    )
    cal = result.calibration
    assert check.metrics.segmented == cal.segmented >= 180
    assert check.metrics.pre3d.mean_mm == pytest.approx(cal.pre3d.mean_mm, rel=1e-9)
    assert check.metrics.reprojection.rms_mm == pytest.approx(cal.reprojection.rms_mm, rel=1e-9)
    # PLUS's own linear calibration reports 0.479 +- 0.227 mm on this capture
    assert 0.2 < check.metrics.pre3d.mean_mm < 0.8


def test_speed_of_sound_correction_recovers_the_tissue_calibration() -> None:
    """In water (1480 m/s) the images stretch by 1540/1480; --speed-of-sound undoes it."""
    from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
    from uscal.simulate.nwire import device_set_config

    capture = simulate_nwire_capture(
        builtin_phantom("fcal-2.0"),
        seed=6,
        n_frames=60,
        tracker_noise_mm=0.0,
        timestamp_jitter_s=0.0,
        speed_of_sound_m_per_s=1480.0,
        **SMALL,
    )
    g = capture.geometry
    assert g.imaging_spacing_mm_per_px[1] == pytest.approx(0.15 * 1480 / 1540)
    params = segmentation_parameters_from_element(device_set_config(capture).find("Segmentation"))
    errors = {}
    for speed in (1540.0, 1480.0):
        result = calibrate_nwire(
            capture.to_sequence(),
            g.phantom,
            g.phantom_to_reference,
            options=NWireOptions(segmentation=params, speed_of_sound_m_per_s=speed),
        )
        errors[speed] = validate_against_truth(result.image_to_probe, g.image_to_probe, (400, 300))
    assert errors[1540.0].spacing_error_percent[1] == pytest.approx(
        100 * (1480 / 1540 - 1), abs=0.2
    )
    assert errors[1480.0].mapped_mean_mm <= 0.02
    assert abs(errors[1480.0].spacing_error_percent[1]) < 0.2


def test_phantom_to_reference_error_over_the_phantom_volume(random_rigid):
    phantom = builtin_phantom("fcal-2.0").definition
    truth = random_rigid()
    pts = np.r_[[w.front_mm for w in phantom.wires], [w.back_mm for w in phantom.wires],
                phantom.landmark_positions_mm]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    # a 0.5 deg turn about the box's low corner, in the Phantom frame
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec([0.0, 0.0, np.radians(0.5)]).as_matrix()
    turn[:3, 3] = lo - turn[:3, :3] @ lo
    max_mm, angle_deg = phantom_to_reference_error(phantom, truth @ turn, truth)
    reach = np.hypot(*(hi - lo)[:2])  # farthest corner from the z axis through lo
    assert angle_deg == pytest.approx(0.5, rel=1e-9)
    assert max_mm == pytest.approx(2 * reach * np.sin(np.radians(0.25)), rel=1e-9)
    shift = truth.copy()
    shift[:3, 3] += [0.3, -0.4, 0.0]
    assert phantom_to_reference_error(phantom, shift, truth) == pytest.approx((0.5, 0.0))
    with pytest.raises(InputError, match="estimate must have shape"):
        phantom_to_reference_error(phantom, np.eye(3), truth)

