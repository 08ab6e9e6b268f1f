"""N-wire phantom geometry as the calibration sees it: wires, patterns, landmarks.

Everything is in the ``Phantom`` frame of the PLUS definitions, in mm. For the
fCal phantoms the wires run from the front face (y = 0) to the back face
(y = 40). A pattern is an "N": side wire 1, diagonal wire 2, side wire 3, in
PLUS order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class Wire:
    """A straight wire between two end points, Phantom frame, mm.

    ``name`` is the PLUS Wire Name verbatim (``"7:G1_g1"``).
    """

    name: str
    front_mm: NDArray[np.float64]
    back_mm: NDArray[np.float64]

    def __eq__(self, other: object) -> bool:
        """Same name and exactly the same end points (arrays compared element-wise)."""
        if not isinstance(other, Wire):
            return NotImplemented
        return (
            self.name == other.name
            and np.array_equal(self.front_mm, other.front_mm)
            and np.array_equal(self.back_mm, other.back_mm)
        )

    @property
    def direction(self) -> NDArray[np.float64]:
        """Unit vector from the front end point to the back end point."""
        d = self.back_mm - self.front_mm
        return d / np.linalg.norm(d)


def closest_points_of_lines(
    p1: NDArray[np.float64],
    d1: NDArray[np.float64],
    p2: NDArray[np.float64],
    d2: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Closest points of two infinite lines ``p1 + s d1`` and ``p2 + t d2`` (3D, mm)."""
    w0 = p1 - p2
    a, b, c = d1 @ d1, d1 @ d2, d2 @ d2
    d, e = d1 @ w0, d2 @ w0
    denom = a * c - b * b
    if abs(denom) < 1e-12 * a * c:
        raise ValueError("lines are parallel")
    s = (b * e - c * d) / denom
    t = (a * e - b * d) / denom
    return p1 + s * d1, p2 + t * d2


@dataclass(frozen=True, slots=True)
class NWirePattern:
    """One N-wire: side wire, diagonal wire, side wire (PLUS order).

    The middle-wire point of an image that crosses the pattern at image points
    p1, p2, p3 is ``A + alpha (B - A)`` with ``alpha = |p2 - p1| / |p3 - p1|``,
    A = where the diagonal's line meets wire 1's line and B = where it meets
    wire 3's line (seed thesis eqs. 4.8-4.9; PLUS ``AddPositionsPerImage``).
    """

    wires: tuple[Wire, Wire, Wire]

    @property
    def names(self) -> tuple[str, str, str]:
        """The three PLUS wire names in pattern order."""
        return (self.wires[0].name, self.wires[1].name, self.wires[2].name)

    @property
    def intersection_a_mm(self) -> NDArray[np.float64]:
        """A: the point of wire 1's line nearest the diagonal's line (they meet), mm."""
        w1, w2, _ = self.wires
        point, _ = closest_points_of_lines(w1.front_mm, w1.direction, w2.front_mm, w2.direction)
        return point

    @property
    def intersection_b_mm(self) -> NDArray[np.float64]:
        """B: the point of wire 3's line nearest the diagonal's line (they meet), mm."""
        _, w2, w3 = self.wires
        point, _ = closest_points_of_lines(w3.front_mm, w3.direction, w2.front_mm, w2.direction)
        return point

    @property
    def plane_normal(self) -> NDArray[np.float64]:
        """Unit normal of the pattern's plane (side wire direction x in-plane offset)."""
        w1, _, w3 = self.wires
        n = np.cross(w1.direction, w3.front_mm - w1.front_mm)
        return n / np.linalg.norm(n)

    def middle_point_mm(self, alpha: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """``A + alpha (B - A)`` in the Phantom frame, (3,) or (N, 3) for (N,) alpha, mm."""
        a, b = self.intersection_a_mm, self.intersection_b_mm
        alpha = np.asarray(alpha, dtype=np.float64)
        return a + alpha[..., None] * (b - a)


@dataclass(frozen=True, slots=True)
class Landmark:
    """A stylus divot: PLUS landmark name and its position in the Phantom frame, mm."""

    name: str
    position_mm: NDArray[np.float64]

    def __eq__(self, other: object) -> bool:
        """Same name and exactly the same position (arrays compared element-wise)."""
        if not isinstance(other, Landmark):
            return NotImplemented
        return self.name == other.name and np.array_equal(self.position_mm, other.position_mm)


@dataclass(frozen=True, slots=True)
class PhantomDefinition:
    """What PLUS's ``<PhantomDefinition>`` holds: N-wire patterns and landmarks.

    ``description`` keeps the ``<Description>`` attributes (Name, Type, Version,
    WiringVersion, Institution) for round trips.
    """

    patterns: tuple[NWirePattern, ...]
    landmarks: tuple[Landmark, ...] = ()
    description: dict[str, str] = field(default_factory=dict)

    @property
    def wires(self) -> tuple[Wire, ...]:
        """All wires, pattern by pattern, in PLUS order."""
        return tuple(w for p in self.patterns for w in p.wires)

    @property
    def wire_names(self) -> tuple[str, ...]:
        """All PLUS wire names in pattern order (the order of per-frame points)."""
        return tuple(w.name for w in self.wires)

    @property
    def landmark_positions_mm(self) -> NDArray[np.float64]:
        """(L, 3) landmark positions, Phantom frame, mm."""
        if not self.landmarks:
            return np.zeros((0, 3))
        return np.array([lm.position_mm for lm in self.landmarks])
