"""Stylus workflows: pivot calibration, landmark touches and the phantom's landmark
registration (PhantomToReference), with the tip chosen by held-out evidence, and
the stylus result files.
"""

from uscal.calib.stylus.io import read_stylus_calibration
from uscal.calib.stylus.landmarks import (
    DetectionParameters,
    LandmarkOptions,
    LandmarkRegistration,
    detect_touches,
    register_landmarks,
)
from uscal.calib.stylus.phantom_registration import (
    PhantomRegistration,
    RegistrationOptions,
    register_phantom,
)
from uscal.calib.stylus.pivot import (
    MultiPivotCalibration,
    PivotCalibration,
    calibrate_pivot,
    calibrate_pivots,
    stylus_tip_to_stylus,
)

__all__ = [
    "DetectionParameters",
    "LandmarkOptions",
    "LandmarkRegistration",
    "MultiPivotCalibration",
    "PhantomRegistration",
    "PivotCalibration",
    "RegistrationOptions",
    "calibrate_pivot",
    "calibrate_pivots",
    "detect_touches",
    "read_stylus_calibration",
    "register_landmarks",
    "register_phantom",
    "stylus_tip_to_stylus",
]
