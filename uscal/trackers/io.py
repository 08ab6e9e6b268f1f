"""Read and write PLUS sequence files: ``.igs.mha``, ``.mhd`` + ``.raw``/``.zraw``, ``.igs.nrrd``.

PLUS stores a tracked recording as a MetaIO or NRRD image (``DimSize = W H N``
/ ``sizes: W H N``) whose header carries per-frame fields
``Seq_Frame<NNNN>_<name>``: ``<A>To<B>Transform`` (16 numbers, row major),
``<A>To<B>TransformStatus`` (``OK``/``INVALID``), ``Timestamp``,
``ImageStatus`` (NRRD: ``Status``) and any others, which are kept verbatim.

Reading
    * pixels are decoded once, straight into the final ``(N, H, W)`` uint8 array
      (zlib/gzip streams are inflated chunk by chunk into it);
    * an ``UltrasoundImageOrientation`` other than MF/MFA (MFA is the same 2D
      layout) is flipped to MF in place and recorded in ``notes``;
    * tracker-only files in the three forms PLUS writes are recognised:
      ``DimSize = 0 0 N`` with ``MET_OTHER`` and no pixel bytes, ``0 0 N`` with
      ``MET_UCHAR`` followed by stray bytes, and ``1 1 N`` (or ``1 1 1 N``)
      dummy images whose ``ImageStatus`` is never OK; a void element type
      (``MET_OTHER``) has no pixel bytes whatever the sizes; ``images`` is then
      None. Bytes after the pixel data are ignored and recorded; missing bytes
      are an error (checked before the pixel array is allocated);
    * 2D frames written with a z size of 1 (``NDims = 4``, ``DimSize = W H 1 N``)
      are read as 2D; RGB(A) frames are converted to grey (BT.601 luma) with a
      warning;
    * every transform's rotation is checked (finite, last row ``0 0 0 1``,
      orthonormal and det +1): real trackers write rotations orthonormal only
      to about 5e-4, so a rounding defect (up to 1e-2) is projected to the
      nearest rotation, which every computation uses, and the largest defect
      per tool is recorded; a gross defect (a scale, shear or reflection) or a
      non-finite value marks the frame invalid with its reason. The matrices
      as read are kept (``TrackedSequence.raw_transforms``) and written back
      unchanged, so a round trip stays lossless.

Writing
    Transforms and timestamps are written with the shortest decimal text that
    reads back to the same double (at most 17 significant digits), so a
    round trip is lossless; pixels are written bit-exact, compressed
    (zlib / gzip) unless ``compress=False``; images are written as MF.

All errors are :class:`uscal._errors.SequenceFormatError` with a message that
starts with the file name.
"""

from __future__ import annotations

import logging
import os
import re
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from uscal._errors import SequenceFormatError
from uscal._files import all_or_nothing, atomic_output, declare_input
from uscal.trackers import _metaio
from uscal.trackers._rigid import project_tracked
from uscal.trackers.formats import sequence_format, sequence_suffixes
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "SEQUENCE_SUFFIXES",
    "read_sequence",
    "sequence_kind",
    "write_sequence",
]

logger = logging.getLogger(__name__)

_TEXT_ROUNDING_DEFECT = 1e-5
"""A rotation defect below this is the file's text rounding (PLUS writes 6 digits): no note."""

SEQUENCE_SUFFIXES = sequence_suffixes()
"""File name endings :func:`read_sequence` and :func:`write_sequence` understand."""

_METAIO_ELEMENT_BYTES = {
    "MET_CHAR": 1, "MET_UCHAR": 1, "MET_SHORT": 2, "MET_USHORT": 2, "MET_INT": 4,
    "MET_UINT": 4, "MET_LONG": 4, "MET_ULONG": 4, "MET_LONG_LONG": 8, "MET_ULONG_LONG": 8,
    "MET_FLOAT": 4, "MET_DOUBLE": 8, "MET_OTHER": 0, "MET_NONE": 0, "": 0,
}  # fmt: skip
_NRRD_UCHAR = ("uchar", "unsigned char", "uint8", "uint8_t")
_NRRD_OTHER = (
    "signed char", "int8", "int8_t", "short", "short int", "signed short", "signed short int",
    "int16", "int16_t", "ushort", "unsigned short", "unsigned short int", "uint16", "uint16_t",
    "int", "signed int", "int32", "int32_t", "uint", "unsigned int", "uint32", "uint32_t",
    "longlong", "long long", "long long int", "signed long long", "signed long long int",
    "int64", "int64_t", "ulonglong", "unsigned long long", "unsigned long long int",
    "uint64", "uint64_t", "float", "double", "block",
)  # fmt: skip

# Header keys the writers regenerate from the data (not kept in header_fields).
_METAIO_STRUCTURAL = frozenset(
    {
        "ObjectType", "NDims", "BinaryData", "BinaryDataByteOrderMSB", "ElementByteOrderMSB",
        "CompressedData", "CompressedDataSize", "DimSize", "ElementType",
        "ElementNumberOfChannels", "UltrasoundImageOrientation", "ElementDataFile",
    }
)  # fmt: skip
_NRRD_STRUCTURAL = frozenset(
    {"type", "dimension", "sizes", "encoding", "endian", "data file", "datafile", "kinds",
     "line skip", "lineskip", "byte skip", "byteskip"}
)  # fmt: skip
_NRRD_FIELDS = frozenset(
    {
        "type", "dimension", "sizes", "encoding", "endian", "data file", "datafile", "kinds",
        "line skip", "lineskip", "byte skip", "byteskip", "content", "space", "space dimension",
        "space directions", "space origin", "space units", "measurement frame", "spacings",
        "thicknesses", "axis mins", "axismins", "axis maxs", "axismaxs", "centers",
        "centerings", "labels", "units", "min", "max", "old min", "oldmin", "old max",
        "oldmax", "sample units", "number", "block size", "blocksize",
    }
)  # fmt: skip
# MetaIO geometry keys that have no meaning in a NRRD header.
_METAIO_ONLY = frozenset(
    {"AnatomicalOrientation", "CenterOfRotation", "ElementSpacing", "Offset", "TransformMatrix",
     "Kinds", "Position", "Orientation", "Rotation", "HeaderSize", "ElementSize"}
)  # fmt: skip
# NRRD custom keys (key:=value) that PLUS spells differently in MetaIO.
_NRRD_KEY_TO_METAIO = {
    "ultrasound image orientation": "UltrasoundImageOrientation",
    "ultrasound image type": "UltrasoundImageType",
}
_METAIO_KEY_TO_NRRD = {v: k for k, v in _NRRD_KEY_TO_METAIO.items()}

# The space fields PLUS writes for 2D frames; not kept as header fields when they have these values.
_NRRD_DEFAULT_SPACE = {
    "space dimension": "2",
    "space directions": "(1,0) (0,1) none",
    "space origin": "(0,0)",
}

_MAX_FRAMES = 10_000_000
"""Most frames in one file (a day of tracking at 100 Hz); more is a corrupt header."""

_MAX_DEFLATE_RATIO = 1032
"""Largest expansion of a deflate stream (zlib technical details)."""

_CHANNELS = (1, 3, 4)
_NRRD_VECTOR_KINDS = frozenset(
    {"vector", "covariant-vector", "normal", "rgb-color", "rgba-color", "3-color", "4-color"}
)
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # ITU-R BT.601

_ORIENTATION = re.compile(r"^([MU])([FN])([AD]?)$")


# --------------------------------------------------------------------------- kinds


def sequence_kind(path: str | os.PathLike[str]) -> str:
    """The format of a sequence file from its name: ``"mha"``, ``"mhd"`` or ``"nrrd"``
    (the ``kind`` of its :data:`uscal.trackers.formats.SEQUENCE_FORMATS` entry).

    Raises
    ------
    SequenceFormatError
        The name does not end with one of :data:`SEQUENCE_SUFFIXES`.
    """
    return sequence_format(path).kind


# --------------------------------------------------------------------------- reading


def read_sequence(
    path: str | os.PathLike[str], *, allow_external_data: bool = False
) -> TrackedSequence:
    """Read a PLUS sequence file into a :class:`TrackedSequence`.

    Parameters
    ----------
    path : str or path-like
        ``.igs.mha``/``.mha`` (header and data in one file), ``.mhd`` (data in
        the ``ElementDataFile`` next to it, ``.raw`` or ``.zraw``) or
        ``.igs.nrrd``/``.nrrd`` (``encoding: gz`` or ``raw``; ``data file:``
        for detached data).
    allow_external_data : bool
        Read a detached data file (``ElementDataFile``, NRRD ``data file:``)
        outside the header's folder. By default such a header is refused:
        captures are shared between sites, and a header naming ``/etc/passwd``
        must not make uscal read it.

    Returns
    -------
    TrackedSequence
        Images ``(N, H, W)`` uint8 in MF orientation (None for a tracker-only
        file), timestamps (s), every ``<A>To<B>Transform`` as ``(N, 4, 4)`` mm
        with per-frame validity (status OK and the rotation checks passed),
        the other per-frame and global fields verbatim, and ``notes`` saying
        what was converted, ignored or marked invalid.

    Raises
    ------
    SequenceFormatError
        Missing or unreadable file, malformed header, missing
        ``ElementDataFile``, unknown or unsupported element type, header sizes
        or compression that do not match the bytes that follow, truncated
        data, malformed transform matrices or timestamps. The message starts
        with the file name.

    Examples
    --------
    The real PLUS capture shared beside the repository (``$USCAL_SHARED``):

    >>> import os
    >>> plus = Path(os.environ.get("USCAL_SHARED", "../shared")) / "data" / "plus"
    >>> seq = read_sequence(plus / "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha")
    >>> seq.images.shape, seq.transform_names
    ((190, 616, 820), ('ProbeToTracker', 'ReferenceToTracker', 'StylusToTracker'))
    """
    return sequence_format(path).load_reader()(Path(path), allow_external_data=allow_external_data)


def read_metaio_sequence(path: Path, *, allow_external_data: bool = False) -> TrackedSequence:
    """:func:`read_sequence` of a MetaIO file (``.mha``, or ``.mhd`` + its data file)."""
    return _read_plus(path, allow_external_data=allow_external_data, nrrd=False)


def read_nrrd_sequence(path: Path, *, allow_external_data: bool = False) -> TrackedSequence:
    """:func:`read_sequence` of an NRRD file (``.nrrd``, or ``.nhdr`` + its data file)."""
    return _read_plus(path, allow_external_data=allow_external_data, nrrd=True)


def _read_plus(path: Path, *, allow_external_data: bool, nrrd: bool) -> TrackedSequence:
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
        if layout.data_file is None:
            handle.seek(offset)
            pixels = _read_pixels(handle, layout, source, notes)
        else:
            pixels = _read_data_file(path, layout, source, notes, allow_external_data)
    # after the pixel sizes were checked against the file (their messages say more)
    _metaio.check_frame_table(
        raw.frame_fields, layout.n_frames, has_pixels=layout.n_bytes > 0, source=source
    )
    return _assemble(raw, layout, pixels, notes, source, nrrd=nrrd)


def _read_data_file(
    path: Path, layout: _Layout, source: str, notes: list[str], allow_external: bool
) -> NDArray[np.uint8] | None:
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
        return _read_pixels(data_handle, layout, f"{source}: data file {layout.data_file}", notes)


class _Layout:
    """What the header says about the pixel data (internal)."""

    __slots__ = (
        "channels",
        "compressed",
        "compressed_size",
        "data_file",
        "element",
        "gzip",
        "height",
        "n_frames",
        "notes",
        "width",
    )

    def __init__(
        self,
        *,
        width: int,
        height: int,
        n_frames: int,
        element: str,
        compressed: bool,
        compressed_size: int | None,
        data_file: str | None,
        gzip: bool,
        channels: int = 1,
        notes: list[str] | None = None,
    ) -> None:
        self.channels = channels
        self.notes = notes if notes is not None else []
        self.width = width
        self.height = height
        self.n_frames = n_frames
        self.element = element
        self.compressed = compressed
        self.compressed_size = compressed_size
        self.data_file = data_file
        self.gzip = gzip

    @property
    def n_bytes(self) -> int:
        return self.width * self.height * self.n_frames * self.channels

    @property
    def what(self) -> str:
        channels = f" x {self.channels} channels" if self.channels > 1 else ""
        return f"{self.width} x {self.height} x {self.n_frames}{channels} (width x height x frames)"


def _frame_dims(sizes: list[int], key: str, source: str) -> tuple[int, int, int]:
    """(width, height, frames) from 2, 3 or 4 sizes (a 3D size must be one slice)."""
    width, height, frames = _frame_dims_unchecked(sizes, key, source)
    if frames > _MAX_FRAMES:
        raise SequenceFormatError(
            f"{source}: {key} gives {frames} frames, more than the {_MAX_FRAMES} uscal reads"
        )
    return width, height, frames


def _frame_dims_unchecked(sizes: list[int], key: str, source: str) -> tuple[int, int, int]:
    if len(sizes) == 2:
        return sizes[0], sizes[1], 1
    if len(sizes) == 3:
        return sizes[0], sizes[1], sizes[2]
    if len(sizes) == 4:
        if sizes[2] > 1:
            raise SequenceFormatError(
                f"{source}: {key} = {' '.join(map(str, sizes))} is a sequence of volumes; "
                "uscal reads sequences of 2D frames"
            )
        if sizes[2] == 0:
            return 0, 0, sizes[3]
        return sizes[0], sizes[1], sizes[3]
    raise SequenceFormatError(f"{source}: {key} must have 2 to 4 sizes, got {len(sizes)}")


def _metaio_layout(fields: dict[str, str], source: str) -> _Layout:
    if "DimSize" not in fields:
        raise SequenceFormatError(f"{source}: no DimSize in the header")
    sizes = _metaio.parse_ints(fields["DimSize"], "DimSize", source)
    if "NDims" in fields:
        ndims = _metaio.parse_ints(fields["NDims"], "NDims", source)
        if len(ndims) != 1 or ndims[0] != len(sizes):
            raise SequenceFormatError(
                f"{source}: NDims = {fields['NDims']} does not match DimSize = {fields['DimSize']}"
            )
    width, height, n_frames = _frame_dims(sizes, "DimSize", source)
    element = fields.get("ElementType", "").strip()
    layout_notes: list[str] = []
    if element not in _METAIO_ELEMENT_BYTES:
        raise SequenceFormatError(f"{source}: unknown ElementType {element!r}")
    if _METAIO_ELEMENT_BYTES[element] == 0 and width * height > 0:
        # PLUS writes tracker-only files with a void pixel type: no pixel bytes at all
        layout_notes.append(
            f"ElementType {element or '(none)'} with DimSize {fields['DimSize'].strip()}: "
            "no pixel data, read as a tracker-only sequence"
        )
        width = height = 0
    if width * height > 0:
        if element != "MET_UCHAR":
            raise SequenceFormatError(
                f"{source}: ElementType {element} is not supported: uscal reads 8-bit "
                "B-mode images (MET_UCHAR)"
            )
        channel_list = _metaio.parse_ints(
            fields.get("ElementNumberOfChannels", "1"), "ElementNumberOfChannels", source
        )
        if len(channel_list) != 1 or channel_list[0] not in _CHANNELS:
            raise SequenceFormatError(
                f"{source}: ElementNumberOfChannels = {fields['ElementNumberOfChannels']} is not "
                "supported: uscal reads 1 (grey), 3 (RGB) or 4 (RGBA) channels"
            )
        channels = channel_list[0]
        if "BinaryData" in fields and not _metaio.parse_bool(
            fields["BinaryData"], "BinaryData", source
        ):
            raise SequenceFormatError(
                f"{source}: BinaryData = False (text pixels) is not supported"
            )
    else:
        channels = 1
    compressed = _metaio.parse_bool(fields.get("CompressedData", "False"), "CompressedData", source)
    compressed_size = None
    if compressed and "CompressedDataSize" in fields:
        values = _metaio.parse_ints(fields["CompressedDataSize"], "CompressedDataSize", source)
        if len(values) != 1:
            raise SequenceFormatError(f"{source}: CompressedDataSize must be one number")
        compressed_size = values[0]
    data_file = fields["ElementDataFile"]
    if not data_file:
        raise SequenceFormatError(f"{source}: ElementDataFile is empty (expected LOCAL or a file)")
    if data_file.upper() == "LOCAL":
        data_file_name = None
    elif data_file.upper() == "LIST" or data_file.split()[0].lower() == "list":
        raise SequenceFormatError(
            f"{source}: ElementDataFile = {data_file} (one file per slice) is not supported"
        )
    elif "%" in data_file:
        raise SequenceFormatError(
            f"{source}: ElementDataFile = {data_file} (numbered file pattern) is not supported"
        )
    else:
        data_file_name = data_file
    return _Layout(
        width=width,
        height=height,
        n_frames=n_frames,
        element="uchar" if element == "MET_UCHAR" else "none",
        compressed=compressed,
        compressed_size=compressed_size,
        data_file=data_file_name,
        gzip=False,
        channels=channels,
        notes=layout_notes,
    )


def _nrrd_layout(fields: dict[str, str], source: str) -> _Layout:
    if "sizes" not in fields:
        raise SequenceFormatError(f"{source}: no 'sizes' field in the NRRD header")
    sizes = _metaio.parse_ints(fields["sizes"], "sizes", source)
    if "dimension" in fields:
        dims = _metaio.parse_ints(fields["dimension"], "dimension", source)
        if len(dims) != 1 or dims[0] != len(sizes):
            raise SequenceFormatError(
                f"{source}: dimension: {fields['dimension']} does not match "
                f"sizes: {fields['sizes']}"
            )
    kinds = fields.get("kinds", "").split()
    if kinds and len(kinds) != len(sizes):
        raise SequenceFormatError(f"{source}: kinds: {fields['kinds']} does not match sizes")
    channels = 1
    if kinds and kinds[0].lower() in _NRRD_VECTOR_KINDS:
        channels = sizes[0]
        sizes, kinds = sizes[1:], kinds[1:]
        if channels not in _CHANNELS:
            raise SequenceFormatError(
                f"{source}: {channels} components per pixel are not supported: uscal reads "
                "1 (grey), 3 (RGB) or 4 (RGBA)"
            )
    if any(k.lower() in _NRRD_VECTOR_KINDS for k in kinds):
        raise SequenceFormatError(
            f"{source}: kinds: {fields['kinds']}: only the first axis may hold pixel components"
        )
    width, height, n_frames = _frame_dims(sizes, "sizes", source)
    element = fields.get("type", "").strip().lower()
    layout_notes: list[str] = []
    if element in ("", "void", "none") and width * height > 0:
        layout_notes.append(
            f"NRRD type {element or '(none)'} with sizes {fields['sizes'].strip()}: "
            "no pixel data, read as a tracker-only sequence"
        )
        width = height = 0
    if width * height > 0:
        if not element:
            raise SequenceFormatError(f"{source}: no 'type' field in the NRRD header")
        if element in _NRRD_OTHER:
            raise SequenceFormatError(
                f"{source}: type: {element} is not supported: uscal reads 8-bit B-mode images "
                "(unsigned char)"
            )
        if element not in _NRRD_UCHAR:
            raise SequenceFormatError(f"{source}: unknown NRRD type {element!r}")
    encoding = fields.get("encoding", "raw").strip().lower()
    if encoding in ("gz", "gzip"):
        compressed = True
    elif encoding == "raw":
        compressed = False
    elif width * height * n_frames == 0:
        compressed = False
    else:
        raise SequenceFormatError(
            f"{source}: NRRD encoding {encoding!r} is not supported (use raw or gz)"
        )
    for skip in ("line skip", "lineskip", "byte skip", "byteskip"):
        if skip in fields and fields[skip].strip() != "0":
            raise SequenceFormatError(f"{source}: NRRD '{skip}' is not supported")
    data_file = fields.get("data file", fields.get("datafile"))
    if data_file is not None and (data_file.upper().startswith("LIST") or "%" in data_file):
        raise SequenceFormatError(
            f"{source}: NRRD data file: {data_file} (several files) is not supported"
        )
    return _Layout(
        width=width,
        height=height,
        n_frames=n_frames,
        element="uchar" if element in _NRRD_UCHAR else "none",
        compressed=compressed,
        compressed_size=None,
        data_file=data_file,
        gzip=True,
        channels=channels,
        notes=layout_notes,
    )


def _read_pixels(
    handle: BinaryIO, layout: _Layout, source: str, notes: list[str]
) -> NDArray[np.uint8] | None:
    """The (n_bytes,) pixel array from ``handle`` (positioned at the data), or None.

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
        pixels, stray = _metaio.read_raw_pixels(handle, n_bytes, source, what=layout.what)
        if stray:
            notes.append(f"{stray} bytes after the pixel data ignored")
        return pixels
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
    pixels, after = _metaio.inflate_pixels(
        handle, stream_bytes, n_bytes, source, what=layout.what, gzip=layout.gzip
    )
    stray = after + available - stream_bytes
    if stray:
        notes.append(f"{stray} bytes after the compressed pixel data ignored")
    return pixels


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


def _to_grey(colour: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(N, H, W, C) RGB(A) -> (N, H, W) grey, frame by frame (bounded temporary memory)."""
    out = np.empty(colour.shape[:3], dtype=np.uint8)
    for i, frame in enumerate(colour):
        grey = frame[..., :3].astype(np.float32) @ _LUMA
        np.clip(np.rint(grey), 0, 255, out=grey)
        out[i] = grey
    return out


def _flip_to_mf(images: NDArray[np.uint8], orientation: str) -> bool:
    """Flip ``images`` (N, H, W) in place from ``orientation`` to MF; True if flipped."""
    match = _ORIENTATION.match(orientation)
    assert match is not None  # checked by the caller
    flip_cols = match.group(1) == "U"
    flip_rows = match.group(2) == "N"
    if not (flip_cols or flip_rows):
        return False
    for frame in images:  # one frame of temporary memory at a time
        if flip_rows:
            frame[:] = frame[::-1].copy()
        if flip_cols:
            frame[:] = frame[:, ::-1].copy()
    return True


def _assemble(
    raw: _metaio.RawHeader,
    layout: _Layout,
    pixels: NDArray[np.uint8] | None,
    notes: list[str],
    source: str,
    *,
    nrrd: bool,
) -> TrackedSequence:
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

    fields = raw.fields
    header_fields: dict[str, str] = {}
    structural = _NRRD_STRUCTURAL if nrrd else _METAIO_STRUCTURAL
    orientation_raw: str | None = None
    for key, value in fields.items():
        key = _NRRD_KEY_TO_METAIO.get(key, key) if nrrd else key
        if key == "UltrasoundImageOrientation":
            orientation_raw = value
        elif key not in structural and not (nrrd and _NRRD_DEFAULT_SPACE.get(key) == value):
            header_fields[key] = value

    # Timestamps
    stamps = per_frame.pop("Timestamp", None)
    if stamps is None:
        timestamps = np.full(n, np.nan)
        if n:
            notes.append("no Timestamp fields: timestamps are NaN")
    else:
        timestamps = _parse_timestamps(stamps, source)
        missing = int(np.sum(np.isnan(timestamps)))
        if missing:
            notes.append(f"{missing} frames without a Timestamp (NaN)")

    # Image status
    status_key = None
    for candidate in ("ImageStatus", "Status"):
        if candidate in per_frame:
            status_key = candidate
            break
    status_raw = per_frame.pop(status_key) if status_key else None
    image_ok = (
        np.array([(s or "").strip().upper() == "OK" for s in status_raw], dtype=bool)
        if status_raw is not None
        else np.ones(n, dtype=bool)
    )

    # Images
    images: NDArray[np.uint8] | None = None
    orientation = "MF"
    if pixels is not None:
        if layout.width == 1 and layout.height == 1 and (status_raw is None or not image_ok.any()):
            notes.append("1 x 1 dummy images (no ImageStatus OK): read as a tracker-only sequence")
        elif layout.channels > 1:
            images = _to_grey(pixels.reshape(n, layout.height, layout.width, layout.channels))
            message = (
                f"{layout.channels}-channel colour images converted to grey "
                "(ITU-R BT.601 luma); writing them back keeps only the grey values"
            )
            notes.append(message)
            logger.warning("%s: %s", source, message)
        else:
            images = pixels.reshape(n, layout.height, layout.width)
    if images is not None:
        if orientation_raw is None:
            notes.append("no UltrasoundImageOrientation in the header: MF assumed")
        else:
            orientation = orientation_raw.strip().upper()
            if _ORIENTATION.match(orientation) is None:
                raise SequenceFormatError(
                    f"{source}: UltrasoundImageOrientation {orientation_raw!r} is not supported "
                    "(expected MF, MN, UF, UN, optionally followed by A or D)"
                )
            if _flip_to_mf(images, orientation):
                notes.append(f"images converted from {orientation} to MF orientation")
        image_valid = image_ok
    else:
        if orientation_raw is not None:
            orientation = orientation_raw.strip().upper() or "MF"
        image_valid = np.zeros(n, dtype=bool)
        if status_raw is not None and pixels is None:
            # keep the statuses of a tracker-only file verbatim
            per_frame[status_key] = status_raw  # type: ignore[index]

    # Transforms
    transforms: dict[str, NDArray[np.float64]] = {}
    transform_valid: dict[str, NDArray[np.bool_]] = {}
    raw_transforms: dict[str, NDArray[np.float64]] = {}
    rotation_defects: dict[str, NDArray[np.float64]] = {}
    frame_fields: dict[str, tuple[str, ...]] = {}
    names = [k[: -len("Transform")] for k in per_frame if k.endswith("Transform") and len(k) > 9]
    for name in names:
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
        if not np.array_equal(projected, matrices, equal_nan=True):
            raw_transforms[name] = matrices
        transforms[name] = projected
        rotation_defects[name] = defect
        transform_valid[name] = status_ok & rigid_ok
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
        transforms=transforms,
        transform_valid=transform_valid,
        raw_transforms=raw_transforms,
        rotation_defects=rotation_defects,
        orientation=orientation,
        frame_fields=frame_fields,
        header_fields=header_fields,
        notes=tuple(notes),
        source=source,
    )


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
