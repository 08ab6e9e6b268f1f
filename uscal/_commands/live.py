"""``uscal live --igtl HOST:PORT --config XML -o result.json``: live N-wire calibration.

Reads a PlusServer-style OpenIGTLink stream (:mod:`uscal.trackers.igtl`), detects
the dots of every frame and shows the running figures on a terminal
(:mod:`uscal.calib.nwire.live`); at the end saves every received frame as a PLUS
capture and calibrates it with ``uscal nwire``'s own pipeline, so that
``uscal nwire CAPTURE --config XML --tracker-lag LAG`` repeats the result.
"""

from __future__ import annotations

import argparse
import contextvars
import sys
import time
from pathlib import Path

from uscal._commands._types import integer_in, number_in
from uscal._files import Paths

ORDER = 35
NAME = "live"
HELP = "calibrate ImageToProbe live from a PlusServer OpenIGTLink stream"


def host_port(text: str) -> tuple[str, int]:
    """argparse type: ``HOST:PORT`` (PORT 1..65535)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (port 1..65535), got {text!r}")
    return host.strip("[]"), int(port)


host_port.__name__ = "HOST:PORT"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Connect to a PlusServer-style OpenIGTLink server (IMAGE 'Image' and TRANSFORM "
            "ProbeToTracker + ReferenceToTracker, or ProbeToReference, per frame), detect "
            "the N-wire dots in every frame and show the running figures (frames received, "
            "segmented and accepted, coverage, 2D, PRE3D, 95% radius at the image centre) "
            "until a stop criterion, the end of the stream or Ctrl-C. Then calibrate every "
            "received frame exactly as uscal nwire does and write its result."
        ),
    )
    parser.add_argument("--igtl", type=host_port, required=True, metavar="HOST:PORT",
                        help="the OpenIGTLink server (PlusServer's default port is 18944)")
    parser.add_argument("--config", type=Path, required=True, metavar="XML",
                        help="PLUS device-set config: PhantomDefinition, PhantomToReference, "
                        "Segmentation")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="JSON",
                        help="result file (schema uscal.nwire/1, as uscal nwire writes it)")
    parser.add_argument("--capture", type=Path, metavar="OUT.igs.mha",
                        help="save every received frame here (saved even when the run then "
                        "fails), to repeat the run offline with uscal nwire")
    parser.add_argument("--send-result", action="store_true",
                        help="send ImageToProbe back to the server as TRANSFORM ImageToProbe")
    parser.add_argument("--target-radius-mm", type=number_in(0.0, 100.0, unit="mm",
                        low_open=True), metavar="R",
                        help="stop once the 95%% radius at the image centre is at most R mm")
    # at least MIN_LIVE_FRAMES (uscal.calib.nwire.live; not imported here: --help stays light)
    parser.add_argument("--frames", type=integer_in(10, 10**7, "a number of frames", "frames"),
                        metavar="N", help="stop after N segmented frames with a valid pose "
                        "(at least 10)")
    parser.add_argument("--max-seconds", type=number_in(0.0, 86400.0, unit="s",
                        low_open=True), metavar="S", help="stop after S seconds")
    parser.add_argument("--tracker-lag", type=number_in(-5.0, 5.0, unit="s"), default=0.0,
                        metavar="S", help="known tracker lag in s, applied when pairing and in "
                        "the calibration (PlusServer has already applied its devices' "
                        "LocalTimeOffsetSec; default 0)")
    parser.add_argument("--image-device", default="Image", metavar="NAME",
                        help="device name of the IMAGE messages (default Image)")
    parser.add_argument("--transform-device", nargs="+", metavar="DEVICE[=AToB]",
                        help="TRANSFORM devices giving ProbeToReference, each with the PLUS "
                        "transform it carries when its name is not that (default: "
                        "ProbeToTracker ReferenceToTracker, or ProbeToReference)")
    parser.add_argument("--device-timeout", type=number_in(0.0, 600.0, unit="s", low_open=True),
                        default=5.0, metavar="S",
                        help="wait this long for the image and transform devices (default 5)")
    parser.add_argument("--connect-timeout", type=number_in(0.0, 600.0, unit="s",
                        low_open=True), default=5.0, metavar="S",
                        help="wait this long for the connection (default 5)")
    parser.add_argument("--update-seconds", type=number_in(0.05, 600.0, unit="s"), default=1.0,
                        metavar="S", help="least time between two running fits (default 1)")
    parser.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and outputs of ``run``, checked before the work (uscal._files)."""
    return Paths(inputs=(args.config,), files=(args.output, args.capture))


# ------------------------------------------------------------------ display


def display_lines(figures, *, where: str = "", target_mm: float | None = None) -> list[str]:
    """The live progress display (:class:`uscal.calib.nwire.live.LiveFigures`) as text lines."""
    f = figures

    def mm(value: float) -> str:
        return "   -   " if value != value else f"{value:.3f} mm"

    target = f" (target {target_mm:g} mm)" if target_mm is not None else ""
    return [
        f"uscal live {where}  {f.elapsed_s:6.1f} s   ({f.waiting} frames waiting)",
        f"  frames    received {f.received:5d}   segmented {f.segmented:5d}   accepted "
        f"{f.accepted:5d}   unpaired {f.unpaired}   dropped {f.dropped}   malformed {f.malformed}",
        f"  coverage  image area {100 * f.image_coverage:3.0f} %   wire lengths "
        f"{100 * f.wire_coverage:3.0f} %",
        f"  running   2D RMS {mm(f.rms2d_mm)}   PRE3D {mm(f.pre3d_mm)}   ({f.fit_frames} frames)",
        f"  95% radius at the image centre {mm(f.radius95_mm)}{target}",
    ]


class _Display:
    """Redraws the display block on stderr, at most ``rate_hz`` times a second; only on a TTY."""

    def __init__(self, where: str, target_mm: float | None, rate_hz: float = 4.0) -> None:
        self.enabled = sys.stderr.isatty()
        self.where, self.target_mm = where, target_mm
        self._period, self._last, self._drawn = 1.0 / rate_hz, 0.0, 0

    def __call__(self, figures, *, force: bool = False) -> None:
        now = time.perf_counter()
        if not self.enabled or (not force and now - self._last < self._period):
            return
        self._last = now
        lines = display_lines(figures, where=self.where, target_mm=self.target_mm)
        up = f"\x1b[{self._drawn}F" if self._drawn else ""
        sys.stderr.write(up + "".join(f"\x1b[K{line}\n" for line in lines))
        sys.stderr.flush()
        self._drawn = len(lines)


# ------------------------------------------------------------------ run


def _write_now(sequence, path: Path) -> None:
    """Write ``sequence`` in a transaction of its own, committed at once.

    The capture is kept even when the calibration after it fails (issue 14: "saving the
    capture either way"); a fresh context has no active transaction to join.
    """
    from uscal.trackers.io import write_sequence

    contextvars.Context().run(write_sequence, sequence, path)


def _nwire_args(capture: Path, args: argparse.Namespace) -> argparse.Namespace:
    """The options of ``uscal nwire CAPTURE --config XML -o JSON --tracker-lag LAG``."""
    from uscal._commands import nwire

    parser = argparse.ArgumentParser(prog="uscal", add_help=False)
    nwire.register(parser.add_subparsers())
    argv = ["nwire", str(capture), "--config", str(args.config), "-o", str(args.output),
            "--tracker-lag", repr(float(args.tracker_lag))]
    return parser.parse_args(argv)


def _receive(args: argparse.Namespace, config):
    """Connect, run the live loop; (receiver, stream, outcome)."""
    from uscal.calib.nwire.live import LiveCalibration, LiveOptions, run_live
    from uscal.trackers.igtl import (
        MessageReceiver,
        TrackedStream,
        connect,
        parse_transform_devices,
    )

    devices = parse_transform_devices(args.transform_device)
    host, port = args.igtl
    receiver = MessageReceiver(connect(host, port, timeout_s=args.connect_timeout))
    stream = TrackedStream(args.image_device, devices, lag_s=args.tracker_lag)
    session = LiveCalibration(config)
    options = LiveOptions(
        target_radius_mm=args.target_radius_mm, frames=args.frames, max_seconds=args.max_seconds,
        update_s=args.update_seconds, device_timeout_s=args.device_timeout,
    )
    display = _Display(f"{host}:{port}", args.target_radius_mm)
    try:
        outcome = run_live(receiver, stream, session, options, display)
    except BaseException:
        receiver.close()
        raise
    display(outcome.figures, force=True)
    receiver.stop()
    while (item := receiver.get_nowait()) not in (None, False):  # received before the stop
        stream.add(item)
    return receiver, stream, outcome


def _check_enough(outcome, capture: Path | None) -> None:
    """DegenerateDataError when too few frames were accepted to calibrate (capture kept)."""
    from uscal._errors import DegenerateDataError
    from uscal.calib.nwire.live import MIN_LIVE_FRAMES

    f = outcome.figures
    if f.accepted < MIN_LIVE_FRAMES:
        saved = f"; the {f.received} received frames are in {capture}" if capture else ""
        raise DegenerateDataError(
            f"only {f.accepted} frames accepted (segmented with a pose) of {f.received} "
            f"received before the end ({outcome.stop_reason}): at least {MIN_LIVE_FRAMES} are "
            f"needed to calibrate{saved}"
        )


def _stream_lines(stream, receiver, outcome) -> list[str]:
    c = stream.counts(receiver.malformed)
    f = outcome.figures
    lines = [
        f"live: {c.images} images received in {f.elapsed_s:.1f} s, {f.segmented} segmented, "
        f"{f.accepted} accepted; {c.unpaired} without a pose, {c.dropped} dropped by the "
        f"stream, {c.malformed} malformed messages skipped; stopped: {outcome.stop_reason}",
    ]
    if stream.chosen:
        lines.append("  transforms: " + ", ".join(
            d if d == n else f"{d} as {n}" for d, n in stream.chosen))
    return lines


def run(args: argparse.Namespace) -> int:
    import tempfile

    from uscal._commands.nwire import calibrate_from_args, write_outputs
    from uscal._files import final_path
    from uscal.calib import read_calibration_config

    config = read_calibration_config(args.config)
    receiver, stream, outcome = _receive(args, config)
    try:
        sequence = stream.to_sequence(source=str(args.capture or "live stream"))
        with tempfile.TemporaryDirectory(prefix="uscal-live-") as scratch:
            capture = args.capture or Path(scratch) / "live.igs.mha"
            _write_now(sequence, capture)
            _check_enough(outcome, args.capture)
            nargs = _nwire_args(capture, args)
            # read as an input of its own, not of this run (the capture is an output of it)
            fitted = contextvars.Context().run(calibrate_from_args, nargs)
        result, config, saved, validation = fitted
        for line in _stream_lines(stream, receiver, outcome):
            print(line)
        if args.capture is not None:
            print(f"wrote {final_path(args.capture)} ({sequence.n_frames} frames)")
        write_outputs(nargs, result, config, saved, validation)
        if args.send_result:
            _send_result(receiver, result.image_to_probe, args.igtl)
    finally:
        receiver.close()
    return 0


def _send_result(receiver, image_to_probe, where: tuple[str, int]) -> None:
    from uscal.trackers.igtl import send_transform

    try:
        send_transform(receiver.sock, "ImageToProbe", image_to_probe)
    except OSError as exc:
        print(f"could not send ImageToProbe to {where[0]}:{where[1]}: the server has gone ({exc})")
        return
    print(f"sent ImageToProbe to {where[0]}:{where[1]}")
