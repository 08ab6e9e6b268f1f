"""Temporal calibration: the tracker-to-video lag, from a water-tank line or N-wire dots
(:mod:`uscal.calib.temporal.lag`; the signals in :mod:`uscal.calib.temporal.signals`).
"""

from uscal.calib.temporal.lag import (
    LagOptions,
    TemporalCalibration,
    estimate_lag,
    lag_from_dict,
    temporal_calibration,
)
from uscal.calib.temporal.report import write_temporal_report

__all__ = [
    "LagOptions",
    "TemporalCalibration",
    "estimate_lag",
    "lag_from_dict",
    "temporal_calibration",
    "write_temporal_report",
]
