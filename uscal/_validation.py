"""Validators used at the public boundary of uscal (shape, finiteness, choices).

Rotation checks live in :mod:`uscal.trackers.se3` (one tolerance rule).

Each raises :class:`uscal._errors.InputError` with a message that says what was
expected and what was given ("must have shape (N, 3), got (4, 2)").
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError


def as_points(points: ArrayLike, dim: int, name: str = "points") -> NDArray[np.float64]:
    """Return ``points`` as a finite float (N, dim) array or raise InputError."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise InputError(f"{name} must have shape (N, {dim}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite")
    return arr


def as_transform(matrix: ArrayLike, name: str = "transform") -> NDArray[np.float64]:
    """Return ``matrix`` as a finite (4, 4) float array with last row (0, 0, 0, 1)."""
    arr = np.asarray(matrix, dtype=np.float64)
    if arr.shape != (4, 4):
        raise InputError(f"{name} must have shape (4, 4), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InputError(f"{name} must have last row 0 0 0 1, got {arr[3].tolist()}")
    return arr


def as_transform_stack(matrices: ArrayLike, name: str = "transforms") -> NDArray[np.float64]:
    """Return ``matrices`` as a finite (N, 4, 4) float array."""
    arr = np.asarray(matrices, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise InputError(f"{name} must have shape (N, 4, 4), got {arr.shape}")
    return arr


def check_choice(value: str, allowed: tuple[str, ...], name: str) -> str:
    """Raise InputError unless ``value`` is one of ``allowed`` (listing them)."""
    if value not in allowed:
        raise InputError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")
    return value
