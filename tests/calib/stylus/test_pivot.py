"""Pivot calibration: algebraic one-step and sphere fit, conditioning, PLUS tip frame, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.stylus.io import read_stylus_calibration
from uscal.calib.stylus.pivot import (
    angular_range_deg,
    calibrate_pivot,
    calibrate_pivots,
    stylus_tip_to_stylus,
)
from uscal.cli import main
from uscal.simulate.stylus import simulate_pivot_recording
from uscal.trackers.io import write_sequence
from uscal.trackers.sequence import TrackedSequence


def _pivot_poses(rotvecs: np.ndarray, tip: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    rot = Rotation.from_rotvec(rotvecs).as_matrix()
    poses = np.tile(np.eye(4), (len(rot), 1, 1))
    poses[:, :3, :3] = rot
    poses[:, :3, 3] = pivot - rot @ tip
    return poses


@pytest.mark.parametrize("method", ["algebraic", "sphere"])
def test_noise_free_recovery(method, rng):
    tip, pivot = np.array([4.0, -11.0, 172.0]), np.array([55.0, -20.0, -840.0])
    base = Rotation.random(random_state=rng)
    rotvecs = (Rotation.from_rotvec(rng.uniform(-0.4, 0.4, (80, 3))) * base).as_rotvec()
    cal = calibrate_pivot(_pivot_poses(rotvecs, tip, pivot), method=method)
    np.testing.assert_allclose(cal.tip_mm, tip, atol=1e-6)
    np.testing.assert_allclose(cal.pivot_mm, pivot, atol=1e-6)
    assert cal.max_mm < 1e-6 and cal.n_outliers == 0


@pytest.mark.parametrize(("noise_mm", "swing_deg"), [(0.1, 30.0), (0.25, 60.0)])
def test_simulated_recording_within_noise(noise_mm, swing_deg):
    rec = simulate_pivot_recording(swing_deg=swing_deg, position_noise_mm=noise_mm, seed=11)
    cal = calibrate_pivot(rec.stylus_to_reference)
    err = cal.tip_mm - rec.tip_mm
    # the least-squares standard error is calibrated on this noise model (z RMS ~1.1
    # over 40 seeds): allow 4 sd per axis, and the 0.3 mm target overall
    assert np.all(np.abs(err) < 4 * cal.tip_sd_mm), (err, cal.tip_sd_mm)
    assert np.linalg.norm(err) < 0.3
    np.testing.assert_allclose(cal.pivot_mm, rec.touch_points_mm[0], atol=0.3)
    assert cal.rms_mm >= cal.mean_mm and cal.max_mm >= cal.rms_mm
    # shaft cone: at most the simulated opening, and most of it
    assert 0.8 * swing_deg < cal.shaft_range_deg <= swing_deg + 1.0


def test_outliers_rejected():
    rec = simulate_pivot_recording(position_noise_mm=0.15, outlier_fraction=0.05, seed=4)
    cal = calibrate_pivot(rec.stylus_to_reference)
    # every injected 5-20 mm glitch is rejected; few good poses are lost (3 sigma on 3 rows)
    assert not np.any(cal.inliers & rec.outlier_frames)
    assert np.count_nonzero(~cal.inliers & ~rec.outlier_frames) < 0.03 * cal.n_poses
    assert np.linalg.norm(cal.tip_mm - rec.tip_mm) < 4 * np.linalg.norm(cal.tip_sd_mm)
    plain = calibrate_pivot(rec.stylus_to_reference, outlier_sigma=np.inf)
    assert plain.n_outliers == 0
    assert np.linalg.norm(plain.tip_mm - rec.tip_mm) > np.linalg.norm(cal.tip_mm - rec.tip_mm)


def test_sphere_fit():
    # the sphere fit sees only the marker origins (a cap 1 - cos(30 deg) = 13 % of the
    # radius deep), not the rotations: it needs a wide swing and is less precise
    rec = simulate_pivot_recording(swing_deg=60.0, position_noise_mm=0.1, seed=2)
    alg = calibrate_pivot(rec.stylus_to_reference)
    sph = calibrate_pivot(rec.stylus_to_reference, method="sphere")
    assert sph.method == "sphere"
    assert np.linalg.norm(sph.tip_mm - rec.tip_mm) < 0.5
    assert np.linalg.norm(alg.tip_mm - rec.tip_mm) < np.linalg.norm(sph.tip_mm - rec.tip_mm)


def test_small_swing_refused_with_angular_range(rng):
    rotvecs = rng.uniform(-0.04, 0.04, (100, 3))  # about +-2.3 degrees
    poses = _pivot_poses(rotvecs, np.array([0.0, 0.0, 150.0]), np.zeros(3))
    with pytest.raises(DegenerateDataError, match=r"angular range of the poses \d+\.\d deg"):
        calibrate_pivot(poses)


def test_swing_in_one_plane_refused(rng):
    # tilting about x only: the tip's x component is undetermined
    angles = np.linspace(-0.5, 0.5, 120)
    poses = _pivot_poses(np.c_[angles, np.zeros(120), np.zeros(120)], np.array([3.0, 0, 150]), 0)
    with pytest.raises(DegenerateDataError, match=r"weakest direction 0\.00 deg"):
        calibrate_pivot(poses)


def test_spin_about_shaft_refused():
    angles = np.linspace(-1.0, 1.0, 120)
    poses = _pivot_poses(np.c_[np.zeros(120), np.zeros(120), angles], np.array([0, 0, 150.0]), 0)
    with pytest.raises(DegenerateDataError, match="not in one plane or only about its axis"):
        calibrate_pivot(poses)


def test_too_few_poses_and_bad_input(rng):
    poses = _pivot_poses(rng.uniform(-0.4, 0.4, (6, 3)), np.array([0, 0, 150.0]), np.zeros(3))
    with pytest.raises(DegenerateDataError, match="at least 10 valid poses, got 6"):
        calibrate_pivot(poses)
    with pytest.raises(InputError, match="method must be one of algebraic, sphere"):
        calibrate_pivot(poses, method="lsq")  # type: ignore[arg-type]
    bad = _pivot_poses(rng.uniform(-0.4, 0.4, (20, 3)), np.array([0, 0, 150.0]), np.zeros(3))
    bad[3, :3, :3] *= -1.0
    with pytest.raises(InputError, match="pose 3 is not rigid: improper rotation"):
        calibrate_pivot(bad)
    with pytest.raises(InputError, match=r"must have shape \(N, 4, 4\)"):
        calibrate_pivot(np.eye(4))


def test_angular_range():
    rot = Rotation.from_euler("x", np.array([-10, 0, 5, 20])[:, None], degrees=True).as_matrix()
    assert angular_range_deg(rot) == pytest.approx(30.0)


@pytest.mark.parametrize(
    "tip", [[3.0, -2.0, 180.0], [-7.0, 150.0, 4.0], [210.02, -0.17, 0.05], [-120.0, 5.0, 2.0]]
)
def test_plus_tip_frame_convention(tip):
    m = stylus_tip_to_stylus(tip)
    t = np.asarray(tip) / np.linalg.norm(tip)
    np.testing.assert_allclose(m[:3, 3], tip)
    np.testing.assert_allclose(m[:3, 2], t, atol=1e-12)  # +Z along the tip offset
    np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)
    near_x = np.degrees(np.arccos(abs(t[0]))) <= 20.0
    other = np.array([0.0, 1.0, 0.0]) if near_x else np.array([1.0, 0.0, 0.0])
    y = np.cross(t, other)
    np.testing.assert_allclose(m[:3, 1], y / np.linalg.norm(y), atol=1e-12)
    # -Z points from the tip to the marker origin
    marker_in_tip = np.linalg.solve(m, [0, 0, 0, 1.0])[:3]
    np.testing.assert_allclose(marker_in_tip, [0, 0, -np.linalg.norm(tip)], atol=1e-9)


def test_multi_pivot_shared_tip(rng):
    tip = np.array([-3.0, 6.0, 190.0])
    pivots = rng.uniform(-100, 100, (3, 3))
    poses, labels = [], []
    for k, p in enumerate(pivots):
        rv = rng.uniform(-0.3, 0.3, (40, 3))
        poses.append(_pivot_poses(rv, tip, p))
        labels += [k] * 40
    poses = np.concatenate(poses)
    poses[:, :3, 3] += rng.normal(0, 0.1, (len(poses), 3))
    multi = calibrate_pivots(poses, np.array(labels))
    assert multi.tip_estimated
    assert np.linalg.norm(multi.tip_mm - tip) < 4 * np.linalg.norm(multi.tip_sd_mm)
    np.testing.assert_allclose(multi.pivots_mm, pivots, atol=5 * multi.segment_pivot_sd_mm.max())
    fixed = calibrate_pivots(poses, np.array(labels), tip_mm=tip)
    assert not fixed.tip_estimated
    np.testing.assert_allclose(fixed.pivots_mm, pivots, atol=0.1)
    # a prior tip with its standard error: weighted combination
    offset = np.array([1.0, -1.0, 2.0])
    sure = calibrate_pivots(
        poses, np.array(labels), tip_prior_mm=tip + offset, tip_prior_sd_mm=1e-4
    )
    np.testing.assert_allclose(sure.tip_mm, tip + offset, atol=1e-3)
    loose = calibrate_pivots(
        poses, np.array(labels), tip_prior_mm=tip + offset, tip_prior_sd_mm=1e3
    )
    np.testing.assert_allclose(loose.tip_mm, multi.tip_mm, atol=1e-3)
    # a consistent prior of equal precision: about half way, and a smaller standard error
    shift = multi.tip_sd_mm * np.array([1.0, -1.0, 1.0])
    equal = calibrate_pivots(
        poses, np.array(labels), tip_prior_mm=multi.tip_mm + shift, tip_prior_sd_mm=multi.tip_sd_mm
    )
    fraction = (equal.tip_mm - multi.tip_mm) @ shift / (shift @ shift)
    assert 0.3 < fraction < 0.7
    assert np.all(equal.tip_sd_mm < multi.tip_sd_mm)
    with pytest.raises(InputError, match="at least 3 poses"):
        calibrate_pivots(poses[:41], np.r_[np.zeros(40, int), 1])


def test_read_tip_from_plus_config(plus_dir, fcal20_config_path):
    # the fCal 2.0 session's own stylus calibration (PLUS, 2009)
    session = read_stylus_calibration(fcal20_config_path)
    np.testing.assert_allclose(session.tip_mm, [194.844, -13.2023, -6.13342])
    assert session.error_mm == pytest.approx(0.450335)
    # the PLUS landmark-registration config carries a StylusTipToStylus (shaft along x, 2009)
    cal = read_stylus_calibration(plus_dir / "PlusDeviceSet_fCal_Sim_RecordPhantomLandmarks.xml")
    np.testing.assert_allclose(cal.tip_mm, [108.565, 7.77385, 2.5389])
    assert cal.error_mm == pytest.approx(0.462016)


# ----------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def pivot_file(tmp_path_factory) -> tuple[Path, np.ndarray]:
    rec = simulate_pivot_recording(swing_deg=45.0, position_noise_mm=0.15, seed=7)
    path = tmp_path_factory.mktemp("pivot") / "pivot.igs.mha"
    write_sequence(rec.sequence, path)
    return path, rec.tip_mm


def test_cli_pivot(pivot_file, tmp_path):
    path, tip = pivot_file
    out, xml = tmp_path / "stylus.json", tmp_path / "stylus.xml"
    assert main(["pivot", str(path), "-o", str(out), "--plus-xml", str(xml)]) == 0
    data = json.loads(out.read_text())
    assert data["schema"] == "uscal.pivot/1"
    assert np.linalg.norm(np.array(data["tip_mm"]) - tip) < 0.3
    assert np.array(data["StylusTipToStylus"]).shape == (4, 4)
    assert data["frames"] == {"total": 400, "valid": 400}
    from_xml = read_stylus_calibration(xml)
    np.testing.assert_allclose(from_xml.tip_mm, data["tip_mm"], rtol=1e-12)
    assert from_xml.error_mm == pytest.approx(data["error_mm"])
    assert read_stylus_calibration(out).tip_mm == pytest.approx(data["tip_mm"])


def test_cli_pivot_tracker_csv(pivot_file, tmp_path):
    import pandas as pd

    from uscal.trackers.io import read_sequence
    from uscal.trackers.repository import frame_transforms

    path, tip = pivot_file
    poses, _ = frame_transforms(read_sequence(path), "StylusToReference")
    quat = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # xyzw
    table = pd.DataFrame(
        {
            "timestamp": np.arange(len(poses)) / 20.0,
            "x": poses[:, 0, 3],
            "y": poses[:, 1, 3],
            "z": poses[:, 2, 3],
            "qw": quat[:, 3],
            "qx": quat[:, 0],
            "qy": quat[:, 1],
            "qz": quat[:, 2],
        }
    )
    csv = tmp_path / "stylus.csv"
    table.to_csv(csv, index=False)
    out = tmp_path / "stylus.json"
    argv = [
        "pivot",
        str(csv),
        "-o",
        str(out),
        "--quaternion-columns",
        "qw,qx,qy,qz",
        "--quaternion-order",
        "wxyz",
    ]
    assert main(argv) == 0
    assert np.linalg.norm(np.array(json.loads(out.read_text())["tip_mm"]) - tip) < 0.3


def test_cli_pivot_missing_tool(tmp_path, capsys):
    n = 20
    seq = TrackedSequence(
        timestamps_s=np.arange(n) / 10.0,
        transforms={"ProbeToTracker": np.tile(np.eye(4), (n, 1, 1))},
        transform_valid={"ProbeToTracker": np.ones(n, bool)},
    )
    path = tmp_path / "probe.igs.mha"
    write_sequence(seq, path)
    out = tmp_path / "stylus.json"
    assert main(["pivot", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("uscal: error: ") and "\n" not in err
    assert "no StylusToReference in the recording (it has: ProbeToTracker)" in err
    assert not out.exists()


def test_cli_pivot_refuses_a_still_stylus_on_real_data(real_capture_path, tmp_path, capsys):
    # the stylus of PLUS's fCal 2.0 capture lies still: far too little swing
    out, xml = tmp_path / "stylus.json", tmp_path / "stylus.xml"
    argv = ["pivot", str(real_capture_path), "-o", str(out), "--plus-xml", str(xml)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "stylus swing too small" in err and "need at least 15 deg" in err
    assert not out.exists() and not xml.exists()
    assert list(tmp_path.iterdir()) == []


def test_result_follows_a_change_of_reference_frame(random_rigid):
    # calibrating in another reference frame moves the pivot point, not the tip
    rec = simulate_pivot_recording(position_noise_mm=0.2, seed=9)
    poses = rec.stylus_to_reference
    change = random_rigid()
    base = calibrate_pivot(poses)
    moved = calibrate_pivot(change @ poses)
    np.testing.assert_allclose(moved.tip_mm, base.tip_mm, atol=1e-8)
    np.testing.assert_allclose(
        moved.pivot_mm, change[:3, :3] @ base.pivot_mm + change[:3, 3], atol=1e-8
    )
    np.testing.assert_allclose(moved.residuals_mm, base.residuals_mm, atol=1e-8)


def test_read_stylus_calibration_errors(tmp_path, fcal3_config_path):
    from uscal._errors import ConfigError

    with pytest.raises(ConfigError, match="no such file"):
        read_stylus_calibration(tmp_path / "missing.json")
    wrong = tmp_path / "lag.json"
    wrong.write_text('{"schema": "uscal.lag/1", "tracker_lag_s": 0.01}')
    with pytest.raises(ConfigError, match=r"lag\.json: not a uscal\.pivot/1 stylus calibration"):
        read_stylus_calibration(wrong)
    # the fCal 3 config has CoordinateDefinitions but no stylus tip
    with pytest.raises(ConfigError, match="has no StylusTip -> Stylus transform"):
        read_stylus_calibration(fcal3_config_path)
