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


MAX_TRANSLATION_MM = 1e5
"""Largest translation of a transform read from a config or a result (100 m).

No tracked volume is larger; a bigger value (``1e300``) is a corrupt file, and
would turn every product with it into infinities.
"""

SPACING_RANGE_MM_PER_PX = (1e-3, 10.0)
"""Plausible pixel spacings of an ``ImageToProbe``: 1 um to 1 cm per pixel.

B-mode images run from about 0.01 mm/px (high-frequency probes) to about
1 mm/px (deep abdominal imaging); anything outside this range is not an image.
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
        Not (4, 4) numbers, not finite, last row not ``0 0 0 1``, a gross
        rotation defect (a scale, shear, reflection or a zero matrix), or a
        translation beyond :data:`MAX_TRANSLATION_MM`, naming ``name``.
    """
    arr = _matrix(matrix, name)
    projected, _, ok, reasons = project_rigid(arr[None])
    if not ok[0]:
        raise InputError(f"{name} is not a rigid transform: {reasons[0]}")
    _check_translation(arr, name)
    return projected[0]


def _matrix(matrix: ArrayLike, name: str) -> NDArray[np.float64]:
    """``matrix`` as a (4, 4) float array, or InputError (also for non-numbers)."""
    try:
        arr = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a 4x4 array of numbers") from None
    if arr.shape != (4, 4):
        raise InputError(f"{name} must have shape (4, 4), got {arr.shape}")
    return arr


def _check_translation(matrix: NDArray[np.float64], name: str) -> None:
    t = matrix[:3, 3]
    peak = float(np.max(np.abs(t)))
    norm = peak * float(np.linalg.norm(t / peak)) if peak > 0 else 0.0  # 1e300 must not overflow
    if norm > MAX_TRANSLATION_MM:
        raise InputError(
            f"{name} has a translation of {norm:.3g} mm, beyond any tracked volume "
            f"(at most {MAX_TRANSLATION_MM:g} mm)"
        )


def as_image_to_probe(
    matrix: ArrayLike,
    name: str = "ImageToProbe",
    *,
    unit_normal: bool = False,
    tolerance: float = GROSS_ROTATION_DEFECT,
) -> NDArray[np.float64]:
    """An ``ImageToProbe`` read from a config or a result: a rotation times ``diag(sx, sy, sz)``.

    ``ImageToProbe`` is not rigid: its first two columns carry the pixel
    spacings ``sx``, ``sy`` (mm/px) and its third is the image normal, a unit
    vector in uscal's files and scaled by the mean spacing in PLUS's
    (DESIGN.md, "Conventions"). The columns divided by their lengths must form
    a proper rotation within ``tolerance`` (the rule of :func:`project_rigid`:
    a rounding defect is projected to the nearest rotation, a shear or a
    reflection is refused), the spacings must lie in
    :data:`SPACING_RANGE_MM_PER_PX` and the translation within
    :data:`MAX_TRANSLATION_MM`.

    Parameters
    ----------
    matrix : (4, 4) array_like of float
        Pixels ``(u, v, 0, 1)`` to mm in Probe.
    name : how the matrix is named in messages.
    unit_normal : the third column must be a unit vector (within ``tolerance``).
    tolerance : largest rotation defect projected (1e-2; the simulator asks 1e-6).

    Returns
    -------
    (4, 4) ndarray of float
        ``R diag(sx, sy, sz)`` with ``R`` the nearest rotation, the translation
        and the column lengths as given; unchanged below double rounding.

    Raises
    ------
    InputError
        Not (4, 4) numbers, not finite, last row not ``0 0 0 1``, a spacing
        out of range (a zero matrix, ``1e300``), a gross rotation defect, a
        non-unit normal when asked, or a translation beyond 100 m.

    Examples
    --------
    >>> m = np.diag([0.1, 0.08, 1.0, 1.0])
    >>> bool(np.array_equal(as_image_to_probe(m), m))
    True
    >>> try:
    ...     as_image_to_probe(np.diag([0.1, 0.08, -1.0, 1.0]))
    ... except InputError as exc:
    ...     print(str(exc).split(": ")[1])
    improper rotation (determinant -1, a reflection)
    """
    arr = _matrix(matrix, name)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite")
    if np.any(np.abs(arr[3] - [0.0, 0.0, 0.0, 1.0]) > 1e-9):
        raise InputError(f"{name} must have last row 0 0 0 1, got {arr[3].tolist()}")
    block = arr[:3, :3]
    peak = np.max(np.abs(block), axis=0)  # scaled norms: 1e300 must not overflow to inf
    lengths = peak * np.linalg.norm(block / np.where(peak > 0, peak, 1.0), axis=0)
    low, high = SPACING_RANGE_MM_PER_PX
    for axis, length in zip("xyz", lengths, strict=True):
        if not low <= length <= high:
            what = "spacing" if axis != "z" else "normal (third column) length"
            raise InputError(
                f"{name}'s {what} s{axis} = {length:.3g} mm/px is outside "
                f"{low:g}..{high:g} mm/px (not an ultrasound image)"
            )
    if unit_normal and abs(lengths[2] - 1.0) > tolerance:
        raise InputError(
            f"{name} is not a rotation times diag(sx, sy, 1): its third column has "
            f"length {lengths[2]:.6g}, not 1"
        )
    unscaled = np.eye(4)
    unscaled[:3, :3] = arr[:3, :3] / lengths
    projected, _, ok, reasons = project_rigid(unscaled[None], tolerance=tolerance)
    if not ok[0]:
        raise InputError(f"{name} is not a rotation times diag(sx, sy, sz): {reasons[0]}")
    _check_translation(arr, name)
    out = arr.copy()
    out[:3, :3] = projected[0, :3, :3] * lengths
    if np.array_equal(projected[0], unscaled):
        return arr  # exact already: keep it bit for bit
    return out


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


def project_scaled_rigid(
    transforms: ArrayLike, *, tolerance: float = GROSS_ROTATION_DEFECT
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], list[str]]:
    """:func:`project_rigid` for per-frame transforms from a pixel frame (``ImageToReference``).

    Such a matrix is a rotation times ``diag(sx, sy, sz)`` (its columns carry
    the pixel spacings, DESIGN.md "Conventions"): the columns divided by their
    lengths are checked and projected with the tracker matrices' rule, and the
    lengths are put back. A zero or non-finite column makes the frame invalid.

    Returns
    -------
    projected, defect, ok, reasons
        As :func:`project_rigid`; ``defect`` is that of the unscaled rotation.
    """
    stack, _ = _stack(transforms, "transforms")
    finite = np.all(np.isfinite(stack), axis=(1, 2))
    safe = np.where(finite[:, None, None], stack, np.eye(4))
    lengths = np.linalg.norm(safe[:, :3, :3], axis=1)  # (N, 3) column lengths
    scaled = np.all(lengths > 0, axis=1)
    unscaled = safe.copy()
    unscaled[:, :3, :3] /= np.where(scaled[:, None], lengths, 1.0)[:, None, :]
    projected, defect, ok, reasons = project_rigid(unscaled, tolerance=tolerance)
    for i in np.flatnonzero(~(finite & scaled)):
        reasons[i] = "matrix has non-finite entries" if not finite[i] else "a zero column"
    ok = ok & finite & scaled
    out = stack.copy()
    moved = ok & np.any(projected != unscaled, axis=(1, 2))  # exact stays bit for bit
    out[moved, :3, :3] = projected[moved, :3, :3] * lengths[moved, None, :]
    return out, np.where(finite, defect, np.nan), ok, reasons


def is_pixel_frame(frame: str) -> bool:
    """A frame in pixels (``Image``, ``TransducerOriginPixel``): its transforms carry a scale."""
    return "Image" in frame or "Pixel" in frame


def project_tracked(
    name: str, transforms: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], list[str]]:
    """The rule for the per-frame transform ``name`` of a sequence, by its frames.

    A transform from a pixel frame (``ImageToProbe``, ``ImageToReference`` of a
    calibrated sequence) carries the spacing: :func:`project_scaled_rigid`;
    every other one maps mm to mm: :func:`project_rigid`.
    """
    from uscal.trackers.repository import split_transform_name

    try:
        from_frame, to_frame = split_transform_name(name)
    except InputError:
        from_frame = to_frame = ""
    if is_pixel_frame(from_frame) and not is_pixel_frame(to_frame):
        return project_scaled_rigid(transforms)
    return project_rigid(transforms)
