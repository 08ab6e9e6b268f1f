"""Calibrated sequences: ``ImageToProbe`` and ``ImageToReference`` in every frame.

PLUS's volume reconstruction (``VolumeReconstructor``) and 3D Slicer's Sequences
module place each frame with a per-frame ``ImageToReferenceTransform`` (or
compose it from ``ImageToProbe`` and ``ProbeToReference``). A capture recorded
before the calibration has neither; :func:`with_calibration` adds them:

- ``ImageToProbe``: the calibration, the same in every frame, status OK;
- ``ImageToReference = ProbeToReference(t + tracker_lag_s) @ ImageToProbe``
  (the seed thesis's eq. 5.2), with ``ProbeToReference`` taken through the
  transform repository at the recorded times and interpolated at image time
  plus the calibration's lag (:func:`uscal.trackers.interpolate.interpolate_poses`),
  as ``uscal nwire`` and ``uscal shape`` do; status OK only where that pose is
  valid, ``INVALID`` (with an identity matrix, as PLUS writes) elsewhere.

Every other field of the sequence is kept as it was. The functions take
matrices and numbers, not a result file: the commands read the calibration
(:func:`uscal.calib.read_calibration_json`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError, NoTransformPathError
from uscal.trackers.sequence import TrackedSequence

__all__ = ["CALIBRATED_TRANSFORMS", "image_to_reference", "with_calibration"]

T = TypeVar("T")

CALIBRATED_TRANSFORMS = ("ImageToProbe", "ImageToReference")
"""The per-frame transforms :func:`with_calibration` writes, by their PLUS names."""


def _image_to_probe(matrix: ArrayLike) -> NDArray[np.float64]:
    """A finite (4, 4) affine ``ImageToProbe`` with last row ``0 0 0 1``, or InputError."""
    arr = np.asarray(matrix, dtype=np.float64)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise InputError(f"ImageToProbe must be a finite 4x4 matrix, got shape {arr.shape}")
    if np.any(arr[3] != [0.0, 0.0, 0.0, 1.0]):
        raise InputError(f"ImageToProbe must have last row 0 0 0 1, got {arr[3].tolist()}")
    return arr


def _kept(mapping: Mapping[str, T]) -> dict[str, T]:
    """``mapping`` without the calibrated transforms' entries."""
    return {k: v for k, v in mapping.items() if k not in CALIBRATED_TRANSFORMS}


def image_to_reference(
    sequence: TrackedSequence,
    image_to_probe: ArrayLike,
    tracker_lag_s: float = 0.0,
    *,
    max_gap_s: float = 0.5,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Per-frame ``ImageToReference = ProbeToReference(t + lag) @ ImageToProbe``.

    Parameters
    ----------
    sequence : TrackedSequence
        A capture with ``ProbeToReference`` (or ``ProbeToTracker`` and
        ``ReferenceToTracker``); timestamps strictly increasing when the lag is not 0.
    image_to_probe : (4, 4) array_like of float
        Pixels ``(u, v, 0, 1)`` to mm in Probe.
    tracker_lag_s : float, s
        ``> 0``: tracker timestamps are late; the pose of an image at ``t`` is
        the one interpolated at ``t + tracker_lag_s``.
    max_gap_s : float, s
        Largest gap between the valid poses bracketing a lagged time.

    Returns
    -------
    matrices : (N, 4, 4) ndarray of float
        mm in Reference per pixel; NaN where not valid.
    valid : (N,) ndarray of bool
        The pose exists (valid, interpolable) at the frame's time + lag.

    Raises
    ------
    InputError
        The capture's transforms do not lead to ProbeToReference (naming what it has).
    TimestampError
        Timestamps not strictly increasing (with a lag).
    """
    from uscal.trackers.interpolate import interpolate_poses
    from uscal.trackers.repository import frame_transforms

    i2p = _image_to_probe(image_to_probe)
    # a calibrated capture's own ImageToProbe / ImageToReference must not route the pose
    tracked = TrackedSequence(
        timestamps_s=sequence.timestamps_s,
        transforms=_kept(sequence.transforms),
        transform_valid=_kept(sequence.transform_valid),
        source=sequence.source,
    )
    try:
        probe_to_reference, valid = frame_transforms(tracked, "ProbeToReference")
    except NoTransformPathError as exc:
        have = ", ".join(sequence.transform_names) or "none"
        raise InputError(
            f"{sequence.source or 'capture'}: cannot compute ProbeToReference ({exc}); it has: "
            f"{have} (need ProbeToReference, or ProbeToTracker and ReferenceToTracker)"
        ) from None
    if tracker_lag_s != 0.0:
        probe_to_reference, valid = interpolate_poses(
            sequence.timestamps_s, probe_to_reference, valid, sequence.timestamps_s,
            lag_s=tracker_lag_s, max_gap_s=max_gap_s,
        )
    valid = valid & np.all(np.isfinite(probe_to_reference), axis=(1, 2))
    out = np.full((sequence.n_frames, 4, 4), np.nan)
    out[valid] = probe_to_reference[valid] @ i2p
    return out, valid


def with_calibration(
    sequence: TrackedSequence,
    image_to_probe: ArrayLike,
    tracker_lag_s: float = 0.0,
    *,
    max_gap_s: float = 0.5,
) -> TrackedSequence:
    """``sequence`` with per-frame ``ImageToProbe`` and ``ImageToReference`` transforms.

    See the module docstring. Transforms of those names already in the
    sequence are replaced (a note says so); every other transform, frame
    field, header field and the images are kept as they are.

    Parameters
    ----------
    sequence, image_to_probe, tracker_lag_s, max_gap_s
        As :func:`image_to_reference`.

    Returns
    -------
    TrackedSequence
        ``ImageToProbe`` valid in every frame; ``ImageToReference`` valid where
        the pose is, identity where it is not.
    """
    i2p = _image_to_probe(image_to_probe)
    chain, valid = image_to_reference(sequence, i2p, tracker_lag_s, max_gap_s=max_gap_s)
    chain[~valid] = np.eye(4)
    n = sequence.n_frames
    added = {
        "ImageToProbe": (np.broadcast_to(i2p, (n, 4, 4)).copy(), np.ones(n, dtype=bool)),
        "ImageToReference": (chain, valid),
    }
    replaced = [name for name in CALIBRATED_TRANSFORMS if name in sequence.transforms]

    statuses = {f"{name}TransformStatus" for name in CALIBRATED_TRANSFORMS}
    notes = [f"{name}: replaced by the calibration" for name in replaced]
    lag_ms = tracker_lag_s * 1e3
    notes.append(
        f"ImageToReference valid in {int(valid.sum())} of {n} frames "
        f"(poses at image time + {lag_ms:.2f} ms)"
    )
    return TrackedSequence(
        timestamps_s=sequence.timestamps_s,
        images=sequence.images,
        image_valid=sequence.image_valid,
        transforms={**_kept(sequence.transforms), **{k: v[0] for k, v in added.items()}},
        transform_valid={
            **_kept(sequence.transform_valid), **{k: v[1] for k, v in added.items()}
        },
        raw_transforms=_kept(sequence.raw_transforms),
        rotation_defects=_kept(sequence.rotation_defects),
        orientation=sequence.orientation,
        frame_fields={k: v for k, v in sequence.frame_fields.items() if k not in statuses},
        header_fields=dict(sequence.header_fields),
        notes=(*sequence.notes, *notes),
        source=sequence.source,
    )
