"""Shared options of the commands that read a capture: PLUS sequences or tracker tables.

A capture whose name ends with a tracker-table suffix of
:data:`uscal.trackers.formats.SEQUENCE_FORMATS` (``.csv``/``.tsv``/``.txt``/``.tab``) is read
by that entry's reader (:func:`uscal.trackers.tracker_csv.read_tracker_csv`) with the column
options below; anything else as a PLUS sequence file.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uscal._commands._types import number_in


def column_list(count: int) -> Callable[[str], tuple[str, ...]]:
    """argparse type: ``count`` comma-separated column names."""

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(part.strip() for part in text.split(","))
        if len(names) != count or not all(names):
            raise argparse.ArgumentTypeError(
                f"expected {count} comma-separated column names, got {text!r}"
            )
        return names

    parse.__name__ = f"{count} column names"
    return parse


def delimiter(text: str) -> str:
    """argparse type: one column delimiter character (``\\t`` or ``tab`` for a tab)."""
    if text in ("\\t", "tab", "TAB"):
        return "\t"
    if len(text) != 1 or text in '"\r\n' or text.isalnum():
        raise argparse.ArgumentTypeError(
            f"expected one delimiter character such as , ; | or \\t (tab), got {text!r}"
        )
    return text


def add_tracker_table_options(parser: argparse.ArgumentParser) -> None:
    """Options that say how to read a tracker CSV/TSV export."""
    group = parser.add_argument_group(
        "tracker tables (.csv/.tsv)",
        "How to read a tracker export; the rotation form must be named "
        "(--quaternion-columns with --quaternion-order, or --euler-columns with "
        "--euler-convention).",
    )
    group.add_argument(
        "--transform-name",
        default="ProbeToTracker",
        metavar="AToB",
        help="PLUS name of the transform in the rows (default: ProbeToTracker)",
    )
    group.add_argument(
        "--time-column",
        default="timestamp",
        metavar="COL",
        help="column of sample times (default: timestamp)",
    )
    group.add_argument(
        "--no-time-column",
        action="store_true",
        help="the table has no time column: use --frame-rate-hz",
    )
    group.add_argument(
        "--frame-rate-hz",
        type=number_in(0.0, 10000.0, unit="Hz", low_open=True),
        metavar="HZ",
        help="sample rate without a time column",
    )
    group.add_argument(
        "--time-scale",
        type=number_in(0.0, 1e6, low_open=True),
        default=1.0,
        metavar="F",
        help="factor from the time column's unit to seconds (0.001 for ms)",
    )
    group.add_argument(
        "--position-columns",
        type=column_list(3),
        default=("x", "y", "z"),
        metavar="X,Y,Z",
        help="position columns in mm (default: x,y,z)",
    )
    group.add_argument(
        "--quaternion-columns",
        type=column_list(4),
        metavar="A,B,C,D",
        help="quaternion columns, in the order given by --quaternion-order",
    )
    group.add_argument(
        "--quaternion-order", choices=("wxyz", "xyzw"), help="quaternion component order"
    )
    group.add_argument(
        "--euler-columns",
        type=column_list(3),
        metavar="RX,RY,RZ",
        help="columns of the angles about x, y, z (in this order)",
    )
    group.add_argument(
        "--euler-convention",
        choices=("rz_ry_rx", "rx_ry_rz"),
        help="rz_ry_rx: R = Rz Ry Rx (seed thesis eq. 4.1); rx_ry_rz: R = Rx Ry Rz "
        "(seed thesis appendix code)",
    )
    group.add_argument(
        "--angle-unit",
        choices=("deg", "rad"),
        default="deg",
        help="Euler angle unit (default: deg)",
    )
    group.add_argument(
        "--sep", type=delimiter, metavar="CHAR", help="column delimiter (default: detected)"
    )
    add_external_data_option(parser)


def add_external_data_option(parser: argparse.ArgumentParser) -> None:
    """``--allow-external-data``, for every command that reads a PLUS sequence."""
    parser.add_argument(
        "--allow-external-data",
        action="store_true",
        help="read a detached data file (MetaIO ElementDataFile, NRRD data file) outside the "
        "header's folder; refused by default, since captures are shared between sites",
    )


MAX_JOBS = 256
"""Most ``--jobs`` (uscal.calib.nwire._parallel.MAX_JOBS)."""


def add_jobs_option(parser: argparse.ArgumentParser, what: str) -> None:
    """``--jobs N``: the workers of a command's per-frame work (``what``)."""
    from uscal._commands._types import integer_in

    parser.add_argument(
        "--jobs",
        type=integer_in(1, MAX_JOBS, "a number of workers", "workers"),
        metavar="N",
        help=f"{what} (default: every core available); the result is the same for any number",
    )


def add_speed_options(parser: argparse.ArgumentParser) -> None:
    """``--jobs`` and ``--low-memory``, for the commands that detect the N-wire dots."""
    add_jobs_option(parser, "frames detected at once")
    parser.add_argument(
        "--low-memory",
        action="store_true",
        help="never keep the frames (refuses --report); without it they are kept only for "
        "--report, which draws them: each frame is reduced to its candidate dots as it is "
        "inflated",
    )


def keeps_frames(args: argparse.Namespace) -> bool:
    """Whether a command's run keeps the frames it reads: only for a ``--report`` that draws
    them. Otherwise each frame is reduced to its candidate dots (every disk it may need)
    as it is inflated and dropped: as fast as keeping them (no 100 MB array to allocate
    and fault in) and a fraction of the memory (``benchmarks/bench_speed.py``)."""
    return getattr(args, "report", None) is not None and not args.low_memory


IN_FLIGHT_PER_WORKER = 4
"""When the frames are not kept, frames decoded and waiting per worker, at most
(uscal.calib.nwire.capture_stream.IN_FLIGHT_PER_WORKER)."""


def start_reading(path: Path, args: argparse.Namespace) -> Any:
    """Start reading a PLUS capture on a background thread (a ``FrameStream``).

    Only the light reader is imported here, so that the reading overlaps the
    imports of the calibration modules and the config that come next.
    """
    import os

    from uscal.trackers.io import read_sequence
    from uscal.trackers.streaming import FrameStream

    allow = bool(getattr(args, "allow_external_data", False))

    def read(on_frame: Callable[..., None], keep_images: bool) -> Any:
        return read_sequence(
            path, allow_external_data=allow, on_frame=on_frame, keep_images=keep_images
        )

    jobs = args.jobs or len(os.sched_getaffinity(0))
    keep = keeps_frames(args)
    return FrameStream(
        read, keep_images=keep, max_queued=0 if keep else IN_FLIGHT_PER_WORKER * jobs
    )


def detect_streamed(stream: Any, config: Any, args: argparse.Namespace) -> Any:
    """The N-wire dots of a capture being read (``uscal.calib.nwire.capture_stream``):
    a ``StreamedCapture`` (sequence, detection, image size)."""
    from uscal.calib.nwire.capture_stream import read_and_detect

    with stream:
        return read_and_detect(
            stream,
            config.phantom,
            config.segmentation,
            n_jobs=args.jobs,
            low_memory=not keeps_frames(args),
        )


def sequence_reader(args: argparse.Namespace) -> Callable[[Path], Any]:
    """:func:`uscal.trackers.io.read_sequence` with the command's ``--allow-external-data``."""
    from uscal.trackers.io import read_sequence

    allow = bool(getattr(args, "allow_external_data", False))
    return lambda path: read_sequence(path, allow_external_data=allow)


def is_table(path: Path) -> bool:
    """Whether the format registry reads ``path`` as a tracker table."""
    from uscal.trackers.formats import is_tracker_table

    return is_tracker_table(path)


def load_capture(path: Path, args: argparse.Namespace) -> Any:
    """Read ``path`` as a tracker table or a PLUS sequence (library imported lazily)."""
    if is_table(path):
        from uscal._errors import InputError
        from uscal.trackers.formats import table_format

        if (args.quaternion_columns is None) == (args.euler_columns is None):
            raise InputError(
                f"{path}: a tracker table needs --quaternion-columns with --quaternion-order, "
                "or --euler-columns with --euler-convention"
            )
        if args.euler_columns is not None and args.euler_convention is None:
            raise InputError(
                f"{path}: --euler-columns needs --euler-convention: rz_ry_rx (R = Rz Ry Rx, "
                "seed thesis eq. 4.1) or rx_ry_rz (R = Rx Ry Rz, seed thesis appendix code)"
            )
        if args.quaternion_columns is not None and args.quaternion_order is None:
            raise InputError(f"{path}: --quaternion-columns needs --quaternion-order wxyz or xyzw")

        read_table = table_format(path).load_reader()
        return read_table(
            path,
            name=args.transform_name,
            time_column=None if args.no_time_column else args.time_column,
            frame_rate_hz=args.frame_rate_hz,
            position_columns=args.position_columns,
            quaternion_columns=args.quaternion_columns,
            quaternion_order=args.quaternion_order,
            euler_columns=args.euler_columns,
            euler_convention=args.euler_convention,
            angle_unit=args.angle_unit,
            time_scale=args.time_scale,
            sep=args.sep,
        )
    return sequence_reader(args)(path)


def add_stylus_recording_arguments(parser: argparse.ArgumentParser) -> None:
    """The RECORDING argument and ``--stylus``/``--reference``.

    For the commands that read a tracked stylus (``pivot``, ``register-phantom``),
    which add :func:`add_tracker_table_options` after their own options and set
    ``transform_name="StylusToReference"`` as the parser default.
    """
    parser.add_argument(
        "recording",
        type=Path,
        metavar="RECORDING",
        help="tracker recording (.igs.mha / .mha / .igs.nrrd, or .csv/.tsv)",
    )
    parser.add_argument(
        "--stylus", default="Stylus", metavar="FRAME", help="stylus marker frame (default: Stylus)"
    )
    parser.add_argument(
        "--reference",
        default="Reference",
        metavar="FRAME",
        help="reference frame (default: Reference)",
    )


def load_stylus_poses(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """Read ``args.recording``; return (sequence, StylusToReference (N, 4, 4), valid (N,))."""
    from uscal.calib.stylus.io import stylus_poses

    sequence = load_capture(args.recording, args)
    poses, valid = stylus_poses(sequence, stylus=args.stylus, reference=args.reference)
    return sequence, poses, valid
