"""``uscal info CAPTURE``: frames, image size, timing, transforms and warnings of a capture."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from uscal._commands._capture import add_tracker_table_options, is_table, load_capture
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

    if is_table(args.capture):
        summary = summarize_sequence(load_capture(args.capture, args))
    else:
        sequence, size = _read_without_pixels(args)
        summary = summarize_sequence(sequence, image_size_px=size)
    if args.json:
        sys.stdout.write(json_text(summary.to_dict(), name=args.capture))
    else:
        print(summary.to_text())
    return 0


def _read_without_pixels(args: argparse.Namespace) -> tuple[Any, tuple[int, int] | None]:
    """The sequence, every pixel inflated (the file is checked whole) but none kept, and its
    image size (width, height) px. Keeping the pixels would cost allocating and faulting
    in the whole array, about as long as inflating it."""
    import dataclasses

    from uscal.trackers._reading import PIXELS_NOT_KEPT
    from uscal.trackers.io import read_sequence

    shape: list[tuple[int, ...]] = []

    def first_shape(index: int, frame: Any) -> None:
        if not shape:
            shape.append(frame.shape)

    sequence = read_sequence(
        args.capture,
        allow_external_data=bool(getattr(args, "allow_external_data", False)),
        on_frame=first_shape,
        keep_images=False,
    )
    size = (int(shape[0][1]), int(shape[0][0])) if shape else None
    notes = tuple(note for note in sequence.notes if note != PIXELS_NOT_KEPT)  # info's own choice
    return dataclasses.replace(sequence, notes=notes), size
