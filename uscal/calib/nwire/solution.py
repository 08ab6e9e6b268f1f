"""The result of the nonlinear N-wire refinement and its GLS whitening.

:class:`NonlinearSolution` is what :func:`uscal.calib.nwire.nonlinear.refine_nonlinear`
returns (the Jacobian, residuals and frame of each residual at the optimum, for the
frame-clustered covariance of :mod:`uscal.calib.nwire.uncertainty`);
:func:`solution_whitener` gives the whitening of a generalised least-squares fit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uscal.calib.nwire._noise import POSE_COLUMNS, FrameNoise
from uscal.calib.nwire._noise import frame_whiten as _whiten
from uscal.calib.nwire._noise import pose_whitener as _pose_whitener

__all__ = ["NonlinearSolution", "solution_whitener"]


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
