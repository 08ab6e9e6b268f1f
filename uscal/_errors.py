"""Exception types of uscal.

Every error that bad *input* can cause is a :class:`UscalError`; the CLI turns
exactly these into one line ``uscal: error: ...`` and exit code 2. Anything
else is a bug and keeps its traceback. Subclasses also inherit the builtin
exception they refine, so ``except ValueError`` keeps working for callers who
do not know uscal's types.
"""

from __future__ import annotations


class UscalError(Exception):
    """Base class of all errors caused by bad input or unusable data."""


class SequenceFormatError(UscalError, ValueError):
    """A sequence file (.igs.mha, .mhd, .igs.nrrd, tracker CSV) cannot be read or written."""


class ConfigError(UscalError, ValueError):
    """A PLUS device-set config, phantom definition or phantom spec is missing or wrong."""


class PhantomGeometryError(ConfigError):
    """A phantom's geometry breaks a rule (non-parallel side wires, unknown hole, ...)."""


class NoTransformPathError(UscalError, KeyError):
    """No chain of known transforms connects the two frames asked for."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class TransformCycleError(UscalError, ValueError):
    """Adding a transform would close a cycle in the transform repository."""


class TimestampError(UscalError, ValueError):
    """Timestamps are not strictly increasing where a computation needs them to be."""


class DegenerateDataError(UscalError):
    """The data cannot determine the quantity asked for (rank, conditioning, too few samples).

    The message says why, with the rank or condition number where there is one.
    """


class InputError(UscalError, ValueError):
    """An argument or input file is malformed (shapes, values, columns)."""
