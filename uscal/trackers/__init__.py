"""Tracked data in and out: PLUS sequence files, tracker exports, SE(3) maths,
the named transform repository, pose interpolation at image times, calibrated
sequences and ITK transform files for 3D Slicer.

The public names below are imported from their modules on first use, so that
reading a sequence (``uscal info``) does not pay for scipy.
"""

from __future__ import annotations

import importlib
from typing import Any

from uscal.trackers.sequence import TrackedSequence

_EXPORTS = {
    "read_sequence": "io",
    "write_sequence": "io",
    "sequence_kind": "io",
    "SEQUENCE_SUFFIXES": "io",
    "SEQUENCE_FORMATS": "formats",
    "SequenceFormat": "formats",
    "is_tracker_table": "formats",
    "TransformRepository": "repository",
    "frame_transforms": "repository",
    "read_coordinate_definitions": "repository",
    "write_coordinate_definitions": "repository",
    "coordinate_definitions_element": "repository",
    "split_transform_name": "repository",
    "interpolate_poses": "interpolate",
    "frame_transforms_at": "interpolate",
    "sequence_repository": "repository",
    "check_increasing": "interpolate",
    "read_tracker_csv": "tracker_csv",
    "write_slicer_transform": "slicer_transform",
    "read_slicer_transform": "slicer_transform",
    "with_calibration": "calibrated",
    "image_to_reference": "calibrated",
    "MARKER_LAYOUT_MM": "markers",
    "summarize_sequence": "summary",
    "SequenceSummary": "summary",
    "invert": "se3",
    "check_rigid": "se3",
    "project_rigid": "se3",
    "nearest_rigid": "se3",
    "rotation_defect": "se3",
    "as_rigid_transform": "se3",
    "GROSS_ROTATION_DEFECT": "se3",
    "orthonormalize": "se3",
    "average_poses": "se3",
    "pose_from_quaternion": "se3",
    "quaternion_from_pose": "se3",
    "pose_from_euler": "se3",
    "euler_from_pose": "se3",
    "pose_from_rotvec": "se3",
    "rotvec_from_pose": "se3",
}

__all__ = ["TrackedSequence", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'uscal.trackers' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"uscal.trackers.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
