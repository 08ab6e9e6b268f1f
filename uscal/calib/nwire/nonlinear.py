"""Nonlinear ImageToProbe refinement: in-plane reprojection of every wire, exact Jacobian.

The model (DESIGN.md step 4; PLUS ``vtkPlusProbeCalibrationOptimizerAlgo``
"2D" cost, Carbajal et al. 2013). ImageToProbe is

    ImageToProbe = [[R diag(sx, sy, 1), t], [0, 1]]

with R a rotation (exactly orthogonal by construction), t in mm and the pixel
spacing (sx, sy) in mm/px (one value when isotropic). For frame f, with
``G_f = inv(ProbeToReference_f) @ PhantomToReference @ C`` (C an optional
small rigid correction of the phantom registration, in the Phantom frame),
each wire line ``a + s d`` (Phantom frame) becomes ``a_p + s d_p`` in the
Probe frame and ``a' + s d'`` in the "image-mm" frame
(``a' = R^T (a_p - t)``, ``d' = R^T d_p``). It crosses the image plane
z = 0 at ``s* = -a'_z / d'_z``, i.e. at ``q = a' + s* d'``. The residual of a
segmented dot (u, v) is the in-plane vector, in mm,

    r = (q_x - sx u, q_y - sy v)

for every wire, the side wires too. With ``--estimate-lag`` the pose of frame
f is ``ProbeToReference`` interpolated at ``t_f + tracker_lag_s``
(:func:`uscal.trackers.interpolate.interpolate_poses`).

Jacobian. Freezing s at s*, ``dq = Pi d(R^T (x_p - t))`` with
``Pi = I - d' e_z^T / d'_z`` (moving the crossing point along the wire keeps it
in the plane). For a left rotation perturbation ``R <- exp([e]x) R``,
``d(R^T y) = R^T [y]x e`` with ``y = x_p(s*) - t``; the rotation vector w of
``R = exp([w]x) R0`` enters through the left Jacobian of SO(3),
``e = J_l(w) dw``. Translation: ``-Pi R^T``; spacing: ``-u``, ``-v``; phantom
correction ``X <- exp([phi]x) X + rho``: ``Pi R^T G_rot (-[exp([phi]x) X]x J_l(phi), I)``;
lag: ``Pi R^T (dG_f/dt) X_c`` with dG_f/dt the central difference (1 ms) of
the interpolated pose (the interpolant is piecewise smooth in time). These are
the exact derivatives of the cost, used by a Levenberg-Marquardt solver of the
Huber-reweighted normal equations (IRLS; bounds only on the lag). casadi's
automatic differentiation of the same residuals agrees with them to 1e-11
relative but makes the fit slower (``benchmarks/bench_casadi.py``,
``docs/nwire.md``), so they stay hand-derived.

Noise model (option ``noise_model``, :mod:`uscal.calib.nwire._noise`). With
``"independent"`` every residual counts alike. The residuals of one frame's
wires share the frame's pose and registration error, so they are correlated;
``noise_model="frame"`` fits by generalised least squares with a per-frame
random in-plane shift (covariance ``s_c^2 1 1^T + s_i^2 I`` per image axis),
``"pose"`` with a per-frame random 3D translation of the wires and ``"rigid"``
with a per-frame random rigid motion (covariance ``A Sigma A^T + D``, A the
translation, or rotation and translation, columns of the Jacobian, D the dot
noise per image axis). The variance components are estimated from the
residuals by moments and the fit is repeated until they settle (iterated
feasible GLS; Searle, Casella & McCulloch 1992).

Outliers: after each solve, frames whose RMS residual exceeds
``median + n_sigma * 1.4826 * MAD`` (over the frames in use) are excluded and
the problem is solved again, until no frame is excluded.

Identifiability (DESIGN.md step 6): one frame with all N-wires determines pose
and spacing (9 dots, 18 equations, 8 unknowns); the phantom correction and the
lag need rotations and reversals of motion. Before solving, the condition
number of the column-normalised Jacobian is checked and the solver refuses an
ill-conditioned problem; the lag also needs the sweep's velocity to reverse
along its principal axis (else lag and translation are indistinguishable).

References
----------
Carbajal G., Lasso A., Gomez A., Fichtinger G., "Improving N-wire phantom-based
freehand ultrasound calibration", IJCARS 8(6):1063-1072, 2013.
doi:10.1007/s11548-013-0904-9
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.nwire._noise import (
    NOISE_MODELS,
    POSE_COLUMNS,
    FrameNoise,
    frame_noise_components,
    pose_noise_components,
)
from uscal.calib.nwire._noise import frame_whiten as _whiten
from uscal.calib.nwire._noise import pose_whitener as _pose_whitener
from uscal.calib.nwire._rotvec import matrix_to_rotvec, rotvec_to_matrix
from uscal.calib.nwire.closed_form import complete_image_to_probe
from uscal.trackers.se3 import invert

logger = logging.getLogger(__name__)

__all__ = [
    "MAX_CONDITION",
    "NOISE_MODELS",
    "FrameNoise",
    "NonlinearSolution",
    "count_motion_reversals",
    "frame_noise_components",
    "pose_noise_components",
    "refine_nonlinear",
    "smooth_pose_track",
    "solution_whitener",
    "split_image_to_probe",
]

MAX_CONDITION = 1e7
"""Largest condition number of the column-normalised Jacobian that is accepted."""

NARROW_LAG_S = 0.05
"""Half-width of the second lag search, around the first estimate (end frames come back)."""

LAG_STEP_S = 1e-3
"""Time step of the central difference of the interpolated pose (lag derivative)."""


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """[v]x for (..., 3) vectors: (..., 3, 3)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _left_jacobian(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Left Jacobian of SO(3): exp([w + dw]x) = exp([J_l(w) dw]x) exp([w]x) to first order."""
    theta = float(np.linalg.norm(w))
    k = _skew(w)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * k
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * k
        + (theta - np.sin(theta)) / theta**3 * (k @ k)
    )


def split_image_to_probe(
    image_to_probe: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Nearest ``(R, t, (sx, sy))`` of an ImageToProbe (orthogonal or affine).

    R is the proper rotation nearest to ``[c0/|c0|, c1/|c1|, n]`` (polar
    decomposition), the spacing the lengths of the first two columns.
    """
    m = np.asarray(image_to_probe, dtype=np.float64)
    sx, sy = np.linalg.norm(m[:3, 0]), np.linalg.norm(m[:3, 1])
    c0, c1 = m[:3, 0] / sx, m[:3, 1] / sy
    n = np.cross(c0, c1)
    u, _, vt = np.linalg.svd(np.column_stack([c0, c1, n / np.linalg.norm(n)]))
    if np.linalg.det(u @ vt) < 0:
        u[:, 2] *= -1
    return u @ vt, m[:3, 3].copy(), np.array([sx, sy])


def count_motion_reversals(
    positions_mm: ArrayLike, *, min_swing_mm: float = 2.0
) -> tuple[int, float]:
    """Reversals of motion along the principal axis of a trajectory.

    Parameters
    ----------
    positions_mm : (N, 3) array_like of float, mm
        Probe positions (translation of ProbeToReference) in time order.
    min_swing_mm : float
        A reversal counts only once the position has come back this far from
        the running extreme (hysteresis against tracker noise).

    Returns
    -------
    (reversals, range_mm) : number of reversals and peak-to-peak range along
    the principal (first PCA) axis.
    """
    p = np.asarray(positions_mm, dtype=np.float64)
    if len(p) < 3:
        return 0, 0.0
    centred = p - p.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    x = centred @ vt[0]
    reversals, direction, extreme = 0, 0, x[0]
    for value in x[1:]:
        if direction == 0:
            if abs(value - x[0]) > min_swing_mm:
                direction, extreme = (1 if value > x[0] else -1), value
        elif direction > 0:
            if value > extreme:
                extreme = value
            elif extreme - value > min_swing_mm:
                reversals, direction, extreme = reversals + 1, -1, value
        elif value < extreme:
            extreme = value
        elif value - extreme > min_swing_mm:
            reversals, direction, extreme = reversals + 1, 1, value
    return reversals, float(x.max() - x.min())


def smooth_pose_track(
    times_s: ArrayLike,
    poses: ArrayLike,
    valid: ArrayLike,
    *,
    upsample: int = 4,
    max_gap_s: float = 0.5,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """A tracker track with its noise smoothed out (cubic smoothing splines, GCV).

    Linear interpolation between noisy samples has less noise midway between
    samples than at them, so a lag estimated on raw poses is pulled towards
    half a sample period (by 15-35 ms at 10 Hz and 0.1-0.25 mm marker noise in
    simulation). The track is smoothed instead: positions, and rotation vectors
    relative to the mean rotation, each by a cubic smoothing spline whose weight
    is chosen by generalised cross-validation (a symmetric smoother: no phase
    shift), and sampled ``upsample`` times per original interval so that linear
    interpolation of the result (:func:`uscal.trackers.interpolate.interpolate_poses`)
    follows the spline.

    Parameters
    ----------
    times_s : (N,) array_like of float, s (strictly increasing over valid samples)
    poses : (N, 4, 4) array_like of float
    valid : (N,) array_like of bool
    upsample : int
        Samples per original interval.
    max_gap_s : float
        Intervals longer than this (s) are not bridged: their inner samples are invalid.

    Returns
    -------
    times_s : (M,) ndarray of float, s
    poses : (M, 4, 4) ndarray of float
    valid : (M,) ndarray of bool

    References
    ----------
    Wahba G., "Spline Models for Observational Data", SIAM 1990, ch. 4 (GCV).
    """
    from scipy.interpolate import make_smoothing_spline
    from scipy.spatial.transform import Rotation

    t = np.asarray(times_s, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    tv, pv = t[ok], p[ok]
    rot = Rotation.from_matrix(pv[:, :3, :3])
    mean = rot.mean()
    rotvec = (mean.inv() * rot).as_rotvec()
    steps = np.arange(upsample) / upsample
    fine = np.concatenate([(tv[:-1, None] + steps * np.diff(tv)[:, None]).ravel(), tv[-1:]])
    gap = np.repeat(np.diff(tv), upsample)
    fine_ok = np.concatenate([(gap <= max_gap_s) | (np.arange(len(gap)) % upsample == 0), [True]])
    smooth = np.empty((len(fine), 6))
    for k in range(3):
        smooth[:, k] = make_smoothing_spline(tv, pv[:, k, 3])(fine)
        smooth[:, 3 + k] = make_smoothing_spline(tv, rotvec[:, k])(fine)
    out = np.tile(np.eye(4), (len(fine), 1, 1))
    out[:, :3, 3] = smooth[:, :3]
    out[:, :3, :3] = (mean * Rotation.from_rotvec(smooth[:, 3:])).as_matrix()
    return fine, out, fine_ok


@dataclass(frozen=True, slots=True)
class NonlinearSolution:
    """Result of :func:`refine_nonlinear`.

    Attributes
    ----------
    image_to_probe : (4, 4) ndarray of float
        ``[[R diag(sx, sy, 1), t], [0, 1]]``; R exactly orthogonal, third column unit.
    spacing_mm_per_px : (2,) ndarray of float
        (sx, sy) in mm/px (equal when isotropic).
    phantom_to_reference : (4, 4) ndarray of float
        PhantomToReference as used: the input, times the estimated correction
        when ``refine_phantom``.
    phantom_correction : (4, 4) ndarray of float
        The rigid correction C (Phantom frame): ``phantom_to_reference = input @ C``.
    tracker_lag_s : float
        Estimated lag (``estimate_lag``), else the lag given.
    parameter_names : tuple of str
        Names of the parameters, in Jacobian column order.
    parameters : (P,) ndarray of float
        Their values at the optimum (rotations as rotation vectors, rad).
    jacobian : (M, P) ndarray of float
        d(residuals)/d(parameters) at the optimum, residuals in mm. Rotation
        columns are with respect to a left perturbation ``exp([e]x) R`` of the
        optimum (rad, Probe frame for ImageToProbe, Phantom frame for the correction).
    residuals_mm : (M,) ndarray of float, mm
        Residual components (x, y alternating) of the used frames at the optimum.
    residual_frame : (M,) ndarray of int
        Frame (index into the input frames) of each residual.
    residual_wire : (M,) ndarray of int
        Wire (index into the phantom's wires) of each residual.
    used : (F,) ndarray of bool
        Frames kept (not outliers, valid pose).
    frame_rms_mm : (F,) ndarray of float, mm
        RMS in-plane residual of each input frame at the optimum (NaN without a pose).
    condition_number : float
        Of the column-normalised Jacobian at the optimum.
    rounds : int
        Solve / outlier-exclusion rounds.
    cost : float
        Final value of the robust cost.
    noise : FrameNoise or None
        The estimated variance components of a GLS fit (``noise_model`` other
        than ``"independent"``); its ``model`` names the residual model.
    """

    image_to_probe: NDArray[np.float64]
    spacing_mm_per_px: NDArray[np.float64]
    phantom_to_reference: NDArray[np.float64]
    phantom_correction: NDArray[np.float64]
    tracker_lag_s: float
    parameter_names: tuple[str, ...]
    parameters: NDArray[np.float64]
    jacobian: NDArray[np.float64]
    residuals_mm: NDArray[np.float64]
    residual_frame: NDArray[np.int64]
    residual_wire: NDArray[np.int64]
    used: NDArray[np.bool_]
    frame_rms_mm: NDArray[np.float64]
    condition_number: float
    rounds: int
    cost: float
    noise: FrameNoise | None = None


class _Model:
    """Residuals and exact Jacobian of the all-wire in-plane cost (see module notes)."""

    def __init__(
        self,
        points_px: NDArray[np.float64],
        probe_to_reference: NDArray[np.float64],
        phantom_to_reference: NDArray[np.float64],
        origins_mm: NDArray[np.float64],
        directions: NDArray[np.float64],
        *,
        isotropic: bool,
        refine_phantom: bool,
        pose_at_lag: Callable[[float], NDArray[np.float64]] | None,
    ) -> None:
        self.points = points_px
        self.probe_to_reference = probe_to_reference
        self.phantom_to_reference = phantom_to_reference
        self.origins, self.directions = origins_mm, directions
        self.isotropic, self.refine_phantom = isotropic, refine_phantom
        self.pose_at_lag = pose_at_lag
        names = ["rot_x_rad", "rot_y_rad", "rot_z_rad", "tx_mm", "ty_mm", "tz_mm"]
        names += ["s_mm_per_px"] if isotropic else ["sx_mm_per_px", "sy_mm_per_px"]
        if refine_phantom:
            names += ["phantom_rot_x_rad", "phantom_rot_y_rad", "phantom_rot_z_rad"]
            names += ["phantom_tx_mm", "phantom_ty_mm", "phantom_tz_mm"]
        if pose_at_lag is not None:
            names += ["tracker_lag_s"]
        self.names = tuple(names)
        self.set_frames(np.ones(len(points_px), dtype=bool))

    def set_frames(self, used: NDArray[np.bool_]) -> None:
        ok = used[:, None] & np.all(np.isfinite(self.points), axis=2)
        self.obs_frame, self.obs_wire = np.nonzero(ok)
        self.obs_uv = self.points[self.obs_frame, self.obs_wire]

    # parameter vector layout ------------------------------------------------
    def unpack(self, x: NDArray[np.float64], r0: NDArray[np.float64]):
        i = 0
        w = x[i : i + 3]
        i += 3
        t = x[i : i + 3]
        i += 3
        if self.isotropic:
            sx = sy = x[i]
            i += 1
        else:
            sx, sy = x[i], x[i + 1]
            i += 2
        phi = rho = None
        if self.refine_phantom:
            phi, rho = x[i : i + 3], x[i + 3 : i + 6]
            i += 6
        lag = x[i] if self.pose_at_lag is not None else 0.0
        rot = rotvec_to_matrix(w) @ r0
        return w, rot, t, sx, sy, phi, rho, lag

    def _phantom_to_probe(self, lag: float) -> NDArray[np.float64]:
        p2r = self.probe_to_reference if self.pose_at_lag is None else self.pose_at_lag(lag)
        return invert(p2r) @ self.phantom_to_reference

    def evaluate(self, x, r0, *, jacobian: bool, fixed_lag_s: float = 0.0):
        w, rot, t, sx, sy, phi, rho, lag = self.unpack(x, r0)
        if self.pose_at_lag is None:
            lag = fixed_lag_s
        g = self._phantom_to_probe(lag)[self.obs_frame]  # (M, 4, 4)
        a = self.origins[self.obs_wire]
        d = self.directions[self.obs_wire]
        if phi is not None:
            rc = rotvec_to_matrix(phi)
            a = a @ rc.T + rho
            d = d @ rc.T
        g_rot = g[:, :3, :3]
        a_p = np.einsum("mij,mj->mi", g_rot, a) + g[:, :3, 3]
        d_p = np.einsum("mij,mj->mi", g_rot, d)
        a_i = np.einsum("mi,ij->mj", a_p - t, rot)  # R^T (a_p - t), row form
        d_i = np.einsum("mi,ij->mj", d_p, rot)
        s = -a_i[:, 2] / d_i[:, 2]
        q = a_i + s[:, None] * d_i
        u, v = self.obs_uv[:, 0], self.obs_uv[:, 1]
        res = np.empty((len(u), 2))
        res[:, 0] = q[:, 0] - sx * u
        res[:, 1] = q[:, 1] - sy * v
        if not jacobian:
            return res.reshape(-1)
        m = len(u)
        n_par = len(self.names)
        jac = np.zeros((m, 2, n_par))
        # Pi_xy: rows x, y of I - d' e_z^T / d'_z   (M, 2, 3)
        pi = np.zeros((m, 2, 3))
        pi[:, 0, 0] = pi[:, 1, 1] = 1.0
        pi[:, 0, 2] = -d_i[:, 0] / d_i[:, 2]
        pi[:, 1, 2] = -d_i[:, 1] / d_i[:, 2]
        pi_rt = pi @ rot.T  # Pi R^T, (M, 2, 3)
        y = a_p + s[:, None] * d_p - t  # x_p(s*) - t, Probe frame
        jl = _left_jacobian(w)
        jac[:, :, 0:3] = np.einsum("mab,mbc->mac", pi_rt, _skew(y)) @ jl
        jac[:, :, 3:6] = -pi_rt
        i = 6
        if self.isotropic:
            jac[:, 0, i], jac[:, 1, i] = -u, -v
            i += 1
        else:
            jac[:, 0, i] = -u
            jac[:, 1, i + 1] = -v
            i += 2
        if phi is not None:
            x_rot = a + s[:, None] * d - rho  # exp([phi]x) X at the crossing
            pi_rt_g = np.einsum("mab,mbc->mac", pi_rt, g_rot)
            jac[:, :, i : i + 3] = -np.einsum(
                "mab,mbc->mac", pi_rt_g, _skew(x_rot)
            ) @ _left_jacobian(phi)
            jac[:, :, i + 3 : i + 6] = pi_rt_g
            i += 6
        if self.pose_at_lag is not None:
            g_plus = self._phantom_to_probe(lag + LAG_STEP_S)[self.obs_frame]
            g_minus = self._phantom_to_probe(lag - LAG_STEP_S)[self.obs_frame]
            dg = (g_plus - g_minus) / (2.0 * LAG_STEP_S)
            x_c = a + s[:, None] * d
            dx_p = np.einsum("mij,mj->mi", dg[:, :3, :3], x_c) + dg[:, :3, 3]
            jac[:, :, i] = np.einsum("mab,mb->ma", pi_rt, dx_p)
        return res.reshape(-1), jac.reshape(2 * m, n_par)


@dataclass(frozen=True, slots=True)
class _LMResult:
    x: NDArray[np.float64]
    cost: float
    iterations: int


def _huber(res: NDArray[np.float64], c: float) -> tuple[float, NDArray[np.float64]]:
    """Huber cost ``sum rho(r)`` and IRLS weights ``rho'(r) / r`` of residuals."""
    a = np.abs(res)
    inner = a <= c
    cost = float(np.sum(np.where(inner, 0.5 * res**2, c * a - 0.5 * c * c)))
    return cost, np.where(inner, 1.0, c / np.maximum(a, 1e-300))


def _huber_levenberg_marquardt(
    fun_jac: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]],
    x0: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    *,
    f_scale: float,
    max_iterations: int = 100,
    tol: float = 1e-12,
) -> _LMResult:
    """Minimise the Huber cost of ``fun_jac``'s residuals (Levenberg-Marquardt, IRLS).

    Each step solves the Marquardt-damped, Huber-reweighted normal equations
    ``(J^T W J + lambda diag(J^T W J)) dx = -J^T W r`` (iteratively reweighted
    least squares: W = rho'(r)/r; Holland & Welsch 1977), projects onto the
    bounds, and is accepted when the Huber cost decreases. The problem has at
    most 15 parameters, so the normal equations are formed with ``einsum``
    (no multithreaded BLAS, whose start-up dominates at this size and stalls
    on a loaded machine).

    References
    ----------
    Marquardt D. W., SIAM J. Appl. Math. 11(2):431-441, 1963. doi:10.1137/0111030
    Holland P. W., Welsch R. E., Commun. Stat. 6(9):813-827, 1977. doi:10.1080/03610927708827533
    """
    x = np.clip(x0, lower, upper)
    res, jac = fun_jac(x)
    cost, w = _huber(res, f_scale)
    damping = 1e-3
    it = 0
    while it < max_iterations:
        it += 1
        normal = np.einsum("mi,m,mj->ij", jac, w, jac)
        grad = np.einsum("mi,m,m->i", jac, w, res)
        diag = np.maximum(np.diag(normal), 1e-30)
        improved = False
        while damping < 1e12:
            step = np.linalg.solve(normal + damping * np.diag(diag), -grad)
            x_new = np.clip(x + step, lower, upper)
            res_new, jac_new = fun_jac(x_new)
            cost_new, w_new = _huber(res_new, f_scale)
            if cost_new <= cost:
                improved = True
                break
            damping *= 4.0
        if not improved:
            break
        small_step = np.all(np.abs(x_new - x) <= tol * (np.abs(x) + tol))
        small_gain = cost - cost_new <= tol * max(cost, 1e-300)
        x, res, jac, w = x_new, res_new, jac_new, w_new
        cost = cost_new
        damping = max(damping / 3.0, 1e-12)
        if small_step or small_gain:
            break
    return _LMResult(x=x, cost=cost, iterations=it)


def _condition(jac: NDArray[np.float64]) -> float:
    """Condition number of the column-normalised Jacobian (from its normal matrix)."""
    norms = np.sqrt(np.einsum("mi,mi->i", jac, jac))
    if np.any(norms == 0):
        return float("inf")
    normal = np.einsum("mi,mj->ij", jac, jac) / np.outer(norms, norms)
    eig = np.linalg.eigvalsh(normal)
    return float(np.sqrt(eig[-1] / eig[0])) if eig[0] > 0 else float("inf")


def _frame_rms(res: NDArray[np.float64], frames: NDArray[np.int64], n: int) -> NDArray[np.float64]:
    sq = res.reshape(-1, 2) ** 2
    total = np.bincount(frames, weights=sq.sum(axis=1), minlength=n)
    count = np.bincount(frames, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(total / count)


def _whitener(
    model: _Model, x: NDArray[np.float64], r0: NDArray[np.float64], lag: float, noise: FrameNoise
) -> Callable[..., tuple[NDArray[np.float64], NDArray[np.float64] | None]]:
    """The whitening of ``model``'s current frames under ``noise`` (fixed for one round)."""
    frames = model.obs_frame.copy()
    n_frames = len(model.points)
    if noise.pose_cov_mm2 is None:
        return lambda r, j=None: _whiten(r, j, frames, n_frames, noise)
    _, jac = model.evaluate(x, r0, jacobian=True, fixed_lag_s=lag)
    return _pose_whitener(jac[:, POSE_COLUMNS[noise.model]], frames, noise)


def solution_whitener(
    solution: NonlinearSolution,
) -> Callable[[NDArray[np.float64]], NDArray[np.float64]] | None:
    """The GLS whitening ``W`` of a solution fitted with a frame noise model (else None).

    A generalised least-squares fit (``noise_model`` "frame", "pose" or "rigid") is
    the ordinary least-squares fit of the whitened residuals ``W r`` (``W`` block
    diagonal by frame, :func:`_whiten` / :func:`_pose_whitener` with the
    solution's variance components, at the optimum). Its sandwich covariance
    and first-order sensitivities are those of least squares with ``W J``,
    ``W r`` and ``W dr/dx`` in place of ``J``, ``r`` and ``dr/dx``
    (``cov = (J^T W^T W J)^-1 J^T W^T Omega W J (J^T W^T W J)^-1``).

    Returns
    -------
    callable or None
        ``apply(a)`` for an (R,) or (R, Q) array whose rows are the solution's
        residual components (``residual_frame`` order); None for an
        ``"independent"`` fit (W = I).
    """
    noise = solution.noise
    if noise is None:
        return None
    frames = np.asarray(solution.residual_frame[::2], dtype=np.int64)
    if noise.pose_cov_mm2 is None:
        n_frames = int(frames.max()) + 1 if len(frames) else 0

        def apply_frame(a: NDArray[np.float64]) -> NDArray[np.float64]:
            a = np.asarray(a, dtype=np.float64)
            if a.ndim == 1:
                return _whiten(a, None, frames, n_frames, noise)[0]
            return _whiten(np.zeros(len(a)), a, frames, n_frames, noise)[1]

        return apply_frame
    pose_w = _pose_whitener(solution.jacobian[:, POSE_COLUMNS[noise.model]], frames, noise)

    def apply_pose(a: NDArray[np.float64]) -> NDArray[np.float64]:
        a = np.asarray(a, dtype=np.float64)
        if a.ndim == 1:
            return pose_w(a)[0]
        return pose_w(np.zeros(len(a)), a)[1]

    return apply_pose


def refine_nonlinear(
    points_px: ArrayLike,
    probe_to_reference: ArrayLike,
    phantom_to_reference: ArrayLike,
    origins_mm: ArrayLike,
    directions: ArrayLike,
    initial_image_to_probe: ArrayLike,
    *,
    isotropic: bool = False,
    refine_phantom: bool = False,
    estimate_lag: bool = False,
    timestamps_s: ArrayLike | None = None,
    pose_track: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
    tracker_lag_s: float = 0.0,
    max_lag_s: float = 0.5,
    robust_scale_mm: float | None = None,
    noise_model: str = "independent",
    n_sigma: float = 3.0,
    max_rounds: int = 6,
    max_condition: float = MAX_CONDITION,
    method_name: str = "nonlinear",
) -> NonlinearSolution:
    """Refine ImageToProbe by minimising the in-plane reprojection of every wire.

    Parameters
    ----------
    points_px : (F, W, 2) array_like of float, px
        Segmented dots per frame in the phantom's wire order; NaN rows for
        missing dots (those residuals are left out).
    probe_to_reference : (F, 4, 4) array_like of float
        ProbeToReference per frame (at image time; used when not estimating the lag).
    phantom_to_reference : (4, 4) array_like of float
        PhantomToReference (from the config).
    origins_mm, directions : (W, 3) array_like of float, Phantom frame
        Wire lines (:func:`uscal.calib.nwire.middle_wire.wire_lines`).
    initial_image_to_probe : (4, 4) array_like of float
        Seed (e.g. the affine or Besl fit); orthogonalised.
    isotropic : bool
        One spacing for both image axes.
    refine_phantom : bool
        Also estimate a rigid correction of PhantomToReference (6 parameters).
    estimate_lag : bool
        Also estimate the tracker lag; needs ``timestamps_s`` and ``pose_track``.
    timestamps_s : (F,) array_like of float, s
        Image times of the frames (``estimate_lag``, or a fixed ``tracker_lag_s``).
    pose_track : (times_s (T,), ProbeToReference (T, 4, 4), valid (T,)), optional
        The tracker poses to interpolate at ``t_f + lag``.
    tracker_lag_s : float
        Fixed lag (``estimate_lag=False``) or the starting value, s.
    max_lag_s : float
        Bound on the estimated lag, s; frames whose pose cannot be
        interpolated over the whole range ``lag +- max_lag_s`` are left out.
    robust_scale_mm : float, optional
        Huber scale of the residuals; default adaptive (2.5 robust sigmas of
        the previous round, 1 mm in the first).
    noise_model : {"independent", "frame", "pose", "rigid"}
        Residual model (:mod:`uscal.calib.nwire._noise`). ``"independent"``: every
        residual counts alike (ordinary robust least squares). ``"frame"``:
        generalised least squares for residuals that share a per-frame common
        shift: per axis the covariance of a frame's residuals is
        ``s_c^2 1 1^T + s_i^2 I``, its components estimated from the residuals
        (:func:`frame_noise_components`) and the fit repeated until they settle
        (iterated feasible GLS; Huber loss and frame-outlier rule on the
        whitened residuals). ``"pose"``: the same with a per-frame random 3D
        translation of the wires instead of an in-plane shift
        (:func:`pose_noise_components`), so that a frame's elevation error,
        which moves only the crossings of oblique wires, is modelled too.
        ``"rigid"``: a per-frame random rigid motion (rotation and translation)
        of the wires, what a pose error of either tracked tool does to a frame.
        The solution's ``residuals_mm``, ``jacobian`` and ``frame_rms_mm`` are
        the plain (not whitened) ones. The default of ``uscal nwire`` is
        chosen among these by truth and held-out evidence
        (``benchmarks/bench_estimators.py``, ``docs/nwire.md``).
    n_sigma : float
        Frame-outlier threshold, in robust sigmas of the per-frame RMS.
    max_rounds : int
        Maximum solve / exclusion rounds.
    max_condition : float
        Refuse when the column-normalised Jacobian's condition number exceeds it.
    method_name : str
        Name used in messages.

    Returns
    -------
    NonlinearSolution

    Raises
    ------
    InputError
        Inconsistent shapes, or ``estimate_lag`` without timestamps and poses.
    DegenerateDataError
        No frame with enough dots, an ill-conditioned problem (with the condition
        number and the weakest parameter), or a sweep whose velocity never
        reverses when estimating the lag.
    """
    if noise_model not in NOISE_MODELS:
        raise InputError(
            f"noise_model must be one of {', '.join(NOISE_MODELS)}, got {noise_model!r}"
        )
    pts = np.asarray(points_px, dtype=np.float64)
    p2r = np.asarray(probe_to_reference, dtype=np.float64)
    ph2r = np.asarray(phantom_to_reference, dtype=np.float64)
    a = np.asarray(origins_mm, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[2] != 2 or pts.shape[1] != len(a):
        raise InputError(f"points_px must have shape (F, {len(a)}, 2), got {pts.shape}")
    if p2r.shape != (len(pts), 4, 4):
        raise InputError(f"probe_to_reference must have shape ({len(pts)}, 4, 4), got {p2r.shape}")
    n_frames = len(pts)
    candidate = np.ones(n_frames, dtype=bool)
    pose_at_lag = None
    fixed_lag_s = float(tracker_lag_s)
    if estimate_lag or (fixed_lag_s != 0.0 and pose_track is not None):
        from uscal.trackers.interpolate import interpolate_poses

        if timestamps_s is None or pose_track is None:
            raise InputError("a tracker lag needs timestamps_s and pose_track")
        times = np.asarray(timestamps_s, dtype=np.float64)
        track_t, track_p, track_v = (np.asarray(x) for x in pose_track)
        if times.shape != (n_frames,):
            raise InputError(f"timestamps_s must have shape ({n_frames},), got {times.shape}")
        if estimate_lag:
            reversals, swing = count_motion_reversals(track_p[track_v, :3, 3])
            if reversals == 0:
                raise DegenerateDataError(
                    f"--estimate-lag: the sweep's velocity never reverses along its "
                    f"principal axis (range {swing:.1f} mm): lag and translation are "
                    f"indistinguishable; record a sweep that moves back and forth"
                )
            lo, hi = fixed_lag_s - max_lag_s, fixed_lag_s + max_lag_s
        else:
            lo = hi = fixed_lag_s
        for lag in (lo, hi, fixed_lag_s):
            _, ok = interpolate_poses(track_t, track_p, track_v, times, lag_s=lag)
            candidate &= ok

        def pose_at(lag: float, _t=times, _c=candidate) -> NDArray[np.float64]:
            poses, _ = interpolate_poses(track_t, track_p, track_v, _t, lag_s=lag)
            out = p2r.copy()
            out[_c] = poses[_c]
            return out

        if estimate_lag:
            pose_at_lag = pose_at
        else:
            p2r = pose_at(fixed_lag_s)
    model = _Model(
        pts,
        p2r,
        ph2r,
        a,
        d,
        isotropic=isotropic,
        refine_phantom=refine_phantom,
        pose_at_lag=pose_at_lag,
    )
    enough = np.count_nonzero(np.isfinite(pts).all(axis=2), axis=1) >= 3
    used = candidate & enough
    if not used.any():
        raise DegenerateDataError(f"{method_name} calibration: no frame with 3 or more dots")
    r0, t0, s0 = split_image_to_probe(initial_image_to_probe)
    x = np.concatenate([np.zeros(3), t0, [s0.mean()] if isotropic else s0])
    if refine_phantom:
        x = np.concatenate([x, np.zeros(6)])
    if estimate_lag:
        x = np.concatenate([x, [fixed_lag_s]])
    lower = np.full(len(x), -np.inf)
    upper = np.full(len(x), np.inf)
    if estimate_lag:
        lower[-1], upper[-1] = fixed_lag_s - max_lag_s, fixed_lag_s + max_lag_s

    model.set_frames(used)
    _, jac0 = model.evaluate(x, r0, jacobian=True, fixed_lag_s=fixed_lag_s)
    if 2 * len(model.obs_frame) < len(x):
        raise DegenerateDataError(
            f"{method_name} calibration: {2 * len(model.obs_frame)} equations for "
            f"{len(x)} parameters"
        )
    cond = _condition(jac0)
    if not cond <= max_condition:
        norms = np.linalg.norm(jac0, axis=0)
        _, sv, vt = np.linalg.svd(jac0 / np.where(norms > 0, norms, 1.0), full_matrices=False)
        weakest = model.names[int(np.argmax(np.abs(vt[-1])))]
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")  # precise, for the message
        wanted = ["rotation, translation and pixel spacing"]
        if refine_phantom:
            wanted.append("the PhantomToReference correction")
        if estimate_lag:
            wanted.append("the tracker lag")
        raise DegenerateDataError(
            f"{method_name} calibration is ill-conditioned (condition number {cond:.3g} > "
            f"{max_condition:.3g}, weakest parameter {weakest}): the frames do not determine "
            f"{' and '.join(wanted)}; record more varied probe positions and rotations"
        )

    scale = 1.0 if robust_scale_mm is None else float(robust_scale_mm)
    noise: FrameNoise | None = None
    sizes = np.zeros(0)
    rounds, result = 0, None
    while rounds < max_rounds:
        rounds += 1
        model.set_frames(used)
        whitener = None if noise is None else _whitener(model, x, r0, fixed_lag_s, noise)

        def fun_jac(z, _r0=r0, _w=whitener):
            res_z, jac_z = model.evaluate(z, _r0, jacobian=True, fixed_lag_s=fixed_lag_s)
            return (res_z, jac_z) if _w is None else _w(res_z, jac_z)

        result = _huber_levenberg_marquardt(fun_jac, x, lower, upper, f_scale=scale)
        # re-centre the rotation so that w stays small (exact: R = exp([w]) R0)
        _, rot, *_ = model.unpack(result.x, r0)
        r0, x = rot, result.x.copy()
        x[:3] = 0.0
        settled = True
        if noise_model != "independent":
            res_u, jac_u = model.evaluate(x, r0, jacobian=True, fixed_lag_s=fixed_lag_s)
            if noise_model == "frame":
                noise = frame_noise_components(res_u, model.obs_frame, n_frames)
                new_sizes = np.concatenate([noise.common_var_mm2, noise.rest_var_mm2])
            else:
                noise = pose_noise_components(
                    res_u,
                    jac_u[:, POSE_COLUMNS[noise_model]],
                    model.obs_frame,
                    model=noise_model,
                )
                assert noise.pose_cov_mm2 is not None
                new_sizes = np.concatenate([noise.pose_cov_mm2.ravel(), noise.rest_var_mm2])
            # iterated feasible GLS: stop once the variance components settle
            settled = sizes.shape == new_sizes.shape and np.allclose(
                np.sqrt(np.abs(new_sizes)), np.sqrt(np.abs(sizes)), rtol=0.01, atol=1e-4
            )
            sizes = new_sizes
        model.set_frames(candidate & enough)
        res_all = model.evaluate(x, r0, jacobian=False, fixed_lag_s=fixed_lag_s)
        if noise is not None:
            res_all = _whitener(model, x, r0, fixed_lag_s, noise)(res_all)[0]
        frame_rms = _frame_rms(res_all, model.obs_frame, n_frames)
        in_use = frame_rms[used]
        med = float(np.median(in_use))
        mad = 1.4826 * float(np.median(np.abs(in_use - med)))
        if robust_scale_mm is None:
            res_used = res_all.reshape(-1, 2)[used[model.obs_frame]].reshape(-1)
            scale = max(2.5 * 1.4826 * float(np.median(np.abs(res_used))), 1e-3)
        threshold = med + n_sigma * max(mad, 1e-6)
        new_used = candidate & enough & (frame_rms <= threshold)
        if (np.array_equal(new_used, used) and settled) or not new_used.any():
            break
        used = new_used
    assert result is not None
    if noise is not None:  # report the plain in-plane RMS of every frame
        model.set_frames(candidate & enough)
        residuals = model.evaluate(x, r0, jacobian=False, fixed_lag_s=fixed_lag_s)
        frame_rms = _frame_rms(residuals, model.obs_frame, n_frames)
    model.set_frames(used)
    res, jac_opt = model.evaluate(x, r0, jacobian=True, fixed_lag_s=fixed_lag_s)
    _, rot, t, sx, sy, phi, rho, lag = model.unpack(x, r0)
    image_to_probe = complete_image_to_probe(rot[:, 0] * sx, rot[:, 1] * sy, t)
    image_to_probe[:3, 2] = rot[:, 2]
    correction = np.eye(4)
    if phi is not None:
        correction[:3, :3] = rotvec_to_matrix(phi)
        correction[:3, 3] = rho
    params = x.copy()
    params[:3] = matrix_to_rotvec(rot)
    if not estimate_lag:
        lag = fixed_lag_s
    elif max_lag_s > NARROW_LAG_S:
        if abs(lag - fixed_lag_s) > 0.98 * max_lag_s:
            raise DegenerateDataError(
                f"--estimate-lag: the estimate ({lag * 1000:.0f} ms) is at the limit of the "
                f"search range ({fixed_lag_s * 1000:.0f} +- {max_lag_s * 1000:.0f} ms): the "
                f"motion does not determine the lag"
            )
        # frames near the ends were left out for the whole +-max_lag_s search range;
        # solve again around the estimate so that they come back
        seed = complete_image_to_probe(rot[:, 0] * sx, rot[:, 1] * sy, t)
        narrow = refine_nonlinear(
            pts,
            p2r,
            ph2r,
            a,
            d,
            seed,
            isotropic=isotropic,
            refine_phantom=refine_phantom,
            estimate_lag=True,
            timestamps_s=timestamps_s,
            pose_track=pose_track,
            tracker_lag_s=float(lag),
            max_lag_s=NARROW_LAG_S,
            robust_scale_mm=robust_scale_mm,
            noise_model=noise_model,
            n_sigma=n_sigma,
            max_rounds=max_rounds,
            max_condition=max_condition,
            method_name=method_name,
        )
        return dataclasses.replace(narrow, rounds=narrow.rounds + rounds)
    logger.info(
        "%s calibration: %d rounds, %d of %d frames used, RMS %.3f mm",
        method_name,
        rounds,
        int(used.sum()),
        n_frames,
        float(np.sqrt(2.0 * np.mean(res**2))),
    )
    return NonlinearSolution(
        image_to_probe=image_to_probe,
        spacing_mm_per_px=np.array([sx, sy], dtype=np.float64),
        phantom_to_reference=ph2r @ correction,
        phantom_correction=correction,
        tracker_lag_s=float(lag),
        parameter_names=model.names,
        parameters=params,
        jacobian=jac_opt,
        residuals_mm=res,
        residual_frame=np.repeat(model.obs_frame, 2).astype(np.int64),
        residual_wire=np.repeat(model.obs_wire, 2).astype(np.int64),
        used=used,
        frame_rms_mm=frame_rms,
        condition_number=_condition(jac_opt),
        rounds=rounds,
        cost=float(result.cost),
        noise=noise,
    )
