"""Error figures of an N-wire calibration: PRE3D (as PLUS), 2D reprojection, truth errors.

Neither real-data figure is an accuracy on its own (DESIGN.md step 6), so both
are always reported:

- **PRE3D** (PLUS ``ReprojectionError3D``, logged as "OPE"): distance between
  ``ImageToProbe @ p2`` and the middle-wire point in the Probe frame, for the
  middle (diagonal) wires only. PLUS sorts the errors and reports the mean and
  *population* standard deviation of the lowest ``round(0.95 N)``
  (``igsioMath::ComputePercentile``, ``ErrorConfidenceLevel`` 0.95); uscal also
  gives the untrimmed mean and the split of the error vector into its
  component along the diagonal wire (where the middle dot's noise is
  amplified through alpha) and the rest.
- **2D reprojection** (PLUS ``ReprojectionError2D``): segmented dot minus the
  point where the wire crosses the image plane, every wire, in px and in mm
  (RMS and mean of the distances, per wire). It barely sees an error of the
  image plane's position along the wires. The per-frame mean residual over the
  wires (the "common shift") is pose or registration error that no
  calibration can remove; it is reported separately from the rest.
- **Against truth** (simulation): error of mapped image points over a 9 x 9
  grid of pixel centres spanning ``0..w-1``, ``0..h-1``.

Statistics are given over all segmented frames (as PLUS, ``CALIBRATION_ALL``)
and over the frames the solver used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal.calib.nwire.middle_wire import (
    middle_wire_points,
    wire_image_points,
    wire_lines,
)
from uscal.phantoms.model import PhantomDefinition

__all__ = [
    "CONFIDENCE_LEVEL",
    "Pre3DStatistics",
    "Reprojection2DStatistics",
    "SetMetrics",
    "contiguous_blocks",
    "evaluate_set",
    "mapped_point_errors",
    "pre3d_statistics",
    "reprojection_2d_statistics",
]

CONFIDENCE_LEVEL = 0.95
"""PLUS's ``ErrorConfidenceLevel``: PRE3D keeps the lowest 95 % of the errors."""


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


@dataclass(frozen=True, slots=True)
class Pre3DStatistics:
    """PRE3D statistics (mm).

    ``mean_mm``/``std_mm`` are PLUS's: mean and population SD of the lowest
    ``round(0.95 N)`` errors. ``along_wire_rms_mm`` is the RMS of the error
    component along the diagonal wire, ``across_wire_rms_mm`` that of the
    perpendicular remainder.
    """

    mean_mm: float
    std_mm: float
    median_mm: float
    max_mm: float
    mean_untrimmed_mm: float
    std_untrimmed_mm: float
    along_wire_rms_mm: float
    across_wire_rms_mm: float
    n: int

    def to_dict(self) -> dict[str, Any]:
        """The ``pre3d_mm`` block of ``uscal.nwire/1`` (null when there are no errors)."""
        return {
            "mean": _f(self.mean_mm),
            "std": _f(self.std_mm),
            "median": _f(self.median_mm),
            "max": _f(self.max_mm),
            "mean_untrimmed": _f(self.mean_untrimmed_mm),
            "std_untrimmed": _f(self.std_untrimmed_mm),
            "along_wire_rms": _f(self.along_wire_rms_mm),
            "across_wire_rms": _f(self.across_wire_rms_mm),
            "n": self.n,
        }


def pre3d_statistics(
    errors_mm: ArrayLike, along_direction: ArrayLike, *, confidence: float = CONFIDENCE_LEVEL
) -> Pre3DStatistics:
    """PRE3D statistics from error vectors, PLUS-compatible.

    Parameters
    ----------
    errors_mm : (M, 3) array_like of float, mm, Probe frame
        ``ImageToProbe @ p2 - middle point`` per middle wire.
    along_direction : (M, 3) array_like of float
        Unit direction of the diagonal wire of each error, Probe frame.
    confidence : float
        Fraction of the lowest errors kept for the PLUS mean and SD.

    Returns
    -------
    Pre3DStatistics
        All NaN and ``n = 0`` for no errors.
    """
    e = np.asarray(errors_mm, dtype=np.float64).reshape(-1, 3)
    u = np.asarray(along_direction, dtype=np.float64).reshape(-1, 3)
    if len(e) == 0:
        nan = float("nan")
        return Pre3DStatistics(nan, nan, nan, nan, nan, nan, nan, nan, 0)
    dist = np.sort(np.linalg.norm(e, axis=1))
    n_kept = int(np.floor(confidence * len(dist) + 0.5))  # C++ round, igsioMath::ComputePercentile
    kept = dist[: max(n_kept, 1)]
    along = np.einsum("mi,mi->m", e, u)
    across = np.linalg.norm(e - along[:, None] * u, axis=1)
    return Pre3DStatistics(
        mean_mm=float(kept.mean()),
        std_mm=float(kept.std()),
        median_mm=float(np.median(dist)),
        max_mm=float(dist[-1]),
        mean_untrimmed_mm=float(dist.mean()),
        std_untrimmed_mm=float(dist.std()),
        along_wire_rms_mm=float(np.sqrt(np.mean(along**2))),
        across_wire_rms_mm=float(np.sqrt(np.mean(across**2))),
        n=len(dist),
    )


@dataclass(frozen=True, slots=True)
class Reprojection2DStatistics:
    """2D in-plane reprojection statistics over all wires.

    ``common_shift_rms_mm`` is the RMS over frames of the mean residual vector
    of the frame's wires (frames with every wire segmented); ``rest_rms_mm`` the
    RMS of what is left (the squares add up to ``rms_mm**2`` over those frames).
    ``per_wire`` maps each wire name to ``rms_mm``, ``mean_mm``, ``rms_px``,
    ``mean_px``, ``mean_px_xy`` and ``std_px_xy`` (PLUS's per-wire mean and
    SD of the x and y components) and ``n``.
    """

    rms_px: float
    mean_px: float
    rms_mm: float
    mean_mm: float
    common_shift_rms_mm: float
    rest_rms_mm: float
    per_wire: dict[str, dict[str, Any]]
    n: int

    def to_dict(self) -> dict[str, Any]:
        """``reprojection2d_px``, ``reprojection2d_mm`` and ``per_wire`` blocks."""
        return {
            "reprojection2d_px": {"rms": _f(self.rms_px), "mean": _f(self.mean_px), "n": self.n},
            "reprojection2d_mm": {
                "rms": _f(self.rms_mm),
                "mean": _f(self.mean_mm),
                "common_shift_rms": _f(self.common_shift_rms_mm),
                "rest_rms": _f(self.rest_rms_mm),
                "n": self.n,
            },
            "per_wire": self.per_wire,
        }


def reprojection_2d_statistics(
    residual_px: ArrayLike, image_to_probe: ArrayLike, wire_names: tuple[str, ...]
) -> Reprojection2DStatistics:
    """Statistics of 2D residuals (segmented - predicted) of F frames and W wires.

    Parameters
    ----------
    residual_px : (F, W, 2) array_like of float, px
        NaN where a dot is missing.
    image_to_probe : (4, 4) array_like of float
        Gives the mm length of a pixel vector: ``|c0 du + c1 dv|``.
    wire_names : tuple of str
        W names (keys of ``per_wire``).
    """
    r = np.asarray(residual_px, dtype=np.float64)
    m = np.asarray(image_to_probe, dtype=np.float64)
    vec_mm = r[..., :1] * m[:3, 0] + r[..., 1:2] * m[:3, 1]  # (F, W, 3)
    d_px = np.linalg.norm(r, axis=-1)
    d_mm = np.linalg.norm(vec_mm, axis=-1)
    ok = np.isfinite(d_px)
    nan = float("nan")

    def rms(x: NDArray[np.float64]) -> float:
        return float(np.sqrt(np.mean(x**2))) if x.size else nan

    def mean(x: NDArray[np.float64]) -> float:
        return float(np.mean(x)) if x.size else nan

    per_wire: dict[str, dict[str, Any]] = {}
    for j, name in enumerate(wire_names):
        sel = ok[:, j]
        comp = r[sel, j]
        per_wire[name] = {
            "rms_mm": _f(rms(d_mm[sel, j])),
            "mean_mm": _f(mean(d_mm[sel, j])),
            "rms_px": _f(rms(d_px[sel, j])),
            "mean_px": _f(mean(d_px[sel, j])),
            "mean_px_xy": [_f(v) for v in (comp.mean(axis=0) if len(comp) else [nan, nan])],
            "std_px_xy": [_f(v) for v in (comp.std(axis=0) if len(comp) else [nan, nan])],
            "n": int(sel.sum()),
        }
    full = ok.all(axis=1)
    if full.any():
        shift = vec_mm[full].mean(axis=1)  # (Ff, 3) common in-plane shift of the frame
        rest = vec_mm[full] - shift[:, None]
        common = float(np.sqrt(np.mean(np.sum(shift**2, axis=-1))))
        rest_rms = float(np.sqrt(np.mean(np.sum(rest**2, axis=-1))))
    else:
        common = rest_rms = nan
    return Reprojection2DStatistics(
        rms_px=rms(d_px[ok]),
        mean_px=mean(d_px[ok]),
        rms_mm=rms(d_mm[ok]),
        mean_mm=mean(d_mm[ok]),
        common_shift_rms_mm=common,
        rest_rms_mm=rest_rms,
        per_wire=per_wire,
        n=int(ok.sum()),
    )


@dataclass(frozen=True, slots=True)
class SetMetrics:
    """Figures of one set of frames (calibration or validation).

    ``pre3d``/``reprojection`` are over all segmented frames (as PLUS);
    ``pre3d_used``/``reprojection_used`` over the frames the solver used.
    """

    frames: int
    segmented: int
    used: int
    pre3d: Pre3DStatistics
    reprojection: Reprojection2DStatistics
    pre3d_used: Pre3DStatistics
    reprojection_used: Reprojection2DStatistics

    def to_dict(self) -> dict[str, Any]:
        """The ``calibration`` / ``validation`` block of ``uscal.nwire/1``."""
        out: dict[str, Any] = {
            "frames": self.frames,
            "segmented": self.segmented,
            "used": self.used,
            "pre3d_mm": self.pre3d.to_dict(),
        }
        out.update(self.reprojection.to_dict())
        used = {"pre3d_mm": self.pre3d_used.to_dict()}
        used.update(self.reprojection_used.to_dict())
        out["used_frames"] = used
        return out


def _set_errors(
    image_to_probe: NDArray[np.float64],
    phantom_to_probe: NDArray[np.float64],
    points_px: NDArray[np.float64],
    phantom: PhantomDefinition,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """PRE3D errors (F, K, 3), their diagonal directions (F, K, 3), 2D residuals (F, W, 2)."""
    origins, directions = wire_lines(phantom)
    predicted = wire_image_points(image_to_probe, phantom_to_probe, origins, directions)
    residual = points_px - predicted
    mw = middle_wire_points(points_px, phantom)
    rot, trans = phantom_to_probe[:, :3, :3], phantom_to_probe[:, :3, 3]
    middle_probe = np.einsum("fij,fkj->fki", rot, mw.phantom_mm) + trans[:, None]
    mapped = (
        mw.image_px[..., :1] * image_to_probe[:3, 0]
        + mw.image_px[..., 1:2] * image_to_probe[:3, 1]
        + image_to_probe[:3, 3]
    )
    along = np.einsum("fij,kj->fki", rot, mw.diagonal_direction)
    return mapped - middle_probe, along, residual


def evaluate_set(
    image_to_probe: ArrayLike,
    phantom_to_probe: ArrayLike,
    points_px: ArrayLike,
    phantom: PhantomDefinition,
    *,
    segmented: ArrayLike,
    used: ArrayLike | None = None,
    confidence: float = CONFIDENCE_LEVEL,
) -> SetMetrics:
    """PRE3D and 2D reprojection figures of a calibration on a set of frames.

    Parameters
    ----------
    image_to_probe : (4, 4) array_like of float
        The calibration (px -> Probe mm).
    phantom_to_probe : (F, 4, 4) array_like of float
        ``inv(ProbeToReference) @ PhantomToReference`` per frame (any values
        where a frame is not segmented).
    points_px : (F, W, 2) array_like of float, px
        Segmented dots, phantom wire order, NaN where missing.
    phantom : PhantomDefinition
    segmented : (F,) array_like of bool
        Frames with every dot segmented (the PLUS "OK" frames).
    used : (F,) array_like of bool, optional
        Frames the solver kept (default: ``segmented``).

    Returns
    -------
    SetMetrics
    """
    m = np.asarray(image_to_probe, dtype=np.float64)
    p2p = np.asarray(phantom_to_probe, dtype=np.float64)
    pts = np.asarray(points_px, dtype=np.float64)
    seg = np.asarray(segmented, dtype=bool)
    use = seg.copy() if used is None else np.asarray(used, dtype=bool) & seg
    n = len(pts)
    if p2p.shape != (n, 4, 4) or seg.shape != (n,) or use.shape != (n,):
        raise InputError(
            f"phantom_to_probe, segmented and used must describe {n} frames, got "
            f"{p2p.shape}, {seg.shape}, {use.shape}"
        )
    names = phantom.wire_names

    def stats(mask: NDArray[np.bool_]) -> tuple[Pre3DStatistics, Reprojection2DStatistics]:
        if not mask.any():
            e = np.zeros((0, 3))
            return pre3d_statistics(e, e), reprojection_2d_statistics(
                np.zeros((0, len(names), 2)), m, names
            )
        err, along, res = _set_errors(m, p2p[mask], pts[mask], phantom)
        return (
            pre3d_statistics(err.reshape(-1, 3), along.reshape(-1, 3), confidence=confidence),
            reprojection_2d_statistics(res, m, names),
        )

    pre_all, rep_all = stats(seg)
    pre_used, rep_used = stats(use)
    return SetMetrics(
        frames=n,
        segmented=int(seg.sum()),
        used=int(use.sum()),
        pre3d=pre_all,
        reprojection=rep_all,
        pre3d_used=pre_used,
        reprojection_used=rep_used,
    )


def contiguous_blocks(n_frames: int, k: int) -> list[NDArray[np.int64]]:
    """Split ``0..n_frames-1`` into ``k`` contiguous blocks of (nearly) equal size.

    Cross-validation must hold out contiguous time blocks: neighbouring frames
    share pose errors, so random folds leak (DESIGN.md step 6).
    """
    if k < 2 or k > n_frames:
        raise InputError(f"cross-validation needs 2 <= K <= {n_frames} blocks, got {k}")
    return [b.astype(np.int64) for b in np.array_split(np.arange(n_frames), k)]


def mapped_point_errors(
    image_to_probe: ArrayLike,
    true_image_to_probe: ArrayLike,
    image_size: tuple[int, int],
    *,
    grid: int = 9,
) -> dict[str, float]:
    """Error of mapped image points against the truth over a grid of pixel centres.

    Parameters
    ----------
    image_to_probe, true_image_to_probe : (4, 4) array_like of float
        Estimated and true ImageToProbe.
    image_size : (int, int)
        ``(w, h)`` px; the grid spans pixel centres ``0..w-1`` and ``0..h-1``.
    grid : int
        Points per axis (9 -> 81 points).

    Returns
    -------
    dict with ``mean_mm``, ``p95_mm`` and ``max_mm``.
    """
    m = np.asarray(image_to_probe, dtype=np.float64)
    t = np.asarray(true_image_to_probe, dtype=np.float64)
    w, h = image_size
    uu, vv = np.meshgrid(np.linspace(0, w - 1, grid), np.linspace(0, h - 1, grid))
    pts = np.stack([uu.ravel(), vv.ravel(), np.zeros(uu.size), np.ones(uu.size)])
    d = np.linalg.norm((m @ pts - t @ pts)[:3], axis=0)
    return {
        "mean_mm": float(d.mean()),
        "p95_mm": float(np.percentile(d, 95)),
        "max_mm": float(d.max()),
    }
