"""Phantom generation: time per stage, mesh checks, fCal 3.1 against the published model.

Usage::

    python benchmarks/bench_phantom.py [--out benchmarks/out] [--img docs/img] [--points 100000]

For each built-in phantom it times (CPU seconds of this process, i.e. one
core's work, and wall seconds) the geometry, the CAD build (one boolean per
part) and the STL export, then checks the STL: watertight, volume, every wire
strung (rays), landmarks at the bottom of their divots. For fcal-3.1 it
compares the generated surface with the published ``fCal_3.1.stl``
(``$USCAL_SHARED/data/plus``): bounding boxes, and the fractions of points
sampled on each surface that lie within 0.5 / 1.0 mm of the other.
With ``--img`` it renders a picture of each phantom (docs/img/phantom-*.png).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

SHARED = Path(os.environ.get("USCAL_SHARED", Path(__file__).resolve().parents[2] / "shared"))


class Clock:
    """CPU and wall time of a block."""

    def __enter__(self) -> Clock:
        self.cpu0, self.wall0 = time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cpu = time.process_time() - self.cpu0
        self.wall = time.perf_counter() - self.wall0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    parser.add_argument("--img", type=Path, default=None, help="folder for the phantom pictures")
    parser.add_argument("--points", type=int, default=100000, help="surface samples per direction")
    args = parser.parse_args()

    with Clock() as imports:
        import cadquery  # noqa: F401  (timed: the CLI pays for it once)
        import trimesh

        from uscal.phantoms.builtin import builtin_phantom
        from uscal.phantoms.cad import build_solids, export_stl
        from uscal.phantoms.meshcheck import (
            landmark_divots,
            mesh_report,
            surface_agreement,
            wire_clearance,
        )
    print(f"import cadquery + uscal.phantoms: cpu {imports.cpu:.1f} s, wall {imports.wall:.1f} s")
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in ("fcal-2.0", "fcal-3.1"):
        with Clock() as geometry_clock:
            geometry = builtin_phantom(name)
            geometry.definition  # noqa: B018  (timed: derives and checks the wires)
        with Clock() as build_clock:
            solids = build_solids(geometry)
        stl = args.out / f"{name}.stl"
        with Clock() as stl_clock:
            export_stl(solids.assembled(), stl)
        mesh = trimesh.load(stl)
        report = mesh_report(mesh)
        wires = wire_clearance(mesh, geometry)
        landmarks = landmark_divots(mesh, geometry)
        rows.append((name, geometry_clock, build_clock, stl_clock, report, wires, landmarks))
        if args.img is not None:
            from uscal.phantoms.render import render_mesh_png

            picture = args.img / f"phantom-{name}.png"
            render_mesh_png(mesh, picture, title=f"uscal phantom {name} (generated STL)")
            print(f"wrote {picture}")

    print()
    print(
        "| phantom | geometry cpu s | CAD build cpu s (wall) | STL export cpu s (wall) | "
        "total cpu s | triangles | watertight | volume cm^3 | wires strung | "
        "landmark tip error max mm |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, g, b, s, report, wires, landmarks in rows:
        total = g.cpu + b.cpu + s.cpu
        tip = max(c.tip_error_mm for c in landmarks)
        strung = sum(w.ok for w in wires)
        print(
            f"| {name} | {g.cpu:.3f} | {b.cpu:.1f} ({b.wall:.1f}) | {s.cpu:.1f} ({s.wall:.1f}) | "
            f"{total:.1f} | {report.triangles} | {report.watertight} | "
            f"{report.volume_mm3 / 1000:.1f} | {strung}/{len(wires)} | {tip:.1e} |"
        )

    published_path = SHARED / "data" / "plus" / "fCal_3.1.stl"
    published = trimesh.load(published_path)
    generated = trimesh.load(args.out / "fcal-3.1.stl")
    with Clock() as compare_clock:
        gen_near = surface_agreement(
            generated, published, thresholds_mm=[0.25, 0.5, 1.0], n_points=args.points, seed=1
        )
        pub_near = surface_agreement(
            published, generated, thresholds_mm=[0.25, 0.5, 1.0], n_points=args.points, seed=2
        )
    print()
    print(
        f"fcal-3.1 against {published_path.name} ({args.points} points per direction, "
        f"{compare_clock.cpu:.1f} s):"
    )
    print("| | x min | y min | z min | x max | y max | z max |")
    print("|---|---|---|---|---|---|---|")
    for label, m in (("published", published), ("generated", generated)):
        b = np.asarray(m.bounds).ravel()
        print(f"| {label} | " + " | ".join(f"{v:.3f}" for v in b) + " |")
    delta = np.abs(np.asarray(generated.bounds) - np.asarray(published.bounds)).max()
    print(f"largest bounding-box difference: {delta:.4f} mm (limit 0.5)")
    print()
    print("| sampled on | within 0.25 mm | within 0.5 mm | within 1.0 mm | required |")
    print("|---|---|---|---|---|")
    print(
        f"| generated (distance to published) | {gen_near[0]:.1%} | {gen_near[1]:.1%} | "
        f"{gen_near[2]:.1%} | 95% within 0.5 mm |"
    )
    print(
        f"| published (distance to generated) | {pub_near[0]:.1%} | {pub_near[1]:.1%} | "
        f"{pub_near[2]:.1%} | 90% within 1.0 mm |"
    )
    print(
        f"volume: published {published.volume / 1000:.1f} cm^3 (not watertight), "
        f"generated {generated.volume / 1000:.1f} cm^3"
    )


if __name__ == "__main__":
    main()
