"""Collinear dot triples and sets of parallel lines (PLUS ``PlusFidLineFinder`` / ``FindPattern``).

A *line* is three candidate dots: two end dots whose distance fits a
pattern's side-wire distance, and a middle dot close to the line through them
that lies between the ends at a distance that fits the pattern's diagonal.
A *line set* is one line per pattern, pairwise parallel, at distances that
the phantom's plane spacing allows, and not shifted too far along each other.

Everything is in millimetres: the caller scales the dots' pixel coordinates
by the per-axis spacing, ``(x sx, y sy)``, so that a distance along any image
direction ``(du, dv)`` is ``sqrt((sx du)^2 + (sy dv)^2)`` mm and every tolerance
applies as given, whatever the pixel aspect. Collinearity and parallelism
survive any such scaling; lengths, distances and angles do not.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class LineLimits:
    """Limits of the line search (mm, rad), derived from the phantom and the parameters.

    Attributes
    ----------
    end_distance_mm : (K,) ndarray of float
        Expected distance between the two side-wire dots of each pattern.
    end_tolerance_mm : float
        Allowed deviation from ``end_distance_mm`` (PLUS: 4 mm).
    middle_distance_mm : (K,) ndarray of float
        Expected distance of the diagonal dot from a side-wire dot.
    middle_tolerance_mm : float
        Allowed deviation from ``middle_distance_mm`` (PLUS: 15 mm).
    collinear_mm : float
        Largest distance of the middle dot from the line through the ends.
    theta_range_rad : (float, float)
        Allowed line angle ``atan2(dy, dx)`` in mm coordinates (modulo pi,
        in (-pi/2, pi/2]).
    parallel_tolerance_rad : float
        Two lines whose directions differ by less are parallel.
    pair_distance_mm : (float, float)
        Allowed distance between two parallel lines of a set.
    max_shift_mm : float
        Largest shift of two lines' midpoints along the lines.
    """

    end_distance_mm: NDArray[np.float64]
    end_tolerance_mm: float
    middle_distance_mm: NDArray[np.float64]
    middle_tolerance_mm: float
    collinear_mm: float
    theta_range_rad: tuple[float, float]
    parallel_tolerance_rad: float
    pair_distance_mm: tuple[float, float]
    max_shift_mm: float


@dataclass(frozen=True, slots=True)
class Lines:
    """Candidate lines of one image.

    Attributes
    ----------
    dots : (L, 3) ndarray of int
        Indices of the candidate dots: end, middle, end (the ends in the order
        of increasing projection on ``directions``).
    centres_mm : (L, 2) ndarray of float, mm
        Midpoint of the two end dots.
    directions : (L, 2) ndarray of float
        Unit direction of the total-least-squares line through the three dots,
        ``x >= 0`` (pointing right).
    intensities : (L,) ndarray of float
        Sum of the three dots' scores.
    """

    dots: NDArray[np.int64]
    centres_mm: NDArray[np.float64]
    directions: NDArray[np.float64]
    intensities: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.dots)

    def strongest(self, count: int) -> Lines:
        """The first ``count`` lines (they are sorted strongest first)."""
        if len(self) <= count:
            return self
        return Lines(
            self.dots[:count],
            self.centres_mm[:count],
            self.directions[:count],
            self.intensities[:count],
        )


def _wrap_half_turn(angle: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angles modulo pi, in (-pi/2, pi/2]."""
    wrapped = np.mod(angle + np.pi / 2, np.pi) - np.pi / 2
    return np.where(wrapped == -np.pi / 2, np.pi / 2, wrapped)


def find_lines(
    centres_mm: NDArray[np.float64], scores: NDArray[np.float64], limits: LineLimits
) -> Lines:
    """All triples of dots that form a line of some pattern.

    Parameters
    ----------
    centres_mm : (M, 2) ndarray of float, mm
        Candidate dots, pixel coordinates times the per-axis spacing.
    scores : (M,) ndarray of float
        Their scores.
    limits : LineLimits
        Limits in mm.

    Returns
    -------
    Lines
        Strongest first (by the sum of the dots' scores); each triple once.
    """
    m = len(centres_mm)
    if m < 3:
        return _empty_lines()
    i, j = _pairs(m)
    delta = centres_mm[j] - centres_mm[i]
    length = np.hypot(delta[:, 0], delta[:, 1])
    theta = _wrap_half_turn(np.arctan2(delta[:, 1], delta[:, 0]))
    lo, hi = limits.theta_range_rad
    fits_end = (
        np.abs(length[:, None] - limits.end_distance_mm[None, :]) <= limits.end_tolerance_mm
    )  # (P, K)
    keep = fits_end.any(axis=1) & (theta > lo) & (theta < hi) & (length > 0)
    i, j, delta, length, fits_end = i[keep], j[keep], delta[keep], length[keep], fits_end[keep]
    if len(i) == 0:
        return _empty_lines()
    unit = delta / length[:, None]
    # every other dot against every pair: projection along, distance across
    rel = centres_mm[None, :, :] - centres_mm[i][:, None, :]  # (P, M, 2)
    along = rel[..., 0] * unit[:, None, 0] + rel[..., 1] * unit[:, None, 1]
    across = np.abs(rel[..., 0] * unit[:, None, 1] - rel[..., 1] * unit[:, None, 0])
    between = (along > 0) & (along < length[:, None]) & (across <= limits.collinear_mm)
    # the middle dot fits the diagonal of a pattern whose end distance fits, from either end
    mid = limits.middle_distance_mm[None, None, :]
    fits_mid = (np.abs(along[..., None] - mid) <= limits.middle_tolerance_mm) | (
        np.abs(length[:, None, None] - along[..., None] - mid) <= limits.middle_tolerance_mm
    )  # (P, M, K)
    fits_mid &= fits_end[:, None, :]
    ok = between & fits_mid.any(axis=2)
    ok[np.arange(len(i)), i] = False
    ok[np.arange(len(i)), j] = False
    pair_idx, middle = np.nonzero(ok)
    if len(pair_idx) == 0:
        return _empty_lines()
    dots = np.column_stack([i[pair_idx], middle, j[pair_idx]]).astype(np.int64)
    points = centres_mm[dots]  # (L, 3, 2)
    centroid = points.mean(axis=1)
    # total least squares direction of the three dots: principal eigenvector of the scatter
    d = points - centroid[:, None, :]
    sxx = np.einsum("li,li->l", d[..., 0], d[..., 0])
    syy = np.einsum("li,li->l", d[..., 1], d[..., 1])
    sxy = np.einsum("li,li->l", d[..., 0], d[..., 1])
    angle = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    direction = np.column_stack([np.cos(angle), np.sin(angle)])
    direction[direction[:, 0] < 0] *= -1
    # order the ends along the direction
    proj_first = np.einsum("li,li->l", points[:, 0] - centroid, direction)
    proj_last = np.einsum("li,li->l", points[:, 2] - centroid, direction)
    swap = proj_first > proj_last
    dots[swap] = dots[swap][:, ::-1]
    centres = 0.5 * (centres_mm[dots[:, 0]] + centres_mm[dots[:, 2]])
    intensity = scores[dots].sum(axis=1)
    order = np.argsort(-intensity, kind="stable")
    return Lines(dots[order], centres[order], direction[order], intensity[order])


@lru_cache(maxsize=64)
def _pairs(m: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """``np.triu_indices(m, 1)``, read-only (built once per number of dots)."""
    i, j = np.triu_indices(m, 1)
    i.flags.writeable = j.flags.writeable = False
    return i, j


def _empty_lines() -> Lines:
    return Lines(np.zeros((0, 3), np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))


@dataclass(frozen=True, slots=True)
class PairChecks:
    """Which pairs of lines pass each check, (L, L) bool each (PLUS ``FindPattern``)."""

    parallel: NDArray[np.bool_]
    distance: NDArray[np.bool_]
    shift: NDArray[np.bool_]
    disjoint: NDArray[np.bool_]

    @property
    def compatible(self) -> NDArray[np.bool_]:
        """Pairs that may be in the same line set."""
        return self.parallel & self.distance & self.shift & self.disjoint


def pair_checks(lines: Lines, limits: LineLimits) -> PairChecks:
    """Pairwise checks of the candidate lines.

    Two lines are parallel when their directions differ by less than the
    tolerance; their distance is that of the second's midpoint from the
    first's line (symmetrised: the mean of both ways); their shift is the
    distance between the midpoints along the mean direction.
    """
    d = lines.directions
    c = lines.centres_mm
    cos = np.clip(np.abs(d @ d.T), 0.0, 1.0)
    parallel = np.arccos(cos) < limits.parallel_tolerance_rad
    rel = c[None, :, :] - c[:, None, :]  # rel[a, b] = c_b - c_a
    across_ab = np.abs(rel[..., 0] * d[:, None, 1] - rel[..., 1] * d[:, None, 0])
    across = 0.5 * (across_ab + across_ab.T)
    along_ab = np.abs(rel[..., 0] * d[:, None, 0] + rel[..., 1] * d[:, None, 1])
    along = 0.5 * (along_ab + along_ab.T)
    lo, hi = limits.pair_distance_mm
    distance = (across >= lo) & (across <= hi)
    shift = along <= limits.max_shift_mm
    dots = lines.dots
    shared = (dots[:, None, :, None] == dots[None, :, None, :]).any(axis=(2, 3))
    return PairChecks(parallel, distance, shift, ~shared)


def line_sets(compatible: NDArray[np.bool_], size: int) -> Iterator[tuple[int, ...]]:
    """Sets of ``size`` line indices, all pairs compatible, in lexicographic order.

    Lines are sorted strongest first, so the first set yielded is the one PLUS takes.
    """
    n = len(compatible)

    def extend(chosen: tuple[int, ...], start: int) -> Iterator[tuple[int, ...]]:
        if len(chosen) == size:
            yield chosen
            return
        for nxt in range(start, n):
            if all(compatible[c, nxt] for c in chosen):
                yield from extend((*chosen, nxt), nxt + 1)

    yield from extend((), 0)
