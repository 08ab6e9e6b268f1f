"""``uscal pivot``: stylus tip calibration from a pivoting recording."""

from __future__ import annotations

import argparse
from pathlib import Path

from uscal._commands._types import number_in
from uscal._files import Paths

ORDER = 25
NAME = "pivot"
HELP = "calibrate a stylus tip by pivoting (StylusTipToStylus)"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``pivot`` subcommand."""
    from uscal._commands._capture import add_stylus_recording_arguments, add_tracker_table_options

    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Pivot calibration: rest the stylus tip in a divot and swing the shaft in a cone "
            "(two directions, 30-60 degrees) while recording. Computes the tip offset in the "
            "Stylus marker frame and the pivot point in Reference by the algebraic one-step "
            "least squares (Yaniv 2015, as PLUS) with 3-sigma outlier rejection, or by sphere "
            "fitting; refuses a swing too small to determine the tip. A tracker table "
            "(.csv/.tsv) holds one transform: name it with --transform-name "
            "(e.g. StylusToReference, or StylusToTracker with --reference Tracker)."
        ),
    )
    add_stylus_recording_arguments(p)
    p.add_argument(
        "--method",
        choices=("algebraic", "sphere"),
        default="algebraic",
        help="algebraic one-step least squares (default) or sphere fitting",
    )
    p.add_argument(
        "--outlier-sigma",
        type=number_in(1.0, 100.0),
        default=3.0,
        metavar="K",
        help="reject poses with a residual beyond K robust sigmas (default 3)",
    )
    p.add_argument(
        "--min-swing-deg",
        type=number_in(0.0, 180.0, unit="deg"),
        default=15.0,
        metavar="DEG",
        help="smallest angular range of the poses (default 15, as PLUS)",
    )
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="stylus.json",
        help="write the calibration (uscal.pivot/1 JSON) here",
    )
    p.add_argument(
        "--plus-xml",
        type=Path,
        metavar="OUT.xml",
        help="also write a PLUS CoordinateDefinitions fragment with StylusTipToStylus",
    )
    add_tracker_table_options(p)
    p.set_defaults(run=run, paths=paths, transform_name="StylusToReference")


def paths(args: argparse.Namespace) -> Paths:
    """Input and outputs of ``run``, checked before the work (uscal._files)."""
    return Paths(inputs=(args.recording,), files=(args.output, args.plus_xml))


def run(args: argparse.Namespace) -> int:
    """Run the pivot calibration; write the JSON (and the PLUS XML)."""
    import logging

    import numpy as np

    from uscal._commands._capture import load_stylus_poses
    from uscal._files import write_json
    from uscal.calib.stylus.io import write_pivot_plus_xml
    from uscal.calib.stylus.pivot import calibrate_pivot

    log = logging.getLogger("uscal.pivot")
    sequence, poses, valid = load_stylus_poses(args)
    poses = poses[valid]
    result = calibrate_pivot(
        poses,
        method=args.method,
        outlier_sigma=args.outlier_sigma,
        min_swing_deg=args.min_swing_deg,
    )
    data = result.to_dict()
    tip_key = f"{args.stylus}TipTo{args.stylus}"
    if tip_key != "StylusTipToStylus":
        data[tip_key] = data.pop("StylusTipToStylus")
    data.update(
        {
            "recording": str(args.recording),
            "stylus": args.stylus,
            "reference": args.reference,
            "frames": {"total": int(sequence.n_frames), "valid": int(np.count_nonzero(valid))},
        }
    )
    if args.plus_xml is not None:
        write_pivot_plus_xml(
            args.plus_xml, result.stylus_tip_to_stylus, result.mean_mm, stylus=args.stylus
        )
    write_json(args.output, data)
    log.info(
        "tip (%.2f, %.2f, %.2f) mm, error %.3f mm mean / %.3f mm RMS, %d of %d poses used, "
        "swing %.0f deg -> %s",
        *result.tip_mm,
        result.mean_mm,
        result.rms_mm,
        result.n_poses - result.n_outliers,
        result.n_poses,
        result.shaft_range_deg,
        args.output,
    )
    return 0
