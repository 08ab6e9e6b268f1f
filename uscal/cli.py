"""The ``uscal`` command: a thin layer over the library.

Each subcommand lives in its own module of :mod:`uscal._commands` with a
``register(subparsers)`` function that adds its parser and sets
``run=function(args) -> int`` and, to have its outputs checked before the work,
``paths=function(args) -> uscal._files.Paths`` (see :mod:`uscal._files`).
Modules import the library lazily inside ``run`` so that ``uscal --help`` stays
fast and never loads cadquery.

The error contract (docs/errors.md):

- a :class:`uscal.UscalError` (bad input) and an argparse usage error each give
  exactly one line ``uscal: error: <message>`` on stderr and exit code 2
  (``--help`` shows the usage); Ctrl-C gives ``uscal: interrupted`` and exit
  code 130; anything else is a bug and shows its traceback (``--debug``
  re-raises :class:`UscalError` too);
- ``run`` works inside one output transaction (:func:`uscal._files.outputs`):
  its files are committed together when it returns, and a failed run leaves
  every file as it was and no new file;
- what a run prints (stdout, log messages, Python warnings) is held until it
  has succeeded, so a failed run prints only its error line; ``--verbose``
  streams the log as it comes instead.
"""

from __future__ import annotations

import argparse
import importlib
import io
import logging
import os
import pkgutil
import sys
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import NoReturn

from uscal import __version__
from uscal._errors import UscalError


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line ``uscal: error: ...``, exit 2."""

    def error(self, message: str) -> NoReturn:
        _usage_error(self.prog.removeprefix("uscal").strip(), message)

    def parse_args(self, args=None, namespace=None):  # type: ignore[override]
        """As argparse's, with unknown arguments blamed on the subcommand that got them."""
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            words = [getattr(parsed, "command", None), getattr(parsed, "kind", None)]
            command = " ".join(w for w in words if w)
            _usage_error(command, f"unrecognized arguments: {' '.join(extras)}")
        return parsed


def _usage_error(command: str, message: str) -> NoReturn:
    """Print ``uscal: error: <command>: <message> (see uscal <command> --help)``; exit 2."""
    where = f"{command}: " if command else ""
    help_command = " ".join(("uscal", command, "--help")) if command else "uscal --help"
    text = " ".join(message.split())
    sys.stderr.write(f"uscal: error: {where}{text} (see {help_command})\n")
    sys.exit(2)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser with every subcommand of :mod:`uscal._commands`.

    Without ``argv`` every subcommand gets its full options (tests, documentation).
    With ``argv`` only the subcommand it names does; the others are listed with their
    one-line ``HELP``, so that ``uscal --help`` imports no library module and a
    command's parser imports only the modules its options need (e.g. the shape-filter
    registry for ``uscal shape``).
    """
    parser = _Parser(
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
    # the global options take no value: the first other word names the command
    chosen = next((word for word in argv if not word.startswith("-")), None) if argv else None
    for module in sorted(modules, key=lambda m: (getattr(m, "ORDER", 100), m.__name__)):
        if argv is None or module.NAME == chosen:
            module.register(subparsers)
        else:
            subparsers.add_parser(module.NAME, help=module.HELP)
    return parser


class _HeldRecords(logging.Handler):
    """Keeps log records until the run is over (printed on success, dropped on failure)."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@contextmanager
def _held_output(verbose: bool) -> Iterator[list[bool]]:
    """Hold stdout, log records and warnings; release them when ``ok[0]`` is set on exit."""
    ok = [False]
    root = logging.getLogger()
    level = root.level
    stream = logging.StreamHandler(sys.stderr)
    held = _HeldRecords()
    stream.setFormatter(logging.Formatter("uscal: %(message)s"))
    handler: logging.Handler = stream if verbose else held
    root.addHandler(handler)
    root.setLevel(logging.INFO if verbose else logging.WARNING)
    stdout = sys.stdout
    sys.stdout = buffer = io.StringIO()
    try:
        with warnings.catch_warnings(record=True) as caught:
            yield ok
    finally:
        sys.stdout = stdout
        root.removeHandler(handler)
        root.setLevel(level)
    if ok[0]:
        try:
            stdout.write(buffer.getvalue())
            stdout.flush()
        except BrokenPipeError:  # `uscal info x | head -1`: the reader has gone, not an error
            _silence(stdout)
        for record in held.records:
            stream.handle(record)
        for w in caught:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)


def _silence(stream: io.TextIOBase) -> None:
    """Point ``stream``'s descriptor at /dev/null so that Python's flush at exit is quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError, io.UnsupportedOperation):
        pass


def _run(args: argparse.Namespace) -> int:
    """``args.run(args)`` inside the output transaction declared by ``args.paths``."""
    from uscal._files import Paths, outputs

    declare = getattr(args, "paths", None)
    paths: Paths = declare(args) if declare is not None else Paths()
    with outputs(inputs=paths.inputs, files=paths.files, folders=paths.folders):
        return int(args.run(args))


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``uscal`` with ``argv`` (default: ``sys.argv[1:]``); return the exit code.

    Usage errors raise ``SystemExit(2)`` after their one line (as argparse does).
    """
    try:
        parser = build_parser(sys.argv[1:] if argv is None else list(argv))
        args = parser.parse_args(argv)
        if getattr(args, "run", None) is None:
            sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
            print(
                f"uscal: error: give a command: {', '.join(sub.choices)} (see uscal --help)",
                file=sys.stderr,
            )
            return 2
        with _held_output(args.verbose) as ok:
            try:
                code = _run(args)
            except UscalError as exc:
                if args.debug:
                    ok[0] = True
                    raise
                message = " ".join(str(exc).split()) or type(exc).__name__
                print(f"uscal: error: {message}", file=sys.stderr)
                return 2
            except (KeyboardInterrupt, SystemExit):
                raise
            except BaseException:
                ok[0] = True  # a bug: show what the run printed before its traceback
                raise
            ok[0] = True
            return code
    except KeyboardInterrupt:
        print("uscal: interrupted", file=sys.stderr)
        return 130


def entry_point() -> NoReturn:
    """The ``uscal`` executable (and ``python -m uscal``): :func:`main`, then exit with its code."""
    code = main()
    # Every output is committed and closed by now (uscal._files), so leave without the
    # interpreter's teardown: the module finalisers of numpy and OpenCV cost 50-100 ms
    # a run (bench_speed.py), and after a KeyboardInterrupt that went through an exec()
    # of a string (a lazily imported numpy or scipy module) CPython would exit by
    # re-raising SIGINT (status -2, not 130) even though main() handled it.
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more to say
            pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry_point()
