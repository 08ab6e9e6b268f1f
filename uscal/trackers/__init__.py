"""Tracked data in and out: PLUS sequence files, tracker exports, SE(3) maths,
the named transform repository, pose interpolation at image times and PLUS
config XML writing (:mod:`uscal.trackers.plus_config`, the one writer every PLUS
XML file of uscal goes through).

Importing this package is cheap: scipy (rotations, interpolation) and pandas
(tracker tables) are imported inside the functions that use them, so reading a
sequence (``uscal info``) pays only for numpy.
"""

from uscal.trackers.calibrated import image_to_reference, with_calibration
from uscal.trackers.formats import SEQUENCE_FORMATS, SequenceFormat, is_tracker_table
from uscal.trackers.interpolate import check_increasing, frame_transforms_at, interpolate_poses
from uscal.trackers.io import SEQUENCE_SUFFIXES, read_sequence, sequence_kind, write_sequence
from uscal.trackers.markers import MARKER_LAYOUT_MM
from uscal.trackers.plus_config import write_plus_xml
from uscal.trackers.repository import (
    TransformRepository,
    coordinate_definitions_element,
    frame_transforms,
    read_coordinate_definitions,
    sequence_repository,
    split_transform_name,
    write_coordinate_definitions,
)
from uscal.trackers.se3 import (
    GROSS_ROTATION_DEFECT,
    as_rigid_transform,
    average_poses,
    check_rigid,
    euler_from_pose,
    invert,
    nearest_rigid,
    orthonormalize,
    pose_from_euler,
    pose_from_quaternion,
    pose_from_rotvec,
    project_rigid,
    quaternion_from_pose,
    rotation_defect,
    rotvec_from_pose,
)
from uscal.trackers.sequence import TrackedSequence
from uscal.trackers.slicer_transform import read_slicer_transform, write_slicer_transform
from uscal.trackers.summary import SequenceSummary, summarize_sequence
from uscal.trackers.tracker_csv import TrackerTableOptions, read_tracker_csv

__all__ = [
    "GROSS_ROTATION_DEFECT",
    "MARKER_LAYOUT_MM",
    "SEQUENCE_FORMATS",
    "SEQUENCE_SUFFIXES",
    "SequenceFormat",
    "SequenceSummary",
    "TrackedSequence",
    "TrackerTableOptions",
    "TransformRepository",
    "as_rigid_transform",
    "average_poses",
    "check_increasing",
    "check_rigid",
    "coordinate_definitions_element",
    "euler_from_pose",
    "frame_transforms",
    "frame_transforms_at",
    "image_to_reference",
    "interpolate_poses",
    "invert",
    "is_tracker_table",
    "nearest_rigid",
    "orthonormalize",
    "pose_from_euler",
    "pose_from_quaternion",
    "pose_from_rotvec",
    "project_rigid",
    "quaternion_from_pose",
    "read_coordinate_definitions",
    "read_sequence",
    "read_slicer_transform",
    "read_tracker_csv",
    "rotation_defect",
    "rotvec_from_pose",
    "sequence_kind",
    "sequence_repository",
    "split_transform_name",
    "summarize_sequence",
    "with_calibration",
    "write_coordinate_definitions",
    "write_plus_xml",
    "write_sequence",
    "write_slicer_transform",
]
