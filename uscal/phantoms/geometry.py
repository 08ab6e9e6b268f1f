"""Parametric N-wire phantom geometry: hole grids, wiring, patterns, landmarks, body.

One description yields both the wire coordinates (the PLUS
``<PhantomDefinition>``, :attr:`PhantomGeometry.definition`) and the printable
solid (:mod:`uscal.phantoms.cad`), so the two agree by construction.

Model (Phantom frame, mm):

- A :class:`Wall` is a plate between the probe's water bath and the wires'
  anchors. Its *inner face* (the face towards the wires) is a plane with a
  unit ``normal`` pointing out of the cavity into the wall; the wall is
  ``thickness_mm`` thick along it. For fCal the front wall's inner face is
  y = 0 (normal -y) and the back wall's is y = 40 (normal +y).
- A :class:`HoleGrid` is a block of holes on a wall: lettered columns (front
  wall upper case, back wall lower case), numbered rows, a column pitch along
  the wall's ``column_axis`` and a row pitch along its ``row_axis``. A wall may
  hold several blocks (fCal 3.1: rows 1-5 at 5 mm pitch, rows 6-14 at 10 mm).
  Hole ``G1`` is column G, row 1; its position is the point where the wire
  leaves the inner face (the wire end point of the PLUS definition).
- The wiring is a list of N-wire patterns, three PLUS wire names each (side,
  diagonal, side). The name is ``[index:]FRONT_back``, e.g. ``7:G1_g1`` =
  front hole G1 to back hole g1; the part after the colon names the holes.
- Landmarks are stylus divots: a name and the position of the divot's tip
  (the bottom of a cone cut into an outer face of the body).
- The body is a box frame (:class:`FrameBody`): the two walls and two end
  blocks around an open cavity (the probe looks through the open top).

Checks (:meth:`PhantomGeometry.check`): every hole of the wiring exists on
its wall's grid, PLUS's pattern rules (side wires parallel, the diagonal meets
the side wires' lines, coplanar patterns), the patterns lie in parallel
planes, every wire runs inside the cavity from wall to wall, every hole lies
on its wall with room around it, every landmark lies just under an outer face.
Errors are :class:`uscal._errors.PhantomGeometryError` and name the wire,
hole or landmark at fault.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import PhantomGeometryError
from uscal.phantoms._checks import check_definition
from uscal.phantoms.model import Landmark, NWirePattern, PhantomDefinition, Wire

__all__ = [
    "FrameBody",
    "HoleGrid",
    "LandmarkSpec",
    "PhantomGeometry",
    "Wall",
    "parse_wire_name",
]

_WIRE_NAME = re.compile(r"^(?:(?P<index>[^:]+):)?(?P<front>[A-Za-z]+\d+)_(?P<back>[A-Za-z]+\d+)$")
_HOLE_NAME = re.compile(r"^(?P<column>[A-Za-z]+)(?P<row>\d+)$")

MIN_WALL_MARGIN_MM = 1.0
"""Least distance from a hole's centre to the edge of its wall's inner face, mm."""

MAX_LANDMARK_DEPTH_MM = 3.0
"""Deepest allowed divot: a landmark more than this under its face is refused, mm."""


def _vec(value: ArrayLike, what: str) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise PhantomGeometryError(f"{what} must be 3 finite numbers (mm), got {value!r}")
    arr = arr.copy()
    arr.flags.writeable = False
    return arr


def _unit(value: ArrayLike, what: str) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.linalg.norm(arr) == 0:
        raise PhantomGeometryError(f"{what} must be a non-zero 3-vector, got {value!r}")
    arr = arr / np.linalg.norm(arr)
    arr.flags.writeable = False
    return arr


def _letters(columns: str, what: str) -> str:
    if not columns or not columns.isalpha() or len(set(columns.upper())) != len(columns):
        raise PhantomGeometryError(
            f"{what}: columns must be distinct letters such as 'ABCDEFG', got {columns!r}"
        )
    return columns.upper()


def parse_wire_name(name: str) -> tuple[str, str]:
    """Front and back hole names of a PLUS wire name: ``"7:G1_g1"`` -> ``("G1", "g1")``.

    Raises
    ------
    PhantomGeometryError
        The name is not ``[index:]FRONT_back`` (front column upper case, back
        column lower case, e.g. ``G1_g1``).
    """
    match = _WIRE_NAME.match(name)
    if match is None:
        raise PhantomGeometryError(
            f"wire {name}: the name must be '[index:]FRONT_back' such as '7:G1_g1' "
            "(front hole G1, back hole g1)"
        )
    front, back = match.group("front"), match.group("back")
    if not front[0].isupper() or not back[0].islower():
        raise PhantomGeometryError(
            f"wire {name}: the front hole is written in upper case and the back hole in "
            f"lower case ('G1_g1'), got {front}_{back}"
        )
    return front, back


@dataclass(frozen=True, slots=True)
class HoleGrid:
    """A block of holes on a wall: lettered columns x numbered rows, regular pitch.

    Parameters
    ----------
    columns : str
        Column letters in order along the wall's ``column_axis`` (``"ABCDEFGHIJKLMNOPQ"``);
        written upper case, looked up case-insensitively.
    rows : tuple of int
        Row numbers in order along the wall's ``row_axis`` (``(1, 2, 3, 4, 5)``).
    origin_mm : (3,) ndarray of float, mm, Phantom frame
        Hole ``columns[0]``, ``rows[0]`` on the wall's inner face.
    column_pitch_mm, row_pitch_mm : float, mm
        Distance between neighbouring columns and rows.
    """

    columns: str
    rows: tuple[int, ...]
    origin_mm: NDArray[np.float64]
    column_pitch_mm: float
    row_pitch_mm: float

    @classmethod
    def create(
        cls,
        *,
        columns: str,
        rows: Sequence[int],
        origin_mm: ArrayLike,
        column_pitch_mm: float,
        row_pitch_mm: float,
    ) -> HoleGrid:
        """Validated constructor (letters distinct, rows distinct integers, pitches > 0)."""
        cols = _letters(columns, "hole grid")
        row_tuple = tuple(int(r) for r in rows)
        if not row_tuple or len(set(row_tuple)) != len(row_tuple) or min(row_tuple) < 0:
            raise PhantomGeometryError(
                f"hole grid: rows must be distinct numbers >= 0, got {rows!r}"
            )
        for label, pitch in (("column_pitch_mm", column_pitch_mm), ("row_pitch_mm", row_pitch_mm)):
            if not (np.isfinite(pitch) and pitch > 0):
                raise PhantomGeometryError(f"hole grid: {label} must be > 0, got {pitch!r}")
        return cls(
            cols,
            row_tuple,
            _vec(origin_mm, "hole grid origin_mm"),
            float(column_pitch_mm),
            float(row_pitch_mm),
        )


@dataclass(frozen=True, slots=True)
class Wall:
    """A wall that anchors one end of every wire.

    Parameters
    ----------
    name : ``"front"`` (holes named upper case) or ``"back"`` (lower case).
    normal : (3,) unit vector
        Normal of the inner face, pointing from the cavity into the wall.
    thickness_mm : float, mm
        Wall thickness along ``normal``; the outer face is ``thickness_mm`` beyond the inner face.
    column_axis, row_axis : (3,) unit vectors in the face
        Direction of increasing column letter and of increasing row number.
    grids : tuple of HoleGrid
        The hole blocks; their origins lie on the inner face.
    """

    name: str
    normal: NDArray[np.float64]
    thickness_mm: float
    column_axis: NDArray[np.float64]
    row_axis: NDArray[np.float64]
    grids: tuple[HoleGrid, ...]

    @classmethod
    def create(
        cls,
        *,
        name: str,
        normal: ArrayLike,
        thickness_mm: float,
        column_axis: ArrayLike,
        row_axis: ArrayLike,
        grids: Sequence[HoleGrid],
    ) -> Wall:
        """Validated constructor: axes orthogonal and in the face, grids coplanar, holes unique."""
        if name not in ("front", "back"):
            raise PhantomGeometryError(f"wall name must be 'front' or 'back', got {name!r}")
        n = _unit(normal, f"{name} wall normal")
        u = _unit(column_axis, f"{name} wall column_axis")
        v = _unit(row_axis, f"{name} wall row_axis")
        if abs(u @ n) > 1e-9 or abs(v @ n) > 1e-9 or abs(u @ v) > 1e-9:
            raise PhantomGeometryError(
                f"{name} wall: column_axis and row_axis must be orthogonal and lie in the face"
            )
        if not (np.isfinite(thickness_mm) and thickness_mm > 0):
            raise PhantomGeometryError(
                f"{name} wall: thickness_mm must be > 0, got {thickness_mm!r}"
            )
        if not grids:
            raise PhantomGeometryError(f"{name} wall: no hole grid")
        wall = cls(name, n, float(thickness_mm), u, v, tuple(grids))
        offsets = [float(g.origin_mm @ n) for g in wall.grids]
        if max(offsets) - min(offsets) > 1e-9:
            raise PhantomGeometryError(f"{name} wall: the hole grids' origins are not in one plane")
        seen: set[str] = set()
        for grid in wall.grids:
            for column in grid.columns:
                for row in grid.rows:
                    hole = wall._hole_name(column, row)
                    if hole in seen:
                        raise PhantomGeometryError(f"{name} wall: hole {hole} is defined twice")
                    seen.add(hole)
        return wall

    @property
    def inner_offset_mm(self) -> float:
        """Signed distance of the inner face from the origin along ``normal``, mm."""
        return float(self.grids[0].origin_mm @ self.normal)

    def _hole_name(self, column: str, row: int) -> str:
        letter = column.upper() if self.name == "front" else column.lower()
        return f"{letter}{row}"

    def holes(self) -> dict[str, NDArray[np.float64]]:
        """All holes: name (``"G1"`` / ``"g1"``) -> (3,) centre on the inner face, mm."""
        out: dict[str, NDArray[np.float64]] = {}
        for grid in self.grids:
            for i, column in enumerate(grid.columns):
                for j, row in enumerate(grid.rows):
                    out[self._hole_name(column, row)] = self._position(grid, i, j)
        return out

    def _position(self, grid: HoleGrid, i: int, j: int) -> NDArray[np.float64]:
        point = (
            grid.origin_mm
            + (i * grid.column_pitch_mm) * self.column_axis
            + (j * grid.row_pitch_mm) * self.row_axis
        )
        point.flags.writeable = False
        return point

    def hole(self, name: str, *, wire: str | None = None) -> NDArray[np.float64]:
        """Centre of hole ``name`` on the inner face, (3,) mm.

        Raises
        ------
        PhantomGeometryError
            No such hole on this wall (the message names ``wire`` when given and
            lists the wall's columns and rows).
        """
        match = _HOLE_NAME.match(name)
        if match is not None and self._hole_name(match.group("column"), 0)[:-1] == match.group(
            "column"
        ):
            column, row = match.group("column").upper(), int(match.group("row"))
            for grid in self.grids:
                if column in grid.columns and row in grid.rows:
                    return self._position(grid, grid.columns.index(column), grid.rows.index(row))
        where = f"wire {wire}: " if wire else ""
        blocks = "; ".join(
            f"columns {self._hole_name(g.columns[0], 0)[0]}-{self._hole_name(g.columns[-1], 0)[0]}"
            f" rows {g.rows[0]}-{g.rows[-1]}"
            for g in self.grids
        )
        raise PhantomGeometryError(
            f"{where}{self.name} hole {name} is not on the {self.name} wall ({blocks})"
        )


@dataclass(frozen=True, slots=True)
class FrameBody:
    """Box-frame body: two walls and two end blocks around an open cavity (mm, Phantom frame).

    ``outer_min_mm`` / ``outer_max_mm`` bound the body; ``cavity_min_mm`` /
    ``cavity_max_mm`` bound the open cavity between the walls' inner faces and
    the end blocks' inner faces. The cavity runs through the body along z
    (open top and bottom), so its z limits equal the body's.
    """

    outer_min_mm: NDArray[np.float64]
    outer_max_mm: NDArray[np.float64]
    cavity_min_mm: NDArray[np.float64]
    cavity_max_mm: NDArray[np.float64]

    @classmethod
    def create(
        cls,
        *,
        outer_min_mm: ArrayLike,
        outer_max_mm: ArrayLike,
        cavity_min_mm: ArrayLike,
        cavity_max_mm: ArrayLike,
    ) -> FrameBody:
        """Validated constructor: the cavity lies strictly inside the body in x and y."""
        lo, hi = _vec(outer_min_mm, "body outer_min_mm"), _vec(outer_max_mm, "body outer_max_mm")
        clo = _vec(cavity_min_mm, "body cavity_min_mm")
        chi = _vec(cavity_max_mm, "body cavity_max_mm")
        if np.any(hi <= lo) or np.any(chi <= clo):
            raise PhantomGeometryError("body: every max must be larger than its min")
        if np.any(clo[:2] <= lo[:2]) or np.any(chi[:2] >= hi[:2]):
            raise PhantomGeometryError("body: the cavity must lie inside the body in x and y")
        return cls(lo, hi, clo, chi)

    @property
    def size_mm(self) -> NDArray[np.float64]:
        """(3,) outer size, mm."""
        return self.outer_max_mm - self.outer_min_mm


@dataclass(frozen=True, slots=True)
class LandmarkSpec:
    """A stylus divot: PLUS landmark name and tip position (Phantom frame, mm)."""

    name: str
    position_mm: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PhantomGeometry:
    """A complete parametric N-wire phantom.

    Build it with :meth:`create` (which runs :meth:`check`) or from a spec
    (:func:`uscal.phantoms.spec.phantom_from_spec`). :attr:`definition` is the
    PLUS ``<PhantomDefinition>``; :mod:`uscal.phantoms.cad` makes the solid.

    Parameters
    ----------
    name : short identifier (``"fcal-2.0"``).
    front, back : Wall
        The walls that anchor the wires' front and back end points.
    patterns : tuple of (str, str, str)
        PLUS wire names of each N-wire, side - diagonal - side (PLUS order).
    landmarks : tuple of LandmarkSpec
        Stylus divots, in PLUS order.
    body : FrameBody
        The outer body (the fCal 3.1 model adds its published parts on top, see
        :mod:`uscal.phantoms.builtin`).
    description : dict
        ``<Description>`` attributes of the PLUS definition.
    """

    name: str
    front: Wall
    back: Wall
    patterns: tuple[tuple[str, str, str], ...]
    landmarks: tuple[LandmarkSpec, ...]
    body: FrameBody
    description: dict[str, str] = field(default_factory=dict)
    style: str = "frame"

    @classmethod
    def create(
        cls,
        *,
        name: str,
        front: Wall,
        back: Wall,
        patterns: Sequence[Sequence[str]],
        landmarks: Sequence[LandmarkSpec] | Mapping[str, ArrayLike] = (),
        body: FrameBody,
        description: Mapping[str, str] | None = None,
        style: str = "frame",
    ) -> PhantomGeometry:
        """Build and :meth:`check` a phantom; see the class docstring for the parameters."""
        if front.name != "front" or back.name != "back":
            raise PhantomGeometryError("front and back walls must be named 'front' and 'back'")
        pattern_tuple = []
        for index, pattern in enumerate(patterns, start=1):
            names = tuple(str(n) for n in pattern)
            if len(names) != 3:
                raise PhantomGeometryError(
                    f"pattern {index}: an N-wire has exactly 3 wires (side, diagonal, side), "
                    f"got {len(names)}: {', '.join(names)}"
                )
            pattern_tuple.append((names[0], names[1], names[2]))
        if isinstance(landmarks, Mapping):
            landmark_tuple = tuple(
                LandmarkSpec(str(k), _vec(v, f"landmark {k}")) for k, v in landmarks.items()
            )
        else:
            landmark_tuple = tuple(landmarks)
        geometry = cls(
            name=name,
            front=front,
            back=back,
            patterns=tuple(pattern_tuple),
            landmarks=landmark_tuple,
            body=body,
            description=dict(description or {}),
            style=style,
        )
        geometry.check()
        return geometry

    # --- derived geometry -------------------------------------------------

    @property
    def walls(self) -> tuple[Wall, Wall]:
        """(front, back)."""
        return (self.front, self.back)

    def wire_holes(self) -> tuple[tuple[str, str, str], ...]:
        """(wire name, front hole, back hole) for every wire in PLUS order."""
        out = []
        for pattern in self.patterns:
            for name in pattern:
                front, back = parse_wire_name(name)
                out.append((name, front, back))
        return tuple(out)

    def used_holes(self) -> dict[str, set[str]]:
        """Holes the wiring uses: ``{"front": {...}, "back": {...}}``."""
        used: dict[str, set[str]] = {"front": set(), "back": set()}
        for _, front, back in self.wire_holes():
            used["front"].add(front)
            used["back"].add(back)
        return used

    @property
    def definition(self) -> PhantomDefinition:
        """The PLUS phantom definition: wire end points on the walls' inner faces, landmarks."""
        patterns = []
        for pattern in self.patterns:
            wires = []
            for name in pattern:
                front, back = parse_wire_name(name)
                wires.append(
                    Wire(
                        name=name,
                        front_mm=self.front.hole(front, wire=name),
                        back_mm=self.back.hole(back, wire=name),
                    )
                )
            patterns.append(NWirePattern(wires=(wires[0], wires[1], wires[2])))
        landmarks = tuple(Landmark(lm.name, lm.position_mm) for lm in self.landmarks)
        return PhantomDefinition(
            patterns=tuple(patterns), landmarks=landmarks, description=dict(self.description)
        )

    def landmark_faces(self) -> tuple[tuple[NDArray[np.float64], float], ...]:
        """Per landmark: outward unit normal of the body face it lies under, and its depth (mm)."""
        lo, hi = self.body.outer_min_mm, self.body.outer_max_mm
        out = []
        for lm in self.landmarks:
            p = lm.position_mm
            depths = np.concatenate([p - lo, hi - p])  # distance under each of the 6 faces
            k = int(np.argmin(depths))
            normal = np.zeros(3)
            normal[k % 3] = -1.0 if k < 3 else 1.0
            out.append((normal, float(depths[k])))
        return tuple(out)

    # --- checks -----------------------------------------------------------

    def check(self) -> None:
        """Raise PhantomGeometryError unless the phantom can be built and strung.

        Checks, in order: wire names and holes exist on the grids; PLUS's
        pattern rules and parallel pattern planes; the walls' inner faces face
        each other across the cavity; every hole lies on its wall's face inside
        the body (with :data:`MIN_WALL_MARGIN_MM` to spare) and every wire runs
        inside the cavity; landmarks lie 0 < depth <= :data:`MAX_LANDMARK_DEPTH_MM`
        under an outer face.
        """
        if not self.patterns:
            raise PhantomGeometryError(f"phantom {self.name}: the wiring has no N-wire pattern")
        for name, front, back in self.wire_holes():
            self.front.hole(front, wire=name)
            self.back.hole(back, wire=name)
        definition = self.definition
        check_definition(definition, parallel_planes=True)
        body = self.body
        for wall in self.walls:
            axis = int(np.argmax(np.abs(wall.normal)))
            if abs(abs(wall.normal[axis]) - 1.0) > 1e-12 or axis != 1:
                raise PhantomGeometryError(
                    f"{wall.name} wall: a frame body needs walls normal to y, got normal "
                    f"{wall.normal.tolist()}"
                )
        front_y = -self.front.inner_offset_mm if self.front.normal[1] < 0 else None
        back_y = self.back.inner_offset_mm if self.back.normal[1] > 0 else None
        if front_y is None or back_y is None:
            raise PhantomGeometryError(
                "the front wall's normal must point to -y and the back wall's to +y "
                "(inner faces towards the cavity)"
            )
        if not (
            np.isclose(front_y, body.cavity_min_mm[1]) and np.isclose(back_y, body.cavity_max_mm[1])
        ):
            raise PhantomGeometryError(
                f"body: the cavity's y range {body.cavity_min_mm[1]:g}..{body.cavity_max_mm[1]:g} "
                f"must run between the walls' inner faces y = {front_y:g} and y = {back_y:g}"
            )
        if not (
            np.isclose(front_y - self.front.thickness_mm, body.outer_min_mm[1])
            and np.isclose(back_y + self.back.thickness_mm, body.outer_max_mm[1])
        ):
            raise PhantomGeometryError(
                f"body: its y range {body.outer_min_mm[1]:g}..{body.outer_max_mm[1]:g} must match "
                f"the walls' outer faces y = {front_y - self.front.thickness_mm:g} and "
                f"y = {back_y + self.back.thickness_mm:g}"
            )
        lo = body.cavity_min_mm + MIN_WALL_MARGIN_MM
        hi = body.cavity_max_mm - MIN_WALL_MARGIN_MM
        for wire in definition.wires:
            for label, point in (("front", wire.front_mm), ("back", wire.back_mm)):
                for axis in (0, 2):
                    if not (lo[axis] <= point[axis] <= hi[axis]):
                        raise PhantomGeometryError(
                            f"wire {wire.name}: its {label} end point "
                            f"({', '.join(f'{c:g}' for c in point)}) is outside the body: "
                            f"{'xyz'[axis]} must be within {lo[axis]:g}..{hi[axis]:g} mm "
                            f"(cavity {body.cavity_min_mm[axis]:g}..{body.cavity_max_mm[axis]:g} "
                            f"less {MIN_WALL_MARGIN_MM:g} mm)"
                        )
        for wall in self.walls:
            for hole, point in wall.holes().items():
                for axis in (0, 2):
                    if not (lo[axis] <= point[axis] <= hi[axis]):
                        raise PhantomGeometryError(
                            f"{wall.name} hole {hole} at "
                            f"({', '.join(f'{c:g}' for c in point)}) is outside the body: "
                            f"{'xyz'[axis]} must be within {lo[axis]:g}..{hi[axis]:g} mm"
                        )
        names = set()
        for lm, (_, depth) in zip(self.landmarks, self.landmark_faces()):
            if lm.name in names:
                raise PhantomGeometryError(f"landmark {lm.name}: the name is used twice")
            names.add(lm.name)
            inside = np.all(lm.position_mm > body.outer_min_mm) and np.all(
                lm.position_mm < body.outer_max_mm
            )
            if not inside or not (0.0 < depth <= MAX_LANDMARK_DEPTH_MM):
                raise PhantomGeometryError(
                    f"landmark {lm.name}: its divot tip "
                    f"({', '.join(f'{c:g}' for c in lm.position_mm)}) must lie "
                    f"0..{MAX_LANDMARK_DEPTH_MM:g} mm under an outer face of the body, "
                    f"got {depth:g} mm" + ("" if inside else " (outside the body)")
                )
