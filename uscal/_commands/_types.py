"""argparse ``type=`` converters shared by the subcommands.

Each converter turns the text of one option into a value or raises
:class:`argparse.ArgumentTypeError`, so that the parser prints one line
``uscal: error: <command>: argument --x: <why>`` and exits 2 before any work.

Every numeric option has a range that makes sense (:func:`number_in`,
:func:`integer_in`): a value far outside what any recording or phantom has is
refused by the parser, with the range, rather than met by an overflow, a
huge allocation or a silent clamp deep in the work.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def finite(text: str) -> float:
    """A finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    value = finite(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def positive(text: str) -> float:
    """A finite number > 0."""
    value = finite(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def integer_at_least(
    minimum: int, what: str = "an integer", unit: str = ""
) -> Callable[[str], int]:
    """A whole number >= ``minimum``; ``what`` and ``unit`` name it in the messages."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < minimum:
            counted = f"{minimum} {unit}" if unit else str(minimum)
            raise argparse.ArgumentTypeError(f"need at least {counted}, got {value}")
        return value

    parse.__name__ = what
    return parse


positive_int = integer_at_least(1)
"""A whole number >= 1."""


def speed_of_sound(text: str) -> float:
    """A speed of sound in m/s within 300..3000 (water ~1480, soft tissue 1540)."""
    value = positive(text)
    if not 300.0 <= value <= 3000.0:
        raise argparse.ArgumentTypeError(f"speed of sound must be within 300..3000 m/s, got {text}")
    return value


def _text(value: float) -> str:
    return f"{value:g}"


def number_in(
    low: float, high: float, *, unit: str = "", low_open: bool = False
) -> Callable[[str], float]:
    """A finite number within ``low..high`` (``low`` excluded when ``low_open``)."""
    unit_text = f" {unit}" if unit else ""
    span = (
        f"> {_text(low)} and <= {_text(high)}"
        if low_open
        else f"within {_text(low)}..{_text(high)}"
    )

    def parse(text: str) -> float:
        value = finite(text)
        if value < low or value > high or (low_open and value == low):
            raise argparse.ArgumentTypeError(f"must be {span}{unit_text}, got {text}")
        return value

    parse.__name__ = "number"
    parse.bounds = (low, high, low_open)  # type: ignore[attr-defined]  # for the tests
    return parse


def integer_in(
    low: int, high: int, what: str = "an integer", unit: str = ""
) -> Callable[[str], int]:
    """A whole number within ``low..high``; ``what`` and ``unit`` name it in the messages."""
    unit_text = f" {unit}" if unit else ""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"need at least {low}{unit_text}, got {value}")
        if value > high:
            raise argparse.ArgumentTypeError(f"at most {high}{unit_text}, got {value}")
        return value

    parse.__name__ = what
    parse.bounds = (low, high, False)  # type: ignore[attr-defined]  # for the tests
    return parse


seed = integer_in(0, 2**63 - 1, "a seed (a whole number >= 0)")
"""A random seed: a whole number within 0..2**63-1 (numpy refuses negative seeds)."""


def non_empty(text: str) -> str:
    """A string that is not empty."""
    if not text:
        raise argparse.ArgumentTypeError("must not be empty")
    return text
