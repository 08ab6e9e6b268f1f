"""The format registry: one entry makes a sequence format or a tracker table usable by
read_sequence / write_sequence / sequence_kind and the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uscal._errors import SequenceFormatError
from uscal.cli import main
from uscal.trackers.formats import SEQUENCE_FORMATS, SequenceFormat, is_tracker_table
from uscal.trackers.io import read_sequence, sequence_kind, write_sequence
from uscal.trackers.sequence import TrackedSequence
from uscal.trackers.tracker_csv import read_tracker_csv


def _write_npz(sequence: TrackedSequence, path: Path, *, compress: bool,
               compression_level: int) -> None:
    """A numpy archive: timestamps, images and each transform with its validity."""
    arrays = {"timestamps_s": sequence.timestamps_s}
    if sequence.images is not None:
        arrays["images"] = sequence.images
    for name, matrices in sequence.transforms.items():
        arrays[f"T_{name}"] = matrices
        arrays[f"V_{name}"] = sequence.transform_valid[name]
    with open(path, "wb") as handle:  # np.savez would append ".npz" to a str name
        (np.savez_compressed if compress else np.savez)(handle, **arrays)


def _read_npz(path: Path, *, allow_external_data: bool) -> TrackedSequence:
    with np.load(path) as data:
        names = [key[2:] for key in data.files if key.startswith("T_")]
        return TrackedSequence(
            timestamps_s=data["timestamps_s"],
            images=data["images"] if "images" in data.files else None,
            transforms={n: data[f"T_{n}"] for n in names},
            transform_valid={n: data[f"V_{n}"] for n in names},
            source=str(path),
        )


def _capture(n: int = 4) -> TrackedSequence:
    rng = np.random.default_rng(3)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(n, 3))
    return TrackedSequence(
        timestamps_s=np.arange(n) * 0.05,
        images=rng.integers(0, 255, size=(n, 6, 5), dtype=np.uint8),
        transforms={"ProbeToTracker": poses},
        transform_valid={"ProbeToTracker": np.array([True, True, False, True])},
    )


def test_registering_a_sequence_format_makes_it_usable_end_to_end(tmp_path, capsys,
                                                                  monkeypatch):
    with pytest.raises(SequenceFormatError, match="unknown sequence file type"):
        sequence_kind(tmp_path / "a.npz")
    monkeypatch.setitem(SEQUENCE_FORMATS, ".npz", SequenceFormat("npz", _read_npz, _write_npz))

    assert sequence_kind(tmp_path / "A.NPZ") == "npz"
    capture = _capture()
    write_sequence(capture, tmp_path / "a.npz")
    back = read_sequence(tmp_path / "a.npz")
    np.testing.assert_array_equal(back.images, capture.images)
    np.testing.assert_array_equal(back.transforms["ProbeToTracker"],
                                  capture.transforms["ProbeToTracker"])

    # the CLI: PLUS file -> the new format -> PLUS file, and uscal info on it
    write_sequence(capture, tmp_path / "a.igs.mha")
    assert main(["convert", str(tmp_path / "a.igs.mha"), str(tmp_path / "b.npz")]) == 0
    assert main(["convert", str(tmp_path / "b.npz"), str(tmp_path / "c.igs.nrrd")]) == 0
    again = read_sequence(tmp_path / "c.igs.nrrd")
    np.testing.assert_array_equal(again.images, capture.images)
    assert again.transform_valid["ProbeToTracker"].tolist() == [True, True, False, True]
    capsys.readouterr()
    assert main(["info", str(tmp_path / "b.npz")]) == 0
    out = capsys.readouterr().out
    assert "ProbeToTracker  3/4 valid" in out and "pixels not kept" not in out
    # a reader that reads the whole file still hands its frames on one by one
    handed: list = []
    streamed = read_sequence(
        tmp_path / "b.npz", on_frame=lambda i, f: handed.append((i, f)), keep_images=False
    )
    assert streamed.images is None and [i for i, _ in handed] == list(range(len(handed)))
    np.testing.assert_array_equal(np.stack([f for _, f in handed]), capture.images)

    monkeypatch.undo()
    assert main(["info", str(tmp_path / "b.npz")]) == 2
    assert "unknown sequence file type" in capsys.readouterr().err


def test_registering_a_read_only_format_refuses_writing(tmp_path, monkeypatch):
    monkeypatch.setitem(SEQUENCE_FORMATS, ".npz",
                        SequenceFormat("npz", _read_npz, no_writer="use .igs.mha"))
    with pytest.raises(SequenceFormatError, match=r"b\.npz: use \.igs\.mha"):
        write_sequence(_capture(), tmp_path / "b.npz")
    assert not (tmp_path / "b.npz").exists()


def test_registering_a_tracker_table_makes_the_cli_read_it(tmp_path, capsys, monkeypatch):
    table = tmp_path / "probe.pos"  # a semicolon-separated export with a new name ending
    table.write_text("t;x;y;z;qw;qx;qy;qz\n0.0;1;2;3;1;0;0;0\n0.1;1;2;4;1;0;0;0\n")
    options = ["--time-column", "t", "--quaternion-columns", "qw,qx,qy,qz",
               "--quaternion-order", "wxyz"]
    assert not is_tracker_table(table)
    assert main(["convert", str(table), str(tmp_path / "x.igs.mha"), *options]) == 2
    capsys.readouterr()

    read_pos = lambda path, **columns: read_tracker_csv(path, **columns)  # noqa: E731
    monkeypatch.setitem(SEQUENCE_FORMATS, ".pos", SequenceFormat("table", read_pos, table=True))
    assert is_tracker_table(table)
    out = tmp_path / "probe.igs.mha"
    assert main(["convert", str(table), str(out), *options]) == 0
    seq = read_sequence(out)
    assert seq.images is None
    np.testing.assert_allclose(seq.transforms["ProbeToTracker"][:, :3, 3], [[1, 2, 3], [1, 2, 4]])
    with pytest.raises(SequenceFormatError, match="unknown sequence file type"):
        read_sequence(table)  # a table needs its column options: not a sequence file
