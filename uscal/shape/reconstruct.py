"""The catheter's 3D centreline: tracked image centres through the calibrated chain.

Each tracked centre ``(u, v)`` of frame k is mapped into Reference with

    p_Reference = ProbeToReference_k @ ImageToProbe @ (u, v, 0, 1)      (thesis eq. 5.2)

where ``ProbeToReference_k`` is the tracker pose at the frame's time plus the
calibration's ``tracker_lag_s`` (DESIGN.md: the pose that belongs to an image
taken at t is the tracker pose at t + lag), derived through the transform
repository (``inv(ReferenceToTracker) @ ProbeToTracker``).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal._files import atomic_output
from uscal._options import with_fields
from uscal.calib.nwire.result_io import CalibrationChain
from uscal.shape.options import ShapeOptions
from uscal.shape.registry import ShapeFilterName
from uscal.shape.segmentation import SegmentationOptions
from uscal.shape.tracking import ImageTrack, describe_frames, track_images
from uscal.trackers.sequence import TrackedSequence

log = logging.getLogger(__name__)

CSV_COLUMNS = ("frame", "timestamp_s", "u_px", "v_px", "x_mm", "y_mm", "z_mm", "status")
"""Columns of ``uscal shape -o centreline.csv`` (DESIGN.md)."""


@dataclass(frozen=True, slots=True)
class Centreline:
    """A reconstructed catheter centreline, one row per frame of the sweep.

    Attributes
    ----------
    timestamps_s : (N,) ndarray of float, s
        Image timestamps.
    points_px : (N, 2) ndarray of float, px
        Tracked centre ``(u, v)`` in the Image frame; NaN where lost.
    points_mm : (N, 3) ndarray of float, mm
        The centre in Reference; NaN where lost or without a valid pose.
    covariances_mm2 : (N, 3, 3) ndarray of float, mm^2
        Covariance of ``points_mm``: the tracker's posterior covariance of ``(u, v)``
        through the chain (``J Sigma_uv J^T`` with ``J`` the first two columns of
        ImageToReference, in-plane), plus — when the calibration file carries an
        uncertainty block — the calibration's parameter covariance mapped to the
        point (``uscal.calib.covariance.image_point_jacobian``) and rotated into
        Reference. The calibration's share is the same error in every frame
        (systematic), so it does not average out along the centreline. The
        tracker's own pose error is not included. NaN where lost.
    status : (N,) ndarray of str
        "measured", "bridged" or "lost".
    image_to_reference : (N, 4, 4) ndarray of float
        ``ProbeToReference_k @ ImageToProbe`` per frame (NaN where the pose is invalid).
    method : str
        The tracker ("kf", "akf", "pf", "+rts" when smoothed).
    image_track : ImageTrack
        The 2D track (priors, raw measurements, runs).
    notes : tuple of str
        What happened on the way (poses missing, lag applied...).
    """

    timestamps_s: NDArray[np.float64]
    points_px: NDArray[np.float64]
    points_mm: NDArray[np.float64]
    covariances_mm2: NDArray[np.float64]
    status: NDArray[np.str_]
    image_to_reference: NDArray[np.float64]
    method: str
    image_track: ImageTrack
    notes: tuple[str, ...] = field(default=())

    @property
    def n_frames(self) -> int:
        return len(self.status)

    @property
    def valid(self) -> NDArray[np.bool_]:
        """(N,) frames with a 3D point (not lost)."""
        return np.all(np.isfinite(self.points_mm), axis=1)

    def counts(self) -> dict[str, int]:
        """Number of frames per status."""
        return {s: int(np.sum(self.status == s)) for s in ("measured", "bridged", "lost")}


def map_to_reference(
    points_px: ArrayLike, image_to_reference: ArrayLike
) -> NDArray[np.float64]:
    """Map per-frame image points ``(u, v)`` through per-frame ``ImageToReference``.

    Parameters
    ----------
    points_px : (N, 2) array_like of float, px
    image_to_reference : (N, 4, 4) array_like of float

    Returns
    -------
    (N, 3) ndarray of float, mm in Reference (thesis eq. 5.2)
    """
    p = np.asarray(points_px, dtype=np.float64)
    t = np.asarray(image_to_reference, dtype=np.float64)
    return np.einsum("nij,nj->ni", t[:, :3, :2], p) + t[:, :3, 3]


def reconstruct(
    sequence: TrackedSequence,
    calibration: CalibrationChain,
    method: ShapeFilterName | None = None,
    options: ShapeOptions | None = None,
    *,
    static: Any = None,
    show_progress: bool | None = None,
    **fields: Any,
) -> Centreline:
    """Reconstruct the catheter's centreline in Reference from a tracked transverse sweep.

    Parameters
    ----------
    sequence : TrackedSequence
        The sweep: images (N, H, W) and the transforms that give ``ProbeToReference``
        (``ProbeToTracker`` + ``ReferenceToTracker``, or ``ProbeToReference`` itself).
    calibration : CalibrationChain
        ``ImageToProbe`` (+ ``image_size``, ``tracker_lag_s``), from
        :func:`uscal.calib.nwire.result_io.read_calibration_json`.
    method : str, optional
        A tracker of :data:`uscal.shape.registry.SHAPE_FILTERS` ("kf", "akf" or
        "pf"): shorthand for ``options.method`` (default "akf").
    options : ShapeOptions, optional
        Tracker, segmentation, bridging and refusal (:class:`~uscal.shape.options.ShapeOptions`).
    static : TransformRepository, optional
        Constant transforms to complete the chain to Reference.
    show_progress : bool, optional
        Progress bar (default: on a TTY).
    **fields
        Fields of :class:`~uscal.shape.options.ShapeOptions` that replace those of ``options``.

    Returns
    -------
    Centreline

    Raises
    ------
    InputError
        No images, image size different from the calibration's, bad options.
    DegenerateDataError
        The catheter is not found, or lost in more than ``max_lost_fraction`` of
        the frames (the message lists them).
    NoTransformPathError
        The sequence has no transforms leading to ProbeToReference.
    """
    opts = with_fields(options, ShapeOptions, fields)
    if method is not None:
        opts = dataclasses.replace(opts, method=method)
    name = sequence.source or "sweep"
    if sequence.images is None:
        raise InputError(f"{name}: the sequence has no images (tracker-only)")
    n = sequence.n_frames
    if n == 0:
        raise InputError(f"{name}: the sequence has no frames")
    if not 0.0 <= opts.max_lost_fraction <= 1.0:
        raise InputError(f"max_lost_fraction must be in [0, 1], got {opts.max_lost_fraction}")
    calibration.check_image_size(sequence.image_size, what=f"the images of {name}")
    notes: list[str] = []
    times = np.asarray(sequence.timestamps_s, dtype=np.float64)
    probe_to_reference, pose_valid = _probe_poses(sequence, calibration, static, notes)
    tracker_options = dict(opts.tracker_options or {})
    if "dt_s" not in tracker_options and n > 1:
        steps = np.diff(times)
        dt = float(np.median(steps))
        if np.isfinite(dt) and dt > 0:
            tracker_options["dt_s"] = dt
    track = track_images(
        sequence.images,
        dataclasses.replace(opts, tracker_options=tracker_options),
        image_valid=sequence.image_valid,
        show_progress=show_progress,
    )
    status = _checked_status(track, pose_valid, opts, name, notes)
    image_to_probe = calibration.image_to_probe
    image_to_reference = probe_to_reference @ image_to_probe
    image_to_reference[~pose_valid] = np.nan
    ok = status != "lost"
    points_mm = np.full((n, 3), np.nan)
    points_mm[ok] = map_to_reference(track.positions_px[ok], image_to_reference[ok])
    covs = _point_covariances(track, ok, image_to_reference, probe_to_reference, calibration)
    if calibration.parameter_covariance is not None and np.any(ok):
        notes.append("point covariances include the calibration's parameter covariance")
    points_px = track.positions_px.copy()
    points_px[track.status == "lost"] = np.nan
    return Centreline(
        timestamps_s=times,
        points_px=points_px,
        points_mm=points_mm,
        covariances_mm2=covs,
        status=status,
        image_to_reference=image_to_reference,
        method=track.method,
        image_track=track,
        notes=tuple(notes),
    )


def _probe_poses(
    sequence: TrackedSequence, calibration: CalibrationChain, static: Any, notes: list[str]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """ProbeToReference (N, 4, 4) of each image (at image time + the tracker lag), valid."""
    from uscal.trackers.interpolate import interpolate_poses
    from uscal.trackers.repository import frame_transforms

    probe_to_reference, pose_valid = frame_transforms(sequence, "ProbeToReference", static)
    times = np.asarray(sequence.timestamps_s, dtype=np.float64)
    lag = calibration.tracker_lag_s
    if lag != 0.0:
        probe_to_reference, pose_valid = interpolate_poses(
            times, probe_to_reference, pose_valid, times, lag_s=lag
        )
        notes.append(f"poses interpolated at image time + {lag * 1e3:.2f} ms (tracker lag)")
    return probe_to_reference, pose_valid


def _checked_status(
    track: ImageTrack,
    pose_valid: NDArray[np.bool_],
    options: ShapeOptions,
    name: str,
    notes: list[str],
) -> NDArray[np.str_]:
    """The frames' status, refusing a sweep lost too often; frames without a pose are lost."""
    status = track.status.copy()
    n = len(status)
    lost = np.flatnonzero(status == "lost")
    if len(lost) == n:
        raise DegenerateDataError(
            f"{name}: no catheter cross-section found in any of the {n} frames "
            f"(threshold {_threshold_text(options.segmentation)})"
        )
    if len(lost) > options.max_lost_fraction * n:
        raise DegenerateDataError(
            f"{name}: catheter lost in {len(lost)} of {n} frames ({describe_frames(lost)}); "
            f"gaps longer than {options.max_gap_frames} frames are not bridged"
        )
    if len(lost):
        log.info("%s: catheter lost in frames %s", name, describe_frames(lost))
    no_pose = np.flatnonzero(~pose_valid & (status != "lost"))
    if len(no_pose):
        notes.append(f"no valid ProbeToReference in frames {describe_frames(no_pose)}: lost")
        log.info("%s: no valid ProbeToReference in frames %s", name, describe_frames(no_pose))
        status[no_pose] = "lost"
    return status


def _point_covariances(
    track: ImageTrack,
    ok: NDArray[np.bool_],
    image_to_reference: NDArray[np.float64],
    probe_to_reference: NDArray[np.float64],
    calibration: CalibrationChain,
) -> NDArray[np.float64]:
    """(N, 3, 3) covariances of the points in Reference, mm^2: the track's, mapped, plus
    the calibration's parameter covariance when the calibration has one."""
    n = len(ok)
    jac = image_to_reference[:, :3, :2]
    covs = np.full((n, 3, 3), np.nan)
    covs[ok] = np.einsum("nij,njk,nlk->nil", jac[ok], track.covariances_px2[ok], jac[ok])
    if calibration.parameter_covariance is not None and np.any(ok):
        from uscal.calib.covariance import image_point_jacobian, point_covariance

        g = image_point_jacobian(calibration.image_to_probe, track.positions_px[ok],
                                 calibration.parameter_names)
        probe_cov = point_covariance(g, calibration.parameter_covariance)
        rot = probe_to_reference[ok, :3, :3]
        covs[ok] += np.einsum("nij,njk,nlk->nil", rot, probe_cov, rot)
    return covs


def _threshold_text(segmentation: SegmentationOptions | None) -> str:
    seg = segmentation or SegmentationOptions()
    return str(seg.threshold)


def _number(value: float, digits: int) -> str:
    return "" if not np.isfinite(value) else f"{value:.{digits}f}"


def write_centreline_csv(path: str | os.PathLike[str], centreline: Centreline) -> None:
    """Write the centreline as CSV (DESIGN.md columns), atomically.

    ``frame,timestamp_s,u_px,v_px,x_mm,y_mm,z_mm,status`` — frame is the 0-based
    index in the sweep; x, y, z in Reference; lost rows have empty u, v (when the
    tracker lost the catheter) and empty x, y, z.
    """
    with atomic_output(path) as handle:
        handle.write(",".join(CSV_COLUMNS) + "\n")
        for k in range(centreline.n_frames):
            u, v = centreline.points_px[k]
            x, y, z = centreline.points_mm[k]
            row = (
                str(k),
                _number(centreline.timestamps_s[k], 6),
                _number(u, 4),
                _number(v, 4),
                _number(x, 4),
                _number(y, 4),
                _number(z, 4),
                str(centreline.status[k]),
            )
            handle.write(",".join(row) + "\n")


def read_centreline_csv(path: str | os.PathLike[str]) -> dict[str, NDArray[Any]]:
    """Read a centreline CSV back: columns by name (floats, NaN for empty; status as str)."""
    import pandas as pd

    try:
        table = pd.read_csv(path, keep_default_na=False, na_values=[""], dtype={"status": str})
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read centreline CSV ({exc})") from None
    missing = [c for c in CSV_COLUMNS if c not in table.columns]
    if missing:
        raise InputError(f"{path}: missing columns {', '.join(missing)}")
    out: dict[str, NDArray[Any]] = {c: table[c].to_numpy(dtype=float) for c in CSV_COLUMNS[:-1]}
    out["status"] = table["status"].to_numpy(dtype=str)
    return out
