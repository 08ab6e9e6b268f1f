"""One solve of the N-wire calibration on a set of frames, and its figures.

Steps 3-5 of :func:`uscal.calib.nwire.calibrate.calibrate_nwire` for one set of frames:
middle-wire points and the closed forms (:mod:`uscal.calib.nwire.closed_form`: PLUS's
affine fit with 3-sigma trimming, Besl/Horn), the seed of the all-wire refinement and
the refinement itself (:mod:`uscal.calib.nwire.nonlinear`), then PRE3D and the 2D
figures (:mod:`uscal.calib.nwire.metrics`).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uscal._errors import DegenerateDataError
from uscal.calib.nwire._inputs import MIN_SEGMENTED, PoseTrack, _Capture, _poses_at_lag
from uscal.calib.nwire.closed_form import AffineFit, BeslFit, affine_lsq, besl_fit
from uscal.calib.nwire.metrics import SetMetrics, evaluate_set
from uscal.calib.nwire.middle_wire import middle_wire_points, wire_lines
from uscal.calib.nwire.nonlinear import (
    LagTrack,
    NonlinearSolution,
    RefineOptions,
    refine_nonlinear,
)
from uscal.calib.nwire.options import DEFAULT_NOISE_MODEL, LAG_NOISE_MODEL, NWireOptions
from uscal.phantoms.model import PhantomDefinition
from uscal.trackers.se3 import invert

logger = logging.getLogger(__name__)

MIN_GLS_FRAMES = 10
"""Fewest frames on which the default estimates its per-frame error model (by moments);
on fewer, the default fit is plain least squares (``"independent"``)."""


@dataclass(frozen=True, slots=True)
class _Problem:
    """What every solve of one calibration shares: the capture, phantom and pose track."""

    capture: _Capture
    phantom: PhantomDefinition
    phantom_to_reference: NDArray[np.float64]
    pose_track: PoseTrack


@dataclass(frozen=True, slots=True)
class _Fit:
    """One solve of the calibration on a set of frames."""

    image_to_probe: NDArray[np.float64]  # as fitted (medium's speed of sound)
    phantom_to_reference: NDArray[np.float64]
    tracker_lag_s: float
    used: NDArray[np.bool_]
    solution: NonlinearSolution | None
    affine: AffineFit | None
    besl: BeslFit | None


@dataclass(frozen=True, slots=True)
class _Pairs:
    """Middle-wire point pairs of the selected frames: image px, Probe mm, frame of each."""

    image_px: NDArray[np.float64]  # (F * P, 2)
    probe_mm: NDArray[np.float64]  # (F * P, 3)
    frame: NDArray[np.int64]  # (F * P,) index into the selected frames


def _noise_model(noise_model: str | None, estimate_lag: bool, n_frames: int) -> str:
    """The residual model asked for, or the default for this fit (see ``NWireOptions``)."""
    if noise_model is not None:
        return noise_model
    if n_frames < MIN_GLS_FRAMES:
        logger.info("%d frames: too few for a per-frame error model, plain least squares", n_frames)
        return "independent"
    return LAG_NOISE_MODEL if estimate_lag else DEFAULT_NOISE_MODEL


def _approximate_spacing(points_px: NDArray[np.float64], phantom: PhantomDefinition) -> float:
    """Rough mm/px of one frame: side-wire gap in mm over the side-dot distance in px."""
    ratios = []
    for k, pattern in enumerate(phantom.patterns):
        w1, _, w3 = pattern.wires
        gap = w3.front_mm - w1.front_mm
        gap_mm = np.linalg.norm(gap - (gap @ w1.direction) * w1.direction)
        d_px = np.linalg.norm(points_px[3 * k + 2] - points_px[3 * k])
        if np.isfinite(d_px) and d_px > 0:
            ratios.append(gap_mm / d_px)
    if not ratios:
        raise DegenerateDataError("cannot estimate a pixel spacing: no pattern fully segmented")
    return float(np.median(ratios))


def _frame_poses(
    problem: _Problem, idx: NDArray[np.int64], opts: NWireOptions
) -> NDArray[np.float64]:
    """ProbeToReference of the selected frames, at image time + a known (fixed) lag."""
    capture = problem.capture
    p2r = capture.probe_to_reference[idx]
    if opts.tracker_lag_s != 0.0 and not opts.estimate_lag:
        from uscal.trackers.interpolate import interpolate_poses

        lagged, ok = interpolate_poses(
            *problem.pose_track, capture.timestamps_s[idx], lag_s=opts.tracker_lag_s
        )
        p2r = np.where(ok[:, None, None], lagged, p2r)
    return p2r


def _middle_wire_pairs(
    pts: NDArray[np.float64],
    p2r: NDArray[np.float64],
    phantom_to_reference: NDArray[np.float64],
    phantom: PhantomDefinition,
) -> _Pairs:
    """Middle-wire points of each frame in the image (px) and the Probe frame (mm)."""
    p2p = invert(p2r) @ phantom_to_reference
    mw = middle_wire_points(pts, phantom)
    probe_mid = np.einsum("fij,fkj->fki", p2p[:, :3, :3], mw.phantom_mm) + p2p[:, None, :3, 3]
    frames = np.repeat(np.arange(len(pts)), len(phantom.patterns))
    return _Pairs(mw.image_px.reshape(-1, 2), probe_mid.reshape(-1, 3), frames)


def _seed(
    affine: AffineFit | None,
    pairs: _Pairs,
    pts: NDArray[np.float64],
    p2r: NDArray[np.float64],
    problem: _Problem,
    isotropic: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Seed ImageToProbe and spacing: the affine fit, or on a few images an all-wire fit."""
    if affine is not None:
        return affine.image_to_probe, affine.spacing_mm_per_px
    # a single image (or a few): Besl/Horn with a rough spacing seeds the all-wire fit
    approx = _approximate_spacing(pts[0], problem.phantom)
    seed = besl_fit(pairs.image_px, pairs.probe_mm, spacing_mm_per_px=[approx, approx])
    single = refine_nonlinear(
        pts,
        p2r,
        problem.phantom_to_reference,
        *wire_lines(problem.phantom),
        seed.image_to_probe,
        RefineOptions(isotropic=isotropic, n_sigma=np.inf, method_name="all-wire"),
    )
    return single.image_to_probe, single.spacing_mm_per_px


def _closed_form(
    method: str,
    affine: AffineFit | None,
    pairs: _Pairs,
    n_frames: int,
    spacing: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.bool_], BeslFit | None]:
    """ImageToProbe, used frames and Besl fit of the ``linear`` or ``besl`` method."""
    used_local = np.ones(n_frames, dtype=bool)
    if method == "linear":
        assert affine is not None
        used_local = ~np.isin(np.arange(n_frames), pairs.frame[affine.frame_outlier])
        return affine.image_to_probe, used_local, None
    keep = np.ones(len(pairs.frame), dtype=bool)
    if affine is not None:
        keep = ~affine.frame_outlier
        used_local = ~np.isin(np.arange(n_frames), pairs.frame[affine.frame_outlier])
    besl = besl_fit(pairs.image_px[keep], pairs.probe_mm[keep], spacing_mm_per_px=spacing)
    return besl.image_to_probe, used_local, besl


def _refine(
    problem: _Problem,
    idx: NDArray[np.int64],
    p2r: NDArray[np.float64],
    seed: NDArray[np.float64],
    opts: NWireOptions,
    refine_phantom: bool,
) -> NonlinearSolution:
    """The all-wire refinement of the ``nonlinear`` method on the selected frames."""
    capture = problem.capture
    lag = opts.estimate_lag
    # with a fixed lag the poses were interpolated (_frame_poses); the solver sees lag 0
    return refine_nonlinear(
        capture.points_px[idx],
        capture.probe_to_reference[idx] if lag else p2r,
        problem.phantom_to_reference,
        *wire_lines(problem.phantom),
        seed,
        RefineOptions(
            isotropic=opts.isotropic,
            refine_phantom=refine_phantom,
            estimate_lag=lag,
            tracker_lag_s=opts.tracker_lag_s if lag else 0.0,
            noise_model=_noise_model(opts.noise_model, lag, len(idx)),
        ),
        lag_track=LagTrack(capture.timestamps_s[idx], problem.pose_track) if lag else None,
    )


def _solve(
    problem: _Problem, mask: NDArray[np.bool_], opts: NWireOptions, *, refine_phantom: bool
) -> _Fit:
    """Calibrate on the frames of the capture selected by ``mask`` (segmented ones)."""
    capture = problem.capture
    idx = np.flatnonzero(mask & capture.segmented)
    pts = capture.points_px[idx]
    p2r = _frame_poses(problem, idx, opts)
    pairs = _middle_wire_pairs(pts, p2r, problem.phantom_to_reference, problem.phantom)
    affine = None
    if len(idx) >= MIN_SEGMENTED["linear"]:
        affine = affine_lsq(pairs.image_px, pairs.probe_mm, pairs.frame)
    elif opts.method == "linear":
        raise DegenerateDataError(
            f"the linear calibration needs at least {MIN_SEGMENTED['linear']} segmented "
            f"frames, got {len(idx)}"
        )
    seed, spacing = _seed(affine, pairs, pts, p2r, problem, opts.isotropic)
    lag, ph2r, solution, besl = opts.tracker_lag_s, problem.phantom_to_reference, None, None
    if opts.method == "nonlinear":
        solution = _refine(problem, idx, p2r, seed, opts, refine_phantom)
        image_to_probe, used_local = solution.image_to_probe, solution.used
        lag = solution.tracker_lag_s if opts.estimate_lag else lag
        ph2r = solution.phantom_to_reference
    else:
        image_to_probe, used_local, besl = _closed_form(
            opts.method, affine, pairs, len(idx), spacing
        )
    used = np.zeros(len(capture.segmented), dtype=bool)
    used[idx[used_local]] = True
    return _Fit(image_to_probe, ph2r, float(lag), used, solution, affine, besl)


def _evaluate(
    fit: _Fit,
    capture: _Capture,
    phantom: PhantomDefinition,
    pose_track: PoseTrack,
    *,
    used: NDArray[np.bool_] | None,
) -> tuple[SetMetrics, NDArray[np.float64]]:
    """PRE3D and 2D figures of ``fit`` on a capture, and the poses at image time + lag."""
    p2r, ok = _poses_at_lag(capture, fit.tracker_lag_s, pose_track)
    p2r = np.where(ok[:, None, None], p2r, np.eye(4))
    p2p = invert(p2r) @ fit.phantom_to_reference
    metrics = evaluate_set(
        fit.image_to_probe,
        p2p,
        capture.points_px,
        phantom,
        segmented=capture.segmented & ok,
        used=used,
    )
    # frames without a pose at image time + lag are segmented but cannot be evaluated
    metrics = dataclasses.replace(metrics, segmented=int(capture.segmented.sum()))
    return metrics, p2r
