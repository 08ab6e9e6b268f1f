"""Landmark touches in a tracked-stylus recording (step 1 of :mod:`uscal.calib.stylus.landmarks`).

:func:`detect_touches` finds the segments where the tip rests in a divot while the
shaft swings (PLUS's landmark detector, ``vtkIGSIOLandmarkDetectionAlgo``: tip
positions averaged over 0.2 s windows stay within a 1.5 mm box for at least 1 s
while a point 10 cm up the shaft moves more than 30 mm; touches closer than a third
of the 15 mm landmark spacing are the same landmark). Each touch's pivot point comes
from :func:`uscal.calib.stylus.pivot.calibrate_pivots`, which can also estimate the
tip offset from all touches together when the swings determine it.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.stylus.pivot import MIN_SPREAD_DEG, MultiPivotCalibration, calibrate_pivots

logger = logging.getLogger(__name__)

__all__ = [
    "DetectionParameters",
    "Touch",
    "TouchDetection",
    "detect_touches",
    "estimate_tip_from_dwells",
]


@dataclass(frozen=True, slots=True)
class DetectionParameters:
    """Landmark touch detector settings (PLUS ``vtkIGSIOLandmarkDetectionAlgo`` defaults).

    Attributes
    ----------
    filter_window_s : float, s
        Tip positions are averaged over windows of this length (PLUS 0.2 s).
    detection_time_s : float, s
        Shortest dwell accepted (PLUS 1 s).
    tip_box_mm : float, mm
        Diagonal of the bounding box the window-averaged tip must stay in (PLUS 1.5 mm).
    shaft_point_mm : float, mm
        Distance up the shaft (from the tip towards the marker) of the point
        whose motion shows the pivoting (PLUS 100 mm).
    shaft_motion_mm : float, mm
        Smallest bounding-box diagonal of that point's path during a dwell (PLUS 30 mm).
    min_landmark_distance_mm : float, mm
        Landmarks are at least this far apart; touches closer than a third of
        it are the same landmark (PLUS 15 mm).
    """

    filter_window_s: float = 0.2
    detection_time_s: float = 1.0
    tip_box_mm: float = 1.5
    shaft_point_mm: float = 100.0
    shaft_motion_mm: float = 30.0
    min_landmark_distance_mm: float = 15.0

    def __post_init__(self) -> None:
        for name in (
            "filter_window_s",
            "detection_time_s",
            "tip_box_mm",
            "shaft_point_mm",
            "min_landmark_distance_mm",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise InputError(f"{name} must be a positive number, got {value}")
        if self.shaft_motion_mm < 0:
            raise InputError(f"shaft_motion_mm must be >= 0, got {self.shaft_motion_mm}")
        if self.detection_time_s <= self.filter_window_s:
            raise InputError(
                f"detection_time_s ({self.detection_time_s}) must exceed filter_window_s "
                f"({self.filter_window_s})"
            )


@dataclass(frozen=True, slots=True)
class Touch:
    """One detected dwell of the stylus tip in a divot.

    Attributes
    ----------
    frames : (M,) ndarray of int
        Indices (into the poses given) of the frames of the dwell.
    start_s, end_s : float, s
        Time of its first and last frame.
    pivot_mm : (3,) ndarray of float, mm
        Its pivot point in ``Reference``.
    pivot_sd_mm : float, mm
        Standard error of the pivot point.
    residual_rms_mm : float, mm
        RMS distance of the frames' tips from the pivot point.
    shaft_motion_mm : float, mm
        Bounding-box diagonal of the shaft point's path.
    """

    frames: NDArray[np.intp]
    start_s: float
    end_s: float
    pivot_mm: NDArray[np.float64]
    pivot_sd_mm: float
    residual_rms_mm: float
    shaft_motion_mm: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "start_s": self.start_s,
            "end_s": self.end_s,
            "frames": [int(self.frames[0]), int(self.frames[-1])],
            "n_frames": len(self.frames),
            "pivot_reference_mm": self.pivot_mm.tolist(),
            "pivot_sd_mm": self.pivot_sd_mm,
            "residual_rms_mm": self.residual_rms_mm,
            "shaft_motion_mm": self.shaft_motion_mm,
        }


@dataclass(frozen=True, slots=True)
class TouchDetection:
    """Result of :func:`detect_touches`.

    Attributes
    ----------
    touches : tuple of Touch
        In time order.
    tip_mm : (3,) ndarray of float, mm
        The tip used for the pivot points (refined, or as given).
    tip_sd_mm : (3,) ndarray of float, mm
        Standard error of the refined tip per axis (zeros when not refined).
    tip_refined : bool
        Whether the tip was estimated from the touches.
    warnings : tuple of str
    """

    touches: tuple[Touch, ...]
    tip_mm: NDArray[np.float64]
    tip_sd_mm: NDArray[np.float64]
    tip_refined: bool
    warnings: tuple[str, ...]


def _bbox_diag(points: NDArray[np.float64]) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def _dwell_segments(
    tips: NDArray[np.float64],
    shafts: NDArray[np.float64],
    times_s: NDArray[np.float64],
    params: DetectionParameters,
) -> list[NDArray[np.intp]]:
    """Frame index arrays of the dwells (PLUS's box tests, applied offline)."""
    t0 = times_s[0]
    window = np.floor((times_s - t0) / params.filter_window_s + 1e-9).astype(np.int64)
    ids, first = np.unique(window, return_index=True)
    bounds = np.r_[first, len(times_s)]
    centres = np.array([tips[bounds[i] : bounds[i + 1]].mean(axis=0) for i in range(len(ids))])
    n_needed = round(params.detection_time_s / params.filter_window_s)
    segments: list[NDArray[np.intp]] = []
    i = 0
    w = len(ids)
    while i < w:
        lo, hi = centres[i].copy(), centres[i].copy()
        j = i
        while j + 1 < w and ids[j + 1] == ids[j] + 1:
            nlo, nhi = np.minimum(lo, centres[j + 1]), np.maximum(hi, centres[j + 1])
            if np.linalg.norm(nhi - nlo) > params.tip_box_mm:
                break
            lo, hi = nlo, nhi
            j += 1
        if j - i + 1 >= n_needed:
            frames = np.arange(bounds[i], bounds[j + 1])
            if _bbox_diag(shafts[frames]) >= params.shaft_motion_mm:
                segments.append(frames)
                i = j + 1
                continue
            # a still tip without enough swing: no later start inside it gains swing
            # before window j, so resume near its end (keeps a long rest linear)
            i = max(i + 1, j - n_needed + 1)
            continue
        i += 1
    return segments


def _tip_and_shaft(
    poses: NDArray[np.float64], tip_mm: NDArray[np.float64], shaft_point_mm: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    rot, pos = poses[:, :3, :3], poses[:, :3, 3]
    tip_dir = tip_mm / np.linalg.norm(tip_mm)
    up = tip_mm - shaft_point_mm * tip_dir
    return rot @ tip_mm + pos, rot @ up + pos


def estimate_tip_from_dwells(
    stylus_to_reference: ArrayLike,
    times_s: ArrayLike,
    *,
    window_s: float = 2.0,
    step_s: float = 0.5,
    max_rms_mm: float = 1.0,
    min_swing_deg: float = 10.0,
) -> NDArray[np.float64]:
    """A first tip offset (Stylus frame, mm) from a recording with no stylus calibration.

    Fits a single pivot to every ``window_s`` window (every ``step_s``) whose
    rotations span at least ``min_swing_deg``; windows where the stylus rests
    in a divot fit with an RMS residual below ``max_rms_mm``. Returns the
    median tip of those windows (refined later by :func:`calibrate_pivots`).

    Raises
    ------
    DegenerateDataError
        No window looks like a pivoting stylus.
    """
    from uscal.calib.stylus.pivot import angular_range_deg

    poses = np.asarray(stylus_to_reference, dtype=np.float64)
    times = np.asarray(times_s, dtype=np.float64)
    rot, pos = poses[:, :3, :3], poses[:, :3, 3]
    tips = []
    start = times[0]
    while start + window_s <= times[-1] + 1e-9:
        sel = np.flatnonzero((times >= start) & (times < start + window_s))
        start += step_s
        if len(sel) < 10 or angular_range_deg(rot[sel]) < min_swing_deg:
            continue
        a = np.zeros((len(sel), 3, 6))
        a[:, :, :3] = rot[sel]
        a[:, :, 3:] = -np.eye(3)
        x, *_ = np.linalg.lstsq(a.reshape(-1, 6), -pos[sel].reshape(-1), rcond=None)
        res = rot[sel] @ x[:3] + pos[sel] - x[3:]
        if np.sqrt(np.mean(np.sum(res**2, axis=1))) <= max_rms_mm:
            tips.append(x[:3])
    if not tips:
        raise DegenerateDataError(
            "no stylus calibration given and no part of the recording looks like the stylus "
            f"pivoting in a divot ({window_s:g} s windows with >= {min_swing_deg:g} deg of swing "
            f"and a pivot residual <= {max_rms_mm:g} mm): give --stylus-calibration"
        )
    return np.median(np.array(tips), axis=0)


def detect_touches(
    stylus_to_reference: ArrayLike,
    times_s: ArrayLike,
    tip_mm: ArrayLike,
    *,
    params: DetectionParameters | None = None,
    refine_tip: bool = True,
    tip_sd_mm: ArrayLike | None = None,
    max_tip_sd_mm: float | None = None,
    min_spread_deg: float = MIN_SPREAD_DEG,
) -> TouchDetection:
    """Find the dwells of the stylus tip in divots and their pivot points.

    Parameters
    ----------
    stylus_to_reference : (N, 4, 4) array_like of float
        StylusToReference of the valid frames, mm.
    times_s : (N,) array_like of float, s
        Their timestamps, strictly increasing.
    tip_mm : (3,) array_like of float, mm
        Tip offset in the ``Stylus`` frame (from a pivot calibration or
        :func:`estimate_tip_from_dwells`).
    params : DetectionParameters, optional
    refine_tip : bool
        Estimate the tip again from all touches together (one pivot per
        touch) when their swings determine it; otherwise keep ``tip_mm``.
    tip_sd_mm : (3,) array_like of float, mm, optional
        Standard error of ``tip_mm`` (from its pivot calibration): the refined
        tip is then the weighted combination of ``tip_mm`` and the touches.
    max_tip_sd_mm : float, optional
        Without ``tip_sd_mm``: replace ``tip_mm`` by the touches' estimate
        only when its standard error (norm) is at most this.
    min_spread_deg : float
        Swing needed to refine the tip (see :func:`uscal.calib.stylus.pivot.calibrate_pivots`).

    Returns
    -------
    TouchDetection
        Touches in time order, the tip used, warnings.

    Raises
    ------
    InputError
        Shapes, non-increasing times.
    """
    from uscal._errors import TimestampError

    params = params or DetectionParameters()
    poses = np.asarray(stylus_to_reference, dtype=np.float64)
    times = np.asarray(times_s, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or times.shape != (len(poses),):
        raise InputError(
            "stylus_to_reference must be (N, 4, 4) with (N,) times, "
            f"got {poses.shape} and {times.shape}"
        )
    if len(times) > 1 and np.any(np.diff(times) <= 0):
        raise TimestampError("landmark detection: timestamps must be strictly increasing")
    tip = np.asarray(tip_mm, dtype=np.float64)
    warnings: list[str] = []
    nothing = TouchDetection((), tip, np.zeros(3), False, ())
    if len(poses) == 0:
        return nothing
    tips, shafts = _tip_and_shaft(poses, tip, params.shaft_point_mm)
    segments = _dwell_segments(tips, shafts, times, params)
    if not segments:
        return nothing
    frames = _merge_dwells(tips, segments, params.min_landmark_distance_mm / 3.0)
    labels = np.full(len(poses), -1, dtype=np.intp)
    for k, f in enumerate(frames):
        labels[f] = k
    sel = np.flatnonzero(labels >= 0)
    multi, refined = None, False
    if refine_tip:
        multi = _refined_pivots(
            poses[sel], labels[sel], tip, tip_sd_mm, max_tip_sd_mm, min_spread_deg, warnings
        )
        refined = multi is not None
    if multi is None:
        multi = calibrate_pivots(poses[sel], labels[sel], tip_mm=tip)
    out_tip = multi.tip_mm
    if refined:
        change = float(np.linalg.norm(out_tip - tip))
        if change > 2.0:
            warnings.append(
                f"the touches put the tip {change:.1f} mm from the stylus calibration "
                "(a different stylus, or a bent tip?)"
            )
            logger.warning("%s", warnings[-1])
    touches = _touches(poses, times, frames, multi, params)
    warnings += _close_touches(touches, params.min_landmark_distance_mm)
    return TouchDetection(
        touches=tuple(touches),
        tip_mm=out_tip,
        tip_sd_mm=multi.tip_sd_mm,
        tip_refined=refined,
        warnings=tuple(warnings),
    )


def _merge_dwells(
    tips: NDArray[np.float64], segments: list[NDArray[np.intp]], same_mm: float
) -> list[NDArray[np.intp]]:
    """Frames of each touch: dwells at the same place (a slip, or touched twice) merged."""
    centres = [np.median(tips[s], axis=0) for s in segments]
    groups: list[list[int]] = []
    for k, c in enumerate(centres):
        for g in groups:
            if (
                np.linalg.norm(
                    np.median(np.concatenate([tips[segments[m]] for m in g]), axis=0) - c
                )
                < same_mm
            ):
                g.append(k)
                break
        else:
            groups.append([k])
    return [np.sort(np.concatenate([segments[m] for m in g])) for g in groups]


def _refined_pivots(
    poses: NDArray[np.float64],
    labels: NDArray[np.intp],
    tip: NDArray[np.float64],
    tip_sd_mm: ArrayLike | None,
    max_tip_sd_mm: float | None,
    min_spread_deg: float,
    warnings: list[str],
) -> MultiPivotCalibration | None:
    """The touches' pivots with the tip estimated from them, or None (reason in ``warnings``)."""
    try:
        multi = calibrate_pivots(
            poses,
            labels,
            tip_prior_mm=None if tip_sd_mm is None else tip,
            tip_prior_sd_mm=tip_sd_mm,
            min_spread_deg=min_spread_deg,
        )
    except DegenerateDataError as exc:
        warnings.append(f"tip offset not refined from the touches: {exc}")
        logger.info("%s", warnings[-1])
        return None
    if max_tip_sd_mm is not None and tip_sd_mm is None:
        sd = float(np.linalg.norm(multi.tip_sd_mm))
        if sd > max_tip_sd_mm:
            warnings.append(
                f"tip offset not refined from the touches: their swings fix it to only "
                f"{sd:.2f} mm (standard error; a refinement needs <= {max_tip_sd_mm:g} mm)"
            )
            logger.info("%s", warnings[-1])
            return None
    return multi


def _touches(
    poses: NDArray[np.float64],
    times: NDArray[np.float64],
    frames: list[NDArray[np.intp]],
    multi: MultiPivotCalibration,
    params: DetectionParameters,
) -> list[Touch]:
    """The touches in time order, with their pivots and shaft motion (at the tip used)."""
    _, shafts = _tip_and_shaft(poses, multi.tip_mm, params.shaft_point_mm)
    touches = [
        Touch(
            frames=f,
            start_s=float(times[f[0]]),
            end_s=float(times[f[-1]]),
            pivot_mm=multi.pivots_mm[k],
            pivot_sd_mm=float(multi.segment_pivot_sd_mm[k]),
            residual_rms_mm=float(multi.segment_rms_mm[k]),
            shaft_motion_mm=_bbox_diag(shafts[f]),
        )
        for k, f in enumerate(frames)
    ]
    touches.sort(key=lambda t: t.start_s)
    return touches


def _close_touches(touches: list[Touch], min_landmark_distance_mm: float) -> list[str]:
    """Warnings for touches closer than two thirds of the landmark spacing."""
    warnings = []
    same = min_landmark_distance_mm / 3.0
    for a, b in itertools.combinations(range(len(touches)), 2):
        d = float(np.linalg.norm(touches[a].pivot_mm - touches[b].pivot_mm))
        if d < 2.0 * same:
            warnings.append(
                f"touches {a + 1} and {b + 1} are only {d:.1f} mm apart (landmarks are "
                f"{min_landmark_distance_mm:g} mm or more apart)"
            )
            logger.warning("%s", warnings[-1])
    return warnings
