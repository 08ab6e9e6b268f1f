"""Temporal calibration: the tracker-to-video lag that aligns image motion with probe motion.

The probe is moved up and down (over a water-tank bottom, or over an N-wire
phantom). Two 1D signals are built:

- the **video signal** (px): the row, at the centre column of the region of
  interest, of the line found in each image (the tank bottom), or, for an
  N-wire capture, the mean position of the detected wire dots projected on
  their principal axis;
- the **tracker signal** (mm): the ``ProbeToReference`` translation projected
  on its principal axis (first PCA axis).

For a candidate lag ``L`` the tracker signal is interpolated at
``t_video + L`` (DESIGN.md: the pose of an image taken at ``t`` is the tracker
pose at ``t + tracker_lag_s``; ``> 0`` means the tracker's timestamps are
late) by a cubic smoothing spline, a zero-phase low-pass with a 3 Hz cutoff
(linear interpolation of noisy samples would ripple the cost with the
tracker's sample period). Only video samples whose ``t + L`` falls inside the tracker's recorded
span (and not inside a tracking gap) are compared: the overlap is *cropped*,
never padded with clamped values as PLUS does. Both signals are normalised to
zero mean and unit sd over that overlap, and scored by

- ``"ssd"``: the mean squared difference ``mean((z_v - p z_t)^2) = 2 (1 - p r)``, or
- ``"correlation"``: ``1 - p r``,

where ``r`` is the Pearson correlation over the overlap and ``p = +-1`` the
polarity (the sign relation between image row and the tracker's principal
axis, unknown a priori). The two metrics have the same minimiser; the polarity
is the one with the lower cost (PLUS keeps the smaller ``|lag|`` instead).
The search is a coarse grid over ``[-max_lag, +max_lag]`` followed by a fine
grid (0.1 ms by default) on a fixed sample set around the coarse minimum and
a parabola through the three lowest fine points.

The standard deviation of the lag comes from a moving-block bootstrap of the
video samples (errors of neighbouring frames are correlated); the residual is
a true RMS in mm: ``sd_tracker * sqrt(mean((z_v - p z_t)^2))`` over the
overlap (PLUS's "CalibrationError" is ``sqrt(sum(...))`` times the same sd,
not divided by the number of samples).

The motion must be able to determine a lag; otherwise the estimate refuses
with :class:`~uscal._errors.DegenerateDataError`: swings below 8 mm (tracker)
or 30 px (video), the PLUS minimums; fewer than three reversals of motion;
aligned signals that correlate less than 0.7 (the motion does not move the
feature in the image); the cost lowest at the edge of the search range; or a
second minimum of the cost that could be the best one -- as deep within 2% of
the range, or lower than the best in more than 5% of moving-block bootstrap
resamples (periodic motion has false minima at multiples of its period, and
at half periods with the other polarity).

References
----------
A. Lasso, T. Heffter, A. Rankin, C. Pinter, T. Ungi, G. Fichtinger, "PLUS:
open-source toolkit for ultrasound-guided intervention systems", IEEE Trans.
Biomed. Eng. 61(10), 2527-2537, 2014. doi:10.1109/TBME.2014.2322864
(``vtkPlusTemporalCalibrationAlgo``: signals, normalised SSD, two-pass search).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from uscal._errors import DegenerateDataError, InputError, NoTransformPathError
from uscal._files import all_or_nothing
from uscal._progress import progress
from uscal._validation import check_choice
from uscal.calib._resampling import default_block_length, moving_block_indices
from uscal.calib.temporal.signals import (
    MIN_VIDEO_SWING_PX,
    TrackerSignal,
    VideoSignal,
    _check_increasing,
    _noise_sd,
    _smoothing_spline,
    _swing,
    count_reversals,
    tracker_position_signal,
    video_line_signal,
    video_points_signal,
)
from uscal.trackers.sequence import TrackedSequence

logger = logging.getLogger(__name__)

Metric = Literal["ssd", "correlation"]
METRICS: tuple[str, ...] = ("ssd", "correlation")
SCHEMA = "uscal.lag/1"

MIN_TRACKER_SWING_MM = 8.0
"""PLUS's minimum peak-to-peak range of the tracker signal (vtkPlusTemporalCalibrationAlgo)."""
MIN_REVERSALS = 3
"""Fewest reversals of motion that separate a lag from a constant offset."""

# ----------------------------------------------------------------------------- search


@dataclass(frozen=True, slots=True)
class TemporalCalibration:
    """The estimated tracker lag, its uncertainty, and the cost curves.

    Attributes
    ----------
    tracker_lag_s : float, s
        Lag: the pose of an image at ``t`` is the tracker pose at ``t + tracker_lag_s``
        (> 0: tracker timestamps late).
    sd_s : float, s
        Standard deviation of the lag (moving-block bootstrap).
    residual_rms_mm : float, mm
        RMS of the difference between the aligned, normalised signals, in
        tracker millimetres.
    metric : str
        ``"ssd"`` or ``"correlation"``.
    polarity : int
        +1 when the image row increases with the tracker's principal-axis
        position, -1 otherwise.
    correlation : float
        Pearson correlation of the aligned signals (times the polarity).
    search_min_s, search_max_s, step_s, resolution_s : float, s
        Coarse search range and step; fine grid step.
    lags_s : (L,) ndarray, s
        Coarse grid.
    cost : (2, L) ndarray
        Cost per coarse lag for polarity +1 (row 0) and -1 (row 1); NaN where
        the overlap was too small.
    fine_lags_s, fine_cost : (F,) ndarray
        Fine grid and its cost (chosen polarity).
    n_samples : int
        Video samples in the overlap at the estimated lag.
    bootstrap_lags_s : (B,) ndarray, s
        Lags of the bootstrap resamples.
    block_length : int
        Samples per bootstrap block.
    tracker_swing_mm, video_swing_px : float
        Peak-to-peak ranges (1st-99th percentile) of the two signals.
    reversals : int
        Reversals of the tracker motion.
    video : VideoSignal
    tracker : TrackerSignal
    """

    tracker_lag_s: float
    sd_s: float
    residual_rms_mm: float
    metric: str
    polarity: int
    correlation: float
    search_min_s: float
    search_max_s: float
    step_s: float
    resolution_s: float
    lags_s: NDArray[np.float64]
    cost: NDArray[np.float64]
    fine_lags_s: NDArray[np.float64]
    fine_cost: NDArray[np.float64]
    n_samples: int
    bootstrap_lags_s: NDArray[np.float64]
    block_length: int
    tracker_swing_mm: float
    video_swing_px: float
    reversals: int
    video: VideoSignal
    tracker: TrackerSignal

    def to_dict(self) -> dict[str, Any]:
        """The ``uscal.lag/1`` JSON object (primitives only)."""
        return {
            "schema": SCHEMA,
            "tracker_lag_s": float(self.tracker_lag_s),
            "sd_s": float(self.sd_s),
            "residual_rms_mm": float(self.residual_rms_mm),
            "metric": self.metric,
            "polarity": int(self.polarity),
            "search": {
                "min_s": float(self.search_min_s),
                "max_s": float(self.search_max_s),
                "step_s": float(self.step_s),
                "resolution_s": float(self.resolution_s),
            },
            "correlation": float(self.correlation),
            "samples": int(self.n_samples),
            "video_signal": self.video.kind,
            "video_frames": {
                "total": int(self.video.n_frames),
                "used": len(self.video.timestamps_s),
            },
            "tracker_frames": {
                "total": int(self.tracker.n_frames),
                "valid": len(self.tracker.timestamps_s),
            },
            "tracker_axis": [float(x) for x in self.tracker.axis],
            "tracker_swing_mm": float(self.tracker_swing_mm),
            "video_swing_px": float(self.video_swing_px),
            "reversals": int(self.reversals),
            "bootstrap": {
                "resamples": len(self.bootstrap_lags_s),
                "block_length": int(self.block_length),
            },
        }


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


def estimate_lag(
    video: VideoSignal,
    tracker: TrackerSignal,
    *,
    max_lag_s: float = 0.5,
    metric: Metric = "ssd",
    step_s: float | None = None,
    resolution_s: float = 1e-4,
    max_gap_s: float = 0.25,
    tracker_cutoff_hz: float | None = 3.0,
    min_tracker_swing_mm: float = MIN_TRACKER_SWING_MM,
    min_video_swing_px: float = MIN_VIDEO_SWING_PX,
    min_reversals: int = MIN_REVERSALS,
    ambiguity: float = 0.02,
    min_correlation: float = 0.7,
    n_bootstrap: int = 200,
    block_length: int | None = None,
    seed: int | np.random.Generator | None = 0,
    video_source: str = "video",
    tracker_source: str = "tracker",
) -> TemporalCalibration:
    """Estimate the tracker lag that best aligns the video and tracker signals.

    Parameters
    ----------
    video : VideoSignal (px).
    tracker : TrackerSignal (mm).
    max_lag_s : half width of the search range ``[-max_lag_s, +max_lag_s]``, s.
    metric : ``"ssd"`` or ``"correlation"`` (same minimiser; see the module docstring).
    step_s : coarse step, s; default ``min(5 ms, video period / 2)``.
    resolution_s : fine grid step, s (the parabola refines below it).
    max_gap_s : tracker gaps longer than this are not interpolated across, s.
    tracker_cutoff_hz : cutoff (half amplitude) of the zero-phase smoothing spline
        that interpolates the tracker signal, Hz (hand motion has little above
        2 Hz); None = linear interpolation of the raw samples.
    min_tracker_swing_mm, min_video_swing_px : smallest accepted swings.
    min_reversals : fewest accepted reversals of the tracker motion.
    ambiguity : a second local minimum whose cost is within ``ambiguity`` of
        the way from the best cost to the uncorrelated cost makes the lag
        ambiguous; so does one that beats the best in more than 5% of
        moving-block bootstrap resamples.
    min_correlation : smallest accepted correlation of the aligned signals.
    n_bootstrap : moving-block bootstrap resamples for ``sd_s`` (>= 20).
    block_length : samples per block; default :func:`default_block_length`
        (at least one second of video).
    seed : seed or generator for the bootstrap.
    video_source, tracker_source : names (files) for messages.

    Returns
    -------
    TemporalCalibration

    Raises
    ------
    DegenerateDataError
        The streams do not overlap, the swings are too small, the motion
        reverses fewer than ``min_reversals`` times, the cost is lowest at the
        edge of the search range, a second minimum is as deep as the best, or
        the aligned signals correlate less than ``min_correlation``.
    """
    check_choice(metric, METRICS, "metric")
    if not max_lag_s > 0:
        raise InputError(f"max_lag_s must be > 0, got {max_lag_s}")
    if n_bootstrap < 20:
        raise InputError(f"n_bootstrap must be at least 20, got {n_bootstrap}")
    rng = np.random.default_rng(seed)
    tv, y = video.timestamps_s, video.values_px
    tt, x = tracker.timestamps_s, tracker.values_mm
    _check_increasing(tv, video_source)
    _check_increasing(tt, tracker_source)

    if tv[-1] + max_lag_s < tt[0] or tv[0] - max_lag_s > tt[-1]:
        raise DegenerateDataError(
            f"{video_source} ({tv[0]:.3f}-{tv[-1]:.3f} s) and {tracker_source} "
            f"({tt[0]:.3f}-{tt[-1]:.3f} s) do not overlap in time within +-{max_lag_s} s"
        )

    # swings and reversals, over the part of the tracker stream the search can reach
    reach = (tt >= tv[0] - max_lag_s) & (tt <= tv[-1] + max_lag_s)
    x_reach = x[reach]
    tracker_swing = _swing(x_reach) if len(x_reach) >= 2 else 0.0
    video_swing = _swing(y)
    if tracker_swing < min_tracker_swing_mm:
        raise DegenerateDataError(
            f"{tracker_source}: the probe moves {tracker_swing:.1f} mm along its principal axis "
            f"during the video; at least {min_tracker_swing_mm:g} mm is needed to measure a lag"
        )
    if video_swing < min_video_swing_px:
        raise DegenerateDataError(
            f"{video_source}: the video signal moves {video_swing:.1f} px; "
            f"at least {min_video_swing_px:g} px is needed to measure a lag"
        )
    hyst = max(0.2 * tracker_swing, 4.0 * _noise_sd(x_reach))
    reversals = count_reversals(x_reach, hysteresis=hyst)
    if reversals < min_reversals:
        raise DegenerateDataError(
            f"{tracker_source}: the motion reverses {reversals} time(s) during the video; "
            f"at least {min_reversals} reversals are needed to tell a lag from an offset "
            "(move the probe up and down several times)"
        )

    # The tracker signal between its samples: a cubic smoothing spline (a
    # zero-phase low-pass, so no lag of its own). Linear
    # interpolation of noisy samples has less noise midway between samples than
    # at them, which ripples the cost with the tracker's sample period and pulls
    # the lag towards where video times fall between tracker samples.
    spline = None
    if tracker_cutoff_hz is not None and len(tt) >= 8:
        spline = _smoothing_spline(tt, x, tracker_cutoff_hz)

    # coarse search over the whole range
    period = float(np.median(np.diff(tv)))
    step = float(step_s) if step_s is not None else min(0.005, 0.5 * period)
    if not step > 0:
        raise InputError(f"step_s must be > 0, got {step}")
    n_half = math.floor(max_lag_s / step + 1e-9)
    lags = np.arange(-n_half, n_half + 1) * step
    b = _interp_with_gaps(tt, x, (tv[None, :] + lags[:, None]).reshape(-1), max_gap_s, spline)
    b = b.reshape(len(lags), len(tv))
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
    cost = np.vstack([_cost_from_r(r, +1, metric), _cost_from_r(r, -1, metric)])
    if np.all(np.isnan(cost)):
        raise DegenerateDataError(
            f"{video_source}: no lag in the search range has a usable overlap"
        )
    flat = int(np.nanargmin(cost))
    pol_row, i_best = divmod(flat, len(lags))
    polarity = 1 if pol_row == 0 else -1
    c1 = float(cost[pol_row, i_best])
    c_ref = 2.0 if metric == "ssd" else 1.0
    finite = np.flatnonzero(np.isfinite(cost[pol_row]))
    if 1.0 - c1 / c_ref < min_correlation:  # the cost is c_ref (1 - p r) for both metrics
        _refuse_mismatch(video_source, 1.0 - c1 / c_ref, min_correlation, lags[i_best])
    rate_video = 1.0 / period if period > 0 else None
    blk_video = (
        block_length
        if block_length is not None
        else default_block_length(len(tv), samples_per_second=rate_video)
    )
    _check_unique(
        cost,
        lags,
        pol_row,
        i_best,
        c1,
        c_ref,
        ambiguity,
        max_lag_s,
        y=y,
        b=b,
        used=used,
        metric=metric,
        block_length=blk_video,
        rng=rng,
    )
    if i_best in (finite[0], finite[-1]):
        raise DegenerateDataError(
            f"the cost is lowest at the edge of the search range ({lags[i_best]:+.3f} s): "
            "the lag may be larger than the range; raise --max-lag"
        )

    # fine search on a fixed sample set: every video sample usable over the whole bracket
    half = max(2.0 * step, 0.02)
    lo = max(lags[i_best] - half, lags[finite[0]])
    hi = min(lags[i_best] + half, lags[finite[-1]])
    n_fine = round((hi - lo) / resolution_s)
    fine = lo + np.arange(n_fine + 1) * resolution_s
    edges = _interp_with_gaps(tt, x, np.concatenate([tv + lo, tv + hi]), max_gap_s, spline)
    fixed = np.isfinite(edges[: len(tv)]) & np.isfinite(edges[len(tv) :])
    # a gap inside the bracket also invalidates a sample
    bf = _interp_with_gaps(tt, x, (tv[None, fixed] + fine[:, None]).reshape(-1), max_gap_s, spline)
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
    fine_cost = _cost_from_r(r_f, polarity, metric)
    i_f = int(np.nanargmin(fine_cost))
    lag = _parabola_vertex(fine, fine_cost, i_f)

    # residual at the estimate (tracker interpolated exactly at the refined lag)
    b_star = _interp_with_gaps(tt, x, t_f + lag, max_gap_s, spline)
    za = (a_f - a_f.mean()) / a_f.std()
    zb = (b_star - b_star.mean()) / b_star.std()
    d = za - polarity * zb
    residual_rms_mm = float(b_star.std() * math.sqrt(float(np.mean(d * d))))
    corr = float(np.mean(za * zb) * polarity)
    if corr < min_correlation:
        _refuse_mismatch(video_source, corr, min_correlation, lag)

    # sd by moving-block bootstrap of the video samples
    m = len(a_f)
    rate = 1.0 / float(np.median(np.diff(t_f)))
    blk = (
        block_length
        if block_length is not None
        else default_block_length(m, samples_per_second=rate)
    )
    boot = np.empty(n_bootstrap)
    at_edge = 0
    for k in progress(range(n_bootstrap), total=n_bootstrap, desc="lag bootstrap"):
        idx = moving_block_indices(m, block_length=blk, rng=rng)
        wts = np.bincount(idx, minlength=m).astype(np.float64)
        rb, _ = _correlation_rows(a_f, bf, wts)
        cb = _cost_from_r(rb, polarity, metric)
        ib = int(np.nanargmin(cb))
        at_edge += ib in (0, len(fine) - 1)
        boot[k] = _parabola_vertex(fine, cb, ib)
    if at_edge:
        logger.warning(
            "%d of %d bootstrap lags reached the edge of the fine bracket (+-%.0f ms): "
            "the sd is a lower bound",
            at_edge,
            n_bootstrap,
            1e3 * half,
        )
    sd = float(np.std(boot, ddof=1))
    logger.info(
        "tracker lag %.2f ms (sd %.2f ms), polarity %+d, r = %.4f, residual %.3f mm",
        1e3 * lag,
        1e3 * sd,
        polarity,
        corr,
        residual_rms_mm,
    )
    return TemporalCalibration(
        tracker_lag_s=lag,
        sd_s=sd,
        residual_rms_mm=residual_rms_mm,
        metric=metric,
        polarity=polarity,
        correlation=corr,
        search_min_s=float(lags[0]),
        search_max_s=float(lags[-1]),
        step_s=step,
        resolution_s=float(resolution_s),
        lags_s=lags,
        cost=cost,
        fine_lags_s=fine,
        fine_cost=fine_cost,
        n_samples=m,
        bootstrap_lags_s=boot,
        block_length=int(blk),
        tracker_swing_mm=tracker_swing,
        video_swing_px=video_swing,
        reversals=reversals,
        video=video,
        tracker=tracker,
    )


def _refuse_mismatch(source: str, corr: float, min_correlation: float, lag_s: float) -> None:
    raise DegenerateDataError(
        f"{source}: the video signal does not follow the probe's motion (best correlation "
        f"{corr:.2f} < {min_correlation:g} at {1e3 * lag_s:+.1f} ms): the motion along the "
        "tracker's principal axis must move the feature in the image (move the probe up and "
        "down, towards and away from the reflector or phantom)"
    )


def _check_unique(
    cost: NDArray[np.float64],
    lags: NDArray[np.float64],
    pol_row: int,
    i_best: int,
    c1: float,
    c_ref: float,
    ambiguity: float,
    max_lag_s: float,
    *,
    y: NDArray[np.float64],
    b: NDArray[np.float64],
    used: NDArray[np.float64],
    metric: str,
    block_length: int,
    rng: np.random.Generator,
    n_resamples: int = 200,
    max_flips: float = 0.05,
) -> None:
    """Refuse when another distinct minimum could be the best one.

    Candidates are the local minima of both polarity curves that stand out by
    a real barrier (prominence), and the ends of the usable range where the
    cost still falls towards the edge (a minimum beyond the range). A
    candidate makes the lag ambiguous when its cost is within ``ambiguity``
    of the way from the best cost to the uncorrelated one, or when it beats
    the best in more than ``max_flips`` of moving-block bootstrap resamples of
    the video samples (the noise could pick it).
    """
    from scipy.signal import find_peaks

    threshold = c1 + ambiguity * (c_ref - c1)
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
        candidates += [(row, i) for i in found if not (row == pol_row and abs(i - i_best) <= 1)]

    def refuse(row: int, i: int, why: str) -> None:
        raise DegenerateDataError(
            "the lag is ambiguous: the cost has a second minimum at "
            f"{lags[i]:+.3f} s (polarity {'+1' if row == 0 else '-1'}, cost {cost[row, i]:.3f}) "
            f"{why} the best at {lags[i_best]:+.3f} s (cost {c1:.3f}); periodic motion "
            "repeats itself: vary the speed and amplitude of the motion, or narrow "
            f"--max-lag (now {max_lag_s:g} s)"
        )

    near = [(row, i) for row, i in candidates if cost[row, i] < c1 + 0.5 * (c_ref - c1)]
    for row, i in near:
        if cost[row, i] < threshold:
            refuse(row, i, "about as low as")
    if not near:
        return
    m = len(y)
    weights = np.empty((n_resamples, m))
    for k in range(n_resamples):
        weights[k] = np.bincount(
            moving_block_indices(m, block_length=block_length, rng=rng), minlength=m
        )
    pol_best = 1 if pol_row == 0 else -1
    rows_b = np.repeat(b[i_best][None], n_resamples, axis=0)
    r_best, _ = _correlation_rows(y, rows_b, weights * used[i_best])
    c_best = _cost_from_r(r_best, pol_best, metric)
    for row, i in near:
        rows_i = np.repeat(b[i][None], n_resamples, axis=0)
        r_i, _ = _correlation_rows(y, rows_i, weights * used[i])
        c_i = _cost_from_r(r_i, 1 if row == 0 else -1, metric)
        flips = float(np.mean(c_i < c_best))
        if flips > max_flips:
            refuse(row, i, f"lower in {100 * flips:.0f}% of bootstrap resamples than")


def temporal_calibration(
    video: TrackedSequence,
    tracker: TrackedSequence | None = None,
    *,
    probe_transform: str = "ProbeToReference",
    static: Any = None,
    signal: Literal["line", "nwire"] = "line",
    roi_px: tuple[int, int, int, int] | None = None,
    n_scanlines: int = 40,
    background: Literal["none", "median", "auto"] = "auto",
    phantom: Any = None,
    segmentation: Any = None,
    max_lag_s: float = 0.5,
    metric: Metric = "ssd",
    step_s: float | None = None,
    resolution_s: float = 1e-4,
    n_bootstrap: int = 200,
    seed: int | np.random.Generator | None = 0,
) -> TemporalCalibration:
    """Temporal calibration of a video-only + tracker-only pair, or of one combined capture.

    Parameters
    ----------
    video : TrackedSequence with images (the fixed signal).
    tracker : TrackedSequence with the probe's transforms; None = take them
        from ``video`` (one combined capture).
    probe_transform : name of the probe pose, ``"ProbeToReference"`` by
        default; derived through the transform repository
        (``uscal.trackers.repository.frame_transforms``) from e.g.
        ``ProbeToTracker`` and ``ReferenceToTracker``. When the default cannot
        be derived (a tracker buffer without a reference tool) and
        ``ProbeToTracker`` is there, the probe's motion in the Tracker frame
        is used, with a warning.
    static : constant transforms for the repository (or None).
    signal : ``"line"`` (water-tank bottom) or ``"nwire"`` (detected wire dots;
        needs ``phantom`` and ``segmentation``).
    roi_px : (u_min, v_min, u_max, v_max) for the line, px, inclusive.
    n_scanlines : scanlines across the ROI.
    background : see :func:`video_line_signal`.
    phantom, segmentation : PhantomDefinition and SegmentationParameters for
        ``signal="nwire"`` (see :mod:`uscal.calib.nwire.detection`).
    max_lag_s, metric, step_s, resolution_s, n_bootstrap, seed : see :func:`estimate_lag`.

    Returns
    -------
    TemporalCalibration

    Raises
    ------
    InputError
        The video has no images, or an unknown signal kind.
    NoTransformPathError
        ``probe_transform`` cannot be derived from the tracker's transforms.
    TimestampError, DegenerateDataError
        See :func:`video_line_signal`, :func:`tracker_position_signal`, :func:`estimate_lag`.

    Examples
    --------
    >>> from uscal.simulate.water_tank import simulate_line_recording
    >>> rec = simulate_line_recording(tracker_lag_s=0.08, duration_s=12.0, seed=1)
    >>> res = temporal_calibration(rec.video, rec.tracker, n_bootstrap=50)
    >>> round(res.tracker_lag_s * 1e3), res.polarity
    (80, 1)
    """
    from uscal.trackers.repository import frame_transforms

    check_choice(signal, ("line", "nwire"), "signal")
    vname = video.source or "video"
    if video.images is None:
        raise InputError(f"{vname}: the video sequence has no images (tracker-only file?)")
    trk = video if tracker is None else tracker
    tname = trk.source or "tracker"
    if signal == "line":
        vsig = video_line_signal(
            video.images,
            video.timestamps_s,
            image_valid=video.image_valid,
            roi_px=roi_px,
            n_scanlines=n_scanlines,
            background=background,
            source=vname,
        )
    else:
        if phantom is None or segmentation is None:
            raise InputError("signal='nwire' needs a phantom and segmentation parameters")
        from uscal.calib.nwire.capture_detection import detect_sequence

        _check_increasing(np.asarray(video.timestamps_s, dtype=np.float64), vname)
        found = detect_sequence(video.images, phantom, segmentation)
        pts = np.stack([f.points_px for f in found])
        ok = np.array([f.ok for f in found]) & np.asarray(video.image_valid, dtype=bool)
        pts[~ok] = np.nan
        vsig = video_points_signal(pts, video.timestamps_s, source=vname)
    try:
        poses, valid = frame_transforms(trk, probe_transform, static=static)
    except NoTransformPathError:
        # a water tank needs no reference tool: the probe's motion in the Tracker frame
        if probe_transform != "ProbeToReference" or "ProbeToTracker" not in trk.transforms:
            raise
        logger.warning(
            "%s: no ProbeToReference (no reference tool?); using ProbeToTracker, the probe's "
            "motion in the Tracker frame",
            tname,
        )
        poses, valid = frame_transforms(trk, "ProbeToTracker", static=static)
    tsig = tracker_position_signal(trk.timestamps_s, poses, valid, source=tname)
    return estimate_lag(
        vsig,
        tsig,
        max_lag_s=max_lag_s,
        metric=metric,
        step_s=step_s,
        resolution_s=resolution_s,
        n_bootstrap=n_bootstrap,
        seed=seed,
        video_source=vname,
        tracker_source=tname,
    )


@all_or_nothing
def lag_from_dict(data: Mapping[str, Any], *, source: str = "lag.json") -> float:
    """Read ``tracker_lag_s`` from a ``uscal.lag/1`` object, checking the schema."""
    if data.get("schema") != SCHEMA:
        raise InputError(f"{source}: schema must be {SCHEMA!r}, got {data.get('schema')!r}")
    lag = data.get("tracker_lag_s")
    if not isinstance(lag, int | float) or not math.isfinite(lag):
        raise InputError(f"{source}: tracker_lag_s must be a finite number, got {lag!r}")
    return float(lag)


__all__: Sequence[str] = [
    "METRICS",
    "MIN_REVERSALS",
    "MIN_TRACKER_SWING_MM",
    "SCHEMA",
    "TemporalCalibration",
    "estimate_lag",
    "lag_from_dict",
    "temporal_calibration",
]
