"""Validation of a reconstructed centreline against coordinate-measuring-machine points.

CMM points along a catheter are sparse (the seed thesis's are 10-20 mm apart),
so the Hausdorff distance to the raw points, which the thesis reports
(Table 7), mostly measures their spacing: a perfect centreline is still half
the largest gap away from the nearest CMM point somewhere. :func:`compare`
therefore fits a smooth curve through the CMM points (an interpolating
cubic spline in chord length) and reports

- the *directed distance* from every estimated point to that curve (max, mean, RMS):
  how far the estimate is from the catheter;
- the *coverage*: for every point of the curve over the length the sweep
  covered, the distance to the estimate (as a polyline), max and mean: whether
  the estimate follows the whole catheter, not just part of it;
- the thesis's symmetric Hausdorff distance to the raw points, and half the
  largest gap between consecutive CMM points, for comparison.

The thesis's CMM points of its four catheters (appendix B.7.2) ship with uscal:
:func:`thesis_cmm_points`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal._validation import as_points

THESIS_CATHETERS = ("straight", "curvy", "planar", "unplanar")
"""Names of the thesis's catheters whose CMM points are package data."""

CURVE_STEP_MM = 0.05
"""Sampling step of the fitted CMM curve, mm."""


def thesis_cmm_points(name: str) -> NDArray[np.float64]:
    """CMM points (M, 3) in mm of one of the thesis's catheters (appendix B.7.2).

    z is the surface z - 1.5 mm (the centre axis of the 3 mm catheter), as the
    thesis's code offsets it. The planar catheter has 6 of its 8 points: the z of
    points 6 and 7 is illegible in the thesis's text.

    Parameters
    ----------
    name : "straight", "curvy", "planar" or "unplanar"
    """
    if name not in THESIS_CATHETERS:
        raise InputError(f"catheter must be one of {', '.join(THESIS_CATHETERS)}; got {name!r}")
    ref = resources.files("uscal.shape") / "data" / f"cmm_{name}.csv"
    with resources.as_file(ref) as path:
        return read_cmm_csv(path)


def read_cmm_csv(path: str | os.PathLike[str]) -> NDArray[np.float64]:
    """Read CMM points: a CSV with three numeric columns x, y, z in mm.

    Lines starting with ``#`` are comments; a first line that is not numeric is
    a header. Commas, semicolons, tabs or spaces separate the columns.

    Returns
    -------
    (M, 3) ndarray of float, mm, M >= 2

    Raises
    ------
    InputError
        Missing file, a row without exactly three numeric values, fewer than 2 points.
    """
    from uscal._readers import read_bytes

    name = str(path)
    try:
        lines = read_bytes(path, error=InputError).decode("utf-8").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{name}: not UTF-8 text") from None
    rows: list[list[float]] = []
    first = True
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = [f for f in text.replace(";", ",").replace("\t", ",").replace(" ", ",").split(",")
                  if f != ""]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if first:
                first = False
                continue  # header
            raise InputError(f"{name}: line {number} is not numeric: {text[:60]!r}") from None
        first = False
        if len(values) != 3:
            raise InputError(
                f"{name}: line {number} has {len(values)} columns, need three numeric columns x y z"
            )
        if not all(np.isfinite(values)):
            raise InputError(f"{name}: line {number} has a non-finite value")
        rows.append(values)
    if len(rows) < 2:
        raise InputError(f"{name}: need at least 2 CMM points (x y z rows), got {len(rows)}")
    return np.array(rows, dtype=np.float64)


def cmm_curve(cmm_points_mm: ArrayLike, *, step_mm: float = CURVE_STEP_MM) -> NDArray[np.float64]:
    """A smooth curve through the CMM points, sampled every ``step_mm`` or finer.

    Interpolating spline of degree ``min(3, M - 1)`` in the chord-length
    parameter (scipy ``make_interp_spline``, not-a-knot ends), so it passes
    through every point; consecutive duplicates are dropped.

    Parameters
    ----------
    cmm_points_mm : (M, 3) array_like of float, mm, in order along the catheter
    step_mm : sampling step

    Returns
    -------
    (K, 3) ndarray of float, mm
    """
    from scipy.interpolate import make_interp_spline  # slow to import: only when needed

    pts = as_points(cmm_points_mm, 3, "CMM points")
    keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9]
    pts = pts[keep]
    if len(pts) < 2:
        raise InputError("CMM points must contain at least 2 distinct points")
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    spline = make_interp_spline(chord, pts, k=min(3, len(pts) - 1))
    n = max(int(np.ceil(chord[-1] / step_mm)) + 1, 2)
    return spline(np.linspace(0.0, chord[-1], n))


def _densify(run: NDArray[np.float64], max_step_mm: float) -> NDArray[np.float64]:
    """Insert points so that no segment of ``run`` is longer than ``max_step_mm``."""
    if len(run) < 2:
        return run
    seg = np.linalg.norm(np.diff(run, axis=0), axis=1)
    parts = np.maximum(np.ceil(seg / max_step_mm).astype(int), 1)
    if np.all(parts == 1):
        return run
    t = np.concatenate([np.arange(p) / p for p in parts])
    start = np.repeat(np.arange(len(seg)), parts)
    pts = run[start] + t[:, None] * (run[start + 1] - run[start])
    return np.vstack([pts, run[-1:]])


class _Polylines:
    """Exact point-to-polyline distances for a set of polylines (runs of vertices)."""

    def __init__(self, runs: list[NDArray[np.float64]], max_step_mm: float = 0.02) -> None:
        # subdivide long segments, so that the nearest vertex's segments hold the nearest point
        runs = [_densify(r, max_step_mm) for r in runs if len(r) >= 1]
        self.vertices = np.concatenate(runs)
        ends = np.cumsum([len(r) for r in runs])
        has_next = np.ones(len(self.vertices), bool)
        has_next[ends - 1] = False
        self.has_next = has_next
        self.has_prev = np.r_[False, has_next[:-1]]
        from scipy.spatial import cKDTree  # here: importing scipy.spatial costs ~0.3 s

        self.tree = cKDTree(self.vertices)
        cum = [np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(r, axis=0), axis=1))] for r in runs]
        self.arclength = np.concatenate(cum)

    def distance(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Distance of each point to the polylines and the arc length of its foot point."""
        d, i = self.tree.query(points)
        best_d = d.copy()
        best_s = self.arclength[i].copy()
        for offset, mask in ((0, self.has_next[i]), (-1, self.has_prev[i])):
            a_idx = i[mask] + offset
            a = self.vertices[a_idx]
            b = self.vertices[a_idx + 1]
            p = points[mask]
            ab = b - a
            length2 = np.einsum("ij,ij->i", ab, ab)
            t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(length2 > 0, length2, 1), 0, 1)
            foot = a + t[:, None] * ab
            dd = np.linalg.norm(p - foot, axis=1)
            better = dd < best_d[mask]
            idx = np.flatnonzero(mask)[better]
            best_d[idx] = dd[better]
            seg = np.sqrt(length2[better])
            best_s[idx] = self.arclength[a_idx[better]] + t[better] * seg
        return best_d, best_s


@dataclass(frozen=True, slots=True)
class CMMComparison:
    """How far a centreline is from the catheter measured by a CMM (see :func:`compare`).

    Attributes
    ----------
    directed_max_mm, directed_mean_mm, directed_rms_mm : float
        Distance from each estimated point to the CMM curve: max, mean, RMS.
    coverage_mm, coverage_mean_mm : float
        Distance from the CMM curve, over the swept length, to the estimate: max, mean.
    swept_length_mm : float
        Length of the CMM curve between the foot points of the first and last estimate.
    curve_length_mm : float
        Length of the whole CMM curve.
    hausdorff_raw_mm : float
        Symmetric Hausdorff distance between the estimated points and the raw CMM
        points (the thesis's Table 7 figure).
    half_largest_gap_mm : float
        Half the largest distance between consecutive CMM points: what a perfect
        centreline's raw Hausdorff distance can be.
    n_points : int
        Estimated points compared.
    distances_mm : (n_points,) ndarray of float
        Per-point directed distances, in the order of the valid estimated points.
    """

    directed_max_mm: float
    directed_mean_mm: float
    directed_rms_mm: float
    coverage_mm: float
    coverage_mean_mm: float
    swept_length_mm: float
    curve_length_mm: float
    hausdorff_raw_mm: float
    half_largest_gap_mm: float
    n_points: int
    distances_mm: NDArray[np.float64]

    def to_dict(self) -> dict[str, Any]:
        """Primitives (for JSON); without the per-point distances."""
        return {
            "directed_max_mm": self.directed_max_mm,
            "directed_mean_mm": self.directed_mean_mm,
            "directed_rms_mm": self.directed_rms_mm,
            "coverage_mm": self.coverage_mm,
            "coverage_mean_mm": self.coverage_mean_mm,
            "swept_length_mm": self.swept_length_mm,
            "curve_length_mm": self.curve_length_mm,
            "hausdorff_raw_mm": self.hausdorff_raw_mm,
            "half_largest_gap_mm": self.half_largest_gap_mm,
            "n_points": self.n_points,
        }


def hausdorff(a: ArrayLike, b: ArrayLike) -> float:
    """Symmetric Hausdorff distance between two point sets (rows with NaN ignored).

    ``max(max_a min_b |a - b|, max_b min_a |a - b|)``, with cKDTree; any dimension.
    """
    pa, pb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    pa = pa[np.all(np.isfinite(pa), axis=1)]
    pb = pb[np.all(np.isfinite(pb), axis=1)]
    if len(pa) == 0 or len(pb) == 0:
        raise InputError("Hausdorff distance needs two non-empty point sets")
    from scipy.spatial import cKDTree

    return float(max(cKDTree(pb).query(pa)[0].max(), cKDTree(pa).query(pb)[0].max()))


def _runs_of(points: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """Split (N, 3) points with NaN rows into runs of consecutive finite rows."""
    ok = np.all(np.isfinite(points), axis=1)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) != 1)
    return [points[r] for r in np.split(idx, breaks + 1)]


def compare(
    centreline: Any,
    cmm_points_mm: ArrayLike,
    *,
    reference_curve_mm: ArrayLike | None = None,
    step_mm: float = CURVE_STEP_MM,
) -> CMMComparison:
    """Compare a reconstructed centreline with CMM points of the catheter.

    Parameters
    ----------
    centreline : Centreline or (N, 3) array_like of float, mm
        The estimate in the CMM's frame (Reference); NaN rows (lost frames) break
        the estimate's polyline and are not compared.
    cmm_points_mm : (M, 3) array_like of float, mm
        CMM points in order along the catheter (M >= 2).
    reference_curve_mm : (K, 3) array_like of float, mm, optional
        A densely sampled true centreline to use instead of the spline through the
        CMM points (simulations know it); the raw Hausdorff still uses the CMM points.
    step_mm : sampling step of the fitted curve.

    Returns
    -------
    CMMComparison

    Raises
    ------
    InputError
        Fewer than 2 estimated points, bad shapes.

    Examples
    --------
    >>> import numpy as np
    >>> cmm = np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0]])
    >>> est = np.c_[np.linspace(0, 20, 41), np.full(41, 0.1), np.zeros(41)]
    >>> r = compare(est, cmm)
    >>> round(r.directed_max_mm, 3), round(r.coverage_mm, 3), round(r.hausdorff_raw_mm, 3)
    (0.1, 0.1, 5.001)

    The estimate is 0.1 mm from the catheter everywhere; its Hausdorff distance to
    the raw points is half their spacing.
    """
    est = getattr(centreline, "points_mm", centreline)
    est = np.asarray(est, dtype=np.float64)
    if est.ndim != 2 or est.shape[1] != 3:
        raise InputError(f"centreline must have shape (N, 3), got {est.shape}")
    cmm = as_points(cmm_points_mm, 3, "CMM points")
    if len(cmm) < 2:
        raise InputError(f"need at least 2 CMM points, got {len(cmm)}")
    runs = _runs_of(est)
    points = np.concatenate(runs) if runs else np.empty((0, 3))
    if len(points) < 2:
        raise InputError(f"need at least 2 estimated points to compare, got {len(points)}")
    if reference_curve_mm is None:
        curve = cmm_curve(cmm, step_mm=step_mm)
    else:
        curve = as_points(reference_curve_mm, 3, "reference curve")
    curve_lines = _Polylines([curve])
    dist, foot_s = curve_lines.distance(points)
    s0, s1 = float(foot_s.min()), float(foot_s.max())
    total = float(curve_lines.arclength[-1])
    verts = curve_lines.vertices
    samples = np.interp(
        np.linspace(s0, s1, max(int(np.ceil((s1 - s0) / step_mm)) + 1, 2)),
        curve_lines.arclength,
        np.arange(len(verts)),
    )
    lo = np.floor(samples).astype(int).clip(0, len(verts) - 1)
    hi = np.minimum(lo + 1, len(verts) - 1)
    frac = (samples - lo)[:, None]
    swept = verts[lo] * (1 - frac) + verts[hi] * frac
    cover, _ = _Polylines(runs).distance(swept)
    gaps = np.linalg.norm(np.diff(cmm, axis=0), axis=1)
    return CMMComparison(
        directed_max_mm=float(dist.max()),
        directed_mean_mm=float(dist.mean()),
        directed_rms_mm=float(np.sqrt(np.mean(dist**2))),
        coverage_mm=float(cover.max()),
        coverage_mean_mm=float(cover.mean()),
        swept_length_mm=s1 - s0,
        curve_length_mm=total,
        hausdorff_raw_mm=hausdorff(points, cmm),
        half_largest_gap_mm=float(gaps.max() / 2.0),
        n_points=len(points),
        distances_mm=dist,
    )
