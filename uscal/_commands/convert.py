"""``uscal convert IN OUT [--frames A:B]``: between PLUS sequence formats, or from a tracker CSV."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from uscal._commands._capture import add_tracker_table_options, load_capture
from uscal._files import Paths

if TYPE_CHECKING:
    from uscal.trackers.sequence import TrackedSequence

ORDER = 11
NAME = "convert"
HELP = "convert between .igs.mha, .mhd and .igs.nrrd, or from a tracker CSV"

logger = logging.getLogger(__name__)


def frame_range(text: str) -> slice:
    """argparse type: ``A:B`` (0-based, B excluded; either may be empty)."""
    start, sep, stop = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected A:B (e.g. 10:50), got {text!r}")
    try:
        return slice(int(start) if start.strip() else None, int(stop) if stop.strip() else None)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected whole numbers A:B, got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Read a PLUS sequence (.igs.mha/.mha/.mhd/.igs.nrrd) or a tracker table "
            "(.csv/.tsv) and write it in the format given by OUT's name. Pixels are copied "
            "bit-exact, transforms with full double precision; images are written as MF."
        ),
    )
    parser.add_argument("input", type=Path, help="sequence file or tracker table")
    parser.add_argument("output", type=Path, help="output .igs.mha / .mha / .mhd / .igs.nrrd")
    parser.add_argument(
        "--frames",
        type=frame_range,
        metavar="A:B",
        help="keep frames A..B-1 (0-based, like a Python slice; 10: or :50 allowed)",
    )
    parser.add_argument("--raw", action="store_true", help="write uncompressed pixel data")
    parser.add_argument(
        "--calibration",
        type=Path,
        metavar="RESULT.json",
        help="write ImageToProbe and ImageToReference (= ProbeToReference at image time + the "
        "result's tracker lag, @ ImageToProbe; INVALID where the pose is) into every frame, "
        "for PLUS's VolumeReconstructor and Slicer's Sequences module (uscal.nwire/1 JSON)",
    )
    add_tracker_table_options(parser)
    parser.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Input and outputs of ``run`` (a detached .mhd has a data file beside it)."""
    files = [args.output]
    name = args.output.name
    if name.lower().endswith(".mhd"):  # the data file name of uscal.trackers.io's writer
        data = name[: -len(".mhd")] + (".raw" if args.raw else ".zraw")
        files.append(args.output.with_name(data))
    return Paths(inputs=(args.input, args.calibration), files=tuple(files))


def _calibrated(sequence: TrackedSequence, args: argparse.Namespace) -> TrackedSequence:
    """``sequence`` with the calibration's ImageToProbe and ImageToReference in every frame."""
    from uscal._errors import InputError
    from uscal.calib import read_calibration_json
    from uscal.trackers.calibrated import with_calibration

    chain = read_calibration_json(args.calibration)
    if sequence.image_size is None:
        raise InputError(f"{args.input}: --calibration needs a capture with images")
    chain.check_image_size(sequence.image_size, what=f"the images of {args.input}")
    out = with_calibration(sequence, chain.image_to_probe, chain.tracker_lag_s)
    valid = int(out.transform_valid["ImageToReference"].sum())
    logger.info("ImageToReference valid in %d of %d frames", valid, out.n_frames)
    return out


def run(args: argparse.Namespace) -> int:
    from uscal._errors import InputError
    from uscal.trackers.io import sequence_kind, write_sequence

    sequence_kind(args.output)  # refuse an unknown output type before reading
    sequence = load_capture(args.input, args)
    if args.calibration is not None:
        sequence = _calibrated(sequence, args)
    if args.frames is not None:
        picked = range(sequence.n_frames)[args.frames]
        if len(picked) == 0:
            raise InputError(
                f"--frames {args.frames.start}:{args.frames.stop} selects no frame of "
                f"{sequence.n_frames}"
            )
        sequence = sequence.select_frames(args.frames)
    write_sequence(sequence, args.output, compress=not args.raw)
    logger.info("wrote %d frames to %s", sequence.n_frames, args.output)
    calibrated = ""
    if args.calibration is not None:
        valid = int(sequence.transform_valid["ImageToReference"].sum())
        calibrated = f" with ImageToProbe and ImageToReference (valid in {valid})"
    print(f"{args.output}: {sequence.n_frames} frames written{calibrated}")
    return 0
