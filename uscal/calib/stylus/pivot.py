"""Stylus pivot calibration: the tip offset in the marker frame from a pivoting stylus.

While the stylus tip rests in a divot and the shaft swings, every tracked pose
``StylusToReference = [[R_i, t_i], [0, 1]]`` maps the (unknown, constant) tip
position ``p_tip`` of the ``Stylus`` marker frame onto the (unknown, constant)
pivot point ``p_pivot`` of the ``Reference`` frame:

    R_i p_tip + t_i = p_pivot   <=>   [R_i | -I] [p_tip; p_pivot] = -t_i

Stacking three rows per pose gives the *algebraic one-step* least-squares
problem of Yaniv (2015), which PLUS solves with an iterative 3-sigma row
rejection (``vtkIGSIOPivotCalibrationAlgo::GetPivotPointPosition``); uscal
rejects whole poses by their residual distance at the same false-rejection
rate, which does not depend on the orientation of the reference frame. The
*sphere-fitting* variant fits a sphere to the marker origins ``t_i`` (centre =
pivot point, radius = tip distance) and then averages ``R_i^T (p_pivot - t_i)``.

:func:`calibrate_pivots` solves the same system for several pivot points at
once (one per dwell segment of a landmark recording) with one shared tip.

Error figures are distances of the reconstructed tip ``R_i p_tip + t_i`` from
the pivot point over the poses kept: mean (PLUS's ``Error`` of
StylusTipToStylus), RMS and max. The poses must swing the shaft in two
directions: :func:`calibrate_pivot` refuses recordings whose angular range is
too small, or whose rotations leave a direction of the tip undetermined
(a swing in one plane, a spin about the shaft).

The ``StylusTip`` frame follows PLUS: origin at the tip, +Z along the tip
offset (from the marker towards the tip, so -Z points to the marker), Y =
Z x x_hat (Z x y_hat when Z is within 20 degrees of x_hat), X = Y x Z.

References
----------
Z. Yaniv, "Which pivot calibration?", Proc. SPIE 9415, Medical Imaging 2015,
94152D. doi:10.1117/12.2081348
PLUS toolkit / IGSIO ``vtkIGSIOPivotCalibrationAlgo`` (orientation convention,
3-sigma rejection, ``MinimumOrientationDifferenceDeg`` = 15 degrees).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal._validation import as_transform_stack, check_choice
from uscal.calib.stylus._swing import _check_swing, _tilt_spread, angular_range_deg, shaft_range_deg
from uscal.trackers.se3 import project_rigid

logger = logging.getLogger(__name__)

__all__ = [
    "PIVOT_METHODS",
    "MultiPivotCalibration",
    "PivotCalibration",
    "angular_range_deg",
    "calibrate_pivot",
    "calibrate_pivots",
    "shaft_range_deg",
    "stylus_tip_to_stylus",
]

PIVOT_METHODS = ("algebraic", "sphere")
"""Pivot calibration methods: Yaniv's algebraic one-step and sphere fitting."""

MIN_SWING_DEG = 15.0
"""Default smallest angular range of the poses (PLUS's MinimumOrientationDifferenceDeg)."""

MIN_SPREAD_DEG = 2.0
"""Default smallest RMS tilt of the poses in their least-determined direction."""

MIN_POSES = 10
"""Default smallest number of poses for a pivot calibration."""

_SIGMA_FLOOR_MM = 1e-4
_PARALLEL_DEG = 20.0


def stylus_tip_to_stylus(tip_mm: ArrayLike) -> NDArray[np.float64]:
    """StylusTipToStylus (4, 4) for a tip offset, with PLUS's axis convention.

    Parameters
    ----------
    tip_mm : (3,) array_like of float, mm
        The tip position in the ``Stylus`` (marker) frame.

    Returns
    -------
    (4, 4) ndarray of float
        Translation ``tip_mm``; rotation columns X, Y, Z with Z =
        ``tip / |tip|``, Y = ``normalize(Z x x_hat)`` (or ``Z x y_hat`` when Z
        is within 20 degrees of +-x_hat), X = ``Y x Z`` (IGSIO
        ``DoPivotCalibrationInternal``). -Z points from the tip to the marker.

    Notes
    -----
    Older PLUS configs (e.g. ``PlusDeviceSet_fCal_Sim_RecordPhantomLandmarks.xml``,
    2009) put the shaft along X instead; only the translation (the tip) matters
    for landmark registration.
    """
    tip = np.asarray(tip_mm, dtype=np.float64)
    if tip.shape != (3,) or not np.all(np.isfinite(tip)):
        raise InputError(f"tip_mm must be a finite (3,) vector, got shape {tip.shape}")
    norm = float(np.linalg.norm(tip))
    if norm == 0.0:
        raise InputError("tip_mm must not be zero: the tip frame's Z axis is undefined")
    z = tip / norm
    angle = np.degrees(np.arccos(np.clip(abs(z[0]), 0.0, 1.0)))
    other = np.array([1.0, 0.0, 0.0]) if angle > _PARALLEL_DEG else np.array([0.0, 1.0, 0.0])
    y = np.cross(z, other)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = x, y, z, tip
    return out


@dataclass(frozen=True, slots=True)
class PivotCalibration:
    """Result of :func:`calibrate_pivot`.

    Attributes
    ----------
    tip_mm : (3,) ndarray of float, mm
        Tip position in the ``Stylus`` (marker) frame.
    pivot_mm : (3,) ndarray of float, mm
        Pivot point in the ``Reference`` frame.
    residuals_mm : (N,) ndarray of float, mm
        ``|R_i tip + t_i - pivot|`` for every pose (outliers included).
    inliers : (N,) ndarray of bool
        Poses kept by the outlier rejection.
    mean_mm, rms_mm, max_mm : float, mm
        Residual distance statistics over the inliers; ``mean_mm`` is PLUS's
        ``Error`` of StylusTipToStylus.
    tip_sd_mm : (3,) ndarray of float, mm
        Standard error of ``tip_mm`` per axis from the least-squares
        covariance (assumes independent row errors; tracker errors correlated
        over time make the true error larger).
    angular_range_deg : float, degrees
        Largest rotation between two inlier poses (spin about the shaft included).
    shaft_range_deg : float, degrees
        Largest angle between the shaft directions of two inlier poses (the
        cone the shaft swept; spin about the shaft does not count).
    weakest_spread_deg : float, degrees
        RMS tilt of the inlier poses in their least-determined direction
        (0 for a swing in one plane or a spin about the shaft).
    condition_number : float
        2-norm condition number of the stacked system ``[R_i | -I]``.
    method : str
        ``"algebraic"`` or ``"sphere"``.
    """

    tip_mm: NDArray[np.float64]
    pivot_mm: NDArray[np.float64]
    residuals_mm: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    mean_mm: float
    rms_mm: float
    max_mm: float
    tip_sd_mm: NDArray[np.float64]
    angular_range_deg: float
    shaft_range_deg: float
    weakest_spread_deg: float
    condition_number: float
    method: str

    @property
    def n_poses(self) -> int:
        """Number of poses given."""
        return int(self.inliers.shape[0])

    @property
    def n_outliers(self) -> int:
        """Number of poses rejected."""
        return int(np.count_nonzero(~self.inliers))

    @property
    def stylus_tip_to_stylus(self) -> NDArray[np.float64]:
        """StylusTipToStylus (4, 4) with PLUS's axis convention (:func:`stylus_tip_to_stylus`)."""
        return stylus_tip_to_stylus(self.tip_mm)

    def to_dict(self) -> dict[str, Any]:
        """The ``uscal.pivot/1`` JSON content (without file provenance)."""
        return {
            "schema": "uscal.pivot/1",
            "StylusTipToStylus": self.stylus_tip_to_stylus.tolist(),
            "tip_mm": self.tip_mm.tolist(),
            "tip_sd_mm": self.tip_sd_mm.tolist(),
            "pivot_point_reference_mm": self.pivot_mm.tolist(),
            "method": self.method,
            "error_mm": self.mean_mm,
            "residual_mm": {"mean": self.mean_mm, "rms": self.rms_mm, "max": self.max_mm},
            "poses": {
                "total": self.n_poses,
                "used": self.n_poses - self.n_outliers,
                "outliers": self.n_outliers,
            },
            "angular_range_deg": self.angular_range_deg,
            "shaft_range_deg": self.shaft_range_deg,
            "weakest_spread_deg": self.weakest_spread_deg,
            "condition_number": self.condition_number,
        }


@dataclass(frozen=True, slots=True)
class MultiPivotCalibration:
    """Result of :func:`calibrate_pivots`: one shared tip, one pivot point per segment.

    Attributes
    ----------
    tip_mm : (3,) ndarray of float, mm
        Tip in the ``Stylus`` frame (estimated, or as given when fixed).
    pivots_mm : (K, 3) ndarray of float, mm
        Pivot point of each segment, ``Reference`` frame.
    residuals_mm : (N,) ndarray of float, mm
        Distance of each pose's reconstructed tip from its segment's pivot point.
    inliers : (N,) ndarray of bool
        Poses kept by the outlier rejection.
    segment_mean_mm, segment_rms_mm, segment_max_mm : (K,) ndarray of float, mm
        Residual statistics per segment over its inliers.
    segment_pivot_sd_mm : (K,) ndarray of float, mm
        Standard error of each pivot point (root of the covariance trace).
    tip_sd_mm : (3,) ndarray of float, mm
        Standard error of the tip per axis (zeros when the tip was given).
    tip_estimated : bool
        Whether the tip was estimated (False: the given tip was used).
    weakest_spread_deg : float, degrees
        RMS tilt of the inlier poses (centred per segment) in the least-determined direction.
    """

    tip_mm: NDArray[np.float64]
    pivots_mm: NDArray[np.float64]
    residuals_mm: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    segment_mean_mm: NDArray[np.float64]
    segment_rms_mm: NDArray[np.float64]
    segment_max_mm: NDArray[np.float64]
    segment_pivot_sd_mm: NDArray[np.float64]
    tip_sd_mm: NDArray[np.float64]
    tip_estimated: bool
    weakest_spread_deg: float


def _check_poses(stylus_to_reference: ArrayLike) -> NDArray[np.float64]:
    """The poses projected to exactly rigid; a gross rotation defect is refused."""
    poses = as_transform_stack(stylus_to_reference, "stylus_to_reference")
    if not np.all(np.isfinite(poses)):
        raise InputError("stylus_to_reference must be finite (drop invalid frames first)")
    if not len(poses):
        return poses
    projected, _, ok, reasons = project_rigid(poses)
    if not ok.all():
        first = int(np.flatnonzero(~ok)[0])
        raise InputError(f"stylus_to_reference pose {first} is not rigid: {reasons[first]}")
    return projected


def _outlier_test(
    res: NDArray[np.float64], outlier_sigma: float
) -> tuple[NDArray[np.bool_], float]:
    """Poses whose residual distance is within the k-sigma bound, and the robust sigma.

    ``sigma`` per axis from the median squared residual distance of all poses
    (``d^2 / sigma^2`` is chi-square with 3 degrees of freedom for isotropic
    Gaussian errors; its median is 2.366). A pose is kept when ``d^2 <=
    sigma^2 chi2_3^-1(q)`` with ``q = (1 - 2 Phi(-k))^3``: the same false
    rejection rate as PLUS's test of each of the three rows at k sigma, but
    independent of the orientation of the reference frame.
    """
    from scipy.stats import chi2, norm

    d2 = np.einsum("ij,ij->i", res, res)
    sigma2 = max(float(np.median(d2)) / chi2.median(3), _SIGMA_FLOOR_MM**2)
    q = (1.0 - 2.0 * norm.sf(outlier_sigma)) ** 3
    return d2 <= sigma2 * chi2.ppf(q, 3), float(np.sqrt(sigma2))


def _design(
    rotations: NDArray[np.float64], labels: NDArray[np.intp], k: int, with_tip: bool
) -> NDArray[np.float64]:
    """Rows [R_i | -E_k(i)] of the multi-pivot system (3N, 3 + 3K) or [-E_k] (3N, 3K)."""
    n = len(rotations)
    a = np.zeros((n, 3, (3 if with_tip else 0) + 3 * k))
    off = 3 if with_tip else 0
    if with_tip:
        a[:, :, :3] = rotations
    cols = off + 3 * labels
    for j in range(3):
        a[np.arange(n), j, cols + j] = -1.0
    return a.reshape(3 * n, -1)


def _solve_rows(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    n: int,
    *,
    outlier_sigma: float,
    max_iterations: int,
    min_inliers: int,
    keep: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Least squares with iterative k-sigma rejection of poses (3 rows each).

    Returns the solution, the inlier mask (N,) and the (N, 3) row residuals.
    Outliers by :func:`_outlier_test` on the residual distance of each pose;
    the fit is redone on the inliers until the set settles.
    """
    inl = np.ones(n, dtype=bool) if keep is None else keep.copy()
    x = np.zeros(a.shape[1])
    res = np.zeros((n, 3))
    for _ in range(max(1, max_iterations)):
        rows = np.repeat(inl, 3)
        x, *_ = np.linalg.lstsq(a[rows], b[rows], rcond=None)
        res = (a @ x - b).reshape(n, 3)
        if not np.isfinite(outlier_sigma):
            break
        new, sigma = _outlier_test(res, outlier_sigma)
        if keep is not None:
            new &= keep
        if int(new.sum()) < min_inliers:
            raise DegenerateDataError(
                f"pivot calibration: only {int(new.sum())} of {n} poses fit the pivot model "
                f"within {outlier_sigma:g} sigma ({sigma:.3g} mm); need at least {min_inliers} "
                "(is the tip resting in the divot?)"
            )
        if np.array_equal(new, inl):
            break
        inl = new
    return x, inl, res


def _sphere_solution(
    rotations: NDArray[np.float64], positions: NDArray[np.float64], inl: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sphere fit of the marker origins, then the tip (Yaniv 2015, sec. 2.3).

    The algebraic (Kasa) fit ``2 t_i . c + k = |t_i|^2`` underestimates the
    radius on a small cap, so it only seeds the geometric fit
    ``min sum (|t_i - c| - r)^2`` (Gauss-Newton, scipy ``least_squares``).
    """
    from scipy.optimize import least_squares

    t = positions[inl]
    # |t_i - c|^2 = r^2  <=>  2 t_i . c + (r^2 - |c|^2) = |t_i|^2
    a = np.c_[2.0 * t, np.ones(len(t))]
    sol, *_ = np.linalg.lstsq(a, np.einsum("ij,ij->i", t, t), rcond=None)
    centre0 = sol[:3]
    radius0 = float(np.sqrt(max(sol[3] + centre0 @ centre0, 0.0)))

    def residual(p: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.linalg.norm(t - p[:3], axis=1) - p[3]

    def jacobian(p: NDArray[np.float64]) -> NDArray[np.float64]:
        d = t - p[:3]
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        return np.c_[-d / norm, -np.ones(len(t))]

    fit = least_squares(residual, np.r_[centre0, radius0], jac=jacobian, method="lm")
    centre = fit.x[:3]
    # p_tip = mean_i R_i^T (c - t_i)
    tips = np.einsum("nji,nj->ni", rotations[inl], centre - t)
    return tips.mean(axis=0), centre


def calibrate_pivot(
    stylus_to_reference: ArrayLike,
    *,
    method: Literal["algebraic", "sphere"] = "algebraic",
    outlier_sigma: float = 3.0,
    max_iterations: int = 20,
    min_poses: int = MIN_POSES,
    min_swing_deg: float = MIN_SWING_DEG,
    min_spread_deg: float = MIN_SPREAD_DEG,
) -> PivotCalibration:
    """Tip offset and pivot point from poses of a stylus pivoting about its tip.

    Parameters
    ----------
    stylus_to_reference : (N, 4, 4) array_like of float
        StylusToReference (marker to reference) per valid frame, mm.
    method : {"algebraic", "sphere"}
        Yaniv's algebraic one-step least squares (as PLUS), or sphere fitting.
    outlier_sigma : float
        Reject poses whose residual distance is beyond the k-sigma bound of
        :func:`_outlier_test` (as likely as a row beyond k sigma in PLUS)
        (``inf`` keeps all poses).
    max_iterations : int
        Most refits of the rejection loop.
    min_poses : int
        Fewest poses (before and after rejection).
    min_swing_deg : float
        Smallest angular range (largest rotation between two poses); PLUS's default is 15.
    min_spread_deg : float
        Smallest RMS tilt in the least-determined direction.

    Returns
    -------
    PivotCalibration

    Raises
    ------
    InputError
        Bad shapes, non-finite values, improper rotations, unknown method.
    DegenerateDataError
        Too few poses, a swing too small (the message gives the angular range
        and the weakest spread), or too many outliers.

    Notes
    -----
    Algebraic: ``[R_i | -I] [p_tip; p_pivot] = -t_i`` (Yaniv 2015, eq. 3).
    Sphere: the algebraic fit ``2 t_i . c + k = |t_i|^2`` for the centre ``c``
    (the pivot), refined by the geometric fit ``min sum (|t_i - c| - r)^2``,
    then ``p_tip = mean R_i^T (c - t_i)`` (Yaniv 2015, sec. 2.3). Both share the
    outlier rejection on the residual rows ``R_i p_tip + t_i - p_pivot``.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> rng = np.random.default_rng(1)
    >>> rot = Rotation.from_rotvec(rng.uniform(-0.4, 0.4, (60, 3))).as_matrix()
    >>> tip, pivot = np.array([5.0, -2.0, 160.0]), np.array([10.0, 20.0, -300.0])
    >>> poses = np.tile(np.eye(4), (60, 1, 1))
    >>> poses[:, :3, :3] = rot
    >>> poses[:, :3, 3] = pivot - rot @ tip
    >>> cal = calibrate_pivot(poses)
    >>> np.round(cal.tip_mm, 6).tolist(), cal.rms_mm < 1e-9
    ([5.0, -2.0, 160.0], True)
    """
    check_choice(method, PIVOT_METHODS, "method")
    poses = _check_poses(stylus_to_reference)
    n = len(poses)
    if n < min_poses:
        raise DegenerateDataError(
            f"pivot calibration needs at least {min_poses} valid poses, got {n}"
        )
    rotations, positions = poses[:, :3, :3], poses[:, :3, 3]
    _check_swing(rotations, np.zeros(n, dtype=np.intp), 1, min_swing_deg, min_spread_deg)

    labels = np.zeros(n, dtype=np.intp)
    a = _design(rotations, labels, 1, with_tip=True)
    b = -positions.reshape(-1)
    x, inl, _ = _solve_rows(
        a, b, n, outlier_sigma=outlier_sigma, max_iterations=max_iterations, min_inliers=min_poses
    )
    if method == "sphere":
        # start from the algebraic inliers: a sphere cap is easily dragged by a glitch
        for _ in range(max(1, max_iterations)):
            tip, pivot = _sphere_solution(rotations, positions, inl)
            res = rotations @ tip + positions - pivot
            if not np.isfinite(outlier_sigma):
                break
            new, _ = _outlier_test(res, outlier_sigma)
            if new.sum() < min_poses:
                raise DegenerateDataError(
                    f"pivot calibration: only {int(new.sum())} of {n} poses fit the sphere "
                    f"within {outlier_sigma:g} sigma; need at least {min_poses}"
                )
            if np.array_equal(new, inl):
                break
            inl = new
        x = np.r_[tip, pivot]
    tip, pivot = x[:3], x[3:]
    _check_swing(rotations[inl], labels[inl], 1, min_swing_deg, min_spread_deg, after=True)

    res_vec = rotations @ tip + positions - pivot
    dist = np.linalg.norm(res_vec, axis=1)
    d_in = dist[inl]
    a_in = a[np.repeat(inl, 3)]
    sv = np.linalg.svd(a_in, compute_uv=False)
    dof = max(3 * int(inl.sum()) - 6, 1)
    sigma2 = float(np.sum(res_vec[inl] ** 2)) / dof
    cov = sigma2 * np.linalg.inv(a_in.T @ a_in)
    spread = _tilt_spread(rotations[inl], labels[inl], 1)
    if (~inl).any():
        logger.info("pivot calibration: %d of %d poses rejected as outliers", (~inl).sum(), n)
    return PivotCalibration(
        tip_mm=tip.copy(),
        pivot_mm=pivot.copy(),
        residuals_mm=dist,
        inliers=inl,
        mean_mm=float(d_in.mean()),
        rms_mm=float(np.sqrt(np.mean(d_in**2))),
        max_mm=float(d_in.max()),
        tip_sd_mm=np.sqrt(np.diag(cov)[:3]),
        angular_range_deg=angular_range_deg(rotations[inl]),
        shaft_range_deg=shaft_range_deg(rotations[inl], tip),
        weakest_spread_deg=float(np.degrees(spread[-1])),
        condition_number=float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf"),
        method=method,
    )


def calibrate_pivots(
    stylus_to_reference: ArrayLike,
    labels: ArrayLike,
    *,
    tip_mm: ArrayLike | None = None,
    tip_prior_mm: ArrayLike | None = None,
    tip_prior_sd_mm: ArrayLike | None = None,
    outlier_sigma: float = 3.0,
    max_iterations: int = 20,
    min_spread_deg: float = MIN_SPREAD_DEG,
) -> MultiPivotCalibration:
    """One pivot point per segment of poses, with a shared (or given) tip offset.

    Parameters
    ----------
    stylus_to_reference : (N, 4, 4) array_like of float
        StylusToReference of the poses of all segments, mm.
    labels : (N,) array_like of int
        Segment index 0..K-1 of each pose (every segment must have 3 poses or more).
    tip_mm : (3,) array_like of float, optional
        A known tip (``Stylus`` frame, mm). When given, only the pivot points
        are estimated (``p_pivot,k`` = robust mean of the tip positions).
        When omitted, the tip is estimated with them.
    tip_prior_mm, tip_prior_sd_mm : (3,) array_like of float, mm, optional
        A previous estimate of the tip (e.g. a pivot calibration) and its
        standard error per axis: when estimating the tip, three rows
        ``(sigma / sd_j) (p_tip,j - prior_j) = 0`` are added (``sigma`` the
        robust row scale), so that the result is the weighted combination of
        both (generalised least squares).
    outlier_sigma, max_iterations : as :func:`calibrate_pivot`.
    min_spread_deg : float
        Smallest RMS tilt (rotations centred per segment) in the
        least-determined direction, required to estimate the tip.

    Returns
    -------
    MultiPivotCalibration

    Raises
    ------
    InputError
        Bad shapes or labels.
    DegenerateDataError
        The tip is to be estimated but the swings do not determine it.

    Notes
    -----
    ``[R_i | -E_k(i)] [p_tip; p_1; ...; p_K] = -t_i`` where ``E_k`` selects
    segment k's pivot: the algebraic one-step system of Yaniv (2015) with one
    pivot per segment.
    """
    poses = _check_poses(stylus_to_reference)
    n = len(poses)
    lab, k = _check_labels(labels, n)
    rotations, positions = poses[:, :3, :3], poses[:, :3, 3]
    estimate = tip_mm is None
    if estimate:
        _check_swing(rotations, lab, k, 0.0, min_spread_deg)
        a = _design(rotations, lab, k, with_tip=True)
        b = -positions.reshape(-1)
    else:
        tip_fixed = np.asarray(tip_mm, dtype=np.float64)
        if tip_fixed.shape != (3,) or not np.all(np.isfinite(tip_fixed)):
            raise InputError(f"tip_mm must be a finite (3,) vector, got shape {tip_fixed.shape}")
        a = _design(rotations, lab, k, with_tip=False)
        b = -(rotations @ tip_fixed + positions).reshape(-1)
    x, inl, res = _solve_rows(
        a, b, n, outlier_sigma=outlier_sigma, max_iterations=max_iterations, min_inliers=3
    )
    rows = np.repeat(inl, 3)
    a_fit, b_fit = a[rows], b[rows]
    if estimate and tip_prior_mm is not None:
        a_fit, b_fit = _with_tip_prior(a_fit, b_fit, res[inl], tip_prior_mm, tip_prior_sd_mm)
        x, *_ = np.linalg.lstsq(a_fit, b_fit, rcond=None)
        res = (a @ x - b).reshape(n, 3)
    if estimate:
        tip, pivots = x[:3], x[3:].reshape(k, 3)
    else:
        tip, pivots = tip_fixed, x.reshape(k, 3)
    dist = np.linalg.norm(res, axis=1)
    dof = max(int(rows.sum()) - a.shape[1], 1)
    sigma2 = float(np.sum(res[inl] ** 2)) / dof
    ata = a_fit.T @ a_fit
    try:
        cov = sigma2 * np.linalg.inv(ata)
    except np.linalg.LinAlgError as exc:
        raise DegenerateDataError(
            "pivot points: a segment has no poses left after outlier rejection"
        ) from exc
    seg_mean, seg_rms, seg_max, seg_sd = _segment_figures(
        dist, inl, lab, k, cov, 3 if estimate else 0
    )
    spread = float(np.degrees(_tilt_spread(rotations[inl], lab[inl], k)[-1]))
    return MultiPivotCalibration(
        tip_mm=np.array(tip, dtype=np.float64),
        pivots_mm=np.array(pivots, dtype=np.float64),
        residuals_mm=dist,
        inliers=inl,
        segment_mean_mm=seg_mean,
        segment_rms_mm=seg_rms,
        segment_max_mm=seg_max,
        segment_pivot_sd_mm=seg_sd,
        tip_sd_mm=np.sqrt(np.diag(cov)[:3]) if estimate else np.zeros(3),
        tip_estimated=estimate,
        weakest_spread_deg=spread,
    )


def _check_labels(labels: ArrayLike, n: int) -> tuple[NDArray[np.intp], int]:
    """The segment labels as integers, and the number of segments (each of 3 poses or more)."""
    lab = np.asarray(labels)
    if lab.shape != (n,) or (n and not np.issubdtype(lab.dtype, np.integer)):
        raise InputError(f"labels must be ({n},) integers, got shape {lab.shape}")
    lab = lab.astype(np.intp)
    if n == 0 or lab.min() < 0:
        raise InputError("labels must be non-negative and there must be poses")
    k = int(lab.max()) + 1
    counts = np.bincount(lab, minlength=k)
    if np.any(counts < 3):
        raise InputError(f"every segment needs at least 3 poses, got counts {counts.tolist()}")
    return lab, k


def _with_tip_prior(
    a_fit: NDArray[np.float64],
    b_fit: NDArray[np.float64],
    inlier_residuals: NDArray[np.float64],
    tip_prior_mm: ArrayLike,
    tip_prior_sd_mm: ArrayLike | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The rows of the fit with the three prior rows ``(sigma / sd_j) (p_tip,j - prior_j) = 0``."""
    prior = np.asarray(tip_prior_mm, dtype=np.float64)
    prior_sd = np.asarray(tip_prior_sd_mm, dtype=np.float64) * np.ones(3)
    if prior.shape != (3,) or not np.all(np.isfinite(prior)):
        raise InputError("tip_prior_mm must be a finite (3,) vector")
    if not np.all(np.isfinite(prior_sd)) or np.any(prior_sd <= 0):
        raise InputError("tip_prior_sd_mm must be positive and finite (one or three values)")
    sigma = float(np.sqrt(np.mean(inlier_residuals**2)))
    weight = sigma / prior_sd
    prior_rows = np.zeros((3, a_fit.shape[1]))
    prior_rows[:, :3] = np.diag(weight)
    return np.r_[a_fit, prior_rows], np.r_[b_fit, weight * prior]


def _segment_figures(
    dist: NDArray[np.float64],
    inl: NDArray[np.bool_],
    lab: NDArray[np.intp],
    k: int,
    cov: NDArray[np.float64],
    off: int,
) -> tuple[NDArray[np.float64], ...]:
    """Per segment: mean, RMS and max inlier residual, and the pivot's standard error (mm)."""
    seg_mean, seg_rms, seg_max, seg_sd = (np.full(k, np.nan) for _ in range(4))
    for g in range(k):
        sel = inl & (lab == g)
        if not sel.any():
            raise DegenerateDataError(
                f"pivot points: segment {g} has no poses left after outlier rejection"
            )
        seg_mean[g] = dist[sel].mean()
        seg_rms[g] = np.sqrt(np.mean(dist[sel] ** 2))
        seg_max[g] = dist[sel].max()
        block = cov[off + 3 * g : off + 3 * g + 3, off + 3 * g : off + 3 * g + 3]
        seg_sd[g] = np.sqrt(np.trace(block))
    return seg_mean, seg_rms, seg_max, seg_sd
