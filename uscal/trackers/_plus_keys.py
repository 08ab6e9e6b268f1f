"""Header keys and limits shared by the PLUS sequence reader and writer (internal)."""

from __future__ import annotations

import re

import numpy as np

_TEXT_ROUNDING_DEFECT = 1e-5
"""A rotation defect below this is the file's text rounding (PLUS writes 6 digits): no note."""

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
