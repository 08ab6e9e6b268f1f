"""Numpy-only rigid-transform helpers (no scipy import, so readers start fast).

Public through :mod:`uscal.trackers.se3`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError

GROSS_ROTATION_DEFECT = 1e-2
"""Largest rotation defect that is still rounding, not a scale, shear or reflection.

The defect of a rotation block ``R`` is the larger of the largest ``|R^T R - I|``
entry and ``|det R - 1|``. Real trackers write matrices that are orthonormal
only to about 1e-3 (EM trackers, float pipelines: determinants 1.0001-1.0005
in every frame of real PLUS recordings); such a matrix is projected to the
nearest rotation. Above this limit the matrix is not a rotation at all and the
frame is invalid (DESIGN.md, "Tracker rotations").
"""


_DOUBLE_ROUNDING = 1e-12
"""A rotation defect below this is floating-point rounding of an exact rotation."""


def _stack(transforms: ArrayLike, name: str) -> tuple[NDArray[np.float64], bool]:
    """``transforms`` as an (N, 4, 4) array and whether a single (4, 4) was given."""
    arr = np.asarray(transforms, dtype=np.float64)
    if arr.shape == (4, 4):
        return arr[None], True
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise InputError(f"{name} must have shape (4, 4) or (N, 4, 4), got {arr.shape}")
    return arr, False


def invert(transforms: ArrayLike) -> NDArray[np.float64]:
    """Inverse of affine 4x4 transforms: ``BToA`` from ``AToB``.

    Parameters
    ----------
    transforms : (4, 4) or (N, 4, 4) array_like of float
        Affine maps ``[[A, t], [0, 1]]`` (rigid, or with scale such as ``ImageToProbe``).

    Returns
    -------
    (4, 4) or (N, 4, 4) ndarray of float
        ``[[A^-1, -A^-1 t], [0, 1]]``, same shape as the input.

    Raises
    ------
    InputError
        Wrong shape, or a singular linear part.

    Examples
    --------
    >>> t = np.array([[0.0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])
    >>> bool(np.allclose(invert(t) @ t, np.eye(4)))
    True
    """
    stack, single = _stack(transforms, "transforms")
    linear = stack[:, :3, :3]
    try:
        linear_inv = np.linalg.inv(linear)
    except np.linalg.LinAlgError as exc:
        raise InputError("cannot invert a transform with a singular linear part") from exc
    out = np.zeros_like(stack)
    out[:, :3, :3] = linear_inv
    out[:, :3, 3] = -np.einsum("nij,nj->ni", linear_inv, stack[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out[0] if single else out


def rotation_defects(
    transforms: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-transform orthonormality and determinant defects of the rotation block.

    Parameters
    ----------
    transforms : (N, 4, 4) or (4, 4) array_like of float

    Returns
    -------
    orthonormality : (N,) ndarray of float
        Largest ``|R^T R - I|`` entry of each transform.
    determinant : (N,) ndarray of float
        ``det R - 1`` of each transform (signed: -2 for a reflection).
    """
    stack, _ = _stack(transforms, "transforms")
    r = stack[:, :3, :3]
    gram = np.einsum("nji,njk->nik", r, r) - np.eye(3)
    ortho = np.max(np.abs(gram), axis=(1, 2))
    det = np.linalg.det(r) - 1.0
    return ortho, det


def rotation_defect(transforms: ArrayLike) -> NDArray[np.float64]:
    """Per-transform rotation defect: ``max(|R^T R - I|_max, |det R - 1|)`` (NaN if not finite).

    Parameters
    ----------
    transforms : (N, 4, 4) or (4, 4) array_like of float

    Returns
    -------
    (N,) ndarray of float
        0 for an exact rotation; about 5e-4 for real tracker output; 2 for a reflection.

    Examples
    --------
    >>> float(rotation_defect(np.diag([1.0005, 1.0, 1.0, 1.0]))[0]) > 1e-3
    True
    """
    stack, _ = _stack(transforms, "transforms")
    finite = np.all(np.isfinite(stack[:, :3, :3]), axis=(1, 2))
    safe = np.where(finite[:, None, None], stack, np.eye(4))
    ortho, det = rotation_defects(safe)
    return np.where(finite, np.maximum(ortho, np.abs(det)), np.nan)


def nearest_rigid(transforms: ArrayLike) -> NDArray[np.float64]:
    """Nearest proper rigid transforms (polar decomposition of the rotation block).

    The rotation block ``M`` is replaced by ``U diag(1, 1, det(U V^T)) V^T`` from
    its SVD ``M = U S V^T``, the closest rotation in the Frobenius norm (Higham
    1986, "Computing the polar decomposition"); translations are kept and the
    last row is set to ``0 0 0 1``. Non-finite transforms are returned as given.

    Returns (4, 4) or (N, 4, 4) as given.

    Examples
    --------
    >>> m = np.eye(4)
    >>> m[0, 1] = 4e-4
    >>> r = nearest_rigid(m)
    >>> bool(np.allclose(r[:3, :3].T @ r[:3, :3], np.eye(3), atol=1e-14))
    True
    """
    stack, single = _stack(transforms, "transforms")
    out = stack.copy()
    finite = np.all(np.isfinite(stack), axis=(1, 2))
    if finite.any():
        u, _, vt = np.linalg.svd(stack[finite, :3, :3])
        d = np.sign(np.linalg.det(u @ vt))
        u[:, :, 2] *= d[:, None]
        out[finite, :3, :3] = u @ vt
        out[finite, 3] = [0.0, 0.0, 0.0, 1.0]
    return out[0] if single else out


def project_rigid(
    transforms: ArrayLike, *, tolerance: float = GROSS_ROTATION_DEFECT
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], list[str]]:
    """Check transforms as :func:`check_rigid` does and project the valid ones to rigid.

    This is the rule every reader of tracker matrices applies (DESIGN.md,
    "Tracker rotations"): a rounding defect is projected away, a gross one
    (or a non-finite value) makes the transform invalid, nothing is refused whole.

    Parameters
    ----------
    transforms : (N, 4, 4) array_like of float
    tolerance : float
        Largest defect that is projected (:data:`GROSS_ROTATION_DEFECT`).

    Returns
    -------
    projected : (N, 4, 4) ndarray of float
        Nearest rigid transforms where valid; the input unchanged where not, and
        where the defect is below double rounding (1e-12), so exact stays exact.
    defect : (N,) ndarray of float
        :func:`rotation_defect` of the input (NaN where not finite).
    ok : (N,) ndarray of bool
    reasons : list of str
        "" where ok, else why not.
    """
    stack, _ = _stack(transforms, "transforms")
    ok, reasons = check_rigid(stack, tolerance=tolerance)
    defect = rotation_defect(stack)
    # below double rounding the matrix is already rigid: keep it bit for bit
    rounded = ok & (defect > _DOUBLE_ROUNDING)
    projected = stack.copy()
    if rounded.any():
        projected[rounded] = nearest_rigid(stack[rounded])
    return projected, defect, ok, reasons


def as_rigid_transform(matrix: ArrayLike, name: str = "transform") -> NDArray[np.float64]:
    """A (4, 4) rigid transform read from a config or a result, projected to exactly rigid.

    The same tolerance rule as for tracker matrices (:func:`project_rigid`).

    Raises
    ------
    InputError
        Not (4, 4), not finite, last row not ``0 0 0 1``, or a gross rotation
        defect (a scale, shear, reflection or a zero matrix), naming ``name``.
    """
    arr = np.asarray(matrix, dtype=np.float64)
    if arr.shape != (4, 4):
        raise InputError(f"{name} must have shape (4, 4), got {arr.shape}")
    projected, _, ok, reasons = project_rigid(arr[None])
    if not ok[0]:
        raise InputError(f"{name} is not a rigid transform: {reasons[0]}")
    return projected[0]


def check_rigid(
    transforms: ArrayLike, *, tolerance: float = GROSS_ROTATION_DEFECT
) -> tuple[NDArray[np.bool_], list[str]]:
    """Check that each transform is a finite proper rigid transform, up to rounding.

    Parameters
    ----------
    transforms : (N, 4, 4) array_like of float
    tolerance : float
        Largest allowed ``|R^T R - I|`` entry and ``|det R - 1|``
        (:data:`GROSS_ROTATION_DEFECT`; real trackers write about 5e-4).

    Returns
    -------
    ok : (N,) ndarray of bool
        True where the transform is finite, has last row ``0 0 0 1`` and a
        proper orthonormal rotation within ``tolerance``.
    reasons : list of str
        For each transform, "" when ok, else why not ("determinant -1.000
        (reflection)", "rotation not orthonormal (1.2e-02)", ...). Nothing is
        repaired.
    """
    stack, _ = _stack(transforms, "transforms")
    n = len(stack)
    finite = np.all(np.isfinite(stack), axis=(1, 2))
    safe = np.where(finite[:, None, None], stack, np.eye(4))
    last_row_ok = np.all(np.abs(safe[:, 3] - [0.0, 0.0, 0.0, 1.0]) <= 1e-9, axis=1)
    ortho, det = rotation_defects(safe)
    ok = finite & last_row_ok & (ortho <= tolerance) & (np.abs(det) <= tolerance)
    reasons = [""] * n
    for i in np.flatnonzero(~ok):
        if not finite[i]:
            reasons[i] = "matrix has non-finite entries"
        elif not last_row_ok[i]:
            reasons[i] = f"last row is {safe[i, 3].tolist()}, not [0, 0, 0, 1]"
        elif det[i] + 1.0 < 0:
            reasons[i] = f"improper rotation (determinant {det[i] + 1.0:.6g}, a reflection)"
        elif abs(det[i]) > tolerance:
            reasons[i] = (
                f"rotation determinant {det[i] + 1.0:.6g} differs from 1 by more than {tolerance:g}"
            )
        else:
            reasons[i] = f"rotation not orthonormal (|R^T R - I| = {ortho[i]:.3g} > {tolerance:g})"
    return ok, reasons
