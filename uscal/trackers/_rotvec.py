"""Rotation vectors <-> rotation matrices without importing ``scipy.spatial``.

``scipy.spatial.transform.Rotation`` is what the N-wire solver needs of SciPy's
spatial package, but importing it imports all of ``scipy.spatial`` (k-d trees,
Qhull, distances): about a third of ``uscal nwire``'s start-up
(``benchmarks/bench_speed.py``). These functions follow SciPy's own quaternion
route operation for operation (``scipy/spatial/transform/_rotation_xp.py``:
``from_rotvec``, ``as_matrix``, ``from_matrix``, ``as_rotvec``), so their
results are SciPy's, to the last bit on every input tested
(``tests/trackers/test_rotvec.py``).

Convention: a rotation vector ``w`` (rad) is the axis times the angle;
``R = exp([w]x)`` rotates column vectors (``x' = R x``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError

ORTHOGONAL_ATOL = 1e-12
"""A matrix whose ``R R^T`` is within this of ``I`` is used as is (SciPy's test)."""


def _quaternion_of_rotvec(rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 4) unit quaternions ``(x, y, z, w)`` of (..., 3) rotation vectors."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    small = angle <= 1e-3
    angle2 = angle**2
    small_scale = 0.5 - angle2 / 48 + angle2**2 / 3840
    div_angle = angle + small.astype(angle.dtype)
    large_scale = np.sin(angle / 2) / div_angle
    scale = np.where(small, small_scale, large_scale)
    return np.concatenate([rotvec * scale, np.cos(angle / 2)], axis=-1)


def _matrix_of_quaternion(quat: NDArray[np.float64]) -> NDArray[np.float64]:
    x, y, z, w = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    elements = [
        x2 - y2 - z2 + w2,
        2 * (xy - zw),
        2 * (xz + yw),
        2 * (xy + zw),
        -x2 + y2 - z2 + w2,
        2 * (yz - xw),
        2 * (xz - yw),
        2 * (yz + xw),
        -x2 - y2 + z2 + w2,
    ]
    return np.stack(elements, axis=-1).reshape(*quat.shape[:-1], 3, 3)


def rotvec_to_matrix(rotvec: ArrayLike) -> NDArray[np.float64]:
    """``exp([w]x)``: (..., 3) rotation vectors (rad) -> (..., 3, 3) rotation matrices."""
    w = np.asarray(rotvec, dtype=np.float64)
    if w.shape[-1:] != (3,):
        raise InputError(f"rotation vectors must have shape (..., 3), got {w.shape}")
    return _matrix_of_quaternion(_quaternion_of_rotvec(w))


def _quaternion_of_orthogonal(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion (x, y, z, w) of one orthogonal 3x3 matrix (Shepperd's choice)."""
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    choice = int(np.argmax([m[0, 0], m[1, 1], m[2, 2], trace]))
    if choice == 0:
        q = [1 - trace + 2 * m[0, 0], m[1, 0] + m[0, 1], m[2, 0] + m[0, 2], m[2, 1] - m[1, 2]]
    elif choice == 1:
        q = [m[1, 0] + m[0, 1], 1 - trace + 2 * m[1, 1], m[2, 1] + m[1, 2], m[0, 2] - m[2, 0]]
    elif choice == 2:
        q = [m[2, 0] + m[0, 2], m[2, 1] + m[1, 2], 1 - trace + 2 * m[2, 2], m[1, 0] - m[0, 1]]
    else:
        q = [m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], 1 + trace]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array(q, dtype=np.float64) / norm


def matrix_to_rotvec(matrix: ArrayLike) -> NDArray[np.float64]:
    """``log(R)``: one 3x3 rotation matrix -> its rotation vector (3,) rad, angle <= pi.

    A matrix that is not orthogonal to :data:`ORTHOGONAL_ATOL` is first
    replaced by the nearest rotation (``U V^T`` of its SVD), as SciPy does.

    Raises
    ------
    InputError
        Not a 3x3 matrix, or its determinant is not positive.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3):
        raise InputError(f"a rotation matrix must have shape (3, 3), got {m.shape}")
    if not np.linalg.det(m) > 0:
        raise InputError("a rotation matrix must have a positive determinant")
    if not np.all(np.isclose(m @ m.T, np.eye(3), atol=ORTHOGONAL_ATOL)):
        u, _, vt = np.linalg.svd(m, full_matrices=False)
        m = u @ vt
    quat = _quaternion_of_orthogonal(m)
    # canonical sign (SciPy's _quat_canonical): w > 0, or the first non-zero component > 0
    nonzero = np.flatnonzero(quat[[3, 0, 1, 2]] != 0)
    if len(nonzero) and quat[[3, 0, 1, 2]][nonzero[0]] < 0:
        quat = -quat
    ax_norm = math.sqrt(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2])
    angle = 2 * math.atan2(ax_norm, quat[3])
    if angle <= 1e-3:
        angle2 = angle**2
        scale = 2 + angle2 / 12 + 7 * angle2**2 / 2880
    else:
        scale = angle / math.sin(angle / 2.0)
    return scale * quat[:3]
