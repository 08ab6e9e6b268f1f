"""N-wire calibration: fiducial detection and labelling, middle-wire points, the
closed form and the nonlinear estimators, metrics, uncertainty, the PLUS config
reader, result I/O, the PLUS export and the HTML report.

Start at :func:`calibrate_nwire` (:mod:`uscal.calib.nwire.calibrate`), which runs
the whole pipeline on a tracked capture.
"""

from uscal.calib.nwire.calibrate import NWireCalibration, calibrate_nwire
from uscal.calib.nwire.capture_detection import CaptureDetection, detect_capture, detect_sequence
from uscal.calib.nwire.config import (
    CalibrationConfig,
    read_calibration_config,
    read_detection_config,
)
from uscal.calib.nwire.detection import FrameFiducials, detect_fiducials
from uscal.calib.nwire.dots_io import read_plus_segmentation_baseline
from uscal.calib.nwire.options import NWireOptions
from uscal.calib.nwire.plus_export import write_plus_config
from uscal.calib.nwire.report import write_report
from uscal.calib.nwire.result_io import CalibrationChain, read_calibration_json
from uscal.calib.nwire.segmentation import SegmentationParameters
from uscal.calib.nwire.uncertainty import NWireUncertainty, nwire_uncertainty

__all__ = [
    "CalibrationChain",
    "CalibrationConfig",
    "CaptureDetection",
    "FrameFiducials",
    "NWireCalibration",
    "NWireOptions",
    "NWireUncertainty",
    "SegmentationParameters",
    "calibrate_nwire",
    "detect_capture",
    "detect_fiducials",
    "detect_sequence",
    "nwire_uncertainty",
    "read_calibration_config",
    "read_calibration_json",
    "read_detection_config",
    "read_plus_segmentation_baseline",
    "write_plus_config",
    "write_report",
]
