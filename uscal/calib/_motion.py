"""Reversals of motion: does a sweep move back and forth (what a lag estimate needs)?

One counter for both lag estimators: the N-wire refinement with ``estimate_lag``
(:func:`uscal.calib.nwire.nonlinear.refine_nonlinear`, which refuses a sweep whose
velocity never reverses along its principal axis) and the temporal calibration
(:func:`uscal.calib.temporal.lag.estimate_lag`, which needs a few reversals of the
tracker signal). A lag is seen only through motion that changes direction; along a
monotonic pass it is indistinguishable from a translation offset.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["count_motion_reversals", "count_reversals"]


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
