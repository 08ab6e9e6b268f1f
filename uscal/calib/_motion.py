"""Reversals of motion: does a sweep move back and forth (what a lag estimate needs)?

One counter for both lag estimators: the N-wire refinement with ``estimate_lag``
(:func:`uscal.calib.nwire.nonlinear.refine_nonlinear`, which refuses a sweep whose
velocity never reverses along its principal axis) and the temporal calibration
(:func:`uscal.calib.temporal.lag.estimate_lag`, which needs a few reversals of the
tracker signal). A lag is seen only through motion that changes direction; along a
monotonic pass it is indistinguishable from a translation offset. And the tracker
track a lag is estimated on, with its noise smoothed out (:func:`smooth_pose_track`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["count_motion_reversals", "count_reversals", "smooth_pose_track"]


def count_reversals(values: ArrayLike, *, hysteresis: float) -> int:
    """Number of reversals of motion of a 1D position signal.

    A reversal is counted when the signal, after rising (falling), falls
    (rises) by more than ``hysteresis`` from its running extreme, so that
    noise does not count. The first direction is the first move of more than
    ``hysteresis`` away from the running minimum (rising) or maximum (falling).

    Parameters
    ----------
    values : (K,) array_like of float
        Time-ordered positions.
    hysteresis : float
        Same unit as ``values``, > 0.

    Returns
    -------
    int

    Examples
    --------
    >>> t = np.linspace(0.0, 10.0, 201)
    >>> count_reversals(np.sin(2 * np.pi * 0.5 * t), hysteresis=0.2)
    10
    >>> count_reversals(t, hysteresis=0.1)
    0
    """
    x = np.asarray(values, dtype=np.float64)
    if len(x) == 0:
        return 0
    direction = 0
    hi = lo = ext = float(x[0])
    n = 0
    for v in x[1:].tolist():
        if direction == 0:
            hi, lo = max(hi, v), min(lo, v)
            if v - lo > hysteresis:
                direction, ext = 1, v
            elif hi - v > hysteresis:
                direction, ext = -1, v
        elif direction == 1:
            if v > ext:
                ext = v
            elif ext - v > hysteresis:
                n, direction, ext = n + 1, -1, v
        elif v < ext:
            ext = v
        elif v - ext > hysteresis:
            n, direction, ext = n + 1, 1, v
    return n


def count_motion_reversals(
    positions_mm: ArrayLike, *, min_swing_mm: float = 2.0
) -> tuple[int, float]:
    """Reversals of motion along the principal axis of a trajectory.

    The positions are projected on their first principal (PCA) axis and the
    reversals of that signal counted by :func:`count_reversals`.

    Parameters
    ----------
    positions_mm : (N, 3) array_like of float, mm
        Probe positions (translation of ProbeToReference) in time order.
    min_swing_mm : float
        A reversal counts only once the position has come back this far from
        the running extreme (hysteresis against tracker noise).

    Returns
    -------
    (reversals, range_mm) : number of reversals and peak-to-peak range along
    the principal (first PCA) axis.
    """
    p = np.asarray(positions_mm, dtype=np.float64)
    if len(p) < 3:
        return 0, 0.0
    centred = p - p.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    x = centred @ vt[0]
    return count_reversals(x, hysteresis=min_swing_mm), float(x.max() - x.min())


def smooth_pose_track(
    times_s: ArrayLike,
    poses: ArrayLike,
    valid: ArrayLike,
    *,
    upsample: int = 4,
    max_gap_s: float = 0.5,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """A tracker track with its noise smoothed out (cubic smoothing splines, GCV).

    Linear interpolation between noisy samples has less noise midway between
    samples than at them, so a lag estimated on raw poses is pulled towards
    half a sample period (by 15-35 ms at 10 Hz and 0.1-0.25 mm marker noise in
    simulation). The track is smoothed instead: positions, and rotation vectors
    relative to the mean rotation, each by a cubic smoothing spline whose weight
    is chosen by generalised cross-validation (a symmetric smoother: no phase
    shift), and sampled ``upsample`` times per original interval so that linear
    interpolation of the result (:func:`uscal.trackers.interpolate.interpolate_poses`)
    follows the spline.

    Parameters
    ----------
    times_s : (N,) array_like of float, s (strictly increasing over valid samples)
    poses : (N, 4, 4) array_like of float
    valid : (N,) array_like of bool
    upsample : int
        Samples per original interval.
    max_gap_s : float
        Intervals longer than this (s) are not bridged: their inner samples are invalid.

    Returns
    -------
    times_s : (M,) ndarray of float, s
    poses : (M, 4, 4) ndarray of float
    valid : (M,) ndarray of bool

    References
    ----------
    Wahba G., "Spline Models for Observational Data", SIAM 1990, ch. 4 (GCV).
    """
    from scipy.interpolate import make_smoothing_spline
    from scipy.spatial.transform import Rotation

    t = np.asarray(times_s, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    tv, pv = t[ok], p[ok]
    rot = Rotation.from_matrix(pv[:, :3, :3])
    mean = rot.mean()
    rotvec = (mean.inv() * rot).as_rotvec()
    steps = np.arange(upsample) / upsample
    fine = np.concatenate([(tv[:-1, None] + steps * np.diff(tv)[:, None]).ravel(), tv[-1:]])
    gap = np.repeat(np.diff(tv), upsample)
    fine_ok = np.concatenate([(gap <= max_gap_s) | (np.arange(len(gap)) % upsample == 0), [True]])
    smooth = np.empty((len(fine), 6))
    for k in range(3):
        smooth[:, k] = make_smoothing_spline(tv, pv[:, k, 3])(fine)
        smooth[:, 3 + k] = make_smoothing_spline(tv, rotvec[:, k])(fine)
    out = np.tile(np.eye(4), (len(fine), 1, 1))
    out[:, :3, 3] = smooth[:, :3]
    out[:, :3, :3] = (mean * Rotation.from_rotvec(smooth[:, 3:])).as_matrix()
    return fine, out, fine_ok
