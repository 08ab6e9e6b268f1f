"""Moving-block bootstrap of a calibration over time, and its reproducibility (CR).

The check of the sandwich covariance of :mod:`uscal.calib.covariance`: the frames
are resampled in contiguous blocks (Künsch 1989; an independent-frame bootstrap is
too optimistic when neighbouring frames share their errors,
:mod:`uscal.calib._resampling`) and the calibration re-fitted on each resample.

References
----------
H. R. Künsch, "The jackknife and the bootstrap for general stationary
observations", Ann. Statist. 17(3), 1217-1241, 1989. doi:10.1214/aos/1176347265
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError, UscalError
from uscal.calib._resampling import default_block_length, moving_block_indices

logger = logging.getLogger(__name__)

__all__ = ["BootstrapResult", "block_bootstrap", "calibration_reproducibility"]


@dataclass(frozen=True, slots=True)
class BootstrapResult:
    """Parameters re-estimated on moving-block resamples of the frames.

    Attributes
    ----------
    samples : (B, P) ndarray of float
        One row per successful resample.
    block_length : int
        Frames per block.
    failures : int
        Resamples the re-fit refused (degenerate resample).
    """

    samples: NDArray[np.float64]
    block_length: int
    failures: int

    @property
    def covariance(self) -> NDArray[np.float64]:
        """(P, P) sample covariance of the resampled parameters."""
        return np.atleast_2d(np.cov(self.samples, rowvar=False))


def block_bootstrap(
    refit: Callable[[NDArray[np.intp]], NDArray[np.float64]],
    n_frames: int,
    *,
    n_resamples: int = 100,
    block_length: int | None = None,
    frames_per_second: float | None = None,
    seed: int | np.random.Generator | None = 0,
) -> BootstrapResult:
    """Moving-block bootstrap over time of a calibration.

    Parameters
    ----------
    refit : callable
        ``refit(frame_indices) -> theta`` re-estimates the parameters on the
        frames ``frame_indices`` (indices into the time-ordered frames, with
        repeats) and returns them as deviations in the same parameterisation as
        the analytic covariance; it may raise a :class:`~uscal.UscalError` for a
        degenerate resample (counted, skipped).
    n_frames : number of frames, in time order.
    n_resamples : resamples B (>= 10).
    block_length : frames per block; default :func:`default_block_length`.
    frames_per_second : frame rate, for the default block length.
    seed : seed or generator.

    Returns
    -------
    BootstrapResult

    Raises
    ------
    DegenerateDataError
        Fewer than half the resamples could be re-fitted.
    """
    if n_resamples < 10:
        raise InputError(f"n_resamples must be at least 10, got {n_resamples}")
    rng = np.random.default_rng(seed)
    blk = block_length or default_block_length(n_frames, samples_per_second=frames_per_second)
    rows, failures = [], 0
    from uscal._progress import progress

    for _ in progress(range(n_resamples), total=n_resamples, desc="bootstrap"):
        idx = np.sort(moving_block_indices(n_frames, block_length=blk, rng=rng))
        try:
            rows.append(np.asarray(refit(idx), dtype=np.float64))
        except UscalError as exc:
            failures += 1
            logger.debug("bootstrap resample refused: %s", exc)
    if len(rows) < max(2, n_resamples // 2):
        raise DegenerateDataError(
            f"block bootstrap: {failures} of {n_resamples} resamples could not be re-fitted"
        )
    return BootstrapResult(samples=np.vstack(rows), block_length=int(blk), failures=failures)


def calibration_reproducibility(points_probe_mm: ArrayLike) -> NDArray[np.float64]:
    """Calibration reproducibility (CR): mean distance of resampled mapped points to their mean.

    Parameters
    ----------
    points_probe_mm : (B, K, 3) array_like
        K image points (centre, corners) mapped to Probe by each of B
        calibrations (resamples).

    Returns
    -------
    (K,) ndarray of float, mm: ``mean_b |p_bk - mean_b p_bk|``.

    References
    ----------
    L. Mercier, T. Langø, F. Lindseth, D. L. Collins, "A review of calibration
    techniques for freehand 3-D ultrasound systems", Ultrasound Med. Biol.
    31(4), 449-471, 2005. doi:10.1016/j.ultrasmedbio.2004.11.015
    """
    p = np.asarray(points_probe_mm, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 3:
        raise InputError(f"points_probe_mm must have shape (B, K, 3), got {p.shape}")
    return np.linalg.norm(p - p.mean(axis=0), axis=2).mean(axis=0)
