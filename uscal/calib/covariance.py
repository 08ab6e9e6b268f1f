"""How uncertain a calibration is, and how that reaches a reconstructed point.

Three sources, combined to first order (all covariances are of small
perturbations about the estimate):

1. **What the capture itself shows.** The covariance of the calibration
   parameters from the Jacobian ``J`` at the optimum and the residuals ``r``,
   clustered by frame (the dots of one frame share its pose error):

       Cov = B^-1 M B^-1,  B = J^T J,
       M = sum_g s_g s_g^T + sum_{l=1..L} w_l sum_g (s_g s_{g+l}^T + s_{g+l} s_g^T),

   with ``s_g = J_g^T r_g`` the score of frame g (frames in time order),
   Bartlett weights ``w_l = 1 - l / (L + 1)`` so that errors shared by
   neighbouring frames (a slowly drifting tracker, a probe held still) are
   counted (Newey & West 1987; ``L = 0`` is the plain cluster-robust
   sandwich), and the small-sample factor ``G/(G-1) (R-1)/(R-P)`` (CR1).
   It is checked by a moving-block bootstrap over time (:func:`block_bootstrap`;
   an independent-frame bootstrap is too optimistic when frames share errors).

2. **Stated inputs no resampling of one capture can see**, propagated through
   the linearised solution ``dtheta = -B^-1 J^T (dr/dx) dx``
   (:func:`first_order_sensitivity`):

   - the phantom registration: a 6x6 covariance of a PhantomToReference
     perturbation ``X <- exp([phi]x) X + rho`` (Phantom frame), or PLUS's scalar
     ``Error`` of PhantomToReference -- the *mean* landmark residual of the
     landmark registration -- turned into that covariance with the phantom's
     landmark geometry (:func:`marker_pose_covariance`);
   - the tracker's pose error. A tracker's per-tool RMS (NDI's "RMS error"; the
     seed thesis, section 4.6, quotes 0.0767, 0.3245 and 0.4134 mm) is the RMS
     residual of the rigid fit of the tool's marker layout to the measured
     markers, **not** a pose covariance. The pose covariance is built from it
     with the marker geometry: with ``M`` markers and isotropic marker noise
     of sd ``sigma`` per axis, ``E[RMS^2] = 3 sigma^2 (1 - 2/M)`` and the fitted
     pose's covariance is ``sigma^2 (sum_i H_i^T H_i)^-1``, ``H_i = [-[x_i]x, I]``
     (Fitzpatrick, West & Maurer 1998); the error it causes at a point grows
     with the lever arm from the markers to that point
     (:func:`pose_point_jacobian`). The error is correlated over time
     (``correlation_s``; infinite = one error for the whole capture). Part of
     it is already in the residuals, hence in the sandwich; what is added is
     its full first-order effect minus what the sandwich reports of it on
     average (:func:`sandwich_expectation`: the solution absorbs the slow part
     of the error, which the residuals then do not show), so that nothing is
     counted twice.

3. **Propagation to an image point** ``p = R diag(sx, sy, 1) (u, v, 0) + t``:
   ``Cov_probe = G Cov G^T`` with ``G = [-[R S x]x, I, R e_1 u, R e_2 v, 0...]``
   (rotation as a left perturbation ``exp([e]x) R``, as the solver's Jacobian),
   and into Reference through ``ProbeToReference`` plus the tracker's pose error
   at that point (lever arm) (:func:`reference_point_covariance`). The **95%
   radius** is the radius of the sphere about the estimate that holds 95% of
   the error distribution (2.80 sigma when isotropic; :func:`radius95`).

References
----------
W. K. Newey, K. D. West, "A simple, positive semi-definite, heteroskedasticity
and autocorrelation consistent covariance matrix", Econometrica 55(3), 703-708,
1987. doi:10.2307/1913610

A. C. Cameron, D. L. Miller, "A practitioner's guide to cluster-robust
inference", J. Human Resources 50(2), 317-372, 2015. doi:10.3368/jhr.50.2.317

J. M. Fitzpatrick, J. B. West, C. R. Maurer, "Predicting error in rigid-body
point-based registration", IEEE TMI 17(5), 694-702, 1998. doi:10.1109/42.736021

H. R. Künsch, "The jackknife and the bootstrap for general stationary
observations", Ann. Statist. 17(3), 1217-1241, 1989. doi:10.1214/aos/1176347265
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal.calib._radius95 import bisect_radius2, sphere_points
from uscal.calib._special import chi2_quantile_wilson_hilferty, chi2_upper_quantile
from uscal.calib.bootstrap import BootstrapResult, block_bootstrap, calibration_reproducibility

logger = logging.getLogger(__name__)

__all__ = [
    "MEAN_TO_RMS_3D",
    "RADIUS95_ISOTROPIC",
    "BootstrapResult",
    "ExpectationOptions",
    "ToolError",
    "block_bootstrap",
    "calibration_reproducibility",
    "correlated_input_covariance",
    "first_order_sensitivity",
    "image_grid_px",
    "image_landmarks_px",
    "image_point_jacobian",
    "marker_pose_covariance",
    "point_covariance",
    "pose_point_jacobian",
    "radius95",
    "reference_point_covariance",
    "sandwich_covariance",
    "sandwich_expectation",
]

RADIUS95_ISOTROPIC = 2.7954834829151074
"""sqrt(chi2_3.ppf(0.95)): the 95% radius of an isotropic 3D Gaussian, in sigmas."""

MEAN_TO_RMS_3D = math.sqrt(3.0 * math.pi / 8.0)
"""RMS / mean of the length of an isotropic 3D Gaussian vector (Maxwell distribution)."""


# ----------------------------------------------------------------------------- covariance


def sandwich_covariance(
    jacobian: ArrayLike,
    residuals: ArrayLike,
    clusters: ArrayLike,
    *,
    bandwidth: int = 0,
) -> NDArray[np.float64]:
    """Cluster-robust (sandwich) covariance of least-squares parameters.

    Parameters
    ----------
    jacobian : (R, P) array_like of float
        d(residuals)/d(parameters) at the optimum.
    residuals : (R,) array_like of float
        Residuals at the optimum.
    clusters : (R,) array_like of int
        Cluster (frame) of each residual; cluster ids in time order.
    bandwidth : int
        Neighbouring clusters whose scores are taken as correlated (Bartlett
        weights ``1 - l/(L+1)``, lag ``l`` counted in clusters); 0 = independent frames.

    Returns
    -------
    (P, P) ndarray of float
        ``B^-1 M B^-1`` with the CR1 small-sample factor (see the module notes).

    Raises
    ------
    DegenerateDataError
        ``J^T J`` is singular, or there are no more clusters than parameters.
    """
    j = np.asarray(jacobian, dtype=np.float64)
    r = np.asarray(residuals, dtype=np.float64)
    c = np.asarray(clusters)
    if j.ndim != 2 or r.shape != (j.shape[0],) or c.shape != r.shape:
        raise InputError(
            f"jacobian (R, P), residuals (R,) and clusters (R,) must agree, got "
            f"{j.shape}, {r.shape}, {c.shape}"
        )
    if bandwidth < 0:
        raise InputError(f"bandwidth must be >= 0, got {bandwidth}")
    n_res, n_par = j.shape
    ids, inverse = np.unique(c, return_inverse=True)
    g = len(ids)
    if g <= n_par or n_res <= n_par:
        raise DegenerateDataError(
            f"a clustered covariance of {n_par} parameters needs more than {n_par} frames "
            f"and residuals, got {g} frames and {n_res} residuals"
        )
    bread = j.T @ j
    cond = np.linalg.cond(bread)
    if not np.isfinite(cond) or cond > 1e14:
        raise DegenerateDataError(f"J^T J is singular (condition number {cond:.3g})")
    scores = np.zeros((g, n_par))
    np.add.at(scores, inverse, j * r[:, None])
    meat = _hac_meat(scores[None], bandwidth)
    factor = g / (g - 1.0) * (n_res - 1.0) / (n_res - n_par)
    half = np.linalg.solve(bread, meat)
    cov = np.linalg.solve(bread, half.T).T * factor
    return 0.5 * (cov + cov.T)


def _hac_meat(scores: NDArray[np.float64], bandwidth: int) -> NDArray[np.float64]:
    """Mean over the first axis of the Bartlett-weighted meat of (n, G, P) cluster scores."""
    n, g, _ = scores.shape
    meat = np.einsum("ngp,ngq->pq", scores, scores)
    for lag in range(1, min(bandwidth, g - 1) + 1):
        w = 1.0 - lag / (bandwidth + 1.0)
        cross = np.einsum("ngp,ngq->pq", scores[:, :-lag], scores[:, lag:])
        meat += w * (cross + cross.T)
    return meat / n


def _sqrt_psd(c: NDArray[np.float64]) -> NDArray[np.float64]:
    """A square root ``S`` with ``S S^T = c`` of a symmetric PSD matrix (eigen-decomposition)."""
    lam, vec = np.linalg.eigh(0.5 * (c + c.T))
    return vec * np.sqrt(np.clip(lam, 0.0, None))


def _correlation_matrix(times_s: NDArray[np.float64], correlation_s: float) -> NDArray[np.float64]:
    n = len(times_s)
    if math.isinf(correlation_s):
        return np.ones((n, n))
    if correlation_s == 0.0:
        return np.eye(n)
    return np.exp(-np.abs(times_s[:, None] - times_s[None, :]) / correlation_s)


@dataclass(frozen=True, slots=True)
class ExpectationOptions:
    """The error process and sandwich of :func:`sandwich_expectation`.

    Attributes
    ----------
    correlation_s : float
        Correlation time of the input error, s (inf = one error for all frames).
    bandwidth : int
        The sandwich's bandwidth in frames (:func:`sandwich_covariance`).
    n_draws : int
        Draws of the error process.
    seed : seed or generator of the draws.
    """

    correlation_s: float
    bandwidth: int
    n_draws: int = 200
    seed: int | np.random.Generator | None = 0


def sandwich_expectation(
    jacobian: ArrayLike,
    loading: ArrayLike,
    clusters: ArrayLike,
    input_covariance: ArrayLike,
    times_s: ArrayLike,
    options: ExpectationOptions,
) -> NDArray[np.float64]:
    """What :func:`sandwich_covariance` would report, on average, of a modelled input error.

    A per-frame input error ``x_f`` (covariance ``Sigma``, correlation
    ``exp(-|t_f - t_g| / tau)`` between frames) enters residual i as
    ``e_i = D_i x_{f(i)}``. The solution absorbs part of it, so the residuals
    carry only ``(I - H) e`` (``H = J (J^T J)^-1 J^T``) and the sandwich sees
    less of it than its true effect -- how much less depends on the geometry
    and the correlation. This draws the error process ``n_draws`` times
    (seeded), forms the residual part and averages the sandwich, so that the
    stated-input term can add exactly what the sandwich misses:
    ``Cov_true_model - E[Cov_sandwich_model]``.

    Parameters
    ----------
    jacobian : (R, P) array_like
    loading : (R, Q) array_like, ``D_i`` (each residual's derivative with respect
        to its own frame's input error).
    clusters : (R,) array_like of int, the frame of each residual (time order).
    input_covariance : (Q, Q) array_like
    times_s : (F,) array_like, s, time of frame f (``clusters`` index into it).
    options : ExpectationOptions
        Correlation time of the error, the sandwich's bandwidth, draws and seed.

    Returns
    -------
    (P, P) ndarray of float
    """
    j = np.asarray(jacobian, dtype=np.float64)
    d = np.asarray(loading, dtype=np.float64)
    c = np.asarray(clusters)
    t = np.asarray(times_s, dtype=np.float64)
    correlation_s, bandwidth, n_draws = options.correlation_s, options.bandwidth, options.n_draws
    rng = np.random.default_rng(options.seed)
    n_res, n_par = j.shape
    ids, inverse = np.unique(c, return_inverse=True)
    g = len(ids)
    root_t = _sqrt_psd(_correlation_matrix(t, correlation_s))  # (F, F)
    root_s = _sqrt_psd(np.asarray(input_covariance, dtype=np.float64))  # (Q, Q)
    z = rng.standard_normal((n_draws, len(t), d.shape[1]))
    x = np.einsum("fg,ngq,rq->nfr", root_t, z, root_s)  # (n, F, Q) draws of the process
    e = np.einsum("iq,niq->ni", d, x[:, c, :])  # (n, R)
    bread = j.T @ j
    r = e - (j @ np.linalg.solve(bread, j.T @ e.T)).T
    per_res = (r[:, :, None] * j[None, :, :]).transpose(1, 0, 2).reshape(n_res, -1)
    scores = _group_sums(inverse, g, per_res).reshape(g, n_draws, n_par).transpose(1, 0, 2)
    meat = _hac_meat(scores, bandwidth)
    factor = g / (g - 1.0) * (n_res - 1.0) / (n_res - n_par)
    half = np.linalg.solve(bread, meat)
    cov = np.linalg.solve(bread, half.T).T * factor
    return 0.5 * (cov + cov.T)


def _group_sums(
    group: NDArray[np.intp], n_groups: int, rows: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(G, C) sums of the rows of ``rows`` (R, C) by ``group`` (R,) in 0..G-1.

    Each sum starts from 0.0 and adds its rows one by one in row order (``np.add.at``
    is unbuffered and in index order): the bits of the one-hot CSR product it replaced
    (``csr_matvecs`` adds ``1.0 * row`` in column order), without importing scipy.sparse.
    """
    sums = np.zeros((n_groups, rows.shape[1]))
    np.add.at(sums, group, rows)
    return sums


def first_order_sensitivity(jacobian: ArrayLike, input_jacobian: ArrayLike) -> NDArray[np.float64]:
    """``d theta / d x = -(J^T J)^-1 J^T (dr/dx)`` of a least-squares solution.

    Parameters
    ----------
    jacobian : (R, P) array_like, d(residuals)/d(parameters).
    input_jacobian : (R, Q) array_like, d(residuals)/d(inputs) at fixed parameters.

    Returns
    -------
    (P, Q) ndarray of float
    """
    j = np.asarray(jacobian, dtype=np.float64)
    d = np.asarray(input_jacobian, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != j.shape[0]:
        raise InputError(f"input_jacobian must have shape ({j.shape[0]}, Q), got {d.shape}")
    return -np.linalg.solve(j.T @ j, j.T @ d)


def correlated_input_covariance(
    sensitivity_per_frame: ArrayLike,
    input_covariance: ArrayLike,
    times_s: ArrayLike,
    *,
    correlation_s: float,
    seen_bandwidth: int | None = None,
) -> NDArray[np.float64]:
    """Parameter covariance from a per-frame input error correlated over time.

    ``Cov = sum_f sum_g A_f Sigma A_g^T c_fg`` for the same input error
    process (e.g. a tool's pose error, covariance ``Sigma``) in every frame,
    with ``c_fg = exp(-|t_f - t_g| / tau)``. With ``seen_bandwidth = L`` the
    part a sandwich of bandwidth L already estimates from the residuals is
    left out: ``c_fg`` is multiplied by ``1 - max(0, 1 - |f - g| / (L + 1))``
    (frames f, g counted in time order). White errors (``tau = 0``) then add
    nothing, a constant error (``tau = inf``) nearly all of its effect.

    Parameters
    ----------
    sensitivity_per_frame : (F, P, Q) array_like
        ``A_f = d theta / d x_f``, the effect of frame f's input error.
    input_covariance : (Q, Q) array_like
    times_s : (F,) array_like of float, s
    correlation_s : float, s; ``inf`` = one error shared by all frames, 0 = independent.
    seen_bandwidth : int, optional
        Bandwidth (frames) of the sandwich that accompanies this term; None = add everything.

    Returns
    -------
    (P, P) ndarray of float
    """
    a = np.asarray(sensitivity_per_frame, dtype=np.float64)
    sigma = np.asarray(input_covariance, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64)
    if a.ndim != 3 or a.shape[0] != len(t) or sigma.shape != (a.shape[2], a.shape[2]):
        raise InputError(
            f"sensitivity (F, P, Q), covariance (Q, Q) and times (F,) must agree, got "
            f"{a.shape}, {sigma.shape}, {t.shape}"
        )
    if not correlation_s >= 0:
        raise InputError(f"correlation_s must be >= 0, got {correlation_s}")
    n = len(t)
    if math.isinf(correlation_s):
        corr = np.ones((n, n))
    elif correlation_s == 0.0:
        corr = np.eye(n)
    else:
        corr = np.exp(-np.abs(t[:, None] - t[None, :]) / correlation_s)
    if seen_bandwidth is not None:
        lag = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])
        corr = corr * (1.0 - np.clip(1.0 - lag / (seen_bandwidth + 1.0), 0.0, None))
    mixed = np.einsum("fg,gsr->fsr", corr, a)  # sum_g c_fg A_g
    cov = np.einsum("fpq,qr,fsr->ps", a, sigma, mixed)
    cov = 0.5 * (cov + cov.T)
    lam, vec = np.linalg.eigh(cov)
    return (vec * np.clip(lam, 0.0, None)) @ vec.T


def marker_pose_covariance(
    markers_mm: ArrayLike,
    *,
    fit_rms_mm: float | None = None,
    marker_sd_mm: float | None = None,
) -> NDArray[np.float64]:
    """Covariance of a rigid pose fitted to noisy points (a tracked tool, a landmark registration).

    The fitted pose ``T_meas = T exp(xi)``, ``xi = (omega, delta)`` in the
    tool's own frame about its origin (a point x of the tool moves by
    ``omega x x + delta``), has covariance ``sigma^2 (sum_i H_i^T H_i)^-1`` with
    ``H_i = [-[x_i]x, I]`` (the linearised least-squares fit; Fitzpatrick, West
    & Maurer 1998, whose TRE formula is this covariance mapped to a point).

    Parameters
    ----------
    markers_mm : (M, 3) array_like of float, tool frame, mm (M >= 3, not collinear).
    fit_rms_mm : float, optional
        RMS residual of the marker fit (the tracker's per-tool RMS), mm:
        ``sigma^2 = fit_rms^2 / (3 (1 - 2/M))`` (the fit absorbs 6 of 3M degrees of freedom).
    marker_sd_mm : float, optional
        Or the marker noise sd per axis directly, mm.

    Returns
    -------
    (6, 6) ndarray of float
        Covariance of ``(omega_x, omega_y, omega_z)`` rad and ``(delta_x, delta_y,
        delta_z)`` mm.

    Raises
    ------
    InputError
        Neither or both noise figures, fewer than 3 markers.
    DegenerateDataError
        Collinear markers (the rotation about their line is not determined).
    """
    x = np.asarray(markers_mm, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < 3:
        raise InputError(f"markers_mm must have shape (M, 3) with M >= 3, got {x.shape}")
    if (fit_rms_mm is None) == (marker_sd_mm is None):
        raise InputError("give exactly one of fit_rms_mm and marker_sd_mm")
    m = len(x)
    if fit_rms_mm is not None:
        if not fit_rms_mm >= 0:
            raise InputError(f"fit_rms_mm must be >= 0, got {fit_rms_mm}")
        var = fit_rms_mm**2 / (3.0 * (1.0 - 2.0 / m))
    else:
        assert marker_sd_mm is not None
        if not marker_sd_mm >= 0:
            raise InputError(f"marker_sd_mm must be >= 0, got {marker_sd_mm}")
        var = float(marker_sd_mm) ** 2
    h = pose_point_jacobian(x)  # (M, 3, 6)
    info = np.einsum("mia,mib->ab", h, h)
    cond = np.linalg.cond(info)
    if not np.isfinite(cond) or cond > 1e12:
        raise DegenerateDataError(
            f"the {m} markers are collinear (condition number {cond:.3g}): "
            "a rotation about their line is not determined"
        )
    cov = var * np.linalg.inv(info)
    return 0.5 * (cov + cov.T)


def pose_point_jacobian(points_mm: ArrayLike) -> NDArray[np.float64]:
    """``d p / d xi`` of points ``p`` under a small pose perturbation ``exp(xi)``.

    Parameters
    ----------
    points_mm : (K, 3) array_like of float, in the frame of the perturbation.

    Returns
    -------
    (K, 3, 6) ndarray: ``[-[p]x, I]`` (rotation vector rad, translation mm).
    """
    p = np.asarray(points_mm, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points_mm must have shape (K, 3), got {p.shape}")
    out = np.zeros((len(p), 3, 6))
    out[:, 0, 1], out[:, 0, 2] = p[:, 2], -p[:, 1]
    out[:, 1, 0], out[:, 1, 2] = -p[:, 2], p[:, 0]
    out[:, 2, 0], out[:, 2, 1] = p[:, 1], -p[:, 0]
    out[:, :, 3:] = np.eye(3)
    return out


def image_point_jacobian(
    image_to_probe: ArrayLike,
    points_px: ArrayLike,
    parameter_names: Sequence[str],
) -> NDArray[np.float64]:
    """``d p_probe / d theta`` of image points mapped by ImageToProbe.

    ``p = R diag(sx, sy, 1) (u, v, 0) + t``; the rotation columns are with
    respect to a left perturbation ``R <- exp([e]x) R`` (the solver's
    convention), translation in mm, spacing in mm/px; any other parameter
    (phantom correction, lag) does not move an image point (zero columns).

    Parameters
    ----------
    image_to_probe : (4, 4) array_like, px -> mm.
    points_px : (K, 2) array_like of float, (u, v) px.
    parameter_names : names of theta, e.g. ``NonlinearSolution.parameter_names``.

    Returns
    -------
    (K, 3, P) ndarray of float, mm per unit of each parameter.
    """
    m = np.asarray(image_to_probe, dtype=np.float64)
    uv = np.asarray(points_px, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"points_px must have shape (K, 2), got {uv.shape}")
    names = list(parameter_names)
    spacing = np.linalg.norm(m[:3, :2], axis=0)
    axes = m[:3, :2] / spacing
    y = uv[:, :1] * m[:3, 0] + uv[:, 1:2] * m[:3, 1]  # R S x, Probe frame
    out = np.zeros((len(uv), 3, len(names)))
    rot = pose_point_jacobian(y)[:, :, :3]  # d(exp([e]x) y)/de = -[y]x
    for k, name in enumerate(names):
        if name in ("rot_x_rad", "rot_y_rad", "rot_z_rad"):
            out[:, :, k] = rot[:, :, "xyz".index(name[4])]
        elif name in ("tx_mm", "ty_mm", "tz_mm"):
            out[:, "xyz".index(name[1]), k] = 1.0
        elif name == "sx_mm_per_px":
            out[:, :, k] = uv[:, :1] * axes[:, 0]
        elif name == "sy_mm_per_px":
            out[:, :, k] = uv[:, 1:2] * axes[:, 1]
        elif name == "s_mm_per_px":
            out[:, :, k] = uv[:, :1] * axes[:, 0] + uv[:, 1:2] * axes[:, 1]
    return out


def point_covariance(jacobian: ArrayLike, covariance: ArrayLike) -> NDArray[np.float64]:
    """``G Cov G^T`` for a stack of (K, 3, P) Jacobians: (K, 3, 3)."""
    g = np.asarray(jacobian, dtype=np.float64)
    c = np.asarray(covariance, dtype=np.float64)
    out = np.einsum("kip,pq,kjq->kij", g, c, g)
    return 0.5 * (out + np.swapaxes(out, 1, 2))


@dataclass(frozen=True, slots=True)
class ToolError:
    """The stated pose error of one tracked tool.

    Attributes
    ----------
    frame : str
        ``"Probe"`` (the probe's marker tool: its error moves the image plane
        in the Probe frame) or ``"Reference"`` (the reference tool: its error
        moves everything measured in Reference).
    markers_mm : (M, 3) ndarray of float
        Marker positions in the tool's frame, mm.
    fit_rms_mm : float
        The tracker's per-tool RMS (marker-fit residual), mm.
    correlation_s : float
        Correlation time of the tool's error, s (inf = constant over the capture).
    """

    frame: str
    markers_mm: NDArray[np.float64]
    fit_rms_mm: float
    correlation_s: float = math.inf

    def __post_init__(self) -> None:
        if self.frame not in ("Probe", "Reference"):
            raise InputError(f"ToolError.frame must be Probe or Reference, got {self.frame!r}")

    @property
    def pose_covariance(self) -> NDArray[np.float64]:
        """(6, 6) covariance of the tool's pose error (see :func:`marker_pose_covariance`)."""
        return marker_pose_covariance(self.markers_mm, fit_rms_mm=self.fit_rms_mm)


def reference_point_covariance(
    probe_covariance: ArrayLike,
    points_probe_mm: ArrayLike,
    probe_to_reference: ArrayLike,
    *,
    tools: Sequence[ToolError] = (),
) -> NDArray[np.float64]:
    """Covariance in Reference of points known in Probe with covariance ``probe_covariance``.

    ``p_ref = ProbeToReference p_probe``; the probe tool's pose error
    ``exp(xi_p)`` (Probe frame) adds ``G(p_probe) Sigma_p G(p_probe)^T`` before the
    rotation, the reference tool's (Reference frame) ``G(p_ref) Sigma_r G(p_ref)^T``
    after it, with ``G(x) = [-[x]x, I]``: the lever arm from each tool's
    origin to the point scales the rotational part.

    Parameters
    ----------
    probe_covariance : (K, 3, 3) array_like, mm^2 (e.g. from the calibration).
    points_probe_mm : (K, 3) array_like, Probe frame, mm.
    probe_to_reference : (4, 4) array_like.
    tools : the tools' stated errors.

    Returns
    -------
    (K, 3, 3) ndarray of float, mm^2, Reference frame.
    """
    cov = np.array(probe_covariance, dtype=np.float64)
    p = np.asarray(points_probe_mm, dtype=np.float64)
    t = np.asarray(probe_to_reference, dtype=np.float64)
    rot = t[:3, :3]
    for tool in tools:
        if tool.frame == "Probe":
            cov = cov + point_covariance(pose_point_jacobian(p), tool.pose_covariance)
    out = np.einsum("ij,kjl,ml->kim", rot, cov, rot)
    p_ref = p @ rot.T + t[:3, 3]
    for tool in tools:
        if tool.frame == "Reference":
            out = out + point_covariance(pose_point_jacobian(p_ref), tool.pose_covariance)
    return out


# ----------------------------------------------------------------------------- radius95


def radius95(covariance: ArrayLike, *, level: float = 0.95) -> NDArray[np.float64]:
    """Radius of the sphere about the mean that holds ``level`` of a 3D Gaussian error.

    For ``e ~ N(0, C)``, ``|e|^2 = sum_i lambda_i z_i^2`` (eigenvalues of C).
    Writing ``z = rho w`` (``rho^2 ~ chi2_3``, ``w`` uniform on the sphere),
    ``P(|e| <= r) = E_w[F_chi2_3(r^2 / q(w))]`` with ``q(w) = sum lambda_i w_i^2``;
    the expectation is a smooth integral over the sphere, taken on a
    512-point Fibonacci lattice (relative error below 1e-4), and r is found by bisection.
    Isotropic ``C = s^2 I`` gives ``2.7955 s``; a single axis ``1.960 s``.

    Parameters
    ----------
    covariance : (..., 3, 3) array_like, symmetric positive semi-definite, mm^2.
    level : probability held, in (0, 1).

    Returns
    -------
    (...) ndarray of float, mm.

    Examples
    --------
    >>> round(float(radius95(np.eye(3) * 0.01)), 3)  # sd 0.1 mm per axis
    0.28
    """
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape[-2:] != (3, 3):
        raise InputError(f"covariance must have shape (..., 3, 3), got {c.shape}")
    if not 0.0 < level < 1.0:
        raise InputError(f"level must be in (0, 1), got {level}")
    shape = c.shape[:-2]
    lam = np.clip(np.linalg.eigvalsh(c.reshape(-1, 3, 3)), 0.0, None)  # (K, 3)
    lmax = lam.max(axis=1)
    out = np.zeros(len(lam))
    ok = lmax > 0
    if np.any(ok):
        w2 = sphere_points(512) ** 2
        q = lam[ok] @ w2.T  # (K, n)
        # P(|e|^2 <= x) lies between F_chi2_3(x / lmax) and F_chi2_1(x / lmax)
        lo = np.full(int(ok.sum()), chi2_upper_quantile(1, 1.0 - level)) * lmax[ok]
        hi = np.full(int(ok.sum()), chi2_upper_quantile(3, 1.0 - level)) * lmax[ok]
        inv_q = 1.0 / np.maximum(q, 1e-300 * lmax[ok][:, None])
        # the 26 halvings of the bracket, decided mostly without evaluating (uscal.calib._radius95)
        # Newton's start: the scaled chi-square of the same mean and variance (Satterthwaite)
        s1, s2 = lam[ok].sum(axis=1), (lam[ok] ** 2).sum(axis=1)
        start = s2 / s1 * chi2_quantile_wilson_hilferty(s1 * s1 / s2, level)
        out[ok] = np.sqrt(0.5 * bisect_radius2(lo, hi, inv_q, level, start))
    return out.reshape(shape)


def image_grid_px(image_size: tuple[int, int], n: int = 9) -> NDArray[np.float64]:
    """``n x n`` pixel centres spanning 0..w-1, 0..h-1, (n*n, 2) (DESIGN.md step 6)."""
    w, h = image_size
    uu, vv = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    return np.column_stack([uu.ravel(), vv.ravel()])


def image_landmarks_px(image_size: tuple[int, int]) -> NDArray[np.float64]:
    """Image centre and the four corners, (5, 2) px: centre, (0,0), (w-1,0), (0,h-1), (w-1,h-1)."""
    w, h = image_size
    return np.array(
        [[0.5 * (w - 1), 0.5 * (h - 1)], [0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]],
        dtype=np.float64,
    )
