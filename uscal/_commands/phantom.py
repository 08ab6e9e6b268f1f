"""``uscal phantom``: a printable N-wire phantom and its PLUS definition from one description."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uscal._commands._types import number_in
from uscal._files import Paths

ORDER = 20
NAME = "phantom"
HELP = "generate a printable N-wire phantom (STL/STEP) and its PLUS PhantomDefinition"

MIN_STL_TOLERANCE_MM = 0.005
"""Finest STL tessellation tolerance, mm: a tenth of the default (a finer one only makes
the file larger and the tessellation slower)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        NAME,
        help=HELP,
        description=(
            "Generate a phantom from a built-in name (fcal-2.0, fcal-3.1) or a JSON/YAML spec: "
            "the assembled STL (Phantom frame, mm), optionally STEP, the printable parts and "
            "the PLUS <PhantomDefinition> XML, which agree by construction."
        ),
    )
    parser.add_argument(
        "phantom",
        nargs="?",
        metavar="NAME|SPEC",
        help="fcal-2.0, fcal-3.1, or a phantom spec (.json, .yaml)",
    )
    parser.add_argument("--list", action="store_true", help="list the built-in phantoms and exit")
    parser.add_argument("-o", "--output", metavar="OUT.stl", help="assembled phantom STL")
    parser.add_argument("--step", metavar="OUT.step", help="also write a STEP file")
    parser.add_argument(
        "--definition", metavar="OUT.xml", help="also write the PLUS PhantomDefinition XML"
    )
    parser.add_argument("--parts", metavar="DIR", help="also write each printable part as an STL")
    parser.add_argument(
        "--hole-diameter",
        type=number_in(0.0, 100.0, unit="mm", low_open=True),
        default=1.0,
        metavar="MM",
        help="wire hole diameter in mm (default 1.0)",
    )
    parser.add_argument(
        "--tolerance",
        type=number_in(MIN_STL_TOLERANCE_MM, 1.0, unit="mm"),
        default=None,
        metavar="MM",
        help="STL tessellation tolerance in mm (default 0.05)",
    )
    parser.add_argument(
        "--no-labels", action="store_true", help="do not engrave the column and row labels"
    )
    parser.set_defaults(run=run, paths=paths)


def paths(args: argparse.Namespace) -> Paths:
    """Inputs and outputs of ``run``, checked before the work (uscal._files)."""
    spec = args.phantom
    is_spec = spec is not None and Path(spec).suffix.lower() in (".json", ".yaml", ".yml")
    return Paths(
        inputs=(Path(spec) if is_spec else None,),
        files=(args.output, args.step, args.definition),
        folders=(args.parts,),
    )


def run(args: argparse.Namespace) -> int:
    from uscal._errors import InputError
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.phantoms.registry import builtin_names

    if args.list:
        for name in builtin_names():
            geometry = builtin_phantom(name)
            size = geometry.body.size_mm
            holes = sum(len(w.holes()) for w in geometry.walls)
            print(
                f"{name}\t{len(geometry.patterns)} N-wires, {holes} holes, "
                f"{len(geometry.landmarks)} landmarks, body {size[0]:g} x {size[1]:g} x "
                f"{size[2]:g} mm"
            )
        return 0
    if not args.phantom:
        raise InputError(f"give a phantom ({', '.join(builtin_names())} or SPEC.json), or --list")
    if not args.output:
        raise InputError("give the output STL with -o OUT.stl")
    from uscal.phantoms.cad import check_hole_diameter
    from uscal.phantoms.generate import DEFAULT_STL_TOLERANCE_MM, generate_phantom, load_phantom

    check_hole_diameter(args.hole_diameter)
    geometry = load_phantom(args.phantom)
    from uscal._errors import UscalError

    try:
        import cadquery  # noqa: F401  (the CAD kernel: an optional dependency)
    except ImportError:
        raise UscalError(
            "uscal phantom needs cadquery for the CAD solids: pip install 'uscal[cad]'"
        ) from None
    result = generate_phantom(
        geometry,
        args.output,
        step_path=args.step,
        definition_path=args.definition,
        parts_dir=args.parts,
        hole_diameter_mm=args.hole_diameter,
        tolerance_mm=args.tolerance or DEFAULT_STL_TOLERANCE_MM,
        labels=not args.no_labels,
    )
    lo, hi = result.mesh.bounds_mm
    size = hi - lo
    out = sys.stdout
    print(
        f"{result.name}: {result.stl_path} ({result.mesh.triangles} triangles, "
        f"watertight {'yes' if result.mesh.watertight else 'no'}, "
        f"volume {result.mesh.volume_mm3 / 1000:.1f} cm^3, "
        f"{size[0]:.1f} x {size[1]:.1f} x {size[2]:.1f} mm)",
        file=out,
    )
    for label, path in (("STEP", result.step_path), ("PLUS definition", result.definition_path)):
        if path is not None:
            print(f"{label}: {path}", file=out)
    for path in result.part_paths:
        print(f"part: {path}", file=out)
    print(f"built in {result.build_s:.1f} s, exported in {result.export_s:.1f} s", file=out)
    return 0
