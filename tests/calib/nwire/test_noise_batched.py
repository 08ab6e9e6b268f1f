"""The batched pieces of the GLS noise model give the per-frame computations' bits."""

from __future__ import annotations

import numpy as np
from scipy.sparse import block_diag

from uscal.calib.nwire._noise import _block_diagonal_csr, _frame_projections, _frame_slices


def test_block_diagonal_csr_is_scipy_block_diag(rng: np.random.Generator) -> None:
    blocks = [rng.normal(size=(s, s)) for s in rng.integers(6, 19, size=60)]
    blocks[3][0, 1] = 0.0  # zeros are kept, as block_diag keeps them
    mine, ref = _block_diagonal_csr(blocks), block_diag(blocks, format="csr")
    assert mine.shape == ref.shape
    for name in ("data", "indices", "indptr"):
        assert np.array_equal(getattr(mine, name), getattr(ref, name))
    x, j = rng.normal(size=ref.shape[0]), rng.normal(size=(ref.shape[0], 9))
    assert np.array_equal(mine @ x, ref @ x) and np.array_equal(mine @ j, ref @ j)


def test_frame_projections_match_the_per_frame_solve(rng: np.random.Generator) -> None:
    frames = np.repeat(np.arange(40), rng.integers(1, 10, size=40))
    a = rng.normal(size=(2 * len(frames), 6))
    runs = _frame_slices(frames)
    deficient = runs[5]  # a rank-deficient frame is skipped
    a[2 * deficient.start : 2 * deficient.stop, 5] = a[2 * deficient.start : 2 * deficient.stop, 4]
    for run, (b, q) in zip(runs, _frame_projections(a, runs), strict=True):
        af = a[2 * run.start : 2 * run.stop]
        sv = np.linalg.svd(af, compute_uv=False)
        if len(af) <= 6 or sv[-1] <= 1e-9 * sv[0]:
            assert b is None and q is None
            continue
        b_ref = np.linalg.solve(af.T @ af, af.T)
        assert np.array_equal(b, b_ref)
        assert np.array_equal(q, np.eye(len(af)) - af @ b_ref)
