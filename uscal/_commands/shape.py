"""``uscal shape``: catheter centreline from a tracked transverse sweep."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from uscal._commands._capture import add_external_data_option
from uscal._commands._types import integer_in, number_in, seed
from uscal._files import Paths

ORDER = 60
NAME = "shape"
HELP = "catheter 3D centreline from a tracked transverse sweep (KF, AKF or PF)"


def _threshold(text: str) -> float | str:
    if text.lower() == "otsu":
        return "otsu"
    try:
        return number_in(0.0, 255.0)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected an 8-bit intensity level 0..255 or 'otsu', got {text!r}"
        ) from None


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``shape`` subcommand (its ``--method`` choices: the shape-filter registry)."""
    from uscal.shape.registry import SHAPE_FILTERS, smoothable_names

    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Track the catheter's cross-section through a tracked transverse sweep (threshold, "
            "largest blob near the prediction; Kalman, adaptive Kalman or particle filter) and "
            "map the tracked centres through ImageToReference = ProbeToReference @ ImageToProbe "
            "(the calibration's tracker lag applied) to a 3D centreline in Reference. Short gaps "
            "are bridged by the tracker, long ones reported as lost. With --cmm, the centreline "
            "is compared with CMM points (a spline through them)."
        ),
    )
    p.add_argument(
        "sweep",
        type=Path,
        metavar="SWEEP",
        help="tracked sweep (.igs.mha/.mhd/.igs.nrrd) with ProbeToReference "
        "(or ProbeToTracker + ReferenceToTracker)",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        required=True,
        metavar="RESULT.json",
        help="calibration (uscal.nwire/1 JSON: ImageToProbe, image_size, tracker_lag_s)",
    )
    p.add_argument(
        "--method",
        choices=tuple(SHAPE_FILTERS),
        default="akf",
        help="tracker: "
        + ", ".join(f"{name} ({entry.description})" for name, entry in SHAPE_FILTERS.items())
        + "; default akf",
    )
    p.add_argument(
        "--smooth",
        action="store_true",
        help=f"Rauch-Tung-Striebel smoothing of the {'/'.join(smoothable_names())} track (offline)",
    )
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="centreline.csv",
        help="centreline CSV: frame,timestamp_s,u_px,v_px,x_mm,y_mm,z_mm,status",
    )
    p.add_argument(
        "--cmm",
        metavar="CMM.csv",
        help="CMM points (three numeric columns x y z, mm, in Reference) to compare "
        "with; 'thesis:straight|curvy|planar|unplanar' for the thesis's points",
    )
    p.add_argument(
        "--report",
        type=Path,
        metavar="DIR",
        help="write figures (3D centreline, residuals, u/v track) and a JSON summary",
    )
    seg = p.add_argument_group("segmentation")
    seg.add_argument(
        "--threshold",
        type=_threshold,
        default=128.0,
        metavar="LEVEL|otsu",
        help="intensity level of the cross-section (pixels > LEVEL), or otsu (default 128)",
    )
    seg.add_argument(
        "--open-radius-px",
        type=integer_in(0, 50, "a radius in px", "px"),
        default=1,
        metavar="PX",
        help="radius of the morphological opening (default 1)",
    )
    seg.add_argument(
        "--gate-px",
        type=number_in(0.0, 10_000.0, unit="px", low_open=True),
        default=40.0,
        metavar="PX",
        help="search radius around the prediction (default 40)",
    )
    seg.add_argument(
        "--diameter-mm",
        type=number_in(0.05, 50.0, unit="mm"),
        metavar="MM",
        help="catheter diameter: blobs outside 0.25-4x its cross-section's area "
        "are ignored (a size window in mm, converted with the spacing)",
    )
    seg.add_argument(
        "--min-area-px",
        type=number_in(0.0, 1e8, unit="px"),
        default=12.0,
        metavar="PX",
        help="smallest blob, px (default 12; overridden by --diameter-mm)",
    )
    seg.add_argument(
        "--max-area-px",
        type=number_in(0.0, 1e8, unit="px", low_open=True),
        metavar="PX",
        help="largest blob, px (default none; overridden by --diameter-mm)",
    )
    trk = p.add_argument_group("tracking")
    trk.add_argument(
        "--initial-px",
        type=number_in(-0.5, 100_000.0, unit="px"),
        nargs=2,
        metavar=("U", "V"),
        help="insertion point in the first frame (default: its largest blob)",
    )
    trk.add_argument(
        "--max-gap-frames",
        type=integer_in(0, 100_000, "a number of frames", "frames"),
        default=10,
        metavar="N",
        help="bridge gaps of up to N frames without the catheter (default 10)",
    )
    trk.add_argument(
        "--max-lost-fraction",
        type=number_in(0.0, 1.0),
        default=0.5,
        metavar="F",
        help="refuse the sweep when more than this fraction is lost (default 0.5)",
    )
    trk.add_argument("--seed", type=seed, default=0, help="seed of the particle filter (default 0)")
    add_external_data_option(p)
    p.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and outputs of ``run``, checked before the work (uscal._files)."""
    cmm = None if args.cmm is None or args.cmm.startswith("thesis:") else Path(args.cmm)
    return Paths(
        inputs=(args.sweep, args.calibration, cmm),
        files=(args.output,),
        folders=(args.report,),
    )


def shape_options(args: argparse.Namespace, calibration: Any) -> Any:
    """The :class:`~uscal.shape.options.ShapeOptions` of the flags (the blob sizes from
    ``--diameter-mm`` and the calibration's spacing when given)."""
    import numpy as np

    from uscal._errors import InputError
    from uscal.shape.options import ShapeOptions
    from uscal.shape.segmentation import SegmentationOptions

    min_area, max_area = args.min_area_px, args.max_area_px
    if args.diameter_mm is not None:
        if not args.diameter_mm > 0:
            raise InputError(f"--diameter-mm must be > 0, got {args.diameter_mm}")
        sx, sy = calibration.spacing_mm_per_px
        nominal = np.pi * (args.diameter_mm / 2.0) ** 2 / (sx * sy)
        min_area, max_area = max(0.25 * nominal, 1.0), 4.0 * nominal
    segmentation = SegmentationOptions(
        threshold=args.threshold,
        open_radius_px=args.open_radius_px,
        min_area_px=min_area,
        max_area_px=max_area,
        gate_px=args.gate_px,
    )
    return ShapeOptions(
        method=args.method,
        segmentation=segmentation,
        smooth=args.smooth,
        max_gap_frames=args.max_gap_frames,
        max_lost_fraction=args.max_lost_fraction,
        initial_px=args.initial_px,
        seed=args.seed,
    )


def _check_flags(args: argparse.Namespace) -> None:
    """Refuse flags that do not go together or are out of range (before reading anything)."""
    from uscal._errors import InputError
    from uscal.shape.registry import SHAPE_FILTERS, smoothable_names

    if args.smooth and not SHAPE_FILTERS[args.method].smoothable:
        raise InputError(
            f"--smooth works with --method {' or '.join(smoothable_names())}, not {args.method}"
        )
    if args.max_gap_frames < 0:
        raise InputError(f"--max-gap-frames must be >= 0, got {args.max_gap_frames}")
    if not 0.0 <= args.max_lost_fraction <= 1.0:
        raise InputError(f"--max-lost-fraction must be in [0, 1], got {args.max_lost_fraction}")
    if not args.gate_px > 0:
        raise InputError(f"--gate-px must be > 0, got {args.gate_px}")


def _cmm_points(text: str | None) -> Any:
    """The CMM points of ``--cmm`` (a CSV or ``thesis:NAME``), or None."""
    from uscal._errors import InputError
    from uscal.shape.cmm import THESIS_CATHETERS, read_cmm_csv, thesis_cmm_points

    if text is None:
        return None
    if text.startswith("thesis:"):
        name = text.split(":", 1)[1]
        if name not in THESIS_CATHETERS:
            raise InputError(
                f"--cmm {text}: the thesis's catheters are {', '.join(THESIS_CATHETERS)}"
            )
        return thesis_cmm_points(name)
    return read_cmm_csv(text)


def run(args: argparse.Namespace) -> int:
    """Reconstruct the centreline and write the CSV (and the report)."""
    from uscal._commands._capture import sequence_reader
    from uscal._files import final_path
    from uscal.calib.nwire.result_io import read_calibration_json
    from uscal.shape.cmm import compare
    from uscal.shape.reconstruct import reconstruct, write_centreline_csv

    read_sequence = sequence_reader(args)
    _check_flags(args)
    calibration = read_calibration_json(args.calibration)
    cmm = _cmm_points(args.cmm)
    sequence = read_sequence(args.sweep)
    centreline = reconstruct(sequence, calibration, options=shape_options(args, calibration))
    comparison = compare(centreline, cmm) if cmm is not None else None
    write_centreline_csv(args.output, centreline)
    counts = centreline.counts()
    print(
        f"{args.output}: {centreline.n_frames} frames, {counts['measured']} measured, "
        f"{counts['bridged']} bridged, {counts['lost']} lost ({centreline.method})"
    )
    for note in centreline.notes:
        print(f"note: {note}")
    if comparison is not None:
        c = comparison
        print(
            f"CMM: directed distance max {c.directed_max_mm:.2f} mm, mean "
            f"{c.directed_mean_mm:.2f} mm, rms {c.directed_rms_mm:.2f} mm; coverage "
            f"{c.coverage_mm:.2f} mm over {c.swept_length_mm:.1f} of {c.curve_length_mm:.1f} mm; "
            f"Hausdorff to the raw points {c.hausdorff_raw_mm:.2f} mm (half the largest CMM gap "
            f"{c.half_largest_gap_mm:.2f} mm)"
        )
    if args.report is not None:
        from uscal.shape.report import write_shape_report

        files = write_shape_report(
            args.report,
            centreline,
            cmm_points_mm=cmm,
            comparison=comparison,
            source=str(args.sweep),
        )
        print(f"report: {', '.join(str(final_path(f)) for f in files)}")
    return 0
