"""Pose interpolation of a tracker stream at other (image) times, with a lag.

The pose at time ``q`` is interpolated between the two *valid* tracker
samples that bracket it: spherical linear interpolation (slerp) of the
rotation and linear interpolation of the translation. A query is valid only
when both neighbours exist (no extrapolation outside the recorded span) and
are at most ``max_gap_s`` apart; a query that falls exactly on a valid sample
gets that sample.

Lag convention (see DESIGN.md): ``tracker_lag_s > 0`` means tracker
timestamps are late, so the pose that belongs to an image taken at ``t`` is
the tracker pose at ``t + lag_s``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError, TimestampError
from uscal.trackers.repository import TransformRepository, sequence_repository
from uscal.trackers.sequence import TrackedSequence

__all__ = ["check_increasing", "frame_transforms_at", "interpolate_poses"]


def check_increasing(times_s: ArrayLike, *, name: str = "timestamps") -> NDArray[np.float64]:
    """Return ``times_s`` as a float array; TimestampError unless finite and strictly increasing.

    The message names the first offending sample (index and the two times).
    """
    t = np.asarray(times_s, dtype=np.float64)
    if t.ndim != 1:
        raise InputError(f"{name} must have shape (N,), got {t.shape}")
    bad = np.flatnonzero(~np.isfinite(t))
    if len(bad):
        raise TimestampError(f"{name}: {len(bad)} non-finite values (first at index {bad[0]})")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if len(bad):
        i = int(bad[0])
        kind = "repeated" if steps[i] == 0 else "decreasing"
        raise TimestampError(
            f"{name} must be strictly increasing: {len(bad)} non-increasing steps, the first "
            f"{kind} at index {i + 1} ({float(t[i])!r} -> {float(t[i + 1])!r} s)"
        )
    return t


def interpolate_poses(
    times_s: ArrayLike,
    poses: ArrayLike,
    valid: ArrayLike,
    query_times_s: ArrayLike,
    *,
    lag_s: float = 0.0,
    max_gap_s: float = 0.5,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Rigid poses of a tracker stream interpolated at ``query_times_s + lag_s``.

    Parameters
    ----------
    times_s : (N,) array_like of float, s
        Tracker sample times, strictly increasing.
    poses : (N, 4, 4) array_like of float, mm
        Rigid transforms (e.g. ``ProbeToTracker``) at ``times_s``.
    valid : (N,) array_like of bool
        Samples to use; invalid samples are skipped (they widen the gap).
    query_times_s : (M,) array_like of float, s
        Times to interpolate at (image timestamps); non-finite queries give
        invalid results.
    lag_s : float, s
        Tracker lag: poses are taken at ``query_times_s + lag_s``.
    max_gap_s : float, s
        Largest allowed time between the two valid samples that bracket a query.

    Returns
    -------
    poses : (M, 4, 4) ndarray of float
        Interpolated poses; rows of invalid queries are NaN.
    valid : (M,) ndarray of bool

    Raises
    ------
    TimestampError
        ``times_s`` not finite and strictly increasing.
    InputError
        Shapes that do not match, negative ``max_gap_s``, non-finite ``lag_s``.

    Notes
    -----
    Between valid samples ``(t0, T0)`` and ``(t1, T1)`` with
    ``s = (q - t0) / (t1 - t0)``: ``R(q) = R0 (R0^T R1)^s`` (slerp) and
    ``p(q) = (1 - s) p0 + s p1``, through :class:`scipy.spatial.transform.Slerp`.
    Translation and rotation are interpolated separately, as PLUS does
    (``vtkPlusBuffer`` interpolation), not along a screw motion.

    References
    ----------
    K. Shoemake, "Animating rotation with quaternion curves", SIGGRAPH 1985,
    doi:10.1145/325165.325242.

    Examples
    --------
    >>> from uscal.trackers.se3 import pose_from_rotvec
    >>> p = pose_from_rotvec([[0, 0, 0], [0, 0, 1.0]], [[0, 0, 0], [10, 0, 0]])
    >>> out, ok = interpolate_poses([0.0, 1.0], p, [True, True], [0.25], max_gap_s=1.0)
    >>> float(round(out[0, 0, 3], 9)), bool(ok[0])
    (2.5, True)
    """
    from scipy.spatial.transform import Rotation, Slerp

    t = check_increasing(times_s, name="tracker timestamps")
    stack = np.asarray(poses, dtype=np.float64)
    if stack.shape != (len(t), 4, 4):
        raise InputError(f"poses must have shape ({len(t)}, 4, 4), got {stack.shape}")
    ok = np.asarray(valid, dtype=bool)
    if ok.shape != (len(t),):
        raise InputError(f"valid must have shape ({len(t)},), got {ok.shape}")
    q = np.asarray(query_times_s, dtype=np.float64)
    if q.ndim != 1:
        raise InputError(f"query_times_s must have shape (M,), got {q.shape}")
    if not np.isfinite(lag_s):
        raise InputError(f"lag_s must be finite, got {lag_s}")
    if not max_gap_s >= 0:
        raise InputError(f"max_gap_s must be >= 0, got {max_gap_s}")
    ok = ok & np.all(np.isfinite(stack), axis=(1, 2))

    m = len(q)
    out = np.full((m, 4, 4), np.nan)
    out_valid = np.zeros(m, dtype=bool)
    tv = t[ok]
    pv = stack[ok]
    if len(tv) == 0 or m == 0:
        return out, out_valid
    qq = q + lag_s
    finite = np.isfinite(qq)
    # index of the right neighbour: tv[j-1] <= q < tv[j]
    j = np.searchsorted(tv, np.where(finite, qq, tv[0]), side="right")
    exact = finite & (j >= 1) & (tv[np.clip(j - 1, 0, len(tv) - 1)] == qq)
    inside = finite & (j >= 1) & (j < len(tv))
    gap = np.where(
        inside, tv[np.clip(j, 0, len(tv) - 1)] - tv[np.clip(j - 1, 0, len(tv) - 1)], np.inf
    )
    use = exact | (inside & (gap <= max_gap_s))
    if not use.any():
        return out, out_valid
    if len(tv) == 1:
        out[exact] = pv[0]
        out_valid[exact] = True
        return out, out_valid
    qs = np.clip(qq[use], tv[0], tv[-1])
    rotations = Rotation.from_matrix(pv[:, :3, :3])
    out[use, :3, :3] = Slerp(tv, rotations)(qs).as_matrix()
    for axis in range(3):
        out[use, axis, 3] = np.interp(qs, tv, pv[:, axis, 3])
    out[use, 3] = [0.0, 0.0, 0.0, 1.0]
    out[exact] = pv[j[exact] - 1]  # a sample hit exactly is returned as recorded
    out_valid[use] = True
    return out, out_valid


def frame_transforms_at(
    sequence: TrackedSequence,
    name: str,
    query_times_s: ArrayLike | None = None,
    *,
    static: TransformRepository | None = None,
    lag_s: float = 0.0,
    max_gap_s: float = 0.5,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """``AToB`` through the repository at ``query_times_s + lag_s``.

    Each per-frame transform of ``sequence`` (``ProbeToTracker``,
    ``ReferenceToTracker``, ...) is interpolated separately at the shifted
    times (:func:`interpolate_poses`), then the chain is composed, so the lag
    is applied the same way to every tracked stream. ``static`` edges
    (``PhantomToReference``) are constant.

    Parameters
    ----------
    sequence : TrackedSequence
        Its ``timestamps_s`` must be strictly increasing.
    name : str
        ``"AToB"``, e.g. ``"ProbeToReference"``.
    query_times_s : (M,) array_like of float, s, optional
        Default: the sequence's own timestamps (image times).
    static : TransformRepository, optional
    lag_s : float, s
        Tracker lag (``> 0``: tracker timestamps are late).
    max_gap_s : float, s

    Returns
    -------
    matrices : (M, 4, 4) ndarray of float
        Rows where ``valid`` is False are NaN (as in :func:`interpolate_poses`).
    valid : (M,) ndarray of bool
        Every part of the chain valid and interpolable at that time.

    Raises
    ------
    TimestampError
        The sequence's timestamps are not strictly increasing.
    NoTransformPathError
        No chain connects the frames.
    """
    times = check_increasing(
        sequence.timestamps_s, name=f"{sequence.source or 'sequence'} timestamps"
    )
    q = times if query_times_s is None else np.asarray(query_times_s, dtype=np.float64)
    shifted: dict[str, NDArray[np.float64]] = {}
    shifted_valid: dict[str, NDArray[np.bool_]] = {}
    for tname, stack in sequence.transforms.items():
        poses, ok = interpolate_poses(
            times, stack, sequence.transform_valid[tname], q, lag_s=lag_s, max_gap_s=max_gap_s
        )
        poses[~ok] = np.eye(4)
        shifted[tname] = poses
        shifted_valid[tname] = ok
    at_queries = TrackedSequence(
        timestamps_s=q, transforms=shifted, transform_valid=shifted_valid, source=sequence.source
    )
    matrices, valid = sequence_repository(at_queries, static, prefer=name).get_transform(name)
    if matrices.ndim == 2:
        matrices = np.broadcast_to(matrices, (len(q), 4, 4)).copy()
    valid_arr = np.broadcast_to(np.asarray(valid, dtype=bool), (len(q),)).copy()
    matrices[~valid_arr] = np.nan
    return matrices, valid_arr
