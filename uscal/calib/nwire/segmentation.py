"""PLUS's segmentation parameters (the ``Segmentation`` element of a device-set config)
and their defaults, as used by :mod:`uscal.calib.nwire.detection`.
"""

from __future__ import annotations

import logging
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from uscal._errors import ConfigError, InputError

log = logging.getLogger(__name__)

LABELLINGS = ("geometry", "image-position")
"""How the lines of a frame are assigned to the phantom\'s patterns (DESIGN.md)."""

__all__ = [
    "SegmentationParameters",
    "segmentation_parameters_from_config",
    "segmentation_parameters_from_element",
]


@dataclass(frozen=True, slots=True)
class SegmentationParameters:
    """Parameters of N-fiducial detection: PLUS ``<Segmentation>`` attributes plus uscal's own.

    The first fields carry PLUS's attribute names in snake case and PLUS's
    defaults (``PlusFidSegmentation.cxx``); lengths are in mm and converted to
    pixels with ``approximate_spacing_mm_per_pixel``.

    Attributes
    ----------
    approximate_spacing_mm_per_pixel : float
        ApproximateSpacingMmPerPixel: converts every mm parameter to pixels.
    morphological_opening_circle_radius_mm : float
        MorphologicalOpeningCircleRadiusMm: radius of the speckle-removing disk.
    morphological_opening_bar_size_mm : float
        MorphologicalOpeningBarSizeMm: half length of the line top-hats; a
        bright structure longer than twice this in some direction is removed.
    clip_rectangle_origin_px : (int, int)
        ClipRectangleOrigin: top-left pixel (x, y) of the region of interest.
    clip_rectangle_size_px : (int, int) or None
        ClipRectangleSize: its width and height; None (the default) = up to
        the image border, whatever the image size. The region is clipped to the image.
    max_line_pair_distance_error_percent : float
        MaxLinePairDistanceErrorPercent: slack p on the distance of two lines,
        allowed in [d_min (1 - p), d_max (1 + p)] with d_min, d_max the smallest
        and largest distance between pattern planes.
    angle_tolerance_degrees : float
        AngleToleranceDegrees: lines whose directions differ by less are parallel.
    max_angle_difference_degrees : float
        MaxAngleDifferenceDegrees: read and kept, unused (as in PLUS).
    min_theta_degrees, max_theta_degrees : float
        MinThetaDegrees, MaxThetaDegrees: allowed angle of a line,
        ``atan2(dy, dx)`` modulo 180 deg.
    max_line_shift_mm : float
        MaxLineShiftMm: largest shift of two lines' midpoints along the lines.
    threshold_image_percent : float
        ThresholdImagePercent: after the morphology, pixels below
        ``min + round((max - min) p / 100)`` are dropped.
    collinear_points_max_distance_from_line_mm : float
        CollinearPointsMaxDistanceFromLineMm: largest distance of the middle
        dot from the line through the end dots.
    use_original_image_intensity_for_dot_intensity_score : bool
        UseOriginalImageIntensityForDotIntensityScore: score dots by the raw
        intensity within 3 px of the centroid instead of the processed one.
    number_of_maximum_fiducial_point_candidates : int
        NumberOfMaximumFiducialPointCandidates: only the strongest dots are kept.
    labelling : {"geometry", "image-position"}
        uscal: label wires from the phantom geometry (default) or by PLUS's
        image-position rule (lines by midpoint y, dots by x descending).
    max_labelling_score_mm : float
        uscal: the best labelling must put the dots within this RMS distance
        (mm) of their wires.
    min_labelling_margin_ratio : float
        uscal: the second-best labelling must score at least this many times
        worse than the best, else the frame is "ambiguous labelling".
    retry_circle_radius_factor : float
        uscal: when the dots found with the disk opening do not give a set of
        lines, the frame is tried again with the disk radius times this factor
        (the disk can erase a small wire echo); 1 disables the retry. The status
        of a frame that fails both times is that of the first try.
    spacing_mm_per_px : (float, float) or None
        uscal: the pixel spacing ``(sx, sy)`` along x (columns) and y (rows),
        mm/px, with which the geometric checks (line lengths, distances,
        collinearity, plane spacing) are done in mm: a distance ``(du, dv)`` px
        is ``sqrt((sx du)^2 + (sy dv)^2)`` mm. None (the default) = the
        approximate spacing on both axes, as PLUS; :func:`detect_sequence`
        then estimates it from the images (:func:`estimate_pixel_spacing`).
        When it is given, a labelling whose fitted spacing is off it by more
        than 15 % is rejected. The morphology always uses the approximate
        spacing (PLUS's kernel sizes).
    """

    approximate_spacing_mm_per_pixel: float = 0.078
    morphological_opening_circle_radius_mm: float = 0.27
    morphological_opening_bar_size_mm: float = 2.0
    clip_rectangle_origin_px: tuple[int, int] = (0, 0)
    clip_rectangle_size_px: tuple[int, int] | None = None
    max_line_pair_distance_error_percent: float = 10.0
    angle_tolerance_degrees: float = 10.0
    max_angle_difference_degrees: float = 10.0
    min_theta_degrees: float = -70.0
    max_theta_degrees: float = 70.0
    max_line_shift_mm: float = 10.0
    threshold_image_percent: float = 10.0
    collinear_points_max_distance_from_line_mm: float = 0.6
    use_original_image_intensity_for_dot_intensity_score: bool = False
    number_of_maximum_fiducial_point_candidates: int = 20
    labelling: Literal["geometry", "image-position"] = "geometry"
    max_labelling_score_mm: float = 1.0
    min_labelling_margin_ratio: float = 2.0
    retry_circle_radius_factor: float = 0.5
    spacing_mm_per_px: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        problem = self._problem()
        if problem:
            raise InputError(f"segmentation parameters: {problem}")

    def _problem(self) -> str:
        """The first invalid value, described, or ""."""
        positive = (
            "approximate_spacing_mm_per_pixel",
            "collinear_points_max_distance_from_line_mm",
            "angle_tolerance_degrees",
            "max_labelling_score_mm",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                return f"{name} must be a positive number, got {value!r}"
        non_negative = (
            "morphological_opening_circle_radius_mm",
            "morphological_opening_bar_size_mm",
            "max_line_pair_distance_error_percent",
            "max_line_shift_mm",
            "threshold_image_percent",
        )
        for name in non_negative:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                return f"{name} must be a number >= 0, got {value!r}"
        if not self.threshold_image_percent <= 100:
            return f"threshold_image_percent must be <= 100, got {self.threshold_image_percent!r}"
        if not self.min_theta_degrees < self.max_theta_degrees:
            return (
                f"min_theta_degrees ({self.min_theta_degrees!r}) must be below "
                f"max_theta_degrees ({self.max_theta_degrees!r})"
            )
        if self.number_of_maximum_fiducial_point_candidates < 3:
            return (
                "number_of_maximum_fiducial_point_candidates must be >= 3, got "
                f"{self.number_of_maximum_fiducial_point_candidates!r}"
            )
        if len(self.clip_rectangle_origin_px) != 2:
            return f"clip_rectangle_origin_px must be (x, y), got {self.clip_rectangle_origin_px!r}"
        size = self.clip_rectangle_size_px
        if size is not None and (len(size) != 2 or min(size) <= 0):
            return f"clip_rectangle_size_px must be (width, height) > 0 or None, got {size!r}"
        if self.labelling not in LABELLINGS:
            return f"labelling must be one of {', '.join(LABELLINGS)}; got {self.labelling!r}"
        if not 0 <= self.retry_circle_radius_factor <= 1:
            return (
                "retry_circle_radius_factor must be in [0, 1], got "
                f"{self.retry_circle_radius_factor!r}"
            )
        spacing = self.spacing_mm_per_px
        if spacing is not None and (
            len(spacing) != 2 or not all(math.isfinite(v) and v > 0 for v in spacing)
        ):
            return f"spacing_mm_per_px must be (sx, sy) > 0 or None, got {spacing!r}"
        if not self.min_labelling_margin_ratio >= 1:
            return (
                f"min_labelling_margin_ratio must be >= 1, got {self.min_labelling_margin_ratio!r}"
            )
        return ""


# PLUS attribute name -> (field name, parser)
def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def _parse_int(text: str) -> int:
    value = float(text)
    if not value.is_integer():
        raise ValueError(text)
    return int(value)


def _parse_pair(text: str) -> tuple[int, int]:
    parts = text.split()
    if len(parts) != 2:
        raise ValueError(text)
    return (_parse_int(parts[0]), _parse_int(parts[1]))


def _parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("true", "1", "yes", "on"):
        return True
    if lowered in ("false", "0", "no", "off"):
        return False
    raise ValueError(text)


_PLUS_ATTRIBUTES: dict[str, tuple[str, Callable[[str], object], str]] = {
    "ApproximateSpacingMmPerPixel": ("approximate_spacing_mm_per_pixel", _parse_float, "a number"),
    "MorphologicalOpeningCircleRadiusMm": (
        "morphological_opening_circle_radius_mm",
        _parse_float,
        "a number",
    ),
    "MorphologicalOpeningBarSizeMm": (
        "morphological_opening_bar_size_mm",
        _parse_float,
        "a number",
    ),
    "ClipRectangleOrigin": ("clip_rectangle_origin_px", _parse_pair, "two integers"),
    "ClipRectangleSize": ("clip_rectangle_size_px", _parse_pair, "two integers"),
    "MaxLinePairDistanceErrorPercent": (
        "max_line_pair_distance_error_percent",
        _parse_float,
        "a number",
    ),
    "AngleToleranceDegrees": ("angle_tolerance_degrees", _parse_float, "a number"),
    "MaxAngleDifferenceDegrees": ("max_angle_difference_degrees", _parse_float, "a number"),
    "MinThetaDegrees": ("min_theta_degrees", _parse_float, "a number"),
    "MaxThetaDegrees": ("max_theta_degrees", _parse_float, "a number"),
    "MaxLineShiftMm": ("max_line_shift_mm", _parse_float, "a number"),
    "ThresholdImagePercent": ("threshold_image_percent", _parse_float, "a number"),
    "CollinearPointsMaxDistanceFromLineMm": (
        "collinear_points_max_distance_from_line_mm",
        _parse_float,
        "a number",
    ),
    "UseOriginalImageIntensityForDotIntensityScore": (
        "use_original_image_intensity_for_dot_intensity_score",
        _parse_bool,
        "TRUE or FALSE",
    ),
    "NumberOfMaximumFiducialPointCandidates": (
        "number_of_maximum_fiducial_point_candidates",
        _parse_int,
        "an integer",
    ),
}


def segmentation_parameters_from_element(
    element: ET.Element | None, *, source: str = "config"
) -> SegmentationParameters:
    """Parameters from a PLUS ``<Segmentation>`` element; missing attributes take PLUS's defaults.

    Parameters
    ----------
    element : xml.etree.ElementTree.Element or None
        The ``<Segmentation>`` element; None gives the defaults.
    source : str
        Name of the file it came from, for messages.

    Returns
    -------
    SegmentationParameters

    Raises
    ------
    ConfigError
        An attribute is not a number (or not TRUE/FALSE, or not two integers),
        or a value is out of range; the message starts with ``source``.

    Notes
    -----
    A ClipRectangleSize of ``0 0`` means no clipping (the whole image), so do
    a missing ClipRectangleOrigin/Size. Unknown attributes are ignored.
    """
    if element is None:
        return SegmentationParameters()
    values: dict[str, object] = {}
    for attribute, (name, parse, expected) in _PLUS_ATTRIBUTES.items():
        text = element.get(attribute)
        if text is None:
            continue
        try:
            values[name] = parse(text)
        except ValueError:
            raise ConfigError(
                f"{source}: Segmentation attribute {attribute}={text!r} is not {expected}"
            ) from None
    if values.get("clip_rectangle_size_px") == (0, 0):
        values["clip_rectangle_size_px"] = None
    try:
        return SegmentationParameters(**values)  # type: ignore[arg-type]
    except InputError as exc:
        problem = str(exc).removeprefix("segmentation parameters: ")
        raise ConfigError(f"{source}: Segmentation: {problem}") from None


def segmentation_parameters_from_config(path: str | os.PathLike[str]) -> SegmentationParameters:
    """Read the ``<Segmentation>`` element of a PLUS device-set config.

    Parameters
    ----------
    path : path-like
        A PLUS device-set XML file (or any XML file with a ``<Segmentation>``
        element somewhere in it).

    Returns
    -------
    SegmentationParameters
        PLUS's attributes as found, PLUS's defaults for missing ones (all of
        them when the file has no ``<Segmentation>`` element). The region of
        interest defaults to the whole image.

    Raises
    ------
    ConfigError
        The file cannot be read or parsed, or an attribute is not a number;
        the message starts with the file name.
    """
    from uscal._readers import read_xml

    source = os.fspath(path)
    root = read_xml(source, error=ConfigError)
    element = root if root.tag == "Segmentation" else root.find(".//Segmentation")
    if element is None:
        log.info("%s: no <Segmentation> element, using the default parameters", source)
    return segmentation_parameters_from_element(element, source=source)
