"""Numpy-only rigid-transform helpers (no scipy import, so readers start fast).

Public through :mod:`uscal.trackers.se3`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal._validation import ROTATION_TOLERANCE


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


def check_rigid(
    transforms: ArrayLike, *, tolerance: float = ROTATION_TOLERANCE
) -> tuple[NDArray[np.bool_], list[str]]:
    """Check that each transform is a finite proper rigid transform.

    Parameters
    ----------
    transforms : (N, 4, 4) array_like of float
    tolerance : float
        Largest allowed ``|R^T R - I|`` entry and ``|det R - 1|``
        (1e-4: real PLUS files are within 2e-6).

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
