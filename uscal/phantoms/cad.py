"""CAD solids of N-wire phantoms (cadquery), STL and STEP export.

cadquery is imported inside the functions only, so ``import uscal.phantoms``
and the calibration never load it.

What is cut, in the Phantom frame (mm):

- a through-hole along the wall normal at every hole of every grid
  (diameter ``hole_diameter_mm``, default 1.0 mm, at least
  :data:`MIN_HOLE_DIAMETER_MM`): a wire leaves its end point on the inner
  face straight along the normal, whatever its angle in the cavity
  (diagonal wires share holes with side wires and bend at the hole's inner
  edge);
- a conical divot (90 degree cone) whose tip is each landmark, cut into the
  outer face the landmark lies under;
- the column letters (above the first row) and row numbers (after the last
  column) engraved :data:`LABEL_DEPTH_MM` deep into each wall's outer face,
  readable from outside (upper case on the front wall, lower case on the back);
- for ``fcal-3.1`` also the published model's parts (:mod:`uscal.phantoms._fcal31`):
  triangular wire channels, V grooves, pin holes, pegs and end blocks.

All holes, divots and labels of a part are cut in one boolean operation
(:func:`_cut`), which OCCT does in one pass; cutting them one by one would
rebuild the part hundreds of times. On the fcal-3.1 plates each wire hole
(triangular channel and round hole, which cross) is fused once and placed at
every hole, so the plate's cut never intersects a channel with a round hole;
the plates' faces stay split into tiles for a faster tessellation.
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError
from uscal._files import atomic_path
from uscal.phantoms import _fcal31 as F
from uscal.phantoms.geometry import HoleGrid, PhantomGeometry, Wall
from uscal.phantoms.registry import parts_builder

if TYPE_CHECKING:  # pragma: no cover
    import cadquery as cq

__all__ = [
    "DEFAULT_HOLE_DIAMETER_MM",
    "MIN_HOLE_DIAMETER_MM",
    "PhantomSolids",
    "build_solids",
    "export_step",
    "export_stl",
    "fcal31_parts",
    "frame_parts",
]

logger = logging.getLogger(__name__)

DEFAULT_HOLE_DIAMETER_MM = 1.0
"""Wire hole diameter of the published fCal models, mm."""

MIN_HOLE_DIAMETER_MM = 0.6
"""Smallest printable wire hole: an FDM 0.4 mm nozzle closes narrower holes, mm."""

MAX_HOLE_DIAMETER_MM = 3.0
"""Largest wire hole: wider holes no longer locate a 0.2-0.3 mm wire, mm."""

LABEL_DEPTH_MM = 0.4
"""Depth of the engraved column and row labels, mm."""

DIVOT_HALF_ANGLE_RAD = math.radians(45.0)
"""Half opening angle of the landmark divots (a 90 degree cone)."""

DIVOT_TIP_RADIUS_MM = 0.01
"""The divot's tip is a flat disc this wide around the landmark (a sharp cone tip
tessellates into a non-manifold fan), far below what a printer resolves, mm."""

_GLYPH_STEP_MM = 0.3
_EXTRA_MM = 0.5  # tools stick out of the faces they cut by this much (no coplanar faces)


@dataclass(frozen=True, slots=True)
class PhantomSolids:
    """The solids of a phantom, in the Phantom frame.

    ``parts`` maps a part name (``"body"``, ``"front-plate"``, ...) to its
    cadquery solid; the assembled phantom is their compound
    (:meth:`assembled`). ``build_s`` is the time the boolean work took.
    """

    name: str
    parts: dict[str, Any]
    hole_diameter_mm: float
    build_s: float = 0.0
    log: tuple[str, ...] = field(default_factory=tuple)

    def assembled(self) -> Any:
        """One cadquery Compound with every part in place."""
        import cadquery as cq

        return cq.Compound.makeCompound(list(self.parts.values()))


def _vector(point: NDArray[np.float64] | Sequence[float]) -> cq.Vector:
    import cadquery as cq

    return cq.Vector(float(point[0]), float(point[1]), float(point[2]))


def check_hole_diameter(hole_diameter_mm: float) -> float:
    """Return ``hole_diameter_mm`` or raise InputError outside the printable range."""
    value = float(hole_diameter_mm)
    if not (MIN_HOLE_DIAMETER_MM <= value <= MAX_HOLE_DIAMETER_MM):
        raise InputError(
            f"hole diameter must be within {MIN_HOLE_DIAMETER_MM:g}..{MAX_HOLE_DIAMETER_MM:g} mm "
            f"(printable, and narrow enough to locate the wire), got {value:g} mm"
        )
    return value


def _hole_tools(wall: Wall, diameter_mm: float) -> list[Any]:
    """Cylinders along the wall normal through every hole of the wall."""
    import cadquery as cq

    tools = []
    for point in wall.holes().values():
        start = point - _EXTRA_MM * wall.normal
        tools.append(
            cq.Solid.makeCylinder(
                diameter_mm / 2.0,
                wall.thickness_mm + 2 * _EXTRA_MM,
                _vector(start),
                _vector(wall.normal),
            )
        )
    return tools


def _divot_tools(geometry: PhantomGeometry, keep: Any = None) -> list[Any]:
    """90 degree cones with their tips at the landmarks, opening out of the face."""
    import cadquery as cq

    tools = []
    for lm, (normal, depth) in zip(geometry.landmarks, geometry.landmark_faces()):
        if keep is not None and not keep(lm.position_mm):
            continue
        height = depth + _EXTRA_MM
        tools.append(
            cq.Solid.makeCone(
                DIVOT_TIP_RADIUS_MM,
                DIVOT_TIP_RADIUS_MM + height * math.tan(DIVOT_HALF_ANGLE_RAD),
                height,
                _vector(lm.position_mm),
                _vector(normal),
            )
        )
    return tools


def _cut(solid: Any, tools: Sequence[Any]) -> Any:
    """``solid`` minus all ``tools`` in one OCCT boolean (no history kept).

    The same operation as ``solid.cut(*tools)``; OCCT's history of the
    modified sub-shapes, which nothing here uses, is not recorded (about 10 %
    of the time of the plates' cuts).
    """
    import cadquery as cq
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut
    from OCP.TopTools import TopTools_ListOfShape

    arguments, cutters = TopTools_ListOfShape(), TopTools_ListOfShape()
    arguments.Append(solid.wrapped)
    for tool in tools:
        cutters.Append(tool.wrapped)
    op = BRepAlgoAPI_Cut()
    op.SetArguments(arguments)
    op.SetTools(cutters)
    op.SetToFillHistory(False)
    op.SetRunParallel(True)
    op.Build()
    if not op.IsDone():
        raise RuntimeError(f"OCCT could not cut {len(tools)} tools from the solid")
    return cq.Shape.cast(op.Shape())


def _wire_hole_tools(wall: Wall, diameter_mm: float) -> list[Any]:
    """fCal 3.1 wire holes: the published triangular channel and the round hole, fused.

    Every hole of a wall has the same shape relative to its end point: the
    triangular channel slanted 20 degrees towards -x (:mod:`uscal.phantoms._fcal31`)
    and the round hole along the wall normal, both through the wall. The two
    cross each other, which is what made the plates' boolean slow when all
    476 channels and holes were cut as separate tools. Here the channel and
    the round hole are fused once, and the fused tool is placed at every
    hole by a translation (shared geometry); the tools of one wall do not
    touch each other, so the plate's cut only meets the plate's faces.
    """
    import cadquery as cq
    from OCP.gp import gp_Trsf, gp_Vec
    from OCP.TopLoc import TopLoc_Location

    holes = list(wall.holes().values())
    if not holes:
        return []
    p0 = holes[0]
    slant = math.tan(F.CHANNEL_SLANT_RAD)
    length = wall.thickness_mm + 2 * _EXTRA_MM
    start = p0 - _EXTRA_MM * wall.normal + np.array([_EXTRA_MM * slant, 0.0, 0.0])
    section = [
        start,
        start + np.array([F.CHANNEL_BASE, 0.0, 0.0]),
        start + np.array([F.CHANNEL_BASE / 2.0, 0.0, F.CHANNEL_HEIGHT]),
    ]
    channel = _prism(section, length * wall.normal + np.array([-length * slant, 0.0, 0.0]))
    # the round hole sticks out further than the channel: no coplanar end faces
    round_hole = cq.Solid.makeCylinder(
        diameter_mm / 2.0,
        wall.thickness_mm + 4 * _EXTRA_MM,
        _vector(p0 - 2 * _EXTRA_MM * wall.normal),
        _vector(wall.normal),
    )
    fused = channel.fuse(round_hole).clean()
    solids = fused.Solids()
    if len(solids) != 1:
        raise RuntimeError(f"fusing a wire channel with its round hole gave {len(solids)} solids")
    template = solids[0].wrapped
    tools = []
    for point in holes:
        shift = gp_Trsf()
        shift.SetTranslation(gp_Vec(*(point - p0).tolist()))
        tools.append(cq.Shape.cast(template.Moved(TopLoc_Location(shift))))
    return tools


def _glyph_outlines(text: str, size_mm: float) -> list[list[NDArray[np.float64]]]:
    """The glyphs of ``text`` as polygons in the text plane (centred), mm.

    One entry per glyph face: its outer loop first, then its inner loops
    (counters), each a (K, 2) array. The font's Bezier outlines are replaced
    by polylines with points at most :data:`_GLYPH_STEP_MM` apart (chord error
    about 0.01 mm at label sizes): planar side faces make the engraving's
    boolean about twice as fast.
    """
    import cadquery as cq
    from OCP.BRepTools import BRepTools_WireExplorer
    from OCP.TopAbs import TopAbs_REVERSED

    flat = cq.Compound.makeText(text, size_mm, 0.0, halign="center", valign="center")
    glyphs = []
    for face in flat.Faces():
        loops = []
        for wire in [face.outerWire(), *face.innerWires()]:
            points: list[tuple[float, float]] = []
            explorer = BRepTools_WireExplorer(wire.wrapped, face.wrapped)
            while explorer.More():
                edge = cq.Edge(explorer.Current())
                backwards = explorer.Current().Orientation() == TopAbs_REVERSED
                if edge.geomType() == "LINE":
                    samples = [0.0]
                else:
                    count = max(2, math.ceil(edge.Length() / _GLYPH_STEP_MM))
                    samples = list(np.linspace(0.0, 1.0, count, endpoint=False))
                for t in samples:
                    p = edge.positionAt(1.0 - float(t) if backwards else float(t))
                    if not points or math.dist((p.x, p.y), points[-1]) > 1e-6:
                        points.append((p.x, p.y))
                explorer.Next()
            if len(points) > 1 and math.dist(points[0], points[-1]) < 1e-6:
                points.pop()
            loops.append(np.asarray(points, dtype=np.float64))
        glyphs.append(loops)
    return glyphs


def _engraving_tools(
    wall: Wall, size_limit: tuple[NDArray[np.float64], NDArray[np.float64]]
) -> list[Any]:
    """Engraved column letters above the first row and row numbers after the last column.

    Flat-sided glyph prisms, :data:`LABEL_DEPTH_MM` deep into the wall's outer
    face and 0.1 mm out of it; each text's outline is made once per wall and
    placed in the face's plane (text x along ``normal x up``, readable from
    outside).
    """
    import cadquery as cq

    lo, hi = size_limit
    up = -wall.row_axis
    x_dir = np.cross(-wall.normal, up)
    y_dir = np.cross(wall.normal, x_dir)  # the text plane's y (cq.Plane's convention)
    depth = LABEL_DEPTH_MM + 0.1
    push = _vector(-depth * wall.normal)
    outlines: dict[tuple[str, float], list[list[NDArray[np.float64]]]] = {}
    tools = []
    for grid in wall.grids:
        for text, point, size in _label_positions(wall, grid):
            outer = point + wall.thickness_mm * wall.normal
            half = np.abs(x_dir) * size * 0.5 * len(text) + np.abs(up) * size * 0.6
            if np.any(outer - half < lo) or np.any(outer + half > hi):
                logger.warning(
                    "label %s of the %s wall does not fit on the face; left out", text, wall.name
                )
                continue
            if (text, size) not in outlines:
                outlines[text, size] = _glyph_outlines(text, size)
            origin = outer + 0.1 * wall.normal
            for loops in outlines[text, size]:
                wires = []
                for loop in loops:
                    points = origin + loop[:, :1] * x_dir + loop[:, 1:2] * y_dir
                    wires.append(
                        cq.Wire.makePolygon([cq.Vector(*p) for p in points.tolist()], close=True)
                    )
                face = cq.Face.makeFromWires(wires[0], wires[1:])
                tools.append(cq.Solid.extrudeLinear(face, push))
    return tools


def _label_positions(wall: Wall, grid: HoleGrid) -> list[tuple[str, NDArray[np.float64], float]]:
    size = min(0.5 * min(grid.column_pitch_mm, grid.row_pitch_mm), 4.0)
    out = []
    for i, column in enumerate(grid.columns):
        letter = column if wall.name == "front" else column.lower()
        point = (
            grid.origin_mm
            + i * grid.column_pitch_mm * wall.column_axis
            - 0.9 * grid.row_pitch_mm * wall.row_axis
        )
        out.append((letter, point, size))
    last = len(grid.columns) - 1 + 0.9 * max(1.0, grid.row_pitch_mm / grid.column_pitch_mm)
    for j, row in enumerate(grid.rows):
        point = (
            grid.origin_mm
            + last * grid.column_pitch_mm * wall.column_axis
            + j * grid.row_pitch_mm * wall.row_axis
        )
        out.append((str(row), point, size))
    return out


def frame_parts(geometry: PhantomGeometry, diameter_mm: float, labels: bool) -> dict[str, Any]:
    """The ``"frame"`` style: one part ``"body"`` (the frame with both walls' wire holes of
    ``diameter_mm``, landmark divots and, when ``labels``, engraved labels), Phantom frame, mm."""
    import cadquery as cq

    body = geometry.body
    lo, hi = body.outer_min_mm, body.outer_max_mm
    solid = cq.Solid.makeBox(*(hi - lo).tolist(), pnt=_vector(lo))
    clo = body.cavity_min_mm.copy()
    chi = body.cavity_max_mm.copy()
    clo[2] -= 1.0
    chi[2] += 1.0
    tools = [cq.Solid.makeBox(*(chi - clo).tolist(), pnt=_vector(clo))]
    for wall in geometry.walls:
        tools += _hole_tools(wall, diameter_mm)
        if labels:
            tools += _engraving_tools(wall, (lo, hi))
    tools += _divot_tools(geometry)
    return {"body": _cut(solid, tools)}


def _prism(section: Sequence[Sequence[float]], vector: Sequence[float]) -> Any:
    """A prism: the closed polygon ``section`` (3D points) swept along ``vector``."""
    import cadquery as cq

    wire = cq.Wire.makePolygon([cq.Vector(*map(float, p)) for p in section], close=True)
    face = cq.Face.makeFromWires(wire)
    return cq.Solid.extrudeLinear(face, cq.Vector(*map(float, vector)))


def _tongue_section(
    axis: str, position: float, y_face: float, outward: float, grow: float
) -> list[list[float]]:
    """Triangle of a V tongue/groove in the plane normal to its axis (base on y = y_face)."""
    half = F.TONGUE_BASE / 2.0 + grow
    height = F.TONGUE_HEIGHT + grow
    back = _EXTRA_MM  # base pushed behind the face so the tool overlaps it
    scale = 1.0 + back / height
    if axis == "x":  # section in the y-z plane at x = 0 (swept along x later)
        return [
            [0.0, y_face - outward * back, position - half * scale],
            [0.0, y_face - outward * back, position + half * scale],
            [0.0, y_face + outward * height, position],
        ]
    return [
        [position - half * scale, y_face - outward * back, 0.0],
        [position + half * scale, y_face - outward * back, 0.0],
        [position, y_face + outward * height, 0.0],
    ]


def _tongue(
    axis: str,
    position: float,
    y_face: float,
    outward: float,
    grow: float,
    start: float,
    stop: float,
) -> Any:
    section = _tongue_section(axis, position, y_face, outward, grow)
    for p in section:
        p[0 if axis == "x" else 2] = start
    vector = [stop - start, 0.0, 0.0] if axis == "x" else [0.0, 0.0, stop - start]
    return _prism(section, vector)


def _peg(x: float, z: float, y_face: float, outward: float, spec: tuple[Any, ...]) -> Any:
    import cadquery as cq

    _, stem_d, head_d, stem_len, head_len, fillet = spec
    direction = cq.Vector(0.0, outward, 0.0)
    stem = cq.Solid.makeCylinder(
        stem_d / 2, stem_len + _EXTRA_MM, cq.Vector(x, y_face - outward * _EXTRA_MM, z), direction
    )
    head = cq.Solid.makeCylinder(
        head_d / 2, head_len, cq.Vector(x, y_face + outward * stem_len, z), direction
    )
    far_y = y_face + outward * (stem_len + head_len)
    edges = [e for e in head.Edges() if abs(e.Center().y - far_y) < 1e-6]
    if fillet > 0 and edges:
        head = head.fillet(fillet, edges)
    return stem.fuse(head)


def _tiled_box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> Any:
    """A box whose large faces are split into tiles (glued boxes, one solid).

    The tiles make OCCT's mesher much faster on plates with hundreds of holes
    (each planar face holds fewer hole loops); the split faces are coplanar
    and invisible in the STL.
    """
    import cadquery as cq
    from OCP.BOPAlgo import BOPAlgo_GlueShift
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Fuse
    from OCP.TopTools import TopTools_ListOfShape

    xs = [x0, *[x for x in F.TILE_X if x0 < x < x1], x1]
    zs = [z0, *[z for z in F.TILE_Z if z0 < z < z1], z1]
    boxes = [
        cq.Solid.makeBox(b - a, y1 - y0, d - c, pnt=cq.Vector(a, y0, c))
        for a, b in itertools.pairwise(xs)
        for c, d in itertools.pairwise(zs)
    ]
    if len(boxes) == 1:
        return boxes[0]
    op = BRepAlgoAPI_Fuse()
    arguments, tools = TopTools_ListOfShape(), TopTools_ListOfShape()
    arguments.Append(boxes[0].wrapped)
    for box in boxes[1:]:
        tools.Append(box.wrapped)
    op.SetArguments(arguments)
    op.SetTools(tools)
    op.SetGlue(BOPAlgo_GlueShift)
    op.SetRunParallel(False)
    op.Build()
    if not op.IsDone():
        raise RuntimeError("OCCT could not glue the plate's tiles")
    solids = cq.Shape.cast(op.Shape()).Solids()
    if len(solids) != 1:
        raise RuntimeError(f"gluing the plate's tiles gave {len(solids)} solids")
    return solids[0]


def _edge_round_tool(y_inner: float, outward: float, radius: float) -> Any:
    """What rounding the plate's inner bottom edge (along x) with ``radius`` removes."""
    import cadquery as cq

    y_centre = y_inner + outward * radius
    y_lo, y_hi = sorted((y_centre, y_inner - outward * _EXTRA_MM))
    length = F.X_MAX - F.X_MIN + 2.0
    corner = cq.Solid.makeBox(
        length,
        y_hi - y_lo,
        radius + _EXTRA_MM,
        pnt=cq.Vector(F.X_MIN - 1.0, y_lo, F.Z_MIN - _EXTRA_MM),
    )
    disc = cq.Solid.makeCylinder(
        radius,
        length + 2.0,
        cq.Vector(F.X_MIN - 2.0, y_centre, F.Z_MIN + radius),
        cq.Vector(1.0, 0.0, 0.0),
    )
    return corner.cut(disc)


def _fcal31_plate(geometry: PhantomGeometry, wall: Wall, diameter_mm: float, labels: bool) -> Any:
    """One fCal 3.1 plate: tiled box, pegs, then every hole, groove and label in one cut."""
    import cadquery as cq

    outward = float(wall.normal[1])  # -1 front, +1 back
    y_inner = wall.inner_offset_mm * outward
    y_outer = y_inner + outward * wall.thickness_mm
    y0 = min(y_inner, y_outer)
    plate = _tiled_box(F.X_MIN, F.X_MAX, y0, y0 + wall.thickness_mm, F.Z_MIN, F.Z_MAX)
    pegs = F.FRONT_PEGS if wall.name == "front" else F.BACK_PEGS
    # no clean(): merging coplanar faces would undo the tiles
    plate = plate.fuse(*[_peg(x, z, y_outer, outward, pegs) for x, z in pegs[0]])
    tools = _wire_hole_tools(wall, diameter_mm)
    tools.append(_edge_round_tool(y_inner, outward, F.INNER_BOTTOM_FILLET))
    for x0, x1, z0, z1, axis, positions, (px, pz) in F.BLOCKS.values():
        for position in positions:
            if axis == "x":
                start, stop = (x0 - 1.0, x1) if x0 <= F.X_MIN else (x0, x1 + 1.0)
            else:
                start, stop = z0, z1 + 1.0
            tools.append(_tongue(axis, position, y_inner, outward, F.GROOVE_CLEARANCE, start, stop))
        tools.append(
            cq.Solid.makeCylinder(
                (F.PIN_DIAMETER + F.PIN_CLEARANCE) / 2,
                wall.thickness_mm + 2 * _EXTRA_MM,
                cq.Vector(px, y_inner - outward * _EXTRA_MM, pz),
                cq.Vector(0.0, outward, 0.0),
            )
        )
    if wall.name == "back":
        hx, hz, hd = F.BACK_EXTRA_HOLE
        tools.append(
            cq.Solid.makeCylinder(
                hd / 2,
                wall.thickness_mm + 2 * _EXTRA_MM,
                cq.Vector(hx, y_inner - outward * _EXTRA_MM, hz),
                cq.Vector(0.0, outward, 0.0),
            )
        )
    y_lo, y_hi = sorted((y_inner, y_outer))
    tools += _divot_tools(geometry, keep=lambda p, a=y_lo, b=y_hi: a < p[1] < b)
    if labels:
        lo = np.array([F.X_MIN, y_lo, F.Z_MIN])
        hi = np.array([F.X_MAX, y_hi, F.Z_MAX])
        tools += _engraving_tools(wall, (lo - 1.0, hi + 1.0))
    solids = _cut(plate, tools).Solids()
    if len(solids) != 1:
        raise RuntimeError(f"the {wall.name} plate came out as {len(solids)} solids")
    return solids[0]


def fcal31_parts(geometry: PhantomGeometry, diameter_mm: float, labels: bool) -> dict[str, Any]:
    """The ``"fcal-3.1"`` style: the eight printable parts of the published fCal 3.1 model
    (two wire plates, six end blocks) with wire holes of ``diameter_mm``, Phantom frame, mm."""
    import cadquery as cq

    parts: dict[str, Any] = {}
    for wall in geometry.walls:
        parts[f"{wall.name}-plate"] = _fcal31_plate(geometry, wall, diameter_mm, labels)
    y_front = -geometry.front.inner_offset_mm
    y_back = geometry.back.inner_offset_mm
    for name, (x0, x1, z0, z1, axis, positions, (px, pz)) in F.BLOCKS.items():
        block = cq.Solid.makeBox(x1 - x0, y_back - y_front, z1 - z0, pnt=cq.Vector(x0, y_front, z0))
        tongues = []
        for position in positions:
            start, stop = (x0, x1) if axis == "x" else (z0, z1)
            tongues.append(_tongue(axis, position, y_front, -1.0, 0.0, start, stop))
            tongues.append(_tongue(axis, position, y_back, 1.0, 0.0, start, stop))
        block = block.fuse(*tongues).clean()
        tools = [
            cq.Solid.makeCylinder(
                F.PIN_DIAMETER / 2,
                y_back - y_front + 2 * F.TONGUE_HEIGHT,
                cq.Vector(px, y_front - F.TONGUE_HEIGHT - 0.5, pz),
                cq.Vector(0.0, 1.0, 0.0),
            )
        ]
        if name == "block-marked-upper":
            for hx, hy, hd in F.UPPER_BLOCK_ROUND_HOLES:
                tools.append(
                    cq.Solid.makeCylinder(
                        hd / 2, z1 - z0 + 2.0, cq.Vector(hx, hy, z0 - 1.0), cq.Vector(0.0, 0.0, 1.0)
                    )
                )
            for sx0, sx1, sy0, sy1 in F.UPPER_BLOCK_SQUARE_HOLES:
                tools.append(
                    cq.Solid.makeBox(
                        sx1 - sx0, sy1 - sy0, z1 - z0 + 2.0, pnt=cq.Vector(sx0, sy0, z0 - 1.0)
                    )
                )
        parts[name] = block.cut(*tools).clean()
    return parts


def build_solids(
    geometry: PhantomGeometry,
    *,
    hole_diameter_mm: float = DEFAULT_HOLE_DIAMETER_MM,
    labels: bool = True,
) -> PhantomSolids:
    """Build the phantom's solids in the Phantom frame.

    Parameters
    ----------
    geometry : the phantom (:func:`uscal.phantoms.builtin.builtin_phantom`, a spec).
    hole_diameter_mm : wire hole diameter, mm
        (:data:`MIN_HOLE_DIAMETER_MM` .. :data:`MAX_HOLE_DIAMETER_MM`).
    labels : engrave the column and row labels.

    Returns
    -------
    PhantomSolids
        The parts of the geometry's style (:data:`uscal.phantoms.registry.PHANTOM_STYLES`):
        one part ``"body"`` for a frame phantom; for ``fcal-3.1`` the eight
        printable parts of the published model (two plates, six end blocks).

    Raises
    ------
    InputError
        Hole diameter out of range, a style missing from
        :data:`uscal.phantoms.registry.PHANTOM_STYLES`.
    """
    diameter = check_hole_diameter(hole_diameter_mm)
    build_parts = parts_builder(geometry.style)
    start = time.perf_counter()
    parts = build_parts(geometry, diameter, labels)
    elapsed = time.perf_counter() - start
    logger.info("built %s (%d parts) in %.1f s", geometry.name, len(parts), elapsed)
    return PhantomSolids(
        name=geometry.name, parts=parts, hole_diameter_mm=diameter, build_s=elapsed
    )


def export_stl(
    shape: Any,
    path: str | os.PathLike[str],
    *,
    tolerance_mm: float = 0.05,
    angular_tolerance_rad: float = 0.5,
) -> Path:
    """Tessellate ``shape`` and write a binary STL atomically (Phantom frame, mm).

    ``tolerance_mm`` is the largest distance between the triangles and the
    true surface; ``angular_tolerance_rad`` the largest angle between
    neighbouring triangles of a curved face.
    """
    if not (tolerance_mm > 0 and angular_tolerance_rad > 0):
        raise InputError("STL tolerances must be > 0")
    target = Path(path)
    with atomic_path(target) as tmp:
        ok = shape.exportStl(str(tmp), tolerance_mm, angular_tolerance_rad, relative=False)
        if ok is False or not tmp.exists() or tmp.stat().st_size == 0:
            raise RuntimeError(f"cadquery could not write {target}")
    return target


def export_step(shape: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``shape`` as a STEP file atomically (Phantom frame, mm)."""
    target = Path(path)
    with atomic_path(target) as tmp:
        status = shape.exportStep(str(tmp))
        if not tmp.exists() or tmp.stat().st_size == 0:
            raise RuntimeError(f"cadquery could not write {target} (status {status})")
    return target
