"""Catheter cross-section tracking (KF / AKF / PF) and centreline reconstruction
through the calibrated chain, validated against CMM points (seed thesis,
chapters 3 and 5, appendix B).

The public names below are imported from their modules on first use, so that
importing :mod:`uscal.shape.registry` (the ``uscal shape`` parser's ``--method``
choices) does not pay for cv2 and scipy. The sweep simulator moved to
:mod:`uscal.simulate.catheter`; its names stay importable from here for one
release, through the old-path module :mod:`uscal.shape.simulate`.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CMMComparison": "cmm",
    "cmm_curve": "cmm",
    "compare": "cmm",
    "hausdorff": "cmm",
    "read_cmm_csv": "cmm",
    "thesis_cmm_points": "cmm",
    "AdaptiveKalmanFilter": "filters",
    "FilterState": "filters",
    "KalmanFilter": "filters",
    "ParticleFilter": "filters",
    "Track": "filters",
    "rts_smooth": "filters",
    "Centreline": "reconstruct",
    "map_to_reference": "reconstruct",
    "read_centreline_csv": "reconstruct",
    "reconstruct": "reconstruct",
    "write_centreline_csv": "reconstruct",
    "SHAPE_FILTERS": "registry",
    "ShapeFilter": "registry",
    "make_tracker": "registry",
    "CrossSection": "segmentation",
    "SegmentationOptions": "segmentation",
    "measure_cross_section": "segmentation",
    "SimulatedSweep": "simulate",
    "SweepTruth": "simulate",
    "ThesisConfiguration": "simulate",
    "simulate_tracked_sweep": "simulate",
    "thesis_configuration": "simulate",
    "thesis_noise": "simulate",
    "ImageTrack": "tracking",
    "track_images": "tracking",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'uscal.shape' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"uscal.shape.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
