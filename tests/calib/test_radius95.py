"""The radius95 bisection with decisions known in advance gives the plain bisection's bits,
and so does a plain bisection on scipy's erf (uscal's own erf changes no decision)."""

from __future__ import annotations

import numpy as np
from scipy.special import chdtri
from scipy.special import erf as scipy_erf

from uscal.calib._radius95 import HALVINGS, bisect_radius2, mean_cdf, sphere_points
from uscal.calib._special import chi2_upper_quantile
from uscal.calib.covariance import radius95


def _scipy_mean_cdf(x: np.ndarray, inv_q: np.ndarray) -> np.ndarray:
    """:func:`mean_cdf` as it was, on scipy.special.erf."""
    y = np.minimum(x[:, None] * inv_q, 1e3)
    return (scipy_erf(np.sqrt(0.5 * y)) - np.sqrt(2.0 * y / np.pi) * np.exp(-0.5 * y)).mean(axis=1)


def _plain_bisection(cov: np.ndarray, level: float = 0.95, cdf=mean_cdf) -> np.ndarray:
    """radius95 as it was: every halving evaluates the lattice mean (the reference)."""
    lam = np.clip(np.linalg.eigvalsh(cov), 0.0, None)
    lmax = lam.max(axis=1)
    out = np.zeros(len(lam))
    ok = lmax > 0
    q = lam[ok] @ (sphere_points(512) ** 2).T
    lo = np.full(int(ok.sum()), chi2_upper_quantile(1, 1.0 - level)) * lmax[ok]
    hi = np.full(int(ok.sum()), chi2_upper_quantile(3, 1.0 - level)) * lmax[ok]
    inv_q = 1.0 / np.maximum(q, 1e-300 * lmax[ok][:, None])
    for _ in range(HALVINGS):
        mid = 0.5 * (lo + hi)
        below = cdf(mid, inv_q) < level
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    out[ok] = np.sqrt(0.5 * (lo + hi))
    return out


def test_radius95_is_bit_identical_to_the_plain_bisection(rng: np.random.Generator) -> None:
    a = rng.normal(size=(600, 3, 3)) * np.exp(rng.uniform(-7.0, 1.0, size=(600, 1, 3)))
    cov = a @ a.transpose(0, 2, 1)
    edge = np.stack([np.diag([1.0, 0.0, 0.0]), np.eye(3), np.zeros((3, 3)), np.diag([1, 1e-12, 0])])
    cov = np.concatenate([cov, edge])
    for level in (0.95, 0.5, 0.999):
        got = radius95(cov, level=level)
        assert np.array_equal(got, _plain_bisection(cov, level))
        assert np.array_equal(got, _plain_bisection(cov, level, _scipy_mean_cdf))


def test_a_bad_start_only_costs_steps(rng: np.random.Generator) -> None:
    a = rng.normal(size=(50, 3, 3))
    lam = np.clip(np.linalg.eigvalsh(a @ a.transpose(0, 2, 1)), 0.0, None)
    inv_q = 1.0 / (lam @ (sphere_points(512) ** 2).T)
    lo, hi = chdtri(1.0, 0.05) * lam.max(axis=1), chdtri(3.0, 0.05) * lam.max(axis=1)
    good = bisect_radius2(lo, hi, inv_q, 0.95, 0.5 * (lo + hi))
    for start in (lo, hi, np.full(50, 1e9), np.full(50, -1.0)):
        assert np.array_equal(bisect_radius2(lo, hi, inv_q, 0.95, start), good)
