"""Moving-block resampling over time, shared by temporal calibration and uncertainty.

Neighbouring frames of a tracked capture share their errors (a slowly
drifting tracker, a probe held still for a while, speckle that decorrelates
over several frames). An independent bootstrap over frames then treats
correlated samples as independent and is too optimistic; the moving-block
bootstrap (Künsch 1989) resamples contiguous runs of frames so that the
correlation inside a block is kept.

References
----------
H. R. Künsch, "The jackknife and the bootstrap for general stationary
observations", Ann. Statist. 17(3), 1217-1241, 1989. doi:10.1214/aos/1176347265
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError


def default_block_length(n: int, *, samples_per_second: float | None = None) -> int:
    """Block length for a moving-block bootstrap of ``n`` time-ordered samples.

    The larger of ``ceil(n ** (1/3))`` (the usual rate for the variance of a
    mean) and the number of samples in one second (the correlation time of
    hand motion and tracker drift is of that order), but at most ``n // 2``.
    """
    if n < 2:
        raise InputError(f"block resampling needs at least 2 samples, got {n}")
    length = math.ceil(n ** (1.0 / 3.0))
    if samples_per_second is not None and np.isfinite(samples_per_second):
        length = max(length, math.ceil(samples_per_second))
    return int(max(1, min(length, n // 2)))


def moving_block_indices(
    n: int, *, block_length: int, rng: np.random.Generator
) -> NDArray[np.intp]:
    """Indices of one moving-block bootstrap resample of ``n`` ordered samples.

    Parameters
    ----------
    n : number of samples (frames), in time order.
    block_length : number of consecutive samples per block, 1 <= block_length <= n.
    rng : random generator (seeded by the caller).

    Returns
    -------
    (n,) ndarray of int
        ``ceil(n / block_length)`` blocks ``[s, s + block_length)`` with starts
        drawn uniformly from ``0 .. n - block_length``, concatenated and cut to ``n``.
    """
    if not 1 <= block_length <= n:
        raise InputError(f"block_length must be in 1..{n}, got {block_length}")
    n_blocks = -(-n // block_length)
    starts = rng.integers(0, n - block_length + 1, size=n_blocks)
    idx = (starts[:, None] + np.arange(block_length)[None, :]).reshape(-1)
    return idx[:n]
