"""The multiplier of the orthogonal-axis fit on Python floats: the array version's, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from uscal.calib.nwire import _labelling, _multiplier


def _systems(seed: int, h: int) -> tuple[np.ndarray, ...]:
    """The inputs of the root search for ``h`` random well-posed fits (as fit_orthogonal_affine)."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((h, 18, 9)) * rng.uniform(0.01, 100.0, (h, 1, 9))
    m = np.swapaxes(a, 1, 2) @ a
    chol_inv = np.linalg.inv(np.linalg.cholesky(m))
    w = chol_inv @ _labelling._Q @ np.swapaxes(chol_inv, 1, 2)
    d, _ = np.linalg.eigh(0.5 * (w + np.swapaxes(w, 1, 2)))
    g = rng.standard_normal((h, 9)) * 10.0 ** rng.integers(-6, 3, (h, 9))
    weights = d * g * g
    w_pn = np.stack([np.where(d > 0, weights, 0.0), np.where(d < 0, -weights, 0.0)], axis=1)
    return d, w_pn, -1.0 / d[:, -1], -1.0 / d[:, 0], g


@pytest.mark.parametrize("h", [1, 2, 5])
def test_scalar_steps_equal_the_array_steps_bit_for_bit(h: int):
    for seed in range(60):
        d, w_pn, lo, hi, g = _systems(seed, h)
        expected = _multiplier._array_multipliers(d, w_pn, lo, hi)
        found = _multiplier.constraint_multipliers(d, w_pn, lo, hi)
        assert found.tobytes() == expected.tobytes()
        # from (d, g), the weights and the bracket on Python floats as well
        assert _multiplier.multipliers(d, g).tobytes() == expected.tobytes()
        # and the multiplier meets the constraint (P = N), so the test can fail
        inv2 = 1.0 / (1.0 + found[:, None] * d) ** 2
        p, n = (w_pn * inv2[:, None, :]).sum(axis=2).T
        assert np.all(np.abs(p - n) <= 1e-6 * (p + n))


def test_sum9_rounds_as_numpy():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((4000, 9)) * 10.0 ** rng.integers(-12, 12, (4000, 9))
    assert [_multiplier._sum9(row) for row in x.tolist()] == x.sum(axis=1).tolist()


def test_a_pole_falls_back_to_the_array_steps():
    # g without a part along the largest eigenvector's pole: a zero denominator on the way
    d = np.array([[-1.0, -0.5, -0.25, 0.0, 0.0, 0.0, 0.25, 0.5, 1.0]])
    w_pn = np.zeros((1, 2, 9))
    lo, hi = -1.0 / d[:, -1], -1.0 / d[:, 0]
    expected = _multiplier._array_multipliers(d, w_pn, lo, hi)
    found = _multiplier.constraint_multipliers(d, w_pn, lo, hi)
    assert found.tobytes() == expected.tobytes()
