"""Header parsing and pixel decoding shared by the PLUS sequence readers.

Private: :mod:`uscal.trackers.io` is the public entry point. Everything here
raises :class:`uscal._errors.SequenceFormatError` with a message that starts
with the file name; nothing else escapes for bad input.
"""

from __future__ import annotations

import os
import re
import zlib
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from uscal._errors import SequenceFormatError

FRAME_FIELD = re.compile(r"^Seq_Frame(\d+)_(.+)$")
"""``Seq_Frame<number>_<name>``: a per-frame field."""

_CHUNK_BYTES = 1 << 22
"""Decompressed bytes produced per zlib call (bounds the transient buffer)."""

_MAX_HEADER_BYTES = 1 << 28
"""Largest header read (256 MB: some 300 000 frames of PLUS fields)."""

_METAIO_END = re.compile(rb"(?:^|\n)[ \t]*ElementDataFile[ \t]*=[^\n]*(?:\n|$)")
_NRRD_END = re.compile(rb"\r?\n\r?\n")


@dataclass(slots=True)
class RawHeader:
    """Fields of a header in file order, split into global and per-frame ones."""

    fields: dict[str, str] = field(default_factory=dict)
    frame_fields: list[tuple[int, str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _clip(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def read_header_bytes(handle: BinaryIO, source: str, *, nrrd: bool) -> tuple[bytes, int]:
    """Read from ``handle`` until the end of the header; return (header bytes, data offset).

    MetaIO headers end with the ``ElementDataFile`` line, NRRD headers with an
    empty line (or the end of the file for a header without data).
    """
    pattern = _NRRD_END if nrrd else _METAIO_END
    buffer = b""
    size = 1 << 16
    while True:
        chunk = handle.read(size)
        at_eof = len(chunk) < size
        buffer += chunk
        match = pattern.search(buffer)
        if match is not None and (match.group(0).endswith(b"\n") or at_eof):
            return buffer[: match.end()], match.end()
        if at_eof:
            if nrrd:
                return buffer, len(buffer)
            raise SequenceFormatError(
                f"{source}: no ElementDataFile line: not a MetaIO header or the header is truncated"
            )
        if len(buffer) >= _MAX_HEADER_BYTES:
            what = "an empty line" if nrrd else "an ElementDataFile line"
            raise SequenceFormatError(
                f"{source}: no end of the header ({what}) in the first "
                f"{_MAX_HEADER_BYTES >> 20} MB: not a sequence file"
            )
        size *= 2


def _decode(header: bytes, source: str) -> str:
    if b"\x00" in header:
        raise SequenceFormatError(f"{source}: header contains NUL bytes: not a text header")
    return header.decode("latin-1")


def parse_metaio_header(header: bytes, source: str) -> RawHeader:
    """Parse MetaIO ``key = value`` lines (ends at ``ElementDataFile``).

    Parameters
    ----------
    header : bytes
        The header text (up to and including the ``ElementDataFile`` line).
    source : str
        File name for messages.

    Raises
    ------
    SequenceFormatError
        A line that is not ``key = value``, an empty key, NUL bytes, a
        malformed frame field name, or no ``ElementDataFile`` line.
    """
    text = _decode(header, source)
    out = RawHeader()
    for number, line in enumerate(text.split("\n"), start=1):
        line = line.strip()
        if not line:
            continue
        key, sep, value = line.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SequenceFormatError(
                f"{source}: header line {number} is not 'key = value': {_clip(line)!r}"
            )
        _store(out, key, value.strip(), source)
        if key == "ElementDataFile":
            break
    if "ElementDataFile" not in out.fields:
        raise SequenceFormatError(f"{source}: no ElementDataFile line in the header")
    return out


def parse_nrrd_header(header: bytes, source: str) -> RawHeader:
    """Parse a NRRD header: magic line, ``# comments``, ``field: value``, ``key:=value``.

    Field names (``sizes``, ``encoding``, ...) are stored lower-case as NRRD
    defines them; ``key:=value`` pairs keep their key.

    Raises
    ------
    SequenceFormatError
        Missing ``NRRD000x`` magic, a line without ``:``, an empty name.
    """
    text = _decode(header, source)
    lines = text.split("\n")
    if not lines[0].startswith("NRRD"):
        raise SequenceFormatError(f"{source}: not a NRRD file (no NRRD000x magic line)")
    out = RawHeader()
    for number, line in enumerate(lines[1:], start=2):
        line = line.strip()
        if not line:
            break
        if line.startswith("#"):
            continue
        pair = line.find(":=")
        colon = line.find(":")
        if pair >= 0 and pair == colon:
            key, value = line[:pair].strip(), line[pair + 2 :].strip()
        elif colon >= 0:
            key, value = line[:colon].strip().lower(), line[colon + 1 :].strip()
        else:
            raise SequenceFormatError(
                f"{source}: header line {number} is not 'field: value' or 'key:=value': "
                f"{_clip(line)!r}"
            )
        if not key:
            raise SequenceFormatError(f"{source}: header line {number} has an empty name")
        _store(out, key, value, source)
    return out


def _store(out: RawHeader, key: str, value: str, source: str) -> None:
    match = FRAME_FIELD.match(key)
    if match is not None:
        out.frame_fields.append((int(match.group(1)), match.group(2), value))
        return
    if key.startswith("Seq_Frame"):
        raise SequenceFormatError(
            f"{source}: malformed frame field name {_clip(key)!r} (expected Seq_FrameNNNN_<name>)"
        )
    if key in out.fields:
        out.notes.append(f"header field {key} given twice; the last value is used")
    out.fields[key] = value


def parse_ints(value: str, key: str, source: str) -> list[int]:
    """Whitespace-separated non-negative integers of a header field."""
    try:
        numbers = [int(v) for v in value.split()]
    except ValueError:
        raise SequenceFormatError(
            f"{source}: {key} must be whole numbers, got {_clip(value)!r}"
        ) from None
    if any(n < 0 for n in numbers):
        raise SequenceFormatError(f"{source}: {key} must not be negative, got {value!r}")
    return numbers


def parse_bool(value: str, key: str, source: str) -> bool:
    """``True``/``False`` (any case) of a MetaIO header field."""
    lowered = value.strip().lower()
    if lowered in ("true", "1"):
        return True
    if lowered in ("false", "0"):
        return False
    raise SequenceFormatError(f"{source}: {key} must be True or False, got {_clip(value)!r}")


def read_raw_pixels(
    handle: BinaryIO, n_bytes: int, source: str, *, what: str
) -> tuple[NDArray[np.uint8], int]:
    """Read exactly ``n_bytes`` from ``handle`` into a new array; count bytes left over.

    Returns (pixels (n_bytes,) uint8, number of stray bytes after them).

    Raises
    ------
    SequenceFormatError
        Fewer bytes than ``n_bytes`` (truncated data).
    """
    pixels = np.empty(n_bytes, dtype=np.uint8)
    view = memoryview(pixels)
    got = 0
    while got < n_bytes:
        count = handle.readinto(view[got:])
        if not count:
            break
        got += count
    if got < n_bytes:
        hint = ""
        if got >= 2 and _looks_zlib(bytes(view[:2])):
            hint = " (the data look zlib-compressed although the header says they are not)"
        raise SequenceFormatError(
            f"{source}: truncated pixel data: {what} needs {n_bytes} bytes, only {got} follow{hint}"
        )
    stray = _count_rest(handle)
    return pixels, stray


def zlib_hint(handle: BinaryIO) -> str:
    """A hint when the bytes at the handle's position look like a zlib stream (position kept)."""
    try:
        pos = handle.tell()
        first = handle.read(2)
        handle.seek(pos)
    except (OSError, ValueError):
        return ""
    if _looks_zlib(first):
        return " (the data look zlib-compressed although the header says they are not)"
    return ""


def _looks_zlib(first_two: bytes) -> bool:
    return (
        len(first_two) == 2
        and first_two[0] & 0x0F == 8
        and ((first_two[0] << 8) | first_two[1]) % 31 == 0
    )


def _count_rest(handle: BinaryIO) -> int:
    """Bytes from the current position to the end of the file."""
    try:
        return max(os.fstat(handle.fileno()).st_size - handle.tell(), 0)
    except (OSError, AttributeError, ValueError):
        pass
    rest = 0
    while True:
        chunk = handle.read(1 << 20)
        if not chunk:
            return rest
        rest += len(chunk)


def inflate_pixels(
    compressed: bytes | memoryview,
    n_bytes: int,
    source: str,
    *,
    what: str,
    gzip: bool = False,
) -> tuple[NDArray[np.uint8], int]:
    """Decompress a zlib (or gzip) stream straight into a new (n_bytes,) uint8 array.

    The output is produced in bounded chunks copied into the preallocated
    array, so the pixels exist once in memory (plus one chunk).

    Returns (pixels, number of compressed bytes after the end of the stream).

    Raises
    ------
    SequenceFormatError
        Not a zlib/gzip stream, a corrupt stream, a stream that ends before
        ``n_bytes`` (truncated) or holds more than ``n_bytes``.
    """
    pixels = np.empty(n_bytes, dtype=np.uint8)
    view = memoryview(pixels)
    kind = "gzip" if gzip else "zlib"
    inflater = zlib.decompressobj(wbits=31 if gzip else 15)
    pos = 0
    pending: bytes | memoryview = compressed
    try:
        while pos < n_bytes:
            chunk = inflater.decompress(pending, min(_CHUNK_BYTES, n_bytes - pos))
            view[pos : pos + len(chunk)] = chunk
            pos += len(chunk)
            pending = inflater.unconsumed_tail
            if not chunk and not pending:
                break
        if pos == n_bytes and not inflater.eof:
            extra = inflater.decompress(pending, 1)
            if extra:
                raise SequenceFormatError(
                    f"{source}: compressed data hold more than the {n_bytes} bytes of {what}"
                )
    except zlib.error as exc:
        if pos == 0:
            raise SequenceFormatError(
                f"{source}: pixel data are not a valid {kind} stream ({exc}); "
                "the header's compression does not match the data"
            ) from None
        raise SequenceFormatError(
            f"{source}: corrupt compressed pixel data after {pos} of {n_bytes} bytes ({exc})"
        ) from None
    if pos < n_bytes:
        raise SequenceFormatError(
            f"{source}: truncated compressed data: they decompress to {pos} bytes, "
            f"{what} needs {n_bytes}"
        )
    if not inflater.eof:
        raise SequenceFormatError(
            f"{source}: truncated compressed data: the {kind} stream does not end "
            f"after the {n_bytes} bytes of {what}"
        )
    return pixels, len(inflater.unused_data)
