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
from uscal._options import with_fields
from uscal._validation import check_choice
from uscal.calib._resampling import default_block_length
from uscal.calib.temporal._search import (
    FineSearch,
    TrackerCurve,
    bootstrap_lags,
    check_unique,
    coarse_search,
    fine_search,
)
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


@dataclass(frozen=True, slots=True)
class LagOptions:
    """Options of :func:`temporal_calibration` and :func:`estimate_lag` (``uscal temporal``
    builds one from its flags).

    Attributes
    ----------
    probe_transform : str
        Pose of the probe (:func:`temporal_calibration`), ``"ProbeToReference"``
        by default; derived through the transform repository
        (``uscal.trackers.repository.frame_transforms``) from e.g.
        ``ProbeToTracker`` and ``ReferenceToTracker``. When the default cannot
        be derived (a tracker buffer without a reference tool) and
        ``ProbeToTracker`` is there, the probe's motion in the Tracker frame
        is used, with a warning.
    signal : {"line", "nwire"}
        Video signal (:func:`temporal_calibration`): the water-tank bottom, or
        the detected wire dots (needs a phantom and segmentation parameters).
    roi_px : (u_min, v_min, u_max, v_max) or None, px, inclusive
        Region of the line; None = the whole image.
    n_scanlines : int
        Scanlines across the ROI.
    background : {"none", "median", "auto"}
        See :func:`~uscal.calib.temporal.signals.video_line_signal`.
    max_lag_s : float, s
        Half width of the search range ``[-max_lag_s, +max_lag_s]``.
    metric : {"ssd", "correlation"}
        Same minimiser; see the module docstring.
    step_s : float or None, s
        Coarse step; default ``min(5 ms, video period / 2)``.
    resolution_s : float, s
        Fine grid step (the parabola refines below it).
    max_gap_s : float, s
        Tracker gaps longer than this are not interpolated across.
    tracker_cutoff_hz : float or None, Hz
        Cutoff (half amplitude) of the zero-phase smoothing spline that
        interpolates the tracker signal (hand motion has little above 2 Hz);
        None = linear interpolation of the raw samples.
    min_tracker_swing_mm, min_video_swing_px : float
        Smallest accepted swings, mm and px.
    min_reversals : int
        Fewest accepted reversals of the tracker motion.
    ambiguity : float
        A second local minimum whose cost is within ``ambiguity`` of the way
        from the best cost to the uncorrelated cost makes the lag ambiguous;
        so does one that beats the best in more than 5% of moving-block
        bootstrap resamples.
    min_correlation : float
        Smallest accepted correlation of the aligned signals.
    n_bootstrap : int
        Moving-block bootstrap resamples for ``sd_s`` (>= 20).
    block_length : int or None
        Samples per block; default :func:`default_block_length` (at least one
        second of video).
    seed : int, Generator or None
        Seed or generator of the bootstrap.
    n_jobs : int or None
        Workers detecting the N-wire dots of ``signal="nwire"`` (default every available
        core; the result does not depend on it: ``detect_sequence``).
    """

    probe_transform: str = "ProbeToReference"
    signal: Literal["line", "nwire"] = "line"
    roi_px: tuple[int, int, int, int] | None = None
    n_scanlines: int = 40
    background: Literal["none", "median", "auto"] = "auto"
    max_lag_s: float = 0.5
    metric: Metric = "ssd"
    step_s: float | None = None
    resolution_s: float = 1e-4
    max_gap_s: float = 0.25
    tracker_cutoff_hz: float | None = 3.0
    min_tracker_swing_mm: float = MIN_TRACKER_SWING_MM
    min_video_swing_px: float = MIN_VIDEO_SWING_PX
    min_reversals: int = MIN_REVERSALS
    ambiguity: float = 0.02
    min_correlation: float = 0.7
    n_bootstrap: int = 200
    block_length: int | None = None
    seed: int | np.random.Generator | None = 0
    n_jobs: int | None = None

    def __post_init__(self) -> None:
        check_choice(self.signal, ("line", "nwire"), "signal")
        check_choice(self.metric, METRICS, "metric")
        if not self.max_lag_s > 0:
            raise InputError(f"max_lag_s must be > 0, got {self.max_lag_s}")
        if self.n_bootstrap < 20:
            raise InputError(f"n_bootstrap must be at least 20, got {self.n_bootstrap}")


def _check_motion(
    video: VideoSignal, tracker: TrackerSignal, options: LagOptions, sources: tuple[str, str]
) -> tuple[float, float, int]:
    """Tracker swing (mm), video swing (px) and reversals, refusing motion too small to
    determine a lag (over the part of the tracker stream the search can reach)."""
    video_source, tracker_source = sources
    max_lag_s = options.max_lag_s
    tv, y = video.timestamps_s, video.values_px
    tt, x = tracker.timestamps_s, tracker.values_mm
    if tv[-1] + max_lag_s < tt[0] or tv[0] - max_lag_s > tt[-1]:
        raise DegenerateDataError(
            f"{video_source} ({tv[0]:.3f}-{tv[-1]:.3f} s) and {tracker_source} "
            f"({tt[0]:.3f}-{tt[-1]:.3f} s) do not overlap in time within +-{max_lag_s} s"
        )
    reach = (tt >= tv[0] - max_lag_s) & (tt <= tv[-1] + max_lag_s)
    x_reach = x[reach]
    tracker_swing = _swing(x_reach) if len(x_reach) >= 2 else 0.0
    video_swing = _swing(y)
    if tracker_swing < options.min_tracker_swing_mm:
        raise DegenerateDataError(
            f"{tracker_source}: the probe moves {tracker_swing:.1f} mm along its principal axis "
            f"during the video; at least {options.min_tracker_swing_mm:g} mm is needed to "
            "measure a lag"
        )
    if video_swing < options.min_video_swing_px:
        raise DegenerateDataError(
            f"{video_source}: the video signal moves {video_swing:.1f} px; "
            f"at least {options.min_video_swing_px:g} px is needed to measure a lag"
        )
    hyst = max(0.2 * tracker_swing, 4.0 * _noise_sd(x_reach))
    reversals = count_reversals(x_reach, hysteresis=hyst)
    if reversals < options.min_reversals:
        raise DegenerateDataError(
            f"{tracker_source}: the motion reverses {reversals} time(s) during the video; "
            f"at least {options.min_reversals} reversals are needed to tell a lag from an offset "
            "(move the probe up and down several times)"
        )
    return tracker_swing, video_swing, reversals


def _tracker_curve(tracker: TrackerSignal, options: LagOptions) -> TrackerCurve:
    """The tracker signal between its samples.

    A cubic smoothing spline (a zero-phase low-pass, so no lag of its own).
    Linear interpolation of noisy samples has less noise midway between
    samples than at them, which ripples the cost with the tracker's sample
    period and pulls the lag towards where video times fall between tracker
    samples.
    """
    tt, x = tracker.timestamps_s, tracker.values_mm
    spline = None
    if options.tracker_cutoff_hz is not None and len(tt) >= 8:
        spline = _smoothing_spline(tt, x, options.tracker_cutoff_hz)
    return TrackerCurve(tt, x, options.max_gap_s, spline)


def _residual(fine: FineSearch, curve: TrackerCurve, polarity: int) -> tuple[float, float]:
    """RMS residual (mm) and correlation at the refined lag (tracker interpolated there)."""
    a_f = fine.a
    b_star = curve.at(fine.times_s + fine.lag_s)
    za = (a_f - a_f.mean()) / a_f.std()
    zb = (b_star - b_star.mean()) / b_star.std()
    d = za - polarity * zb
    residual_rms_mm = float(b_star.std() * math.sqrt(float(np.mean(d * d))))
    corr = float(np.mean(za * zb) * polarity)
    return residual_rms_mm, corr


def estimate_lag(
    video: VideoSignal,
    tracker: TrackerSignal,
    options: LagOptions | None = None,
    *,
    video_source: str = "video",
    tracker_source: str = "tracker",
    **fields: Any,
) -> TemporalCalibration:
    """Estimate the tracker lag that best aligns the video and tracker signals.

    Parameters
    ----------
    video : VideoSignal (px).
    tracker : TrackerSignal (mm).
    options : LagOptions or None
        The search (``max_lag_s``, ``metric``, ``step_s``, ``resolution_s``,
        ``max_gap_s``, ``tracker_cutoff_hz``, the refusal thresholds, the
        bootstrap and its ``seed``); its signal fields are not used here.
    video_source, tracker_source : names (files) for messages.
    **fields
        Fields of :class:`LagOptions` that replace those of ``options``.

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
    opts = with_fields(options, LagOptions, fields)
    sources = (video_source, tracker_source)
    rng = np.random.default_rng(opts.seed)
    _check_increasing(video.timestamps_s, video_source)
    _check_increasing(tracker.timestamps_s, tracker_source)
    tracker_swing, video_swing, reversals = _check_motion(video, tracker, opts, sources)
    curve = _tracker_curve(tracker, opts)
    tv, y = video.timestamps_s, video.values_px
    coarse = coarse_search(tv, y, curve, opts, sources)
    lags, finite, i_best = coarse.lags_s, coarse.finite, coarse.i_best
    if 1.0 - coarse.c1 / coarse.c_ref < opts.min_correlation:  # cost = c_ref (1 - p r)
        _refuse_mismatch(video_source, 1.0 - coarse.c1 / coarse.c_ref, opts, lags[i_best])
    rate_video = 1.0 / coarse.period_s if coarse.period_s > 0 else None
    blk_video = (
        opts.block_length
        if opts.block_length is not None
        else default_block_length(len(tv), samples_per_second=rate_video)
    )
    check_unique(coarse, opts, block_length=blk_video, rng=rng)
    if i_best in (finite[0], finite[-1]):
        raise DegenerateDataError(
            f"the cost is lowest at the edge of the search range ({lags[i_best]:+.3f} s): "
            "the lag may be larger than the range; raise --max-lag"
        )
    fine = fine_search(tv, y, curve, coarse, opts, video_source)
    residual_rms_mm, corr = _residual(fine, curve, coarse.polarity)
    if corr < opts.min_correlation:
        _refuse_mismatch(video_source, corr, opts, fine.lag_s)
    boot, blk = _bootstrap(fine, coarse.polarity, opts, rng)
    sd = float(np.std(boot, ddof=1))
    logger.info(
        "tracker lag %.2f ms (sd %.2f ms), polarity %+d, r = %.4f, residual %.3f mm",
        1e3 * fine.lag_s,
        1e3 * sd,
        coarse.polarity,
        corr,
        residual_rms_mm,
    )
    return TemporalCalibration(
        tracker_lag_s=fine.lag_s,
        sd_s=sd,
        residual_rms_mm=residual_rms_mm,
        metric=opts.metric,
        polarity=coarse.polarity,
        correlation=corr,
        search_min_s=float(lags[0]),
        search_max_s=float(lags[-1]),
        step_s=coarse.step_s,
        resolution_s=float(opts.resolution_s),
        lags_s=lags,
        cost=coarse.cost,
        fine_lags_s=fine.lags_s,
        fine_cost=fine.cost,
        n_samples=len(fine.a),
        bootstrap_lags_s=boot,
        block_length=int(blk),
        tracker_swing_mm=tracker_swing,
        video_swing_px=video_swing,
        reversals=reversals,
        video=video,
        tracker=tracker,
    )


def _bootstrap(
    fine: FineSearch, polarity: int, options: LagOptions, rng: np.random.Generator
) -> tuple[NDArray[np.float64], int]:
    """The moving-block bootstrap lags of the video samples, and the block length."""
    m = len(fine.a)
    rate = 1.0 / float(np.median(np.diff(fine.times_s)))
    blk = (
        options.block_length
        if options.block_length is not None
        else default_block_length(m, samples_per_second=rate)
    )
    boot, at_edge = bootstrap_lags(fine, polarity, options.metric, options.n_bootstrap, blk, rng)
    if at_edge:
        logger.warning(
            "%d of %d bootstrap lags reached the edge of the fine bracket (+-%.0f ms): "
            "the sd is a lower bound",
            at_edge,
            options.n_bootstrap,
            1e3 * fine.half_s,
        )
    return boot, blk


def _refuse_mismatch(source: str, corr: float, options: LagOptions, lag_s: float) -> None:
    raise DegenerateDataError(
        f"{source}: the video signal does not follow the probe's motion (best correlation "
        f"{corr:.2f} < {options.min_correlation:g} at {1e3 * lag_s:+.1f} ms): the motion "
        "along the tracker's principal axis must move the feature in the image (move the "
        "probe up and down, towards and away from the reflector or phantom)"
    )


def temporal_calibration(
    video: TrackedSequence,
    tracker: TrackedSequence | None = None,
    options: LagOptions | None = None,
    *,
    static: Any = None,
    phantom: Any = None,
    segmentation: Any = None,
    **fields: Any,
) -> TemporalCalibration:
    """Temporal calibration of a video-only + tracker-only pair, or of one combined capture.

    Parameters
    ----------
    video : TrackedSequence with images (the fixed signal).
    tracker : TrackedSequence with the probe's transforms; None = take them
        from ``video`` (one combined capture).
    options : LagOptions or None
        The signals (``probe_transform``, ``signal``, ``roi_px``,
        ``n_scanlines``, ``background``) and the search (see :func:`estimate_lag`).
    static : constant transforms for the repository (or None).
    phantom, segmentation : PhantomDefinition and SegmentationParameters for
        ``signal="nwire"`` (see :mod:`uscal.calib.nwire.detection`).
    **fields
        Fields of :class:`LagOptions` that replace those of ``options``.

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
    >>> res = temporal_calibration(rec.video, rec.tracker, LagOptions(n_bootstrap=50))
    >>> round(res.tracker_lag_s * 1e3), res.polarity
    (80, 1)
    """
    opts = with_fields(options, LagOptions, fields)
    vname = video.source or "video"
    if video.images is None:
        raise InputError(f"{vname}: the video sequence has no images (tracker-only file?)")
    trk = video if tracker is None else tracker
    tname = trk.source or "tracker"
    vsig = _video_signal(video, opts, phantom, segmentation)
    tsig = _tracker_signal(trk, opts.probe_transform, static)
    return estimate_lag(vsig, tsig, opts, video_source=vname, tracker_source=tname)


def _video_signal(
    video: TrackedSequence, options: LagOptions, phantom: Any, segmentation: Any
) -> VideoSignal:
    """The line (water-tank bottom) or N-wire dots signal of ``video``."""
    vname = video.source or "video"
    if options.signal == "line":
        return video_line_signal(
            video.images,
            video.timestamps_s,
            image_valid=video.image_valid,
            roi_px=options.roi_px,
            n_scanlines=options.n_scanlines,
            background=options.background,
            source=vname,
        )
    if phantom is None or segmentation is None:
        raise InputError("signal='nwire' needs a phantom and segmentation parameters")
    from uscal.calib.nwire.capture_detection import detect_sequence

    _check_increasing(np.asarray(video.timestamps_s, dtype=np.float64), vname)
    found = detect_sequence(video.images, phantom, segmentation, n_jobs=options.n_jobs)
    pts = np.stack([f.points_px for f in found])
    ok = np.array([f.ok for f in found]) & np.asarray(video.image_valid, dtype=bool)
    pts[~ok] = np.nan
    return video_points_signal(pts, video.timestamps_s, source=vname)


def _tracker_signal(trk: TrackedSequence, probe_transform: str, static: Any) -> TrackerSignal:
    """The probe's position along its principal axis, through the transform repository."""
    from uscal.trackers.repository import frame_transforms

    tname = trk.source or "tracker"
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
    return tracker_position_signal(trk.timestamps_s, poses, valid, source=tname)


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
    "LagOptions",
    "TemporalCalibration",
    "estimate_lag",
    "lag_from_dict",
    "temporal_calibration",
]
