"""``uscal info CAPTURE``: frames, image size, timing, transforms and warnings of a capture."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from uscal._commands._capture import add_tracker_table_options, load_capture

ORDER = 10


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "info",
        help="summarise a PLUS sequence file or tracker table",
        description=(
            "Print the number of frames, image size, duration, mean frame rate and jitter, "
            "the transforms present with the fraction of valid frames, and timestamp warnings "
            "of a .igs.mha / .mha / .mhd / .igs.nrrd sequence or a tracker CSV/TSV."
        ),
    )
    parser.add_argument("capture", type=Path, help="sequence file or tracker table")
    parser.add_argument("--json", action="store_true", help="print JSON (schema uscal.info/1)")
    add_tracker_table_options(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from uscal.trackers.summary import summarize_sequence

    summary = summarize_sequence(load_capture(args.capture, args))
    if args.json:
        json.dump(summary.to_dict(), sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(summary.to_text())
    return 0
