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


# ---------------------------------------------------------------- lying sizes, bounded memory

_EYE = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"
_SIZE = st.one_of(st.integers(0, 5), st.integers(10**5, 10**7), st.integers(10**12, 10**19))
_FRAME_LINES = st.lists(
    st.tuples(
        st.one_of(st.integers(0, 3), st.integers(10**6, 10**8)),
        st.sampled_from(["Timestamp", "ProbeToTrackerTransform", "ImageStatus", "Note"]),
        st.sampled_from(["1.5", _EYE, "OK", "x", "inf"]),
    ),
    max_size=6,
)
_DATA_FILE = st.sampled_from(["LOCAL", "d.raw", "../d.raw", "/etc/passwd", "/dev/zero", "none"])
_PEAK_LIMIT_BYTES = 200e6
"""Far above what these few hundred bytes can describe; far below what lying sizes would take."""


def _lying_file(
    kind: str,
    sizes: tuple[int, int, int],
    compressed: bool,
    declared: int | None,
    lines: list[tuple[int, str, str]],
    data_file: str,
) -> bytes:
    w, h, n = sizes
    if kind == "nrrd":
        head = ["NRRD0004", "type: uchar", "dimension: 3", f"sizes: {w} {h} {n}"]
        head.append(f"encoding: {'gz' if compressed else 'raw'}")
        if data_file != "LOCAL":
            head.append(f"data file: {data_file}")
        head += [f"Seq_Frame{i:04d}_{name}:={value}" for i, name, value in lines]
        return ("\n".join(head) + "\n\n").encode()
    head = ["ObjectType = Image", "NDims = 3", f"DimSize = {w} {h} {n}"]
    head += ["ElementType = MET_UCHAR", f"CompressedData = {compressed}"]
    if declared is not None:
        head.append(f"CompressedDataSize = {declared}")
    head += [f"Seq_Frame{i:04d}_{name} = {value}" for i, name, value in lines]
    head.append(f"ElementDataFile = {data_file}")
    return ("\n".join(head) + "\n").encode()


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    kind=st.sampled_from(["mha", "nrrd"]),
    sizes=st.tuples(_SIZE, _SIZE, _SIZE),
    compressed=st.booleans(),
    declared=st.one_of(st.none(), st.integers(0, 10**15)),
    lines=_FRAME_LINES,
    data_file=_DATA_FILE,
    payload=st.one_of(st.binary(max_size=200), st.just(zlib.compress(bytes(1 << 20)))),
    allow=st.booleans(),
)
def test_lying_headers_are_refused_in_bounded_memory(
    tmp_path: Path,
    kind: str,
    sizes: tuple[int, int, int],
    compressed: bool,
    declared: int | None,
    lines: list[tuple[int, str, str]],
    data_file: str,
    payload: bytes,
    allow: bool,
) -> None:
    import tracemalloc

    folder = tmp_path / "in"
    folder.mkdir(exist_ok=True)
    (tmp_path / "d.raw").write_bytes(payload)
    (folder / "d.raw").write_bytes(payload)
    header = _lying_file(kind, sizes, compressed, declared, lines, data_file)
    path = folder / ("lying.igs.nrrd" if kind == "nrrd" else "lying.igs.mha")
    path.write_bytes(header + (payload if data_file == "LOCAL" else b""))
    tracemalloc.start()
    try:
        seq = read_sequence(path, allow_external_data=allow)
    except SequenceFormatError as exc:
        assert str(exc).startswith(f"{path}: ")
        assert "\n" not in str(exc)
    else:
        # what was accepted is what the file holds: frames described by pixels or by fields
        file_bytes = len(header) + len(payload)
        if seq.images is not None:
            assert seq.images.nbytes <= 1032 * file_bytes + 1024
        else:
            assert seq.n_frames <= 65536 + 4 * len(lines)
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < _PEAK_LIMIT_BYTES, f"{peak / 1e6:.0f} MB for a {len(header)}-byte header"


def _reference_end(data: bytes, *, nrrd: bool) -> int | None:
    """Where the header ends, by a plain search over the whole file (None: no end)."""
    import re

    if nrrd:
        match = re.search(rb"(?:\A|\n)\r?\n", data)
        return match.end() if match else len(data)
    match = re.search(rb"(?m)^[ \t]*ElementDataFile[ \t]*=[^\n]*(?:\n|\Z)", data)
    return match.end() if match else None


_HEADERISH = st.lists(
    st.sampled_from(
        [b"ObjectType = Image\n", b"ElementDataFile = LOCAL", b"ElementDataFile = x\n", b"\n",
         b"\r\n", b"  ElementDataFile\t= y\n", b"A = ElementDataFile = z\n", b"\x00", b"k: v\n",
         b"NRRD0004\n", b"=", b"\r"]
    ),
    max_size=12,
).map(b"".join)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(st.one_of(_HEADERISH, st.binary(max_size=300)), st.integers(1, 7))
def test_header_scan_finds_the_end_a_plain_search_finds(data: bytes, step: int) -> None:
    """Whatever the bytes and wherever the read steps cut them, the scan ends where it should."""
    import io

    from uscal.trackers import _metaio

    saved = _metaio._SCAN_BYTES
    _metaio._SCAN_BYTES = step  # seams everywhere: lines and markers split across reads
    try:
        for nrrd in (False, True):
            try:
                header, offset = _metaio.read_header_bytes(io.BytesIO(data), "f", nrrd=nrrd)
            except SequenceFormatError as exc:
                assert str(exc).startswith("f: ")
                end = _reference_end(data, nrrd=nrrd)
                first = data.split(b"\n", 1)[0].strip()
                assert (
                    end is None
                    or b"\x00" in data[:end]
                    or (not nrrd and first and b"=" not in first)
                    or (nrrd and not first.startswith(b"NRRD"))
                )
            else:
                assert offset == _reference_end(data, nrrd=nrrd)
                assert header == data[:offset] and b"\x00" not in header
    finally:
        _metaio._SCAN_BYTES = saved
