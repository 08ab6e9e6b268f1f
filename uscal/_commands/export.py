"""``uscal export RESULT.json -o OUT.h5``: a result's transform as 3D Slicer saves one."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uscal._commands._capture import add_external_data_option
from uscal._commands._types import integer_in
from uscal._files import Paths

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from uscal.calib import StoredTransforms

ORDER = 12
NAME = "export"
HELP = "write a result's transform as an ITK transform file for 3D Slicer (.h5/.tfm/.txt)"

MAX_FRAME_INDEX = 10_000_000
"""Largest --frame accepted by the parser (a day at 100 fps); the capture decides the rest."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Write a transform of a uscal result (nwire: ImageToProbe, PhantomToReference; "
            "register-phantom: PhantomToReference, StylusTipToStylus; pivot: StylusTipToStylus) "
            "as an ITK affine transform file, exactly as 3D Slicer saves a linear transform: "
            "the inverse of the ToParent matrix, in LPS (M_file = C inv(T) C, C = diag(-1, -1, "
            "1, 1)), PLUS coordinates taken as Slicer's RAS as SlicerIGT does. ImageToProbe "
            "keeps the pixel spacing (the image is in pixels, as PLUS streams it). Slicer names "
            "the node after the file: name it after the transform (ImageToProbe.h5). "
            "--transform ImageToReference --capture CAPTURE --frame N writes the chain at one "
            "frame: ProbeToReference interpolated at image time + the result's tracker lag, "
            "@ ImageToProbe."
        ),
    )
    p.add_argument("result", type=Path, metavar="RESULT.json",
                   help="uscal nwire, register-phantom or pivot result (JSON), or a PLUS "
                   "config (.xml: its CoordinateDefinitions, e.g. fCal's ImageToProbe)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT",
                   help="ITK transform file: .h5 (Slicer's default), .tfm or .txt")
    p.add_argument("--transform", metavar="AToB",
                   help="which transform (default: the result's main one: ImageToProbe, "
                   "PhantomToReference or StylusTipToStylus)")
    p.add_argument("--capture", type=Path, metavar="CAPTURE",
                   help="with --transform ImageToReference: the capture (.igs.mha/.igs.nrrd)")
    p.add_argument("--frame", type=integer_in(0, MAX_FRAME_INDEX, "a frame index"),
                   metavar="N", help="with --transform ImageToReference: 0-based frame index")
    add_external_data_option(p)
    p.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """The result (and capture) in, the transform file out."""
    return Paths(inputs=(args.result, args.capture), files=(args.output,))


def _check_options(args: argparse.Namespace, name: str) -> None:
    """--capture and --frame go with ImageToReference, and it needs both."""
    from uscal._errors import InputError

    if name == "ImageToReference":
        given = (("--capture", args.capture), ("--frame", args.frame))
        missing = [option for option, value in given if value is None]
        if missing:
            raise InputError(f"--transform ImageToReference needs {' and '.join(missing)}")
    elif args.capture is not None or args.frame is not None:
        raise InputError(
            f"--capture and --frame go with --transform ImageToReference, not {name}"
        )


def _image_to_reference(args: argparse.Namespace, stored: StoredTransforms) -> NDArray[Any]:
    """ImageToReference at ``args.frame`` of the capture, with the result's lag."""
    from uscal._commands._capture import sequence_reader
    from uscal._errors import InputError
    from uscal.trackers.calibrated import image_to_reference

    chain = stored.calibration
    sequence = sequence_reader(args)(args.capture)
    if sequence.image_size is not None:
        chain.check_image_size(sequence.image_size, what=f"the images of {args.capture}")
    n = sequence.n_frames
    if args.frame >= n:
        raise InputError(f"--frame {args.frame} is out of range: {args.capture} has {n} frames "
                         f"(0..{n - 1})")
    matrices, valid = image_to_reference(sequence, chain.image_to_probe, chain.tracker_lag_s)
    if not valid[args.frame]:
        raise InputError(
            f"{args.capture}: frame {args.frame} has no valid ProbeToReference at image time "
            f"+ {chain.tracker_lag_s * 1e3:.2f} ms (the result's tracker lag); valid frames: "
            f"{int(valid.sum())} of {n}"
        )
    return matrices[args.frame]


def run(args: argparse.Namespace) -> int:
    from uscal._errors import InputError
    from uscal.calib import read_stored_transforms
    from uscal.trackers.repository import split_transform_name
    from uscal.trackers.slicer_transform import slicer_transform_suffix, write_slicer_transform

    slicer_transform_suffix(args.output)  # refuse another type before reading
    stored = read_stored_transforms(args.result)
    name = args.transform or stored.default_name
    offered = list(stored.transforms)
    if stored.calibration is not None:
        offered.append("ImageToReference")
    matrix = stored.get(name) if name != "ImageToReference" else None
    if matrix is None and not (name == "ImageToReference" and stored.calibration is not None):
        extra = " (with --capture and --frame)" if stored.calibration is not None else ""
        extra = " and the chains of them" if stored.repository is not None else extra
        raise InputError(
            f"{args.result} ({stored.schema}) has no transform {name}; it has: "
            f"{', '.join(offered)}{extra}"
        )
    _check_options(args, name)
    if matrix is None:
        matrix = _image_to_reference(args, stored)
    write_slicer_transform(args.output, matrix)
    frm, to = split_transform_name(name)
    where = f" at frame {args.frame}" if name == "ImageToReference" else ""
    print(
        f"{args.output}: {name}{where} as a 3D Slicer linear transform "
        f"(load it and put the {frm} node under it to place it in {to})"
    )
    return 0
