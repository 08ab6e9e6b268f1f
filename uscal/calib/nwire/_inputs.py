"""What one tracked capture contributes to the N-wire calibration: dots, poses, frame status.

Step 1-2 of :func:`uscal.calib.nwire.calibrate.calibrate_nwire`: ProbeToReference per frame
through the transform repository, the N-wire dots (detected, or given), and which frames
are segmented; the pose track the lag interpolates in.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import DegenerateDataError, InputError, NoTransformPathError
from uscal.calib._motion import smooth_pose_track
from uscal.phantoms.model import PhantomDefinition
from uscal.trackers.sequence import TrackedSequence

__all__ = ["MIN_SEGMENTED", "PoseTrack", "probe_to_reference_of"]

MIN_SEGMENTED = {"nonlinear": 1, "linear": 10, "besl": 1}
"""Fewest segmented frames each method accepts (PLUS's linear fit needs 10)."""

PoseTrack = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]
"""``(times_s, ProbeToReference (N, 4, 4), valid)``: the poses the lag interpolates in."""


@dataclass(frozen=True, slots=True)
class _Capture:
    """What one tracked capture contributes: dots, poses and per-frame status."""

    points_px: NDArray[np.float64]  # (N, W, 2)
    segmented: NDArray[np.bool_]
    status: tuple[str, ...]
    timestamps_s: NDArray[np.float64]
    probe_to_reference: NDArray[np.float64]
    pose_valid: NDArray[np.bool_]
    image_size: tuple[int, int] | None
    fiducials: tuple[Any, ...] | None


def probe_to_reference_of(
    sequence: TrackedSequence, *, transform: str = "ProbeToReference"
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Per-frame ProbeToReference of a capture, or an error naming what it has.

    Raises
    ------
    InputError
        The capture's transforms do not connect Probe and Reference; the
        message lists the transforms it has.
    """
    from uscal.trackers.repository import frame_transforms

    try:
        return frame_transforms(sequence, transform)
    except NoTransformPathError as exc:
        have = ", ".join(sequence.transform_names) or "none"
        where = f"{sequence.source}: " if sequence.source else ""
        raise InputError(
            f"{where}cannot compute {transform} from the capture's transforms ({exc}); "
            f"it has: {have} (need ProbeToReference, or ProbeToTracker and ReferenceToTracker)"
        ) from None


def _fiducial_points(
    fiducials: Any, n_frames: int, n_wires: int
) -> tuple[NDArray[np.float64], NDArray[np.bool_], list[str], tuple[Any, ...] | None]:
    """Dots (N, W, 2), ok flags and statuses from FrameFiducials or an array."""
    if isinstance(fiducials, np.ndarray) or (
        isinstance(fiducials, (list, tuple)) and fiducials and not hasattr(fiducials[0], "ok")
    ):
        pts = np.asarray(fiducials, dtype=np.float64)
        if pts.shape != (n_frames, n_wires, 2):
            raise InputError(
                f"fiducials must have shape ({n_frames}, {n_wires}, 2), got {pts.shape}"
            )
        ok = np.all(np.isfinite(pts), axis=(1, 2))
        missing = np.count_nonzero(~np.all(np.isfinite(pts), axis=2), axis=1)
        status = ["ok" if k == 0 else f"{k} of {n_wires} dots missing" for k in missing]
        return pts, ok, status, None
    items = tuple(fiducials)
    if len(items) != n_frames:
        raise InputError(f"fiducials must have one entry per frame ({n_frames}), got {len(items)}")
    pts = np.array([np.asarray(f.points_px, dtype=np.float64) for f in items])
    if pts.shape != (n_frames, n_wires, 2):
        raise InputError(f"fiducial points must have shape ({n_wires}, 2) per frame")
    ok = np.array([bool(f.ok) for f in items]) & np.all(np.isfinite(pts), axis=(1, 2))
    return pts, ok, [str(f.status) for f in items], items


def _capture(
    sequence: TrackedSequence,
    phantom: PhantomDefinition,
    *,
    segmentation: Any,
    fiducials: Any,
) -> _Capture:
    from uscal.trackers.interpolate import check_increasing

    # the frames' times order the cross-validation blocks, the bootstrap and the lag
    check_increasing(sequence.timestamps_s, name=f"{sequence.source or 'capture'}: timestamps")
    n, n_wires = sequence.n_frames, len(phantom.wire_names)
    p2r, pose_ok = probe_to_reference_of(sequence)
    if fiducials is None:
        if not sequence.has_images:
            raise InputError(
                f"{sequence.source or 'capture'}: has no images to detect the N-wire dots in"
            )
        from uscal.calib.nwire.capture_detection import detect_sequence

        fiducials = detect_sequence(sequence.images, phantom, segmentation)
    pts, ok, status, items = _fiducial_points(fiducials, n, n_wires)
    image_ok = np.asarray(sequence.image_valid, dtype=bool)
    for i in range(n):
        if ok[i] and not image_ok[i]:
            status[i] = "image marked invalid"
        elif ok[i] and not pose_ok[i]:
            status[i] = "ProbeToReference invalid"
    segmented = ok & image_ok & pose_ok
    return _Capture(
        points_px=pts,
        segmented=segmented,
        status=tuple(status),
        timestamps_s=np.asarray(sequence.timestamps_s, dtype=np.float64),
        probe_to_reference=p2r,
        pose_valid=pose_ok,
        image_size=sequence.image_size,
        fiducials=items,
    )


def _check_enough(capture: _Capture, method: str, what: str) -> None:
    need = MIN_SEGMENTED[method]
    got = int(capture.segmented.sum())
    if got >= need:
        return
    reasons = Counter(s for s, ok in zip(capture.status, capture.segmented, strict=True) if not ok)
    top = "; ".join(f"{r!r} x{c}" for r, c in reasons.most_common(3)) or "none"
    raise DegenerateDataError(
        f"{what}: only {got} of {len(capture.segmented)} frames segmented, the {method} "
        f"method needs at least {need}; top failure reasons: {top}"
    )


def _poses_at_lag(
    capture: _Capture,
    lag_s: float,
    pose_track: PoseTrack,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """ProbeToReference of each frame at image time + lag (the recorded ones at lag 0)."""
    if lag_s == 0.0:
        return capture.probe_to_reference, capture.pose_valid
    from uscal.trackers.interpolate import interpolate_poses

    return interpolate_poses(*pose_track, capture.timestamps_s, lag_s=lag_s)


def _pose_track(capture: _Capture, *, smooth: bool) -> PoseTrack:
    """The capture's poses (smoothed when the lag is estimated: it interpolates between them)."""
    times, poses, valid = capture.timestamps_s, capture.probe_to_reference, capture.pose_valid
    if smooth and valid.sum() >= 8:
        return smooth_pose_track(times, poses, valid)
    return times, poses, valid
