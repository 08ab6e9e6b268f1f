"""The bisection of :func:`uscal.calib.covariance.radius95`, with its decisions known in advance.

``radius95`` halves a bracket of ``r^2`` 26 times; each halving keeps the lower half
when ``P(|e|^2 <= mid) < level``, where ``P`` is the mean of the chi-square CDF over a
512-point sphere lattice (:func:`mean_cdf`). Evaluating ``P`` dominates its cost.
:func:`bisect_radius2` gives the same 26 decisions, hence the same bits, with a
fraction of the evaluations:

1. a safeguarded Halley iteration from the moment-matched (Satterthwaite) guess finds
   the root ``x*`` of ``P(x) = level`` to about 1e-13 relative in 2-3 steps (``P'`` is
   the chi-square density, ``t / 2`` below, and ``P''`` follows, at no extra special
   function);
2. two evaluations, exactly as the bisection computes them, check that
   ``P(a) < level - DELTA`` and ``P(b) > level + DELTA`` at ``a, b = x* (1 -+ MARGIN)``;
3. the bisection then runs on the bracket, deciding ``mid <= a`` (below) and
   ``mid >= b`` (not below) without evaluating, and evaluating ``P`` as before
   only for a ``mid`` between ``a`` and ``b`` (rare: about 3 % of the points).

Why the decisions are the bisection's: the computed ``P`` differs from the exact mean
of the exact CDF at the same (rounded) arguments by at most ~1e-15 (a few ulp per
term, then the mean), and the exact one does not decrease with ``mid`` (the rounded
product ``mid / q`` and the CDF are monotone). So ``mid <= a`` gives a computed
``P(mid) <= P(a) + 2e-15 < level``, and ``mid >= b`` a computed ``P(mid) > level``:
``DELTA = 1e-12`` leaves a factor of 500. A point whose check fails (Newton not
converged, a flat ``P``) is bisected with every evaluation, as before.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from uscal.calib._special import erf

HALVINGS = 26
"""Bracket halvings (the bracket's ratio is 2.03: 26 halvings = 3e-8 relative)."""

MARGIN = 1e-9
"""Relative half-width of the checked interval about the Newton root."""

DELTA = 1e-12
"""How far from ``level`` ``P`` must be at the interval's ends (computed ``P`` errs ~1e-15)."""

NEWTON_STEPS = 12


def chi2_3_cdf(y: NDArray[np.float64]) -> NDArray[np.float64]:
    """CDF of the chi-square distribution with 3 degrees of freedom."""
    y = np.maximum(y, 0.0)
    return erf(np.sqrt(0.5 * y)) - np.sqrt(2.0 * y / np.pi) * np.exp(-0.5 * y)


def sphere_points(n: int) -> NDArray[np.float64]:
    """``n`` nearly uniform unit vectors (Fibonacci lattice), (n, 3)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def mean_cdf(x: NDArray[np.float64], inv_q: NDArray[np.float64]) -> NDArray[np.float64]:
    """``P(|e|^2 <= x)`` per row, as the bisection computes it: (K,) from (K,) and (K, n)."""
    arg = np.minimum(x[:, None] * inv_q, 1e3)  # F_chi2_3(1e3) = 1 in double precision
    return chi2_3_cdf(arg).mean(axis=1)


def _newton_root(
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    inv_q: NDArray[np.float64],
    level: float,
    start: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Root of ``P(x) = level`` in ``[lo, hi]`` per row (Halley's method from ``start``,
    bisection when a step leaves the bracket); each step evaluates only the rows still
    moving."""
    lo, hi = lo.copy(), hi.copy()
    x = np.clip(start, lo, hi)
    active = np.arange(len(x))
    for _ in range(NEWTON_STEPS):
        xa, iq = x[active], inv_q[active]
        y = np.minimum(xa[:, None] * iq, 1e3)
        t = np.sqrt(2.0 * y / np.pi) * np.exp(-0.5 * y)
        g = (erf(np.sqrt(0.5 * y)) - t).mean(axis=1) - level
        # d/dx F_chi2_3(x / q) = f(x / q) / q with f = t / 2, and f'(y) = f(y) (1 / y - 1) / 2
        slope = 0.5 * (t * iq).mean(axis=1)
        curve = 0.25 * (t * (1.0 / y - 1.0) * iq * iq).mean(axis=1)
        la = np.where(g < 0.0, xa, lo[active])
        ha = np.where(g < 0.0, hi[active], xa)
        lo[active], hi[active] = la, ha
        with np.errstate(divide="ignore", invalid="ignore"):
            step = xa - 2.0 * g * slope / (2.0 * slope * slope - g * curve)  # Halley
        inside = np.isfinite(step) & (step >= la) & (step <= ha)
        new = np.where(inside, step, 0.5 * (la + ha))
        x[active] = new
        active = active[np.abs(new - xa) > 1e-13 * xa]
        if not len(active):
            break
    return x


def bisect_radius2(
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    inv_q: NDArray[np.float64],
    level: float,
    start: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The bracket ``lo + hi`` of ``r^2`` after :data:`HALVINGS` halvings (see module notes).

    Parameters
    ----------
    lo, hi : (K,) ndarray of float
        The starting bracket of ``r^2`` (mm^2) per point.
    inv_q : (K, n) ndarray of float
        ``1 / q(w)`` over the sphere lattice (1 / mm^2).
    level : float
    start : (K,) ndarray of float
        A guess of the root (any value: it only saves Newton steps), e.g. the
        moment-matched (Satterthwaite) scaled chi-square quantile.

    Returns
    -------
    (K,) ndarray of float: ``lo + hi`` at the end (``r = sqrt(0.5 (lo + hi))``).
    """
    root = _newton_root(lo, hi, inv_q, level, start)
    a, b = root * (1.0 - MARGIN), root * (1.0 + MARGIN)
    checked = (mean_cdf(a, inv_q) < level - DELTA) & (mean_cdf(b, inv_q) > level + DELTA)
    a = np.where(checked, a, -np.inf)
    b = np.where(checked, b, np.inf)
    for _ in range(HALVINGS):
        mid = 0.5 * (lo + hi)
        below = mid <= a
        unsure = np.flatnonzero((mid > a) & (mid < b))
        if len(unsure):
            below[unsure] = mean_cdf(mid[unsure], inv_q[unsure]) < level
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return lo + hi
