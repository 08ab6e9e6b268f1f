"""The residual model of the all-wire N-wire refinement, its exact Jacobian and the solver.

:class:`_Model` evaluates the in-plane reprojection residual of every wire and its
hand-derived Jacobian (the model and the derivation are in the notes of
:mod:`uscal.calib.nwire.nonlinear`); :func:`_huber_levenberg_marquardt` minimises
their Huber cost. :func:`uscal.calib.nwire.nonlinear.refine_nonlinear` drives them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uscal.calib.nwire._noise import POSE_COLUMNS, FrameNoise
from uscal.calib.nwire._noise import frame_whiten as _whiten
from uscal.calib.nwire._noise import pose_whitener as _pose_whitener
from uscal.trackers._rotvec import rotvec_to_matrix
from uscal.trackers.se3 import invert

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
        # without a lag to estimate, the poses do not depend on x: the wires of these
        # frames in Probe are computed once (the same arrays every evaluation would make)
        self._fixed: tuple[NDArray[np.float64], ...] | None = None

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

    def _wires_in_probe(self, lag: float, phi, rho) -> tuple[NDArray[np.float64], ...]:
        """PhantomToProbe rotation, the wires' points and directions (Phantom, after the
        correction) and both in Probe, per observation of the current frames."""
        fixed = self.pose_at_lag is None and phi is None
        if fixed and self._fixed is not None:
            return self._fixed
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
        if fixed:
            self._fixed = (g_rot, a, d, a_p, d_p)
        return g_rot, a, d, a_p, d_p

    def evaluate(self, x, r0, *, jacobian: bool, fixed_lag_s: float = 0.0):
        w, rot, t, sx, sy, phi, rho, lag = self.unpack(x, r0)
        if self.pose_at_lag is None:
            lag = fixed_lag_s
        g_rot, a, d, a_p, d_p = self._wires_in_probe(lag, phi, rho)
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
    first: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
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
    # first: fun_jac(x0) when the caller has it already
    res, jac = first if first is not None and np.array_equal(x, x0) else fun_jac(x)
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
    model: _Model,
    x: NDArray[np.float64],
    r0: NDArray[np.float64],
    lag: float,
    noise: FrameNoise,
    jac: NDArray[np.float64] | None = None,
) -> Callable[..., tuple[NDArray[np.float64], NDArray[np.float64] | None]]:
    """The whitening of ``model``'s current frames under ``noise`` (fixed for one round).

    ``jac``: the model's Jacobian at ``x`` on its current frames, when already known.
    """
    frames = model.obs_frame.copy()
    n_frames = len(model.points)
    if noise.pose_cov_mm2 is None:
        return lambda r, j=None: _whiten(r, j, frames, n_frames, noise)
    if jac is None:
        _, jac = model.evaluate(x, r0, jacobian=True, fixed_lag_s=lag)
    return _pose_whitener(jac[:, POSE_COLUMNS[noise.model]], frames, noise)
