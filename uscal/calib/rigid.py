"""Closed-form rigid registration of corresponding 3D point sets (unit quaternions).

Given source points ``p_i`` and target points ``x_i`` that correspond by index,
:func:`register_rigid` finds the rotation R (det +1) and translation t that
minimise the (weighted) mean squared residual

    f(q) = sum_i w_i |x_i - (R p_i + t)|^2 / sum_i w_i         (seed thesis eq. 4.13)

by the closed form of Horn (1987) and Besl & McKay (1992): the rotation is the
unit quaternion that is the eigenvector of the largest eigenvalue of the
symmetric 4x4 matrix Q built from the cross-covariance of the centred point
sets (eqs. 4.14-4.19); the translation follows from the centroids (eq. 4.20).
A unit quaternion always gives a proper rotation, so noisy or nearly planar
data never return a reflection (the plain SVD of Arun et al. 1987 needs a sign
correction for that).

The seed thesis calls ``f(q)`` of eq. 4.13 an "RMSE" and reports it in mm, but
it is a mean *squared* residual (mm^2). :class:`RigidRegistration` gives both:
``mean_squared_mm2`` (eq. 4.13 as printed) and ``rms_mm`` = sqrt of it (the
root mean square distance), alongside the per-point residual distances.

References
----------
B. K. P. Horn, "Closed-form solution of absolute orientation using unit
quaternions", J. Opt. Soc. Am. A 4(4):629-642, 1987. doi:10.1364/JOSAA.4.000629
P. J. Besl and N. D. McKay, "A method for registration of 3-D shapes",
IEEE Trans. PAMI 14(2):239-256, 1992, section III.C. doi:10.1109/34.121791
Seed thesis, section 4 (N-wire calibration), eqs. 4.12-4.21.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal._validation import as_points
from uscal.trackers.se3 import rotation_from_quaternion

logger = logging.getLogger(__name__)

__all__ = ["RigidRegistration", "quaternion_to_matrix", "register_rigid"]

COLLINEAR_RTOL = 1e-6
"""Default: point sets whose second principal spread is below this fraction of
the first are treated as collinear (rotation about the line undetermined)."""


@dataclass(frozen=True, slots=True)
class RigidRegistration:
    """Result of :func:`register_rigid`.

    Attributes
    ----------
    source_to_target : (4, 4) ndarray of float
        ``p_target = source_to_target @ p_source`` (homogeneous), rotation proper
        (det +1), translation in mm.
    residuals_mm : (N,) ndarray of float, mm
        ``|x_i - (R p_i + t)|`` per point pair (all points, whatever their weight).
    rms_mm : float, mm
        Root of the weighted mean squared residual: ``sqrt(mean_squared_mm2)``.
    mean_squared_mm2 : float, mm^2
        The weighted mean squared residual f(q) of seed thesis eq. 4.13 (the
        thesis's "RMSE", which is in mm^2, not mm).
    mean_mm : float, mm
        Weighted mean residual distance (PLUS's ``Error`` of a landmark registration).
    max_mm : float, mm
        Largest residual distance over points with positive weight.
    quaternion_wxyz : (4,) ndarray of float
        The rotation as a unit quaternion, scalar first, ``q0 >= 0`` (thesis eq. 4.12).
    eigenvalues : (4,) ndarray of float, mm^2
        Eigenvalues of the 4x4 matrix Q (eq. 4.19), descending; a largest
        eigenvalue close to the second means a poorly determined rotation.
    spread_singular_values_mm : (3,) ndarray of float, mm
        RMS spread of the centred source points along their principal axes,
        descending (the second one is zero for collinear points).
    """

    source_to_target: NDArray[np.float64]
    residuals_mm: NDArray[np.float64]
    rms_mm: float
    mean_squared_mm2: float
    mean_mm: float
    max_mm: float
    quaternion_wxyz: NDArray[np.float64]
    eigenvalues: NDArray[np.float64]
    spread_singular_values_mm: NDArray[np.float64]

    @property
    def rotation(self) -> NDArray[np.float64]:
        """(3, 3) rotation part of :attr:`source_to_target`."""
        return self.source_to_target[:3, :3]

    @property
    def translation_mm(self) -> NDArray[np.float64]:
        """(3,) translation part of :attr:`source_to_target`, mm."""
        return self.source_to_target[:3, 3]

    @property
    def n_points(self) -> int:
        """Number of point pairs N."""
        return int(self.residuals_mm.shape[0])

    def apply(self, points_mm: ArrayLike) -> NDArray[np.float64]:
        """Map (M, 3) source-frame points into the target frame, mm."""
        pts = as_points(points_mm, 3, "points_mm")
        return pts @ self.rotation.T + self.translation_mm

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form (lists and floats) for JSON output."""
        return {
            "source_to_target": self.source_to_target.tolist(),
            "residuals_mm": self.residuals_mm.tolist(),
            "rms_mm": self.rms_mm,
            "mean_squared_mm2": self.mean_squared_mm2,
            "mean_mm": self.mean_mm,
            "max_mm": self.max_mm,
            "quaternion_wxyz": self.quaternion_wxyz.tolist(),
        }


def quaternion_to_matrix(q_wxyz: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of a quaternion ``[q0, q1, q2, q3]`` (scalar first), normalised first.

    The old name of ``rotation_from_quaternion(q_wxyz, order="wxyz")``
    (:func:`uscal.trackers.se3.rotation_from_quaternion`, seed thesis eq. 4.12),
    kept for one release.
    """
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape != (4,):
        raise InputError(f"q_wxyz must have shape (4,), got {q.shape}")
    return rotation_from_quaternion(q, order="wxyz")


def _check_weights(weights: ArrayLike | None, n: int) -> NDArray[np.float64]:
    if weights is None:
        return np.full(n, 1.0 / n)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise InputError(f"weights must have shape ({n},), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InputError("weights must be finite and non-negative")
    total = float(w.sum())
    if total <= 0.0:
        raise InputError("weights must not all be zero")
    return w / total


def _spread(points: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weighted RMS spread of centred points along their principal axes (desc.)."""
    mu = w @ points
    centred = (points - mu) * np.sqrt(w)[:, None]
    return np.linalg.svd(centred, compute_uv=False)


def _quaternion_from_cross_covariance(
    s: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Optimal unit quaternion (wxyz, q0 >= 0) and Q's eigenvalues (ascending) from S.

    ``S`` is the (3, 3) cross-covariance of eq. 4.16 (source rows, target columns).
    """
    a = s - s.T  # [eqn. 4.17]
    delta = np.array([a[1, 2], a[2, 0], a[0, 1]])  # [eqn. 4.18]
    trace = np.trace(s)
    q_mat = np.empty((4, 4))  # [eqn. 4.19]
    q_mat[0, 0] = trace
    q_mat[0, 1:] = delta
    q_mat[1:, 0] = delta
    q_mat[1:, 1:] = s + s.T - trace * np.eye(3)
    eigvals, eigvecs = np.linalg.eigh(q_mat)  # ascending
    q = eigvecs[:, -1]
    if q[0] < 0:
        q = -q  # the thesis's convention q0 >= 0 (q and -q are the same rotation)
    return q, eigvals


def register_rigid(
    source_mm: ArrayLike,
    target_mm: ArrayLike,
    *,
    weights: ArrayLike | None = None,
    collinear_rtol: float = COLLINEAR_RTOL,
) -> RigidRegistration:
    """Rigid transform that best maps ``source_mm`` onto ``target_mm`` (least squares).

    Parameters
    ----------
    source_mm : (N, 3) array_like of float, mm
        Points in the source frame (e.g. landmarks in ``Phantom``).
    target_mm : (N, 3) array_like of float, mm
        The corresponding points in the target frame (e.g. stylus tips in ``Reference``).
    weights : (N,) array_like of float, optional
        Non-negative weight per pair (normalised to sum 1); default equal.
        A zero weight drops the pair from the fit but it still gets a residual.
    collinear_rtol : float
        Refuse point sets whose second principal spread is below this fraction
        of the first (collinear: the rotation about the line is undetermined).

    Returns
    -------
    RigidRegistration
        ``source_to_target`` (4, 4) with a proper rotation, residuals per pair,
        RMS, mean, max and the thesis's mean squared residual (mm^2).

    Raises
    ------
    InputError
        Shapes differ or are not (N, 3), values not finite, bad weights.
    DegenerateDataError
        Fewer than 3 pairs with positive weight, or source or target points
        collinear (coincident): the message gives the rank and the spread ratio.

    Notes
    -----
    With centroids ``mu_p = sum w_i p_i`` and ``mu_x = sum w_i x_i`` (eqs.
    4.14-4.15), the cross-covariance ``S = sum w_i (p_i - mu_p)(x_i - mu_x)^T``
    (eq. 4.16), ``A = S - S^T`` (eq. 4.17), ``Delta = [A23, A31, A12]``
    (eq. 4.18) and

        Q = [[tr S, Delta^T], [Delta, S + S^T - tr(S) I3]]          (eq. 4.19)

    the optimal rotation is the unit eigenvector of Q's largest eigenvalue read
    as ``[q0, q1, q2, q3]`` (eq. 4.12) and ``t = mu_x - R mu_p`` (eq. 4.20);
    ``source_to_target = [[R, t], [0, 1]]`` (eq. 4.21). Coplanar points (three
    or more, not collinear) determine the transform uniquely.

    References
    ----------
    Horn 1987, doi:10.1364/JOSAA.4.000629; Besl & McKay 1992,
    doi:10.1109/34.121791; seed thesis eqs. 4.12-4.21.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> rng = np.random.default_rng(0)
    >>> source = rng.uniform(-50, 50, (8, 3))
    >>> rot = Rotation.from_euler("xyz", [30, -20, 75], degrees=True).as_matrix()
    >>> target = source @ rot.T + [10.0, -5.0, 120.0]
    >>> reg = register_rigid(source, target)
    >>> bool(np.allclose(reg.rotation, rot)), round(reg.rms_mm, 9)
    (True, 0.0)
    """
    p = as_points(source_mm, 3, "source_mm")
    x = as_points(target_mm, 3, "target_mm")
    if p.shape != x.shape:
        raise InputError(
            f"source_mm and target_mm must have the same shape, got {p.shape} and {x.shape}"
        )
    n = p.shape[0]
    if n == 0:
        raise DegenerateDataError("rigid registration needs at least 3 point pairs, got 0")
    w = _check_weights(weights, n)
    n_used = int(np.count_nonzero(w > 0))
    if n_used < 3:
        raise DegenerateDataError(
            f"rigid registration needs at least 3 point pairs (with positive weight), got {n_used}"
        )
    for name, pts in (("source", p), ("target", x)):
        sv = _spread(pts, w)
        scale = max(float(sv[0]), float(np.abs(pts).max()) * 1e-12, 1e-300)
        ratio = float(sv[1] / scale)
        if ratio < collinear_rtol:
            rank = int(np.count_nonzero(sv > collinear_rtol * scale))
            raise DegenerateDataError(
                f"rigid registration: {name} points are collinear or coincident "
                f"(rank {rank} of the centred points, spread ratio {ratio:.3g} "
                f"< {collinear_rtol:g}): the rotation is undetermined"
            )
    spread_p = _spread(p, w)

    mu_p = w @ p  # [eqn. 4.14]
    mu_x = w @ x  # [eqn. 4.15]
    # S = sum_i w_i (p_i - mu_p)(x_i - mu_x)^T   [eqn. 4.16]
    s = ((p - mu_p) * w[:, None]).T @ (x - mu_x)
    q, eigvals = _quaternion_from_cross_covariance(s)
    rotation = rotation_from_quaternion(q, order="wxyz")  # [eqn. 4.12]
    translation = mu_x - rotation @ mu_p  # [eqn. 4.20]

    source_to_target = np.eye(4)  # [eqn. 4.21]
    source_to_target[:3, :3] = rotation
    source_to_target[:3, 3] = translation

    diff = x - (p @ rotation.T + translation)
    residuals = np.linalg.norm(diff, axis=1)
    mean_sq = float(w @ residuals**2)  # f(q), [eqn. 4.13] (mm^2)
    gap = float(eigvals[-1] - eigvals[-2])
    if gap <= 1e-9 * max(abs(float(eigvals[-1])), 1e-300):
        logger.warning(
            "rigid registration: the two largest eigenvalues of Q are nearly equal "
            "(gap %.3g): the rotation is poorly determined",
            gap,
        )
    return RigidRegistration(
        source_to_target=source_to_target,
        residuals_mm=residuals,
        rms_mm=float(np.sqrt(mean_sq)),
        mean_squared_mm2=mean_sq,
        mean_mm=float(w @ residuals),
        max_mm=float(residuals[w > 0].max()),
        quaternion_wxyz=q,
        eigenvalues=eigvals[::-1].copy(),
        spread_singular_values_mm=spread_p,
    )
