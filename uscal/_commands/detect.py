"""``uscal detect CAPTURE --config XML -o dots.json``: N-fiducial detection only."""

from __future__ import annotations

import argparse
import re
from collections import Counter
from pathlib import Path

from uscal._commands._capture import add_external_data_option, add_speed_options
from uscal._files import Paths

ORDER = 29
NAME = "detect"
HELP = "find and label the N-wire dots of every frame (no tracking needed)"

TOP_REASONS = 5
"""Failure reasons printed (the most frequent first)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Detect the N-wire dots in every frame of a capture and name each by its wire, "
            "from the PhantomDefinition and Segmentation of a PLUS config (no transform is "
            "needed: a segmentation-only config or a stepper setup will do). The pixel "
            "spacing of the geometric checks is estimated from the capture and compared with "
            "the config's approximate spacing; the one that segments more frames is kept. "
            "Writes uscal.dots/1 JSON."
        ),
    )
    parser.add_argument("capture", type=Path, help="capture with images (.igs.mha / .mha / .nrrd)")
    parser.add_argument(
        "--config",
        type=Path,
        required=True,
        metavar="XML",
        help="PLUS device-set config: PhantomDefinition and Segmentation",
    )
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="JSON",
        help="dots file (schema uscal.dots/1)",
    )
    add_speed_options(parser)
    add_external_data_option(parser)
    parser.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and outputs of ``run``, checked before the work (uscal._files)."""
    return Paths(inputs=(args.capture, args.config), files=(args.output,))


def reason_kind(status: str) -> str:
    """A failure status without its per-frame numbers, to count alike failures together.

    ``"7 candidate dots, need 9"`` -> ``"fewer than 9 candidate dots"``;
    ``"ambiguous labelling (0.18 mm vs 0.19 mm)"`` -> ``"ambiguous labelling"``.
    """
    kind = re.sub(r"\s*\([^)]*\)", "", status)
    kind = re.sub(r"^\d+ candidate dots, need (\d+)$", r"fewer than \1 candidate dots", kind)
    return re.sub(r"^\d+ lines? of 3 dots, need (\d+)$", r"fewer than \1 lines of 3 dots", kind)


def summary_lines(dots: dict) -> list[str]:
    """What the command prints about a ``uscal.dots/1`` document."""
    frames = dots["frames"]
    spacing = dots["spacing"]
    sx, sy = dots["spacing_mm_per_px"]
    lines = [
        f"N-wire dots found and labelled in {dots['segmented']} of {len(frames)} frames",
        f"pixel spacing of the checks: {sx:.4f} x {sy:.4f} mm/px, {spacing['kept']} "
        f"({spacing['reason']}; approximate {spacing['approximate_mm_per_px']:g} mm/px)",
    ]
    labelled = Counter(f["labelled_by"] for f in frames if f["status"] == "ok")
    if labelled:
        lines.append("labelled by: " + ", ".join(f"{how} {n}" for how, n in labelled.most_common()))
    failures = Counter(reason_kind(f["status"]) for f in frames if f["status"] != "ok")
    if failures:
        lines.append("failure reasons (most frequent first):")
        lines += [f"  {n:>5}  {reason}" for reason, n in failures.most_common(TOP_REASONS)]
        rest = sum(failures.values()) - sum(n for _, n in failures.most_common(TOP_REASONS))
        if rest:
            lines.append(f"  {rest:>5}  other reasons")
    return lines


def run(args: argparse.Namespace) -> int:
    from uscal._commands._capture import detect_streamed, start_reading

    # read on a background thread from here on: it overlaps the imports and the config;
    # the dots are found as the frames are inflated (uscal.calib.nwire.capture_stream)
    with start_reading(args.capture, args) as stream:
        from uscal.calib.nwire.config import read_detection_config

        config = read_detection_config(args.config)
        streamed = detect_streamed(stream, config, args)
    from uscal._files import final_path, write_json
    from uscal.calib.nwire.dots_io import dots_to_dict

    sequence, detection, image_size = (
        streamed.sequence,
        streamed.detection,
        streamed.image_size,
    )
    dots = dots_to_dict(
        detection,
        config.phantom.wire_names,
        sequence.timestamps_s,
        capture=str(args.capture),
        image_size=image_size,
        image_valid=sequence.image_valid,
    )
    write_json(args.output, dots)
    for line in summary_lines(dots):
        print(line)
    print(f"wrote {final_path(args.output)}")
    return 0
