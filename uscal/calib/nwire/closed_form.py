"""Closed-form ImageToProbe from middle-wire points: PLUS's affine fit and Besl/Horn.

Both methods take pairs (image point p2 in px, middle-wire point in the Probe
frame in mm), one pair per frame and N-wire pattern (see
:mod:`uscal.calib.nwire.middle_wire`).

- :func:`affine_lsq` is what PLUS does
  (``ComputeImageToProbeTransformByLinearLeastSquaresMethod`` with
  ``PlusMath::RemoveOutliersFromLSQR``): each row of ImageToProbe is solved
  separately as ``x_probe = a u + b v + c`` by least squares, with iterative
  3-sigma trimming of equations; a frame is an outlier when any of its
  equations was trimmed in any row. The result is an unconstrained affine map
  (independent scales and a shear).
- :func:`besl_fit` is the seed thesis's method (eqs. 4.12-4.21): the image
  points are scaled to mm with a known spacing and registered rigidly onto the
  Probe-frame points with unit quaternions (:func:`uscal.calib.rigid.register_rigid`),
  so the rotation is exactly orthogonal. The spacing comes from the affine fit,
  or, for a single image, from the all-wire nonlinear fit of that image.

In both, the third column of ImageToProbe is the unit normal
``normalize(c0 x c1)`` (DESIGN.md; PLUS scales it by the mean spacing, which
the PLUS export does).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal._validation import as_points
from uscal.calib.rigid import RigidRegistration, register_rigid

logger = logging.getLogger(__name__)

__all__ = ["AffineFit", "BeslFit", "affine_lsq", "besl_fit", "complete_image_to_probe"]

MIN_FRAMES_AFFINE = 10
"""PLUS needs at least 10 calibration frames for the linear fit."""

MAX_CONDITION_AFFINE = 1e6
"""Largest condition number of the column-normalised design [u v 1] accepted."""


def complete_image_to_probe(
    c0: NDArray[np.float64], c1: NDArray[np.float64], t: NDArray[np.float64]
) -> NDArray[np.float64]:
    """ImageToProbe (4, 4) from its first two columns and translation; third = unit normal."""
    m = np.eye(4)
    m[:3, 0] = c0
    m[:3, 1] = c1
    normal = np.cross(c0, c1)
    m[:3, 2] = normal / np.linalg.norm(normal)
    m[:3, 3] = t
    return m


@dataclass(frozen=True, slots=True)
class AffineFit:
    """Result of :func:`affine_lsq`.

    Attributes
    ----------
    image_to_probe : (4, 4) ndarray of float
        Affine ImageToProbe (px -> mm); third column the unit normal of the
        first two (not orthogonal in general, as PLUS's linear result).
    spacing_mm_per_px : (2,) ndarray of float
        Lengths of the first two columns (sx, sy), mm/px.
    axes_angle_deg : float
        Angle between the first two columns (90 for an orthogonal map).
    inlier_rows : (3, M) ndarray of bool
        Equations kept per output row x, y, z after the 3-sigma trimming.
    frame_outlier : (M,) ndarray of bool
        Per equation: its frame had an equation trimmed in some row (PLUS
        ``UpdateNonOutlierData``).
    condition_number : float
        Of the column-normalised design matrix [u v 1].
    n_frames : int
        Distinct frames among the equations.
    """

    image_to_probe: NDArray[np.float64]
    spacing_mm_per_px: NDArray[np.float64]
    axes_angle_deg: float
    inlier_rows: NDArray[np.bool_]
    frame_outlier: NDArray[np.bool_]
    condition_number: float
    n_frames: int


def _trimmed_lstsq(
    design: NDArray[np.float64], target: NDArray[np.float64], n_sigma: float, min_equations: int
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Least squares with iterative n-sigma trimming (PLUS ``RemoveOutliersFromLSQR``)."""
    keep = np.ones(len(target), dtype=bool)
    while True:
        coef, *_ = np.linalg.lstsq(design[keep], target[keep], rcond=None)
        if np.count_nonzero(keep) <= min_equations:
            break
        res = design[keep] @ coef - target[keep]
        mean, std = res.mean(), res.std()  # population std, as PLUS
        bad = np.abs(res - mean) >= n_sigma * std
        if std <= 1e-9 or not bad.any():  # residuals at round-off: nothing to trim
            break
        idx = np.flatnonzero(keep)
        keep[idx[bad]] = False
    return coef, keep


def affine_lsq(
    image_px: ArrayLike,
    probe_mm: ArrayLike,
    frame_index: ArrayLike,
    *,
    n_sigma: float = 3.0,
    min_equations: int = 8,
    min_frames: int = MIN_FRAMES_AFFINE,
    max_condition: float = MAX_CONDITION_AFFINE,
) -> AffineFit:
    """PLUS-style affine ImageToProbe by per-row least squares with 3-sigma trimming.

    Parameters
    ----------
    image_px : (M, 2) array_like of float, px
        Middle-wire image points p2 (Image frame).
    probe_mm : (M, 3) array_like of float, mm
        The corresponding middle-wire points in the Probe frame.
    frame_index : (M,) array_like of int
        Frame of each equation (for the whole-frame outlier flag).
    n_sigma : float
        Trimming threshold: drop equations with ``|r - mean(r)| >= n_sigma std(r)``.
    min_equations : int
        Stop trimming when this many equations (or fewer) remain (PLUS: 8).
    min_frames : int
        Refuse fewer distinct frames (PLUS: 10).
    max_condition : float
        Refuse a design whose column-normalised condition number exceeds this.

    Returns
    -------
    AffineFit

    Raises
    ------
    InputError
        Shapes do not match or values are not finite.
    DegenerateDataError
        Fewer than ``min_frames`` frames, or image points (nearly) collinear:
        the message gives the count or the condition number.

    Notes
    -----
    Row r of ImageToProbe solves ``x_r = a_r u + b_r v + c_r`` over all
    equations (``vnl_lsqr`` in PLUS); the trimming repeats until no equation
    is dropped (``PlusMath::RemoveOutliersFromLSQR``, population std).
    """
    uv = as_points(image_px, 2, "image_px")
    xyz = as_points(probe_mm, 3, "probe_mm")
    frames = np.asarray(frame_index)
    if len(uv) != len(xyz) or frames.shape != (len(uv),):
        raise InputError(
            f"image_px, probe_mm and frame_index must have the same length, got "
            f"{len(uv)}, {len(xyz)} and {frames.shape}"
        )
    n_frames = len(np.unique(frames))
    if n_frames < min_frames:
        raise DegenerateDataError(
            f"the linear (affine) calibration needs at least {min_frames} frames with "
            f"segmented N-wires, got {n_frames}"
        )
    design = np.column_stack([uv, np.ones(len(uv))])
    norms = np.linalg.norm(design, axis=0)
    cond = float(np.linalg.cond(design / norms))
    if not np.isfinite(cond) or cond > max_condition:
        raise DegenerateDataError(
            f"the linear (affine) calibration is ill-conditioned: the image points are "
            f"(nearly) collinear (condition number {cond:.3g} > {max_condition:.3g})"
        )
    coefs = np.empty((3, 3))
    inliers = np.empty((3, len(uv)), dtype=bool)
    for row in range(3):
        coefs[row], inliers[row] = _trimmed_lstsq(design, xyz[:, row], n_sigma, min_equations)
    bad_frames = np.unique(frames[~inliers.all(axis=0)])
    frame_outlier = np.isin(frames, bad_frames)
    c0, c1, t = coefs[:, 0], coefs[:, 1], coefs[:, 2]
    m = complete_image_to_probe(c0, c1, t)
    spacing = np.array([np.linalg.norm(c0), np.linalg.norm(c1)])
    angle = float(np.degrees(np.arccos(np.clip(c0 @ c1 / (spacing[0] * spacing[1]), -1, 1))))
    if abs(angle - 90.0) > 1.0:
        logger.warning("linear calibration: image axes at %.2f deg (over 1 deg from 90)", angle)
    return AffineFit(
        image_to_probe=m,
        spacing_mm_per_px=spacing,
        axes_angle_deg=angle,
        inlier_rows=inliers,
        frame_outlier=frame_outlier,
        condition_number=cond,
        n_frames=n_frames,
    )


@dataclass(frozen=True, slots=True)
class BeslFit:
    """Result of :func:`besl_fit`.

    Attributes
    ----------
    image_to_probe : (4, 4) ndarray of float
        ``ImageMmToProbe @ diag(sx, sy, 1, 1)``: orthogonal rotation, unit third column.
    spacing_mm_per_px : (2,) ndarray of float
        The spacing used to scale the image points (sx, sy), mm/px.
    registration : RigidRegistration
        The rigid fit of image-mm points onto Probe-frame points; its
        ``mean_squared_mm2`` is the thesis's "RMSE" of eq. 4.13 (mm^2).
    """

    image_to_probe: NDArray[np.float64]
    spacing_mm_per_px: NDArray[np.float64]
    registration: RigidRegistration


def besl_fit(
    image_px: ArrayLike,
    probe_mm: ArrayLike,
    *,
    spacing_mm_per_px: ArrayLike,
    max_condition: float = MAX_CONDITION_AFFINE,
) -> BeslFit:
    """Rigid (Besl-McKay / Horn) ImageToProbe for a known pixel spacing.

    Parameters
    ----------
    image_px : (M, 2) array_like of float, px
        Middle-wire image points (M >= 3, not collinear).
    probe_mm : (M, 3) array_like of float, mm
        The corresponding middle-wire points, Probe frame.
    spacing_mm_per_px : (2,) array_like of float
        (sx, sy) in mm/px, e.g. from :func:`affine_lsq`.
    max_condition : float
        Refuse image points whose spread (largest over smallest principal
        axis) exceeds this: nearly collinear points leave the rotation undetermined.

    Returns
    -------
    BeslFit

    Raises
    ------
    InputError
        Bad shapes or a non-positive spacing.
    DegenerateDataError
        Fewer than 3 pairs, or (nearly) collinear points, with the condition number.

    Notes
    -----
    Image points become ``(u sx, v sy, 0)`` mm in an "image-mm" frame; the
    unit-quaternion closed form (seed thesis eqs. 4.12-4.21) gives
    ``ImageMmToProbe``, and ``ImageToProbe = ImageMmToProbe @ diag(sx, sy, 1, 1)``.
    """
    uv = as_points(image_px, 2, "image_px")
    xyz = as_points(probe_mm, 3, "probe_mm")
    spacing = np.asarray(spacing_mm_per_px, dtype=np.float64).reshape(-1)
    if spacing.shape != (2,) or not np.all(np.isfinite(spacing)) or np.any(spacing <= 0):
        raise InputError(f"spacing_mm_per_px must be two positive numbers, got {spacing.tolist()}")
    if len(uv) != len(xyz):
        raise InputError(
            f"image_px and probe_mm must have the same length, got {len(uv)} and {len(xyz)}"
        )
    if len(uv) < 3:
        raise DegenerateDataError(f"Besl/Horn calibration needs 3 points or more, got {len(uv)}")
    image_mm = np.column_stack([uv * spacing, np.zeros(len(uv))])
    sv = np.linalg.svd(image_mm[:, :2] - image_mm[:, :2].mean(axis=0), compute_uv=False)
    cond = float(sv[0] / sv[1]) if sv[1] > 0 else float("inf")
    if not cond <= max_condition:
        raise DegenerateDataError(
            f"the Besl/Horn calibration is ill-conditioned: the middle-wire image points are "
            f"(nearly) collinear (condition number {cond:.3g} > {max_condition:.3g})"
        )
    reg = register_rigid(image_mm, xyz)
    m = reg.source_to_target @ np.diag([spacing[0], spacing[1], 1.0, 1.0])
    return BeslFit(image_to_probe=m, spacing_mm_per_px=spacing.copy(), registration=reg)
