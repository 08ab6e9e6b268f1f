"""Checking a calibration against ground truth, an independent capture or known points.

Three ways to judge an ``ImageToProbe`` (DESIGN.md step 6):

- **against a simulated truth** (``uscal.truth/1``): the error of mapped image
  points over the 9 x 9 grid of pixel centres spanning ``0..w-1``, ``0..h-1``
  (mean, 95th percentile, max, mm) — the only true accuracy — plus the
  rotation (deg), translation (mm) and spacing (%) errors of the matrix;
- **on an independent capture** of the phantom: PRE3D (PLUS-compatible) and
  the 2D in-plane reprojection of every wire, with the dots detected as for a
  calibration (:mod:`uscal.calib.nwire.metrics`, :mod:`uscal.calib.nwire.detection`);
- **point reconstruction accuracy** (PRA): image points ``(u, v)`` of a target
  whose position in the Reference frame is known independently (a stylus tip,
  a CMM point), each with its tracked ProbeToReference;
  ``|ProbeToReference @ ImageToProbe @ (u, v, 0, 1) - x_Reference|``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal._validation import as_transform
from uscal.calib.nwire.metrics import SetMetrics, evaluate_set, mapped_point_errors
from uscal.calib.nwire.result_io import image_size_field, tracker_lag_field
from uscal.phantoms.model import PhantomDefinition

__all__ = [
    "TRUTH_SCHEMA",
    "CaptureValidation",
    "GroundTruth",
    "PointsValidation",
    "TruthValidation",
    "phantom_to_reference_error",
    "read_truth_json",
    "read_validation_points",
    "validate_against_truth",
    "validate_on_capture",
    "validate_on_sequence",
    "validate_points",
]

TRUTH_SCHEMA = "uscal.truth/1"
"""Schema tag of a simulator's ground-truth file."""

GRID_POINTS = 9
"""Points per axis of the grid of pixel centres for the mapped-point error."""


def _rotation_of(image_to_probe: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation nearest the (possibly sheared) 3x3 part, spacing removed (polar factor)."""
    c0, c1 = image_to_probe[:3, 0], image_to_probe[:3, 1]
    c0 = c0 / np.linalg.norm(c0)
    c1 = c1 / np.linalg.norm(c1)
    normal = np.cross(c0, c1)
    u, _, vt = np.linalg.svd(np.column_stack([c0, c1, normal / np.linalg.norm(normal)]))
    rot = u @ vt
    if np.linalg.det(rot) < 0:
        u[:, -1] *= -1
        rot = u @ vt
    return rot


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """The content of a ``uscal.truth/1`` file that validation uses.

    Attributes
    ----------
    image_to_probe : (4, 4) ndarray of float
        True ImageToProbe (px -> Probe mm).
    spacing_mm_per_px : (float, float)
    image_size : (int, int)
        ``(w, h)`` px.
    phantom_to_reference : (4, 4) ndarray of float
    tracker_lag_s : float
    wires : tuple of str
        PLUS wire names in pattern order.
    points_px : (N, W, 2) ndarray of float
        True dots per frame (NaN where not visible).
    source : str
    """

    image_to_probe: NDArray[np.float64]
    spacing_mm_per_px: tuple[float, float]
    image_size: tuple[int, int]
    phantom_to_reference: NDArray[np.float64]
    tracker_lag_s: float
    wires: tuple[str, ...]
    points_px: NDArray[np.float64]
    source: str = ""


def phantom_to_reference_error(
    phantom: PhantomDefinition, estimate: ArrayLike, truth: ArrayLike
) -> tuple[float, float]:
    """How far two PhantomToReference transforms disagree over the phantom's volume.

    Parameters
    ----------
    phantom : PhantomDefinition
        Its wires and landmarks span the volume (Phantom frame, mm).
    estimate, truth : (4, 4) array-like
        PhantomToReference (rigid, mm), e.g. a landmark registration and the
        simulated truth (or PLUS's result for the same recording).

    Returns
    -------
    max_mm : float
        Largest distance between the two maps of the eight corners of the box
        holding every wire end and landmark (mm; for a rigid difference the
        largest over the box is reached at a corner).
    rotation_deg : float
        Angle of the rotation ``R_estimate R_truth^T`` (degrees).

    Raises
    ------
    InputError
        A transform is not a finite 4x4 matrix.
    """
    est, tru = as_transform(estimate, "estimate"), as_transform(truth, "truth")
    pts = np.r_[
        [w.front_mm for w in phantom.wires],
        [w.back_mm for w in phantom.wires],
        np.asarray(phantom.landmark_positions_mm, dtype=float).reshape(-1, 3),
    ]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    diff = corners @ (est[:3, :3] - tru[:3, :3]).T + (est[:3, 3] - tru[:3, 3])
    from scipy.spatial.transform import Rotation

    angle_rad = Rotation.from_matrix(est[:3, :3] @ tru[:3, :3].T).magnitude()
    return float(np.linalg.norm(diff, axis=1).max()), math.degrees(float(angle_rad))


def _matrix(data: dict[str, Any], key: str, name: str) -> NDArray[np.float64]:
    """``data[key]`` checked as an ImageToProbe (rotation x spacings) or a rigid transform."""
    from uscal.trackers._rigid import as_image_to_probe, as_rigid_transform

    if key not in data:
        raise InputError(f"{name}: no {key}")
    try:
        if key == "ImageToProbe":
            return as_image_to_probe(data[key], key)
        return as_rigid_transform(data[key], key)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None


def read_truth_json(path: str | os.PathLike[str]) -> GroundTruth:
    """Read a simulator's ground truth (``uscal.truth/1``, DESIGN.md).

    Raises
    ------
    InputError
        Missing or unreadable file, not JSON, wrong schema, or a key missing
        or malformed; the message starts with the file name.
    """
    from uscal._readers import read_json, shown

    name = str(path)
    data = read_json(path, error=InputError)
    if not isinstance(data, dict):
        raise InputError(f"{name}: expected a JSON object, got {type(data).__name__}")
    if data.get("schema") != TRUTH_SCHEMA:
        got = shown(data.get("schema"))
        raise InputError(f"{name}: schema must be {TRUTH_SCHEMA!r}, got {got}")
    image_to_probe = _matrix(data, "ImageToProbe", name)
    phantom_to_reference = _matrix(data, "PhantomToReference", name)
    image_size = image_size_field(data.get("image_size"), name)
    lag = tracker_lag_field(data.get("tracker_lag_s", 0.0), name)
    wires = data.get("wires", [])
    if not isinstance(wires, list) or not all(isinstance(w, str) for w in wires):
        raise InputError(f"{name}: wires must be a list of wire names")
    frames = data.get("points", [])
    if not isinstance(frames, list):
        raise InputError(f"{name}: points must be a list of frames")
    points = np.full((len(frames), len(wires), 2), np.nan)
    for i, frame in enumerate(frames):
        if not isinstance(frame, list) or len(frame) != len(wires):
            raise InputError(f"{name}: points[{i}] must hold one [u, v] or null per wire")
        for k, uv in enumerate(frame):
            if uv is None:
                continue
            if (
                not isinstance(uv, list)
                or len(uv) != 2
                or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in uv)
            ):
                raise InputError(f"{name}: points[{i}][{k}] must be [u, v] (px) or null")
            points[i, k] = uv
    spacing = np.linalg.norm(image_to_probe[:3, :2], axis=0)
    return GroundTruth(
        image_to_probe=image_to_probe,
        spacing_mm_per_px=(float(spacing[0]), float(spacing[1])),
        image_size=image_size,
        phantom_to_reference=phantom_to_reference,
        tracker_lag_s=lag,
        wires=tuple(wires),
        points_px=points,
        source=name,
    )


@dataclass(frozen=True, slots=True)
class TruthValidation:
    """Errors of a calibration against the true ImageToProbe.

    Attributes
    ----------
    mapped_mean_mm, mapped_p95_mm, mapped_max_mm : float
        Distance in the Probe frame between estimated and true images of the
        9 x 9 grid of pixel centres, mm.
    rotation_error_deg : float
        Angle of ``R_est R_true^T`` (rotations with the spacing and any shear
        removed), degrees.
    translation_error_mm : float
        ``|t_est - t_true|`` (the image origin, pixel (0, 0)), mm.
    spacing_error_percent : (float, float)
        ``100 (s_est - s_true) / s_true`` along u and v.
    tracker_lag_error_s : float or None
        Estimated minus true lag, when the result states a lag.
    image_size : (int, int)
    """

    mapped_mean_mm: float
    mapped_p95_mm: float
    mapped_max_mm: float
    rotation_error_deg: float
    translation_error_mm: float
    spacing_error_percent: tuple[float, float]
    tracker_lag_error_s: float | None
    image_size: tuple[int, int]

    def to_dict(self) -> dict[str, Any]:
        """Primitives for JSON."""
        return {
            "mapped_points_mm": {
                "mean": self.mapped_mean_mm,
                "p95": self.mapped_p95_mm,
                "max": self.mapped_max_mm,
                "grid": [GRID_POINTS, GRID_POINTS],
            },
            "rotation_error_deg": self.rotation_error_deg,
            "translation_error_mm": self.translation_error_mm,
            "spacing_error_percent": list(self.spacing_error_percent),
            "tracker_lag_error_s": self.tracker_lag_error_s,
            "image_size": list(self.image_size),
        }


def validate_against_truth(
    image_to_probe: ArrayLike,
    true_image_to_probe: ArrayLike,
    image_size: tuple[int, int],
    *,
    tracker_lag_s: float | None = None,
    true_tracker_lag_s: float = 0.0,
) -> TruthValidation:
    """Compare an ImageToProbe with the true one.

    Parameters
    ----------
    image_to_probe, true_image_to_probe : (4, 4) array_like of float
        Estimated and true ImageToProbe (px -> Probe mm).
    image_size : (int, int)
        ``(w, h)`` px of the images.
    tracker_lag_s, true_tracker_lag_s : float
        Estimated (None: not stated) and true lag, s.

    Returns
    -------
    TruthValidation

    Examples
    --------
    >>> import numpy as np
    >>> true = np.diag([0.1, 0.1, 1.0, 1.0])
    >>> est = true.copy(); est[0, 3] = 0.05
    >>> r = validate_against_truth(est, true, (640, 480))
    >>> round(r.mapped_mean_mm, 6), round(r.translation_error_mm, 6)
    (0.05, 0.05)
    """
    est = np.asarray(image_to_probe, dtype=np.float64)
    true = np.asarray(true_image_to_probe, dtype=np.float64)
    for label, m in (("image_to_probe", est), ("true_image_to_probe", true)):
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise InputError(f"{label} must be a finite (4, 4) matrix, got shape {m.shape}")
    width, height = (int(s) for s in image_size)
    if width < 1 or height < 1:
        raise InputError(f"image_size must be positive, got {image_size}")
    mapped = mapped_point_errors(est, true, (width, height), grid=GRID_POINTS)
    r_rel = _rotation_of(est) @ _rotation_of(true).T
    angle = float(np.degrees(np.arccos(np.clip((np.trace(r_rel) - 1.0) / 2.0, -1.0, 1.0))))
    s_est = np.linalg.norm(est[:3, :2], axis=0)
    s_true = np.linalg.norm(true[:3, :2], axis=0)
    spacing = 100.0 * (s_est - s_true) / s_true
    return TruthValidation(
        mapped_mean_mm=mapped["mean_mm"],
        mapped_p95_mm=mapped["p95_mm"],
        mapped_max_mm=mapped["max_mm"],
        rotation_error_deg=angle,
        translation_error_mm=float(np.linalg.norm(est[:3, 3] - true[:3, 3])),
        spacing_error_percent=(float(spacing[0]), float(spacing[1])),
        tracker_lag_error_s=None if tracker_lag_s is None else tracker_lag_s - true_tracker_lag_s,
        image_size=(width, height),
    )


@dataclass(frozen=True, slots=True)
class CaptureValidation:
    """PRE3D and 2D reprojection of a calibration on an independent capture.

    ``metrics`` covers every segmented frame (``used`` = segmented): there is
    no solver to reject outliers on a validation set.
    """

    metrics: SetMetrics
    status: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """The ``validation`` block of ``uscal.nwire/1`` (without ``used_frames``)."""
        out = self.metrics.to_dict()
        out.pop("used_frames", None)
        out.pop("used", None)
        failures: dict[str, int] = {}
        for s in self.status:
            if s != "ok":
                failures[s] = failures.get(s, 0) + 1
        out["failures"] = failures
        return out


def validate_on_capture(
    image_to_probe: ArrayLike,
    probe_to_reference: ArrayLike,
    pose_valid: ArrayLike,
    points_px: ArrayLike,
    segmented: ArrayLike,
    phantom: PhantomDefinition,
    phantom_to_reference: ArrayLike,
    *,
    status: tuple[str, ...] | None = None,
) -> CaptureValidation:
    """PRE3D and 2D reprojection of ``image_to_probe`` on a capture's detected dots.

    Parameters
    ----------
    image_to_probe : (4, 4) array_like of float
    probe_to_reference : (N, 4, 4) array_like of float
        Per-frame ProbeToReference (at image time + the calibration's lag).
    pose_valid : (N,) array_like of bool
    points_px : (N, 3K, 2) array_like of float
        Detected dots in ``phantom.wire_names`` order, NaN where missing.
    segmented : (N,) array_like of bool
        Frames whose every dot was found.
    phantom : PhantomDefinition
    phantom_to_reference : (4, 4) array_like of float
    status : per-frame detection statuses, for the failure counts.

    Returns
    -------
    CaptureValidation
    """
    from uscal.trackers.se3 import invert

    p2r = np.asarray(probe_to_reference, dtype=np.float64)
    ok = np.asarray(pose_valid, dtype=bool)
    seg = np.asarray(segmented, dtype=bool) & ok
    p2r = np.where(ok[:, None, None], p2r, np.eye(4))
    phantom_to_probe = invert(p2r) @ np.asarray(phantom_to_reference, dtype=np.float64)
    metrics = evaluate_set(image_to_probe, phantom_to_probe, points_px, phantom, segmented=seg)
    if status is None:
        status = tuple("ok" if s else "not segmented" for s in seg)
    return CaptureValidation(metrics=metrics, status=tuple(status))


@dataclass(frozen=True, slots=True)
class PointsValidation:
    """Point reconstruction accuracy: distances of reconstructed to known points (mm)."""

    distances_mm: NDArray[np.float64]
    errors_mm: NDArray[np.float64]

    @property
    def n(self) -> int:
        """Number of points."""
        return len(self.distances_mm)

    def to_dict(self) -> dict[str, Any]:
        """Primitives for JSON: mean, population sd, median, max, RMS, mean error vector."""
        d = self.distances_mm
        return {
            "n": self.n,
            "pra_mm": {
                "mean": float(d.mean()),
                "sd": float(d.std()),
                "median": float(np.median(d)),
                "max": float(d.max()),
                "rms": float(np.sqrt(np.mean(d**2))),
            },
            "mean_error_mm": [float(x) for x in self.errors_mm.mean(axis=0)],
            "distances_mm": [float(x) for x in d],
        }


def validate_points(
    image_to_probe: ArrayLike,
    points_px: ArrayLike,
    probe_to_reference: ArrayLike,
    reference_mm: ArrayLike,
) -> PointsValidation:
    """Point reconstruction accuracy (PRA) of a calibration.

    Parameters
    ----------
    image_to_probe : (4, 4) array_like of float
    points_px : (N, 2) array_like of float
        Image points ``(u, v)`` of the target, px.
    probe_to_reference : (N, 4, 4) array_like of float
        Tracked ProbeToReference of each image.
    reference_mm : (N, 3) array_like of float
        Known target positions in the Reference frame, mm.

    Returns
    -------
    PointsValidation
        Distances ``|ProbeToReference @ ImageToProbe @ (u, v, 0, 1) - x|`` and
        the error vectors (reconstructed minus known), Reference frame, mm.
    """
    m = np.asarray(image_to_probe, dtype=np.float64)
    uv = np.asarray(points_px, dtype=np.float64)
    p2r = np.asarray(probe_to_reference, dtype=np.float64)
    x = np.asarray(reference_mm, dtype=np.float64)
    n = len(uv)
    if uv.shape != (n, 2) or p2r.shape != (n, 4, 4) or x.shape != (n, 3) or n == 0:
        raise InputError(
            "points_px (N, 2), probe_to_reference (N, 4, 4) and reference_mm (N, 3) must "
            f"describe the same N >= 1 points, got {uv.shape}, {p2r.shape}, {x.shape}"
        )
    image = np.column_stack([uv, np.zeros(n), np.ones(n)])
    in_probe = image @ m.T
    reconstructed = np.einsum("nij,nj->ni", p2r, in_probe)[:, :3]
    errors = reconstructed - x
    return PointsValidation(distances_mm=np.linalg.norm(errors, axis=1), errors_mm=errors)


_POSE_MATRIX = tuple(f"m{r}{c}" for r in range(3) for c in range(4))
_POSE_QUATERNION = ("tx_mm", "ty_mm", "tz_mm", "qw", "qx", "qy", "qz")


def read_validation_points(
    path: str | os.PathLike[str],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Read PRA points from a CSV file.

    Columns (header row, any order, extra columns ignored): ``u_px, v_px``
    (image point), ``x_mm, y_mm, z_mm`` (known position in Reference) and the
    image's ProbeToReference either as ``m00 .. m23`` (the first three rows,
    row-major) or as ``tx_mm, ty_mm, tz_mm, qw, qx, qy, qz`` (quaternion wxyz).

    Returns
    -------
    points_px (N, 2), probe_to_reference (N, 4, 4), reference_mm (N, 3)

    Raises
    ------
    InputError
        Missing file or columns, non-numeric or empty values, no rows, or a
        pose that breaks the tracker matrices' rule (:func:`uscal.trackers.se3.project_rigid`:
        a rounding defect up to :data:`~uscal.trackers.se3.GROSS_ROTATION_DEFECT` is
        projected to the nearest rotation, anything else refused); the message
        starts with the file name.
    """
    import pandas as pd

    from uscal._readers import check_regular_file

    name = str(path)
    check_regular_file(path, error=InputError)  # a FIFO or /dev/zero never ends
    try:
        table = pd.read_csv(path, skipinitialspace=True)
    except FileNotFoundError:
        raise InputError(f"{name}: no such file") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(f"{name}: cannot read as CSV ({' '.join(str(exc).split())})") from None
    table.columns = [str(c).strip() for c in table.columns]
    base = ("u_px", "v_px", "x_mm", "y_mm", "z_mm")
    if all(c in table.columns for c in _POSE_MATRIX):
        pose_columns = _POSE_MATRIX
    elif all(c in table.columns for c in _POSE_QUATERNION):
        pose_columns = _POSE_QUATERNION
    else:
        raise InputError(
            f"{name}: needs columns u_px, v_px, x_mm, y_mm, z_mm and a pose as m00..m23 or "
            f"tx_mm, ty_mm, tz_mm, qw, qx, qy, qz; has {', '.join(table.columns)}"
        )
    missing = [c for c in base if c not in table.columns]
    if missing:
        raise InputError(f"{name}: missing column(s) {', '.join(missing)}")
    if len(table) == 0:
        raise InputError(f"{name}: no rows")
    try:
        values = table[list(base) + list(pose_columns)].astype(np.float64).to_numpy()
    except (TypeError, ValueError):
        raise InputError(f"{name}: the point and pose columns must be numbers") from None
    if not np.all(np.isfinite(values)):
        row = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise InputError(f"{name}: row {row + 2} has an empty or non-finite value")
    n = len(values)
    pose = values[:, 5:]
    if pose_columns is _POSE_MATRIX:
        p2r = np.zeros((n, 4, 4))
        p2r[:, :3, :] = pose.reshape(n, 3, 4)
        p2r[:, 3, 3] = 1.0
    else:
        from uscal.trackers.se3 import pose_from_quaternion

        try:
            p2r = pose_from_quaternion(pose[:, 3:], pose[:, :3], order="wxyz")
        except InputError as exc:
            raise InputError(f"{name}: {exc}") from None
    from uscal.trackers.se3 import project_rigid

    p2r, _, ok, reasons = project_rigid(p2r)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise InputError(f"{name}: row {i + 2}: the ProbeToReference is not rigid: {reasons[i]}")
    return values[:, :2], p2r, values[:, 2:5]


def validate_on_sequence(
    image_to_probe: ArrayLike,
    sequence: Any,
    phantom: PhantomDefinition,
    phantom_to_reference: ArrayLike,
    *,
    segmentation: Any = None,
    tracker_lag_s: float = 0.0,
) -> CaptureValidation:
    """Detect the dots of an independent capture and evaluate ``image_to_probe`` on it.

    Parameters
    ----------
    image_to_probe : (4, 4) array_like of float
    sequence : TrackedSequence
        Images and ProbeToReference (or ProbeToTracker + ReferenceToTracker).
    phantom : PhantomDefinition
    phantom_to_reference : (4, 4) array_like of float
    segmentation : SegmentationParameters, optional
        Detection parameters (default: PLUS's).
    tracker_lag_s : float
        The calibration's lag: poses are interpolated at image time + lag.

    Returns
    -------
    CaptureValidation

    Raises
    ------
    InputError
        No images, or no chain from Probe to Reference in the capture.
    """
    from uscal.calib.nwire.calibrate import probe_to_reference_of
    from uscal.calib.nwire.capture_detection import detect_sequence

    if not sequence.has_images:
        raise InputError(f"{sequence.source or 'capture'}: has no images to detect the dots in")
    p2r, valid = probe_to_reference_of(sequence)
    if tracker_lag_s != 0.0:
        from uscal.trackers.interpolate import interpolate_poses

        p2r, valid = interpolate_poses(
            sequence.timestamps_s, p2r, valid, sequence.timestamps_s, lag_s=tracker_lag_s
        )
    fiducials = detect_sequence(sequence.images, phantom, segmentation)
    points = np.array([f.points_px for f in fiducials], dtype=np.float64)
    ok = np.array([bool(f.ok) for f in fiducials]) & np.asarray(sequence.image_valid, dtype=bool)
    status = tuple(
        "ProbeToReference invalid" if f.ok and not v else str(f.status)
        for f, v in zip(fiducials, valid, strict=True)
    )
    return validate_on_capture(
        image_to_probe, p2r, valid, points, ok, phantom, phantom_to_reference, status=status
    )
