"""``uscal temporal``: measure the tracker-to-video lag from an up-and-down motion."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from uscal._commands._capture import add_external_data_option, add_jobs_option, is_table
from uscal._commands._types import integer_in, number_in, seed
from uscal._files import Paths

ORDER = 40
NAME = "temporal"
HELP = "measure the tracker-to-video lag (water-tank line or N-wire dots)"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``temporal`` subcommand."""
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Temporal calibration: the lag that aligns a video signal (a line such as a "
            "water-tank bottom, or the N-wire dots) with the probe's motion along its principal "
            "axis. tracker_lag_s > 0 means the tracker's timestamps are late: the pose of an "
            "image taken at t is the tracker pose at t + tracker_lag_s. Move the probe up and "
            "down several times (>= 8 mm, >= 30 px, >= 3 reversals), not at a constant rhythm."
        ),
    )
    p.add_argument(
        "video",
        type=Path,
        metavar="VIDEO",
        help="video sequence (.igs.mha/.mhd/.igs.nrrd), or one combined capture",
    )
    p.add_argument(
        "tracker",
        type=Path,
        nargs="?",
        metavar="TRACKER",
        help="tracker-only sequence (.igs.mha/.mhd/.igs.nrrd; a tracker CSV "
        "converted by uscal convert); omit for a combined capture",
    )
    p.add_argument(
        "--probe-transform",
        default="ProbeToReference",
        metavar="NAME",
        help="pose of the probe, derived through the transform repository "
        "(default: ProbeToReference)",
    )
    p.add_argument(
        "--max-lag",
        type=number_in(0.0, 10.0, unit="s", low_open=True),
        default=0.5,
        metavar="S",
        help="search the lag in [-S, +S] seconds (default 0.5)",
    )
    p.add_argument(
        "--metric",
        choices=("ssd", "correlation"),
        default="ssd",
        help="cost of the normalised signals (default ssd; same minimiser)",
    )
    p.add_argument(
        "--signal",
        choices=("line", "nwire"),
        default="line",
        help="video signal: a bright line (water-tank bottom) or the N-wire dots (needs --config)",
    )
    p.add_argument(
        "--roi",
        type=integer_in(0, 100_000, "a pixel index", "px"),
        nargs=4,
        metavar=("U_MIN", "V_MIN", "U_MAX", "V_MAX"),
        help="region of interest of the line, px, inclusive (default: whole image)",
    )
    p.add_argument(
        "--background",
        choices=("auto", "none", "median"),
        default="auto",
        help="line signal: remove each pixel's median over time first (median), "
        "never (none, as PLUS), or when the raw line hardly moves (auto)",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="PLUSCONFIG.xml",
        help="PLUS device set with the phantom and Segmentation (for --signal nwire)",
    )
    p.add_argument(
        "--bootstrap",
        type=integer_in(20, 10_000, "a number of resamples", "resamples"),
        default=200,
        metavar="B",
        help="block-bootstrap resamples for the lag's sd (default 200)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the bootstrap (default 0)")
    add_jobs_option(p, "frames whose N-wire dots are detected at once (--signal nwire)")
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="lag.json",
        help="result (uscal.lag/1 JSON)",
    )
    p.add_argument(
        "--report",
        type=Path,
        metavar="DIR",
        help="write the cost curve and the aligned signals as PNG into DIR",
    )
    add_external_data_option(p)
    p.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and outputs of ``run``, checked before the work (uscal._files)."""
    return Paths(
        inputs=(args.video, args.tracker, args.config),
        files=(args.output,),
        folders=(args.report,),
    )


def lag_options(args: argparse.Namespace) -> Any:
    """The :class:`~uscal.calib.temporal.lag.LagOptions` of the command's flags."""
    from uscal.calib.temporal.lag import LagOptions

    return LagOptions(
        probe_transform=args.probe_transform,
        signal=args.signal,
        roi_px=tuple(args.roi) if args.roi is not None else None,
        background=args.background,
        max_lag_s=args.max_lag,
        metric=args.metric,
        n_bootstrap=args.bootstrap,
        seed=args.seed,
        n_jobs=args.jobs,
    )


def run(args: argparse.Namespace) -> int:
    """Run the temporal calibration and write ``lag.json``."""
    import logging

    from uscal._commands._capture import sequence_reader
    from uscal._errors import InputError
    from uscal._files import final_path, write_json
    from uscal.calib.temporal.lag import temporal_calibration
    from uscal.calib.temporal.report import write_temporal_report

    read_sequence = sequence_reader(args)

    log = logging.getLogger("uscal.temporal")
    if not args.max_lag > 0:
        raise InputError(f"--max-lag must be > 0, got {args.max_lag}")
    if args.roi is not None:
        u0, v0, u1, v1 = args.roi
        if not (u0 < u1 and v0 < v1):
            raise InputError(f"--roi must have U_MIN < U_MAX and V_MIN < V_MAX, got {args.roi}")
    phantom = segmentation = None
    if args.signal == "nwire":
        if args.config is None:
            raise InputError("--signal nwire needs --config PLUSCONFIG.xml (phantom, Segmentation)")
        from uscal.calib.nwire.config import read_calibration_config

        config = read_calibration_config(args.config)
        phantom, segmentation = config.phantom, config.segmentation
    video = read_sequence(args.video)
    tracker = None
    if args.tracker is not None:
        if is_table(args.tracker):
            raise InputError(
                f"{args.tracker}: a tracker table needs its columns named; convert it first "
                f"(uscal convert {args.tracker.name} tracker.igs.mha --quaternion-columns ... "
                "--quaternion-order ...) and give the .igs.mha"
            )
        tracker = read_sequence(args.tracker)
    result = temporal_calibration(
        video, tracker, lag_options(args), phantom=phantom, segmentation=segmentation
    )
    if args.report is not None:
        for path in write_temporal_report(result, args.report):
            log.info("wrote %s", final_path(path))
    write_json(args.output, result.to_dict())
    print(
        f"tracker lag {1e3 * result.tracker_lag_s:.2f} ms (sd {1e3 * result.sd_s:.2f} ms), "
        f"polarity {result.polarity:+d}, {result.metric}, r = {result.correlation:.4f}, "
        f"residual {result.residual_rms_mm:.3f} mm RMS over {result.n_samples} frames"
    )
    print(f"wrote {args.output}")
    return 0
