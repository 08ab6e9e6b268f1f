"""Header parsing and pixel decoding shared by the PLUS sequence readers.

Private: :mod:`uscal.trackers.io` is the public entry point. Everything here
raises :class:`uscal._errors.SequenceFormatError` with a message that starts
with the file name; nothing else escapes for bad input.
"""

from __future__ import annotations

import os
import re
import stat
import zlib
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import BinaryIO, Protocol

from uscal._errors import SequenceFormatError

FRAME_FIELD = re.compile(r"^Seq_Frame(\d+)_(.+)$")
"""``Seq_Frame<number>_<name>``: a per-frame field."""

_CHUNK_BYTES = 1 << 20
"""Decompressed bytes produced per zlib call (bounds the transient buffer)."""

MAX_HEADER_BYTES = 1 << 28
"""Largest header read (256 MB: some 300 000 frames of PLUS fields)."""

MAX_LINE_BYTES = 1 << 20
"""Longest header line (1 MB; PLUS writes lines of a few hundred bytes)."""

_READ_BYTES = 1 << 16
"""Compressed bytes read per step while inflating."""

_TABLE_SLACK = 1 << 16
"""Empty cells every frame table may have (:func:`check_frame_table`)."""

_SCAN_BYTES = 1 << 20
"""Bytes read per step while looking for the end of the header."""

_KEEP_BYTES = 1 << 24
"""Header bytes kept while scanning; a longer header is read again once its end is known."""

_MAX_NUMBER_DIGITS = 18
"""Most digits of a size or frame number in a header (beyond any file that exists)."""

_METAIO_END = re.compile(rb"^[ \t]*ElementDataFile[ \t]*=[^\n]*\n", re.MULTILINE)
_METAIO_LAST_LINE = re.compile(rb"[ \t]*ElementDataFile[ \t]*=[^\n]*")
_WHOLE_NUMBER = re.compile(r"-?[0-9]+")


@dataclass(slots=True)
class RawHeader:
    """Fields of a header in file order, split into global and per-frame ones."""

    fields: dict[str, str] = field(default_factory=dict)
    frame_fields: list[tuple[int, str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _clip(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def read_header_bytes(handle: BinaryIO, source: str, *, nrrd: bool) -> tuple[bytes, int]:
    """Read the header at the start of ``handle``; return (header bytes, data offset).

    MetaIO headers end with the ``ElementDataFile`` line, NRRD headers with an
    empty line (or the end of the file for a header without data). The file is
    scanned in 1 MB steps, and refused as soon as it cannot be a header: a NUL
    byte before the end, a first line that is neither ``key = value`` nor the
    NRRD magic, a line longer than :data:`MAX_LINE_BYTES`, or no end within
    :data:`MAX_HEADER_BYTES`. At most 16 MB are kept while scanning (a longer
    header is read again once its end is known), so a file that is not a
    header costs neither memory nor more than one pass over it.

    Raises
    ------
    SequenceFormatError
        Any of the above; the message starts with ``source``.
    """
    kept: list[bytes] = []
    kept_bytes = 0
    carry = b""  # the unfinished last line of what was scanned
    start = 0  # file offset of the first byte of ``carry``
    while True:
        chunk = handle.read(_SCAN_BYTES)
        at_eof = not chunk
        data = carry + chunk if carry else chunk
        cut = len(data) if at_eof else data.rfind(b"\n") + 1
        region, carry = data[:cut], data[cut:]
        end = _header_end(region, nrrd=nrrd, at_eof=at_eof)
        nul = region.find(b"\x00", 0, len(region) if end < 0 else end)
        if nul >= 0:
            _refuse_binary(source, start + nul, nrrd=nrrd)
        if start == 0 and region:
            _check_first_line(region, source, nrrd=nrrd)
        if end >= 0 or at_eof:
            if end < 0 and not nrrd:
                raise SequenceFormatError(
                    f"{source}: no ElementDataFile line: not a MetaIO header or the header "
                    "is truncated"
                )
            size = start + (end if end >= 0 else len(region))
            if kept_bytes == start:
                return b"".join([*kept, region[: size - start]]), size
            handle.seek(0)
            return handle.read(size), size
        if len(carry) > MAX_LINE_BYTES:
            raise SequenceFormatError(
                f"{source}: a header line is longer than {MAX_LINE_BYTES >> 20} MB: "
                "not a sequence file"
            )
        start += len(region)
        if start >= MAX_HEADER_BYTES:
            what = "an empty line" if nrrd else "an ElementDataFile line"
            raise SequenceFormatError(
                f"{source}: no end of the header ({what}) in the first "
                f"{MAX_HEADER_BYTES >> 20} MB: not a sequence file"
            )
        if kept_bytes + len(region) <= _KEEP_BYTES and kept_bytes == start - len(region):
            kept.append(region)
            kept_bytes += len(region)


def _refuse_binary(source: str, offset: int, *, nrrd: bool) -> None:
    """A NUL byte before the end of the header: binary data where header text was expected."""
    if nrrd:
        raise SequenceFormatError(
            f"{source}: binary data (a NUL byte at offset {offset}) before the empty line "
            "that ends a NRRD header: not a NRRD header or the header is truncated"
        )
    raise SequenceFormatError(
        f"{source}: no ElementDataFile line before binary data (a NUL byte at offset "
        f"{offset}): not a MetaIO header or the header is truncated"
    )


def _header_end(region: bytes, *, nrrd: bool, at_eof: bool) -> int:
    """Offset just after the header's end in ``region`` (whole lines from a line start), or -1.

    ``bytes.find`` locates candidates (a regular expression tried at every
    line start is four times slower on a long file that is not a header); a
    line is looked at once, so the scan stays linear whatever the file holds.
    """
    if nrrd:
        if region.startswith((b"\n", b"\r\n")):
            return region.index(b"\n") + 1
        ends = [at + 2 for at in (region.find(b"\n\n"),) if at >= 0]
        ends += [at + 3 for at in (region.find(b"\n\r\n"),) if at >= 0]
        return min(ends, default=-1)
    pos = region.find(b"ElementDataFile")
    while pos >= 0:
        line_start = region.rfind(b"\n", 0, pos) + 1
        match = _METAIO_END.match(region, line_start)
        if match is not None:
            return match.end()
        if at_eof and _METAIO_LAST_LINE.fullmatch(region, line_start) is not None:
            return len(region)  # the last line may lack its line break
        next_line = region.find(b"\n", pos) + 1
        if next_line == 0:
            return -1
        pos = region.find(b"ElementDataFile", next_line)
    return -1


def _check_first_line(region: bytes, source: str, *, nrrd: bool) -> None:
    """Refuse at once a file whose first line cannot start a header of its kind."""
    first = region.split(b"\n", 1)[0].strip()
    if nrrd:
        if not first.startswith(b"NRRD"):
            raise SequenceFormatError(f"{source}: not a NRRD file (no NRRD000x magic line)")
    elif first and b"=" not in first:
        text = first[:60].decode("latin-1")
        raise SequenceFormatError(f"{source}: header line 1 is not 'key = value': {_clip(text)!r}")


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
        digits = match.group(1)
        if len(digits) > _MAX_NUMBER_DIGITS:
            raise SequenceFormatError(
                f"{source}: frame field {_clip(key)!r} has a frame number of {len(digits)} digits"
            )
        out.frame_fields.append((int(digits), match.group(2), value))
        return
    if key.startswith("Seq_Frame"):
        raise SequenceFormatError(
            f"{source}: malformed frame field name {_clip(key)!r} (expected Seq_FrameNNNN_<name>)"
        )
    if key in out.fields:
        out.notes.append(f"header field {key} given twice; the last value is used")
    out.fields[key] = value


def parse_ints(value: str, key: str, source: str) -> list[int]:
    """Whitespace-separated non-negative integers of a header field (at most 18 digits each)."""
    parts = value.split()
    if not all(_WHOLE_NUMBER.fullmatch(v) for v in parts):
        raise SequenceFormatError(f"{source}: {key} must be whole numbers, got {_clip(value)!r}")
    if any(len(v.lstrip("-")) > _MAX_NUMBER_DIGITS for v in parts):
        raise SequenceFormatError(
            f"{source}: {key} = {_clip(value)} is out of range (more than "
            f"{_MAX_NUMBER_DIGITS} digits)"
        )
    numbers = [int(v) for v in parts]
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
    handle: BinaryIO, n_bytes: int, source: str, *, what: str, sink: PixelSink
) -> int:
    """Read exactly ``n_bytes`` from ``handle`` into ``sink``; count the bytes left over.

    Returns the number of stray bytes after the pixels.

    Raises
    ------
    SequenceFormatError
        Fewer bytes than ``n_bytes`` (truncated data).
    """
    got = 0
    first = b""
    while got < n_bytes:
        view = sink.view(min(_CHUNK_BYTES, n_bytes - got))
        count = handle.readinto(view)
        if not count:
            break
        if got < 2:
            first += bytes(view[: 2 - got])
        sink.advance(count)
        got += count
    if got < n_bytes:
        hint = ""
        if got >= 2 and _looks_zlib(first[:2]):
            hint = " (the data look zlib-compressed although the header says they are not)"
        raise SequenceFormatError(
            f"{source}: truncated pixel data: {what} needs {n_bytes} bytes, only {got} follow{hint}"
        )
    return _count_rest(handle)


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
    """Bytes from the current position to the end of the file (the file is a regular one)."""
    try:
        return max(os.fstat(handle.fileno()).st_size - handle.tell(), 0)
    except (OSError, AttributeError, ValueError):
        pass
    rest = 0
    while True:  # an in-memory file (tests): finite
        chunk = handle.read(1 << 20)
        if not chunk:
            return rest
        rest += len(chunk)


def check_regular_file(path: Path, source: str, what: str = "") -> None:
    """Refuse a device, FIFO or socket before it is opened: only a regular file has a size.

    ``/dev/zero`` named as a data file would be read without end, and opening
    a FIFO blocks; a path that does not exist is left to ``open`` to report.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return
    if not stat.S_ISREG(mode) and not stat.S_ISDIR(mode):
        raise SequenceFormatError(
            f"{source}: {what or 'the file'} is not a regular file (a device, FIFO or socket)"
        )


def resolve_data_file(header: Path, name: str, source: str, *, allow_external: bool) -> Path:
    """The detached data file ``name`` of the header ``header``, checked to stay in its folder.

    The name is resolved against the header's folder (symbolic links and ``..``
    followed); a data file outside that folder, e.g. ``/etc/passwd`` or
    ``../../x.raw``, is refused unless ``allow_external`` is True: captures are
    shared between sites, and a header must not make uscal read another file
    of its user's.

    Raises
    ------
    SequenceFormatError
        The data file is outside the header's folder (and not allowed).
    """
    folder = header.parent.resolve()
    target = (header.parent / name).resolve()
    if not allow_external and not target.is_relative_to(folder):
        resolved = "" if str(target) == name else f" (it resolves to {target})"
        raise SequenceFormatError(
            f"{source}: the data file {_clip(name)} is outside the header's folder{resolved}; "
            "pass allow_external_data=True (uscal: --allow-external-data) to read it"
        )
    return target


def check_frame_table(
    frame_fields: list[tuple[int, str, str]],
    n_frames: int,
    *,
    has_pixels: bool,
    source: str,
    given: int | None = None,
) -> None:
    """Refuse a header whose frame table the file cannot fill, before it is allocated.

    The per-frame arrays cost ``n_frames`` entries per distinct field name
    (about 1 KB per frame per transform while it is checked), so a few header
    lines such as ``DimSize = 0 0 9999999`` with one ``Seq_Frame9999998_...``
    field would allocate gigabytes for frames nothing describes. The table
    (frames x per-frame field names, at least one column without pixel data)
    may hold at most :data:`_TABLE_SLACK` cells plus four times the values the
    header gives: a frame with pixels is described by them, a frame of a
    tracker-only file only by its fields. Real PLUS files fill every cell.

    Parameters
    ----------
    frame_fields : (frame index, name, value) per header line.
    n_frames : frames the header's sizes declare.
    has_pixels : the file holds pixel data for every frame.
    given : distinct (frame, name) values, when known (default: one per line).

    Raises
    ------
    SequenceFormatError
        A frame index beyond ``n_frames``, or a frame table mostly empty.
    """
    if frame_fields:
        index, name, _ = max(frame_fields, key=itemgetter(0))  # C-level loops: headers are long
        if index >= n_frames:
            raise SequenceFormatError(
                f"{source}: frame field Seq_Frame{index:04d}_{name} but the header's sizes "
                f"give {n_frames} frames"
            )
    names = set(map(itemgetter(1), frame_fields))
    values = len(frame_fields) if given is None else given
    columns = max(len(names), 0 if has_pixels else 1)
    if n_frames * columns > 4 * values + _TABLE_SLACK:
        what = f"{len(names)} per-frame fields" if names else "no per-frame field"
        raise SequenceFormatError(
            f"{source}: the header declares {n_frames} frames with {what} but gives "
            f"only {values} per-frame values: a lying or damaged header (nothing "
            "describes most of its frames)"
        )


def inflate_pixels(
    handle: BinaryIO,
    stream_bytes: int,
    n_bytes: int,
    source: str,
    *,
    what: str,
    gzip: bool = False,
    sink: PixelSink,
) -> int:
    """Decompress the next ``stream_bytes`` of ``handle`` (zlib or gzip) into ``sink``.

    The stream is read in 64 KB pieces and inflated in bounded chunks that
    ``sink`` takes (:meth:`PixelSink.room`, :meth:`PixelSink.write`: into a
    preallocated array, or a frame at a time, a whole frame handed on as it was
    inflated), so the pixels exist once in memory, each frame can be used as
    soon as it is inflated, and never more than ``n_bytes`` are inflated,
    whatever the stream holds.

    Returns the number of compressed bytes after the end of the stream
    within ``stream_bytes``.

    Raises
    ------
    SequenceFormatError
        Not a zlib/gzip stream, a corrupt stream, a stream that ends before
        ``n_bytes`` (truncated) or holds more than ``n_bytes``.
    """
    kind = "gzip" if gzip else "zlib"
    inflater = zlib.decompressobj(wbits=31 if gzip else 15)
    feed = _Feed(handle, stream_bytes)
    pos = 0
    try:
        while pos < n_bytes and not inflater.eof and feed.more():
            chunk = inflater.decompress(feed.pending, sink.room(min(_CHUNK_BYTES, n_bytes - pos)))
            sink.write(chunk)
            pos += len(chunk)
            feed.pending = inflater.unconsumed_tail
        while pos == n_bytes and not inflater.eof and feed.more():
            if inflater.decompress(feed.pending, 1):
                raise SequenceFormatError(
                    f"{source}: compressed data hold more than the {n_bytes} bytes of {what}"
                )
            feed.pending = inflater.unconsumed_tail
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
    return len(inflater.unused_data) + feed.left


class PixelSink(Protocol):
    """Where decoded pixel bytes go, in order (:class:`uscal.trackers._frames.FrameSink`)."""

    def view(self, max_bytes: int) -> memoryview:
        """A writable place for the next at most ``max_bytes`` bytes (at least one)."""
        ...

    def advance(self, count: int) -> None:
        """``count`` bytes were written into the last view."""
        ...

    def room(self, max_bytes: int) -> int:
        """How many of the next at most ``max_bytes`` bytes :meth:`write` takes at once."""
        ...

    def write(self, chunk: bytes) -> None:
        """The next bytes, at most :meth:`room` of them."""
        ...


class _Feed:
    """The compressed bytes of a stream, read from a file piece by piece (internal)."""

    __slots__ = ("handle", "left", "pending")

    def __init__(self, handle: BinaryIO, stream_bytes: int) -> None:
        self.handle = handle
        self.left = stream_bytes  # bytes of the stream not read yet
        self.pending: bytes = b""  # read, not consumed by the inflater yet

    def more(self) -> bool:
        """Make ``pending`` non-empty if the stream has bytes left; False at its end."""
        if not self.pending and self.left > 0:
            self.pending = self.handle.read(min(_READ_BYTES, self.left))
            self.left = self.left - len(self.pending) if self.pending else 0
        return bool(self.pending)
