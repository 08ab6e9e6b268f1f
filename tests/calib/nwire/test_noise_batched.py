"""The batched pieces of the GLS noise model give the per-frame computations' bits, and the
numpy block-diagonal whitening gives the bits of the scipy CSR product it replaced."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import block_diag

from uscal.calib.nwire import _noise
from uscal.calib.nwire._noise import PoseWhitening, _frame_projections, _frame_slices


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal shapes and bytes (so -0.0 and 0.0 differ, and NaNs must match)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _sequential_product(blocks: list[np.ndarray], x: np.ndarray) -> np.ndarray:
    """Block-diagonal ``W @ x`` by the definition: each entry summed from 0.0 in column order."""
    flat = x.reshape(len(x), -1)
    out, row = np.zeros(flat.shape), 0
    for b in blocks:
        for i in range(len(b)):
            for c in range(flat.shape[1]):
                acc = 0.0
                for k in range(len(b)):
                    acc += float(b[i, k]) * float(flat[row + k, c])
                out[row + i, c] = acc
        row += len(b)
    return out.reshape(x.shape)


def test_pose_whitening_is_the_block_diagonal_csr_product(rng: np.random.Generator) -> None:
    blocks = [rng.normal(size=(s, s)) for s in rng.integers(6, 19, size=60)]  # sizes mixed
    blocks[3][0, 1] = 0.0  # zeros are kept, as block_diag keeps them
    blocks[5][:] = -0.0  # a row of -0.0 products: CSR sums from +0.0, so gives +0.0
    blocks.append(np.zeros((0, 0)))
    ref = block_diag(blocks, format="csr")
    whiten = PoseWhitening(blocks, np.arange(len(blocks)))
    x, j = rng.normal(size=ref.shape[0]), rng.normal(size=(ref.shape[0], 9))
    w_x, w_j = whiten(x, j)
    assert _same_bits(w_x, ref @ x) and _same_bits(w_j, np.asarray(ref @ j))
    assert whiten(x)[1] is None and _same_bits(whiten(x)[0], w_x)
    assert _same_bits(w_x, _sequential_product(blocks, x))
    assert _same_bits(w_j[:, :2], _sequential_product(blocks, j[:, :2]))
    used = np.ones(len(blocks), dtype=bool)
    used[::3] = False
    part = whiten.restricted(used)
    kept = [b for b, k in zip(blocks, used, strict=True) if k]
    ref_part = block_diag(kept, format="csr")
    xp = rng.normal(size=ref_part.shape[0])
    assert _same_bits(part(xp)[0], ref_part @ xp)


def test_the_real_fits_whitening_is_the_csr_product(
    real_capture_path: Path,
    fcal20_config_path: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every whitening of a default (rigid noise model) fit on the shared capture."""
    from uscal.cli import main

    calls = []
    plain_call = PoseWhitening.__call__

    def checked(self, res, jac=None):
        w_res, w_jac = plain_call(self, res, jac)
        ref = block_diag(self.blocks, format="csr")
        assert _same_bits(w_res, ref @ res)
        assert jac is None or _same_bits(w_jac, np.asarray(ref @ jac))
        calls.append(jac is not None)
        return w_res, w_jac

    monkeypatch.setattr(_noise.PoseWhitening, "__call__", checked)
    argv = ["nwire", str(real_capture_path), "--config", str(fcal20_config_path)]
    assert main([*argv, "-o", str(tmp_path / "r.json"), "--jobs", "1"]) == 0
    assert sum(calls) >= 5 and not all(calls)  # the LM steps (with J) and the rounds' residuals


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
