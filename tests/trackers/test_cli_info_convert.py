"""``uscal info`` and ``uscal convert``: output, conversions, and the error contract."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np
import pytest

from uscal.cli import main
from uscal.trackers.io import read_sequence


def _one_line_error(err: str, start: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"uscal: error: {start}"), lines[0]


def test_info_on_the_real_capture(
    real_capture_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["info", str(real_capture_path)]) == 0
    out = capsys.readouterr().out
    assert "frames:      190" in out
    assert "820 x 616 px, 190/190 valid (orientation MFA)" in out
    assert "duration:    15.165 s" in out
    assert "12.463 Hz mean" in out
    assert "timestamps:  strictly increasing" in out
    for name in ("ProbeToTracker", "ReferenceToTracker", "StylusToTracker"):
        assert f"{name}" in out
    assert "190/190 valid (100.0 %)" in out
    assert "derived:     ProbeToReference 190/190 valid" in out


def test_info_json(real_capture_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "--json", str(real_capture_path)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["schema"] == "uscal.info/1"
    assert data["frames"] == 190 and data["image_size"] == [820, 616]
    assert data["timestamps"]["strictly_increasing"] is True
    # 190 frames over 15.1645 s (first 2572.905343 s, last 2588.069843 s)
    assert data["frame_rate_hz"] == pytest.approx(189 / 15.1645, rel=1e-9)
    assert 0.005 < data["jitter_s"] < 0.02
    assert data["transforms"]["ProbeToTracker"]["fraction_valid"] == 1.0


def test_info_on_a_real_tracker_buffer_with_rotation_defects(
    plus_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # rotations orthonormal only to ~5e-4, as real trackers write them: every frame valid
    path = plus_dir / "WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha"
    assert main(["info", "--json", str(path)]) == 0
    data = json.loads(capsys.readouterr().out)
    for name in ("ProbeToTracker", "ReferenceToTracker", "StylusToTracker"):
        entry = data["transforms"][name]
        assert entry["valid_frames"] == 801
        assert 1e-4 < entry["max_rotation_defect"] < 1e-3
    assert data["derived_transforms"]["ProbeToReference"]["valid_frames"] == 801
    assert main(["info", str(path)]) == 0
    assert "801/801 valid (100.0 %), largest rotation defect 0.00045" in capsys.readouterr().out
    # convert keeps the matrices as the tracker wrote them
    out = tmp_path / "copy.igs.mha"
    assert main(["convert", str(path), str(out)]) == 0
    field = "Seq_Frame0000_ProbeToTrackerTransform ="
    lines = [ln for ln in path.read_text("latin-1").splitlines() if ln.startswith(field)]
    assert lines and lines[0] in out.read_text("latin-1").splitlines()


def test_convert_with_frames_between_formats(real_capture_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "part.igs.nrrd"
    assert main(["convert", str(real_capture_path), str(out), "--frames", "5:15"]) == 0
    part = read_sequence(out)
    full = read_sequence(real_capture_path)
    assert part.n_frames == 10
    np.testing.assert_array_equal(part.images, full.images[5:15])  # type: ignore[index]
    np.testing.assert_array_equal(
        part.transforms["ProbeToTracker"], full.transforms["ProbeToTracker"][5:15]
    )
    np.testing.assert_array_equal(part.timestamps_s, full.timestamps_s[5:15])
    mhd = tmp_path / "part.mhd"
    assert main(["convert", str(out), str(mhd), "--raw"]) == 0
    assert (tmp_path / "part.raw").stat().st_size == 10 * 820 * 616
    np.testing.assert_array_equal(read_sequence(mhd).images, part.images)


def test_convert_from_a_tracker_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    table = tmp_path / "probe.csv"
    table.write_text(
        "t,x,y,z,Rx,Ry,Rz\n0.00,1,2,3,10,20,30\n0.03,1,2,4,11,20,30\n0.06,1,2,5,12,,30\n"
    )
    out = tmp_path / "probe.igs.mha"
    args = [
        "--time-column",
        "t",
        "--euler-columns",
        "Rx,Ry,Rz",
        "--transform-name",
        "ProbeToReference",
    ]
    assert main(["convert", str(table), str(out), *args, "--euler-convention", "rz_ry_rx"]) == 0
    seq = read_sequence(out)
    assert seq.images is None and seq.n_frames == 3
    assert seq.transform_valid["ProbeToReference"].tolist() == [True, True, False]
    capsys.readouterr()
    assert main(["info", str(table), *args, "--euler-convention", "rx_ry_rz"]) == 0
    assert "ProbeToReference  2/3 valid" in capsys.readouterr().out


def test_convert_csv_without_a_convention_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = tmp_path / "probe.csv"
    table.write_text("timestamp,x,y,z,Rx,Ry,Rz\n0,1,2,3,10,20,30\n")
    out = tmp_path / "probe.igs.mha"
    assert main(["convert", str(table), str(out), "--euler-columns", "Rx,Ry,Rz"]) == 2
    _one_line_error(capsys.readouterr().err, f"{table}: --euler-columns needs --euler-convention")
    assert main(["info", str(table)]) == 2
    _one_line_error(capsys.readouterr().err, f"{table}: a tracker table needs --quaternion-columns")
    assert not out.exists()


def _truncated(tmp_path: Path) -> Path:
    path = tmp_path / "cut.igs.mha"
    header = (
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nCompressedData = True\n"
        "DimSize = 4 3 2\nElementType = MET_UCHAR\nSeq_Frame0000_Timestamp = 1\n"
        "ElementDataFile = LOCAL\n"
    )
    path.write_bytes(header.encode() + zlib.compress(bytes(24))[:-8])
    return path


@pytest.mark.parametrize("command", ["info", "convert"])
def test_bad_input_one_line_exit_2_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    bad = _truncated(tmp_path)
    out = tmp_path / "out.igs.mha"
    argv = [command, str(bad)] + ([str(out)] if command == "convert" else [])
    assert main(argv) == 2
    captured = capsys.readouterr()
    _one_line_error(captured.err, f"{bad}: truncated compressed data")
    assert captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.igs.mha"]


def test_convert_refusals(
    real_capture_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["convert", str(real_capture_path), str(tmp_path / "x.png")]) == 2
    _one_line_error(capsys.readouterr().err, f"{tmp_path / 'x.png'}: unknown sequence file type")
    out = tmp_path / "x.igs.mha"
    assert main(["convert", str(real_capture_path), str(out), "--frames", "500:600"]) == 2
    _one_line_error(capsys.readouterr().err, "--frames 500:600 selects no frame of 190")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(SystemExit) as exc:
        main(["convert", str(real_capture_path), str(out), "--frames", "7"])
    assert exc.value.code == 2
    assert "expected A:B" in capsys.readouterr().err
    assert main(["info", str(tmp_path / "missing.igs.mha")]) == 2
    _one_line_error(capsys.readouterr().err, f"{tmp_path / 'missing.igs.mha'}: cannot open")


def test_info_warns_about_non_monotonic_timestamps(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "t.igs.mha"
    frames = "".join(
        f"Seq_Frame{i:04d}_Timestamp = {t}\n" for i, t in enumerate([1.0, 1.1, 1.05, 1.2])
    )
    path.write_text(
        "ObjectType = Image\nNDims = 3\nDimSize = 0 0 4\nElementType = MET_OTHER\n"
        f"{frames}ElementDataFile = LOCAL\n"
    )
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert (
        "NOT strictly increasing" in out
        and "warning: 1 timestamps go back in time (first at frame 2)" in out
    )


def test_convert_never_replaces_the_data_file_it_reads(
    real_capture_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a.mhd keeps its pixels in b.zraw: writing b.mhd (+ b.zraw) would replace them
    first = tmp_path / "a.mhd"
    assert main(["convert", str(real_capture_path), str(first), "--frames", "0:3"]) == 0
    (tmp_path / "a.zraw").rename(tmp_path / "b.zraw")
    header = (tmp_path / "a.mhd").read_text("latin-1").replace(
        "ElementDataFile = a.zraw", "ElementDataFile = b.zraw"
    )
    (tmp_path / "a.mhd").write_text(header, "latin-1")
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert main(["convert", str(tmp_path / "a.mhd"), str(tmp_path / "b.mhd")]) == 2
    _one_line_error(capsys.readouterr().err, f"{tmp_path / 'b.zraw'}: is also an input")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
