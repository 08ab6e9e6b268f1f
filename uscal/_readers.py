"""Guarded readers for every JSON, XML and YAML file uscal reads.

A result, truth or spec JSON, a PLUS config or phantom definition XML and a
YAML phantom spec all go through :func:`read_json`, :func:`read_xml` or
:func:`read_yaml`, so that a hostile or broken file gives one clear error, the
same everywhere, and never a traceback, an unbounded allocation or a hang:

* only a regular file is read (a folder, device, FIFO or socket is refused
  before it is opened), of at most :data:`MAX_FILE_BYTES`;
* JSON is strict: no ``NaN``/``Infinity``, no number that overflows to
  infinity, integers of at most :data:`MAX_INT_DIGITS` digits (Python refuses
  5000-digit ones with a ValueError), each key once per object, nesting at most
  :data:`MAX_DEPTH` deep (a file nested 100 000 deep is refused, not a
  RecursionError);
* XML entity declarations are refused (no "billion laughs" expansion, no
  external entity), and so are encodings other than UTF-8, UTF-16, ASCII and
  the single-byte ones Python knows (ISO-8859-x, windows-125x): ``shift_jis``
  is named in the message;
* YAML goes through PyYAML's safe loader; aliases may expand to at most
  :data:`MAX_NODES` nodes, numbers must be finite.

Every failure is the given ``error`` type (:class:`uscal._errors.InputError`
for results, :class:`uscal._errors.ConfigError` for configs and specs) with a
one-line message that starts with the file name. The values' meaning (ranges,
shapes, rigid transforms) is checked by each consumer.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
import xml.etree.ElementTree as ET
from typing import Any
from xml.parsers import expat

from uscal._errors import ConfigError, InputError, UscalError

__all__ = [
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "MAX_INT_DIGITS",
    "MAX_NODES",
    "check_regular_file",
    "check_tree",
    "parse_json",
    "parse_xml",
    "read_bytes",
    "read_json",
    "read_xml",
    "read_yaml",
    "shown",
]

MAX_FILE_BYTES = 64 << 20
"""Largest JSON / XML / YAML file read (64 MB; a 10 000-frame nwire result is ~10 MB)."""

MAX_DEPTH = 100
"""Deepest nesting of JSON / YAML containers (uscal's own files nest 5 deep)."""

MAX_INT_DIGITS = 30
"""Most digits of a JSON / YAML integer (beyond any count or size uscal meets)."""

MAX_NODES = 1_000_000
"""Most values a YAML document may expand to through its aliases."""

_DECLARED_ENCODING = re.compile(
    rb"""\A(?:\xef\xbb\xbf)?\s*<\?xml[^>]*?encoding\s*=\s*["']([^"']*)["']"""
)


def check_regular_file(
    path: str | os.PathLike[str], *, error: type[UscalError] = InputError
) -> int:
    """The size of ``path`` if it is a regular file; refuse anything else before it is opened.

    Used as is for the tables pandas reads (tracker exports can be large, so
    no size limit): a folder, a device such as ``/dev/zero`` or a FIFO, which
    would block or never end, is refused with one line.

    Raises
    ------
    error
        No such file, a folder, a device / FIFO / socket, or no permission.
    """
    name = str(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{name}: no such file") from None
    except OSError as exc:
        raise error(f"{name}: cannot read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(info.st_mode):
        raise error(f"{name}: is a folder, not a file")
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{name}: not a regular file (a device, FIFO or socket)")
    return info.st_size


def read_bytes(
    path: str | os.PathLike[str],
    *,
    error: type[UscalError] = InputError,
    max_bytes: int = MAX_FILE_BYTES,
) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``.

    Raises
    ------
    error
        No such file, a folder, a device / FIFO / socket (refused before it is
        opened, so a FIFO cannot block), no permission, or a file larger than
        ``max_bytes``; the message starts with the file name.
    """
    name = str(path)
    size = check_regular_file(path, error=error)
    if size > max_bytes:
        raise error(f"{name}: {_mb(size)} MB, more than the {_mb(max_bytes)} MB uscal reads")
    try:
        with open(path, "rb") as handle:
            data = handle.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{name}: cannot read ({exc.strerror or exc})") from None
    if len(data) > max_bytes:  # it grew since stat
        raise error(f"{name}: more than the {_mb(max_bytes)} MB uscal reads")
    return data


def shown(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for messages about values read from a file."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _mb(n_bytes: int) -> str:
    return f"{n_bytes / (1 << 20):.3g}"


# --------------------------------------------------------------------------- JSON


def read_json(path: str | os.PathLike[str], *, error: type[UscalError] = InputError) -> Any:
    """Read a JSON file through the guards of :func:`parse_json` (and :func:`read_bytes`).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = pathlib.Path(tmp) / "deep.json"
    ...     _ = path.write_text("[" * 100000 + "]" * 100000)
    ...     try:
    ...         read_json(path)
    ...     except InputError as exc:
    ...         print(str(exc).split(": ", 1)[1])
    nested too deeply (more than 100 levels)
    """
    return parse_json(read_bytes(path, error=error), str(path), error=error)


def parse_json(data: bytes | str, name: str, *, error: type[UscalError] = InputError) -> Any:
    """Parse strict JSON: finite numbers, bounded integers and nesting, keys given once.

    Parameters
    ----------
    data : the document (bytes in UTF-8/16/32, or text).
    name : the file name, first in every message.
    error : the exception type raised.

    Raises
    ------
    error
        Not JSON (with line and column), not UTF-8 text, ``NaN``/``Infinity``,
        a number that overflows, an integer longer than :data:`MAX_INT_DIGITS`
        digits, a key given twice in one object, or nesting deeper than
        :data:`MAX_DEPTH`.
    """

    def constant(word: str) -> Any:
        raise error(f"{name}: {word} is not a JSON number (only finite numbers are read)")

    def floating(text: str) -> float:
        value = float(text)
        if not math.isfinite(value):
            raise error(f"{name}: the number {text[:30]} is out of range (overflows to infinity)")
        return value

    def integer(text: str) -> int:
        digits = len(text.lstrip("-"))
        if digits > MAX_INT_DIGITS:
            raise error(f"{name}: an integer of {digits} digits (at most {MAX_INT_DIGITS})")
        return int(text)

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in items:
            if key in out:
                raise error(f"{name}: key {key[:40]!r} given twice in one object")
            out[key] = value
        return out

    try:
        value = json.loads(
            data,
            parse_constant=constant,
            parse_float=floating,
            parse_int=integer,
            object_pairs_hook=pairs,
        )
    except json.JSONDecodeError as exc:
        raise error(
            f"{name}: not JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})"
        ) from None
    except UnicodeDecodeError:
        raise error(f"{name}: not JSON (not UTF-8 text)") from None
    except RecursionError:
        raise error(f"{name}: nested too deeply (more than {MAX_DEPTH} levels)") from None
    check_tree(value, name, error=error)
    return value


def check_tree(value: Any, name: str, *, error: type[UscalError] = InputError) -> None:
    """Refuse a parsed document that nests too deeply, expands too far or holds non-finite numbers.

    Walks the containers without recursion; values reached twice (YAML
    aliases) are counted each time, so an alias "bomb" is caught.
    """
    stack: list[tuple[Any, int]] = [(value, 1)]
    nodes = 0
    while stack:
        item, depth = stack.pop()
        nodes += 1
        if nodes > MAX_NODES:
            raise error(f"{name}: more than {MAX_NODES} values (aliases expanding without bound?)")
        if isinstance(item, dict | list | tuple):
            if depth > MAX_DEPTH:
                raise error(f"{name}: nested too deeply (more than {MAX_DEPTH} levels)")
            children = item.values() if isinstance(item, dict) else item
            stack.extend((child, depth + 1) for child in children)
        elif isinstance(item, float) and not math.isfinite(item):
            raise error(f"{name}: a number is not finite ({item})")
        elif (
            isinstance(item, int) and not isinstance(item, bool) and abs(item) >= 10**MAX_INT_DIGITS
        ):
            raise error(f"{name}: an integer of more than {MAX_INT_DIGITS} digits")


# --------------------------------------------------------------------------- XML


_UNKNOWN_ENCODING = expat.errors.codes[expat.errors.XML_ERROR_UNKNOWN_ENCODING]


class _EntityDeclared(Exception):
    """Raised from the expat handler that sees an entity declaration (internal)."""


def read_xml(
    path: str | os.PathLike[str],
    *,
    error: type[UscalError] = ConfigError,
    comments: bool = False,
) -> ET.Element:
    """Read an XML file through the guards of :func:`parse_xml`; return its root element."""
    return parse_xml(read_bytes(path, error=error), str(path), error=error, comments=comments)


def parse_xml(
    data: bytes,
    name: str,
    *,
    error: type[UscalError] = ConfigError,
    comments: bool = False,
) -> ET.Element:
    """Parse an XML document that declares no entities, in a supported encoding.

    A first pass with a bare expat parser refuses entity declarations (the
    "billion laughs" expansion and external entities need them; PLUS configs
    have none) and checks the encoding and well-formedness; then
    :mod:`xml.etree.ElementTree` builds the tree.

    Parameters
    ----------
    data : the document's bytes.
    name : the file name, first in every message.
    error : the exception type raised.
    comments : keep comments in the tree (for writing a copy of the file).

    Raises
    ------
    error
        An entity declaration, an unsupported or unknown encoding, or XML that
        is not well-formed (with line and column).
    """
    guard = expat.ParserCreate()

    def refuse(*_: object) -> None:
        raise _EntityDeclared

    guard.EntityDeclHandler = refuse
    guard.UnparsedEntityDeclHandler = refuse
    try:
        guard.Parse(data, True)
    except _EntityDeclared:
        raise error(
            f"{name}: XML entity declarations are not read (they can expand without bound; "
            "a PLUS config has none)"
        ) from None
    except expat.ExpatError as exc:
        if exc.code == _UNKNOWN_ENCODING:
            raise error(f"{name}: {_encoding_problem(data)}") from None
        raise error(
            f"{name}: not a valid XML file ({expat.errors.messages[exc.code]}: "
            f"line {exc.lineno}, column {exc.offset})"
        ) from None
    except (ValueError, LookupError):  # multi-byte or unknown encoding
        raise error(f"{name}: {_encoding_problem(data)}") from None
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=comments))
    try:
        parser.feed(data)
        return parser.close()
    except ET.ParseError as exc:  # pragma: no cover - expat accepted the same bytes
        raise error(f"{name}: not a valid XML file ({exc})") from None


def _encoding_problem(data: bytes) -> str:
    match = _DECLARED_ENCODING.match(data[:200])
    declared = match.group(1).decode("latin-1") if match else "?"
    return (
        f"XML encoding {declared!r} is not supported (uscal reads UTF-8, UTF-16, ASCII and "
        "single-byte encodings such as ISO-8859-1)"
    )


# --------------------------------------------------------------------------- YAML


def read_yaml(path: str | os.PathLike[str], *, error: type[UscalError] = ConfigError) -> Any:
    """Read a YAML file with PyYAML's safe loader and the guards of :func:`check_tree`.

    Raises
    ------
    error
        Not UTF-8, not valid YAML (the problem and its line), an integer too
        long for Python, nesting deeper than :data:`MAX_DEPTH`, aliases
        expanding beyond :data:`MAX_NODES` values, a non-finite number.
    """
    import yaml

    name = str(path)
    try:
        text = read_bytes(path, error=error).decode("utf-8")
    except UnicodeDecodeError:
        raise error(f"{name}: not valid YAML (not UTF-8 text)") from None
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{name}: not valid YAML ({' '.join(str(exc).split())})") from None
    except RecursionError:
        raise error(f"{name}: nested too deeply (more than {MAX_DEPTH} levels)") from None
    except ValueError as exc:  # an integer longer than Python converts
        raise error(f"{name}: not valid YAML ({' '.join(str(exc).split())[:120]})") from None
    check_tree(value, name, error=error)
    return value
