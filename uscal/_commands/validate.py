"""``uscal validate RESULT.json``: check a calibration against truth, a capture or known points."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from uscal._commands._capture import add_external_data_option
from uscal._commands._types import number_in
from uscal._files import Paths

ORDER = 40
NAME = "validate"
HELP = "check a calibration against ground truth, an independent capture or known points"

SCHEMA = "uscal.validation/1"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Check an ImageToProbe (a uscal.nwire/1 result) in one of three ways: "
            "--truth: error of mapped image points over a 9x9 grid of pixel centres against a "
            "simulator's truth.json, with rotation, translation and spacing errors; "
            "--capture with --config: PRE3D and 2D reprojection on an independent capture; "
            "--points: point reconstruction accuracy from image points with their tracked "
            "ProbeToReference and known positions in Reference. With --tolerance-mm, print "
            "PASS or FAIL and exit 0 or 1."
        ),
    )
    parser.add_argument("result", type=Path, help="calibration result (uscal.nwire/1 JSON)")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--truth", type=Path, metavar="TRUTH_JSON", help="simulator truth.json")
    mode.add_argument("--capture", type=Path, metavar="CAPTURE", help="independent capture")
    mode.add_argument(
        "--points",
        type=Path,
        metavar="CSV",
        help="CSV: u_px, v_px, x_mm, y_mm, z_mm (Reference) and ProbeToReference as "
        "m00..m23 or tx_mm, ty_mm, tz_mm, qw, qx, qy, qz",
    )
    parser.add_argument(
        "--config",
        type=Path,
        metavar="XML",
        help="PLUS config for --capture (PhantomDefinition, PhantomToReference, Segmentation)",
    )
    parser.add_argument("--json", action="store_true", help=f"print JSON (schema {SCHEMA})")
    parser.add_argument(
        "--tolerance-mm",
        type=number_in(0.0, 1000.0, unit="mm", low_open=True),
        metavar="T",
        help="PASS if the checked statistic is <= T mm (exit 0), else FAIL (exit 1)",
    )
    parser.add_argument(
        "--statistic",
        choices=("mean", "max"),
        default="mean",
        help="what --tolerance-mm checks: the mean (default) or the max of the mapped-point "
        "error (--truth), PRE3D (--capture) or PRA (--points)",
    )
    add_external_data_option(parser)
    parser.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """The files ``run`` reads (it writes none)."""
    return Paths(inputs=(args.result, args.truth, args.capture, args.points, args.config))


def _truth(args: argparse.Namespace, chain: Any) -> tuple[dict[str, Any], list[str], dict]:
    from uscal.calib.validation import read_truth_json, validate_against_truth

    truth = read_truth_json(args.truth)
    chain.check_image_size(truth.image_size, f"the images of {args.truth}")
    result = validate_against_truth(
        chain.image_to_probe,
        truth.image_to_probe,
        truth.image_size,
        tracker_lag_s=chain.tracker_lag_s,
        true_tracker_lag_s=truth.tracker_lag_s,
    )
    w, h = result.image_size
    sx, sy = result.spacing_error_percent
    lines = [
        f"against truth ({args.truth}): mapped image points over a 9x9 grid of {w}x{h} px: "
        f"mean {result.mapped_mean_mm:.3f} mm, 95th percentile {result.mapped_p95_mm:.3f} mm, "
        f"max {result.mapped_max_mm:.3f} mm",
        f"  rotation {result.rotation_error_deg:.3f} deg, translation "
        f"{result.translation_error_mm:.3f} mm, spacing {sx:+.3f} % (u) {sy:+.3f} % (v), "
        f"lag error {1000 * (result.tracker_lag_error_s or 0.0):+.2f} ms",
    ]
    stats = {"mean": result.mapped_mean_mm, "max": result.mapped_max_mm}
    return result.to_dict(), lines, {"what": "mapped-point error", **stats}


def _capture(args: argparse.Namespace, chain: Any) -> tuple[dict[str, Any], list[str], dict]:
    from uscal._commands._capture import sequence_reader
    from uscal._errors import InputError
    from uscal.calib.nwire.config import read_calibration_config
    from uscal.calib.validation import validate_on_sequence

    read_sequence = sequence_reader(args)

    if args.config is None:
        raise InputError("--capture needs --config (the PLUS config of the phantom)")
    config = read_calibration_config(args.config)
    sequence = read_sequence(args.capture)
    if sequence.image_size is not None:
        chain.check_image_size(sequence.image_size, f"the images of {args.capture}")
    result = validate_on_sequence(
        chain.image_to_probe,
        sequence,
        config.phantom,
        config.phantom_to_reference,
        segmentation=config.segmentation,
        tracker_lag_s=chain.tracker_lag_s,
    )
    m = result.metrics
    if m.segmented == 0:
        raise InputError(f"{args.capture}: no frame segmented, nothing to validate on")
    p, r = m.pre3d, m.reprojection
    lines = [
        f"on {args.capture}: {m.segmented} of {m.frames} frames segmented",
        f"  PRE3D: {p.mean_mm:.3f} +- {p.std_mm:.3f} mm (lowest 95%), untrimmed "
        f"{p.mean_untrimmed_mm:.3f} mm, max {p.max_mm:.3f} mm",
        f"  2D reprojection: RMS {r.rms_mm:.3f} mm ({r.rms_px:.2f} px), mean {r.mean_mm:.3f} mm",
    ]
    stats = {"what": "PRE3D", "mean": p.mean_mm, "max": p.max_mm}
    return result.to_dict(), lines, stats


def _points(args: argparse.Namespace, chain: Any) -> tuple[dict[str, Any], list[str], dict]:
    from uscal.calib.validation import read_validation_points, validate_points

    points_px, p2r, reference = read_validation_points(args.points)
    result = validate_points(chain.image_to_probe, points_px, p2r, reference)
    d = result.to_dict()
    pra = d["pra_mm"]
    lines = [
        f"point reconstruction accuracy on {args.points} ({result.n} points): "
        f"mean {pra['mean']:.3f} +- {pra['sd']:.3f} mm, median {pra['median']:.3f} mm, "
        f"max {pra['max']:.3f} mm",
    ]
    return d, lines, {"what": "PRA", "mean": pra["mean"], "max": pra["max"]}


def run(args: argparse.Namespace) -> int:
    from uscal._files import json_text
    from uscal.calib.nwire.result_io import read_calibration_json

    chain = read_calibration_json(args.result)
    if args.truth is not None:
        mode, (body, lines, stats) = "truth", _truth(args, chain)
    elif args.capture is not None:
        mode, (body, lines, stats) = "capture", _capture(args, chain)
    else:
        mode, (body, lines, stats) = "points", _points(args, chain)
    verdict = None
    if args.tolerance_mm is not None:
        value = float(stats[args.statistic])
        passed = value <= args.tolerance_mm
        verdict = {
            "tolerance_mm": args.tolerance_mm,
            "statistic": f"{args.statistic} {stats['what']}",
            "value_mm": value,
            "pass": passed,
        }
        sign = "<=" if passed else ">"
        lines.append(
            f"{'PASS' if passed else 'FAIL'}: {args.statistic} {stats['what']} {value:.3f} mm "
            f"{sign} {args.tolerance_mm:g} mm"
        )
    if args.json:
        out = {"schema": SCHEMA, "mode": mode, "result": str(args.result), **body}
        out["check"] = verdict
        sys.stdout.write(json_text(out, name="validation"))
    else:
        for line in lines:
            print(line)
    if verdict is not None and not verdict["pass"]:
        return 1
    return 0
