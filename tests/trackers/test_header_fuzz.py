"""Fuzzing the header parsers and the reader: bad bytes give SequenceFormatError, never a crash."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uscal._errors import SequenceFormatError
from uscal.trackers._metaio import parse_metaio_header, parse_nrrd_header
from uscal.trackers.io import read_sequence

_KEY = st.text(
    alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E, exclude_characters="="),
    min_size=1,
    max_size=20,
)
_VALUE = st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=40)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_metaio_parser_on_random_bytes(data: bytes) -> None:
    try:
        header = parse_metaio_header(data, "fuzz.mha")
    except SequenceFormatError as exc:
        assert str(exc).startswith("fuzz.mha: ")
    else:
        assert "ElementDataFile" in header.fields


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_nrrd_parser_on_random_bytes(data: bytes) -> None:
    try:
        parse_nrrd_header(b"NRRD0004\n" + data, "fuzz.nrrd")
    except SequenceFormatError as exc:
        assert str(exc).startswith("fuzz.nrrd: ")


_FRAME_NAME = st.text(
    alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E, exclude_characters="="),
    min_size=1,
    max_size=20,
)


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(_KEY.filter(lambda k: not k.startswith("Seq_Frame")), _VALUE, max_size=12),
    st.lists(st.tuples(st.integers(0, 9999), _FRAME_NAME, _VALUE), max_size=12),
)
def test_metaio_parser_recovers_written_fields(
    fields: dict[str, str], frame_fields: list[tuple[int, str, str]]
) -> None:
    fields = {k: v.strip() for k, v in fields.items() if k != "ElementDataFile"}
    frame_fields = [(i, n, v.strip()) for i, n, v in frame_fields]
    text = "".join(f"{k} = {v}\n" for k, v in fields.items())
    text += "".join(f"Seq_Frame{i:04d}_{n} = {v}\n" for i, n, v in frame_fields)
    header = parse_metaio_header((text + "ElementDataFile = LOCAL\n").encode(), "f.mha")
    assert header.fields == {**fields, "ElementDataFile": "LOCAL"}
    assert header.frame_fields == frame_fields


def _valid_file() -> bytes:
    pixels = np.arange(4 * 3 * 2, dtype=np.uint8).tobytes()
    lines = [
        "ObjectType = Image",
        "NDims = 3",
        "BinaryData = True",
        "CompressedData = True",
        f"CompressedDataSize = {len(zlib.compress(pixels))}",
        "DimSize = 4 3 2",
        "ElementType = MET_UCHAR",
        "UltrasoundImageOrientation = MF",
        "Seq_Frame0000_ProbeToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1",
        "Seq_Frame0000_ProbeToTrackerTransformStatus = OK",
        "Seq_Frame0000_Timestamp = 0.5",
        "Seq_Frame0001_ProbeToTrackerTransform = 0 -1 0 1 1 0 0 2 0 0 1 3 0 0 0 1",
        "Seq_Frame0001_ProbeToTrackerTransformStatus = OK",
        "Seq_Frame0001_Timestamp = 0.6",
        "ElementDataFile = LOCAL",
    ]
    return ("\n".join(lines) + "\n").encode() + zlib.compress(pixels)


VALID = _valid_file()


@settings(
    max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    cut=st.integers(min_value=0, max_value=len(VALID)),
    flips=st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.integers(0, 255)), max_size=4),
)
def test_reader_on_damaged_files(tmp_path: Path, cut: int, flips: list[tuple[int, int]]) -> None:
    data = bytearray(VALID[:cut])
    for pos, value in flips:
        if pos < len(data):
            data[pos] = value
    path = tmp_path / "fuzz.igs.mha"
    path.write_bytes(bytes(data))
    try:
        seq = read_sequence(path)
    except SequenceFormatError as exc:
        assert str(exc).startswith(f"{path}: ")
    else:
        # whatever was accepted is self-consistent
        assert seq.n_frames == len(seq.timestamps_s)
        for name, stack in seq.transforms.items():
            assert stack.shape == (seq.n_frames, 4, 4)
            assert seq.transform_valid[name].shape == (seq.n_frames,)


def test_valid_fuzz_base_file(tmp_path: Path) -> None:
    path = tmp_path / "ok.igs.mha"
    path.write_bytes(VALID)
    seq = read_sequence(path)
    assert seq.images is not None and seq.images.shape == (2, 3, 4)
    assert seq.transform_valid["ProbeToTracker"].all()


@pytest.mark.parametrize("cut", [10, 200, len(VALID) - 3])
def test_truncations_of_the_base_file_are_errors(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "cut.igs.mha"
    path.write_bytes(VALID[:cut])
    with pytest.raises(SequenceFormatError, match=r"cut\.igs\.mha: "):
        read_sequence(path)
