"""Tests of `uscal demo`: simulate, calibrate, validate against the truth, report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from report_checks import assert_nwire_page

from uscal.cli import main

SMALL = ["--image-size", "400", "300", "--spacing", "0.16", "0.15"]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, int]:
    out = tmp_path_factory.mktemp("demo") / "out"
    import contextlib
    import io

    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        code = main(["demo", "-o", str(out), "--seed", "2", *SMALL])  # 150 frames
    return out, buffer.getvalue(), code


def test_demo_runs_end_to_end(demo_run: tuple[Path, str, int]) -> None:
    out, printed, code = demo_run
    assert code == 0
    for name in ("capture.igs.mha", "config.xml", "truth.json", "result.json", "validation.json"):
        assert (out / name).is_file(), name
    # the report shows the result's numbers, and every figure it shows decodes
    assert_nwire_page(out / "report", json.loads((out / "result.json").read_text()))
    for phrase in ("frames segmented:", "2D reprojection RMS:", "PRE3D:", "error vs truth"):
        assert phrase in printed
    assert "within the accuracy target" in printed


@pytest.mark.parametrize("change", ["pre3d", "matrix", "validation", "image"])
def test_the_report_check_sees_a_number_or_a_figure_that_differs(
    demo_run: tuple[Path, str, int], tmp_path: Path, change: str
) -> None:
    """The page check fails when the JSON says other than the page (so it can fail)."""
    import shutil

    out, _, _ = demo_run
    result = json.loads((out / "result.json").read_text())
    report = tmp_path / "report"
    shutil.copytree(out / "report", report)
    if change == "pre3d":
        result["calibration"]["pre3d_mm"]["mean"] += 0.002  # over the 3 decimals shown
    elif change == "matrix":
        result["ImageToProbe"][0][3] += 1e-5
    elif change == "validation":
        result["validation"] = result["calibration"]  # a row the page does not have
    else:
        (report / "frames.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    with pytest.raises(AssertionError):
        assert_nwire_page(report, result)


def test_demo_result_is_within_the_accuracy_target(demo_run: tuple[Path, str, int]) -> None:
    out, _, _ = demo_run
    check = json.loads((out / "validation.json").read_text(encoding="utf-8"))
    assert check["schema"] == "uscal.validation/1"
    from uscal._commands.demo import MAX_BOUND_MM, MEAN_BOUND_MM

    # the default estimator's target on simulations (0.04 mm mean), and 0.3 mm max
    assert check["mapped_points_mm"]["mean"] <= MEAN_BOUND_MM == 0.04
    assert check["mapped_points_mm"]["max"] <= MAX_BOUND_MM
    result = json.loads((out / "result.json").read_text(encoding="utf-8"))
    assert result["schema"] == "uscal.nwire/1"
    assert result["calibration"]["segmented"] >= 135


def test_validate_agrees_with_the_demo(
    demo_run: tuple[Path, str, int], capsys: pytest.CaptureFixture[str]
) -> None:
    out, _, _ = demo_run
    code = main(
        [
            "validate",
            str(out / "result.json"),
            "--truth",
            str(out / "truth.json"),
            "--json",
            "--tolerance-mm",
            "0.1",
        ]
    )
    data = json.loads(capsys.readouterr().out)
    demo = json.loads((out / "validation.json").read_text(encoding="utf-8"))
    assert code == 0
    for key in ("mean", "p95", "max"):
        assert data["mapped_points_mm"][key] == pytest.approx(demo["mapped_points_mm"][key])


def test_demo_bad_input_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--phantom", "no-such-phantom"]) == 2
    assert "not a built-in phantom" in capsys.readouterr().err
    assert not out.exists()


def test_demo_refusal_after_the_simulation_removes_its_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import uscal.calib.nwire.report
    from uscal._errors import DegenerateDataError

    def refuse(*args, **kwargs):
        raise DegenerateDataError("too few frames segmented")

    monkeypatch.setattr(uscal.calib.nwire.report, "write_report", refuse)
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("kept\n", encoding="utf-8")  # not written by the demo
    assert main(["demo", "-o", str(out), "--frames", "12", *SMALL]) == 2
    assert capsys.readouterr().err.strip() == "uscal: error: too few frames segmented"
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
