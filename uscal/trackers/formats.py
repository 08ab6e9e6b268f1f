"""The registry of tracked-data file formats by name suffix: :data:`SEQUENCE_FORMATS`.

One entry per suffix is the one place a format is added. :func:`uscal.trackers.io.read_sequence`,
:func:`~uscal.trackers.io.write_sequence` and :func:`~uscal.trackers.io.sequence_kind` look PLUS
sequence files up here, and the commands that read a capture ask :func:`is_tracker_table`
whether a file is a tracker table (read with its column options) or a sequence file.

An entry names its reader and writer as ``"module:function"`` (or gives the callable), imported
when first used, so that looking a file up costs no pandas, scipy or NRRD code (``uscal info``
stays quick to start). The call conventions:

- sequence reader: ``reader(path, *, allow_external_data) -> TrackedSequence``;
- table reader: ``reader(path, **column_options) -> TrackedSequence`` with the keyword arguments
  of :func:`uscal.trackers.tracker_csv.read_tracker_csv` (``name``, ``time_column``,
  ``position_columns``, ``quaternion_columns``, ...);
- writer: ``writer(sequence, path, *, compress, compression_level) -> None``, writing the whole
  file or nothing.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uscal._errors import SequenceFormatError

__all__ = [
    "SEQUENCE_FORMATS",
    "SequenceFormat",
    "find_format",
    "is_tracker_table",
    "sequence_format",
    "sequence_suffixes",
    "table_format",
    "table_suffixes",
]


@dataclass(frozen=True, slots=True)
class SequenceFormat:
    """One file format of tracked data.

    Attributes
    ----------
    kind : str
        Short name of the format (``"mha"``, ``"mhd"``, ``"nrrd"``, ``"table"``), returned by
        :func:`uscal.trackers.io.sequence_kind`.
    reader : str or callable
        ``"module:function"`` (imported on first use) or the function itself.
    writer : str, callable or None
        Likewise; None for a format uscal reads but does not write.
    table : bool
        A tracker table (rows of poses whose columns the caller names), not a sequence file.
    no_writer : str
        Why there is no writer and what to use instead (the error message's end).
    streams : bool
        The reader also takes ``on_frame`` and ``keep_images`` (each frame handed on as
        it is decoded, :func:`uscal.trackers.io.read_sequence`); for one that does not,
        the frames are handed on once it has read them all.
    """

    kind: str
    reader: str | Callable[..., Any]
    writer: str | Callable[..., Any] | None = None
    table: bool = False
    no_writer: str = ""
    streams: bool = False

    def load_reader(self) -> Callable[..., Any]:
        """The reader function (its module imported now)."""
        return _load(self.reader)

    def load_writer(self) -> Callable[..., Any] | None:
        """The writer function, or None."""
        return None if self.writer is None else _load(self.writer)


_METAIO_READ = "uscal.trackers.io:read_metaio_sequence"
_NRRD_READ = "uscal.trackers.io:read_nrrd_sequence"
_TABLE_READ = "uscal.trackers.tracker_csv:read_tracker_csv"
_MHA = SequenceFormat("mha", _METAIO_READ, "uscal.trackers.io:write_mha_sequence", streams=True)
_NRRD = SequenceFormat("nrrd", _NRRD_READ, "uscal.trackers.io:write_nrrd_sequence", streams=True)
_TABLE = SequenceFormat("table", _TABLE_READ, table=True)

SEQUENCE_FORMATS: dict[str, SequenceFormat] = {
    ".igs.mha": _MHA,
    ".seq.mha": _MHA,
    ".mha": _MHA,
    ".mhd": SequenceFormat(
        "mhd", _METAIO_READ, "uscal.trackers.io:write_mhd_sequence", streams=True
    ),
    ".igs.nrrd": _NRRD,
    ".seq.nrrd": _NRRD,
    ".nrrd": _NRRD,
    ".nhdr": SequenceFormat(
        "nrrd",
        _NRRD_READ,
        no_writer="writing detached NRRD headers is not supported; use .nrrd",
        streams=True,
    ),
    ".csv": _TABLE,
    ".tsv": _TABLE,
    ".txt": _TABLE,
    ".tab": _TABLE,
}
"""Every format by lower-case name suffix; a name takes the longest suffix it ends with."""


def _load(target: str | Callable[..., Any]) -> Callable[..., Any]:
    if callable(target):
        return target
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


def find_format(path: str | os.PathLike[str]) -> SequenceFormat | None:
    """The entry of the longest registered suffix ``path``'s name ends with (case-blind)."""
    name = Path(path).name.lower()
    matches = [suffix for suffix in SEQUENCE_FORMATS if name.endswith(suffix)]
    return SEQUENCE_FORMATS[max(matches, key=len)] if matches else None


def sequence_suffixes() -> tuple[str, ...]:
    """The suffixes of the sequence files uscal reads and writes, in registry order."""
    return tuple(s for s, f in SEQUENCE_FORMATS.items() if not f.table and f.writer is not None)


def table_suffixes() -> tuple[str, ...]:
    """The suffixes read as tracker tables."""
    return tuple(s for s, f in SEQUENCE_FORMATS.items() if f.table)


def is_tracker_table(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is read as a tracker table (with its column options)."""
    entry = find_format(path)
    return entry is not None and entry.table


def sequence_format(path: str | os.PathLike[str], *, write: bool = False) -> SequenceFormat:
    """The sequence-file format of ``path`` (a tracker table is not one).

    Raises
    ------
    SequenceFormatError
        The name ends with no sequence suffix, or (``write``) the format has no writer.
    """
    entry = find_format(path)
    if entry is None or entry.table:
        raise SequenceFormatError(
            f"{path}: unknown sequence file type; expected one of {', '.join(sequence_suffixes())}"
        )
    if write and entry.writer is None:
        raise SequenceFormatError(f"{path}: {entry.no_writer or 'this format cannot be written'}")
    return entry


def table_format(path: str | os.PathLike[str]) -> SequenceFormat:
    """The tracker-table format of ``path``.

    Raises
    ------
    SequenceFormatError
        The name ends with no tracker-table suffix.
    """
    entry = find_format(path)
    if entry is None or not entry.table:
        raise SequenceFormatError(
            f"{path}: not a tracker table; expected one of {', '.join(table_suffixes())}"
        )
    return entry
