"""argparse ``type=`` converters shared by the subcommands.

Each converter turns the text of one option into a value or raises
:class:`argparse.ArgumentTypeError`, so that argparse prints
``uscal <command>: error: argument --x: <why>`` and exits 2 before any work.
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
