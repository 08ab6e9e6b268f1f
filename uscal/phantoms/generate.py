"""The ``uscal phantom`` workflow: geometry -> solids -> checked STL / STEP / PLUS XML.

Every file goes through :mod:`uscal._files` (written under a temporary name,
renamed when complete). Each STL is checked with trimesh before it is
renamed into place: a mesh that is not watertight or has no positive volume
is refused and nothing is left behind.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uscal import __version__
from uscal._errors import PhantomGeometryError
from uscal._files import all_or_nothing, atomic_path
from uscal._options import with_fields
from uscal.phantoms.geometry import PhantomGeometry
from uscal.phantoms.meshcheck import MeshReport, mesh_report
from uscal.phantoms.plus_xml import write_phantom_definition

__all__ = ["GeneratedPhantom", "PhantomBuildOptions", "generate_phantom", "load_phantom"]

logger = logging.getLogger(__name__)

DEFAULT_STL_TOLERANCE_MM = 0.05
"""Largest distance between the STL's triangles and the true surface, mm."""

DEFAULT_STL_ANGULAR_TOLERANCE_RAD = 0.5
"""Largest angle between neighbouring triangles of a curved face; on a 1 mm hole this
leaves 0.016 mm chord error, below the linear tolerance."""


@dataclass(frozen=True, slots=True)
class GeneratedPhantom:
    """What :func:`generate_phantom` wrote, with the mesh checks and timings (s)."""

    name: str
    stl_path: Path
    mesh: MeshReport
    step_path: Path | None
    definition_path: Path | None
    part_paths: tuple[Path, ...]
    hole_diameter_mm: float
    build_s: float
    export_s: float


def load_phantom(name_or_path: str | os.PathLike[str]) -> PhantomGeometry:
    """A built-in phantom by name (``fcal-2.0``, ``fcal-3.1``) or a JSON/YAML spec file.

    Raises
    ------
    InputError
        Neither a built-in name nor a ``.json`` / ``.yaml`` / ``.yml`` file.
    ConfigError, PhantomGeometryError
        The spec is bad (the message starts with the file name).
    """
    from uscal._errors import InputError
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.phantoms.registry import builtin_names
    from uscal.phantoms.spec import read_phantom_spec

    text = os.fspath(name_or_path)
    if text in builtin_names():
        return builtin_phantom(text)
    if Path(text).suffix.lower() in (".json", ".yaml", ".yml"):
        return read_phantom_spec(text)
    raise InputError(
        f"{text}: not a built-in phantom ({', '.join(builtin_names())}) "
        "nor a .json / .yaml phantom spec"
    )


def _write_checked_stl(
    shape: object, path: Path, tolerance_mm: float, angular_rad: float
) -> MeshReport:
    from uscal.phantoms.cad import export_stl

    with atomic_path(path) as tmp:
        export_stl(shape, tmp, tolerance_mm=tolerance_mm, angular_tolerance_rad=angular_rad)
        report = mesh_report(tmp)
        if not report.printable:
            raise PhantomGeometryError(
                f"{path}: the generated mesh is not printable (watertight={report.watertight}, "
                f"volume={report.volume_mm3:.1f} mm^3); nothing written"
            )
    return report


@all_or_nothing  # the STL, STEP, parts and PLUS XML together, or none
@dataclass(frozen=True, slots=True)
class PhantomBuildOptions:
    """How :func:`generate_phantom` builds and tessellates the solid.

    Attributes
    ----------
    hole_diameter_mm : wire hole diameter, mm (checked against the printable range).
    tolerance_mm, angular_tolerance_rad : STL tessellation tolerances (mm, rad).
    labels : engrave column and row labels.
    """

    hole_diameter_mm: float = 1.0
    tolerance_mm: float = DEFAULT_STL_TOLERANCE_MM
    angular_tolerance_rad: float = DEFAULT_STL_ANGULAR_TOLERANCE_RAD
    labels: bool = True


def generate_phantom(
    geometry: PhantomGeometry,
    stl_path: str | os.PathLike[str],
    options: PhantomBuildOptions | None = None,
    *,
    step_path: str | os.PathLike[str] | None = None,
    definition_path: str | os.PathLike[str] | None = None,
    parts_dir: str | os.PathLike[str] | None = None,
    **fields: Any,
) -> GeneratedPhantom:
    """Build the phantom's solid and write the assembled STL (and STEP, parts, PLUS XML).

    Parameters
    ----------
    geometry : the checked phantom geometry.
    stl_path : the assembled phantom, Phantom frame, mm.
    step_path : optional STEP file of the assembled phantom.
    definition_path : optional PLUS ``<PhantomDefinition>`` XML of the same geometry.
    parts_dir : optional folder for the printable parts, one STL each
        (``<name>-<part>.stl``; a frame phantom has one part, ``body``).
    options : PhantomBuildOptions, optional
        Hole diameter, tessellation tolerances, labels.
    **fields
        Fields of :class:`PhantomBuildOptions` that replace those of ``options``.

    Returns
    -------
    GeneratedPhantom
        The paths written, the assembled mesh's checks and the timings.

    Raises
    ------
    InputError
        Hole diameter or tolerances out of range (nothing written).
    PhantomGeometryError
        A generated mesh is not watertight (that file is not written).
    """
    from uscal.phantoms.cad import build_solids, check_hole_diameter, export_step

    opts = with_fields(options, PhantomBuildOptions, fields)
    hole_diameter_mm, labels = opts.hole_diameter_mm, opts.labels
    tolerance_mm, angular_tolerance_rad = opts.tolerance_mm, opts.angular_tolerance_rad
    check_hole_diameter(hole_diameter_mm)
    solids = build_solids(geometry, hole_diameter_mm=hole_diameter_mm, labels=labels)
    start = time.perf_counter()
    assembled = solids.assembled()
    stl = Path(stl_path)
    report = _write_checked_stl(assembled, stl, tolerance_mm, angular_tolerance_rad)
    step = None
    if step_path is not None:
        step = export_step(assembled, step_path)
    parts: list[Path] = []
    if parts_dir is not None:
        folder = Path(parts_dir)
        for part, solid in solids.parts.items():
            target = folder / f"{geometry.name}-{part}.stl"
            _write_checked_stl(solid, target, tolerance_mm, angular_tolerance_rad)
            parts.append(target)
    definition = None
    if definition_path is not None:
        definition = Path(definition_path)
        write_phantom_definition(
            geometry.definition,
            definition,
            comments=[
                f"uscal {__version__} phantom {geometry.name}: wire end points on the walls' "
                f"inner faces, Phantom frame, mm (hole diameter {solids.hole_diameter_mm:g} mm)"
            ],
        )
    export_s = time.perf_counter() - start
    logger.info("wrote %s in %.1f s", stl, export_s)
    return GeneratedPhantom(
        name=geometry.name,
        stl_path=stl,
        mesh=report,
        step_path=step,
        definition_path=definition,
        part_paths=tuple(parts),
        hole_diameter_mm=solids.hole_diameter_mm,
        build_s=solids.build_s,
        export_s=export_s,
    )
