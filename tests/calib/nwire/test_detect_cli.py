"""``uscal detect``: uscal.dots/1 on the real captures, the summary, and one-line refusals."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from uscal._commands.detect import reason_kind
from uscal.calib.nwire.capture_detection import detect_sequence
from uscal.calib.nwire.dots_io import read_plus_segmentation_baseline
from uscal.calib.nwire.segmentation import segmentation_parameters_from_config
from uscal.cli import main
from uscal.trackers.io import read_sequence, write_sequence
from uscal.trackers.sequence import TrackedSequence

USTC = "USTC_FrameGrabber_ProbeRotationData.igs.mha"
ICAL = "PlusDeviceSet_iCal_CalibrationOnly_FrameGrabber.xml"
BASELINE = "USTC_FrameGrabber_ProbeRotationData_Segmentation_baseline.xml"


def _refused(capsys, argv: list[str], pattern: str, output: Path) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    assert err.startswith("uscal: error: ")
    assert re.search(pattern, err), err
    assert not output.exists()
    assert not list(output.parent.glob(f".{output.name}*"))


@pytest.fixture(scope="module")
def ustc_run(plus_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("detect") / "dots.json"
    import contextlib
    import io

    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["detect", str(plus_dir / USTC), "--config", str(plus_dir / ICAL), "-o",
                     str(out)])  # fmt: skip
    return code, json.loads(out.read_text()), stdout.getvalue()


def test_ustc_dots_agree_with_plus(ustc_run, plus_dir):
    code, dots, _ = ustc_run
    assert code == 0
    assert dots["schema"] == "uscal.dots/1"
    assert dots["capture"].endswith(USTC)
    assert dots["image_size"] == [640, 480]
    wires = [f"Wire{i}" for i in range(1, 7)]
    assert dots["wires"] == wires
    baseline = read_plus_segmentation_baseline(plus_dir / BASELINE)
    frames = dots["frames"]
    assert [f["index"] for f in frames] == list(range(200))
    np.testing.assert_allclose([f["timestamp"] for f in frames], np.arange(200) * 0.1, atol=1e-9)
    ok = [f for f in frames if f["status"] == "ok"]
    assert len(ok) == dots["segmented"] >= int(baseline.success.sum()) == 200
    for frame in ok:
        assert list(frame["points"]) == wires
        assert frame["labelled_by"] == "geometry+image-position"
        ours = np.array([frame["points"][w] for w in wires])
        plus = baseline.points_px[frame["index"]]
        assert np.linalg.norm(ours - plus, axis=1).max() <= 2.0
    spacing = dots["spacing"]
    assert spacing["kept"] == "estimated"
    assert dots["spacing_mm_per_px"] == spacing["estimated_mm_per_px"]
    assert spacing["approximate_mm_per_px"] == 0.26
    assert spacing["segmented"] == {"estimated": 200, "approximate": None}
    assert spacing["estimate_frames"] == [10, 10]


def test_ustc_summary(ustc_run):
    _, dots, stdout = ustc_run
    lines = stdout.splitlines()
    assert lines[0] == "N-wire dots found and labelled in 200 of 200 frames"
    sx, sy = dots["spacing_mm_per_px"]
    assert lines[1] == (
        f"pixel spacing of the checks: {sx:.4f} x {sy:.4f} mm/px, estimated (the estimate "
        "segments every frame; approximate 0.26 mm/px)"
    )
    assert lines[2] == "labelled by: geometry+image-position 200"
    assert "failure reasons" not in stdout
    assert lines[-1].startswith("wrote ") and lines[-1].endswith("dots.json")


def test_fcal20_dots_are_unchanged(real_capture_path, fcal20_config_path, fcal20_definition,
                                   tmp_path, capsys):  # fmt: skip
    out = tmp_path / "dots.json"
    assert main(["detect", str(real_capture_path), "--config", str(fcal20_config_path),
                 "-o", str(out)]) == 0  # fmt: skip
    assert "in 190 of 190 frames" in capsys.readouterr().out
    dots = json.loads(out.read_text())
    expected = detect_sequence(
        read_sequence(real_capture_path).images,
        fcal20_definition,
        segmentation_parameters_from_config(fcal20_config_path),
    )
    names = fcal20_definition.wire_names
    for frame, found in zip(dots["frames"], expected, strict=True):
        assert frame["status"] == found.status == "ok"
        assert frame["labelled_by"] == "geometry"
        np.testing.assert_allclose([frame["points"][n] for n in names], found.points_px, atol=0)


def test_failures_are_counted_by_reason(plus_dir, tmp_path, capsys):
    # 4 frames of the capture, 2 blank ones and one whose image is marked invalid
    source = read_sequence(plus_dir / USTC)
    images = np.concatenate([source.images[:5], np.zeros((2, 480, 640), np.uint8)])
    valid = np.ones(7, dtype=bool)
    valid[4] = False
    capture = tmp_path / "part.igs.mha"
    write_sequence(
        TrackedSequence(timestamps_s=np.arange(7) * 0.1, images=images, image_valid=valid),
        capture,
    )
    out = tmp_path / "dots.json"
    assert main(["detect", str(capture), "--config", str(plus_dir / ICAL), "-o", str(out)]) == 0
    stdout = capsys.readouterr().out
    dots = json.loads(out.read_text())
    assert dots["segmented"] == 4 and dots["frames_total"] == 7
    assert dots["frames"][4]["status"] == "image marked invalid"
    assert dots["frames"][4]["points"] == {} and dots["frames"][4]["labelled_by"] is None
    assert [f["status"] for f in dots["frames"][5:]] == ["0 candidate dots, need 6"] * 2
    assert "N-wire dots found and labelled in 4 of 7 frames" in stdout
    assert "failure reasons (most frequent first):\n" in stdout
    assert "      2  fewer than 6 candidate dots\n" in stdout
    assert "      1  image marked invalid\n" in stdout


def test_reason_kinds():
    assert reason_kind("7 candidate dots, need 9") == "fewer than 9 candidate dots"
    assert reason_kind("1 line of 3 dots, need 3") == "fewer than 3 lines of 3 dots"
    assert reason_kind("ambiguous labelling (0.18 mm vs 0.19 mm)") == "ambiguous labelling"
    assert reason_kind("no pair of lines 9-22 mm apart") == "no pair of lines 9-22 mm apart"


def test_refusals(plus_dir, tmp_path, capsys):
    out = tmp_path / "dots.json"
    capture, config = str(plus_dir / USTC), str(plus_dir / ICAL)
    # a config with segmentation parameters but no phantom
    no_phantom = tmp_path / "segmentation_only.xml"
    no_phantom.write_text(
        '<PlusConfiguration><Segmentation ApproximateSpacingMmPerPixel="0.26"/>'
        "</PlusConfiguration>"
    )
    _refused(capsys, ["detect", capture, "--config", str(no_phantom), "-o", str(out)],
             r"segmentation_only\.xml: .*PhantomDefinition", out)  # fmt: skip
    # a bad segmentation value
    text = (plus_dir / ICAL).read_text().replace(
        'ApproximateSpacingMmPerPixel="0.26"', 'ApproximateSpacingMmPerPixel="fast"'
    )
    bad = tmp_path / "bad_spacing.xml"
    bad.write_text(text)
    _refused(capsys, ["detect", capture, "--config", str(bad), "-o", str(out)],
             r"bad_spacing\.xml: Segmentation attribute ApproximateSpacing", out)  # fmt: skip
    # a tracker-only recording has no images
    tracker = str(plus_dir / "WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha")
    _refused(capsys, ["detect", tracker, "--config", config, "-o", str(out)],
             r"TrackerBuffer-trimmed\.igs\.mha: has no images", out)  # fmt: skip
    # no config given: argparse's usage error, exit 2
    with pytest.raises(SystemExit) as exc:
        main(["detect", capture, "-o", str(out)])
    assert exc.value.code == 2
    assert not out.exists()
