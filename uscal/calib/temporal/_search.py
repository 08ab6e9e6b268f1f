"""The steps of the lag search (:func:`uscal.calib.temporal.lag.estimate_lag`).

The coarse grid over the whole range, the check that no second minimum could
be the best one, the fine grid on a fixed sample set around the coarse
minimum, and the moving-block bootstrap of the lag. The model and the
references are in :mod:`uscal.calib.temporal.lag`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal._progress import progress
from uscal.calib._resampling import moving_block_indices


def _interp_with_gaps(
    tt: NDArray[np.float64],
    x: NDArray[np.float64],
    q: NDArray[np.float64],
    max_gap_s: float,
    interpolant: Any = None,
) -> NDArray[np.float64]:
    """``x(tt)`` at ``q`` (linear, or ``interpolant(q)``); NaN outside the span or in a gap."""
    out = np.interp(q, tt, x) if interpolant is None else np.asarray(interpolant(q), dtype=float)
    j = np.searchsorted(tt, q, side="right")
    inside = (q >= tt[0]) & (q <= tt[-1])
    jc = np.clip(j, 1, len(tt) - 1)
    gap = tt[jc] - tt[jc - 1]
    bad = ~inside | (gap > max_gap_s)
    out[bad] = np.nan
    return out


@dataclass(frozen=True, slots=True)
class TrackerCurve:
    """The tracker signal between its samples (NaN outside its span and in gaps).

    ``spline`` is the zero-phase smoothing spline of the samples, or None for
    linear interpolation.
    """

    timestamps_s: NDArray[np.float64]
    values_mm: NDArray[np.float64]
    max_gap_s: float
    spline: Any

    def at(self, times_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """The signal at ``times_s`` (any shape flattened), mm."""
        return _interp_with_gaps(
            self.timestamps_s, self.values_mm, times_s, self.max_gap_s, self.spline
        )


def _correlation_rows(
    a: NDArray[np.float64], b: NDArray[np.float64], weights: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weighted Pearson correlation of ``a`` (M,) with each row of ``b`` (R, M).

    ``weights`` (R, M) or (M,) are zero where a sample is not used. Returns
    (r (R,), sum of weights (R,)).
    """
    w = np.broadcast_to(weights, b.shape)
    bz = np.where(w > 0, b, 0.0)
    sw = w.sum(axis=1)
    swp = np.where(sw > 0, sw, 1.0)
    ma = (w * a).sum(axis=1) / swp
    mb = (w * bz).sum(axis=1) / swp
    da = a[None, :] - ma[:, None]
    db = bz - mb[:, None]
    saa = (w * da * da).sum(axis=1)
    sbb = (w * db * db).sum(axis=1)
    sab = (w * da * db).sum(axis=1)
    den = np.sqrt(saa * sbb)
    r = np.where(den > 0, sab / np.where(den > 0, den, 1.0), np.nan)
    return r, sw


def _cost_from_r(r: NDArray[np.float64], polarity: int, metric: str) -> NDArray[np.float64]:
    """Cost of normalised signals from their correlation (see the module docstring)."""
    if metric == "ssd":
        return 2.0 * (1.0 - polarity * r)  # mean((z_v - p z_t)^2), population sd
    return 1.0 - polarity * r


def _parabola_vertex(x: NDArray[np.float64], y: NDArray[np.float64], i: int) -> float:
    """Abscissa of the minimum of the parabola through points i-1, i, i+1 (uniform x)."""
    if i <= 0 or i >= len(x) - 1:
        return float(x[i])
    y0, y1, y2 = y[i - 1], y[i], y[i + 1]
    den = y0 - 2.0 * y1 + y2
    if not np.isfinite(den) or den <= 0:
        return float(x[i])
    offset = 0.5 * (y0 - y2) / den
    return float(x[i] + np.clip(offset, -1.0, 1.0) * (x[i + 1] - x[i]))


# ----------------------------------------------------------------------------- coarse


@dataclass(frozen=True, slots=True)
class CoarseSearch:
    """The cost over the coarse grid and its best point.

    ``cost`` (2, L) is per polarity (+1 row 0, -1 row 1); ``b`` (L, M) the
    tracker signal at each video time plus each lag, ``used`` (L, M) where it
    is defined; ``c1`` the best cost at (``pol_row``, ``i_best``), ``c_ref``
    the cost of uncorrelated signals; ``finite`` the lags of the best
    polarity with a usable overlap; ``period_s`` the median video period.
    """

    lags_s: NDArray[np.float64]
    step_s: float
    period_s: float
    cost: NDArray[np.float64]
    y: NDArray[np.float64]
    b: NDArray[np.float64]
    used: NDArray[np.float64]
    pol_row: int
    i_best: int
    c1: float
    c_ref: float
    finite: NDArray[np.intp]

    @property
    def polarity(self) -> int:
        """+1 or -1 (see :class:`~uscal.calib.temporal.lag.TemporalCalibration`)."""
        return 1 if self.pol_row == 0 else -1


def coarse_search(
    tv: NDArray[np.float64],
    y: NDArray[np.float64],
    curve: TrackerCurve,
    options: Any,
    sources: tuple[str, str],
) -> CoarseSearch:
    """Cost of every lag of the coarse grid over ``[-max_lag_s, +max_lag_s]``.

    ``options`` is a :class:`~uscal.calib.temporal.lag.LagOptions`;
    ``sources`` the (video, tracker) names for messages.
    """
    video_source, tracker_source = sources
    tt = curve.timestamps_s
    period = float(np.median(np.diff(tv)))
    step = float(options.step_s) if options.step_s is not None else min(0.005, 0.5 * period)
    if not step > 0:
        raise InputError(f"step_s must be > 0, got {step}")
    n_half = math.floor(options.max_lag_s / step + 1e-9)
    lags = np.arange(-n_half, n_half + 1) * step
    b = curve.at((tv[None, :] + lags[:, None]).reshape(-1)).reshape(len(lags), len(tv))
    used = np.isfinite(b).astype(np.float64)
    r, n_used = _correlation_rows(y, b, used)
    if n_used.max() < 10:
        raise DegenerateDataError(
            f"{video_source} ({tv[0]:.3f}-{tv[-1]:.3f} s) and {tracker_source} "
            f"({tt[0]:.3f}-{tt[-1]:.3f} s) overlap by {int(n_used.max())} video samples; "
            "at least 10 are needed"
        )
    small = n_used < 0.5 * n_used.max()
    r[small] = np.nan
    metric = options.metric
    cost = np.vstack([_cost_from_r(r, +1, metric), _cost_from_r(r, -1, metric)])
    if np.all(np.isnan(cost)):
        raise DegenerateDataError(
            f"{video_source}: no lag in the search range has a usable overlap"
        )
    flat = int(np.nanargmin(cost))
    pol_row, i_best = divmod(flat, len(lags))
    return CoarseSearch(
        lags_s=lags,
        step_s=step,
        period_s=period,
        cost=cost,
        y=y,
        b=b,
        used=used,
        pol_row=pol_row,
        i_best=i_best,
        c1=float(cost[pol_row, i_best]),
        c_ref=2.0 if metric == "ssd" else 1.0,
        finite=np.flatnonzero(np.isfinite(cost[pol_row])),
    )


def _candidates(coarse: CoarseSearch) -> list[tuple[int, int]]:
    """Other minima: prominent local minima of both polarity curves, and falling ends."""
    from scipy.signal import find_peaks

    cost, c1, c_ref = coarse.cost, coarse.c1, coarse.c_ref
    candidates: list[tuple[int, int]] = []
    for row in (0, 1):
        c = cost[row]
        fin = np.flatnonzero(np.isfinite(c))
        if len(fin) < 3:
            continue
        fill = np.where(np.isfinite(c), c, np.nanmax(c))
        peaks, _ = find_peaks(-fill, prominence=0.01 * (c_ref - c1))
        found = [int(i) for i in peaks]
        if c[fin[0]] < c[fin[1]]:
            found.append(int(fin[0]))
        if c[fin[-1]] < c[fin[-2]]:
            found.append(int(fin[-1]))
        candidates += [
            (row, i) for i in found if not (row == coarse.pol_row and abs(i - coarse.i_best) <= 1)
        ]
    return candidates


def check_unique(
    coarse: CoarseSearch,
    options: Any,
    *,
    block_length: int,
    rng: np.random.Generator,
    n_resamples: int = 200,
    max_flips: float = 0.05,
) -> None:
    """Refuse when another distinct minimum could be the best one.

    Candidates are the local minima of both polarity curves that stand out by
    a real barrier (prominence), and the ends of the usable range where the
    cost still falls towards the edge (a minimum beyond the range). A
    candidate makes the lag ambiguous when its cost is within
    ``options.ambiguity`` of the way from the best cost to the uncorrelated
    one, or when it beats the best in more than ``max_flips`` of moving-block
    bootstrap resamples of the video samples (the noise could pick it).
    """
    cost, lags, c1, c_ref = coarse.cost, coarse.lags_s, coarse.c1, coarse.c_ref
    i_best = coarse.i_best
    threshold = c1 + options.ambiguity * (c_ref - c1)

    def refuse(row: int, i: int, why: str) -> None:
        raise DegenerateDataError(
            "the lag is ambiguous: the cost has a second minimum at "
            f"{lags[i]:+.3f} s (polarity {'+1' if row == 0 else '-1'}, cost {cost[row, i]:.3f}) "
            f"{why} the best at {lags[i_best]:+.3f} s (cost {c1:.3f}); periodic motion "
            "repeats itself: vary the speed and amplitude of the motion, or narrow "
            f"--max-lag (now {options.max_lag_s:g} s)"
        )

    near = [(row, i) for row, i in _candidates(coarse) if cost[row, i] < c1 + 0.5 * (c_ref - c1)]
    for row, i in near:
        if cost[row, i] < threshold:
            refuse(row, i, "about as low as")
    if not near:
        return
    y, b, used, metric = coarse.y, coarse.b, coarse.used, options.metric
    m = len(y)
    weights = np.empty((n_resamples, m))
    for k in range(n_resamples):
        weights[k] = np.bincount(
            moving_block_indices(m, block_length=block_length, rng=rng), minlength=m
        )
    rows_b = np.repeat(b[i_best][None], n_resamples, axis=0)
    r_best, _ = _correlation_rows(y, rows_b, weights * used[i_best])
    c_best = _cost_from_r(r_best, coarse.polarity, metric)
    for row, i in near:
        rows_i = np.repeat(b[i][None], n_resamples, axis=0)
        r_i, _ = _correlation_rows(y, rows_i, weights * used[i])
        c_i = _cost_from_r(r_i, 1 if row == 0 else -1, metric)
        flips = float(np.mean(c_i < c_best))
        if flips > max_flips:
            refuse(row, i, f"lower in {100 * flips:.0f}% of bootstrap resamples than")


# ----------------------------------------------------------------------------- fine


@dataclass(frozen=True, slots=True)
class FineSearch:
    """The fine grid around the coarse minimum, on a fixed set of video samples.

    ``a`` (M,) and ``times_s`` (M,) are the video samples usable over the
    whole bracket, ``b`` (F, M) the tracker signal at them for each fine lag,
    ``cost`` (F,) the cost (chosen polarity), ``half_s`` the half width of
    the bracket and ``lag_s`` the parabola's vertex at the lowest point.
    """

    lags_s: NDArray[np.float64]
    cost: NDArray[np.float64]
    a: NDArray[np.float64]
    times_s: NDArray[np.float64]
    b: NDArray[np.float64]
    half_s: float
    lag_s: float


def fine_search(
    tv: NDArray[np.float64],
    y: NDArray[np.float64],
    curve: TrackerCurve,
    coarse: CoarseSearch,
    options: Any,
    video_source: str,
) -> FineSearch:
    """Cost on a ``resolution_s`` grid within ``+-max(2 step, 20 ms)`` of the coarse minimum."""
    lags, finite = coarse.lags_s, coarse.finite
    half = max(2.0 * coarse.step_s, 0.02)
    lo = max(lags[coarse.i_best] - half, lags[finite[0]])
    hi = min(lags[coarse.i_best] + half, lags[finite[-1]])
    n_fine = round((hi - lo) / options.resolution_s)
    fine = lo + np.arange(n_fine + 1) * options.resolution_s
    edges = curve.at(np.concatenate([tv + lo, tv + hi]))
    fixed = np.isfinite(edges[: len(tv)]) & np.isfinite(edges[len(tv) :])
    # a gap inside the bracket also invalidates a sample
    bf = curve.at((tv[None, fixed] + fine[:, None]).reshape(-1))
    bf = bf.reshape(len(fine), int(fixed.sum()))
    inner = np.all(np.isfinite(bf), axis=0)
    bf = bf[:, inner]
    a_f = y[fixed][inner]
    t_f = tv[fixed][inner]
    if len(a_f) < 10:
        raise DegenerateDataError(
            f"{video_source}: {len(a_f)} video samples overlap the tracker around the best lag"
        )
    r_f, _ = _correlation_rows(a_f, bf, np.ones_like(a_f))
    fine_cost = _cost_from_r(r_f, coarse.polarity, options.metric)
    i_f = int(np.nanargmin(fine_cost))
    return FineSearch(
        lags_s=fine,
        cost=fine_cost,
        a=a_f,
        times_s=t_f,
        b=bf,
        half_s=half,
        lag_s=_parabola_vertex(fine, fine_cost, i_f),
    )


def bootstrap_lags(
    fine: FineSearch,
    polarity: int,
    metric: str,
    n_bootstrap: int,
    block_length: int,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], int]:
    """Lags of ``n_bootstrap`` moving-block resamples of the fine samples, and how many
    reached the edge of the fine bracket."""
    m = len(fine.a)
    boot = np.empty(n_bootstrap)
    at_edge = 0
    for k in progress(range(n_bootstrap), total=n_bootstrap, desc="lag bootstrap"):
        idx = moving_block_indices(m, block_length=block_length, rng=rng)
        wts = np.bincount(idx, minlength=m).astype(np.float64)
        rb, _ = _correlation_rows(fine.a, fine.b, wts)
        cb = _cost_from_r(rb, polarity, metric)
        ib = int(np.nanargmin(cb))
        at_edge += ib in (0, len(fine.lags_s) - 1)
        boot[k] = _parabola_vertex(fine.lags_s, cb, ib)
    return boot, at_edge
