"""``uscal demo``: simulate a capture, calibrate it, check the result against the truth."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from uscal._commands.simulate import (
    add_phantom_option,
    add_simulation_options,
    phantom_input,
    simulate_from_args,
)
from uscal._files import Paths

ORDER = 1
NAME = "demo"
HELP = "simulate an N-wire capture, calibrate it and check the result against the truth"

MEAN_BOUND_MM = 0.04
"""Mean mapped-point error vs truth the demo expects: the default estimator's target on
simulations (0.1-0.2 mm marker noise, 80-150 frames; ``benchmarks/bench_estimators.py``)."""

MAX_BOUND_MM = 0.3
"""Max mapped-point error vs truth over the image the demo expects."""

DEMO_FRAMES = 150
"""Frames of the demo capture (PLUS's fCal acquires 140 calibration images)."""

DEMO_NOISE_MM = 0.1
"""Tracker noise per marker of the demo capture, 3D RMS mm (Polaris Vega-like)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "The main job end to end on a simulated capture (no data needed): simulate a "
            "tracked freehand sweep over an fCal phantom with known truth (uscal simulate "
            "nwire), calibrate it as `uscal nwire` does, validate the result against the truth "
            "(uscal validate --truth) and write an HTML report. Writes into DIR: "
            "capture.igs.mha, config.xml, truth.json, result.json, validation.json, report/."
        ),
    )
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        default=Path("demo-output"),
        metavar="DIR",
        help="output folder (default demo-output)",
    )
    add_phantom_option(parser)
    # enough frames for the accuracy target at a Polaris-like noise
    # (benchmarks/bench_simulated_accuracy.py)
    add_simulation_options(parser, frames=DEMO_FRAMES, tracker_noise_mm=DEMO_NOISE_MM)
    parser.add_argument("--no-report", action="store_true", help="skip the HTML report")
    parser.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and the output folder of ``run``, checked before the work (uscal._files)."""
    return Paths(inputs=(args.chain_from, phantom_input(args.phantom)), folders=(args.output,))


def run(args: argparse.Namespace) -> int:
    from uscal._files import final_path, write_json
    from uscal.calib.nwire.calibrate import calibrate_nwire
    from uscal.calib.nwire.config import read_calibration_config
    from uscal.calib.nwire.options import NWireOptions
    from uscal.calib.validation import read_truth_json, validate_against_truth
    from uscal.trackers.io import read_sequence

    start = time.perf_counter()
    out: Path = args.output
    capture, files = simulate_from_args(args, out)
    t_sim = time.perf_counter() - start
    # every file lands in DIR together when the run succeeds (uscal._files); until then
    # the capture and config are read back from the staging folder, as a user would:
    # uscal nwire capture.igs.mha --config config.xml
    config = read_calibration_config(files.config)
    sequence = read_sequence(files.capture)
    result = calibrate_nwire(
        sequence,
        config.phantom,
        config.phantom_to_reference,
        NWireOptions(
            segmentation=config.segmentation,
            tracker_lag_s=0.0,
            speed_of_sound_m_per_s=args.speed_of_sound,
        ),
    )
    result_path = out / "result.json"
    write_json(result_path, result.to_dict())
    t_cal = time.perf_counter() - start - t_sim
    truth = read_truth_json(files.truth)
    check = validate_against_truth(
        result.image_to_probe,
        truth.image_to_probe,
        truth.image_size,
        tracker_lag_s=result.tracker_lag_s,
        true_tracker_lag_s=truth.tracker_lag_s,
    )
    validation_path = out / "validation.json"
    write_json(
        validation_path,
        {
            "schema": "uscal.validation/1",
            "mode": "truth",
            "result": str(result_path),
            **check.to_dict(),
        },
    )
    report_path = None
    if not args.no_report:
        from uscal.calib.nwire.report import write_report

        report_path = write_report(
            result, out / "report", images=sequence.images, title="uscal demo (simulated)"
        )
    for line in _summary(args, capture.geometry, result, check, (t_sim, t_cal)):
        print(line)
    for path in (files.capture, files.config, files.truth, result_path, validation_path):
        print(f"wrote {final_path(path)}")
    if report_path is not None:
        print(f"wrote {final_path(report_path)}")
    return 0


def _summary(
    args: argparse.Namespace, g: Any, result: Any, check: Any, times_s: tuple[float, float]
) -> list[str]:
    """What the demo prints: the capture, the figures, the error against the truth."""
    t_sim, t_cal = times_s
    cal = result.calibration
    sx, sy = g.spacing_mm_per_px
    ex, ey = result.spacing_mm_per_px
    within = check.mapped_mean_mm <= MEAN_BOUND_MM and check.mapped_max_mm <= MAX_BOUND_MM
    w, h = g.image_size_px
    return [
        f"uscal demo: simulated {args.phantom} capture, {g.n_frames} frames of {w}x{h} px "
        f"(seed {args.seed}, tracker noise {', '.join(f'{n:g}' for n in args.tracker_noise_mm)}"
        f" mm per marker), {t_sim:.1f} s",
        f"  frames segmented: {cal.segmented} of {cal.frames} ({cal.used} used by the solver)",
        f"  2D reprojection RMS: {cal.reprojection.rms_mm:.3f} mm "
        f"({cal.reprojection.rms_px:.2f} px)",
        f"  PRE3D: {cal.pre3d.mean_mm:.3f} +- {cal.pre3d.std_mm:.3f} mm",
        f"  spacing: {ex:.5f} x {ey:.5f} mm/px (true {sx:.5f} x {sy:.5f}); "
        f"calibration {t_cal:.1f} s",
        f"  error vs truth over the image: mean {check.mapped_mean_mm:.3f} mm, "
        f"95% {check.mapped_p95_mm:.3f} mm, max {check.mapped_max_mm:.3f} mm; "
        f"rotation {check.rotation_error_deg:.3f} deg",
        f"  {'within' if within else 'OUTSIDE'} the accuracy target "
        f"(mean <= {MEAN_BOUND_MM} mm, max <= {MAX_BOUND_MM} mm)",
    ]
