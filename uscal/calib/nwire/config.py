"""What ``uscal nwire --config`` reads from a PLUS device-set configuration.

Only three things (DESIGN.md, "Interfaces"): the ``<PhantomDefinition>``,
the ``Phantom`` -> ``Reference`` transform of ``<CoordinateDefinitions>``
(with its ``Error``) and the ``<Segmentation>`` element (attributes missing
there take PLUS's defaults). Everything else in the file is ignored, but the
whole ``<CoordinateDefinitions>`` is kept so that the PLUS export can write
it back with the new ImageToProbe.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import ConfigError, InputError, NoTransformPathError
from uscal.phantoms.model import PhantomDefinition
from uscal.trackers._rigid import as_rigid_transform

if TYPE_CHECKING:
    from uscal.trackers.repository import TransformRepository

__all__ = [
    "CalibrationConfig",
    "DetectionConfig",
    "check_segmentation_ranges",
    "read_calibration_config",
    "read_detection_config",
    "stored_transform",
]

# PLUS attribute -> (field of SegmentationParameters, lowest, highest value accepted).
# The ranges hold every real PLUS config with room to spare (PLUS's defaults are
# 0.078 mm/px, 0.27 mm, 2 mm, 10 %, 10 deg, -70/70 deg, 10 mm, 10 %, 0.6 mm, 20);
# beyond them a value is a typo, and some would make the detection allocate
# or loop without end (a 1e9 mm opening disk).
_SEGMENTATION_RANGES: dict[str, tuple[str, float, float]] = {
    "ApproximateSpacingMmPerPixel": ("approximate_spacing_mm_per_pixel", 0.001, 10.0),
    "MorphologicalOpeningCircleRadiusMm": ("morphological_opening_circle_radius_mm", 0.0, 20.0),
    "MorphologicalOpeningBarSizeMm": ("morphological_opening_bar_size_mm", 0.0, 100.0),
    "MaxLinePairDistanceErrorPercent": ("max_line_pair_distance_error_percent", 0.0, 100.0),
    "AngleToleranceDegrees": ("angle_tolerance_degrees", 0.0, 90.0),
    "MaxAngleDifferenceDegrees": ("max_angle_difference_degrees", -180.0, 180.0),
    "MinThetaDegrees": ("min_theta_degrees", -180.0, 180.0),
    "MaxThetaDegrees": ("max_theta_degrees", -180.0, 180.0),
    "MaxLineShiftMm": ("max_line_shift_mm", 0.0, 1000.0),
    "ThresholdImagePercent": ("threshold_image_percent", 0.0, 100.0),
    "CollinearPointsMaxDistanceFromLineMm": (
        "collinear_points_max_distance_from_line_mm",
        0.0,
        100.0,
    ),
    "NumberOfMaximumFiducialPointCandidates": (
        "number_of_maximum_fiducial_point_candidates",
        3,
        100,
    ),
}

MAX_OPENING_DISK_RADIUS_PX = 32
"""Largest opening disk, px (PLUS's default is 3.5 px; the opening's cost grows as r^2)."""

MAX_OPENING_BAR_HALF_LENGTH_PX = 500
"""Largest half length of the line top-hats, px (PLUS's default is 26 px)."""


@dataclass(frozen=True, slots=True)
class CalibrationConfig:
    """The parts of a PLUS config an N-wire calibration needs.

    Attributes
    ----------
    phantom : PhantomDefinition
        N-wire patterns and landmarks, Phantom frame, mm.
    phantom_to_reference : (4, 4) ndarray of float
        PhantomToReference (rigid, mm).
    phantom_to_reference_error_mm : float or None
        Its PLUS ``Error`` attribute (mean landmark residual), when given.
    segmentation : SegmentationParameters
        From ``<Segmentation>`` (PLUS defaults for missing attributes).
    coordinate_definitions : TransformRepository
        All transforms of ``<CoordinateDefinitions>`` (for the PLUS export).
    source : str
        The config file.
    """

    phantom: PhantomDefinition
    phantom_to_reference: NDArray[np.float64]
    phantom_to_reference_error_mm: float | None
    segmentation: Any
    coordinate_definitions: Any = field(repr=False)
    source: str = ""


@dataclass(frozen=True, slots=True)
class DetectionConfig:
    """The parts of a PLUS config that N-fiducial detection needs.

    Attributes
    ----------
    phantom : PhantomDefinition
        N-wire patterns, Phantom frame, mm.
    segmentation : SegmentationParameters
        From ``<Segmentation>`` (PLUS defaults for missing attributes).
    source : str
        The config file.
    """

    phantom: PhantomDefinition
    segmentation: Any
    source: str = ""


def read_detection_config(path: str | os.PathLike[str]) -> DetectionConfig:
    """Read the phantom and the segmentation parameters of a PLUS config; no transform needed.

    Parameters
    ----------
    path : PLUS device-set XML (``PlusDeviceSet_*.xml``).

    Returns
    -------
    DetectionConfig

    Raises
    ------
    ConfigError
        The file is missing or not XML, has no ``<PhantomDefinition>``, or has
        bad segmentation values; the message starts with the file name.
    PhantomGeometryError
        The phantom breaks PLUS's geometry rules.
    """
    from uscal.calib.nwire.segmentation import segmentation_parameters_from_config
    from uscal.phantoms.plus_xml import read_phantom_definition

    source = Path(path)
    if not source.is_file():
        raise ConfigError(f"{source}: no such file")
    phantom = read_phantom_definition(source)
    return DetectionConfig(
        phantom=phantom,
        segmentation=check_segmentation_ranges(segmentation_parameters_from_config(source), source),
        source=str(source),
    )


def stored_transform(
    repo: TransformRepository, from_frame: str, to_frame: str, source: object, *, hint: str = ""
) -> tuple[NDArray[np.float64], float | None]:
    """``<from>To<to>`` of a config's ``<CoordinateDefinitions>`` and its ``Error`` attribute.

    Parameters
    ----------
    repo : the config's transforms (:func:`read_coordinate_definitions`).
    from_frame, to_frame : PLUS frame names; the transform may be stored either way round.
    source : the config file, for the message.
    hint : appended to the message when the transform is missing.

    Returns
    -------
    matrix : (4, 4) ndarray of float, ``p_to = matrix @ p_from``
    error : the stored transform's ``Error`` (mm), or None

    Raises
    ------
    ConfigError
        No chain of stored transforms connects the two frames (the message lists
        the transforms the config has).
    """
    try:
        matrix, _ = repo.get_transform(f"{from_frame}To{to_frame}")
    except NoTransformPathError:
        have = ", ".join(rec.name for rec in repo) or "none"
        raise ConfigError(
            f"{source}: <CoordinateDefinitions> has no {from_frame} -> {to_frame} transform "
            f"(it has: {have}){hint}"
        ) from None
    error = None
    for name in (f"{from_frame}To{to_frame}", f"{to_frame}To{from_frame}"):
        try:
            error = repo.record(name).error
            break
        except NoTransformPathError:
            continue
    return np.asarray(matrix, dtype=np.float64), error


def read_calibration_config(path: str | os.PathLike[str]) -> CalibrationConfig:
    """Read phantom, PhantomToReference and segmentation from a PLUS config.

    Parameters
    ----------
    path : PLUS device-set XML (``PlusDeviceSet_*.xml``).

    Returns
    -------
    CalibrationConfig

    Raises
    ------
    ConfigError
        The file is missing or not XML, has no ``<PhantomDefinition>``, no
        ``<CoordinateDefinitions>`` or no Phantom -> Reference transform (the
        message lists the transforms it has), a PhantomToReference that is not
        rigid (a scale, shear, reflection or zero matrix; the tracker matrices'
        tolerance rule), or bad segmentation values; the message starts with
        the file name.
    PhantomGeometryError
        The phantom breaks PLUS's geometry rules.
    """
    from uscal.trackers.repository import read_coordinate_definitions

    detection = read_detection_config(path)
    source = Path(path)
    try:
        repo = read_coordinate_definitions(source)
    except ConfigError as exc:
        if "no <CoordinateDefinitions>" in str(exc):
            raise ConfigError(
                f"{source}: no <CoordinateDefinitions> element, so no PhantomToReference "
                f"(register the phantom first, e.g. uscal register-phantom)"
            ) from None
        raise
    matrix, error = stored_transform(
        repo, "Phantom", "Reference", source, hint="; register the phantom first"
    )
    try:  # the chain may pass through several stored transforms: check the product too
        matrix = as_rigid_transform(matrix, "PhantomToReference")
    except InputError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return CalibrationConfig(
        phantom=detection.phantom,
        phantom_to_reference=matrix,
        phantom_to_reference_error_mm=error,
        segmentation=detection.segmentation,
        coordinate_definitions=repo,
        source=str(source),
    )


def check_segmentation_ranges(segmentation: Any, source: str | os.PathLike[str]) -> Any:
    """Return ``segmentation`` or raise ConfigError for a value outside its range.

    Parameters
    ----------
    segmentation : SegmentationParameters
        As parsed from ``<Segmentation>`` (each value already finite and signed right).
    source : the config file, for the message.

    Raises
    ------
    ConfigError
        A value outside :data:`_SEGMENTATION_RANGES`, or an opening kernel larger
        than :data:`MAX_OPENING_DISK_RADIUS_PX` / :data:`MAX_OPENING_BAR_HALF_LENGTH_PX`
        once converted with ApproximateSpacingMmPerPixel; the message names the attribute.
    """
    for attribute, (name, low, high) in _SEGMENTATION_RANGES.items():
        value = getattr(segmentation, name)
        if not low <= value <= high:
            raise ConfigError(
                f"{source}: Segmentation {attribute}={value:g} is out of range ({low:g}..{high:g})"
            )
    spacing = segmentation.approximate_spacing_mm_per_pixel
    kernels = (
        (
            "MorphologicalOpeningCircleRadiusMm",
            "morphological_opening_circle_radius_mm",
            MAX_OPENING_DISK_RADIUS_PX,
        ),
        (
            "MorphologicalOpeningBarSizeMm",
            "morphological_opening_bar_size_mm",
            MAX_OPENING_BAR_HALF_LENGTH_PX,
        ),
    )
    for attribute, name, most_px in kernels:
        value_mm = getattr(segmentation, name)
        if value_mm / spacing > most_px:
            raise ConfigError(
                f"{source}: Segmentation {attribute}={value_mm:g} is {value_mm / spacing:.0f} px "
                f"at ApproximateSpacingMmPerPixel={spacing:g}; at most {most_px} px"
            )
    return segmentation
