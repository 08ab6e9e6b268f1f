"""The ``uscal`` command: a thin layer over the library.

Each subcommand lives in its own module of :mod:`uscal._commands` with a
``register(subparsers)`` function that adds its parser and sets
``run=function(args) -> int``. Modules import the library lazily inside
``run`` so that ``uscal --help`` stays fast and never loads cadquery.

Errors: a :class:`uscal.UscalError` (bad input) becomes one line
``uscal: error: <message>`` on stderr and exit code 2; argparse usage errors
also exit 2; anything else is a bug and shows its traceback. ``--debug``
re-raises :class:`UscalError` too.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from uscal import __version__
from uscal._errors import UscalError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand of :mod:`uscal._commands`."""
    parser = argparse.ArgumentParser(
        prog="uscal",
        description="Calibration of tracked freehand ultrasound (N-wire phantoms, PLUS formats).",
    )
    parser.add_argument("--version", action="version", version=f"uscal {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks for input errors")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress messages")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    from uscal import _commands

    modules = []
    for info in pkgutil.iter_modules(_commands.__path__):
        if not info.name.startswith("_"):
            modules.append(importlib.import_module(f"uscal._commands.{info.name}"))
    for module in sorted(modules, key=lambda m: (getattr(m, "ORDER", 100), m.__name__)):
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``uscal`` with ``argv`` (default: ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="uscal: %(message)s",
    )
    if getattr(args, "run", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.run(args))
    except UscalError as exc:
        if args.debug:
            raise
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"uscal: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
