"""Linear transforms in ITK transform files (.h5, .tfm, .txt), as 3D Slicer writes them.

3D Slicer saves a linear transform node as an ITK ``AffineTransform_double_3_3``
and reads one back the same way (``vtkITKTransformConverter`` of Slicer's
``vtkMRMLTransformStorageNode``). Two conventions separate the node's
``ToParent`` matrix ``T`` (what uscal and PLUS call ``ImageToProbe``) from the
file's matrix ``M``:

- ITK stores the *resampling* transform, from parent to child: the inverse of
  ``T``;
- ITK works in LPS coordinates, Slicer in RAS: ``C = diag(-1, -1, 1, 1)``
  converts one to the other (``C = inv(C)``).

So ``M = C @ inv(T) @ C`` and ``T = inv(C @ M @ C)``. The coordinates of the
PLUS frames are taken as Slicer's RAS, as SlicerIGT does with the transforms
PLUS streams, and a transform from the ``Image`` frame keeps the pixel spacing
inside the matrix (the image node is in pixels, as PLUS sends it): parented
under the loaded node, an image lands where ``uscal`` maps it.

The files are written and read through SimpleITK (ITK's own transform I/O):
``.h5`` (HDF5, Slicer's default), ``.tfm`` and ``.txt`` (ITK's text format).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError

__all__ = [
    "LPS_FROM_RAS",
    "SLICER_TRANSFORM_SUFFIXES",
    "file_matrix_from_to_parent",
    "read_slicer_transform",
    "slicer_transform_suffix",
    "to_parent_from_file_matrix",
    "write_slicer_transform",
]

LPS_FROM_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
"""RAS to LPS (and back): x and y change sign."""

SLICER_TRANSFORM_SUFFIXES = (".h5", ".tfm", ".txt")
"""ITK transform file types that SimpleITK writes and 3D Slicer loads."""


def slicer_transform_suffix(path: str | os.PathLike[str]) -> str:
    """The suffix of an ITK transform file (``.h5``, ``.tfm``, ``.txt``), or InputError."""
    suffix = Path(path).suffix.lower()
    if suffix not in SLICER_TRANSFORM_SUFFIXES:
        raise InputError(
            f"{path}: an ITK transform file must end in "
            f"{', '.join(SLICER_TRANSFORM_SUFFIXES)}, got {suffix or 'no suffix'!r}"
        )
    return suffix


def _affine(matrix: ArrayLike, name: str) -> NDArray[np.float64]:
    """``matrix`` as a finite, invertible (4, 4) affine map, or InputError."""
    try:
        arr = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a 4x4 array of numbers") from None
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be a finite 4x4 matrix, got shape {arr.shape}")
    if np.any(np.abs(arr[3] - [0.0, 0.0, 0.0, 1.0]) > 1e-9):
        raise InputError(f"{name} must have last row 0 0 0 1, got {arr[3].tolist()}")
    if abs(np.linalg.det(arr[:3, :3])) < 1e-12:
        raise InputError(f"{name} is singular (its 3x3 part has determinant 0)")
    return arr


def file_matrix_from_to_parent(to_parent: ArrayLike) -> NDArray[np.float64]:
    """The matrix an ITK file holds for a Slicer node's ``ToParent``: ``C inv(T) C``.

    Examples
    --------
    >>> m = file_matrix_from_to_parent(np.diag([0.1, 0.2, 1.0, 1.0]))
    >>> np.diag(m).tolist()
    [10.0, 5.0, 1.0, 1.0]
    """
    arr = _affine(to_parent, "ToParent")
    out = LPS_FROM_RAS @ np.linalg.inv(arr) @ LPS_FROM_RAS
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


def to_parent_from_file_matrix(file_matrix: ArrayLike) -> NDArray[np.float64]:
    """A Slicer node's ``ToParent`` from the matrix of its ITK file: ``inv(C M C)``."""
    arr = _affine(file_matrix, "the file's transform")
    out = np.linalg.inv(LPS_FROM_RAS @ arr @ LPS_FROM_RAS)
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


def write_slicer_transform(path: str | os.PathLike[str], to_parent_4x4: ArrayLike) -> None:
    """Write ``to_parent_4x4`` (``AToB``, e.g. ``ImageToProbe``) as 3D Slicer saves a transform.

    An ITK ``AffineTransform_double_3_3`` with centre 0 holding
    ``C inv(T) C`` (module docstring), through :func:`SimpleITK.WriteTransform`;
    the file type follows the suffix. Written through the output transaction
    (:func:`uscal._files.atomic_path`): all or nothing.

    Parameters
    ----------
    path : ``.h5``, ``.tfm`` or ``.txt``.
    to_parent_4x4 : (4, 4) array_like of float
        The node's ``ToParent``: maps the child frame (``Image``, px) into the
        parent frame (``Probe``, mm), in PLUS coordinates taken as RAS.

    Raises
    ------
    InputError
        Another suffix, or a matrix that is not a finite invertible affine map.
    """
    import SimpleITK as sitk

    from uscal._files import atomic_path

    slicer_transform_suffix(path)
    matrix = file_matrix_from_to_parent(to_parent_4x4)
    transform = sitk.AffineTransform(3)
    transform.SetCenter((0.0, 0.0, 0.0))
    transform.SetMatrix(tuple(float(v) for v in matrix[:3, :3].ravel()))
    transform.SetTranslation(tuple(float(v) for v in matrix[:3, 3]))
    with atomic_path(path) as tmp:
        try:
            sitk.WriteTransform(transform, str(tmp))
        except RuntimeError as exc:  # ITK's message spans lines; keep its last one
            reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else "failed"
            raise InputError(f"{path}: cannot write the transform: {reason}") from None


def _linear_part(transform: object, source: str) -> NDArray[np.float64]:
    """The (4, 4) matrix of a linear SimpleITK transform (x -> A (x - c) + c + t)."""
    import SimpleITK as sitk

    if transform.GetName() == "CompositeTransform":  # type: ignore[attr-defined]
        composite = sitk.CompositeTransform(transform)
        if composite.GetNumberOfTransforms() != 1:
            raise InputError(
                f"{source}: holds {composite.GetNumberOfTransforms()} transforms, expected one"
            )
        transform = composite.GetNthTransform(0)
    if transform.GetDimension() != 3 or not transform.IsLinear():  # type: ignore[attr-defined]
        raise InputError(
            f"{source}: not a linear 3D transform ({transform.GetName()})"  # type: ignore[attr-defined]
        )
    out = np.eye(4)
    if transform.GetName() == "AffineTransform":  # type: ignore[attr-defined]
        affine = sitk.AffineTransform(transform)
        a = np.array(affine.GetMatrix(), dtype=np.float64).reshape(3, 3)
        centre = np.array(affine.GetCenter(), dtype=np.float64)
        out[:3, :3] = a
        out[:3, 3] = np.array(affine.GetTranslation()) + centre - a @ centre
        return out
    # any other linear kind (Euler3D, Similarity3D...): its map of the origin and axes
    origin = np.array(transform.TransformPoint((0.0, 0.0, 0.0)))  # type: ignore[attr-defined]
    for axis in range(3):
        unit = tuple(float(axis == k) for k in range(3))
        out[:3, axis] = np.array(transform.TransformPoint(unit)) - origin  # type: ignore[attr-defined]
    out[:3, 3] = origin
    return out


def read_slicer_transform(path: str | os.PathLike[str]) -> NDArray[np.float64]:
    """Read an ITK transform file as 3D Slicer loads it: the node's ``ToParent`` (4, 4).

    The inverse of :func:`write_slicer_transform`: ``T = inv(C M C)``.

    Raises
    ------
    InputError
        No such file, another suffix, not an ITK transform file, or not one
        linear 3D transform.
    """
    import SimpleITK as sitk

    source = str(path)
    slicer_transform_suffix(path)
    if not Path(path).is_file():
        raise InputError(f"{source}: no such file")
    try:
        transform = sitk.ReadTransform(source)
    except RuntimeError:
        raise InputError(f"{source}: not an ITK transform file SimpleITK can read") from None
    return to_parent_from_file_matrix(_linear_part(transform, source))
