"""``uscal info CAPTURE``: frames, image size, timing, transforms and warnings of a capture."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uscal._commands._capture import add_tracker_table_options, load_capture
from uscal._files import Paths

ORDER = 10
NAME = "info"
HELP = "summarise a PLUS sequence file or tracker table"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Print the number of frames, image size, duration, mean frame rate and jitter, "
            "the transforms present with the fraction of valid frames, and timestamp warnings "
            "of a .igs.mha / .mha / .mhd / .igs.nrrd sequence or a tracker CSV/TSV."
        ),
    )
    parser.add_argument("capture", type=Path, help="sequence file or tracker table")
    parser.add_argument("--json", action="store_true", help="print JSON (schema uscal.info/1)")
    add_tracker_table_options(parser)
    parser.set_defaults(run=run, paths=lambda args: Paths(inputs=(args.capture,)))


def run(args: argparse.Namespace) -> int:
    from uscal._files import json_text
    from uscal.trackers.summary import summarize_sequence

    summary = summarize_sequence(load_capture(args.capture, args))
    if args.json:
        sys.stdout.write(json_text(summary.to_dict(), name=args.capture))
    else:
        print(summary.to_text())
    return 0
