"""Catheter cross-section tracking (KF / AKF / PF) and centreline reconstruction
through the calibrated chain, validated against CMM points (seed thesis,
chapters 3 and 5, appendix B)."""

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
    Track,
    rts_smooth,
)
from uscal.shape.reconstruct import (
    Centreline,
    map_to_reference,
    read_centreline_csv,
    reconstruct,
    write_centreline_csv,
)
from uscal.shape.segmentation import CrossSection, SegmentationOptions, measure_cross_section
from uscal.shape.simulate import (
    SimulatedSweep,
    SweepTruth,
    ThesisConfiguration,
    simulate_tracked_sweep,
    thesis_configuration,
    thesis_noise,
)
from uscal.shape.tracking import ImageTrack, track_images

__all__ = [
    "AdaptiveKalmanFilter",
    "CMMComparison",
    "Centreline",
    "CrossSection",
    "FilterState",
    "ImageTrack",
    "KalmanFilter",
    "ParticleFilter",
    "SegmentationOptions",
    "SimulatedSweep",
    "SweepTruth",
    "ThesisConfiguration",
    "Track",
    "cmm_curve",
    "compare",
    "hausdorff",
    "map_to_reference",
    "measure_cross_section",
    "read_centreline_csv",
    "read_cmm_csv",
    "reconstruct",
    "rts_smooth",
    "simulate_tracked_sweep",
    "thesis_cmm_points",
    "thesis_configuration",
    "thesis_noise",
    "track_images",
    "write_centreline_csv",
]
