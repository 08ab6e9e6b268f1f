"""The special functions uscal's default N-wire run needs, without importing ``scipy.special``.

Importing ``scipy.special`` costs about 0.1 s of CPU under the GIL (competing with the
detection threads) and several MB of memory, for three uses:

- :func:`erf`, vectorised, for ``x >= 0`` (the chi-square CDF of :mod:`uscal.calib._radius95`,
  about 1e6 evaluations per run): a Taylor expansion about the nearest node of a table;
- :func:`chi2_upper_quantile` for 1 and 3 degrees of freedom (the bracket of
  :func:`uscal.calib.covariance.radius95`): Newton's method on the closed-form tails;
- :func:`chi2_quantile_wilson_hilferty`, any degrees of freedom (Newton's start only).

The Taylor coefficients use the derivative identity of erf (Abramowitz & Stegun 1964,
7.1.19): ``erf^(n+1)(x) = 2 / sqrt(pi) (-1)^n H_n(x) exp(-x^2)``, ``H_n`` the physicists'
Hermite polynomials (``H_0 = 1``, ``H_1 = 2x``, ``H_{n+1} = 2x H_n - 2n H_{n-1}``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["chi2_quantile_wilson_hilferty", "chi2_upper_quantile", "erf", "normal_quantile"]

ERF_NODES_PER_UNIT = 64
"""Table nodes ``x0 = j / 64``: ``|x - x0| <= 1/128``."""

ERF_END = 6.0
"""Last node: erf(x) rounds to 1.0 in double precision from x ~ 5.93 on."""

ERF_ORDER = 8
"""Taylor terms past the node's value (the next, ``|erf^(9)(x0)| / 9! (1/128)^9``, < 6e-22)."""

ERFC_FROM = 0.5
"""From this node on, erf is formed as ``1 - erfc``: the small ``erfc(x0) - ...`` carries
the table's rounding, so the result is rounded once (about half an ulp)."""


@functools.cache
def _erf_table() -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(one, base, coef)`` per node: ``erf(x0 + h) = one + (base + sum_n coef[n-1] h^n)``.

    ``one, base`` are ``0, erf(x0)`` below :data:`ERFC_FROM` and ``1, -erfc(x0)`` from it;
    ``coef`` is (ERF_ORDER, nodes), ``coef[n-1] = erf^(n)(x0) / n!``.
    """
    nodes = np.arange(int(ERF_END * ERF_NODES_PER_UNIT) + 1) / ERF_NODES_PER_UNIT
    coef = np.empty((ERF_ORDER, len(nodes)))
    one, base = np.zeros(len(nodes)), np.empty(len(nodes))
    for j, x0 in enumerate(nodes.tolist()):
        if x0 >= ERFC_FROM:
            one[j], base[j] = 1.0, -math.erfc(x0)
        else:
            base[j] = math.erf(x0)
        gauss = 2.0 / math.sqrt(math.pi) * math.exp(-x0 * x0)
        h_prev, h_n = 0.0, 1.0  # H_{n-1}, H_n
        for n in range(ERF_ORDER):  # coef[n] = erf^(n+1)(x0) / (n+1)!
            coef[n, j] = gauss * (-1.0) ** n * h_n / math.factorial(n + 1)
            h_prev, h_n = h_n, 2.0 * x0 * h_n - 2.0 * n * h_prev
    return one, base, coef


def erf(x: ArrayLike) -> NDArray[np.float64]:
    """The error function of finite ``x >= 0``, vectorised, within ~1 ulp of ``math.erf``.

    Taylor expansion about the nearest node ``x0 = j / 64`` (``|h| = |x - x0| <= 1/128``,
    ``h`` exact by Sterbenz's lemma), evaluated by Horner's rule; ``x >= 6`` gives 1.0
    (``erf(6) = 1 - 2e-17``). Negative ``x`` is not supported (the radius95 arguments are
    square roots). Done in pieces of :data:`_CHUNK` values, which stay in the CPU cache
    through the ~20 passes (twice as fast as whole 1e6-value arrays).
    """
    x = np.asarray(x, dtype=np.float64)
    flat = x.reshape(-1)
    out = np.empty(len(flat))
    for start in range(0, len(flat), _CHUNK):
        out[start : start + _CHUNK] = _erf_piece(flat[start : start + _CHUNK])
    return out.reshape(x.shape)


_CHUNK = 1 << 14
_ROUNDER = 1.5 * 2.0**52
"""Adding it to ``0 <= v < 2^51`` rounds ``v`` to an integer held in the low mantissa bits."""
_ROUNDER_BITS = int(np.array(_ROUNDER).view(np.int64))


def _erf_piece(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`erf` of a 1-D piece."""
    one, base, coef = _erf_table()
    x = np.minimum(x, ERF_END)
    # the nearest node, by the 1.5 * 2^52 trick (a float-to-int cast costs 3 times more)
    node = x * ERF_NODES_PER_UNIT + _ROUNDER
    j = node.view(np.int64) - _ROUNDER_BITS
    node -= _ROUNDER
    node *= 1.0 / ERF_NODES_PER_UNIT
    h = x - node
    acc = np.take(coef[-1], j, mode="clip")
    for row in coef[-2::-1]:
        acc *= h
        acc += np.take(row, j, mode="clip")
    acc *= h
    acc += np.take(base, j, mode="clip")
    acc += np.take(one, j, mode="clip")  # 1 + (-erfc) from ERFC_FROM on: one rounding
    return acc


def _chi2_tail(x: float, dof: int) -> tuple[float, float]:
    """``(Q(x), -Q'(x))``: upper tail and density of the chi-square distribution, dof 1 or 3.

    ``Q_1(x) = erfc(sqrt(x / 2))``, ``Q_3(x) = Q_1(x) + sqrt(2 x / pi) exp(-x / 2)``; the
    densities ``exp(-x / 2) / sqrt(2 pi x)`` and ``sqrt(x / (2 pi)) exp(-x / 2)``.
    """
    tail = math.erfc(math.sqrt(0.5 * x))
    gauss = math.exp(-0.5 * x) / math.sqrt(2.0 * math.pi * x)
    if dof == 1:
        return tail, gauss
    return tail + 2.0 * x * gauss, x * gauss


def chi2_upper_quantile(dof: int, tail: float) -> float:
    """``x`` with ``P(chi2_dof > x) = tail`` for 1 or 3 degrees of freedom (``chdtri``).

    Newton's method on the upper tail (computed through erfc, so to ~1e-16 relative even
    for a small tail) from the Wilson-Hilferty value, until the step is below an ulp.
    """
    if dof not in (1, 3):
        raise ValueError(f"dof must be 1 or 3, got {dof}")
    if not 0.0 < tail < 1.0:
        raise ValueError(f"tail must be in (0, 1), got {tail}")
    x = max(float(chi2_quantile_wilson_hilferty(float(dof), 1.0 - tail)), 1e-300)
    for _ in range(100):
        q, density = _chi2_tail(x, dof)
        # the Newton step, halved while it would leave x > 0 (convex tail: never for long)
        step = (q - tail) / density
        while x + step <= 0.0:
            step *= 0.5
        x += step
        if abs(step) <= 0.5 * math.ulp(x):
            break
    return x


def normal_quantile(p: float) -> float:
    """``z`` with ``Phi(z) = p``, the standard normal quantile.

    Newton's method on the smaller tail ``q = min(p, 1 - p)``, ``Phi(-|z|) = erfc(|z| / sqrt 2)
    / 2`` (to ~1e-16 relative however small ``q``), from 0: ``Phi`` is convex there, so the
    iterates decrease to the root without overshooting.
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    q = min(p, 1.0 - p)
    z = 0.0
    for _ in range(200):
        phi = 0.5 * math.erfc(-z / math.sqrt(2.0))
        step = (phi - q) / (math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi))
        z -= min(step, 1.0)  # bounded steps: the density is tiny in the tails
        if step <= 1e-15 * max(abs(z), 1.0):
            break
    return z if p < 0.5 else 0.0 - z  # (not -0.0 at p = 0.5)


def chi2_quantile_wilson_hilferty(dof: ArrayLike, p: float) -> NDArray[np.float64]:
    """Approximate ``p``-quantile of the chi-square distribution, any (array of) ``dof > 0``.

    ``(x / k)^(1/3)`` is nearly normal with mean ``1 - 2 / (9k)`` and variance ``2 / (9k)``
    (Wilson & Hilferty 1931), so ``x ~ k (1 - 2 / (9k) + z sqrt(2 / (9k)))^3`` with ``z``
    the normal ``p``-quantile; a few per cent off for ``k`` near 1 (a start value only).
    """
    k = np.asarray(dof, dtype=np.float64)
    v = 2.0 / (9.0 * k)
    return k * np.maximum(1.0 - v + normal_quantile(p) * np.sqrt(v), 0.0) ** 3
