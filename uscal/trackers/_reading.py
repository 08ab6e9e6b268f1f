"""Reading PLUS sequence files (:func:`uscal.trackers.io.read_sequence`; internal)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from uscal._errors import SequenceFormatError
from uscal._files import declare_input
from uscal.trackers import _metaio
from uscal.trackers._frames import FrameCallback, FrameSink, orientation_flips
from uscal.trackers._layout import _Layout, _metaio_layout, _nrrd_layout
from uscal.trackers._plus_keys import (
    _MAX_DEFLATE_RATIO,
    _METAIO_STRUCTURAL,
    _NRRD_DEFAULT_SPACE,
    _NRRD_KEY_TO_METAIO,
    _NRRD_STRUCTURAL,
    _TEXT_ROUNDING_DEFECT,
)
from uscal.trackers._rigid import project_tracked
from uscal.trackers.sequence import TrackedSequence

logger = logging.getLogger("uscal.trackers.io")

PIXELS_NOT_KEPT = "pixels not kept: each frame was handed on as it was decoded"
"""The note of a sequence read with ``keep_images=False``."""


def read_plus(
    path: Path,
    *,
    allow_external_data: bool,
    nrrd: bool,
    on_frame: FrameCallback | None = None,
    keep_images: bool = True,
) -> TrackedSequence:
    """:func:`uscal.trackers.io.read_sequence` of a MetaIO (``nrrd=False``) or NRRD file.

    ``on_frame(index, image)`` is called with each frame (MF, grey) as soon as
    it is decoded; ``keep_images=False`` keeps none of them (``images`` is
    then None, ``image_valid`` still the frames' status).
    """
    source = str(path)
    _metaio.check_regular_file(path, source)
    try:
        handle = open(path, "rb")
    except OSError as exc:
        raise SequenceFormatError(f"{source}: cannot open: {exc.strerror or exc}") from None
    with handle:
        header_bytes, offset = _metaio.read_header_bytes(handle, source, nrrd=nrrd)
        if nrrd:
            raw = _metaio.parse_nrrd_header(header_bytes, source)
            layout = _nrrd_layout(raw.fields, source)
        else:
            raw = _metaio.parse_metaio_header(header_bytes, source)
            layout = _metaio_layout(raw.fields, source)
        del header_bytes
        notes = [*raw.notes, *layout.notes]
        sink = _sink(raw, layout, on_frame, keep_images, nrrd=nrrd)
        if layout.data_file is None:
            handle.seek(offset)
            sink = _read_pixels(handle, layout, source, notes, sink)
        else:
            sink = _read_data_file(path, layout, source, notes, allow_external_data, sink)
    # after the pixel sizes were checked against the file (their messages say more)
    _metaio.check_frame_table(
        raw.frame_fields, layout.n_frames, has_pixels=layout.n_bytes > 0, source=source
    )
    return _assemble(raw, layout, sink, notes, source, nrrd=nrrd)


def _sink(
    raw: _metaio.RawHeader,
    layout: _Layout,
    on_frame: FrameCallback | None,
    keep: bool,
    *,
    nrrd: bool,
) -> FrameSink:
    """The sink the pixel bytes are decoded into: frames in MF grey, handed on as decoded."""
    _, orientation = _header_fields(raw.fields, nrrd=nrrd)
    # an unknown orientation is refused once the pixels are read (_images), as before
    flips = orientation_flips(orientation or "MF") or (False, False)
    dummy = layout.width == 1 and layout.height == 1  # possibly a tracker-only file's
    return FrameSink(
        width=layout.width,
        height=layout.height,
        channels=layout.channels,
        n_frames=layout.n_frames,
        flips=flips,
        on_frame=None if dummy else on_frame,
        keep=keep or dummy,
    )


def _read_data_file(
    path: Path,
    layout: _Layout,
    source: str,
    notes: list[str],
    allow_external: bool,
    sink: FrameSink,
) -> FrameSink | None:
    """The pixels of a detached data file (checked to be a regular file in the header's folder)."""
    assert layout.data_file is not None
    data_path = _metaio.resolve_data_file(
        path, layout.data_file, source, allow_external=allow_external
    )
    _metaio.check_regular_file(data_path, source, f"the data file {layout.data_file}")
    declare_input(data_path)
    try:
        data_handle = open(data_path, "rb")
    except OSError as exc:
        if layout.n_bytes == 0:
            notes.append(f"data file {layout.data_file} not found (no pixels needed)")
            return None
        raise SequenceFormatError(
            f"{source}: cannot open the data file {layout.data_file} ({exc.strerror or exc})"
        ) from None
    with data_handle:
        # messages name the header first, then its data file
        return _read_pixels(
            data_handle, layout, f"{source}: data file {layout.data_file}", notes, sink
        )


def _read_pixels(
    handle: BinaryIO, layout: _Layout, source: str, notes: list[str], sink: FrameSink
) -> FrameSink | None:
    """The pixels from ``handle`` (positioned at the data) decoded into ``sink``; None if none.

    Every size is checked against the bytes the (regular) file holds before the
    array is allocated; a compressed stream is read no further than its
    declared size and inflated no further than the pixel bytes.
    """
    n_bytes = layout.n_bytes
    available = _metaio._count_rest(handle)
    if n_bytes == 0:
        if available:
            notes.append(
                f"{available} stray bytes after the header ignored (no pixel data expected)"
            )
        return None
    if not layout.compressed:
        if available < n_bytes:  # checked before allocating what the header claims
            raise SequenceFormatError(
                f"{source}: truncated pixel data: {layout.what} needs {n_bytes} bytes, "
                f"only {available} follow{_metaio.zlib_hint(handle)}"
            )
        stray = _metaio.read_raw_pixels(handle, n_bytes, source, what=layout.what, sink=sink)
        if stray:
            notes.append(f"{stray} bytes after the pixel data ignored")
        return sink
    stream_bytes = available
    if layout.compressed_size is not None:
        if layout.compressed_size > available:
            raise SequenceFormatError(
                f"{source}: truncated data: CompressedDataSize = {layout.compressed_size} but "
                f"only {available} bytes follow the header"
            )
        stream_bytes = layout.compressed_size
    if n_bytes > _MAX_DEFLATE_RATIO * stream_bytes + 1024:
        raise SequenceFormatError(
            f"{source}: truncated compressed data: {stream_bytes} bytes cannot inflate to the "
            f"{n_bytes} bytes of {layout.what}"
        )
    after = _metaio.inflate_pixels(
        handle, stream_bytes, n_bytes, source, what=layout.what, gzip=layout.gzip, sink=sink
    )
    stray = after + available - stream_bytes
    if stray:
        notes.append(f"{stray} bytes after the compressed pixel data ignored")
    return sink


def _parse_matrices(
    name: str, values: list[str | None], source: str
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(N, 4, 4) matrices of one transform and which frames had one (16 numbers each)."""
    n = len(values)
    present = np.array([v is not None for v in values], dtype=bool)
    rows: list[list[str]] = []
    identity = ["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1"]
    for i, value in enumerate(values):
        if value is None:
            rows.append(identity)
            continue
        parts = value.split()
        if len(parts) != 16:
            raise SequenceFormatError(
                f"{source}: malformed matrix Seq_Frame{i:04d}_{name}Transform: expected 16 "
                f"numbers, got {len(parts)}"
            )
        rows.append(parts)
    try:
        matrices = np.array(rows, dtype=np.float64).reshape(n, 4, 4)
    except ValueError:
        for i, parts in enumerate(rows):
            try:
                [float(p) for p in parts]
            except ValueError:
                raise SequenceFormatError(
                    f"{source}: malformed matrix Seq_Frame{i:04d}_{name}Transform: "
                    f"not numbers: {' '.join(parts)[:60]!r}"
                ) from None
        raise
    return matrices, present


def _parse_timestamps(values: list[str | None], source: str) -> NDArray[np.float64]:
    out = np.full(len(values), np.nan)
    for i, value in enumerate(values):
        if value is None:
            continue
        try:
            out[i] = float(value)
        except ValueError:
            raise SequenceFormatError(
                f"{source}: Seq_Frame{i:04d}_Timestamp is not a number: {value[:40]!r}"
            ) from None
        if not np.isfinite(out[i]):  # NaN stands for a missing field, never for a written one
            raise SequenceFormatError(
                f"{source}: Seq_Frame{i:04d}_Timestamp is not a finite number: {value[:40]!r}"
            )
    return out


def _assemble(
    raw: _metaio.RawHeader,
    layout: _Layout,
    sink: FrameSink | None,
    notes: list[str],
    source: str,
    *,
    nrrd: bool,
) -> TrackedSequence:
    """The :class:`TrackedSequence` of a parsed header and its decoded frames (``sink``)."""
    n = layout.n_frames
    per_frame = _per_frame_columns(raw, layout, notes, source)
    header_fields, orientation_raw = _header_fields(raw.fields, nrrd=nrrd)
    timestamps = _timestamps(per_frame, n, notes, source)
    status_key, status_raw, image_ok = _image_status(per_frame, n)
    images, orientation, image_valid = _images(
        sink, layout, status_raw, image_ok, orientation_raw, notes, source
    )
    if status_raw is not None and sink is None:
        # keep the statuses of a tracker-only file verbatim
        per_frame[status_key] = status_raw  # type: ignore[index]
    frame_fields: dict[str, tuple[str, ...]] = {}
    transforms = _transforms(per_frame, frame_fields, notes, source)
    for orphan in [k for k in per_frame if k.endswith("TransformStatus")]:
        notes.append(f"{orphan} without a matching transform kept as a frame field")
    for key, column in per_frame.items():
        frame_fields[key] = tuple("" if v is None else v for v in column)
    for note in notes:
        logger.info("%s: %s", source, note)
    return TrackedSequence(
        timestamps_s=timestamps,
        images=images,
        image_valid=image_valid,
        transforms={name: t.projected for name, t in transforms.items()},
        transform_valid={name: t.valid for name, t in transforms.items()},
        raw_transforms={name: t.raw for name, t in transforms.items() if t.raw is not None},
        rotation_defects={name: t.defect for name, t in transforms.items()},
        orientation=orientation,
        frame_fields=frame_fields,
        header_fields=header_fields,
        notes=tuple(notes),
        source=source,
    )


def _per_frame_columns(
    raw: _metaio.RawHeader, layout: _Layout, notes: list[str], source: str
) -> dict[str, list[str | None]]:
    """Per-frame field name -> its value in each frame (None where a frame has none)."""
    n = layout.n_frames
    per_frame: dict[str, list[str | None]] = {}
    repeated = 0
    for index, name, value in raw.frame_fields:  # indices checked by check_frame_table
        column = per_frame.get(name)
        if column is None:
            column = per_frame[name] = [None] * n
        repeated += column[index] is not None
        column[index] = value
    if repeated:
        notes.append(f"{repeated} per-frame fields given twice; the last value is used")
        # repeated lines must not buy room for empty frames (checked before parsing matrices)
        _metaio.check_frame_table(
            raw.frame_fields,
            n,
            has_pixels=layout.n_bytes > 0,
            source=source,
            given=len(raw.frame_fields) - repeated,
        )
    return per_frame


def _header_fields(fields: dict[str, str], *, nrrd: bool) -> tuple[dict[str, str], str | None]:
    """The header fields kept verbatim (MetaIO spelling) and the raw image orientation."""
    header_fields: dict[str, str] = {}
    structural = _NRRD_STRUCTURAL if nrrd else _METAIO_STRUCTURAL
    orientation_raw: str | None = None
    for key, value in fields.items():
        key = _NRRD_KEY_TO_METAIO.get(key, key) if nrrd else key
        if key == "UltrasoundImageOrientation":
            orientation_raw = value
        elif key not in structural and not (nrrd and _NRRD_DEFAULT_SPACE.get(key) == value):
            header_fields[key] = value
    return header_fields, orientation_raw


def _timestamps(
    per_frame: dict[str, list[str | None]], n: int, notes: list[str], source: str
) -> NDArray[np.float64]:
    stamps = per_frame.pop("Timestamp", None)
    if stamps is None:
        if n:
            notes.append("no Timestamp fields: timestamps are NaN")
        return np.full(n, np.nan)
    timestamps = _parse_timestamps(stamps, source)
    missing = int(np.sum(np.isnan(timestamps)))
    if missing:
        notes.append(f"{missing} frames without a Timestamp (NaN)")
    return timestamps


def _image_status(
    per_frame: dict[str, list[str | None]], n: int
) -> tuple[str | None, list[str | None] | None, NDArray[np.bool_]]:
    """The image status field's name, its values (popped) and which frames are OK."""
    status_key = next((k for k in ("ImageStatus", "Status") if k in per_frame), None)
    status_raw = per_frame.pop(status_key) if status_key else None
    image_ok = (
        np.array([(s or "").strip().upper() == "OK" for s in status_raw], dtype=bool)
        if status_raw is not None
        else np.ones(n, dtype=bool)
    )
    return status_key, status_raw, image_ok


def _images(
    sink: FrameSink | None,
    layout: _Layout,
    status_raw: list[str | None] | None,
    image_ok: NDArray[np.bool_],
    orientation_raw: str | None,
    notes: list[str],
    source: str,
) -> tuple[NDArray[np.uint8] | None, str, NDArray[np.bool_]]:
    """(images or None, orientation as read, per-frame image validity) of the decoded frames."""
    n = layout.n_frames
    images = None if sink is None else sink.images
    if sink is not None and layout.width == 1 and layout.height == 1:
        if status_raw is None or not image_ok.any():
            notes.append("1 x 1 dummy images (no ImageStatus OK): read as a tracker-only sequence")
            sink = images = None
    if sink is None:
        orientation = "MF" if orientation_raw is None else orientation_raw.strip().upper() or "MF"
        return None, orientation, np.zeros(n, dtype=bool)
    if layout.channels > 1:
        message = (
            f"{layout.channels}-channel colour images converted to grey "
            "(ITU-R BT.601 luma); writing them back keeps only the grey values"
        )
        notes.append(message)
        logger.warning("%s: %s", source, message)
    orientation = "MF"
    if orientation_raw is None:
        notes.append("no UltrasoundImageOrientation in the header: MF assumed")
    else:
        orientation = orientation_raw.strip().upper()
        if orientation_flips(orientation) is None:
            raise SequenceFormatError(
                f"{source}: UltrasoundImageOrientation {orientation_raw!r} is not supported "
                "(expected MF, MN, UF, UN, optionally followed by A or D)"
            )
        if any(sink.flips):
            notes.append(f"images converted from {orientation} to MF orientation")
    if images is None:
        notes.append(PIXELS_NOT_KEPT)
    return images, orientation, image_ok


@dataclass(frozen=True, slots=True)
class _Transform:
    """One transform of every frame as read and checked (internal)."""

    projected: NDArray[np.float64]
    valid: NDArray[np.bool_]
    raw: NDArray[np.float64] | None
    defect: NDArray[np.float64]


def _transforms(
    per_frame: dict[str, list[str | None]],
    frame_fields: dict[str, tuple[str, ...]],
    notes: list[str],
    source: str,
) -> dict[str, _Transform]:
    """Every ``<name>Transform`` column (popped with its status), checked to be rigid."""
    names = [k[: -len("Transform")] for k in per_frame if k.endswith("Transform") and len(k) > 9]
    return {name: _transform(name, per_frame, frame_fields, notes, source) for name in names}


def _transform(
    name: str,
    per_frame: dict[str, list[str | None]],
    frame_fields: dict[str, tuple[str, ...]],
    notes: list[str],
    source: str,
) -> _Transform:
    matrices, present = _parse_matrices(name, per_frame.pop(f"{name}Transform"), source)
    status = per_frame.pop(f"{name}TransformStatus", None)
    if status is None:
        status_ok = present.copy()
        notes.append(f"{name}: no TransformStatus fields; validity from the matrix checks only")
    else:
        texts = [(s or "").strip() for s in status]
        status_ok = present & np.array([t.upper() == "OK" for t in texts], dtype=bool)
        if any(t.upper() not in ("OK", "INVALID", "") for t in texts):
            frame_fields[f"{name}TransformStatus"] = tuple(texts)
    missing = int(np.sum(~present))
    if missing:
        notes.append(f"{name}: missing in {missing} frames (marked invalid)")
    projected, defect, rigid_ok, reasons = project_tracked(name, matrices)
    bad = np.flatnonzero(status_ok & ~rigid_ok)
    if len(bad):
        shown = "; ".join(f"frame {i}: {reasons[i]}" for i in bad[:3])
        more = f" (and {len(bad) - 3} more)" if len(bad) > 3 else ""
        notes.append(f"{name}: {len(bad)} frames marked invalid: {shown}{more}")
        logger.warning("%s: %s: %d frames marked invalid: %s", source, name, len(bad), shown)
    rounded = present & rigid_ok & (defect > _TEXT_ROUNDING_DEFECT)
    if rounded.any():
        notes.append(
            f"{name}: rotations of {int(rounded.sum())} frames projected to the nearest "
            f"rotation (largest defect {float(np.max(defect[rounded])):.2g})"
        )
    raw = None if np.array_equal(projected, matrices, equal_nan=True) else matrices
    return _Transform(projected, status_ok & rigid_ok, raw, defect)
