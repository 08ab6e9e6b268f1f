"""``uscal shape`` end to end on a small simulated capture, and its errors."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from report_checks import assert_figure

from uscal.cli import main
from uscal.shape.cmm import thesis_cmm_points
from uscal.shape.reconstruct import read_centreline_csv


def test_shape_command(sweep_files, sweep, tmp_path, capsys):
    out = tmp_path / "centreline.csv"
    report = tmp_path / "report"
    cmm = tmp_path / "cmm.csv"  # the points the simulated catheter's spline goes through
    cmm.write_text("x,y,z\n" + "\n".join(",".join(map(str, p)) for p in
                                         thesis_cmm_points("curvy")[:6]))
    code = main(["shape", str(sweep_files["sweep"]), "--calibration",
                 str(sweep_files["calibration"]), "--method", "akf", "--smooth", "-o", str(out),
                 "--cmm", str(cmm), "--report", str(report), "--diameter-mm", "3"])
    assert code == 0
    stdout = capsys.readouterr().out
    assert "60 frames, 60 measured, 0 bridged, 0 lost (akf+rts)" in stdout
    assert "CMM: directed distance max" in stdout
    table = read_centreline_csv(out)
    err = np.linalg.norm(np.c_[table["x_mm"], table["y_mm"], table["z_mm"]]
                         - sweep.truth.points_mm, axis=1)
    assert err.max() < 0.1
    names = ["centreline_3d.png", "residuals.png", "shape_report.json", "track_uv.png"]
    assert sorted(p.name for p in report.iterdir()) == names
    assert f"report: {', '.join(str(report / n) for n in sorted(names, key=_order))}" in stdout
    for name in names[:2] + names[3:]:
        assert_figure(report / name)
    summary = json.loads((report / "shape_report.json").read_text())
    assert summary["cmm"]["directed_max_mm"] < 0.1
    # the report's numbers are the run's: the counts and CMM figures printed, the CSV's frames
    assert summary["schema"] == "uscal.shape-report/1" and summary["method"] == "akf+rts"
    assert summary["sweep"] == str(sweep_files["sweep"]) and summary["frames"] == len(table["x_mm"])
    assert summary["status"] == {"measured": 60, "bridged": 0, "lost": 0}
    shown = re.search(r"CMM: directed distance max (\S+) mm, mean (\S+) mm, rms (\S+) mm; "
                      r"coverage (\S+) mm over (\S+) of (\S+) mm; Hausdorff to the raw points "
                      r"(\S+) mm \(half the largest CMM gap (\S+) mm\)", stdout)
    assert shown is not None
    keys = ["directed_max_mm", "directed_mean_mm", "directed_rms_mm", "coverage_mm",
            "swept_length_mm", "curve_length_mm", "hausdorff_raw_mm", "half_largest_gap_mm"]
    decimals = [2, 2, 2, 2, 1, 1, 2, 2]
    for text, key, places in zip(shown.groups(), keys, decimals, strict=True):
        assert float(text) == pytest.approx(summary["cmm"][key], abs=0.5 * 10.0**-places), key


def _order(name: str) -> int:
    """The order in which ``write_shape_report`` lists its files."""
    return ["centreline_3d.png", "track_uv.png", "residuals.png", "shape_report.json"].index(name)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"schema": "uscal.lag/1"}, "schema must be 'uscal.nwire/1', got 'uscal.lag/1'"),
        ({"image_size": [640, 480]}, "image_size is 640x480 px but the images of"),
        ({"ImageToProbe": [[1, 0, 0], [0, 1, 0]]}, r"ImageToProbe must have shape \(4, 4\)"),
    ],
)
def test_bad_calibration(sweep_files, tmp_path, capsys, change, message):
    data = json.loads(sweep_files["calibration"].read_text())
    data.update(change)
    cal = tmp_path / "bad.json"
    cal.write_text(json.dumps(data))
    out = tmp_path / "c.csv"
    code = main(["shape", str(sweep_files["sweep"]), "--calibration", str(cal), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("uscal: error: ") and err.count("\n") == 1
    assert message.split(" but")[0].split(r"\(")[0] in err
    assert not out.exists()


def test_thesis_cmm_points_by_name(sweep_files, tmp_path, capsys):
    out = tmp_path / "c.csv"
    code = main(["shape", str(sweep_files["sweep"]), "--calibration",
                 str(sweep_files["calibration"]), "-o", str(out), "--cmm", "thesis:curvy"])
    assert code == 0 and "Hausdorff to the raw points" in capsys.readouterr().out
    code = main(["shape", str(sweep_files["sweep"]), "--calibration",
                 str(sweep_files["calibration"]), "-o", str(tmp_path / "d.csv"),
                 "--cmm", "thesis:spiral"])
    assert code == 2 and "the thesis's catheters are" in capsys.readouterr().err


def test_bad_cmm_file_leaves_no_output(sweep_files, tmp_path, capsys):
    cmm = tmp_path / "cmm.csv"
    cmm.write_text("x,y\n1,2\n3,4\n")
    out = tmp_path / "c.csv"
    code = main(["shape", str(sweep_files["sweep"]), "--calibration",
                 str(sweep_files["calibration"]), "-o", str(out), "--cmm", str(cmm)])
    assert code == 2
    assert "cmm.csv: line 2 has 2 columns, need three numeric columns" in capsys.readouterr().err
    assert not out.exists()


def test_lost_sweep_and_usage_errors(sweep_files, sweep, tmp_path, capsys):
    import dataclasses

    from uscal.trackers.io import write_sequence

    images = sweep.sequence.images.copy()
    images[8:50] = 0
    lost = tmp_path / "lost.igs.mha"
    write_sequence(dataclasses.replace(sweep.sequence, images=images), lost)
    out = tmp_path / "c.csv"
    code = main(["shape", str(lost), "--calibration", str(sweep_files["calibration"]),
                 "-o", str(out)])
    assert code == 2
    assert "catheter lost in 42 of 60 frames (8-49)" in capsys.readouterr().err
    assert not out.exists()
    code = main(["shape", str(sweep_files["sweep"]), "--calibration",
                 str(sweep_files["calibration"]), "-o", str(out), "--method", "pf", "--smooth"])
    assert code == 2 and "--smooth works with --method kf or akf" in capsys.readouterr().err
    assert not out.exists()
