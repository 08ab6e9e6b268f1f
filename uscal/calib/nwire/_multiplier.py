"""The Lagrange multiplier of the orthogonal-axis fit: safeguarded Newton steps on ``P - N``.

The root search of :func:`uscal.calib.nwire._labelling.fit_orthogonal_affine`
(Gander, Golub and von Matt, "A constrained eigenvalue problem", Linear Algebra
Appl. 114/115, 1989, doi:10.1016/0024-3795(89)90494-1). It runs on a handful
of systems at a time (the labelling hands it two hypotheses), each of nine
terms, for five to ten steps each: numpy's per-call overhead on arrays that small is
most of its time, so the steps are taken on Python floats
(:func:`_scalar_multipliers`), which round every operation as numpy does;
the sums are taken in numpy's order (:func:`_sum9`), so the multipliers are
the same, bit for bit, as those of the array version (:func:`_array_multipliers`,
``tests/calib/nwire/test_multiplier.py``). The array version takes over for
anything else (a zero denominator at a pole: the hard case; not nine terms).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import mul

import numpy as np
from numpy.typing import NDArray

ROOT_STEPS = 60
"""Most safeguarded Newton steps on the Lagrange multiplier of the orthogonality constraint."""

ROOT_TOLERANCE = 1e-10
"""Relative tolerance on the constraint ``c0 . c1 = 0`` (as ``|P - N| / (P + N)``)."""


def multipliers(d: NDArray[np.float64], g: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`constraint_multipliers` of the whitened systems ``(d, g)`` (H, 9) each.

    The bracket is ``(-1/d_max, -1/d_min)`` and the weights ``d g^2`` are split
    into ``P`` (``d > 0``) and ``N`` (``d < 0``); on Python floats when the
    steps are (the same operations as numpy's), else on arrays.
    """
    if d.shape[1] == 9:
        try:
            found = _scalar_multipliers_of(d.tolist(), g.tolist())
        except (ZeroDivisionError, ValueError, OverflowError):  # a pole: numpy gives inf, nan
            pass
        else:
            return np.array(found, dtype=np.float64)
    lo = -1.0 / d[:, -1]  # d ascending: d[:, -1] > 0 > d[:, 0]
    hi = -1.0 / d[:, 0]
    weights = d * g * g
    # f = P - N with P, N > 0: the terms with d > 0 and d < 0, stacked as (H, 2, 9)
    w_pn = np.stack([np.where(d > 0, weights, 0.0), np.where(d < 0, -weights, 0.0)], axis=1)
    return _array_multipliers(d, w_pn, lo, hi)


def _scalar_multipliers_of(d: list[list[float]], g: list[list[float]]) -> list[float]:
    """:func:`multipliers` on Python floats (raises ZeroDivisionError at a pole)."""
    w_pn = []
    for e, x in zip(d, g):
        weights = [di * gi * gi for di, gi in zip(e, x)]
        w_pn.append(
            (
                [w if di > 0 else 0.0 for w, di in zip(weights, e)],
                [-w if di < 0 else 0.0 for w, di in zip(weights, e)],
            )
        )
    lo = [-1.0 / e[-1] for e in d]
    hi = [-1.0 / e[0] for e in d]
    return _scalar_multipliers(d, w_pn, lo, hi)


def constraint_multipliers(
    d: NDArray[np.float64],
    w_pn: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Root ``lam`` of ``f(lam) = P(lam) - N(lam)`` in ``(lo, hi)`` for each system.

    Parameters
    ----------
    d : (H, 9) ndarray of float
        Eigenvalues of the whitened constraint, ascending.
    w_pn : (H, 2, 9) ndarray of float
        ``d g^2`` split into its positive (``P``) and negative (``N``) terms, both >= 0.
    lo, hi : (H,) ndarray of float
        The bracket ``(-1/d_max, -1/d_min)``; it holds 0.

    Returns
    -------
    (H,) ndarray of float
        The multipliers after the steps of :func:`_array_multipliers` (each system until
        it meets :data:`ROOT_TOLERANCE`); a pole (the hard case) gives a non-finite
        ``1 + lam d``, which the caller handles.
    """
    if d.shape[1] == 9:
        try:
            found = _scalar_multipliers(d.tolist(), w_pn.tolist(), lo.tolist(), hi.tolist())
        except (ZeroDivisionError, ValueError, OverflowError):  # a pole: numpy gives inf, nan
            pass
        else:
            return np.array(found, dtype=np.float64)
    return _array_multipliers(d, w_pn, lo, hi)


def _array_multipliers(
    d: NDArray[np.float64],
    w_pn: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
) -> NDArray[np.float64]:
    """:func:`constraint_multipliers` on arrays (any number of terms, poles included).

    Each system stops at its own convergence: a converged multiplier is not stepped
    again while the others go on (a step from the root can leave the bracket just
    narrowed to it and bisect away from it).
    """
    w_pn_d = -2.0 * w_pn * d[:, None, :]  # for the derivatives dP/dlam, dN/dlam
    lam = np.zeros_like(lo)  # the unconstrained solution; the bracket holds 0
    active = np.ones(len(lam), dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):  # at a pole: the hard case
        for _ in range(ROOT_STEPS):
            inv = 1.0 / (1.0 + lam[:, None] * d)
            inv2 = inv * inv
            pn = (w_pn * inv2[:, None, :]).sum(axis=2)
            p, n = pn[:, 0], pn[:, 1]
            active &= ~(np.abs(p - n) <= ROOT_TOLERANCE * (p + n))
            if not active.any():
                break
            above = p > n
            lo = np.where(active & above, lam, lo)
            hi = np.where(active & ~above, lam, hi)
            # Newton on phi = P^-1/2 - N^-1/2: increasing, nearly linear near either pole
            dpn = (w_pn_d * (inv2 * inv)[:, None, :]).sum(axis=2)
            root = np.sqrt(pn)
            phi = 1.0 / root[:, 0] - 1.0 / root[:, 1]
            slope = 0.5 * (dpn[:, 1] / (n * root[:, 1]) - dpn[:, 0] / (p * root[:, 0]))
            step = lam - phi / slope
            inside = np.isfinite(step) & (step > lo) & (step < hi)
            lam = np.where(active, np.where(inside, step, 0.5 * (lo + hi)), lam)
    return lam


def _sum9(t: list[float]) -> float:
    """Sum of nine terms in the order of numpy's pairwise sum (eight partial sums, then the
    ninth), so that it rounds as ``ndarray.sum`` along a contiguous axis of nine."""
    return ((t[0] + t[1]) + (t[2] + t[3])) + ((t[4] + t[5]) + (t[6] + t[7])) + t[8]


def _dot9(a: list[float], b: list[float]) -> float:
    """``(a * b).sum()`` of nine terms, rounded as numpy (:func:`_sum9`)."""
    t0, t1, t2, t3, t4, t5, t6, t7, t8 = map(mul, a, b)
    return ((t0 + t1) + (t2 + t3)) + ((t4 + t5) + (t6 + t7)) + t8


def _scalar_multipliers(
    d: list[list[float]],
    w_pn: Sequence[Sequence[list[float]]],
    lo: list[float],
    hi: list[float],
) -> list[float]:
    """:func:`_array_multipliers` on Python floats, operation for operation (each system
    on its own, as each stops at its own convergence there).

    Raises ZeroDivisionError where numpy would give inf or nan (a pole).
    """
    return [
        _scalar_root(e, w_p, w_n, lo_h, hi_h)
        for e, (w_p, w_n), lo_h, hi_h in zip(d, w_pn, lo, hi, strict=True)
    ]


def _scalar_root(e: list[float], w_p: list[float], w_n: list[float], lo: float, hi: float) -> float:
    """One system of :func:`_scalar_multipliers`: its safeguarded Newton steps from 0."""
    # -2.0 * w_pn * d in that order of the products (the array version's w_pn_d)
    w_pd = [-2.0 * w * x for w, x in zip(w_p, e)]
    w_nd = [-2.0 * w * x for w, x in zip(w_n, e)]
    lam = 0.0
    for _ in range(ROOT_STEPS):
        inv = [1.0 / (1.0 + lam * x) for x in e]
        inv2 = list(map(mul, inv, inv))
        p, n = _dot9(w_p, inv2), _dot9(w_n, inv2)
        if abs(p - n) <= ROOT_TOLERANCE * (p + n):
            break
        if p > n:
            lo = lam
        else:
            hi = lam
        inv3 = list(map(mul, inv2, inv))
        dp, dn = _dot9(w_pd, inv3), _dot9(w_nd, inv3)
        root_p, root_n = math.sqrt(p), math.sqrt(n)
        phi = 1.0 / root_p - 1.0 / root_n
        slope = 0.5 * (dn / (n * root_n) - dp / (p * root_p))
        step = lam - phi / slope
        lam = step if math.isfinite(step) and lo < step < hi else 0.5 * (lo + hi)
    return lam
