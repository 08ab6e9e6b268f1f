"""Where a touch puts its landmark: the Reference point a dwell of the stylus tip stands for.

While the tip rests in a divot and the shaft swings, each frame gives a tip
position ``p_i = R_i tip + t_i`` (StylusToReference applied to the tip). A tip
that stays at the divot's apex makes them scatter about one point by the
tracker noise alone; a tip that slides or rolls along the divot's conical
wall (:class:`uscal.simulate.stylus.DivotWander`) makes them wander too. Three
ways to place the landmark from them (:data:`PLACEMENT_METHODS`):

``"pivot"``
    The touch's pivot point: the mean of the ``p_i`` over the dwell after
    the 3-sigma pose rejection of :func:`uscal.calib.stylus.pivot.calibrate_pivots`
    (with the tip fixed, the multi-pivot least squares reduces to that mean).
``"steady"``
    The mean over the steadiest window of ``window_s`` (1 s: PLUS's landmark
    detector averages the tip over its 1 s detection time): the window whose
    ``p_i`` have the smallest RMS spread about their mean.
``"robust"``
    A Tukey-biweight M-estimate of location over the whole dwell, started
    from the steady window's mean, with the scale fixed from the spread about
    it: frames near the steady window count fully, frames where the tip slid
    away from it count less, or not at all (a blend of the two above).

Which is the default was decided by the truth error of the registration on
simulated recordings with a wandering tip (``benchmarks/bench_landmark_placement.py``):
see :data:`DEFAULT_PLACEMENT`.

References
----------
P. J. Huber, E. M. Ronchetti, *Robust Statistics*, 2nd ed., Wiley 2009,
sec. 4.8 (the biweight). doi:10.1002/9780470434697
PLUS toolkit ``vtkIGSIOLandmarkDetectionAlgo`` (the 1 s detection window).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal._validation import check_choice
from uscal.calib.stylus._placement import DEFAULT_PLACEMENT, PLACEMENT_METHODS

__all__ = [
    "DEFAULT_PLACEMENT",
    "PLACEMENT_METHODS",
    "TouchPoints",
    "place_touch_points",
    "robust_location",
    "steadiest_window",
]

_BIWEIGHT_C = 4.685  # 95 % efficiency at the normal (per axis)
_CHI2_3_MEDIAN = 2.365974  # median of chi-square with 3 degrees of freedom


@dataclass(frozen=True, slots=True)
class TouchPoints:
    """Result of :func:`place_touch_points`: one point per touch.

    Attributes
    ----------
    points_mm : (K, 3) ndarray of float, mm, ``Reference`` frame
        The landmark point each touch stands for.
    sd_mm : (K,) ndarray of float, mm
        Its standard error (root of the covariance trace), from the spread of
        the frames used and their (effective) number; frames are taken as
        independent, so a wander correlated in time makes the true error larger.
    spread_rms_mm : (K,) ndarray of float, mm
        RMS distance of the frames used from the point.
    windows_s : (K, 2) ndarray of float, s
        Start and end time of the frames that went into each point.
    method : str
        One of :data:`PLACEMENT_METHODS`.
    """

    points_mm: NDArray[np.float64]
    sd_mm: NDArray[np.float64]
    spread_rms_mm: NDArray[np.float64]
    windows_s: NDArray[np.float64]
    method: str


def steadiest_window(tips_mm: ArrayLike, times_s: ArrayLike, window_s: float) -> tuple[int, int]:
    """The run of frames spanning ``window_s`` whose tip positions spread least.

    Parameters
    ----------
    tips_mm : (M, 3) array_like of float, mm
        Tip positions of one touch, in time order.
    times_s : (M,) array_like of float, s
        Their times, increasing.
    window_s : float, s
        Window length; a window holds the frames with ``t_j <= t < t_j + window_s``.

    Returns
    -------
    (start, stop) : int
        Slice of the frames (``stop`` exclusive) with the smallest RMS distance
        from their own mean; the whole touch when it is shorter than
        ``window_s`` or has fewer than 3 frames per window.
    """
    tips = np.asarray(tips_mm, dtype=np.float64)
    times = np.asarray(times_s, dtype=np.float64)
    m = len(tips)
    if window_s <= 0 or not np.isfinite(window_s):
        raise InputError(f"window_s must be a positive number, got {window_s}")
    if m < 3:
        return 0, m
    stops = np.searchsorted(times, times + window_s - 1e-9, side="left")
    starts = np.arange(m)
    dt = float(np.median(np.diff(times)))
    # a window must fit before the touch ends (one frame interval of slack) and hold 3 frames
    full = (times + window_s <= times[-1] + dt + 1e-9) & (stops - starts >= 3)
    if not full.any():
        return 0, m
    centred = tips - tips.mean(axis=0)
    c1 = np.r_[np.zeros((1, 3)), np.cumsum(centred, axis=0)]
    c2 = np.r_[0.0, np.cumsum(np.einsum("ij,ij->i", centred, centred))]
    count = (stops - starts).astype(np.float64)
    mean = (c1[stops] - c1[starts]) / count[:, None]
    # RMS spread^2 = mean |p|^2 - |mean p|^2 (centred first, so no cancellation)
    spread2 = (c2[stops] - c2[starts]) / count - np.einsum("ij,ij->i", mean, mean)
    spread2[~full] = np.inf
    best = int(np.argmin(spread2))
    return best, int(stops[best])


def robust_location(
    points_mm: ArrayLike, start_mm: ArrayLike, *, max_iterations: int = 50
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tukey-biweight M-estimate of the location of 3D points, from a starting point.

    Parameters
    ----------
    points_mm : (M, 3) array_like of float, mm
    start_mm : (3,) array_like of float, mm
        Starting location (the steady window's mean); it also fixes the scale.

    Returns
    -------
    location_mm : (3,) ndarray of float, mm
    weights : (M,) ndarray of float
        Final weights in [0, 1].

    Notes
    -----
    Per-axis scale ``sigma = sqrt(median d_i^2 / chi2_3.median)`` from the
    distances ``d_i`` to the start; weights ``w_i = (1 - (d_i / (c sigma))^2)^2``
    for ``d_i < c sigma``, else 0, with ``c = 4.685`` (Huber & Ronchetti 2009,
    sec. 4.8); iteratively reweighted means until the location moves less
    than 1e-6 mm.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    loc = np.asarray(start_mm, dtype=np.float64).copy()
    d2 = np.einsum("ij,ij->i", pts - loc, pts - loc)
    sigma = max(float(np.sqrt(np.median(d2) / _CHI2_3_MEDIAN)), 1e-6)
    bound = _BIWEIGHT_C * sigma
    w = np.ones(len(pts))
    for _ in range(max_iterations):
        d = np.linalg.norm(pts - loc, axis=1)
        w = np.where(d < bound, (1.0 - (d / bound) ** 2) ** 2, 0.0)
        if w.sum() <= 0:
            break
        new = (w[:, None] * pts).sum(axis=0) / w.sum()
        moved = float(np.linalg.norm(new - loc))
        loc = new
        if moved < 1e-6:
            break
    return loc, w


def _weighted_stats(
    points: NDArray[np.float64], location: NDArray[np.float64], w: NDArray[np.float64]
) -> tuple[float, float]:
    """(standard error, RMS spread) of a weighted mean, with the effective frame count."""
    d2 = np.einsum("ij,ij->i", points - location, points - location)
    spread = float(np.sqrt(np.sum(w * d2) / np.sum(w)))
    n_eff = float(np.sum(w) ** 2 / np.sum(w * w))
    return spread / np.sqrt(max(n_eff - 1.0, 1.0)), spread


def place_touch_points(
    stylus_to_reference: ArrayLike,
    times_s: ArrayLike,
    frames: Sequence[ArrayLike],
    tip_mm: ArrayLike,
    *,
    method: str = DEFAULT_PLACEMENT,
    window_s: float = 1.0,
) -> TouchPoints:
    """The landmark point of each touch, for a given stylus tip.

    Parameters
    ----------
    stylus_to_reference : (N, 4, 4) array_like of float
        StylusToReference of valid frames, mm.
    times_s : (N,) array_like of float, s
    frames : sequence of (M_k,) array_like of int
        The frames (indices into the poses, increasing) of each touch.
    tip_mm : (3,) array_like of float, mm
        The stylus tip in the ``Stylus`` frame.
    method : {"pivot", "steady", "robust"}
        See the module notes.
    window_s : float, s
        The steady window's length (``"steady"``, ``"robust"``).

    Returns
    -------
    TouchPoints

    Raises
    ------
    InputError
        Unknown method, bad tip, a touch with fewer than 3 frames.
    """
    from uscal.calib.stylus.pivot import calibrate_pivots

    check_choice(method, PLACEMENT_METHODS, "method")
    poses = np.asarray(stylus_to_reference, dtype=np.float64)
    times = np.asarray(times_s, dtype=np.float64)
    tip = np.asarray(tip_mm, dtype=np.float64)
    if tip.shape != (3,) or not np.all(np.isfinite(tip)):
        raise InputError(f"tip_mm must be a finite (3,) vector, got shape {tip.shape}")
    groups = [np.asarray(f, dtype=np.intp) for f in frames]
    if not groups or any(len(f) < 3 for f in groups):
        raise InputError("every touch needs at least 3 frames")
    k = len(groups)
    points, sd, spread, windows = np.zeros((k, 3)), np.zeros(k), np.zeros(k), np.zeros((k, 2))
    if method == "pivot":
        sel = np.concatenate(groups)
        labels = np.concatenate([np.full(len(f), j) for j, f in enumerate(groups)])
        multi = calibrate_pivots(poses[sel], labels, tip_mm=tip)
        windows[:] = [[times[f[0]], times[f[-1]]] for f in groups]
        return TouchPoints(
            multi.pivots_mm, multi.segment_pivot_sd_mm, multi.segment_rms_mm, windows, method
        )
    for j, f in enumerate(groups):
        tips = poses[f, :3, :3] @ tip + poses[f, :3, 3]
        a, b = steadiest_window(tips, times[f], window_s)
        steady = tips[a:b].mean(axis=0)
        if method == "steady":
            w = np.zeros(len(f))
            w[a:b] = 1.0
            points[j] = steady
        else:
            points[j], w = robust_location(tips, steady)
        sd[j], spread[j] = _weighted_stats(tips, points[j], w)
        used = np.flatnonzero(w > 0)
        windows[j] = times[f[used[0]]], times[f[used[-1]]]
    return TouchPoints(points, sd, spread, windows, method)
