"""uscal's own special functions (no scipy.special on the N-wire path) against references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import chdtri, ndtri

from uscal.calib._special import (
    chi2_quantile_wilson_hilferty,
    chi2_upper_quantile,
    erf,
    normal_quantile,
)


def _ulps(got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))


def test_erf_is_within_2_ulp_of_math_erf(rng: np.random.Generator) -> None:
    x = np.concatenate(
        [
            rng.uniform(0.0, 7.0, 600_000),
            np.linspace(0.0, 7.0, 400_001),  # the nodes j / 64 and the half-way points
            rng.uniform(0.0, 0.05, 50_000),  # erf ~ x: relative error, not absolute
            rng.uniform(5.8, 6.1, 50_000),  # where erf becomes 1.0
            np.sqrt(0.5 * rng.uniform(0.0, 1e3, 50_000)),  # radius95's arguments
        ]
    )
    ref = np.array([math.erf(v) for v in x.tolist()])
    got = erf(x)
    assert got.shape == x.shape
    assert _ulps(got, ref).max() <= 2.0
    assert np.all(got[ref == 1.0] == 1.0)
    assert np.all(got <= 1.0)
    assert erf(np.zeros(3)).tolist() == [0.0, 0.0, 0.0]
    assert erf(np.array([1e3, np.inf])).tolist() == [1.0, 1.0]


def test_erf_keeps_the_shape_of_its_argument(rng: np.random.Generator) -> None:
    x = rng.uniform(0.0, 8.0, size=(3, 40_000))  # more than one piece of _CHUNK values
    assert np.array_equal(erf(x), erf(x.ravel()).reshape(3, 40_000))
    assert erf(0.5).shape == () and float(erf(0.5)) == pytest.approx(math.erf(0.5), rel=1e-15)


def test_chi2_quantiles_are_correctly_rounded() -> None:
    # 30-digit roots of Q(x) = 0.05000000000000004441 (the double 1 - 0.95), from mpmath
    # (gammainc, 50 digits); scipy's chdtri is one ulp off at both
    assert chi2_upper_quantile(1, 1.0 - 0.95) == float("3.841458820694124469101699")
    assert chi2_upper_quantile(3, 1.0 - 0.95) == float("7.814727903251177973514610")


@pytest.mark.parametrize("dof", [1, 3])
@pytest.mark.parametrize("tail", [0.9, 0.5, 0.05, 1e-3, 1e-6, 1e-12])
def test_chi2_quantiles_agree_with_scipy(dof: int, tail: float) -> None:
    assert chi2_upper_quantile(dof, tail) == pytest.approx(chdtri(float(dof), tail), rel=2e-15)


def test_chi2_quantile_rejects_what_it_does_not_do() -> None:
    with pytest.raises(ValueError, match="dof"):
        chi2_upper_quantile(2, 0.05)
    with pytest.raises(ValueError, match="tail"):
        chi2_upper_quantile(1, 1.0)


@pytest.mark.parametrize("p", [1e-9, 0.025, 0.5, 0.95, 0.999, 1.0 - 1e-9])
def test_normal_quantile_agrees_with_scipy(p: float) -> None:
    assert normal_quantile(p) == pytest.approx(ndtri(p), rel=1e-13, abs=1e-15)


def test_wilson_hilferty_is_close_for_radius95s_degrees_of_freedom() -> None:
    dof = np.linspace(1.0, 3.0, 21)  # s1^2 / s2 of three eigenvalues
    for p in (0.5, 0.95, 0.999):
        approx = chi2_quantile_wilson_hilferty(dof, p)
        assert approx.shape == dof.shape
        assert np.allclose(approx, chdtri(dof, 1.0 - p), rtol=0.05)
