"""Rigid-transform maths on 4x4 homogeneous matrices and (N, 4, 4) stacks.

Transforms follow PLUS: ``AToB`` maps points of frame A into frame B,
``p_B = AToB @ p_A`` with homogeneous column vectors; translations in mm.
Rotation maths goes through :class:`scipy.spatial.transform.Rotation`.

Quaternions are always named by their component order, ``"wxyz"`` (scalar
first, as PLUS and most optical trackers export) or ``"xyzw"`` (scalar last,
as scipy); there is no default. Euler angles are always given as
``(rx, ry, rz)`` = ``(alpha, beta, gamma)`` in radians together with a named
convention (see :data:`EULER_CONVENTIONS`); there is no default either,
because a wrong guess gives plausible-looking, wrong poses.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal._validation import check_choice
from uscal.trackers._rigid import (
    GROSS_ROTATION_DEFECT,
    MAX_TRANSLATION_MM,
    SPACING_RANGE_MM_PER_PX,
    _stack,
    as_image_to_probe,
    as_rigid_transform,
    check_rigid,
    invert,
    nearest_rigid,
    project_rigid,
    rotation_defect,
    rotation_defects,
)

__all__ = [
    "EULER_CONVENTIONS",
    "GROSS_ROTATION_DEFECT",
    "MAX_TRANSLATION_MM",
    "QUATERNION_ORDERS",
    "SPACING_RANGE_MM_PER_PX",
    "as_image_to_probe",
    "as_rigid_transform",
    "average_poses",
    "check_rigid",
    "euler_from_pose",
    "invert",
    "nearest_rigid",
    "orthonormalize",
    "pose_from_euler",
    "pose_from_quaternion",
    "pose_from_rotvec",
    "project_rigid",
    "quaternion_from_pose",
    "rotation_defect",
    "rotation_defects",
    "rotation_from_quaternion",
    "rotvec_from_pose",
]

QUATERNION_ORDERS = ("wxyz", "xyzw")
"""Component orders accepted wherever a quaternion is read or written."""

EULER_CONVENTIONS: dict[str, tuple[str, str]] = {
    "rz_ry_rx": ("xyz", "R = Rz(gamma) @ Ry(beta) @ Rx(alpha) (seed thesis eq. 4.1)"),
    "rx_ry_rz": ("XYZ", "R = Rx(alpha) @ Ry(beta) @ Rz(gamma) (seed thesis appendix code)"),
}
"""Named Euler conventions: name -> (scipy sequence, the composition it means).

Angles are always ``(alpha, beta, gamma)`` about x, y and z. ``"rz_ry_rx"``
rotates about the fixed x axis first, then y, then z (scipy extrinsic
``"xyz"``); ``"rx_ry_rz"`` composes ``Rx @ Ry @ Rz`` (scipy intrinsic ``"XYZ"``).
"""


def _poses(rotation: Any, positions_mm: ArrayLike) -> NDArray[np.float64]:
    mats = rotation.as_matrix() if hasattr(rotation, "as_matrix") else np.asarray(rotation)
    single = mats.ndim == 2
    mats = mats.reshape(-1, 3, 3)
    pos = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)
    if len(pos) != len(mats):
        raise InputError(f"got {len(mats)} rotations but {len(pos)} positions")
    out = np.zeros((len(mats), 4, 4))
    out[:, :3, :3] = mats
    out[:, :3, 3] = pos
    out[:, 3, 3] = 1.0
    return out[0] if single else out


def _rotation_of(transforms: ArrayLike) -> tuple[Rotation, NDArray[np.float64], bool]:
    from scipy.spatial.transform import Rotation

    stack, single = _stack(transforms, "transforms")
    return Rotation.from_matrix(stack[:, :3, :3]), stack[:, :3, 3], single


def rotation_from_quaternion(quaternions: ArrayLike, *, order: str) -> NDArray[np.float64]:
    """Rotation matrices of quaternions, normalised first (seed thesis eq. 4.12).

    ``R = [[q0^2 + q1^2 - q2^2 - q3^2, 2 (q1 q2 - q0 q3), 2 (q1 q3 + q0 q2)], ...]``
    with ``q0`` the scalar part (Besl & McKay 1992, eq. 21): the one
    quaternion-to-matrix conversion of uscal (rigid registration, tracker
    tables, validation points).

    Parameters
    ----------
    quaternions : (4,) or (N, 4) array_like of float
        Components in ``order``; refused when zero or not finite.
    order : {"wxyz", "xyzw"}
        Component order, scalar first or scalar last.

    Returns
    -------
    (3, 3) or (N, 3, 3) ndarray of float

    Examples
    --------
    >>> rotation_from_quaternion([0.0, 0.0, 0.0, 1.0], order="xyzw").tolist()
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    check_choice(order, QUATERNION_ORDERS, "quaternion order")
    q = np.asarray(quaternions, dtype=np.float64)
    if q.ndim not in (1, 2) or q.shape[-1] != 4:
        raise InputError(f"quaternions must have shape (4,) or (N, 4), got {q.shape}")
    wxyz = q if order == "wxyz" else q[..., [3, 0, 1, 2]]
    # the 1-D norm of a single quaternion, as rigid registration has always computed it
    norm = np.linalg.norm(wxyz) if q.ndim == 1 else np.linalg.norm(wxyz, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm == 0.0):
        raise InputError("quaternions must be finite and non-zero")
    u = wxyz / norm
    q0, q1, q2, q3 = u[..., 0], u[..., 1], u[..., 2], u[..., 3]
    # [eqn. 4.12]
    rows = [
        [
            q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3,
            2 * (q1 * q2 - q0 * q3),
            2 * (q1 * q3 + q0 * q2),
        ],
        [
            2 * (q1 * q2 + q0 * q3),
            q0 * q0 + q2 * q2 - q1 * q1 - q3 * q3,
            2 * (q2 * q3 - q0 * q1),
        ],
        [
            2 * (q1 * q3 - q0 * q2),
            2 * (q2 * q3 + q0 * q1),
            q0 * q0 + q3 * q3 - q1 * q1 - q2 * q2,
        ],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def pose_from_quaternion(
    quaternions: ArrayLike, positions_mm: ArrayLike, *, order: str
) -> NDArray[np.float64]:
    """Rigid transforms from unit quaternions and positions.

    Parameters
    ----------
    quaternions : (4,) or (N, 4) array_like of float
        Rotations, components in ``order``; normalised here (tracker exports
        round them to a few digits), refused when zero.
    positions_mm : (3,) or (N, 3) array_like of float, mm
    order : {"wxyz", "xyzw"}
        Component order, scalar first or scalar last.

    Returns
    -------
    (4, 4) or (N, 4, 4) ndarray of float
    """
    check_choice(order, QUATERNION_ORDERS, "quaternion order")
    q = np.asarray(quaternions, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise InputError(f"quaternions must have shape (4,) or (N, 4), got {q.shape}")
    norms = np.linalg.norm(q, axis=-1)
    if np.any(~np.isfinite(norms)) or np.any(norms < 1e-12):
        raise InputError("quaternions must be finite and non-zero")
    return _poses(rotation_from_quaternion(q, order=order), positions_mm)


def quaternion_from_pose(transforms: ArrayLike, *, order: str) -> NDArray[np.float64]:
    """Unit quaternions (components in ``order``, scalar part >= 0) of rigid transforms.

    Returns (4,) for a (4, 4) input, (N, 4) for (N, 4, 4).
    """
    check_choice(order, QUATERNION_ORDERS, "quaternion order")
    rot, _, single = _rotation_of(transforms)
    q = rot.as_quat(canonical=True)
    if order == "wxyz":
        q = q[:, [3, 0, 1, 2]]
    return q[0] if single else q


def _euler_sequence(convention: str) -> str:
    check_choice(convention, tuple(EULER_CONVENTIONS), "Euler convention")
    return EULER_CONVENTIONS[convention][0]


def pose_from_euler(
    angles_rad: ArrayLike, positions_mm: ArrayLike, *, convention: str
) -> NDArray[np.float64]:
    """Rigid transforms from Euler angles ``(alpha, beta, gamma)`` about x, y, z and positions.

    Parameters
    ----------
    angles_rad : (3,) or (N, 3) array_like of float, rad
        ``(alpha, beta, gamma)`` = rotation about x, y and z.
    positions_mm : (3,) or (N, 3) array_like of float, mm
    convention : {"rz_ry_rx", "rx_ry_rz"}
        ``"rz_ry_rx"``: ``R = Rz(gamma) Ry(beta) Rx(alpha)`` (seed thesis eq. 4.1);
        ``"rx_ry_rz"``: ``R = Rx(alpha) Ry(beta) Rz(gamma)`` (the composition
        ``transl . Rx . Ry . Rz`` of the seed thesis's appendix code).

    Returns
    -------
    (4, 4) or (N, 4, 4) ndarray of float
        ``[[R, p], [0, 1]]``: the translation is applied after the rotation.

    Examples
    --------
    >>> t = pose_from_euler([0.0, 0.0, np.pi / 2], [0.0, 0.0, 0.0], convention="rz_ry_rx")
    >>> np.round(t[:3, :3] @ [1.0, 0.0, 0.0], 12).tolist()
    [0.0, 1.0, 0.0]
    """
    from scipy.spatial.transform import Rotation

    seq = _euler_sequence(convention)
    angles = np.asarray(angles_rad, dtype=np.float64)
    if angles.shape[-1] != 3:
        raise InputError(f"angles must have shape (3,) or (N, 3), got {angles.shape}")
    return _poses(Rotation.from_euler(seq, angles), positions_mm)


def euler_from_pose(transforms: ArrayLike, *, convention: str) -> NDArray[np.float64]:
    """Euler angles ``(alpha, beta, gamma)`` (rad) of rigid transforms (:func:`pose_from_euler`)."""
    seq = _euler_sequence(convention)
    rot, _, single = _rotation_of(transforms)
    angles = rot.as_euler(seq)
    return angles[0] if single else angles


def pose_from_rotvec(rotvecs_rad: ArrayLike, positions_mm: ArrayLike) -> NDArray[np.float64]:
    """Rigid transforms from axis-angle vectors (axis * angle, rad) and positions (mm)."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(rotvecs_rad, dtype=np.float64)
    if r.shape[-1] != 3:
        raise InputError(f"rotation vectors must have shape (3,) or (N, 3), got {r.shape}")
    return _poses(Rotation.from_rotvec(r), positions_mm)


def rotvec_from_pose(transforms: ArrayLike) -> NDArray[np.float64]:
    """Axis-angle vectors (axis * angle, rad; angle in [0, pi]) of rigid transforms."""
    rot, _, single = _rotation_of(transforms)
    v = rot.as_rotvec()
    return v[0] if single else v


def orthonormalize(transforms: ArrayLike) -> NDArray[np.float64]:
    """Nearest proper rigid transforms: :func:`nearest_rigid` (polar decomposition).

    Readers project tracker matrices with a rounding defect themselves
    (:func:`project_rigid`); call this on purpose, e.g. after averaging.

    Returns (4, 4) or (N, 4, 4) as given.
    """
    return nearest_rigid(transforms)


def average_poses(
    transforms: ArrayLike, *, weights: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Mean of rigid transforms: chordal L2 mean rotation and weighted mean translation.

    Parameters
    ----------
    transforms : (N, 4, 4) array_like of float
    weights : (N,) array_like of float, optional
        Non-negative weights (default equal).

    Returns
    -------
    (4, 4) ndarray of float

    Notes
    -----
    The rotation is :meth:`scipy.spatial.transform.Rotation.mean` (Markley et
    al. 2007, "Averaging quaternions", doi:10.2514/1.28949).
    """
    from scipy.spatial.transform import Rotation

    stack, _ = _stack(transforms, "transforms")
    if len(stack) == 0:
        raise InputError("cannot average zero poses")
    w = np.ones(len(stack)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(stack),) or np.any(w < 0) or not np.any(w > 0):
        raise InputError(f"weights must be {len(stack)} non-negative values, not all zero")
    rot = Rotation.from_matrix(stack[:, :3, :3]).mean(weights=w)
    out = np.eye(4)
    out[:3, :3] = rot.as_matrix()
    out[:3, 3] = np.average(stack[:, :3, 3], axis=0, weights=w)
    return out
