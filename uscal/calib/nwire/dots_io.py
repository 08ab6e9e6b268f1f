"""N-wire dots in and out: the ``uscal.dots/1`` JSON, and PLUS's segmentation baseline XML.

``uscal detect -o dots.json`` writes what :func:`uscal.calib.nwire.capture_detection.detect_capture`
found (DESIGN.md, "Other JSON files")::

    {"schema": "uscal.dots/1",
     "capture": "<file>",
     "image_size": [w, h],
     "wires": ["<wire name>", ...],                 # pattern order, PLUS Wire Names verbatim
     "spacing_mm_per_px": [sx, sy],                  # used by the geometric checks
     "spacing": {"kept": "estimated" | "approximate" | "given",
                 "approximate_mm_per_px":, "estimated_mm_per_px": [sx, sy] | null,
                 "estimate_frames": [labelled, tried] | null,
                 "segmented": {"estimated": n | null, "approximate": n | null},
                 "reason": "..."},
     "segmented": M, "frames_total": N,
     "frames": [{"index": i, "timestamp": t, "status": "ok" | "<reason>",
                 "points": {"<wire name>": [u, v], ...},    # px, MF image, as uscal.nwire/1
                 "labelled_by": "geometry" | "image-position" | "geometry+image-position" | null}]}

PLUS's fiducial-segmentation test (``vtkPlusFidSegmentationTest``) writes and
compares against a baseline XML: a ``<TestCase>`` per frame with
``<Input ImageSeqFrameIndex>``, ``<Output SegmentationSuccess
SegmentationQualityInIntensityScore SegmentationPoints>`` (the labelled dots,
x y pairs in wire order, px of the MF image) and ``<FiducialPointCandidates>``
(``<Point id Intensity Positon>``: PLUS spells the attribute so).
:func:`read_plus_segmentation_baseline` reads it.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError

if TYPE_CHECKING:
    from uscal.calib.nwire.capture_detection import CaptureDetection

__all__ = ["SCHEMA", "PlusSegmentationBaseline", "dots_to_dict", "read_plus_segmentation_baseline"]

SCHEMA = "uscal.dots/1"
"""The schema tag of ``uscal detect``'s output."""


def _point_dict(names: tuple[str, ...], points_px: NDArray[np.float64]) -> dict[str, list[float]]:
    return {
        name: [float(points_px[j, 0]), float(points_px[j, 1])]
        for j, name in enumerate(names)
        if np.all(np.isfinite(points_px[j]))
    }


def dots_to_dict(
    detection: CaptureDetection,
    wire_names: tuple[str, ...],
    timestamps_s: ArrayLike,
    *,
    capture: str,
    image_size: tuple[int, int],
    image_valid: ArrayLike | None = None,
) -> dict[str, Any]:
    """The ``uscal.dots/1`` document of a capture's detection (JSON-ready primitives).

    Parameters
    ----------
    detection : CaptureDetection
        From :func:`uscal.calib.nwire.capture_detection.detect_capture`.
    wire_names : tuple of str
        ``phantom.wire_names`` (the order of ``FrameFiducials.points_px``).
    timestamps_s : (N,) array_like of float, s
        Frame timestamps.
    capture : str
        The capture file, as the user named it.
    image_size : (int, int)
        ``(w, h)`` px.
    image_valid : (N,) array_like of bool, optional
        Frames whose image the capture marks invalid get the status "image
        marked invalid" and no points (as in ``uscal.nwire/1``).

    Returns
    -------
    dict

    Raises
    ------
    InputError
        ``timestamps_s`` or ``image_valid`` does not have one entry per frame.
    """
    frames = detection.frames
    times = np.asarray(timestamps_s, dtype=np.float64).reshape(-1)
    valid = (
        np.ones(len(frames), dtype=bool)
        if image_valid is None
        else np.asarray(image_valid, dtype=bool).reshape(-1)
    )
    if len(times) != len(frames) or len(valid) != len(frames):
        raise InputError(
            f"timestamps and validity flags must have one entry per frame ({len(frames)}), "
            f"got {len(times)} and {len(valid)}"
        )
    out_frames = []
    for i, found in enumerate(frames):
        ok = bool(found.ok and valid[i])
        status = found.status if valid[i] else "image marked invalid"
        out_frames.append(
            {
                "index": i,
                "timestamp": float(times[i]),
                "status": status,
                "points": _point_dict(wire_names, found.points_px) if ok else {},
                "labelled_by": found.labelled_by if ok else None,
            }
        )
    return {
        "schema": SCHEMA,
        "capture": capture,
        "image_size": [int(image_size[0]), int(image_size[1])],
        "wires": list(wire_names),
        "spacing_mm_per_px": [float(v) for v in detection.spacing.spacing_mm_per_px],
        "spacing": _spacing_dict(detection),
        "segmented": sum(f["status"] == "ok" for f in out_frames),
        "frames_total": len(out_frames),
        "frames": out_frames,
    }


def _spacing_dict(detection: CaptureDetection) -> dict[str, Any]:
    """The ``spacing`` block: which spacing was kept, the candidates and their counts."""
    choice = detection.spacing
    estimate = choice.estimate
    estimated = None if estimate is None else estimate.spacing_mm_per_px
    return {
        "kept": choice.kept,
        "approximate_mm_per_px": float(choice.approximate_mm_per_px),
        "estimated_mm_per_px": None if estimated is None else [float(v) for v in estimated],
        "estimate_frames": (
            None if estimate is None else [estimate.frames_used, estimate.frames_tried]
        ),
        "segmented": {
            "estimated": choice.segmented_estimated,
            "approximate": choice.segmented_approximate,
        },
        "reason": choice.reason,
    }


@dataclass(frozen=True, slots=True)
class PlusSegmentationBaseline:
    """PLUS's per-frame fiducial segmentation of a capture (its test baseline XML).

    Attributes
    ----------
    sequence_file : str
        ``ImageSeqFileName`` of the test cases (the first one's).
    frame_index : (N,) ndarray of int
        ``ImageSeqFrameIndex`` of each test case, in file order.
    success : (N,) ndarray of bool
        ``SegmentationSuccess``.
    points_px : (N, P, 2) ndarray of float, px
        ``SegmentationPoints`` (x = column, y = row of the MF image, in PLUS's
        wire order); NaN rows for frames that failed.
    quality : (N,) ndarray of float
        ``SegmentationQualityInIntensityScore`` (NaN when absent).
    candidates_px : tuple of (M_i, 2) ndarray of float, px
        ``FiducialPointCandidates`` of each frame, in file order.
    candidate_intensities : tuple of (M_i,) ndarray of float
        Their ``Intensity``.
    source : str
        The file read.
    """

    sequence_file: str
    frame_index: NDArray[np.int64]
    success: NDArray[np.bool_]
    points_px: NDArray[np.float64]
    quality: NDArray[np.float64]
    candidates_px: tuple[NDArray[np.float64], ...] = field(repr=False)
    candidate_intensities: tuple[NDArray[np.float64], ...] = field(repr=False)
    source: str = ""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            for array in value if isinstance(value, tuple) else (value,):
                if isinstance(array, np.ndarray):
                    array.flags.writeable = False

    def points_for(self, n_frames: int) -> NDArray[np.float64]:
        """``points_px`` by capture frame: (n_frames, P, 2), NaN where PLUS failed or has no case.

        Raises
        ------
        InputError
            A test case's frame index is outside ``0..n_frames-1``.
        """
        if len(self.frame_index) and (
            self.frame_index.min() < 0 or self.frame_index.max() >= n_frames
        ):
            raise InputError(
                f"{self.source}: frame indices {self.frame_index.min()}..{self.frame_index.max()} "
                f"do not fit a capture of {n_frames} frames"
            )
        out = np.full((n_frames, self.points_px.shape[1], 2), np.nan)
        out[self.frame_index] = self.points_px
        return out


def _numbers(text: str | None, what: str, source: str) -> NDArray[np.float64]:
    try:
        values = np.array([float(v) for v in (text or "").split()], dtype=np.float64)
    except ValueError:
        raise InputError(f"{source}: {what} {text!r} is not a list of numbers") from None
    if not np.all(np.isfinite(values)):
        raise InputError(f"{source}: {what} {text!r} has non-finite values")
    return values


def _test_case(
    case: ET.Element, source: str
) -> tuple[str, int, bool, NDArray[np.float64], float, NDArray[np.float64], NDArray[np.float64]]:
    """One ``<TestCase>``: file, frame, success, points (P, 2), quality, candidates, intensities."""
    label = f"TestCase {case.get('id', '?')!r}"
    given, output = case.find("Input"), case.find("Output")
    if given is None or output is None:
        raise InputError(f"{source}: {label} has no <Input> or no <Output>")
    index = _numbers(given.get("ImageSeqFrameIndex"), f"{label} ImageSeqFrameIndex", source)
    if index.size != 1 or not float(index[0]).is_integer():
        raise InputError(f"{source}: {label} ImageSeqFrameIndex must be one integer")
    success = output.get("SegmentationSuccess", "0").strip() not in ("0", "", "false", "FALSE")
    points = _numbers(output.get("SegmentationPoints"), f"{label} SegmentationPoints", source)
    if points.size % 2:
        raise InputError(f"{source}: {label} SegmentationPoints has an odd count ({points.size})")
    quality_text = output.get("SegmentationQualityInIntensityScore")
    quality = (
        math.nan if quality_text is None else float(_numbers(quality_text, "quality", source)[0])
    )
    centres, intensities = [], []
    for point in case.iter("Point"):
        # PLUS writes the attribute as "Positon"; accept the correct spelling too
        xy = _numbers(point.get("Positon", point.get("Position")), f"{label} Point", source)
        if xy.size != 2:
            raise InputError(f"{source}: {label} Point position must be x y")
        centres.append(xy)
        intensities.append(float(_numbers(point.get("Intensity", "nan"), "Intensity", source)[0]))
    return (
        given.get("ImageSeqFileName", ""),
        int(index[0]),
        success,
        points.reshape(-1, 2),
        quality,
        np.array(centres, dtype=np.float64).reshape(-1, 2),
        np.array(intensities, dtype=np.float64),
    )


def read_plus_segmentation_baseline(path: str | os.PathLike[str]) -> PlusSegmentationBaseline:
    """Read a PLUS fiducial-segmentation baseline (``*_Segmentation_baseline.xml``).

    Parameters
    ----------
    path : path-like
        The XML file (root ``<TestResults>``, one ``<TestCase>`` per frame).

    Returns
    -------
    PlusSegmentationBaseline

    Raises
    ------
    InputError
        The file is missing or not XML, has no ``<TestCase>``, a number does
        not parse, or the successful frames do not all have the same number of
        points; the message starts with the file name.
    """
    from uscal._readers import read_xml

    source = os.fspath(path)
    root = read_xml(source, error=InputError)
    cases = [_test_case(case, source) for case in root.iter("TestCase")]
    if not cases:
        raise InputError(f"{source}: no <TestCase> element (not a PLUS segmentation baseline)")
    counts = {len(c[3]) for c in cases if c[2]}
    if len(counts) > 1:
        raise InputError(
            f"{source}: successful frames have different numbers of points {sorted(counts)}"
        )
    n_points = counts.pop() if counts else 0
    points = np.full((len(cases), n_points, 2), np.nan)
    for i, case in enumerate(cases):
        if case[2]:
            points[i] = case[3]
    return PlusSegmentationBaseline(
        sequence_file=cases[0][0],
        frame_index=np.array([c[1] for c in cases], dtype=np.int64),
        success=np.array([c[2] for c in cases], dtype=bool),
        points_px=points,
        quality=np.array([c[4] for c in cases], dtype=np.float64),
        candidates_px=tuple(c[5] for c in cases),
        candidate_intensities=tuple(c[6] for c in cases),
        source=source,
    )
