"""Catheter cross-section tracking (KF / AKF / PF) and centreline reconstruction
through the calibrated chain, validated against CMM points (seed thesis,
chapters 3 and 5, appendix B).

The sweep simulator is :mod:`uscal.simulate.catheter`.
"""

from uscal.shape.cmm import (
    CMMComparison,
    cmm_curve,
    compare,
    hausdorff,
    read_cmm_csv,
    thesis_cmm_points,
)
from uscal.shape.filters import (
    AdaptiveKalmanFilter,
    FilterState,
    KalmanFilter,
    ParticleFilter,
    ParticleFilterOptions,
    Track,
    rts_smooth,
)
from uscal.shape.options import ShapeOptions
from uscal.shape.reconstruct import (
    Centreline,
    map_to_reference,
    read_centreline_csv,
    reconstruct,
    write_centreline_csv,
)
from uscal.shape.registry import SHAPE_FILTERS, ShapeFilter, make_tracker
from uscal.shape.segmentation import CrossSection, SegmentationOptions, measure_cross_section
from uscal.shape.tracking import ImageTrack, track_images

__all__ = [
    "SHAPE_FILTERS",
    "AdaptiveKalmanFilter",
    "CMMComparison",
    "Centreline",
    "CrossSection",
    "FilterState",
    "ImageTrack",
    "KalmanFilter",
    "ParticleFilter",
    "ParticleFilterOptions",
    "SegmentationOptions",
    "ShapeFilter",
    "ShapeOptions",
    "Track",
    "cmm_curve",
    "compare",
    "hausdorff",
    "make_tracker",
    "map_to_reference",
    "measure_cross_section",
    "read_centreline_csv",
    "read_cmm_csv",
    "reconstruct",
    "rts_smooth",
    "thesis_cmm_points",
    "track_images",
    "write_centreline_csv",
]
