"""Hostile sequence files: tiny lying headers, endless data files, headers without end.

Each memory-hostile file is read by ``uscal info`` in a child process whose
address space is capped at 1.5 GB (:mod:`capped_cli`); before the readers
checked sizes against the file, these drove ``uscal info`` past 3.5 GB, read
``/dev/zero`` without end or died with a MemoryError. Now each is refused with
exit 2 and one ``uscal: error:`` line within seconds (the time bound is loose:
the machine is shared), holding little memory.
"""

from __future__ import annotations

import os
import re
import zlib
from pathlib import Path

import numpy as np
import pytest
from capped_cli import assert_refused, run_capped

from uscal._errors import SequenceFormatError
from uscal.trackers.io import read_sequence, write_sequence

_EYE = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"


def _header(*lines: str, end: str = "LOCAL") -> bytes:
    return (
        "\n".join(["ObjectType = Image", "NDims = 3", *lines, f"ElementDataFile = {end}"]) + "\n"
    ).encode()


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


# ------------------------------------------------------------------ memory under a cap


def test_lying_dimsize_with_one_far_frame_field(tmp_path: Path) -> None:
    # the 284-byte file: DimSize 0 0 9999999 and fields for frame 9999998 only
    path = _write(
        tmp_path / "lying.igs.mha",
        _header(
            "DimSize = 0 0 9999999",
            "ElementType = MET_UCHAR",
            f"Seq_Frame9999998_ProbeToTrackerTransform = {_EYE}",
            "Seq_Frame9999998_ProbeToTrackerTransformStatus = OK",
            "Seq_Frame9999998_Timestamp = 1.0",
        ),
    )
    assert path.stat().st_size < 400
    run = run_capped(["info", str(path)])
    assert_refused(run, mentions="declares 9999999 frames")
    assert run.peak_rss_mb < 400


@pytest.mark.parametrize("allow", [False, True])
def test_dev_zero_as_compressed_data_file(tmp_path: Path, allow: bool) -> None:
    header = _header(
        "DimSize = 100 100 10", "ElementType = MET_UCHAR", "CompressedData = True",
        end="/dev/zero",
    )  # fmt: skip
    path = _write(tmp_path / "zero.mhd", header)
    run = run_capped(["info", str(path), *(["--allow-external-data"] if allow else [])])
    line = assert_refused(run, mentions="/dev/zero")
    assert ("not a regular file" in line) if allow else ("outside the header's folder" in line)


def test_symlink_to_dev_zero_inside_the_folder(tmp_path: Path) -> None:
    (tmp_path / "data.zraw").symlink_to("/dev/zero")
    header = _header(
        "DimSize = 100 100 10", "ElementType = MET_UCHAR", "CompressedData = True",
        end="data.zraw",
    )  # fmt: skip
    path = _write(tmp_path / "zero.mhd", header)
    assert_refused(run_capped(["info", str(path)]), mentions="outside the header's folder")
    allowed = run_capped(["info", str(path), "--allow-external-data"])
    assert_refused(allowed, mentions="not a regular file")


def test_huge_compressed_data_size(tmp_path: Path) -> None:
    header = _header(
        "DimSize = 100 100 10", "ElementType = MET_UCHAR", "CompressedData = True",
        "CompressedDataSize = 99999999999999",
    )  # fmt: skip
    path = _write(tmp_path / "huge.igs.mha", header + zlib.compress(bytes(100)))
    assert_refused(run_capped(["info", str(path)]), mentions="CompressedDataSize = 99999999999999")


def test_256_mb_without_end_of_header(tmp_path: Path) -> None:
    # valid 'key = value' lines and no ElementDataFile: only reading tells; one pass, little memory
    path = tmp_path / "noend.igs.mha"
    line = b"Seq_Frame0000_Note = " + b"a" * 1000 + b"\n"
    block = line * 1024
    with open(path, "wb") as handle:
        handle.write(b"ObjectType = Image\n")
        while handle.tell() <= (256 << 20):
            handle.write(block)
    run = run_capped(["info", str(path)])
    assert_refused(
        run, mentions="no end of the header (an ElementDataFile line) in the first 256 MB"
    )
    assert run.peak_rss_mb < 300  # the old reader held the file three times over (1.09 GB)


def test_sparse_frame_table_of_many_names(tmp_path: Path) -> None:
    # 3000 frames x 3001 per-frame fields from 6000 lines: 9 M cells, gigabytes of matrices
    n = 3000
    lines = [f"Seq_Frame{i:04d}_Timestamp = {i}" for i in range(n)]
    lines += [f"Seq_Frame0000_Tool{k}ToTrackerTransform = {_EYE}" for k in range(n)]
    path = _write(
        tmp_path / "sparse.igs.mha",
        _header(f"DimSize = 0 0 {n}", "ElementType = MET_UCHAR", *lines),
    )
    run = run_capped(["info", str(path)])
    assert_refused(run, mentions=f"declares {n} frames with {n + 1} per-frame fields")
    assert run.peak_rss_mb < 400


def test_few_compressed_bytes_for_millions_of_dummy_frames(tmp_path: Path) -> None:
    n = 4_000_000
    stream = zlib.compress(bytes(n), 9)  # 1 x 1 images: 4 MB of pixels in 4 KB
    header = _header(
        f"DimSize = 1 1 {n}", "ElementType = MET_UCHAR", "CompressedData = True",
        f"CompressedDataSize = {len(stream)}", f"Seq_Frame0000_ProbeToTrackerTransform = {_EYE}",
    )  # fmt: skip
    path = _write(tmp_path / "dummy.igs.mha", header + stream)
    run = run_capped(["info", str(path)])
    assert_refused(run, mentions=f"declares {n} frames with 1 per-frame fields")
    assert run.peak_rss_mb < 400


def test_decompression_bomb_is_inflated_no_further_than_declared(tmp_path: Path) -> None:
    stream = zlib.compress(bytes(200 << 20), 9)  # 200 MB of zeros in 200 KB
    header = _header(
        "DimSize = 4 3 1", "ElementType = MET_UCHAR", "CompressedData = True",
        f"CompressedDataSize = {len(stream)}",
    )  # fmt: skip
    path = _write(tmp_path / "bomb.igs.mha", header + stream)
    run = run_capped(["info", str(path)])
    assert_refused(run, mentions="compressed data hold more than the 12 bytes")
    assert run.peak_rss_mb < 300


# ------------------------------------------------------------------ quick refusals


def test_binary_file_named_like_a_capture_is_refused_after_one_step(tmp_path: Path) -> None:
    path = tmp_path / "big.igs.mha"
    with open(path, "wb") as handle:
        handle.truncate(1 << 30)  # 1 GB of zeros (sparse): no line break, no header
    with pytest.raises(SequenceFormatError, match="a header line is longer than 1 MB"):
        read_sequence(path)


def test_nul_bytes_before_the_end_of_the_header(tmp_path: Path) -> None:
    path = _write(tmp_path / "nul.igs.mha", b"ObjectType = Image\nNDims = 3\x00\n" + bytes(100))
    with pytest.raises(SequenceFormatError, match=r"no ElementDataFile line before binary data"):
        read_sequence(path)
    nrrd = _write(tmp_path / "nul.nrrd", b"NRRD0004\ntype: uchar\x00\n\n")
    with pytest.raises(SequenceFormatError, match=r"binary data .* NRRD header"):
        read_sequence(nrrd)


@pytest.mark.parametrize(
    ("first", "message"),
    [(b"\x89PNG\r\n", "header line 1 is not 'key = value'"), (b"GIF89a\n", "line 1 is not")],
)
def test_first_line_decides_at_once(tmp_path: Path, first: bytes, message: str) -> None:
    path = _write(tmp_path / "x.igs.mha", first + b"y" * 100 + b"\n" * 10)
    with pytest.raises(SequenceFormatError, match=re.escape(message)):
        read_sequence(path)
    nrrd = _write(tmp_path / "x.nrrd", b"NRRX0004\ntype: uchar\n")
    with pytest.raises(SequenceFormatError, match="not a NRRD file"):
        read_sequence(nrrd)


def test_repeated_lines_do_not_buy_room_for_empty_frames(tmp_path: Path) -> None:
    lines = [f"Seq_Frame0000_ProbeToTrackerTransform = {_EYE}"] * 60_000
    path = _write(
        tmp_path / "repeat.igs.mha",
        _header("DimSize = 0 0 200000", "ElementType = MET_UCHAR", *lines),
    )
    with pytest.raises(SequenceFormatError, match=r"declares 200000 frames .* gives only 1 "):
        read_sequence(path)


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        ([f"DimSize = 0 0 {'9' * 5000}"], r"DimSize = 0 0 9+\.\.\. is out of range"),
        (
            ["DimSize = 0 0 1", f"Seq_Frame{'1' * 5000}_Timestamp = 1"],
            r"frame number of 5000 digits",
        ),
        (["DimSize = 0 0 1_0"], r"DimSize must be whole numbers"),
        (["DimSize = 0 0 1", "Seq_Frame0000_Timestamp = inf"], r"Timestamp is not a finite number"),
        (["DimSize = 0 0 1", "Seq_Frame0000_Timestamp = nan"], r"Timestamp is not a finite number"),
    ],
)
def test_numbers_beyond_reason(tmp_path: Path, lines: list[str], message: str) -> None:
    path = _write(tmp_path / "n.igs.mha", _header("ElementType = MET_UCHAR", *lines))
    with pytest.raises(SequenceFormatError, match=message):
        read_sequence(path)


def test_fifo_header_and_data_file_are_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "f.igs.mha"
    os.mkfifo(fifo)
    run = run_capped(["info", str(fifo)], timeout_s=30)
    assert_refused(run, mentions="is not a regular file")
    os.mkfifo(tmp_path / "d.raw")
    header = _write(
        tmp_path / "d.mhd", _header("DimSize = 4 3 1", "ElementType = MET_UCHAR", end="d.raw")
    )
    with pytest.raises(SequenceFormatError, match=r"the data file d\.raw is not a regular file"):
        read_sequence(header)


# ------------------------------------------------------------------ data files outside the folder


def _small_sequence_files(folder: Path, make_sequence) -> Path:
    """A compressed .mhd + .zraw pair in ``folder``; returns the header."""
    seq = make_sequence(n_frames=3, width=4, height=3)
    write_sequence(seq, folder / "s.mhd")
    return folder / "s.mhd"


def _point_at(header: Path, data_file: str) -> None:
    text = header.read_text(encoding="latin-1")
    header.write_text(
        re.sub(r"ElementDataFile = .*", f"ElementDataFile = {data_file}", text), encoding="latin-1"
    )


def test_metaio_data_file_outside_the_folder(tmp_path: Path, make_sequence) -> None:
    header = _small_sequence_files(tmp_path, make_sequence)
    inner = tmp_path / "inner"
    inner.mkdir()
    moved = inner / "s.mhd"
    header.rename(moved)
    _point_at(moved, "../s.zraw")
    with pytest.raises(SequenceFormatError, match=r"the data file \.\./s\.zraw is outside"):
        read_sequence(moved)
    assert read_sequence(moved, allow_external_data=True).n_frames == 3
    _point_at(moved, "/etc/passwd")
    with pytest.raises(SequenceFormatError, match="/etc/passwd is outside the header's folder"):
        read_sequence(moved)
    run = run_capped(["info", str(moved)])
    assert_refused(run, mentions="--allow-external-data")


def test_data_file_in_a_subfolder_and_through_an_inner_symlink_is_fine(
    tmp_path: Path, make_sequence
) -> None:
    header = _small_sequence_files(tmp_path, make_sequence)
    (tmp_path / "data").mkdir()
    (tmp_path / "s.zraw").rename(tmp_path / "data" / "s.zraw")
    _point_at(header, "data/s.zraw")
    assert read_sequence(header).n_frames == 3
    (tmp_path / "link.zraw").symlink_to(tmp_path / "data" / "s.zraw")
    _point_at(header, "link.zraw")
    assert read_sequence(header).n_frames == 3


def test_symlink_leaving_the_folder_is_outside(tmp_path: Path, make_sequence) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    header = _small_sequence_files(outside, make_sequence)
    inner = tmp_path / "inner"
    inner.mkdir()
    header.rename(inner / "s.mhd")
    (inner / "s.zraw").symlink_to(outside / "s.zraw")
    with pytest.raises(SequenceFormatError, match=r"resolves to .*outside"):
        read_sequence(inner / "s.mhd")


def test_nrrd_data_file_outside_the_folder(tmp_path: Path) -> None:
    pixels = np.arange(12, dtype=np.uint8).tobytes()
    (tmp_path / "pix.raw").write_bytes(pixels)
    inner = tmp_path / "inner"
    inner.mkdir()
    lines = ["NRRD0004", "type: uchar", "dimension: 3", "sizes: 4 3 1", "encoding: raw"]
    for target in ("../pix.raw", "/etc/passwd", str(tmp_path / "pix.raw")):
        path = inner / "d.nhdr"
        path.write_text("\n".join([*lines, f"data file: {target}"]) + "\n\n")
        with pytest.raises(SequenceFormatError, match="is outside the header's folder"):
            read_sequence(path)
    seq = read_sequence(path, allow_external_data=True)
    assert seq.images is not None and seq.images.tobytes() == pixels
