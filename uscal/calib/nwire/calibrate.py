"""The N-wire calibration workflow: a tracked capture in, ImageToProbe and honest figures out.

:func:`calibrate_nwire` runs DESIGN.md's pipeline on a :class:`TrackedSequence` with one
:class:`~uscal.calib.nwire.options.NWireOptions` (what ``uscal nwire`` builds from its flags):

1. ProbeToReference per frame through the transform repository
   (``inv(ReferenceToTracker) @ ProbeToTracker``), PhantomToReference from the config,
   and N-fiducial detection (:mod:`uscal.calib.nwire.detection`), unless dots are
   given (:mod:`uscal.calib.nwire._inputs`);
2. middle-wire points and the closed forms (:mod:`uscal.calib.nwire.closed_form`):
   the PLUS affine fit with 3-sigma trimming and, for ``method="besl"``, the
   Besl/Horn rigid fit with the affine fit's spacing (for a single image, the
   spacing of its all-wire fit); for ``method="nonlinear"`` (default), the in-plane
   reprojection of every wire minimised over rotation, translation and spacing
   (optionally a PhantomToReference correction and the tracker lag) with outlier
   frames excluded (:mod:`uscal.calib.nwire.nonlinear`), by generalised least
   squares with one random pose error per frame (:data:`DEFAULT_NOISE_MODEL`;
   :mod:`uscal.calib.nwire._solve`);
3. with ``refine_phantom="auto"``, the PhantomToReference correction kept only when
   it predicts held-out time blocks better (:mod:`uscal.calib.nwire.phantom_correction`);
4. PRE3D and 2D figures over all segmented frames and the used ones, on an
   optional validation capture, and K-fold cross-validation over contiguous
   time blocks (:mod:`uscal.calib.nwire.metrics`);
5. the result, at the scanner's speed of sound (:mod:`uscal.calib.nwire.result`).

The result's :meth:`NWireCalibration.to_dict` is the ``uscal.nwire/1`` JSON of
DESIGN.md.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._validation import as_transform
from uscal.calib.nwire._inputs import (
    MIN_SEGMENTED,
    _capture,
    _check_enough,
    _pose_track,
    probe_to_reference_of,
)
from uscal.calib.nwire._solve import MIN_GLS_FRAMES, _evaluate, _Fit, _Problem
from uscal.calib.nwire.metrics import SetMetrics
from uscal.calib.nwire.options import (
    DEFAULT_NOISE_MODEL,
    DEFAULT_PHANTOM_CORRECTION,
    LAG_NOISE_MODEL,
    METHODS,
    PHANTOM_CORRECTION_MODES,
    NWireOptions,
)
from uscal.calib.nwire.phantom_correction import (
    DECISION_BLOCKS,
    DECISION_MARGIN,
    MAX_CORRECTION_RATIO,
    MIN_DECISION_FRAMES,
    _cross_validate,
    _fit,
    correction_rms_mm,
)
from uscal.calib.nwire.result import SCHEMA, NWireCalibration
from uscal.phantoms.model import PhantomDefinition
from uscal.trackers.sequence import TrackedSequence

logger = logging.getLogger(__name__)

__all__ = [
    "DECISION_BLOCKS",
    "DECISION_MARGIN",
    "DEFAULT_NOISE_MODEL",
    "DEFAULT_PHANTOM_CORRECTION",
    "LAG_NOISE_MODEL",
    "MAX_CORRECTION_RATIO",
    "METHODS",
    "MIN_DECISION_FRAMES",
    "MIN_GLS_FRAMES",
    "MIN_SEGMENTED",
    "PHANTOM_CORRECTION_MODES",
    "SCHEMA",
    "NWireCalibration",
    "NWireOptions",
    "calibrate_nwire",
    "correction_rms_mm",
    "probe_to_reference_of",
]


def calibrate_nwire(
    sequence: TrackedSequence,
    phantom: PhantomDefinition,
    phantom_to_reference: ArrayLike,
    options: NWireOptions | None = None,
    *,
    fiducials: Any = None,
    validation: TrackedSequence | None = None,
    validation_fiducials: Any = None,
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
    options : NWireOptions, optional
        Method, detection parameters, lag, phantom correction, noise model, speeds
        of sound and cross-validation (:class:`uscal.calib.nwire.options.NWireOptions`;
        default ``NWireOptions()``, what ``uscal nwire`` does without flags).
    fiducials : list of FrameFiducials or (N, 3K, 2) array_like, optional
        Dots already segmented (then no detection runs); NaN rows = missing.
    validation : TrackedSequence, optional
        An independent capture to evaluate on.
    validation_fiducials : optional
        Its dots, as ``fiducials``.

    Returns
    -------
    NWireCalibration

    Raises
    ------
    InputError
        A capture without the transforms needed or without images (bad options
        raise when the ``NWireOptions`` is built).
    DegenerateDataError
        Too few segmented frames (with the top failure reasons), or a problem
        too ill-conditioned for the method (with the condition number).
    """
    opts = NWireOptions() if options is None else options
    ph2r = as_transform(phantom_to_reference, "phantom_to_reference")
    capture = _capture(sequence, phantom, segmentation=opts.segmentation, fiducials=fiducials)
    _check_enough(capture, opts.method, sequence.source or "calibration capture")
    problem = _Problem(capture, phantom, ph2r, _pose_track(capture, smooth=opts.estimate_lag))
    fit, decision = _fit(problem, capture.segmented, opts)
    calibration, p2r_used = _evaluate(fit, capture, phantom, problem.pose_track, used=fit.used)
    validation_metrics, validation_frames = _validate(
        fit, validation, validation_fiducials, phantom, opts
    )
    cv = None
    if opts.cross_validate is not None:
        cv = _cross_validate(problem, int(opts.cross_validate), fit.image_to_probe, opts)
    return _assemble(
        fit,
        problem,
        opts,
        calibration=calibration,
        probe_to_reference=p2r_used,
        validation=(validation_metrics, validation_frames),
        cross_validation=cv,
        decision=decision,
    )


def _validate(
    fit: _Fit,
    validation: TrackedSequence | None,
    validation_fiducials: Any,
    phantom: PhantomDefinition,
    opts: NWireOptions,
) -> tuple[SetMetrics | None, dict[str, Any] | None]:
    """Figures of ``fit`` on an independent capture, and that capture's frames."""
    if validation is None:
        return None, None
    vcap = _capture(
        validation, phantom, segmentation=opts.segmentation, fiducials=validation_fiducials
    )
    if not vcap.segmented.any():
        _check_enough(vcap, "nonlinear", validation.source or "validation capture")
    vtrack = _pose_track(vcap, smooth=opts.estimate_lag)
    metrics, _ = _evaluate(fit, vcap, phantom, vtrack, used=None)
    frames = {
        "points_px": vcap.points_px,
        "segmented": vcap.segmented,
        "status": vcap.status,
        "timestamps_s": vcap.timestamps_s,
    }
    return metrics, frames


def _assemble(
    fit: _Fit,
    problem: _Problem,
    opts: NWireOptions,
    *,
    calibration: SetMetrics,
    probe_to_reference: NDArray[np.float64],
    validation: tuple[SetMetrics | None, dict[str, Any] | None],
    cross_validation: dict[str, Any] | None,
    decision: dict[str, Any] | None,
) -> NWireCalibration:
    """The result: ImageToProbe at the scanner's speed of sound, figures and frames."""
    capture = problem.capture
    fitted = fit.image_to_probe
    result_m = fitted.copy()
    c_scanner, c_medium = opts.scanner_speed_of_sound_m_per_s, opts.speed_of_sound_m_per_s
    ratio = c_scanner / c_medium
    notes = []
    if ratio != 1.0:
        result_m[:3, 1] *= ratio  # axial distances: the scanner assumed c_scanner
        notes.append(
            f"axial column scaled by {ratio:.5f} (scanner {c_scanner:g} m/s, "
            f"medium {c_medium:g} m/s)"
        )
    return NWireCalibration(
        image_to_probe=result_m,
        spacing_mm_per_px=np.linalg.norm(result_m[:3, :2], axis=0),
        fitted_image_to_probe=fitted,
        method=opts.method,
        image_size=capture.image_size,
        speed_of_sound_m_per_s={"scanner": float(c_scanner), "assumed": float(c_medium)},
        phantom_to_reference=fit.phantom_to_reference,
        tracker_lag_s=fit.tracker_lag_s,
        calibration=calibration,
        validation=validation[0],
        cross_validation=cross_validation,
        solution=fit.solution,
        affine=fit.affine,
        besl=fit.besl,
        phantom=problem.phantom,
        points_px=capture.points_px,
        segmented=capture.segmented,
        used=fit.used,
        status=capture.status,
        timestamps_s=capture.timestamps_s,
        probe_to_reference=probe_to_reference,
        validation_frames=validation[1],
        fiducials=capture.fiducials,
        notes=tuple(notes),
        refinement=None if decision is None else {"phantom_correction": decision},
        pose_track=problem.pose_track if opts.estimate_lag else None,
    )
