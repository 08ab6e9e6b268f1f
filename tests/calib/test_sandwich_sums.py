"""sandwich_expectation's per-frame score sums give the bits of the CSR product they replaced."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

from uscal.calib.covariance import _group_sums


def test_group_sums_are_the_one_hot_csr_product(rng: np.random.Generator) -> None:
    n, g = 500, 37
    group = rng.integers(0, g, size=n)  # unsorted, as sandwich_expectation's clusters may be
    # magnitudes over 40 decades: any other summation order would round differently
    rows = rng.normal(size=(n, 11)) * np.exp(rng.uniform(-46.0, 46.0, size=(n, 1)))
    one_hot = csr_matrix((np.ones(n), (group, np.arange(n))), shape=(g, n))
    got, ref = _group_sums(group, g, rows), np.asarray(one_hot @ rows)
    assert got.shape == ref.shape and got.tobytes() == ref.tobytes()
    backwards = np.stack([rows[group == k][::-1].sum(axis=0) for k in range(g)])
    assert not np.array_equal(backwards, ref)  # the check can fail: the order shows in the bits
