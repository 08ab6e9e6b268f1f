"""The two 1D motion signals of a temporal calibration: the video signal (px) and the
tracker signal (mm), and their checks (swing, reversals). The method is described in
:mod:`uscal.calib.temporal.lag`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from uscal._errors import DegenerateDataError, InputError, TimestampError
from uscal._validation import check_choice
from uscal.calib._motion import count_reversals  # noqa: F401  (the shared counter, re-exported)

logger = logging.getLogger(__name__)


MIN_VIDEO_SWING_PX = 30.0
"""PLUS's minimum peak-to-peak range of the video line signal."""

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
    if background == "auto" and (
        keep.sum() < 0.5 * n or swing_of(value, keep) < MIN_VIDEO_SWING_PX
    ):
        value_m, keep_m = line_rows(True)
        if keep_m.sum() >= 10 and swing_of(value_m, keep_m) > swing_of(value, keep):
            logger.info(
                "%s: static bright structures outshine the line; using the images minus "
                "their median over time",
                source,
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
