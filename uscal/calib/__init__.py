"""Calibration, by workflow: N-wire ImageToProbe (:mod:`uscal.calib.nwire`), stylus
pivot and phantom registration (:mod:`uscal.calib.stylus`) and the tracker-to-video
lag (:mod:`uscal.calib.temporal`); shared by them, rigid point registration
(:mod:`uscal.calib.rigid`), the generic covariance machinery
(:mod:`uscal.calib.covariance`) and validation against a truth
(:mod:`uscal.calib.validation`), and the transforms stored in any result file
(:mod:`uscal.calib.stored_transforms`, for ``uscal export``).

Dependencies point one way: ``nwire`` and ``stylus`` use the shared modules and not
each other (the stylus files read a config through :mod:`uscal.calib.nwire.config`);
``temporal`` uses N-wire detection; ``validation`` uses ``nwire``; ``stored_transforms``
reads the results of ``nwire`` and ``stylus``.
"""

from uscal.calib.nwire import (
    CalibrationChain,
    CalibrationConfig,
    CaptureDetection,
    FrameFiducials,
    NWireCalibration,
    NWireOptions,
    NWireUncertainty,
    SegmentationParameters,
    calibrate_nwire,
    detect_capture,
    detect_fiducials,
    detect_sequence,
    nwire_uncertainty,
    read_calibration_config,
    read_calibration_json,
    read_detection_config,
    read_plus_segmentation_baseline,
    write_plus_config,
    write_report,
)
from uscal.calib.rigid import RigidRegistration, register_rigid
from uscal.calib.stored_transforms import StoredTransforms, read_stored_transforms
from uscal.calib.stylus import (
    DetectionParameters,
    LandmarkRegistration,
    MultiPivotCalibration,
    PhantomRegistration,
    PivotCalibration,
    RegistrationOptions,
    calibrate_pivot,
    calibrate_pivots,
    detect_touches,
    read_stylus_calibration,
    register_landmarks,
    register_phantom,
    stylus_tip_to_stylus,
)
from uscal.calib.temporal import (
    LagOptions,
    TemporalCalibration,
    estimate_lag,
    lag_from_dict,
    temporal_calibration,
    write_temporal_report,
)
from uscal.calib.validation import (
    CaptureValidation,
    PointsValidation,
    TruthValidation,
    phantom_to_reference_error,
    read_truth_json,
    validate_against_truth,
    validate_on_capture,
    validate_on_sequence,
    validate_points,
)

__all__ = [
    "CalibrationChain",
    "CalibrationConfig",
    "CaptureDetection",
    "CaptureValidation",
    "DetectionParameters",
    "FrameFiducials",
    "LagOptions",
    "LandmarkRegistration",
    "MultiPivotCalibration",
    "NWireCalibration",
    "NWireOptions",
    "NWireUncertainty",
    "PhantomRegistration",
    "PivotCalibration",
    "PointsValidation",
    "RegistrationOptions",
    "RigidRegistration",
    "SegmentationParameters",
    "StoredTransforms",
    "TemporalCalibration",
    "TruthValidation",
    "calibrate_nwire",
    "calibrate_pivot",
    "calibrate_pivots",
    "detect_capture",
    "detect_fiducials",
    "detect_sequence",
    "detect_touches",
    "estimate_lag",
    "lag_from_dict",
    "nwire_uncertainty",
    "phantom_to_reference_error",
    "read_calibration_config",
    "read_calibration_json",
    "read_detection_config",
    "read_plus_segmentation_baseline",
    "read_stored_transforms",
    "read_stylus_calibration",
    "read_truth_json",
    "register_landmarks",
    "register_phantom",
    "register_rigid",
    "stylus_tip_to_stylus",
    "temporal_calibration",
    "validate_against_truth",
    "validate_on_capture",
    "validate_on_sequence",
    "validate_points",
    "write_plus_config",
    "write_report",
    "write_temporal_report",
]
