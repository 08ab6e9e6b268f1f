"""What a PLUS sequence header says about its pixel data: sizes, element type, compression."""

from __future__ import annotations

from dataclasses import dataclass, field

from uscal._errors import SequenceFormatError
from uscal.trackers import _metaio
from uscal.trackers._plus_keys import (
    _CHANNELS,
    _MAX_FRAMES,
    _METAIO_ELEMENT_BYTES,
    _NRRD_OTHER,
    _NRRD_UCHAR,
    _NRRD_VECTOR_KINDS,
)


@dataclass(kw_only=True, slots=True)
class _Layout:
    """What the header says about the pixel data (internal)."""

    width: int
    height: int
    n_frames: int
    element: str
    compressed: bool
    compressed_size: int | None
    data_file: str | None
    gzip: bool
    channels: int = 1
    notes: list[str] = field(default_factory=list)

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
