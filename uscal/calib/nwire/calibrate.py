"""The N-wire calibration workflow: a tracked capture in, ImageToProbe and honest figures out.

:func:`calibrate_nwire` runs DESIGN.md's pipeline on a :class:`TrackedSequence`:

1. ProbeToReference per frame through the transform repository
   (``inv(ReferenceToTracker) @ ProbeToTracker``), PhantomToReference from the config;
2. N-fiducial detection (:mod:`uscal.calib.nwire.detection`), unless dots are given;
3. middle-wire points and the closed forms (:mod:`uscal.calib.nwire.closed_form`):
   the PLUS affine fit with 3-sigma trimming and, for ``method="besl"``, the
   Besl/Horn rigid fit with the affine fit's spacing (for a single image, the
   spacing of its all-wire fit);
4. for ``method="nonlinear"`` (default), the in-plane reprojection of every wire
   minimised over rotation, translation and spacing (optionally a
   PhantomToReference correction and the tracker lag) with outlier frames
   excluded (:mod:`uscal.calib.nwire.nonlinear`), by generalised least squares with
   one random pose error per frame (:data:`DEFAULT_NOISE_MODEL`);
5. PRE3D and 2D figures over all segmented frames and the used ones, on an
   optional validation capture, and K-fold cross-validation over contiguous
   time blocks (:mod:`uscal.calib.nwire.metrics`).

The result's :meth:`NWireCalibration.to_dict` is the ``uscal.nwire/1`` JSON of
DESIGN.md.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError, NoTransformPathError
from uscal._progress import progress
from uscal._validation import as_transform, check_choice
from uscal.calib.nwire.closed_form import AffineFit, BeslFit, affine_lsq, besl_fit
from uscal.calib.nwire.metrics import (
    SetMetrics,
    contiguous_blocks,
    evaluate_set,
    pre3d_statistics,
    reprojection_2d_statistics,
)
from uscal.calib.nwire.middle_wire import (
    middle_wire_points,
    wire_image_points,
    wire_lines,
)
from uscal.calib.nwire.nonlinear import (
    NonlinearSolution,
    refine_nonlinear,
    smooth_pose_track,
)
from uscal.phantoms.model import PhantomDefinition
from uscal.trackers.se3 import invert
from uscal.trackers.sequence import TrackedSequence

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_NOISE_MODEL",
    "DEFAULT_PHANTOM_CORRECTION",
    "METHODS",
    "PHANTOM_CORRECTION_MODES",
    "NWireCalibration",
    "calibrate_nwire",
    "probe_to_reference_of",
]

METHODS = ("nonlinear", "linear", "besl")
"""Calibration methods: all-wire 2D refinement (default), PLUS's affine fit, Besl/Horn."""

SCHEMA = "uscal.nwire/1"

MIN_SEGMENTED = {"nonlinear": 1, "linear": 10, "besl": 1}
"""Fewest segmented frames each method accepts (PLUS's linear fit needs 10)."""

DEFAULT_NOISE_MODEL = "rigid"
"""Residual model of the default nonlinear fit (``noise_model`` of
:func:`uscal.calib.nwire.nonlinear.refine_nonlinear`): generalised least squares with one
random rigid pose error per frame. Chosen by the truth error on simulations and the
held-out figures on the shared capture (``benchmarks/bench_estimators.py``,
``docs/nwire.md``), not by an in-sample figure."""

LAG_NOISE_MODEL = "pose"
"""Residual model of the nonlinear fit when the lag is estimated (``noise_model`` of
:func:`uscal.calib.nwire.nonlinear.refine_nonlinear`; see ``docs/temporal-uncertainty.md``)."""


PHANTOM_CORRECTION_MODES = ("auto", "on", "off")
"""``refine_phantom`` of :func:`calibrate_nwire`: decide by held-out data, always, never."""

DEFAULT_PHANTOM_CORRECTION = "off"
"""Default ``refine_phantom``, chosen by ``benchmarks/bench_estimators.py`` (truth on
simulations with an exact and a 0.66 mm-off PhantomToReference, held out on the shared
capture against PLUS's linear fit; ``docs/nwire.md``)."""

DECISION_BLOCKS = 5
"""Contiguous time blocks of the cross-validation that decides ``refine_phantom="auto"``."""

DECISION_MARGIN = 0.05
"""Relative margin of ``refine_phantom="auto"``: the correction is kept only when it
lowers both the held-out 2D RMS and the held-out PRE3D mean by more than this fraction
(and in most blocks). With the exact PhantomToReference the correction only fits noise:
on 7 simulations its held-out figures changed by -0.8 % to +9 % and it was kept in none
of 21; with a PhantomToReference 0.66 mm off it lowered them by 15-52 % in 7 of 7 (seed 0),
but by less than the margin in 9 of 21 (errors ImageToProbe absorbs;
``benchmarks/bench_estimators.py``, ``docs/nwire.md``)."""

MAX_CORRECTION_RATIO = 3.0
"""Largest PhantomToReference correction ``refine_phantom="auto"`` accepts, as a multiple of
the stated registration error (RMS displacement of the wire end points, the measure of
:func:`uscal.simulate.nwire.perturbed_phantom_to_reference`). A larger one is not a
registration error the config could have: the correction is trading with ImageToProbe
(the held-out blocks of one session cannot see that trade), so the uncorrected fit is kept."""

MIN_DECISION_FRAMES = 30
"""Fewest segmented frames on which ``refine_phantom="auto"`` cross-validates (6 per block
of :data:`DECISION_BLOCKS`); on fewer it keeps the uncorrected fit and says so."""


MIN_GLS_FRAMES = 10
"""Fewest frames on which the default estimates its per-frame error model (by moments);
on fewer, the default fit is plain least squares (``"independent"``)."""


def _noise_model(noise_model: str | None, estimate_lag: bool, n_frames: int) -> str:
    """The residual model asked for, or the default for this fit (see ``calibrate_nwire``)."""
    if noise_model is not None:
        return noise_model
    if n_frames < MIN_GLS_FRAMES:
        logger.info("%d frames: too few for a per-frame error model, plain least squares", n_frames)
        return "independent"
    return LAG_NOISE_MODEL if estimate_lag else DEFAULT_NOISE_MODEL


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
class _Capture:
    """What one tracked capture contributes: dots, poses and per-frame status."""

    points_px: NDArray[np.float64]  # (N, W, 2)
    segmented: NDArray[np.bool_]
    status: tuple[str, ...]
    timestamps_s: NDArray[np.float64]
    probe_to_reference: NDArray[np.float64]
    pose_valid: NDArray[np.bool_]
    image_size: tuple[int, int] | None
    fiducials: tuple[Any, ...] | None


@dataclass(frozen=True, slots=True)
class NWireCalibration:
    """Result of :func:`calibrate_nwire`.

    Attributes
    ----------
    image_to_probe : (4, 4) ndarray of float
        ImageToProbe for use at the scanner's speed of sound: (u, v, 0, 1) px
        -> Probe mm; third column the unit normal.
    spacing_mm_per_px : (2,) ndarray of float
        Lengths of its first two columns.
    fitted_image_to_probe : (4, 4) ndarray of float
        As fitted in the phantom's medium (before the speed-of-sound scaling);
        the figures are computed with it.
    method : str
        ``"nonlinear"``, ``"linear"`` or ``"besl"``.
    image_size : (int, int) or None
        ``(w, h)`` px.
    speed_of_sound_m_per_s : dict
        ``{"scanner": c_scanner, "assumed": c_medium}``.
    phantom_to_reference : (4, 4) ndarray of float
        As used (refined when asked).
    tracker_lag_s : float
    calibration : SetMetrics
    validation : SetMetrics or None
    cross_validation : dict or None
        ``{"blocks", "pre3d_mm", "reprojection2d_mm", "reprojection2d_px", "per_block"}``.
    uncertainty : dict
        Filled by :mod:`uscal.calib.nwire.uncertainty` when asked (empty otherwise).
    solution : NonlinearSolution or None
        Jacobian, residuals and frame index per residual at the optimum
        (method ``nonlinear``), for the frame-clustered covariance. The solver
        saw the segmented frames only: its ``residual_frame``, ``used`` and
        ``frame_rms_mm`` index ``np.flatnonzero(segmented)``
        (:attr:`residual_capture_frame` gives the capture's frame numbers).
    affine : AffineFit or None
        The PLUS-style affine fit (when there were enough frames for it).
    besl : BeslFit or None
    phantom : PhantomDefinition
    points_px : (N, W, 2) ndarray of float
        Dots of the calibration capture (NaN where missing).
    segmented, used : (N,) ndarray of bool
    status : tuple of str
        Per frame ``"ok"`` or the reason it was not segmented.
    timestamps_s : (N,) ndarray of float
    probe_to_reference : (N, 4, 4) ndarray of float
        Poses of the frames as used (at image time + lag).
    validation_frames : dict or None
        ``points_px``, ``segmented``, ``status``, ``timestamps_s`` of the validation capture.
    fiducials : tuple or None
        The detector's per-frame results (dots, candidates) when it ran.
    notes : tuple of str
    refinement : dict or None
        The PhantomToReference correction decision (nonlinear method):
        ``{"phantom_correction": {"mode", "kept", "reason", "blocks", "margin",
        "candidates": {"uncorrected" | "corrected": held-out figures or "refused"}}}``.
    """

    image_to_probe: NDArray[np.float64]
    spacing_mm_per_px: NDArray[np.float64]
    fitted_image_to_probe: NDArray[np.float64]
    method: str
    image_size: tuple[int, int] | None
    speed_of_sound_m_per_s: dict[str, float]
    phantom_to_reference: NDArray[np.float64]
    tracker_lag_s: float
    calibration: SetMetrics
    validation: SetMetrics | None
    cross_validation: dict[str, Any] | None
    solution: NonlinearSolution | None
    affine: AffineFit | None
    besl: BeslFit | None
    phantom: PhantomDefinition
    points_px: NDArray[np.float64]
    segmented: NDArray[np.bool_]
    used: NDArray[np.bool_]
    status: tuple[str, ...]
    timestamps_s: NDArray[np.float64]
    probe_to_reference: NDArray[np.float64]
    validation_frames: dict[str, Any] | None = None
    fiducials: tuple[Any, ...] | None = field(default=None, repr=False)
    uncertainty: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    refinement: dict[str, Any] | None = None

    @property
    def residual_capture_frame(self) -> NDArray[np.int64] | None:
        """Capture frame (0..N-1) of each residual of :attr:`solution` (None without one)."""
        if self.solution is None:
            return None
        return np.flatnonzero(self.segmented)[self.solution.residual_frame]

    def _frames(self) -> list[dict[str, Any]]:
        names = self.phantom.wire_names
        out: list[dict[str, Any]] = []

        def add(kind: str, pts, status, times, used) -> None:
            for i in range(len(pts)):
                points = {
                    name: [float(pts[i, j, 0]), float(pts[i, j, 1])]
                    for j, name in enumerate(names)
                    if np.all(np.isfinite(pts[i, j]))
                }
                out.append(
                    {
                        "set": kind,
                        "index": i,
                        "timestamp": float(times[i]),
                        "status": status[i],
                        "used": bool(used[i]),
                        "points": points,
                    }
                )

        add("calibration", self.points_px, self.status, self.timestamps_s, self.used)
        if self.validation_frames is not None:
            v = self.validation_frames
            add(
                "validation",
                v["points_px"],
                v["status"],
                v["timestamps_s"],
                np.zeros(len(v["points_px"]), dtype=bool),
            )
        return out

    @property
    def noise_model(self) -> str | None:
        """Residual model of the nonlinear fit (one of ``NOISE_MODELS``); None for the others."""
        if self.solution is None:
            return None
        noise = self.solution.noise
        return "independent" if noise is None else noise.model

    def to_dict(self) -> dict[str, Any]:
        """The ``uscal.nwire/1`` JSON content (primitives only, no NaN)."""
        return {
            "schema": SCHEMA,
            "method": self.method,
            "noise_model": self.noise_model,
            "ImageToProbe": self.image_to_probe.tolist(),
            "spacing_mm_per_px": [float(s) for s in self.spacing_mm_per_px],
            "image_size": list(self.image_size) if self.image_size is not None else None,
            "speed_of_sound_m_per_s": dict(self.speed_of_sound_m_per_s),
            "PhantomToReference": self.phantom_to_reference.tolist(),
            "tracker_lag_s": float(self.tracker_lag_s),
            "calibration": self.calibration.to_dict(),
            "validation": self.validation.to_dict() if self.validation is not None else None,
            "cross_validation": self.cross_validation,
            "refinement": self.refinement,
            "uncertainty": dict(self.uncertainty),
            "notes": list(self.notes),
            "frames": self._frames(),
        }


# ---------------------------------------------------------------- inputs


def probe_to_reference_of(
    sequence: TrackedSequence, *, transform: str = "ProbeToReference"
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Per-frame ProbeToReference of a capture, or an error naming what it has.

    Raises
    ------
    InputError
        The capture's transforms do not connect Probe and Reference; the
        message lists the transforms it has.
    """
    from uscal.trackers.repository import frame_transforms

    try:
        return frame_transforms(sequence, transform)
    except NoTransformPathError as exc:
        have = ", ".join(sequence.transform_names) or "none"
        where = f"{sequence.source}: " if sequence.source else ""
        raise InputError(
            f"{where}cannot compute {transform} from the capture's transforms ({exc}); "
            f"it has: {have} (need ProbeToReference, or ProbeToTracker and ReferenceToTracker)"
        ) from None


def _fiducial_points(
    fiducials: Any, n_frames: int, n_wires: int
) -> tuple[NDArray[np.float64], NDArray[np.bool_], list[str], tuple[Any, ...] | None]:
    """Dots (N, W, 2), ok flags and statuses from FrameFiducials or an array."""
    if isinstance(fiducials, np.ndarray) or (
        isinstance(fiducials, (list, tuple)) and fiducials and not hasattr(fiducials[0], "ok")
    ):
        pts = np.asarray(fiducials, dtype=np.float64)
        if pts.shape != (n_frames, n_wires, 2):
            raise InputError(
                f"fiducials must have shape ({n_frames}, {n_wires}, 2), got {pts.shape}"
            )
        ok = np.all(np.isfinite(pts), axis=(1, 2))
        missing = np.count_nonzero(~np.all(np.isfinite(pts), axis=2), axis=1)
        status = ["ok" if k == 0 else f"{k} of {n_wires} dots missing" for k in missing]
        return pts, ok, status, None
    items = tuple(fiducials)
    if len(items) != n_frames:
        raise InputError(f"fiducials must have one entry per frame ({n_frames}), got {len(items)}")
    pts = np.array([np.asarray(f.points_px, dtype=np.float64) for f in items])
    if pts.shape != (n_frames, n_wires, 2):
        raise InputError(f"fiducial points must have shape ({n_wires}, 2) per frame")
    ok = np.array([bool(f.ok) for f in items]) & np.all(np.isfinite(pts), axis=(1, 2))
    return pts, ok, [str(f.status) for f in items], items


def _capture(
    sequence: TrackedSequence,
    phantom: PhantomDefinition,
    *,
    segmentation: Any,
    fiducials: Any,
) -> _Capture:
    from uscal.trackers.interpolate import check_increasing

    # the frames' times order the cross-validation blocks, the bootstrap and the lag
    check_increasing(sequence.timestamps_s, name=f"{sequence.source or 'capture'}: timestamps")
    n, n_wires = sequence.n_frames, len(phantom.wire_names)
    p2r, pose_ok = probe_to_reference_of(sequence)
    if fiducials is None:
        if not sequence.has_images:
            raise InputError(
                f"{sequence.source or 'capture'}: has no images to detect the N-wire dots in"
            )
        from uscal.calib.nwire.capture_detection import detect_sequence

        fiducials = detect_sequence(sequence.images, phantom, segmentation)
    pts, ok, status, items = _fiducial_points(fiducials, n, n_wires)
    image_ok = np.asarray(sequence.image_valid, dtype=bool)
    for i in range(n):
        if ok[i] and not image_ok[i]:
            status[i] = "image marked invalid"
        elif ok[i] and not pose_ok[i]:
            status[i] = "ProbeToReference invalid"
    segmented = ok & image_ok & pose_ok
    return _Capture(
        points_px=pts,
        segmented=segmented,
        status=tuple(status),
        timestamps_s=np.asarray(sequence.timestamps_s, dtype=np.float64),
        probe_to_reference=p2r,
        pose_valid=pose_ok,
        image_size=sequence.image_size,
        fiducials=items,
    )


def _check_enough(capture: _Capture, method: str, what: str) -> None:
    need = MIN_SEGMENTED[method]
    got = int(capture.segmented.sum())
    if got >= need:
        return
    reasons = Counter(s for s, ok in zip(capture.status, capture.segmented, strict=True) if not ok)
    top = "; ".join(f"{r!r} x{c}" for r, c in reasons.most_common(3)) or "none"
    raise DegenerateDataError(
        f"{what}: only {got} of {len(capture.segmented)} frames segmented, the {method} "
        f"method needs at least {need}; top failure reasons: {top}"
    )


# ---------------------------------------------------------------- solving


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


def _solve(
    capture: _Capture,
    mask: NDArray[np.bool_],
    phantom: PhantomDefinition,
    phantom_to_reference: NDArray[np.float64],
    *,
    method: str,
    isotropic: bool,
    estimate_lag: bool,
    refine_phantom: bool,
    tracker_lag_s: float,
    pose_track: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]],
    noise_model: str | None = None,
) -> _Fit:
    """Calibrate on the frames of ``capture`` selected by ``mask`` (segmented ones)."""
    idx = np.flatnonzero(mask & capture.segmented)
    pts = capture.points_px[idx]
    p2r = capture.probe_to_reference[idx]
    if tracker_lag_s != 0.0 and not estimate_lag:
        from uscal.trackers.interpolate import interpolate_poses

        lagged, ok = interpolate_poses(*pose_track, capture.timestamps_s[idx], lag_s=tracker_lag_s)
        p2r = np.where(ok[:, None, None], lagged, p2r)
    p2p = invert(p2r) @ phantom_to_reference
    mw = middle_wire_points(pts, phantom)
    probe_mid = np.einsum("fij,fkj->fki", p2p[:, :3, :3], mw.phantom_mm) + p2p[:, None, :3, 3]
    n_pat = len(phantom.patterns)
    frames = np.repeat(np.arange(len(idx)), n_pat)
    img_flat, probe_flat = mw.image_px.reshape(-1, 2), probe_mid.reshape(-1, 3)
    affine = None
    if len(idx) >= MIN_SEGMENTED["linear"]:
        affine = affine_lsq(img_flat, probe_flat, frames)
    elif method == "linear":
        raise DegenerateDataError(
            f"the linear calibration needs at least {MIN_SEGMENTED['linear']} segmented "
            f"frames, got {len(idx)}"
        )
    used_local = np.ones(len(idx), dtype=bool)
    besl = solution = None
    origins, directions = wire_lines(phantom)
    lag = float(tracker_lag_s)
    ph2r = phantom_to_reference
    if affine is not None:
        seed = affine.image_to_probe
        spacing = affine.spacing_mm_per_px
    else:
        # a single image (or a few): Besl/Horn with a rough spacing seeds the all-wire fit
        approx = _approximate_spacing(pts[0], phantom)
        seed = besl_fit(img_flat, probe_flat, spacing_mm_per_px=[approx, approx]).image_to_probe
        single = refine_nonlinear(
            pts,
            p2r,
            phantom_to_reference,
            origins,
            directions,
            seed,
            isotropic=isotropic,
            n_sigma=np.inf,
            method_name="all-wire",
        )
        spacing = single.spacing_mm_per_px
        seed = single.image_to_probe
    if method == "linear":
        assert affine is not None
        image_to_probe = affine.image_to_probe
        used_local = ~np.isin(np.arange(len(idx)), frames[affine.frame_outlier])
    elif method == "besl":
        keep = np.ones(len(frames), dtype=bool)
        if affine is not None:
            keep = ~affine.frame_outlier
            used_local = ~np.isin(np.arange(len(idx)), frames[affine.frame_outlier])
        besl = besl_fit(img_flat[keep], probe_flat[keep], spacing_mm_per_px=spacing)
        image_to_probe = besl.image_to_probe
    else:
        # with a fixed lag the poses were interpolated above; the solver sees lag 0
        solution = refine_nonlinear(
            pts,
            capture.probe_to_reference[idx] if estimate_lag else p2r,
            phantom_to_reference,
            origins,
            directions,
            seed,
            isotropic=isotropic,
            refine_phantom=refine_phantom,
            estimate_lag=estimate_lag,
            timestamps_s=capture.timestamps_s[idx],
            pose_track=pose_track if estimate_lag else None,
            tracker_lag_s=tracker_lag_s if estimate_lag else 0.0,
            noise_model=_noise_model(noise_model, estimate_lag, len(idx)),
        )
        image_to_probe = solution.image_to_probe
        used_local = solution.used
        lag = solution.tracker_lag_s if estimate_lag else lag
        ph2r = solution.phantom_to_reference
    used = np.zeros(len(capture.segmented), dtype=bool)
    used[idx[used_local]] = True
    return _Fit(
        image_to_probe=image_to_probe,
        phantom_to_reference=ph2r,
        tracker_lag_s=lag,
        used=used,
        solution=solution,
        affine=affine,
        besl=besl,
    )


def _poses_at_lag(
    capture: _Capture,
    lag_s: float,
    pose_track: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]],
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """ProbeToReference of each frame at image time + lag (the recorded ones at lag 0)."""
    if lag_s == 0.0:
        return capture.probe_to_reference, capture.pose_valid
    from uscal.trackers.interpolate import interpolate_poses

    return interpolate_poses(*pose_track, capture.timestamps_s, lag_s=lag_s)


def _pose_track(
    capture: _Capture, *, smooth: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    times, poses, valid = capture.timestamps_s, capture.probe_to_reference, capture.pose_valid
    if smooth and valid.sum() >= 8:
        return smooth_pose_track(times, poses, valid)
    return times, poses, valid


def _evaluate(
    fit: _Fit,
    capture: _Capture,
    phantom: PhantomDefinition,
    pose_track: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]],
    *,
    used: NDArray[np.bool_] | None,
) -> tuple[SetMetrics, NDArray[np.float64]]:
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


def _cross_validate(
    capture: _Capture,
    phantom: PhantomDefinition,
    phantom_to_reference: NDArray[np.float64],
    k: int,
    reference_image_to_probe: NDArray[np.float64],
    pose_track: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]],
    *,
    mask: NDArray[np.bool_] | None = None,
    quiet: bool = False,
    **options: Any,
) -> dict[str, Any]:
    """K-fold cross-validation over contiguous time blocks (pooled held-out figures).

    The blocks split the frames selected by ``mask`` (default all), in time order;
    each is predicted by a fit on the others. With ``refine_phantom="auto"`` the
    decision is made again inside every training fold (nested cross-validation), so
    the figures are those of the whole procedure, not of its choice on all frames.
    """
    names = phantom.wire_names
    origins, directions = wire_lines(phantom)
    errors, along, residuals, per_block = [], [], [], []
    frames = np.flatnonzero(np.ones(capture.segmented.size, bool) if mask is None else mask)
    blocks = [frames[b] for b in contiguous_blocks(frames.size, k)]
    pieces = blocks if quiet else progress(blocks, total=len(blocks), desc="cross-validation")
    for b, block in enumerate(pieces):
        train = np.zeros(capture.segmented.size, dtype=bool)
        train[frames] = True
        train[block] = False
        test = np.zeros_like(train)
        test[block] = True
        test &= capture.segmented
        if not test.any():
            continue
        fit, decision = _fit(
            capture, train, phantom, phantom_to_reference, pose_track=pose_track, **options
        )
        p2r, ok = _poses_at_lag(capture, fit.tracker_lag_s, pose_track)
        sel = test & ok
        if not sel.any():
            continue
        p2p = invert(p2r[sel]) @ fit.phantom_to_reference
        pts = capture.points_px[sel]
        mw = middle_wire_points(pts, phantom)
        m = fit.image_to_probe
        mid = np.einsum("fij,fkj->fki", p2p[:, :3, :3], mw.phantom_mm) + p2p[:, None, :3, 3]
        mapped = mw.image_px[..., :1] * m[:3, 0] + mw.image_px[..., 1:2] * m[:3, 1] + m[:3, 3]
        err = (mapped - mid).reshape(-1, 3)
        dirs = np.einsum("fij,kj->fki", p2p[:, :3, :3], mw.diagonal_direction).reshape(-1, 3)
        res = pts - wire_image_points(m, p2p, origins, directions)
        errors.append(err)
        along.append(dirs)
        residuals.append(res)
        rep = reprojection_2d_statistics(res, m, names)
        per_block.append(
            {
                "block": b,
                "frames": [int(block[0]), int(block[-1])],
                "tested": int(sel.sum()),
                "pre3d_mean_mm": pre3d_statistics(err, dirs).mean_mm,
                "reprojection2d_rms_mm": rep.rms_mm,
                "tracker_lag_s": fit.tracker_lag_s,
            }
        )
        if decision is not None and decision["mode"] == "auto":
            per_block[-1]["phantom_correction"] = decision["kept"]
    if not errors:
        raise DegenerateDataError("cross-validation: no block has segmented frames")
    pre = pre3d_statistics(np.concatenate(errors), np.concatenate(along))
    rep = reprojection_2d_statistics(np.concatenate(residuals), reference_image_to_probe, names)
    out = {"blocks": k, "pre3d_mm": pre.to_dict()}
    rep_d = rep.to_dict()
    out["reprojection2d_mm"] = rep_d["reprojection2d_mm"]
    out["reprojection2d_px"] = rep_d["reprojection2d_px"]
    out["per_block"] = per_block
    if options.get("refine_phantom") == "auto":
        out["nested"] = True  # the correction decided inside each training fold
    return out


def _fit(
    capture: _Capture,
    mask: NDArray[np.bool_],
    phantom: PhantomDefinition,
    phantom_to_reference: NDArray[np.float64],
    *,
    refine_phantom: str,
    pose_track: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]],
    stated_error_mm: float | None = None,
    **options: Any,
) -> tuple[_Fit, dict[str, Any] | None]:
    """The calibration on ``mask``'s frames with the phantom-correction mode resolved.

    Returns the fit and, for the nonlinear method, the decision record
    (``NWireCalibration.refinement["phantom_correction"]``).
    """
    if options["method"] != "nonlinear" or refine_phantom != "auto":
        on = refine_phantom == "on"
        fit = _solve(
            capture,
            mask,
            phantom,
            phantom_to_reference,
            pose_track=pose_track,
            refine_phantom=on,
            **options,
        )
        if options["method"] != "nonlinear":
            return fit, None
        kept, reason = (
            ("corrected", "estimated as asked") if on else ("uncorrected", "not estimated")
        )
        return fit, {"mode": refine_phantom, "kept": kept, "reason": reason}
    return _decide_phantom_correction(
        capture,
        mask,
        phantom,
        phantom_to_reference,
        pose_track=pose_track,
        stated_error_mm=stated_error_mm,
        **options,
    )


def _held_out(cv: dict[str, Any]) -> dict[str, Any]:
    """The figures of a cross-validation that the phantom-correction decision compares."""
    return {
        "reprojection2d_rms_mm": float(cv["reprojection2d_mm"]["rms"]),
        "pre3d_mean_mm": float(cv["pre3d_mm"]["mean"]),
        "per_block_reprojection2d_rms_mm": [b["reprojection2d_rms_mm"] for b in cv["per_block"]],
        "per_block_pre3d_mean_mm": [b["pre3d_mean_mm"] for b in cv["per_block"]],
    }


def correction_rms_mm(correction: NDArray[np.float64], phantom: PhantomDefinition) -> float:
    """RMS displacement (mm) of the phantom's wire end points by a rigid correction.

    ``correction`` acts in the Phantom frame (PhantomToReference @ correction), as
    the ``phantom_correction`` of :class:`uscal.calib.nwire.nonlinear.NonlinearSolution`.
    """
    ends = np.array([p for w in phantom.wires for p in (w.front_mm, w.back_mm)])
    moved = ends @ correction[:3, :3].T + correction[:3, 3]
    return float(np.sqrt(np.mean(np.sum((moved - ends) ** 2, axis=1))))


def _decide_phantom_correction(
    capture: _Capture,
    mask: NDArray[np.bool_],
    phantom: PhantomDefinition,
    phantom_to_reference: NDArray[np.float64],
    *,
    pose_track: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]],
    stated_error_mm: float | None = None,
    **options: Any,
) -> tuple[_Fit, dict[str, Any]]:
    """``refine_phantom="auto"``: keep the PhantomToReference correction only if it predicts.

    Both candidates (without and with the correction) are cross-validated over
    :data:`DECISION_BLOCKS` contiguous blocks of ``mask``'s frames; the corrected
    one is kept only when it lowers both the held-out 2D RMS and the held-out PRE3D
    mean by more than :data:`DECISION_MARGIN` (relative), lower in most blocks on
    both, and no larger than :data:`MAX_CORRECTION_RATIO` times ``stated_error_mm``
    (the config's PhantomToReference Error, when known). A correction the frames
    do not determine (the solver's conditioning check refuses it, on all frames or
    in a fold, or it is implausibly large) keeps the uncorrected fit, with that reason.
    """
    args = (capture, mask, phantom, phantom_to_reference)
    plain = _solve(*args, pose_track=pose_track, refine_phantom=False, **options)
    record: dict[str, Any] = {
        "mode": "auto",
        "kept": "uncorrected",
        "blocks": DECISION_BLOCKS,
        "margin": DECISION_MARGIN,
    }
    n_frames = int((mask & capture.segmented).sum())
    if n_frames < MIN_DECISION_FRAMES:
        record["reason"] = (
            f"{n_frames} segmented frames, too few to cross-validate the "
            f"correction (needs {MIN_DECISION_FRAMES})"
        )
        return plain, record
    cv_args = (capture, phantom, phantom_to_reference, DECISION_BLOCKS)
    try:
        corrected = _solve(*args, pose_track=pose_track, refine_phantom=True, **options)
        cv_on = _cross_validate(
            *cv_args,
            corrected.image_to_probe,
            pose_track,
            mask=mask,
            quiet=True,
            refine_phantom="on",
            **options,
        )
    except DegenerateDataError as exc:
        record["candidates"] = {"corrected": {"refused": str(exc)}}
        record["reason"] = f"the correction is not determined by these frames: {exc}"
        return plain, record
    cv_off = _cross_validate(
        *cv_args,
        plain.image_to_probe,
        pose_track,
        mask=mask,
        quiet=True,
        refine_phantom="off",
        **options,
    )
    off, on = _held_out(cv_off), _held_out(cv_on)
    assert corrected.solution is not None
    size_mm = correction_rms_mm(corrected.solution.phantom_correction, phantom)
    on["correction_rms_mm"] = size_mm
    record["candidates"] = {"uncorrected": off, "corrected": on}
    record["stated_error_mm"] = stated_error_mm
    gain_2d = 1.0 - on["reprojection2d_rms_mm"] / off["reprojection2d_rms_mm"]
    gain_3d = 1.0 - on["pre3d_mean_mm"] / off["pre3d_mean_mm"]
    figures = (
        f"held-out 2D {off['reprojection2d_rms_mm']:.3f} -> "
        f"{on['reprojection2d_rms_mm']:.3f} mm, PRE3D {off['pre3d_mean_mm']:.3f} -> "
        f"{on['pre3d_mean_mm']:.3f} mm"
    )
    # paired over the blocks too: a pooled gain that one block carries is not kept
    wins = [
        int(np.sum(np.array(on[f"per_block_{f}"]) < np.array(off[f"per_block_{f}"])))
        for f in ("reprojection2d_rms_mm", "pre3d_mean_mm")
    ]
    tested = len(off["per_block_pre3d_mean_mm"])
    figures += f"; lower in {wins[0]} and {wins[1]} of {tested} blocks"
    if stated_error_mm is not None and size_mm > MAX_CORRECTION_RATIO * stated_error_mm:
        record["reason"] = (
            f"the correction moves the wires by {size_mm:.2f} mm RMS, more than "
            f"{MAX_CORRECTION_RATIO:g} x the stated registration error ({stated_error_mm:.2f} "
            f"mm): it trades with ImageToProbe, which held-out blocks cannot see ({figures})"
        )
        return plain, record
    if min(gain_2d, gain_3d) > DECISION_MARGIN and 2 * min(wins) > tested:
        record["kept"] = "corrected"
        record["reason"] = (
            f"the correction predicts better on held-out blocks ({figures}, "
            f"both lower by more than {DECISION_MARGIN:.0%} and in most blocks)"
        )
        return corrected, record
    record["reason"] = (
        f"the correction does not predict better on held-out blocks (needs "
        f"both figures lower by more than {DECISION_MARGIN:.0%} and in most "
        f"blocks; {figures})"
    )
    return plain, record


def calibrate_nwire(
    sequence: TrackedSequence,
    phantom: PhantomDefinition,
    phantom_to_reference: ArrayLike,
    *,
    method: Literal["nonlinear", "linear", "besl"] = "nonlinear",
    segmentation: Any = None,
    fiducials: Any = None,
    isotropic: bool = False,
    estimate_lag: bool = False,
    refine_phantom: bool | Literal["auto", "on", "off"] = DEFAULT_PHANTOM_CORRECTION,
    phantom_to_reference_error_mm: float | None = None,
    tracker_lag_s: float = 0.0,
    noise_model: Literal["rigid", "pose", "frame", "independent"] | None = None,
    speed_of_sound_m_per_s: float = 1540.0,
    scanner_speed_of_sound_m_per_s: float = 1540.0,
    validation: TrackedSequence | None = None,
    validation_fiducials: Any = None,
    cross_validate: int | None = None,
) -> NWireCalibration:
    """Calibrate ImageToProbe from a tracked N-wire capture.

    Parameters
    ----------
    sequence : TrackedSequence
        The calibration capture: images (MF) and ProbeToReference (directly or
        as ProbeToTracker + ReferenceToTracker).
    phantom : PhantomDefinition
        The N-wire phantom (Phantom frame, mm).
    phantom_to_reference : (4, 4) array_like of float
        PhantomToReference (from the config's CoordinateDefinitions).
    method : {"nonlinear", "linear", "besl"}
        All-wire 2D refinement (default), PLUS's affine least squares, or the
        Besl/Horn rigid fit of the seed thesis.
    segmentation : SegmentationParameters, optional
        Detection parameters (default: PLUS's).
    fiducials : list of FrameFiducials or (N, 3K, 2) array_like, optional
        Dots already segmented (then no detection runs); NaN rows = missing.
    isotropic : bool
        One pixel spacing for both axes (nonlinear).
    estimate_lag : bool
        Also estimate the tracker lag (nonlinear); refuses a sweep whose
        velocity never reverses.
    refine_phantom : {"auto", "on", "off"} or bool
        A small rigid correction of PhantomToReference (nonlinear): ``"on"``
        (or True) always estimates it, ``"off"`` (or False) never, ``"auto"``
        fits both and keeps the correction only when it predicts held-out
        contiguous blocks better on both the 2D and the PRE3D figure by more than
        :data:`DECISION_MARGIN` (:data:`DECISION_BLOCKS` blocks; a correction the
        frames do not determine keeps the uncorrected fit). The decision, with
        both candidates' held-out figures, is in ``refinement``; with
        ``cross_validate`` it is made again inside each training fold (nested).
        Default :data:`DEFAULT_PHANTOM_CORRECTION`. Other methods: ``"auto"``
        means ``"off"``.
    phantom_to_reference_error_mm : float, optional
        The stated error of PhantomToReference (the config's ``Error``), mm:
        ``"auto"`` refuses a correction larger than :data:`MAX_CORRECTION_RATIO`
        times it (RMS displacement of the wire end points).
    tracker_lag_s : float
        Known lag (or the starting value when estimating it), s.
    noise_model : {"rigid", "pose", "frame", "independent"}, optional
        Residual model of the nonlinear fit (the ``noise_model`` of
        :func:`uscal.calib.nwire.nonlinear.refine_nonlinear`): generalised least
        squares with one random rigid pose error, 3D translation or in-plane
        shift per frame, or every residual alike (plain least squares). Default:
        :data:`DEFAULT_NOISE_MODEL` (plain least squares on fewer than
        :data:`MIN_GLS_FRAMES` segmented frames), or :data:`LAG_NOISE_MODEL` when
        ``estimate_lag`` (the lag is seen only as a per-frame displacement, and
        a random rotation per frame competes with it; ``benchmarks/bench_temporal.py``).
    speed_of_sound_m_per_s : float
        Speed of sound in the phantom's medium during the calibration (e.g.
        1480 for water at room temperature), m/s.
    scanner_speed_of_sound_m_per_s : float
        Speed of sound the scanner assumes (1540), m/s. When the two differ the
        axial (v) column of the result is scaled by scanner / medium, so that
        the calibration maps tissue images at the scanner's speed.
    validation : TrackedSequence, optional
        An independent capture to evaluate on.
    validation_fiducials : optional
        Its dots, as ``fiducials``.
    cross_validate : int, optional
        K for K-fold cross-validation over contiguous time blocks.

    Returns
    -------
    NWireCalibration

    Raises
    ------
    InputError
        Bad options, a capture without the transforms needed or without images.
    DegenerateDataError
        Too few segmented frames (with the top failure reasons), or a problem
        too ill-conditioned for the method (with the condition number).
    """
    check_choice(method, METHODS, "method")
    if isinstance(refine_phantom, (bool, np.bool_)):
        refine_phantom = "on" if refine_phantom else "off"
    check_choice(refine_phantom, PHANTOM_CORRECTION_MODES, "refine_phantom")
    ph2r = as_transform(phantom_to_reference, "phantom_to_reference")
    for name, value in (
        ("speed_of_sound_m_per_s", speed_of_sound_m_per_s),
        ("scanner_speed_of_sound_m_per_s", scanner_speed_of_sound_m_per_s),
    ):
        if not np.isfinite(value) or not 300.0 <= value <= 3000.0:
            raise InputError(f"{name} must be within 300..3000 m/s, got {value}")
    if method != "nonlinear" and (estimate_lag or refine_phantom == "on"):
        raise InputError(
            f"--estimate-lag and --refine-phantom need the nonlinear method, not {method}"
        )
    err = phantom_to_reference_error_mm
    if err is not None and not (np.isfinite(err) and err > 0.0):
        raise InputError(f"phantom_to_reference_error_mm must be > 0 mm, got {err}")
    if cross_validate is not None and cross_validate < 2:
        raise InputError(f"cross_validate must be at least 2 blocks, got {cross_validate}")
    where = sequence.source or "calibration capture"
    capture = _capture(sequence, phantom, segmentation=segmentation, fiducials=fiducials)
    _check_enough(capture, method, where)
    pose_track = _pose_track(capture, smooth=estimate_lag)
    options = dict(
        method=method,
        isotropic=isotropic,
        estimate_lag=estimate_lag,
        refine_phantom=refine_phantom,
        tracker_lag_s=float(tracker_lag_s),
        noise_model=noise_model,
        stated_error_mm=phantom_to_reference_error_mm,
    )
    fit, decision = _fit(
        capture, capture.segmented, phantom, ph2r, pose_track=pose_track, **options
    )
    calibration, p2r_used = _evaluate(fit, capture, phantom, pose_track, used=fit.used)

    validation_metrics = validation_frames = None
    if validation is not None:
        vcap = _capture(
            validation, phantom, segmentation=segmentation, fiducials=validation_fiducials
        )
        if not vcap.segmented.any():
            _check_enough(vcap, "nonlinear", validation.source or "validation capture")
        vtrack = _pose_track(vcap, smooth=estimate_lag)
        validation_metrics, _ = _evaluate(fit, vcap, phantom, vtrack, used=None)
        validation_frames = {
            "points_px": vcap.points_px,
            "segmented": vcap.segmented,
            "status": vcap.status,
            "timestamps_s": vcap.timestamps_s,
        }
    cv = None
    if cross_validate is not None:
        cv = _cross_validate(
            capture, phantom, ph2r, int(cross_validate), fit.image_to_probe, pose_track, **options
        )

    fitted = fit.image_to_probe
    result_m = fitted.copy()
    ratio = scanner_speed_of_sound_m_per_s / speed_of_sound_m_per_s
    notes = []
    if ratio != 1.0:
        result_m[:3, 1] *= ratio  # axial distances: the scanner assumed c_scanner
        notes.append(
            f"axial column scaled by {ratio:.5f} (scanner {scanner_speed_of_sound_m_per_s:g} m/s, "
            f"medium {speed_of_sound_m_per_s:g} m/s)"
        )
    spacing = np.linalg.norm(result_m[:3, :2], axis=0)
    return NWireCalibration(
        image_to_probe=result_m,
        spacing_mm_per_px=spacing,
        fitted_image_to_probe=fitted,
        method=method,
        image_size=capture.image_size,
        speed_of_sound_m_per_s={
            "scanner": float(scanner_speed_of_sound_m_per_s),
            "assumed": float(speed_of_sound_m_per_s),
        },
        phantom_to_reference=fit.phantom_to_reference,
        tracker_lag_s=fit.tracker_lag_s,
        calibration=calibration,
        validation=validation_metrics,
        cross_validation=cv,
        solution=fit.solution,
        affine=fit.affine,
        besl=fit.besl,
        phantom=phantom,
        points_px=capture.points_px,
        segmented=capture.segmented,
        used=fit.used,
        status=capture.status,
        timestamps_s=capture.timestamps_s,
        probe_to_reference=p2r_used,
        validation_frames=validation_frames,
        fiducials=capture.fiducials,
        notes=tuple(notes),
        refinement=None if decision is None else {"phantom_correction": decision},
    )
