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
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from uscal._errors import DegenerateDataError, InputError, NoTransformPathError, TimestampError
from uscal._files import all_or_nothing
from uscal._progress import progress
from uscal._validation import check_choice
from uscal.calib._resampling import default_block_length, moving_block_indices
from uscal.trackers.sequence import TrackedSequence

logger = logging.getLogger(__name__)

Metric = Literal["ssd", "correlation"]
METRICS: tuple[str, ...] = ("ssd", "correlation")
SCHEMA = "uscal.lag/1"

MIN_TRACKER_SWING_MM = 8.0
"""PLUS's minimum peak-to-peak range of the tracker signal (vtkPlusTemporalCalibrationAlgo)."""
MIN_VIDEO_SWING_PX = 30.0
"""PLUS's minimum peak-to-peak range of the video line signal."""
MIN_REVERSALS = 3
"""Fewest reversals of motion that separate a lag from a constant offset."""


# ----------------------------------------------------------------------------- signals


@dataclass(frozen=True, slots=True)
class VideoSignal:
    """The 1D video signal: one value per image where the feature was found.

    Attributes
    ----------
    timestamps_s : (M,) ndarray of float, s
        Image timestamps of the samples, strictly increasing.
    values_px : (M,) ndarray of float, px
        Line row at the reference column (or dot position on the principal axis).
    frame_index : (M,) ndarray of int
        Index of each sample's frame in the video sequence.
    n_frames : int
        Frames in the sequence (found or not).
    kind : str
        ``"line"`` or ``"nwire"``.
    """

    timestamps_s: NDArray[np.float64]
    values_px: NDArray[np.float64]
    frame_index: NDArray[np.intp]
    n_frames: int
    kind: str


@dataclass(frozen=True, slots=True)
class TrackerSignal:
    """The 1D tracker signal: probe position on its principal motion axis.

    Attributes
    ----------
    timestamps_s : (K,) ndarray of float, s
        Timestamps of the valid tracker samples, strictly increasing.
    values_mm : (K,) ndarray of float, mm
        ``(p - mean(p)) . axis`` for the ProbeToReference translations ``p``.
    axis : (3,) ndarray of float
        Unit principal axis in Reference (its largest component positive).
    n_frames : int
        Samples in the stream, valid or not.
    """

    timestamps_s: NDArray[np.float64]
    values_mm: NDArray[np.float64]
    axis: NDArray[np.float64]
    n_frames: int


def _check_increasing(times_s: NDArray[np.float64], what: str) -> None:
    """Raise TimestampError unless ``times_s`` is finite and strictly increasing."""
    if not np.all(np.isfinite(times_s)):
        bad = int(np.flatnonzero(~np.isfinite(times_s))[0])
        raise TimestampError(f"{what}: timestamp of frame {bad} is not finite")
    steps = np.diff(times_s)
    if np.any(steps <= 0.0):
        i = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise TimestampError(
            f"{what}: timestamps are not increasing at frame {i} "
            f"({times_s[i]:.6f} s after {times_s[i - 1]:.6f} s)"
        )


def scanline_points(
    images: NDArray[np.uint8],
    *,
    roi_px: tuple[int, int, int, int] | None = None,
    n_scanlines: int = 40,
    threshold_fraction: float = 0.5,
    subtract_median: bool = False,
) -> NDArray[np.float64]:
    """Intensity-weighted line points along vertical scanlines of every image.

    On each of ``n_scanlines`` columns spread evenly over the region of
    interest, the pixels brighter than ``median + threshold_fraction *
    (max - median)`` of that column form runs; the run with the largest summed
    intensity above the median is the line, and its intensity-weighted centre
    of gravity is the point (PLUS ``vtkPlusLineSegmentationAlgo``, with the
    column median as the background instead of 0).

    Parameters
    ----------
    images : (N, H, W) ndarray of uint8
        B-mode frames, MF orientation.
    roi_px : (u_min, v_min, u_max, v_max), px, inclusive; None = whole image.
    n_scanlines : number of columns sampled.
    threshold_fraction : fraction of (max - median) above the median that
        counts as part of a line.
    subtract_median : subtract each scanline pixel's median over the frames
        first (clipped at 0), so that static bright structures (transducer
        ring-down, a fixed reverberation) vanish and only what moves remains.

    Returns
    -------
    (N, S, 2) ndarray of float, px
        ``(u, v)`` per frame and scanline; NaN where a column has no contrast.
    """
    if images.ndim != 3:
        raise InputError(f"images must have shape (N, H, W), got {images.shape}")
    n, h, w = images.shape
    u0, v0, u1, v1 = (0, 0, w - 1, h - 1) if roi_px is None else roi_px
    if not (0 <= u0 < u1 <= w - 1 and 0 <= v0 < v1 <= h - 1):
        raise InputError(
            f"region of interest {roi_px} must satisfy 0 <= u_min < u_max <= {w - 1} "
            f"and 0 <= v_min < v_max <= {h - 1}"
        )
    cols = np.unique(np.rint(np.linspace(u0, u1, n_scanlines)).astype(np.intp))
    s = len(cols)
    # profiles: (N*S, L) along v inside the ROI
    prof = images[:, v0 : v1 + 1, :][:, :, cols].astype(np.float64)
    if subtract_median:
        prof = np.clip(prof - np.median(prof, axis=0, keepdims=True), 0.0, None)
    prof = np.transpose(prof, (0, 2, 1)).reshape(n * s, -1)
    length = prof.shape[1]
    med = np.median(prof, axis=1, keepdims=True)
    top = prof.max(axis=1, keepdims=True)
    contrast = (top - med)[:, 0]
    mask = prof >= med + threshold_fraction * (top - med)
    mask &= (top - med) > 0
    weight = np.where(mask, prof - med, 0.0)
    # label the runs of each profile, numbered globally
    starts = mask & ~np.concatenate([np.zeros((n * s, 1), bool), mask[:, :-1]], axis=1)
    run = np.cumsum(starts, axis=1)
    n_label = length + 1
    label = np.where(mask, run + np.arange(n * s)[:, None] * n_label, 0)
    rows = np.arange(length, dtype=np.float64)[None, :]
    flat = label.reshape(-1)
    total = np.bincount(flat, weights=weight.reshape(-1), minlength=n * s * n_label)
    moment = np.bincount(flat, weights=(weight * rows).reshape(-1), minlength=n * s * n_label)
    total[0] = 0.0  # label 0 = outside any run (profile 0's slot 0 is never a run)
    total = total.reshape(n * s, n_label)
    moment = moment.reshape(n * s, n_label)
    best = np.argmax(total, axis=1)
    t_best = total[np.arange(n * s), best]
    m_best = moment[np.arange(n * s), best]
    v = np.where(t_best > 0, m_best / np.where(t_best > 0, t_best, 1.0), np.nan)
    v[contrast <= 0] = np.nan
    points = np.empty((n * s, 2))
    points[:, 0] = np.tile(cols.astype(np.float64), n)
    points[:, 1] = v + v0
    return points.reshape(n, s, 2)


def fit_lines_robust(
    points_px: NDArray[np.float64],
    *,
    inlier_px: float = 2.0,
    min_points: int = 5,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Robust fit of ``v = a + b u`` to each frame's scanline points.

    Theil-Sen (median of pairwise slopes, median intercept) gives a start that
    survives up to 29% outliers; the final line is the least-squares fit to
    the points within ``max(inlier_px, 3 * 1.4826 * MAD)`` of it.

    Parameters
    ----------
    points_px : (N, S, 2) ndarray of float, px; NaN rows are missing points.
    inlier_px : smallest inlier band half-width, px.
    min_points : fewest inliers for a line.

    Returns
    -------
    intercept_px : (N,) ndarray, NaN where no line
    slope : (N,) ndarray, px/px, NaN where no line
    n_inliers : (N,) ndarray of int
    """
    u = points_px[..., 0]
    v = points_px[..., 1]
    ok = np.isfinite(v)
    du = u[:, None, :] - u[:, :, None]
    dv = v[:, None, :] - v[:, :, None]
    pair_ok = ok[:, None, :] & ok[:, :, None] & (du > 0)
    slopes = np.where(pair_ok, dv / np.where(du > 0, du, 1.0), np.nan)
    n = len(points_px)
    slope = np.full(n, np.nan)
    has = pair_ok.reshape(n, -1).any(axis=1)
    if np.any(has):
        slope[has] = np.nanmedian(slopes[has].reshape(int(has.sum()), -1), axis=1)
    resid_int = np.where(ok, v - slope[:, None] * u, np.nan)
    intercept = np.full(n, np.nan)
    if np.any(has):
        intercept[has] = np.nanmedian(resid_int[has], axis=1)
    res = np.abs(v - (intercept[:, None] + slope[:, None] * u))
    mad = np.full(n, np.nan)
    if np.any(has):
        mad[has] = np.nanmedian(res[has], axis=1)
    band = np.maximum(inlier_px, 3.0 * 1.4826 * np.nan_to_num(mad))
    inl = ok & (res <= band[:, None])
    n_in = inl.sum(axis=1)
    wgt = inl.astype(np.float64)
    sw = np.maximum(wgt.sum(axis=1), 1.0)
    uz = np.where(inl, u, 0.0)
    vz = np.where(inl, v, 0.0)
    um = uz.sum(axis=1) / sw
    vm = vz.sum(axis=1) / sw
    suu = (wgt * (uz - um[:, None]) ** 2).sum(axis=1)
    suv = (wgt * (uz - um[:, None]) * (vz - vm[:, None])).sum(axis=1)
    good = (n_in >= min_points) & (suu > 0)
    b = np.where(good, suv / np.where(suu > 0, suu, 1.0), np.nan)
    a = np.where(good, vm - b * um, np.nan)
    return a, b, n_in.astype(np.intp)


def video_line_signal(
    images: NDArray[np.uint8],
    timestamps_s: NDArray[np.float64],
    *,
    image_valid: NDArray[np.bool_] | None = None,
    roi_px: tuple[int, int, int, int] | None = None,
    n_scanlines: int = 40,
    max_slope: float = 1.0,
    background: Literal["none", "median", "auto"] = "auto",
    source: str = "video",
) -> VideoSignal:
    """The line signal of a water-tank (or any flat-reflector) recording.

    Parameters
    ----------
    images : (N, H, W) ndarray of uint8, MF orientation.
    timestamps_s : (N,) ndarray of float, s, strictly increasing.
    image_valid : (N,) bool, frames to use (None = all).
    roi_px : (u_min, v_min, u_max, v_max) region of interest, px, inclusive.
    n_scanlines : columns sampled across the ROI.
    max_slope : steepest accepted line, px per px (1 = 45 degrees).
    background : ``"none"`` (raw intensities, as PLUS), ``"median"`` (each
        pixel's median over the frames removed first: static bright structures
        vanish) or ``"auto"`` (raw, and the median-removed images when the raw
        line hardly moves or is rarely found -- e.g. when ring-down near the
        transducer outshines the tank bottom and no ROI was given).
    source : name for messages (the file).

    Returns
    -------
    VideoSignal
        ``values_px`` = row of the fitted line at the ROI's centre column.

    Raises
    ------
    TimestampError
        Timestamps not strictly increasing.
    DegenerateDataError
        A line was found in fewer than 10 frames.
    """
    times = np.asarray(timestamps_s, dtype=np.float64)
    if len(times) != len(images):
        raise InputError(f"{source}: {len(images)} images but {len(times)} timestamps")
    _check_increasing(times, source)
    check_choice(background, ("none", "median", "auto"), "background")
    n, _, w = images.shape
    u_c = 0.5 * (w - 1) if roi_px is None else 0.5 * (roi_px[0] + roi_px[2])

    def line_rows(subtract: bool) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        pts = scanline_points(
            images, roi_px=roi_px, n_scanlines=n_scanlines, subtract_median=subtract
        )
        a, b, _ = fit_lines_robust(pts)
        value = a + b * u_c
        keep = np.isfinite(value) & (np.abs(b) <= max_slope)
        if image_valid is not None:
            keep &= np.asarray(image_valid, dtype=bool)
        return value, keep

    def swing_of(value: NDArray[np.float64], keep: NDArray[np.bool_]) -> float:
        return _swing(value[keep]) if keep.sum() >= 10 else 0.0

    value, keep = line_rows(background == "median")
    if background == "auto" and (keep.sum() < 0.5 * n or swing_of(value, keep)
                                 < MIN_VIDEO_SWING_PX):
        value_m, keep_m = line_rows(True)
        if keep_m.sum() >= 10 and swing_of(value_m, keep_m) > swing_of(value, keep):
            logger.info(
                "%s: static bright structures outshine the line; using the images minus "
                "their median over time", source,
            )
            value, keep = value_m, keep_m
    if keep.sum() < 10:
        raise DegenerateDataError(
            f"{source}: a line was found in {int(keep.sum())} of {n} frames; "
            "at least 10 are needed (is there a bright flat reflector in the region of interest?)"
        )
    idx = np.flatnonzero(keep)
    logger.info("%s: line found in %d of %d frames", source, len(idx), n)
    return VideoSignal(
        timestamps_s=times[idx], values_px=value[idx], frame_index=idx, n_frames=n, kind="line"
    )


def video_points_signal(
    points_px: NDArray[np.float64],
    timestamps_s: NDArray[np.float64],
    *,
    source: str = "video",
) -> VideoSignal:
    """The video signal of an N-wire capture: the wire dots' mean position on its principal axis.

    Parameters
    ----------
    points_px : (N, P, 2) ndarray of float, px
        Detected dots per frame (``FrameFiducials.points_px``); frames with
        any NaN row are left out, so that a missing dot cannot shift the mean.
    timestamps_s : (N,) ndarray of float, s.
    source : name for messages.

    Returns
    -------
    VideoSignal
        ``values_px`` = mean dot position projected on the first principal
        axis of those means (px).
    """
    pts = np.asarray(points_px, dtype=np.float64)
    times = np.asarray(timestamps_s, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[2] != 2 or len(pts) != len(times):
        raise InputError(f"points_px must have shape ({len(times)}, P, 2), got {pts.shape}")
    _check_increasing(times, source)
    keep = np.all(np.isfinite(pts), axis=(1, 2))
    if keep.sum() < 10:
        raise DegenerateDataError(
            f"{source}: the wire dots were found in {int(keep.sum())} of {len(pts)} frames; "
            "at least 10 are needed"
        )
    idx = np.flatnonzero(keep)
    centre = pts[idx].mean(axis=1)
    centred = centre - centre.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axis = vt[0] * np.sign(vt[0][np.argmax(np.abs(vt[0]))])
    return VideoSignal(
        timestamps_s=times[idx],
        values_px=centred @ axis,
        frame_index=idx,
        n_frames=len(pts),
        kind="nwire",
    )


def tracker_position_signal(
    timestamps_s: NDArray[np.float64],
    probe_to_reference: NDArray[np.float64],
    valid: NDArray[np.bool_],
    *,
    min_valid: int = 10,
    source: str = "tracker",
) -> TrackerSignal:
    """The tracker signal: ProbeToReference translations on their first principal axis.

    Parameters
    ----------
    timestamps_s : (K,) ndarray of float, s, strictly increasing.
    probe_to_reference : (K, 4, 4) ndarray of float, mm.
    valid : (K,) ndarray of bool, status OK.
    min_valid : fewest valid poses accepted.
    source : name for messages.

    Returns
    -------
    TrackerSignal

    Raises
    ------
    TimestampError
        Timestamps not strictly increasing.
    DegenerateDataError
        Fewer than ``min_valid`` valid poses.
    """
    times = np.asarray(timestamps_s, dtype=np.float64)
    _check_increasing(times, source)
    ok = np.asarray(valid, dtype=bool) & np.all(np.isfinite(probe_to_reference[:, :3, 3]), axis=1)
    if ok.sum() < min_valid:
        raise DegenerateDataError(
            f"{source}: {int(ok.sum())} valid poses of {len(times)}; "
            f"at least {min_valid} are needed"
        )
    p = probe_to_reference[ok, :3, 3]
    centred = p - p.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axis = vt[0] * np.sign(vt[0][np.argmax(np.abs(vt[0]))])
    return TrackerSignal(
        timestamps_s=times[ok], values_mm=centred @ axis, axis=axis, n_frames=len(times)
    )


def count_reversals(values: NDArray[np.float64], *, hysteresis: float) -> int:
    """Number of reversals of motion of a 1D position signal.

    A reversal is counted when the signal, after rising (falling), falls
    (rises) by more than ``hysteresis`` from its running extreme, so that
    noise does not count.

    Parameters
    ----------
    values : (K,) ndarray of float, time-ordered positions.
    hysteresis : same unit as ``values``, > 0.
    """
    x = np.asarray(values, dtype=np.float64)
    if len(x) == 0:
        return 0
    direction = 0
    hi = lo = ext = float(x[0])
    n = 0
    for v in x[1:].tolist():
        if direction == 0:
            hi, lo = max(hi, v), min(lo, v)
            if v - lo > hysteresis:
                direction, ext = 1, v
            elif hi - v > hysteresis:
                direction, ext = -1, v
        elif direction == 1:
            if v > ext:
                ext = v
            elif ext - v > hysteresis:
                n, direction, ext = n + 1, -1, v
        else:
            if v < ext:
                ext = v
            elif v - ext > hysteresis:
                n, direction, ext = n + 1, 1, v
    return n


def _noise_sd(x: NDArray[np.float64]) -> float:
    """Sample noise sd from second differences (robust, MAD-based)."""
    if len(x) < 4:
        return 0.0
    d2 = np.diff(x, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def _smoothing_spline(tt: NDArray[np.float64], x: NDArray[np.float64], cutoff_hz: float) -> Any:
    """Zero-phase low-pass of ``x(tt)``: a cubic smoothing spline with a chosen cutoff.

    ``make_smoothing_spline`` minimises ``sum (x_i - g(t_i))^2 + lam int g''^2``;
    for samples every ``h`` seconds its transfer function is
    ``1 / (1 + lam h omega^4)`` (no phase shift), so ``lam = 1 / (h (2 pi f_c)^4)``
    halves the amplitude at ``f_c`` and keeps the slower hand motion (at
    ``f_c / 2`` the gain is 0.94). Generalised cross-validation would choose the
    weight from the data, but is slow and can pick a straight line for a clean
    periodic signal.
    """
    from scipy.interpolate import make_smoothing_spline

    h = float(np.median(np.diff(tt)))
    lam = 1.0 / (h * (2.0 * math.pi * cutoff_hz) ** 4)
    return make_smoothing_spline(tt, x, lam=lam)


def _swing(x: NDArray[np.float64]) -> float:
    """Peak-to-peak range between the 1st and 99th percentiles."""
    lo, hi = np.percentile(x, [1.0, 99.0])
    return float(hi - lo)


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
    blk_video = block_length if block_length is not None else default_block_length(
        len(tv), samples_per_second=rate_video
    )
    _check_unique(
        cost, lags, pol_row, i_best, c1, c_ref, ambiguity, max_lag_s,
        y=y, b=b, used=used, metric=metric, block_length=blk_video, rng=rng,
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
    bf = _interp_with_gaps(
        tt, x, (tv[None, fixed] + fine[:, None]).reshape(-1), max_gap_s, spline
    )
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
        ``signal="nwire"`` (see :mod:`uscal.calib.detection`).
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
        from uscal.calib.detection import detect_sequence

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
            "motion in the Tracker frame", tname,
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
def write_temporal_report(result: TemporalCalibration, directory: str | Path) -> list[Path]:
    """Write the report figures of a temporal calibration into ``directory``.

    ``temporal_cost.png``: the coarse cost curves of both polarities, the fine
    curve and the estimate; ``temporal_signals.png``: the normalised signals
    before and after alignment.

    Returns
    -------
    list of Path : the files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uscal._files import atomic_path, output_folder

    out = output_folder(directory)
    written: list[Path] = []

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    ax.plot(1e3 * result.lags_s, result.cost[0], label="polarity +1")
    ax.plot(1e3 * result.lags_s, result.cost[1], label="polarity -1")
    ax.axvline(1e3 * result.tracker_lag_s, color="k", lw=0.8, ls="--")
    ax.set_xlabel("tracker lag (ms)")
    ax.set_ylabel(f"cost ({result.metric})")
    ax.set_title("coarse search")
    ax.legend()
    ax = axes[1]
    ax.plot(1e3 * result.fine_lags_s, result.fine_cost, color="C0" if result.polarity > 0 else "C1")
    ax.axvline(1e3 * result.tracker_lag_s, color="k", lw=0.8, ls="--")
    ax.set_xlabel("tracker lag (ms)")
    ax.set_title(f"refined: {1e3 * result.tracker_lag_s:.2f} ms (sd {1e3 * result.sd_s:.2f} ms)")
    fig.tight_layout()
    target = out / "temporal_cost.png"
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    written.append(target)

    v, t = result.video, result.tracker
    zv = (v.values_px - v.values_px.mean()) / v.values_px.std()
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, shift, title in (
        (axes[0], 0.0, "before alignment"),
        (
            axes[1],
            result.tracker_lag_s,
            f"after alignment (lag {1e3 * result.tracker_lag_s:.1f} ms)",
        ),
    ):
        xt = np.interp(v.timestamps_s + shift, t.timestamps_s, t.values_mm)
        inside = (v.timestamps_s + shift >= t.timestamps_s[0]) & (
            v.timestamps_s + shift <= t.timestamps_s[-1]
        )
        zt = result.polarity * (xt - xt[inside].mean()) / xt[inside].std()
        ax.plot(v.timestamps_s, zv, ".-", ms=2, lw=0.8, label="video")
        ax.plot(v.timestamps_s[inside], zt[inside], lw=0.8, label="tracker")
        ax.set_title(title)
        ax.set_ylabel("normalised")
        ax.legend(loc="upper right")
    axes[1].set_xlabel("video time (s)")
    fig.tight_layout()
    target = out / "temporal_signals.png"
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    written.append(target)
    return written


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
    "SCHEMA",
    "TemporalCalibration",
    "TrackerSignal",
    "VideoSignal",
    "count_reversals",
    "estimate_lag",
    "fit_lines_robust",
    "lag_from_dict",
    "scanline_points",
    "temporal_calibration",
    "tracker_position_signal",
    "video_line_signal",
    "video_points_signal",
    "write_temporal_report",
]
