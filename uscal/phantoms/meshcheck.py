"""Checks of a phantom's triangle mesh (trimesh): printable, strung, landmarks, shape.

These are the checks a user (or a reviewer) runs on a generated STL; they
need trimesh and rtree only, not cadquery.

- :func:`mesh_report`: watertight, volume, bounding box.
- :func:`wire_clearance`: every wire's straight segment between its end points,
  extended 0.3 mm into the holes, crosses no triangle; and through each end
  point a ray along the wall's normal crosses the wall without hitting a
  triangle (the wire can leave straight out of the hole).
- :func:`landmark_divots`: each landmark is on the surface at the bottom of a
  divot (rays along the face normal hit the surface at the landmark, and
  rays around it hit higher up).
- :func:`surface_agreement`: fractions of points sampled on one surface that
  lie within given distances of another (the generated fCal 3.1 against the
  published ``fCal_3.1.stl``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError
from uscal.phantoms.geometry import PhantomGeometry

__all__ = [
    "LandmarkCheck",
    "MeshReport",
    "WireCheck",
    "landmark_divots",
    "load_mesh",
    "mesh_report",
    "surface_agreement",
    "wire_clearance",
]

WIRE_EXTENSION_MM = 0.3
"""How far each wire's segment is extended into its holes for the clearance test, mm."""


def load_mesh(path_or_mesh: object) -> object:
    """A ``trimesh.Trimesh`` from an STL path (or the mesh itself); InputError if unreadable."""
    import trimesh

    if isinstance(path_or_mesh, trimesh.Trimesh):
        return path_or_mesh
    path = os.fspath(path_or_mesh)  # type: ignore[arg-type]
    try:
        mesh = trimesh.load(path, force="mesh")
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read the mesh ({exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"{path}: no triangles")
    return mesh


@dataclass(frozen=True, slots=True)
class MeshReport:
    """Watertightness, volume (mm^3), bounding box (2, 3) mm and triangle count of a mesh."""

    watertight: bool
    volume_mm3: float
    bounds_mm: NDArray[np.float64]
    triangles: int

    @property
    def printable(self) -> bool:
        """Watertight with a positive volume (outward normals)."""
        return self.watertight and self.volume_mm3 > 0


def mesh_report(mesh: object) -> MeshReport:
    """:class:`MeshReport` of a mesh or STL path."""
    m = load_mesh(mesh)
    return MeshReport(
        watertight=bool(m.is_watertight),
        volume_mm3=float(m.volume),
        bounds_mm=np.asarray(m.bounds, dtype=np.float64),
        triangles=len(m.faces),
    )


@dataclass(frozen=True, slots=True)
class WireCheck:
    """Result of :func:`wire_clearance` for one wire (distances in mm)."""

    name: str
    segment_hits: int
    front_normal_hits: int
    back_normal_hits: int

    @property
    def ok(self) -> bool:
        return self.segment_hits == 0 and self.front_normal_hits == 0 and self.back_normal_hits == 0


def _hits_on_segment(mesh: object, origin: NDArray[np.float64], end: NDArray[np.float64]) -> int:
    direction = end - origin
    length = float(np.linalg.norm(direction))
    locations, _, _ = mesh.ray.intersects_location(  # type: ignore[attr-defined]
        origin[None, :], (direction / length)[None, :], multiple_hits=True
    )
    if len(locations) == 0:
        return 0
    distances = (locations - origin) @ (direction / length)
    return int(np.count_nonzero((distances >= 0) & (distances <= length)))


def wire_clearance(
    mesh: object, geometry: PhantomGeometry, *, extension_mm: float = WIRE_EXTENSION_MM
) -> tuple[WireCheck, ...]:
    """Ray tests that each wire of ``geometry`` can be strung through ``mesh``.

    For every wire: the segment from ``front - e d`` to ``back + e d``
    (``d`` the wire's direction, ``e = extension_mm``) must hit no triangle;
    through each end point, the segment along its wall's normal from 1 mm
    inside the cavity to 1 mm beyond the wall's outer face must hit none.

    Returns
    -------
    tuple of WireCheck
        One per wire, in PLUS order, with the number of triangles hit.
    """
    m = load_mesh(mesh)
    out = []
    for wire in geometry.definition.wires:
        d = wire.direction
        segment = _hits_on_segment(
            m, wire.front_mm - extension_mm * d, wire.back_mm + extension_mm * d
        )
        normal_hits = []
        for wall, point in ((geometry.front, wire.front_mm), (geometry.back, wire.back_mm)):
            n = wall.normal
            normal_hits.append(
                _hits_on_segment(m, point - 1.0 * n, point + (wall.thickness_mm + 1.0) * n)
            )
        out.append(WireCheck(wire.name, segment, normal_hits[0], normal_hits[1]))
    return tuple(out)


@dataclass(frozen=True, slots=True)
class LandmarkCheck:
    """Result of :func:`landmark_divots` for one landmark (mm).

    ``tip_error_mm``: distance from the landmark to where a ray along the face
    normal meets the surface; ``rim_rise_mm``: smallest height of the surface
    above the landmark (towards the face) at the probe radius around it —
    positive when the landmark is at the bottom of a pit.
    """

    name: str
    tip_error_mm: float
    rim_rise_mm: float


def landmark_divots(
    mesh: object, geometry: PhantomGeometry, *, probe_radius_mm: float = 0.25, rays: int = 8
) -> tuple[LandmarkCheck, ...]:
    """Check that each landmark lies on the surface at the bottom of a divot.

    For each landmark, rays are cast from 2 mm outside its face along the
    inward normal: one through the landmark and ``rays`` on a circle of
    ``probe_radius_mm`` around it.
    """
    m = load_mesh(mesh)
    out = []
    for lm, (normal, depth) in zip(geometry.landmarks, geometry.landmark_faces()):
        p = lm.position_mm
        start = p + (depth + 2.0) * normal
        helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(normal, helper)
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
        # start off any symmetry axis of the tessellated cone, so no ray runs along an edge
        angles = 0.2345 + np.linspace(0.0, 2 * np.pi, rays, endpoint=False)
        offsets = probe_radius_mm * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v)
        origins = np.vstack([start, start + offsets])
        directions = np.repeat(-normal[None, :], len(origins), axis=0)
        locations, index_ray, _ = m.ray.intersects_location(origins, directions, multiple_hits=True)
        first = np.full(len(origins), np.inf)
        for loc, k in zip(locations, index_ray):
            first[k] = min(first[k], float((loc - origins[k]) @ -normal))
        tip_depth = first[0]  # distance from start to the surface along the landmark ray
        tip_error = abs(tip_depth - (depth + 2.0)) if np.isfinite(tip_depth) else np.inf
        rise = (
            float(np.min((depth + 2.0) - first[1:])) if np.all(np.isfinite(first[1:])) else -np.inf
        )
        out.append(LandmarkCheck(lm.name, float(tip_error), rise))
    return tuple(out)


def surface_agreement(
    sampled: object,
    reference: object,
    *,
    thresholds_mm: Sequence[float],
    n_points: int = 20000,
    seed: int = 0,
) -> NDArray[np.float64]:
    """Fractions of points sampled on ``sampled`` within each threshold of ``reference``.

    Points are drawn uniformly by area (``trimesh.sample.sample_surface``,
    seeded) and their distance to the reference surface is the exact
    closest-point distance (``trimesh.proximity.closest_point``).

    Returns
    -------
    (T,) ndarray of float
        Fraction (0..1) of points closer than each of ``thresholds_mm``.
    """
    import trimesh

    if n_points < 1:
        raise InputError(f"n_points must be >= 1, got {n_points}")
    a, b = load_mesh(sampled), load_mesh(reference)
    points, _ = trimesh.sample.sample_surface(a, n_points, seed=seed)
    _, distances, _ = trimesh.proximity.closest_point(b, points)
    return np.array([float(np.mean(distances <= t)) for t in thresholds_mm])
