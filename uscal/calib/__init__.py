"""N-fiducial detection, ImageToProbe calibration, temporal calibration,
uncertainty, metrics, validation and reports.

The main entry points are re-exported lazily (importing :mod:`uscal.calib`
stays cheap): :func:`calibrate_nwire` / :class:`NWireCalibration`
(:mod:`uscal.calib.nwire`), :func:`read_calibration_config`
(:mod:`uscal.calib.config`), :func:`detect_fiducials` / :class:`FrameFiducials`
(:mod:`uscal.calib.detection`).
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
    "FrameFiducials": "uscal.calib.detection",
    "SegmentationParameters": "uscal.calib.detection",
    "temporal_calibration": "uscal.calib.temporal",
    "TemporalCalibration": "uscal.calib.temporal",
    "nwire_uncertainty": "uscal.calib.uncertainty",
    "NWireUncertainty": "uscal.calib.uncertainty",
}

__all__: list[str] = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'uscal.calib' has no attribute {name!r}")
