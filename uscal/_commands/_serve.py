"""``uscal simulate serve --port P``: a PlusServer-like OpenIGTLink server for ``uscal live``.

Streams a simulated N-wire capture (the options of ``uscal simulate nwire``;
``-o DIR`` writes its capture, config.xml and truth.json first, since
``uscal live`` needs the config) or any PLUS capture (``--capture``) at its
frame rate, as PlusServer does (:class:`uscal.trackers.igtl_server.SequenceServer`).
"""

from __future__ import annotations

import argparse
import contextvars
import sys
from pathlib import Path

from uscal._commands._capture import add_external_data_option
from uscal._commands._types import integer_in, number_in
from uscal._files import Paths


def rename_pair(text: str) -> tuple[str, str]:
    """argparse type: ``NAME=DEVICE``."""
    name, sep, device = text.partition("=")
    if not sep or not name or not device:
        raise argparse.ArgumentTypeError(f"expected NAME=DEVICE, got {text!r}")
    return name, device


rename_pair.__name__ = "NAME=DEVICE"


def register_serve(kinds: argparse._SubParsersAction, add_options) -> None:
    """Add the ``serve`` kind; ``add_options(parser)`` adds the simulation options."""
    serve = kinds.add_parser(
        "serve",
        help="stream a simulated (or any PLUS) capture over OpenIGTLink, as PlusServer does",
        description=(
            "A PlusServer-like OpenIGTLink server: for each frame an IMAGE message 'Image' "
            "(8-bit, MF orientation) and a TRANSFORM message per tracked transform (its PLUS "
            "name as device name; invalid poses are not sent), all with the frame's "
            "timestamp, at the capture's frame rate. Streams a simulated N-wire capture "
            "(the uscal simulate nwire options; -o DIR writes its capture.igs.mha, config.xml "
            "and truth.json first) or --capture FILE. Try: uscal live --igtl 127.0.0.1:PORT "
            "--config DIR/config.xml -o result.json"
        ),
    )
    serve.add_argument("--port", type=integer_in(0, 65535, "a TCP port"), default=18944,
                       help="TCP port (default 18944, PlusServer's; 0: any free one)")
    serve.add_argument("--host", default="127.0.0.1", metavar="ADDRESS",
                       help="interface to listen on (default 127.0.0.1: this machine only)")
    serve.add_argument("--capture", type=Path, metavar="FILE.igs.mha",
                       help="stream this PLUS capture instead of a simulation")
    serve.add_argument("-o", "--output", type=Path, metavar="DIR",
                       help="write the simulated capture, config.xml and truth.json here "
                       "before serving (needed without --capture)")
    serve.add_argument("--rate-hz", type=number_in(0.0, 10000.0, unit="Hz", low_open=True),
                       metavar="HZ", help="frames per second (default: the capture's timing)")
    serve.add_argument("--transforms", nargs="+", metavar="AToB",
                       help="PLUS transforms to send (default: every one of the capture)")
    serve.add_argument("--rename", type=rename_pair, nargs="+", metavar="NAME=DEVICE",
                       help="send a device under another name (e.g. Image=US)")
    serve.add_argument("--stop-after", type=integer_in(1, 10**9, "a number of frames",
                       "frames"), metavar="N", help="go away after N frames (a server that "
                       "stops mid-stream)")
    serve.add_argument("--drop-every", type=integer_in(2, 10**9, "a frame interval"),
                       metavar="K", help="leave out the IMAGE of every K-th frame")
    serve.add_argument("--drop-pose-every", type=integer_in(2, 10**9, "a frame interval"),
                       metavar="K", help="leave out the TRANSFORMs of every K-th frame")
    serve.add_argument("--wait-seconds", type=number_in(0.0, 86400.0, unit="s", low_open=True),
                       default=600.0, metavar="S", help="wait this long for a client "
                       "(default 600)")
    serve.add_argument("--clients", type=integer_in(1, 10**6, "a number of clients"),
                       default=1, metavar="N", help="serve N clients one after the other "
                       "(default 1)")
    add_options(serve)
    add_external_data_option(serve)
    serve.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and the output folder of ``run``, checked before the work (uscal._files)."""
    from uscal._commands.simulate import phantom_input

    return Paths(
        inputs=(args.capture, args.chain_from, phantom_input(args.phantom)),
        folders=(args.output,),
    )


def _sequence(args: argparse.Namespace):
    """The capture to stream: read, or simulated (its files committed before serving)."""
    from uscal._commands._capture import sequence_reader
    from uscal._errors import InputError

    read = sequence_reader(args)
    if args.capture is not None:
        if args.output is not None:
            raise InputError("-o DIR writes a simulation: not with --capture")
        return read(args.capture), []
    if args.output is None:
        raise InputError(
            "give -o DIR: uscal live needs the simulation's config.xml (or give --capture)"
        )
    from uscal._commands.simulate import simulate_from_args

    # a transaction of its own: the files must exist while serving, not after it
    _, files = contextvars.Context().run(simulate_from_args, args, args.output)
    lines = [f"wrote {p}" for p in (files.capture, files.config, files.truth)]
    return read(files.capture), lines


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from uscal.trackers.igtl_server import SequenceServer, ServeOptions

    sequence, lines = _sequence(args)
    options = ServeOptions(
        host=args.host, port=args.port, rate_hz=args.rate_hz,
        transforms=tuple(args.transforms) if args.transforms else None,
        rename=dict(args.rename or ()), stop_after=args.stop_after,
        drop_every=args.drop_every, drop_pose_every=args.drop_pose_every,
        accept_timeout_s=args.wait_seconds,
    )
    server = SequenceServer(sequence, options)
    if sys.stderr.isatty():
        sys.stderr.write(f"serving {sequence.n_frames} frames on {args.host}:{server.port}\n")
    try:
        for client in range(1, args.clients + 1):
            report = server.serve_one()
            gone = ", the client went away" if report.client_gone else ""
            lines.append(f"client {client}: sent {report.frames_sent} frames{gone}")
            for name, matrix in report.received.items():
                rows = np.array2string(matrix, precision=5, suppress_small=True)
                lines.append(f"  received TRANSFORM {name}:\n{rows}")
    finally:
        server.close()
    for line in lines:
        print(line)
    return 0
