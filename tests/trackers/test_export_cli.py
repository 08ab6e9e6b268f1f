"""``uscal export`` and ``uscal convert --calibration``: files for 3D Slicer, read back.

The results come from the real commands on simulated recordings (``uscal simulate
nwire`` then ``uscal nwire``; ``uscal pivot``; ``uscal register-phantom``), the
calibrated sequences also from the shared PLUS capture. Points mapped through the
files (SimpleITK, as Slicer reads them) must match the JSON matrices to 1e-9.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from scipy.spatial.transform import Rotation, Slerp

from uscal.cli import main
from uscal.trackers.io import read_sequence, write_sequence
from uscal.trackers.sequence import TrackedSequence

C = np.diag([-1.0, -1.0, 1.0, 1.0])  # RAS <-> LPS
LAG_S = 0.037  # between two frames of the 10 Hz simulation


def _run(capsys, argv: list[str]) -> str:
    capsys.readouterr()
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    assert code == 0, out.err
    return out.out


def _refused(capsys, argv: list[str], pattern: str, output: Path) -> None:
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("uscal: error: "), err
    assert re.search(pattern, err), err
    assert not output.exists()
    assert not list(output.parent.glob(f".{output.name}*"))


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict[str, Path]:
    """A simulated capture and the results of uscal nwire / pivot / register-phantom."""
    from uscal.calib.stylus.pivot import stylus_tip_to_stylus
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.simulate.stylus import simulate_landmark_recording, simulate_pivot_recording

    folder = tmp_path_factory.mktemp("export")
    paths = {"sim": folder / "sim", "result": folder / "result.json"}
    for argv in (
        ["simulate", "nwire", "-o", paths["sim"], "--frames", "16", "--image-size", "400",
         "300", "--spacing", "0.16", "0.15", "--seed", "3"],
        ["nwire", paths["sim"] / "capture.igs.mha", "--config", paths["sim"] / "config.xml",
         "-o", paths["result"], "--plus-xml", folder / "calibrated_config.xml"],
    ):
        assert main([str(a) for a in argv]) == 0
    paths["capture"] = paths["sim"] / "capture.igs.mha"
    paths["plus_xml"] = folder / "calibrated_config.xml"
    data = json.loads(paths["result"].read_text())
    data["tracker_lag_s"] = LAG_S
    paths["lagged"] = folder / "lagged.json"
    paths["lagged"].write_text(json.dumps(data))
    pivot = folder / "pivot.igs.mha"
    write_sequence(simulate_pivot_recording(swing_deg=45.0, duration_s=8.0, seed=7).sequence,
                   pivot)
    paths["pivot"] = folder / "stylus.json"
    assert main(["pivot", str(pivot), "-o", str(paths["pivot"])]) == 0
    landmark = simulate_landmark_recording(
        builtin_phantom("fcal-2.0").definition, order=["#7", "#2", "#5", "#1"], dwell_s=3.0,
        swing_deg=40.0, seed=21,
    )
    landmarks = folder / "landmarks.igs.mha"
    write_sequence(landmark.sequence, landmarks)
    given = folder / "given_stylus.json"
    given.write_text(json.dumps({
        "schema": "uscal.pivot/1", "error_mm": 0.3, "tip_sd_mm": [0.2, 0.2, 0.2],
        "StylusTipToStylus": stylus_tip_to_stylus(landmark.tip_mm).tolist(),
    }))
    paths["phantom"] = folder / "phantom.json"
    assert main(["register-phantom", str(landmarks), "--phantom", "fcal-2.0",
                 "--stylus-calibration", str(given), "-o", str(paths["phantom"])]) == 0
    return paths


def _points(rng: np.random.Generator, n: int = 40) -> np.ndarray:
    """(n, 4) homogeneous points (u, v, 0, 1) over the 400 x 300 px image."""
    uv = rng.uniform([0.0, 0.0], [400.0, 300.0], (n, 2))
    return np.column_stack([uv, np.zeros(n), np.ones(n)])


def _assert_slicer_file_maps(path: Path, to_parent: np.ndarray, child: np.ndarray) -> None:
    """SimpleITK's transform of the file takes each parent point (LPS) to its child point."""
    transform = sitk.ReadTransform(str(path))
    parent = child @ to_parent.T  # through the JSON matrix, PLUS coordinates = RAS
    for p_child, p_parent in zip(child, parent, strict=True):
        back = transform.TransformPoint(tuple((C @ p_parent)[:3]))
        np.testing.assert_allclose(back, (C @ p_child)[:3], rtol=0, atol=1e-9)


@pytest.mark.parametrize("suffix", [".h5", ".tfm", ".txt"])
def test_image_to_probe_maps_pixels_as_the_result_does(suffix, results, tmp_path, capsys, rng):
    out = tmp_path / f"ImageToProbe{suffix}"
    text = _run(capsys, ["export", results["result"], "-o", out])
    assert text.startswith(f"{out}: ImageToProbe as a 3D Slicer linear transform")
    i2p = np.array(json.loads(results["result"].read_text())["ImageToProbe"])
    _assert_slicer_file_maps(out, i2p, _points(rng))


def test_image_to_probe_of_a_plus_config(results, tmp_path, capsys, rng):
    """The config uscal nwire --plus-xml writes (PLUS's 10 significant digits) exports too."""
    import xml.etree.ElementTree as ET

    from uscal.trackers.repository import read_coordinate_definitions

    out = tmp_path / "ImageToProbe.h5"
    assert "ImageToProbe as" in _run(capsys, ["export", results["plus_xml"], "-o", out])
    matrix, _ = read_coordinate_definitions(results["plus_xml"]).get_transform("ImageToProbe")
    _assert_slicer_file_maps(out, matrix, _points(rng))
    item = next(t for t in ET.parse(results["plus_xml"]).iter("Transform")
                if (t.get("From"), t.get("To")) == ("Image", "Probe"))
    as_written = np.array(item.get("Matrix").split(), dtype=float).reshape(4, 4)
    back = np.linalg.inv(C @ np.array(_file_matrix(out)) @ C)
    pixels = _points(rng)
    np.testing.assert_allclose(pixels @ back.T, pixels @ as_written.T, rtol=0, atol=1e-6)


def _file_matrix(path: Path) -> np.ndarray:
    """The (4, 4) matrix of the file's AffineTransform (centre 0), as SimpleITK reads it."""
    affine = sitk.AffineTransform(sitk.ReadTransform(str(path)))
    out = np.eye(4)
    out[:3, :3] = np.reshape(affine.GetMatrix(), (3, 3))
    out[:3, 3] = affine.GetTranslation()
    assert affine.GetCenter() == (0.0, 0.0, 0.0)
    return out


def test_phantom_to_reference_of_the_nwire_result(results, tmp_path, capsys, rng):
    out = tmp_path / "PhantomToReference.h5"
    _run(capsys, ["export", results["result"], "-o", out, "--transform", "PhantomToReference"])
    p2r = np.array(json.loads(results["result"].read_text())["PhantomToReference"])
    _assert_slicer_file_maps(out, p2r, np.column_stack([rng.normal(0, 50, (20, 3)), np.ones(20)]))


def _chain_at(sequence: TrackedSequence, i2p: np.ndarray, frame: int, lag_s: float) -> np.ndarray:
    """ImageToReference at one frame, by hand: inv(R2T) P2T slerped at image time + lag."""
    p2r = np.linalg.inv(sequence.transforms["ReferenceToTracker"]) @ \
        sequence.transforms["ProbeToTracker"]
    t = sequence.timestamps_s
    q = t[frame] + lag_s
    j1 = int(np.searchsorted(t, q, side="right"))
    j0 = j1 - 1
    s = (q - t[j0]) / (t[j1] - t[j0])
    pose = np.eye(4)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(p2r[[j0, j1], :3, :3]))
    pose[:3, :3] = slerp([s]).as_matrix()[0]
    pose[:3, 3] = (1 - s) * p2r[j0, :3, 3] + s * p2r[j1, :3, 3]
    return pose @ i2p


def test_image_to_reference_at_a_frame_with_the_results_lag(results, tmp_path, capsys, rng):
    out = tmp_path / "ImageToReference.txt"
    text = _run(capsys, ["export", results["lagged"], "-o", out, "--transform",
                         "ImageToReference", "--capture", results["capture"], "--frame", "5"])
    assert "ImageToReference at frame 5" in text
    i2p = np.array(json.loads(results["lagged"].read_text())["ImageToProbe"])
    expected = _chain_at(read_sequence(results["capture"]), i2p, 5, LAG_S)
    _assert_slicer_file_maps(out, expected, _points(rng))


def test_stylus_transforms_of_pivot_and_register_phantom(results, tmp_path, capsys, rng):
    points = np.column_stack([rng.normal(0, 100, (20, 3)), np.ones(20)])
    pivot = json.loads(results["pivot"].read_text())
    out = tmp_path / "StylusTipToStylus.h5"
    assert "StylusTipToStylus as a 3D Slicer" in _run(capsys, ["export", results["pivot"],
                                                             "-o", out])
    _assert_slicer_file_maps(out, np.array(pivot["StylusTipToStylus"]), points)

    from uscal.calib.stylus.pivot import stylus_tip_to_stylus

    phantom = json.loads(results["phantom"].read_text())
    out = tmp_path / "PhantomToReference.tfm"
    assert "PhantomToReference as" in _run(capsys, ["export", results["phantom"], "-o", out])
    _assert_slicer_file_maps(out, np.array(phantom["PhantomToReference"]), points)
    out = tmp_path / "tip.tfm"
    _run(capsys, ["export", results["phantom"], "-o", out, "--transform", "StylusTipToStylus"])
    tip = stylus_tip_to_stylus(phantom["stylus"]["tip_mm"])
    _assert_slicer_file_maps(out, tip, points)


def test_export_refusals(results, tmp_path, capsys):
    out = tmp_path / "T.h5"
    capture, lagged = results["capture"], results["lagged"]
    garbage = tmp_path / "garbage.json"
    garbage.write_text("{not json")
    seq = read_sequence(capture)
    valid = dict(seq.transform_valid)
    valid["ProbeToTracker"] = valid["ProbeToTracker"].copy()
    valid["ProbeToTracker"][3:12] = False  # a 1 s hole, beyond the 0.5 s interpolation gap
    holed = tmp_path / "holed.igs.mha"
    write_sequence(TrackedSequence(timestamps_s=seq.timestamps_s, images=seq.images,
                                   transforms=seq.transforms, transform_valid=valid), holed)
    cases = [
        (["export", results["pivot"], "-o", out, "--transform", "PhantomToReference"],
         r"stylus\.json \(uscal\.pivot/1\) has no transform PhantomToReference; it has: "
         r"StylusTipToStylus$"),
        (["export", lagged, "-o", out, "--transform", "ImageToReference", "--capture", capture,
          "--frame", "16"], r"--frame 16 is out of range: .* has 16 frames \(0\.\.15\)"),
        (["export", lagged, "-o", out, "--transform", "ImageToReference", "--capture", holed,
          "--frame", "6"], r"frame 6 has no valid ProbeToReference at image time \+ 37\.00 ms"),
        (["export", lagged, "-o", tmp_path / "T.mat"], r"T\.mat: an ITK transform file must end"),
        (["export", garbage, "-o", out], r"garbage\.json: .*line 1"),
        (["export", lagged, "-o", out, "--transform", "ImageToReference"],
         r"needs --capture and --frame"),
        (["export", lagged, "-o", out, "--capture", capture], r"go with --transform "
         r"ImageToReference, not ImageToProbe"),
        (["export", lagged, "-o", out, "--frame", "-1"], r"argument --frame"),
    ]
    for argv, pattern in cases:
        _refused(capsys, argv, pattern, out if "T.mat" not in str(argv) else tmp_path / "T.mat")


def test_image_size_mismatch_is_refused(results, real_capture_path, tmp_path, capsys):
    out = tmp_path / "T.h5"
    _refused(capsys, ["export", results["result"], "-o", out, "--transform", "ImageToReference",
                      "--capture", real_capture_path, "--frame", "0"],
             r"image_size is 400x300 px but the images of .* are 820x616 px", out)
    out = tmp_path / "c.igs.mha"
    _refused(capsys, ["convert", real_capture_path, out, "--calibration", results["result"]],
             r"image_size is 400x300 px but the images of .* are 820x616 px", out)


def _header_lines(path: Path, skip: tuple[str, ...]) -> list[bytes]:
    head = path.read_bytes().split(b"ElementDataFile", 1)[0]
    return [ln for ln in head.split(b"\n") if not any(s.encode() in ln for s in skip)]


def test_convert_calibration_writes_the_chain_and_keeps_every_other_field(
    results, tmp_path, capsys
):
    plain, calibrated = tmp_path / "plain.igs.mha", tmp_path / "calibrated.igs.mha"
    _run(capsys, ["convert", results["capture"], plain])
    text = _run(capsys, ["convert", results["capture"], calibrated, "--calibration",
                         results["lagged"]])
    assert text.strip().endswith("frames written with ImageToProbe and ImageToReference "
                                 "(valid in 15)")  # the last frame + lag is past the record
    seq, back = read_sequence(results["capture"]), read_sequence(calibrated)
    i2p = np.array(json.loads(results["lagged"].read_text())["ImageToProbe"])
    valid = back.transform_valid["ImageToReference"]
    assert valid.tolist() == [True] * 15 + [False]
    for frame in range(15):
        np.testing.assert_allclose(back.transforms["ImageToReference"][frame],
                                   _chain_at(seq, i2p, frame, LAG_S), rtol=0, atol=1e-9)
    assert back.transform_valid["ImageToProbe"].all()
    np.testing.assert_array_equal(back.transforms["ImageToProbe"], np.broadcast_to(i2p,
                                                                                   (16, 4, 4)))
    skip = ("ImageToProbeTransform", "ImageToReferenceTransform")
    assert _header_lines(calibrated, skip) == _header_lines(plain, skip)
    assert calibrated.read_bytes().split(b"ElementDataFile", 1)[1] == \
        plain.read_bytes().split(b"ElementDataFile", 1)[1]


def test_convert_calibration_on_the_shared_capture(real_capture_path, results, tmp_path, capsys):
    """The real capture (MFA, rotation defects, a stylus): nrrd out, 30 frames, uncompressed."""
    data = json.loads(results["result"].read_text())
    data["image_size"] = [820, 616]
    data["tracker_lag_s"] = -0.02
    result = tmp_path / "result.json"
    result.write_text(json.dumps(data))
    plain, calibrated = tmp_path / "plain.igs.nrrd", tmp_path / "calibrated.igs.nrrd"
    _run(capsys, ["convert", real_capture_path, plain, "--frames", "0:30", "--raw"])
    _run(capsys, ["convert", real_capture_path, calibrated, "--frames", "0:30", "--raw",
                  "--calibration", result])
    seq = read_sequence(real_capture_path)
    back = read_sequence(calibrated)
    i2p = np.array(data["ImageToProbe"])
    assert back.transform_valid["ImageToReference"].tolist() == [False] + [True] * 29
    for frame in range(1, 30):
        np.testing.assert_allclose(back.transforms["ImageToReference"][frame],
                                   _chain_at(seq, i2p, frame, -0.02), rtol=0, atol=1e-9)
    plain_back = read_sequence(plain)
    for name in plain_back.transforms:
        np.testing.assert_array_equal(back.transforms[name], plain_back.transforms[name])
        np.testing.assert_array_equal(back.transform_valid[name], plain_back.transform_valid[name])
    np.testing.assert_array_equal(back.images, plain_back.images)
    assert back.frame_fields == plain_back.frame_fields
    assert back.header_fields == plain_back.header_fields
    head = [ln for ln in plain.read_bytes().split(b"\n\n", 1)[0].split(b"\n")]
    cal_head = calibrated.read_bytes().split(b"\n\n", 1)[0].split(b"\n")
    assert [ln for ln in cal_head if b"ImageTo" not in ln] == head
