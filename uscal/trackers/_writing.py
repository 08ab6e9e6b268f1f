"""Writing PLUS sequence files (:func:`uscal.trackers.io.write_sequence`; internal)."""

from __future__ import annotations

import os
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from uscal._errors import SequenceFormatError
from uscal._files import all_or_nothing, atomic_output
from uscal.trackers._plus_keys import (
    _METAIO_KEY_TO_NRRD,
    _METAIO_ONLY,
    _METAIO_STRUCTURAL,
    _NRRD_DEFAULT_SPACE,
    _NRRD_FIELDS,
    _NRRD_STRUCTURAL,
)
from uscal.trackers.formats import sequence_format
from uscal.trackers.sequence import TrackedSequence

# --------------------------------------------------------------------------- writing


def format_number(value: float) -> str:
    """Shortest decimal text that reads back to the same double (<= 17 significant digits).

    Whole numbers are written without a decimal point (``1``, ``0``, ``-0``) as PLUS does.
    """
    text = repr(float(value))
    if text.endswith(".0"):
        text = text[:-2]
    return text


def _matrix_text(matrix: NDArray[np.float64]) -> str:
    return " ".join(format_number(v) for v in matrix.ravel())


def _frame_lines(sequence: TrackedSequence, *, nrrd: bool) -> Iterable[tuple[str, str]]:
    """(key, value) of every per-frame field, frame by frame, in PLUS's order."""
    n = sequence.n_frames
    status_key = "Status" if nrrd else "ImageStatus"
    # regenerated from the data, never copied from frame_fields
    skip = {f"{name}TransformStatus" for name in sequence.transforms}
    skip |= {f"{name}Transform" for name in sequence.transforms} | {"Timestamp"}
    if sequence.images is not None:
        skip |= {"ImageStatus", "Status"}
    extra = [(k, v) for k, v in sequence.frame_fields.items() if k not in skip]
    raw_status = {
        name: sequence.frame_fields.get(f"{name}TransformStatus") for name in sequence.transforms
    }
    valid = sequence.image_valid
    assert valid is not None
    # the matrices as they were read, so that a round trip is lossless
    raw = sequence.raw_transforms
    written = {name: raw.get(name, stack) for name, stack in sequence.transforms.items()}
    for i in range(n):
        prefix = f"Seq_Frame{i:04d}_"
        for name, stack in written.items():
            yield f"{prefix}{name}Transform", _matrix_text(stack[i])
            if sequence.transform_valid[name][i]:
                status = "OK"
            else:
                raw = raw_status[name]
                status = raw[i] if raw and raw[i] and raw[i].upper() != "OK" else "INVALID"
            yield f"{prefix}{name}TransformStatus", status
        for key, values in extra:
            if values[i] != "":
                yield f"{prefix}{key}", values[i]
        if np.isfinite(sequence.timestamps_s[i]):
            yield f"{prefix}Timestamp", format_number(sequence.timestamps_s[i])
        if sequence.images is not None:
            yield f"{prefix}{status_key}", "OK" if valid[i] else "INVALID"


def _written_orientation(sequence: TrackedSequence) -> str:
    """MFA stays MFA (same layout); everything else is written as MF."""
    return "MFA" if sequence.orientation.upper() == "MFA" else "MF"


def _check_writable(sequence: TrackedSequence, path: Path, *, nrrd: bool) -> None:
    """Refuse what the file could not hold or would read back differently."""
    if sequence.images is not None and sequence.images.dtype != np.uint8:
        raise SequenceFormatError(
            f"{path}: images must be uint8 to be written, got {sequence.images.dtype}"
        )
    separator = ":" if nrrd else "="
    fields = [("header", k, (v,)) for k, v in sequence.header_fields.items()]
    fields += [("frame", k, v) for k, v in sequence.frame_fields.items()]
    for kind, key, values in fields:
        if key != key.strip() or not key or "\n" in key or "\r" in key or separator in key:
            raise SequenceFormatError(
                f"{path}: {kind} field name {key!r} cannot be written (empty, surrounding "
                f"spaces, a line break or {separator!r})"
            )
        if kind == "header" and key.startswith("Seq_Frame"):
            raise SequenceFormatError(f"{path}: header field {key!r} looks like a frame field")
        if any("\n" in v or "\r" in v for v in values):
            raise SequenceFormatError(f"{path}: {kind} field {key!r} contains a line break")
        if any(v != v.strip() for v in values):
            raise SequenceFormatError(
                f"{path}: {kind} field {key!r} has a value with surrounding spaces "
                "(it would not read back the same)"
            )


def _pixel_chunks(
    images: NDArray[np.uint8] | None, *, compress: bool, gzip: bool, level: int
) -> Iterable[bytes | memoryview]:
    """The pixel data in chunks (raw or compressed), frame by frame."""
    if images is None:
        return
    frames = np.ascontiguousarray(images)
    if not compress:
        for frame in frames:
            yield memoryview(frame).cast("B")
        return
    compressor = zlib.compressobj(level, zlib.DEFLATED, 31 if gzip else 15)
    for frame in frames:
        chunk = compressor.compress(memoryview(frame).cast("B"))
        if chunk:
            yield chunk
    yield compressor.flush()


def write_sequence(
    sequence: TrackedSequence,
    path: str | os.PathLike[str],
    *,
    compress: bool = True,
    compression_level: int = 1,
) -> None:
    """Write a :class:`TrackedSequence` as a PLUS sequence file (format from the name).

    Parameters
    ----------
    sequence : TrackedSequence
    path : str or path-like
        ``.mha`` (one file), ``.mhd`` (header plus ``<stem>.zraw`` or
        ``<stem>.raw`` next to it) or ``.nrrd`` (one file).
    compress : bool
        zlib (MetaIO) / gzip (NRRD) compressed pixels; raw when False.
    compression_level : int
        zlib level 0-9 (1: fast; the B-mode data compress almost as well as at 6).

    Notes
    -----
    Tracker-only sequences are written as ``DimSize = 0 0 N`` with
    ``ElementType = MET_UCHAR`` and no pixel bytes (NRRD: ``sizes: 0 0 N``).
    Images are written in MF orientation (``MFA`` is kept when the file was
    read as MFA: same layout). Every file appears whole or not at all.

    Raises
    ------
    SequenceFormatError
        Unknown file type, non-uint8 images, a field with a line break.
    """
    path = Path(path)
    writer = sequence_format(path, write=True).load_writer()
    assert writer is not None  # sequence_format(write=True) refuses a format without one
    writer(sequence, path, compress=compress, compression_level=compression_level)


def write_mha_sequence(
    sequence: TrackedSequence, path: Path, *, compress: bool = True, compression_level: int = 1
) -> None:
    """:func:`write_sequence` as one MetaIO file (``.mha``: header and pixels)."""
    _check_before_writing(sequence, path, nrrd=False, compression_level=compression_level)
    _write_metaio(sequence, path, compress=compress, level=compression_level, detached=False)


def write_mhd_sequence(
    sequence: TrackedSequence, path: Path, *, compress: bool = True, compression_level: int = 1
) -> None:
    """:func:`write_sequence` as a MetaIO header ``.mhd`` + ``<stem>.zraw``/``.raw``."""
    _check_before_writing(sequence, path, nrrd=False, compression_level=compression_level)
    _write_metaio(sequence, path, compress=compress, level=compression_level, detached=True)


def write_nrrd_sequence(
    sequence: TrackedSequence, path: Path, *, compress: bool = True, compression_level: int = 1
) -> None:
    """:func:`write_sequence` as one NRRD file (``.nrrd``)."""
    _check_before_writing(sequence, path, nrrd=True, compression_level=compression_level)
    _write_nrrd(sequence, path, compress=compress, level=compression_level)


def _check_before_writing(
    sequence: TrackedSequence, path: Path, *, nrrd: bool, compression_level: int
) -> None:
    _check_writable(sequence, path, nrrd=nrrd)
    if not 0 <= compression_level <= 9:
        raise SequenceFormatError(
            f"{path}: compression_level must be 0..9, got {compression_level}"
        )


def _metaio_header_lines(
    sequence: TrackedSequence, *, compressed: bool, compressed_size: int | None, data_file: str
) -> list[str]:
    n = sequence.n_frames
    if sequence.images is not None:
        _, height, width = sequence.images.shape
    else:
        width = height = 0
    lines = [
        "ObjectType = Image",
        "NDims = 3",
        "BinaryData = True",
        "BinaryDataByteOrderMSB = False",
        f"CompressedData = {'True' if compressed else 'False'}",
    ]
    if compressed_size is not None:
        lines.append(f"CompressedDataSize = {compressed_size}")
    lines.append(f"DimSize = {width} {height} {n}")
    lines.append("ElementType = MET_UCHAR")
    if sequence.images is not None:
        lines.append(f"UltrasoundImageOrientation = {_written_orientation(sequence)}")
    for key, value in sequence.header_fields.items():
        if key in _METAIO_STRUCTURAL or key in _NRRD_FIELDS:
            continue
        lines.append(f"{key} = {value}")
    lines.extend(f"{key} = {value}" for key, value in _frame_lines(sequence, nrrd=False))
    lines.append(f"ElementDataFile = {data_file}")
    return lines


@all_or_nothing  # a detached .mhd: header and data file together, or neither
def _write_metaio(
    sequence: TrackedSequence, path: Path, *, compress: bool, level: int, detached: bool
) -> None:
    compressed = compress and sequence.images is not None
    if not detached:
        # The header needs the compressed size: compress first (small), then write.
        if compressed:
            body: list[bytes | memoryview] = list(
                _pixel_chunks(sequence.images, compress=True, gzip=False, level=level)
            )
            size: int | None = sum(len(c) for c in body)
        else:
            body = list(_pixel_chunks(sequence.images, compress=False, gzip=False, level=level))
            size = None
        header = _metaio_header_lines(
            sequence, compressed=compressed, compressed_size=size, data_file="LOCAL"
        )
        with atomic_output(path, "wb") as handle:
            handle.write(("\n".join(header) + "\n").encode("latin-1", errors="strict"))
            for chunk in body:
                handle.write(chunk)
        return
    stem = path.name[: -len(".mhd")]
    data_name = f"{stem}.zraw" if compressed else f"{stem}.raw"
    data_path = path.parent / data_name
    size = 0
    with atomic_output(data_path, "wb") as handle:
        for chunk in _pixel_chunks(sequence.images, compress=compressed, gzip=False, level=level):
            handle.write(chunk)
            size += len(chunk)
    header = _metaio_header_lines(
        sequence,
        compressed=compressed,
        compressed_size=size if compressed else None,
        data_file=data_name,
    )
    with atomic_output(path, "wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("latin-1"))


def _write_nrrd(sequence: TrackedSequence, path: Path, *, compress: bool, level: int) -> None:
    n = sequence.n_frames
    if sequence.images is not None:
        _, height, width = sequence.images.shape
    else:
        width = height = 0
    compressed = compress and sequence.images is not None
    lines = [
        "NRRD0004",
        "# Complete NRRD file format specification at:",
        "# http://teem.sourceforge.net/nrrd/format.html",
        "type: unsigned char",
        "dimension: 3",
        f"sizes: {width} {height} {n}",
        "kinds: domain domain list",
        f"encoding: {'gz' if compressed else 'raw'}",
        "endian: little",
    ]
    fields = dict(sequence.header_fields)
    # orientation fields: "space" or "space dimension" first, as NRRD requires
    space = {k: fields.pop(k) for k in ("space", "space directions", "space origin") if k in fields}
    if "space" not in space:
        for key, value in _NRRD_DEFAULT_SPACE.items():
            space.setdefault(key, fields.pop(key, value))
    fields.pop("space dimension", None)
    order = ("space", "space dimension", "space directions", "space origin")
    lines.extend(f"{key}: {space[key]}" for key in order if key in space)
    for key, value in fields.items():
        if key in _NRRD_STRUCTURAL or key in _METAIO_STRUCTURAL or key in _METAIO_ONLY:
            continue
        if key in _NRRD_FIELDS:
            lines.append(f"{key}: {value}")
        else:
            lines.append(f"{_METAIO_KEY_TO_NRRD.get(key, key)}:={value}")
    if sequence.images is not None:
        lines.append(f"ultrasound image orientation:={_written_orientation(sequence)}")
    lines.extend(f"{key}:={value}" for key, value in _frame_lines(sequence, nrrd=True))
    with atomic_output(path, "wb") as handle:
        handle.write(("\n".join(lines) + "\n\n").encode("latin-1"))
        for chunk in _pixel_chunks(sequence.images, compress=compressed, gzip=True, level=level):
            handle.write(chunk)
