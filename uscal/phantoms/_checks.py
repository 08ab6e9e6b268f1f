"""Geometry rules of N-wire phantom definitions, as PLUS enforces them.

PLUS (``PlusFidPatternRecognition::ReadPhantomDefinition``, ``PlusFidLabeling``)
refuses a ``<PhantomDefinition>`` whose N-wire patterns break these rules:

- the side wires 1 and 3 of a pattern are parallel: ``|d1 x d3| <= 0.001`` for
  the unit directions;
- the diagonal wire 2 meets the lines of wires 1 and 3 (closest distance of the
  infinite lines ``<= 1e-6`` mm);
- the end points of a pattern are coplanar (within 0.001 mm).

Its documentation adds one more rule that the labelling relies on: the
patterns lie in parallel planes, one N per plane. :func:`check_parallel_planes`
checks it for phantoms that uscal builds (the reader of PLUS files does not
enforce it, as PLUS does not).

Each checker raises :class:`uscal._errors.PhantomGeometryError` with a message
that names the pattern and the wires at fault; callers that read a file put
the file name in front.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uscal._errors import PhantomGeometryError
from uscal.phantoms.model import NWirePattern, PhantomDefinition, Wire, closest_points_of_lines

PARALLEL_TOLERANCE = 1e-3
"""Largest ``|d1 x d3|`` of the unit side-wire directions (PLUS: 0.001)."""

INTERSECTION_TOLERANCE_MM = 1e-6
"""Largest distance between the diagonal's line and a side wire's line, mm (PLUS: 1e-6)."""

COPLANAR_TOLERANCE_MM = 1e-3
"""Largest distance of a pattern's end point from the pattern's plane, mm (PLUS: 0.001)."""

PLANE_PARALLEL_TOLERANCE = 1e-3
"""Largest ``|n_i x n_j|`` of the unit normals of two patterns' planes."""

MIN_WIRE_LENGTH_MM = 1e-6
"""A wire shorter than this has no direction."""


def _fmt(point: NDArray[np.float64]) -> str:
    return "(" + ", ".join(f"{v:g}" for v in point) + ")"


def check_wire(wire: Wire) -> None:
    """Raise PhantomGeometryError unless ``wire`` has finite, distinct end points."""
    for label, point in (("EndPointFront", wire.front_mm), ("EndPointBack", wire.back_mm)):
        if np.shape(point) != (3,):
            raise PhantomGeometryError(
                f"wire {wire.name}: {label} must have 3 coordinates, got {np.shape(point)}"
            )
        if not np.all(np.isfinite(point)):
            raise PhantomGeometryError(f"wire {wire.name}: {label} is not finite: {_fmt(point)}")
    length = float(np.linalg.norm(wire.back_mm - wire.front_mm))
    if length < MIN_WIRE_LENGTH_MM:
        raise PhantomGeometryError(
            f"wire {wire.name}: its end points coincide at {_fmt(wire.front_mm)}"
        )


def check_pattern(pattern: NWirePattern, label: str = "pattern") -> None:
    """Raise PhantomGeometryError unless ``pattern`` is a valid N-wire (PLUS's checks).

    Parameters
    ----------
    pattern : the N-wire, wires in PLUS order (side, diagonal, side).
    label : how the message names the pattern, e.g. ``"pattern 2"``.

    Raises
    ------
    PhantomGeometryError
        A wire without length; side wires not parallel; the diagonal parallel
        to the side wires or missing their lines; end points not coplanar.
    """
    w1, w2, w3 = pattern.wires
    for wire in pattern.wires:
        check_wire(wire)
    cross = float(np.linalg.norm(np.cross(w1.direction, w3.direction)))
    if cross > PARALLEL_TOLERANCE:
        angle_deg = float(np.degrees(np.arcsin(min(cross, 1.0))))
        raise PhantomGeometryError(
            f"{label}: side wires {w1.name} and {w3.name} are not parallel "
            f"(|d1 x d3| = {cross:.3g} > {PARALLEL_TOLERANCE:g}, {angle_deg:.3g} deg)"
        )
    offset = w3.front_mm - w1.front_mm
    offset_perp = offset - (offset @ w1.direction) * w1.direction
    if np.linalg.norm(offset_perp) < MIN_WIRE_LENGTH_MM:
        raise PhantomGeometryError(
            f"{label}: side wires {w1.name} and {w3.name} lie on the same line"
        )
    for side in (w1, w3):
        try:
            p_side, p_diag = closest_points_of_lines(
                side.front_mm, side.direction, w2.front_mm, w2.direction
            )
        except ValueError:
            raise PhantomGeometryError(
                f"{label}: diagonal wire {w2.name} is parallel to side wire {side.name}"
            ) from None
        gap = float(np.linalg.norm(p_side - p_diag))
        if gap > INTERSECTION_TOLERANCE_MM:
            raise PhantomGeometryError(
                f"{label}: diagonal wire {w2.name} does not meet the line of side wire "
                f"{side.name} (closest distance {gap:.3g} mm > {INTERSECTION_TOLERANCE_MM:g} mm)"
            )
    normal = pattern.plane_normal
    for wire in pattern.wires:
        for point in (wire.front_mm, wire.back_mm):
            distance = abs(float((point - w1.front_mm) @ normal))
            if distance > COPLANAR_TOLERANCE_MM:
                raise PhantomGeometryError(
                    f"{label}: wire {wire.name} is not in the plane of the pattern "
                    f"(end point {_fmt(point)} is {distance:.3g} mm off, "
                    f"tolerance {COPLANAR_TOLERANCE_MM:g} mm)"
                )


def check_parallel_planes(definition: PhantomDefinition) -> None:
    """Raise PhantomGeometryError unless all patterns lie in parallel, distinct planes."""
    patterns = definition.patterns
    if not patterns:
        return
    n0 = patterns[0].plane_normal
    origin0 = patterns[0].wires[0].front_mm
    offsets = []
    for index, pattern in enumerate(patterns[1:], start=2):
        cross = float(np.linalg.norm(np.cross(n0, pattern.plane_normal)))
        if cross > PLANE_PARALLEL_TOLERANCE:
            raise PhantomGeometryError(
                f"pattern {index} ({', '.join(pattern.names)}): its plane is not parallel to "
                f"the plane of pattern 1 ({', '.join(patterns[0].names)}), "
                f"|n1 x n{index}| = {cross:.3g} > {PLANE_PARALLEL_TOLERANCE:g}"
            )
        offsets.append((index, float((pattern.wires[0].front_mm - origin0) @ n0)))
    for index, offset in offsets:
        if abs(offset) < COPLANAR_TOLERANCE_MM:
            raise PhantomGeometryError(
                f"pattern {index} ({', '.join(patterns[index - 1].names)}) lies in the same "
                f"plane as pattern 1 ({', '.join(patterns[0].names)}): one N per plane"
            )


def check_definition(definition: PhantomDefinition, *, parallel_planes: bool = False) -> None:
    """Run :func:`check_pattern` on every pattern (and :func:`check_parallel_planes`).

    Raises
    ------
    PhantomGeometryError
        No pattern, duplicate wire or landmark names, or a pattern that breaks a rule.
    """
    if not definition.patterns:
        raise PhantomGeometryError("no N-wire pattern")
    seen: set[str] = set()
    for name in definition.wire_names:
        if name in seen:
            raise PhantomGeometryError(f"wire {name}: the name is used twice")
        seen.add(name)
    for index, pattern in enumerate(definition.patterns, start=1):
        check_pattern(pattern, f"pattern {index} ({', '.join(pattern.names)})")
    names: set[str] = set()
    for landmark in definition.landmarks:
        if landmark.name in names:
            raise PhantomGeometryError(f"landmark {landmark.name}: the name is used twice")
        names.add(landmark.name)
        if np.shape(landmark.position_mm) != (3,) or not np.all(np.isfinite(landmark.position_mm)):
            raise PhantomGeometryError(f"landmark {landmark.name}: position must be 3 finite mm")
    if parallel_planes:
        check_parallel_planes(definition)
