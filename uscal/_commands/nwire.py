"""``uscal nwire CAPTURE --config XML -o result.json``: N-wire ImageToProbe calibration."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from uscal._commands._capture import add_external_data_option, add_speed_options
from uscal._commands._types import integer_in, number_in, speed_of_sound
from uscal._files import Paths

if TYPE_CHECKING:
    from uscal.calib.nwire.options import NWireOptions

ORDER = 30
NAME = "nwire"
HELP = "calibrate ImageToProbe from a tracked N-wire phantom capture"

logger = logging.getLogger(__name__)

MAX_BOOTSTRAP = 2000
"""Most --bootstrap resamples (each one re-fits the whole capture)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Detect the N-wire dots in every frame, compute ImageToProbe (default: the "
            "in-plane reprojection of every wire minimised over rotation, translation and "
            "pixel spacing by generalised least squares with one pose error per frame, seeded "
            "by PLUS's affine fit) and report PRE3D (as PLUS) and the 2D reprojection error "
            "over all segmented frames and over the frames used."
        ),
    )
    parser.add_argument("capture", type=Path, help="tracked capture (.igs.mha / .mha / .igs.nrrd)")
    parser.add_argument(
        "--config",
        type=Path,
        required=True,
        metavar="XML",
        help="PLUS device-set config: PhantomDefinition, PhantomToReference, Segmentation",
    )
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="JSON",
        help="result file (schema uscal.nwire/1)",
    )
    parser.add_argument("--report", type=Path, metavar="DIR", help="write an HTML report here")
    parser.add_argument(
        "--plus-xml",
        type=Path,
        metavar="OUT",
        help="write the PLUS config with the new ImageToProbe in CoordinateDefinitions",
    )
    parser.add_argument(
        "--method",
        choices=("nonlinear", "linear", "besl"),
        default="nonlinear",
        help="nonlinear (default): all-wire 2D refinement; linear: PLUS's affine fit; "
        "besl: rigid Besl/Horn fit of the middle-wire points",
    )
    parser.add_argument(
        "--validation", type=Path, metavar="CAPTURE2", help="independent capture to evaluate on"
    )
    parser.add_argument(
        "--cross-validate",
        type=integer_in(2, 100, "a number of blocks", "blocks"),
        metavar="K",
        help="K-fold cross-validation over contiguous time blocks",
    )
    parser.add_argument(
        "--estimate-lag",
        action="store_true",
        help="also estimate the tracker lag (the sweep must move back and forth)",
    )
    parser.add_argument(
        "--tracker-lag",
        type=number_in(-5.0, 5.0, unit="s"),
        default=0.0,
        metavar="S",
        help="known tracker lag in s (start value with --estimate-lag; default 0)",
    )
    parser.add_argument(
        "--phantom-correction",
        choices=("auto", "on", "off"),
        default=None,
        help="a small rigid correction of PhantomToReference (nonlinear method): auto fits "
        "with and without it and keeps it only when it predicts held-out contiguous blocks "
        "better on both 2D and PRE3D; on: always; off: never (default: "
        "uscal.calib.nwire.calibrate.DEFAULT_PHANTOM_CORRECTION, "
        "chosen by benchmarks/bench_estimators.py)",
    )
    parser.add_argument(
        "--refine-phantom",
        action="store_true",
        help="the same as --phantom-correction on",
    )
    parser.add_argument("--isotropic", action="store_true", help="one pixel spacing for u and v")
    parser.add_argument(
        "--noise-model",
        choices=("rigid", "pose", "frame", "independent"),
        default=None,
        help="residual model of the nonlinear fit: generalised least squares with one random "
        "rigid pose error per frame (rigid, the default), a per-frame 3D translation (pose, "
        "the default with --estimate-lag) or in-plane shift (frame), or every residual alike "
        "(independent: plain least squares, the default before uscal chose by held-out and "
        "simulated evidence)",
    )
    parser.add_argument(
        "--speed-of-sound",
        type=speed_of_sound,
        default=1540.0,
        metavar="M_PER_S",
        help="speed of sound in the phantom's medium (e.g. 1480 in water at 20 C; default 1540)",
    )
    parser.add_argument(
        "--scanner-speed-of-sound",
        type=speed_of_sound,
        default=1540.0,
        metavar="M_PER_S",
        help="speed of sound the scanner assumes (default 1540)",
    )
    parser.add_argument(
        "--tracker-rms",
        type=number_in(0.0, 10.0, unit="mm"),
        nargs=2,
        metavar=("PROBE_MM", "REFERENCE_MM"),
        help="the tracker's per-tool marker-fit RMS, added to the uncertainty as a pose "
        "error of each tool (4-marker passive layout, constant over the capture)",
    )
    parser.add_argument(
        "--bootstrap",
        type=integer_in(20, MAX_BOOTSTRAP, "a number of resamples", "resamples"),
        default=0,
        metavar="N",
        help="also re-fit N moving-block bootstrap resamples over time: checks the "
        "covariance and gives the calibration reproducibility (CR); nonlinear method only",
    )
    add_speed_options(parser)
    add_external_data_option(parser)
    parser.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and outputs of ``run``, checked before the work (uscal._files)."""
    return Paths(
        inputs=(args.capture, args.config, args.validation),
        files=(args.output, args.plus_xml),
        folders=(args.report,),
    )


def _line(label: str, metrics) -> list[str]:
    r, p = metrics.reprojection, metrics.pre3d
    return [
        f"{label}: {metrics.segmented} of {metrics.frames} frames segmented, {metrics.used} used",
        f"  2D reprojection: RMS {r.rms_mm:.3f} mm ({r.rms_px:.2f} px), mean {r.mean_mm:.3f} mm;"
        f" per-frame common shift {r.common_shift_rms_mm:.3f} mm RMS, rest {r.rest_rms_mm:.3f} mm",
        f"  PRE3D: {p.mean_mm:.3f} +- {p.std_mm:.3f} mm (lowest 95%), untrimmed "
        f"{p.mean_untrimmed_mm:.3f} mm; along wire {p.along_wire_rms_mm:.3f} mm RMS, "
        f"across {p.across_wire_rms_mm:.3f} mm",
    ]


def summary_lines(result) -> list[str]:
    """Text summary of an :class:`NWireCalibration` (what the command prints)."""
    sx, sy = result.spacing_mm_per_px
    lines = [
        f"ImageToProbe ({result.method}"
        + (f", noise model {result.noise_model}" if result.noise_model else "")
        + f"): spacing {sx:.5f} x {sy:.5f} mm/px"
        + (f", tracker lag {result.tracker_lag_s * 1000:.1f} ms" if result.tracker_lag_s else ""),
    ]
    lines += _refinement_line(result)
    lines += _line("calibration", result.calibration)
    used = result.calibration
    lines.append(
        f"  over used frames: 2D RMS {used.reprojection_used.rms_mm:.3f} mm, "
        f"PRE3D {used.pre3d_used.mean_mm:.3f} mm"
    )
    if result.validation is not None:
        lines += _line("validation", result.validation)
    cv = result.cross_validation
    if cv is not None:
        lines.append(
            f"cross-validation ({cv['blocks']} contiguous blocks, held out"
            + ("; correction decided in each training fold" if cv.get("nested") else "")
            + "): 2D RMS "
            f"{cv['reprojection2d_mm']['rms']:.3f} mm, PRE3D {cv['pre3d_mm']['mean']:.3f} mm"
        )
    unc = result.uncertainty
    if unc:
        r95 = unc["radius95_mm"]
        lines.append(
            f"uncertainty: 95% radius {r95['centre']:.3f} mm at the image centre, "
            f"{max(r95['corners']):.3f} mm at the worst corner (Probe frame)"
        )
        if unc.get("cr_mm"):
            lines.append(f"  reproducibility (CR, block bootstrap): {_cr_text(unc['cr_mm'])}")
    lines += list(result.notes)
    return lines


def _cr_text(cr_mm: dict) -> str:
    return (
        f"{cr_mm['centre']:.3f} mm at the image centre, {max(cr_mm['corners']):.3f} mm at the "
        f"worst corner, {cr_mm['mean']:.3f} mm mean"
    )


def _check_usable(result, args: argparse.Namespace) -> None:
    """DegenerateDataError unless the fit used frames and its figures are finite."""
    import math

    from uscal._errors import DegenerateDataError

    cal = result.calibration
    if cal.used == 0 or not math.isfinite(cal.reprojection_used.rms_mm):
        lag = (
            f"; --tracker-lag {args.tracker_lag:g} s needs a pose at each image time + lag"
            if args.tracker_lag
            else ""
        )
        raise DegenerateDataError(
            f"{args.capture}: the fit used no frame ({cal.segmented} of {cal.frames} "
            f"segmented{lag}): no result written"
        )
    val = result.validation
    if val is not None and (val.segmented == 0 or not math.isfinite(val.reprojection.rms_mm)):
        lag = args.tracker_lag and f", none with a pose at image time + {args.tracker_lag:g} s"
        raise DegenerateDataError(
            f"{args.validation}: no frame of the validation capture could be evaluated "
            f"({val.segmented} of {val.frames} segmented{lag or ''})"
        )


def _phantom_correction(args: argparse.Namespace) -> str:
    """``--phantom-correction`` mode, with ``--refine-phantom`` as ``on``."""
    from uscal._errors import InputError
    from uscal.calib.nwire.options import DEFAULT_PHANTOM_CORRECTION

    if args.refine_phantom:
        if args.phantom_correction not in (None, "on"):
            raise InputError(
                f"--refine-phantom means --phantom-correction on, not {args.phantom_correction}"
            )
        return "on"
    if args.phantom_correction is None:
        return "off" if args.method != "nonlinear" else DEFAULT_PHANTOM_CORRECTION
    return args.phantom_correction


def _refinement_line(result) -> list[str]:
    """One line on the PhantomToReference correction: which fit was kept and why."""
    if not result.refinement:
        return []
    d = result.refinement["phantom_correction"]
    if d["mode"] != "auto":
        return [f"phantom correction {d['mode']}: {d['reason']}"]
    return [f"phantom correction auto: kept the {d['kept']} fit: {d['reason']}"]


def nwire_options(args: argparse.Namespace, config) -> NWireOptions:
    """The :class:`~uscal.calib.nwire.options.NWireOptions` of ``uscal nwire``'s flags.

    ``config`` (a :class:`~uscal.calib.nwire.config.CalibrationConfig`) gives the
    segmentation parameters and the stated PhantomToReference error.
    """
    from uscal.calib.nwire.options import NWireOptions

    return NWireOptions(
        method=args.method,
        segmentation=config.segmentation,
        isotropic=args.isotropic,
        estimate_lag=args.estimate_lag,
        refine_phantom=_phantom_correction(args),
        phantom_to_reference_error_mm=config.phantom_to_reference_error_mm,
        tracker_lag_s=args.tracker_lag,
        noise_model=args.noise_model,
        speed_of_sound_m_per_s=args.speed_of_sound,
        scanner_speed_of_sound_m_per_s=args.scanner_speed_of_sound,
        cross_validate=args.cross_validate,
    )


def run(args: argparse.Namespace) -> int:
    result, config, sequence, validation = calibrate_from_args(args)
    write_outputs(args, result, config, sequence, validation)
    return 0


def calibrate_from_args(args: argparse.Namespace) -> tuple:
    """Read the inputs and calibrate as the options say: (result, config, sequence, validation).

    Also the pipeline of ``uscal live`` on its received capture, so that both give
    the same result.
    """
    import dataclasses

    from uscal._commands._capture import detect_streamed, start_reading
    from uscal._errors import InputError

    if args.bootstrap and args.method != "nonlinear":
        raise InputError(
            f"--bootstrap re-fits the nonlinear method only, not --method {args.method}"
        )
    if args.low_memory and args.report is not None:
        raise InputError("--report shows the frames: it cannot be used with --low-memory")
    # read on a background thread from here on: it overlaps the imports and the config;
    # the dots are found as the frames are inflated (uscal.calib.nwire.capture_stream)
    with start_reading(args.capture, args) as stream:
        from uscal.calib.nwire.config import read_calibration_config

        # the config's import loads the whole N-wire package (the fit and the uncertainty
        # too) while the first frames are inflated
        config = read_calibration_config(args.config)
        streamed = detect_streamed(stream, config, args)
    from uscal.calib.nwire.calibrate import calibrate_nwire

    sequence, found, image_size = streamed.sequence, streamed.detection.frames, streamed.image_size
    del streamed
    if args.report is None and sequence.images is not None:
        # the fit needs the dots, not the pixels: free them before it runs
        sequence = dataclasses.replace(sequence, images=None)
    validation = validation_found = None
    if args.validation is not None:
        checked = detect_streamed(start_reading(args.validation, args), config, args)
        validation, validation_found = checked.sequence, checked.detection.frames
    result = calibrate_nwire(
        sequence,
        config.phantom,
        config.phantom_to_reference,
        nwire_options(args, config),
        fiducials=found,
        validation=validation,
        validation_fiducials=validation_found,
    )
    if result.image_size is None:  # --low-memory: the frames were not kept, their size was
        result = dataclasses.replace(result, image_size=image_size)
    from uscal.calib.nwire.uncertainty import add_uncertainty, default_tools

    result = add_uncertainty(
        result,
        phantom_to_reference_error_mm=config.phantom_to_reference_error_mm,
        tools=default_tools(*args.tracker_rms) if args.tracker_rms else (),
        n_bootstrap=args.bootstrap,
    )
    _check_usable(result, args)
    return result, config, sequence, validation


def write_outputs(args: argparse.Namespace, result, config, sequence, validation) -> None:
    """Write the result JSON (and the report, the PLUS config) and print the summary."""
    from uscal._files import write_json

    # all three are committed together when the run succeeds (uscal._files)
    if args.report is not None:
        from uscal.calib.nwire.report import write_report

        write_report(result, args.report, images=sequence.images, title=args.capture.name)
    if args.plus_xml is not None:
        from uscal.calib.nwire.plus_export import write_plus_config

        write_plus_config(result, config, args.plus_xml)
    write_json(args.output, {**result.to_dict(), "tracker": tracker_summary(sequence, validation)})
    for line in summary_lines(result):
        print(line)
    print(f"wrote {args.output}")


def tracker_summary(sequence, validation=None) -> dict:
    """The largest rotation defect per tool as read (projected to the nearest rotation).

    Real trackers write rotations orthonormal only to about 5e-4 (DESIGN.md,
    "Tracker rotations"); the result says how far this capture's were.
    """
    out = {"max_rotation_defect": sequence.largest_rotation_defects()}
    if validation is not None:
        out["validation_max_rotation_defect"] = validation.largest_rotation_defects()
    return out
