"""N-fiducial detection, ImageToProbe calibration, temporal calibration,
uncertainty, metrics, validation and reports.

The main entry points are re-exported lazily (importing :mod:`uscal.calib`
stays cheap): :func:`calibrate_nwire` / :class:`NWireCalibration`
(:mod:`uscal.calib.nwire`), :func:`read_calibration_config`
(:mod:`uscal.calib.config`), :func:`detect_fiducials` / :class:`FrameFiducials`
(:mod:`uscal.calib.detection`), :func:`register_rigid` (:mod:`uscal.calib.rigid`),
:func:`calibrate_pivot` (:mod:`uscal.calib.pivot`), :func:`register_landmarks`
(:mod:`uscal.calib.registration`), :func:`register_phantom`
(:mod:`uscal.calib.phantom_registration`),
:func:`validate_against_truth` and the other checks (:mod:`uscal.calib.validation`),
:func:`read_calibration_json` (:mod:`uscal.calib.result_io`).
"""

from importlib import import_module
from typing import Any

_LAZY = {
    "calibrate_nwire": "uscal.calib.nwire",
    "NWireCalibration": "uscal.calib.nwire",
    "read_calibration_config": "uscal.calib.config",
    "CalibrationConfig": "uscal.calib.config",
    "detect_fiducials": "uscal.calib.detection",
    "detect_sequence": "uscal.calib.detection",
    "detect_capture": "uscal.calib.detection",
    "CaptureDetection": "uscal.calib.detection",
    "read_detection_config": "uscal.calib.config",
    "read_plus_segmentation_baseline": "uscal.calib.dots_io",
    "FrameFiducials": "uscal.calib.detection",
    "SegmentationParameters": "uscal.calib.detection",
    "temporal_calibration": "uscal.calib.temporal",
    "TemporalCalibration": "uscal.calib.temporal",
    "nwire_uncertainty": "uscal.calib.uncertainty",
    "NWireUncertainty": "uscal.calib.uncertainty",
    "register_rigid": "uscal.calib.rigid",
    "RigidRegistration": "uscal.calib.rigid",
    "calibrate_pivot": "uscal.calib.pivot",
    "calibrate_pivots": "uscal.calib.pivot",
    "PivotCalibration": "uscal.calib.pivot",
    "MultiPivotCalibration": "uscal.calib.pivot",
    "stylus_tip_to_stylus": "uscal.calib.pivot",
    "register_landmarks": "uscal.calib.registration",
    "register_phantom": "uscal.calib.phantom_registration",
    "detect_touches": "uscal.calib.registration",
    "DetectionParameters": "uscal.calib.registration",
    "LandmarkRegistration": "uscal.calib.registration",
    "PhantomRegistration": "uscal.calib.phantom_registration",
    "RegistrationOptions": "uscal.calib.phantom_registration",
    "read_stylus_calibration": "uscal.calib.stylus_io",
    "validate_against_truth": "uscal.calib.validation",
    "validate_on_capture": "uscal.calib.validation",
    "validate_on_sequence": "uscal.calib.validation",
    "validate_points": "uscal.calib.validation",
    "phantom_to_reference_error": "uscal.calib.validation",
    "read_truth_json": "uscal.calib.validation",
    "TruthValidation": "uscal.calib.validation",
    "CaptureValidation": "uscal.calib.validation",
    "PointsValidation": "uscal.calib.validation",
    "read_calibration_json": "uscal.calib.result_io",
    "CalibrationChain": "uscal.calib.result_io",
    "read_stored_transforms": "uscal.calib.stored_transforms",
    "StoredTransforms": "uscal.calib.stored_transforms",
    "write_plus_config": "uscal.calib.plus_export",
    "write_report": "uscal.calib.report",
}

__all__: list[str] = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'uscal.calib' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
