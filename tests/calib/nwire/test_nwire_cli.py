"""``uscal nwire``: outputs on the real capture, and one-line refusals of bad input."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
from calib_helpers import sequence_of
from report_checks import assert_nwire_page

from uscal.cli import main
from uscal.simulate.nwire import simulate_nwire_geometry
from uscal.trackers.io import write_sequence

CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"


def render_dots(points_px: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(N, H, W) uint8 images with a bright blurred dot at every finite point."""
    w, h = image_size
    out = np.zeros((len(points_px), h, w), dtype=np.uint8)
    for img, pts in zip(out, points_px, strict=True):
        for u, v in pts:
            if np.isfinite(u) and np.isfinite(v):
                cv2.circle(img, (round(u * 16), round(v * 16)), 4 * 16, 255, -1, cv2.LINE_AA, 4)
        img[:] = cv2.GaussianBlur(img, (0, 0), 1.2)
    return out


def _refused(capsys, argv: list[str], pattern: str, *outputs: Path) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    assert err.startswith("uscal: error: ")
    assert re.search(pattern, err), err
    for out in outputs:
        assert not out.exists()
        assert not list(out.parent.glob(f".{out.name}*"))  # no temporary file left either
    return err


@pytest.fixture(scope="module")
def rendered(fcal20_definition, tmp_path_factory):
    """Small synthetic captures with rendered dots (820 x 616, the config's spacing)."""
    phantom = fcal20_definition
    folder = tmp_path_factory.mktemp("nwire_cli")
    paths = {}
    common = dict(image_size_px=(820, 616), spacing_mm_per_px=(0.08, 0.075), tracker_noise_mm=0.0)
    still = simulate_nwire_geometry(phantom, n_frames=24, seed=2, max_tilt_deg=0,
                                    max_yaw_deg=0, max_roll_deg=0, **common)
    paths["no_rotation"] = folder / "no_rotation.igs.mha"
    write_sequence(sequence_of(still, images=render_dots(still.points_px, (820, 616))),
                   paths["no_rotation"])
    moving = simulate_nwire_geometry(phantom, n_frames=40, seed=8, **common)
    p2r = moving.probe_to_reference_true
    centred = p2r[:, :3, 3] - p2r[:, :3, 3].mean(axis=0)
    order = np.argsort(centred @ np.linalg.svd(centred, full_matrices=False)[2][0])
    seq = sequence_of(moving, images=render_dots(moving.points_px[order], (820, 616)))
    seq = type(seq)(
        timestamps_s=seq.timestamps_s, images=seq.images,
        transforms={k: v[order] for k, v in seq.transforms.items()},
        transform_valid=seq.transform_valid,
    )
    paths["monotonic"] = folder / "monotonic.igs.mha"
    write_sequence(seq, paths["monotonic"])
    blank = sequence_of(still, images=np.zeros((24, 616, 820), dtype=np.uint8))
    paths["blank"] = folder / "blank.igs.mha"
    write_sequence(blank, paths["blank"])
    paths["no_reference"] = folder / "no_reference.igs.mha"
    write_sequence(sequence_of(still, images=blank.images, drop=("ReferenceToTracker",)),
                   paths["no_reference"])
    return paths


def test_real_capture_writes_json_plus_config_and_report(
    real_capture_path, fcal20_config_path, tmp_path, capsys
):
    out, xml, report = tmp_path / "r.json", tmp_path / "plus.xml", tmp_path / "report"
    code = main(["nwire", str(real_capture_path), "--config", str(fcal20_config_path),
                 "-o", str(out), "--plus-xml", str(xml), "--report", str(report)])
    assert code == 0
    text = capsys.readouterr().out
    assert "2D reprojection: RMS" in text and "PRE3D" in text
    d = json.loads(out.read_text())
    assert d["schema"] == "uscal.nwire/1" and d["method"] == "nonlinear"
    assert d["noise_model"] == "rigid" and "(nonlinear, noise model rigid)" in text
    assert d["image_size"] == [820, 616]
    assert d["calibration"]["segmented"] >= 184
    coords = ET.parse(xml).getroot().find(".//CoordinateDefinitions")
    image_to_probe = [t for t in coords.findall("Transform")
                      if (t.get("From"), t.get("To")) == ("Image", "Probe")]
    assert len(image_to_probe) == 1
    m = np.array(image_to_probe[0].get("Matrix").split(), dtype=float).reshape(4, 4)
    ours = np.array(d["ImageToProbe"])
    np.testing.assert_allclose(m[:3, [0, 1, 3]], ours[:3, [0, 1, 3]], rtol=1e-9)
    # PLUS scales the third column by the mean spacing
    assert np.linalg.norm(m[:3, 2]) == pytest.approx(np.mean(d["spacing_mm_per_px"]))
    assert float(image_to_probe[0].get("Error")) == pytest.approx(
        d["calibration"]["pre3d_mm"]["mean"], rel=1e-5)
    # the rest of the config is still there: it reads back as a calibration config
    from uscal.calib.nwire.config import read_calibration_config

    assert read_calibration_config(xml).phantom.wire_names == tuple(
        d["calibration"]["per_wire"])
    # the uncertainty block: the config's PhantomToReference Error is a stated input
    unc = d["uncertainty"]
    assert unc["components"]["phantom_registration"]["error_mm"] == pytest.approx(0.660751)
    assert 0.0 < unc["radius95_mm"]["centre"] <= unc["radius95_mm"]["max"]
    # the page shows the JSON's numbers (validation and cross-validation rows included when
    # the run has them), and every figure it shows exists and decodes
    page = assert_nwire_page(report, d)
    assert {"frames.png", "residuals.png", "histograms.png", "timeline.png", "planes3d.png",
            "error_map.png"} == set(page.images)
    assert "PRE3D" in page.text


def _config_without(plus_dir: Path, tmp_path: Path, pattern: str) -> Path:
    text = (plus_dir / CONFIG).read_text()
    new = re.sub(pattern, "", text, flags=re.S)
    assert new != text
    path = tmp_path / "config.xml"
    path.write_text(new)
    return path


def test_config_without_phantom_to_reference(plus_dir, rendered, tmp_path, capsys):
    config = _config_without(plus_dir, tmp_path, r'<Transform From="Phantom" To="Reference".*?/>')
    out = tmp_path / "r.json"
    _refused(capsys, ["nwire", str(rendered["no_rotation"]), "--config", str(config), "-o",
                      str(out)], r"config\.xml: .*no Phantom -> Reference transform.*it has: "
                      r"ImageToTransducerOriginPixel", out)


def test_config_without_phantom_definition(plus_dir, rendered, tmp_path, capsys):
    config = _config_without(plus_dir, tmp_path, r"<PhantomDefinition>.*</PhantomDefinition>")
    out = tmp_path / "r.json"
    _refused(capsys, ["nwire", str(rendered["no_rotation"]), "--config", str(config), "-o",
                      str(out)], r"config\.xml: no <PhantomDefinition>", out)


def test_capture_without_the_transforms(rendered, fcal20_config_path, tmp_path, capsys):
    out = tmp_path / "r.json"
    _refused(capsys, ["nwire", str(rendered["no_reference"]), "--config",
                      str(fcal20_config_path), "-o", str(out)],
             r"no_reference\.igs\.mha: cannot compute ProbeToReference.*it has: ProbeToTracker",
             out)


def test_too_few_segmented_frames(rendered, fcal20_config_path, tmp_path, capsys):
    out = tmp_path / "r.json"
    _refused(capsys, ["nwire", str(rendered["blank"]), "--config", str(fcal20_config_path),
                      "-o", str(out)],
             r"only 0 of 24 frames segmented.*top failure reasons: '.*' x24", out)


def test_ill_conditioned_phantom_refinement(rendered, fcal20_config_path, tmp_path, capsys):
    out, xml = tmp_path / "r.json", tmp_path / "plus.xml"
    argv = ["nwire", str(rendered["no_rotation"]), "--config", str(fcal20_config_path),
            "-o", str(out), "--plus-xml", str(xml)]
    _refused(capsys, [*argv, "--refine-phantom"], r"ill-conditioned \(condition number "
             r"[0-9.e+]+ > 1e\+07", out, xml)
    assert main(argv) == 0  # the plain calibration of the same capture is well posed
    capsys.readouterr()
    assert out.exists() and xml.exists()


def test_lag_needs_a_sweep_that_reverses(rendered, fcal20_config_path, tmp_path, capsys):
    out = tmp_path / "r.json"
    _refused(capsys, ["nwire", str(rendered["monotonic"]), "--config", str(fcal20_config_path),
                      "-o", str(out), "--estimate-lag"], r"never reverses", out)


def test_usage_errors(rendered, fcal20_config_path, tmp_path, capsys):
    out = tmp_path / "r.json"
    base = ["nwire", str(rendered["no_rotation"]), "--config", str(fcal20_config_path),
            "-o", str(out)]
    with pytest.raises(SystemExit) as exc:
        main([*base, "--cross-validate", "1"])
    assert exc.value.code == 2
    assert "at least 2 blocks" in capsys.readouterr().err
    _refused(capsys, [*base, "--method", "linear", "--estimate-lag"], "need the nonlinear", out)


def test_a_refused_output_removes_what_the_run_wrote(rendered, fcal20_config_path, tmp_path,
                                                     capsys):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    xml = tmp_path / "plus.xml"
    argv = ["nwire", str(rendered["no_rotation"]), "--config", str(fcal20_config_path),
            "--plus-xml", str(xml), "-o", str(blocker / "r.json")]
    _refused(capsys, argv, r"file\.txt: exists and is not a folder", xml)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_nwire_on_a_tracker_with_real_rotation_defects(tmp_path: Path) -> None:
    """Tracker matrices orthonormal only to ~5e-4 (as EM trackers write them): same calibration.

    The two captures are the same simulation (same images, same noise); only the
    written rotation blocks differ, by ``R (I + E)`` with ``|E| <= 5e-4``. The
    reader projects each to its nearest rotation, which is ``R`` to second order
    (~1e-7 rad), so every frame stays valid and the calibrations agree to far
    below the calibration's own error (sub-micrometre over the image; 1e-3 mm asserted).
    """
    from uscal.calib.nwire.metrics import mapped_point_errors

    results = {}
    for defect in ("0", "5e-4"):
        sim = tmp_path / f"sim_{defect}"
        argv = ["simulate", "nwire", "-o", str(sim), "--seed", "4", "--frames", "60",
                "--image-size", "400", "300", "--spacing", "0.16", "0.15",
                "--rotation-defect", defect]
        assert main(argv) == 0
        out = tmp_path / f"result_{defect}.json"
        assert main(["nwire", str(sim / "capture.igs.mha"), "--config", str(sim / "config.xml"),
                     "-o", str(out)]) == 0
        results[defect] = json.loads(out.read_text(encoding="utf-8"))
    exact, defective = results["0"], results["5e-4"]
    assert defective["calibration"]["segmented"] == exact["calibration"]["segmented"] >= 54
    assert defective["calibration"]["used"] == exact["calibration"]["used"]
    assert defective["noise_model"] == exact["noise_model"] == "rigid"
    diff = mapped_point_errors(defective["ImageToProbe"], exact["ImageToProbe"], (400, 300))
    assert diff["max_mm"] < 1e-3
    # the result says how far from orthonormal the tracker wrote its rotations
    for name in ("ProbeToTracker", "ReferenceToTracker"):
        assert exact["tracker"]["max_rotation_defect"][name] < 1e-12
        assert 1e-4 < defective["tracker"]["max_rotation_defect"][name] < 1e-3
