"""``uscal register-phantom``: PhantomToReference from stylus touches of the landmarks."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uscal._commands._types import number_in
from uscal._files import Paths

if TYPE_CHECKING:
    from uscal.calib.stylus.io import StylusCalibrationFile
    from uscal.calib.stylus.phantom_registration import PhantomRegistration, RegistrationOptions
    from uscal.phantoms.model import PhantomDefinition

ORDER = 26
NAME = "register-phantom"
HELP = "register the phantom to the reference from landmark touches (PhantomToReference)"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``register-phantom`` subcommand."""
    from uscal._commands._capture import add_stylus_recording_arguments, add_tracker_table_options
    from uscal.calib.stylus._placement import DEFAULT_PLACEMENT, PLACEMENT_METHODS

    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Landmark registration: record while touching the phantom's landmark divots with "
            "the calibrated stylus, in any order; at each divot rest the tip for 2-4 s while "
            "swinging the shaft. The touches are found automatically (tip still within 1.5 mm "
            "for >= 1 s while a point 10 cm up the shaft moves > 30 mm, as PLUS), matched to "
            "the phantom's landmarks by their geometry, and registered (Horn). Needs at least "
            "4 non-coplanar landmarks. Writes PhantomToReference with its Error (mean landmark "
            "residual), the residual per landmark, a warning for a touch of the wrong divot, "
            "and the expected error at the N-wires. The stylus tip comes from "
            "--stylus-calibration, else from the config's StylusTipToStylus, else from the "
            "touches' swings. A given tip is compared with the touches' own tip by the "
            "leave-one-landmark-out error of the registration (never by how well either fits "
            "the swings): the touches' tip is kept only when it predicts left-out landmarks at "
            "least 20% better; both are reported."
        ),
    )
    add_stylus_recording_arguments(p)
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--config",
        type=Path,
        metavar="CONFIG.xml",
        help="PLUS device-set config with the PhantomDefinition (landmarks)",
    )
    source.add_argument(
        "--phantom", metavar="NAME", help="a built-in phantom: fcal-2.0 or fcal-3.1"
    )
    p.add_argument(
        "--stylus-calibration",
        type=Path,
        metavar="stylus.json",
        help="stylus tip from uscal pivot (JSON) or a PLUS XML with StylusTipToStylus",
    )
    p.add_argument(
        "--no-refine-tip",
        action="store_true",
        help="keep the given stylus tip whatever the held-out comparison says "
        "(the touches' own tip is still reported)",
    )
    p.add_argument(
        "--landmark-placement",
        choices=PLACEMENT_METHODS,
        default=DEFAULT_PLACEMENT,
        help="where a touch puts its landmark: the pivot point of the whole touch, the tip "
        "mean over its steadiest 1 s, or a robust (biweight) blend "
        f"(default {DEFAULT_PLACEMENT}: the lowest error on simulated recordings)",
    )
    p.add_argument(
        "--keep-outliers",
        action="store_true",
        help="keep a landmark flagged as a wrong-divot touch in the fit",
    )
    p.add_argument(
        "--fle-mm",
        type=number_in(0.0, 10.0, unit="mm"),
        metavar="MM",
        help="known fiducial localisation error for the expected TRE "
        "(default: estimated from the residuals)",
    )
    p.add_argument(
        "--tip-box-mm",
        type=number_in(0.0, 100.0, unit="mm", low_open=True),
        default=1.5,
        metavar="MM",
        help="the resting tip stays within a box of this diagonal (default 1.5)",
    )
    p.add_argument(
        "--min-dwell-s",
        type=number_in(0.0, 60.0, unit="s", low_open=True),
        default=1.0,
        metavar="S",
        help="shortest rest in a divot (default 1)",
    )
    p.add_argument(
        "--shaft-motion-mm",
        type=number_in(0.0, 1000.0, unit="mm", low_open=True),
        default=30.0,
        metavar="MM",
        help="a point 10 cm up the shaft moves at least this much (default 30)",
    )
    p.add_argument(
        "--min-landmark-distance-mm",
        type=number_in(0.0, 1000.0, unit="mm", low_open=True),
        default=15.0,
        metavar="MM",
        help="landmarks are at least this far apart (default 15)",
    )
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="phantom.json",
        help="write the registration (uscal.phantom_registration/1 JSON) here",
    )
    p.add_argument(
        "--plus-xml",
        type=Path,
        metavar="OUT.xml",
        help="also write a PLUS config with the new PhantomToReference (the input "
        "config copied, or the phantom definition), for uscal nwire --config",
    )
    add_tracker_table_options(p)
    p.set_defaults(run=run, paths=paths, transform_name="StylusToReference")


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and outputs of ``run``, checked before the work (uscal._files)."""
    return Paths(
        inputs=(args.recording, args.config, args.stylus_calibration),
        files=(args.output, args.plus_xml),
    )


def _tip_from_config(config: Path, stylus: str) -> tuple[object | None, str | None]:
    """The config's ``<stylus>Tip`` <-> ``<stylus>`` transform, if it has one."""
    from uscal._readers import read_xml
    from uscal.calib.stylus.io import read_stylus_calibration

    frames = {(f"{stylus}Tip", stylus), (stylus, f"{stylus}Tip")}
    root = read_xml(config)  # already read once as the phantom definition
    for item in root.iter("Transform"):
        if (item.get("From"), item.get("To")) in frames:
            return read_stylus_calibration(config, stylus=stylus), str(config)
    return None, None


def registration_options(args: argparse.Namespace) -> RegistrationOptions:
    """The :class:`~uscal.calib.stylus.phantom_registration.RegistrationOptions` of the flags."""
    from uscal.calib.stylus.landmarks import DetectionParameters
    from uscal.calib.stylus.phantom_registration import RegistrationOptions

    params = DetectionParameters(
        detection_time_s=args.min_dwell_s,
        tip_box_mm=args.tip_box_mm,
        shaft_motion_mm=args.shaft_motion_mm,
        min_landmark_distance_mm=args.min_landmark_distance_mm,
    )
    return RegistrationOptions(
        refine_tip=not args.no_refine_tip,
        placement=args.landmark_placement,
        detection=params,
        fle_mm=args.fle_mm,
        reject_outliers=not args.keep_outliers,
    )


def _phantom(args: argparse.Namespace) -> tuple[PhantomDefinition, str]:
    """The phantom definition (from the config or built in) and how the result names it."""
    if args.config is not None:
        from uscal.phantoms.plus_xml import read_phantom_definition

        return read_phantom_definition(args.config), str(args.config)
    from uscal.phantoms.builtin import builtin_phantom

    return builtin_phantom(args.phantom).definition, args.phantom


def _stylus_calibration(
    args: argparse.Namespace,
) -> tuple[StylusCalibrationFile | None, str | None]:
    """The given stylus calibration (from --stylus-calibration, else the config) and its file."""
    from uscal._errors import InputError
    from uscal.calib.stylus.io import read_stylus_calibration

    calibration, tip_file = None, None
    if args.stylus_calibration is not None:
        calibration = read_stylus_calibration(args.stylus_calibration, stylus=args.stylus)
        tip_file = str(args.stylus_calibration)
    elif args.config is not None:
        calibration, tip_file = _tip_from_config(args.config, args.stylus)
    if calibration is None and args.no_refine_tip:
        raise InputError("--no-refine-tip needs a stylus calibration (--stylus-calibration)")
    return calibration, tip_file


def _write_plus_xml(
    args: argparse.Namespace,
    result: PhantomRegistration,
    calibration: StylusCalibrationFile | None,
    phantom: Any,
) -> None:
    """The PLUS config with the new PhantomToReference and the stylus tip used."""
    from uscal.calib.stylus.io import StylusTipTransform, write_registration_plus_xml
    from uscal.calib.stylus.pivot import stylus_tip_to_stylus

    tip_error = None
    if result.tip_source == "given" and calibration is not None:
        tip_error = calibration.error_mm
    elif result.touches:
        import numpy as np

        tip_error = float(np.mean([t.residual_rms_mm for t in result.touches]))
    write_registration_plus_xml(
        args.plus_xml,
        result.phantom_to_reference,
        result.registration.fre_mean_mm,
        config=args.config,
        phantom=phantom if args.config is None else None,
        stylus_tip=StylusTipTransform(stylus_tip_to_stylus(result.tip_mm), tip_error),
        stylus=args.stylus,
        reference=args.reference,
    )


def run(args: argparse.Namespace) -> int:
    """Detect the touches, register, write the JSON (and the PLUS config)."""
    import logging

    from uscal._commands._capture import load_stylus_poses
    from uscal._files import write_json
    from uscal.calib.stylus.phantom_registration import register_phantom
    from uscal.trackers.interpolate import check_increasing

    log = logging.getLogger("uscal.register_phantom")
    options = registration_options(args)
    phantom, phantom_label = _phantom(args)
    calibration, tip_file = _stylus_calibration(args)
    sequence, poses, valid = load_stylus_poses(args)
    # touches are found by their duration: the times must be usable
    check_increasing(sequence.timestamps_s, name=f"{args.recording}: timestamps")
    result = register_phantom(
        poses,
        valid,
        sequence.timestamps_s,
        phantom,
        tip_mm=None if calibration is None else calibration.tip_mm,
        tip_sd_mm=None if calibration is None else calibration.tip_sd_mm,
        options=options,
    )
    data = result.to_dict()
    data["stylus"]["calibration_file"] = tip_file
    data.update(
        {
            "recording": str(args.recording),
            "phantom": phantom_label,
            "stylus_frame": args.stylus,
            "reference_frame": args.reference,
        }
    )
    if args.plus_xml is not None:
        _write_plus_xml(args, result, calibration, phantom)
    write_json(args.output, data)
    reg = result.registration
    print(
        f"{len(result.touches)} touches, {int(reg.used.sum())} landmarks used, FRE "
        f"{reg.fre_mean_mm:.3f} mm mean ({reg.fre_max_mm:.3f} max), expected TRE at the "
        f"N-wires <= {reg.tre_max_mm:.3f} mm"
    )
    print(f"stylus tip: {result.decision.reason}")
    log.info("wrote %s", args.output)
    return 0
