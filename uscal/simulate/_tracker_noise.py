"""Tool poses as an optical tracker reports them (the simulators' tracker noise model).

Each tool carries four retro-reflective markers (:data:`MARKER_LAYOUT_MM`, the
layout of a common passive tool, spread over ~90 mm); every marker position
measured in the Tracker frame gets isotropic Gaussian noise whose 3D RMS is
``noise_mm`` (Polaris-like: 0.1-0.25 mm), optionally correlated over time
(first-order autoregressive with correlation time ``correlation_s``); the
reported pose is the least-squares rigid fit of the tool's marker layout to
the noisy markers (Arun et al. 1987, the SVD form of Horn's method), as a
tracker does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uscal.trackers.markers import MARKER_LAYOUT_MM

__all__ = ["fit_poses", "noisy_poses"]


def fit_poses(model_mm: NDArray[np.float64], measured_mm: NDArray[np.float64]) -> NDArray:
    """(N, 4, 4) least-squares rigid maps of ``model_mm`` (M, 3) onto ``measured_mm`` (N, M, 3).

    Arun, Huang & Blostein 1987 (doi:10.1109/TPAMI.1987.4767965), batched.
    """
    cm = model_mm.mean(axis=0)
    cq = measured_mm.mean(axis=1)
    h = np.einsum("mi,nmj->nij", model_mm - cm, measured_mm - cq[:, None, :])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", vt, u)))
    fix = np.ones((len(h), 3))
    fix[:, 2] = d
    rot = np.einsum("nji,nj,nkj->nik", vt, fix, u)  # V diag(1,1,d) U^T
    poses = np.zeros((len(h), 4, 4))
    poses[:, :3, :3] = rot
    poses[:, :3, 3] = cq - rot @ cm
    poses[:, 3, 3] = 1.0
    return poses


def noisy_poses(
    poses: NDArray[np.float64],
    times_s: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    noise_mm: float,
    correlation_s: float,
) -> NDArray[np.float64]:
    """Tool poses (N, 4, 4) as an optical tracker reports them (see the module docstring)."""
    if noise_mm == 0.0:
        return poses.copy()
    markers = np.einsum("nij,mj->nmi", poses[:, :3, :3], MARKER_LAYOUT_MM) + poses[:, None, :3, 3]
    sd = noise_mm / np.sqrt(3.0)  # 3D RMS -> per axis
    white = rng.normal(0.0, sd, markers.shape)
    if correlation_s > 0.0:
        # e_k = rho e_{k-1} + sqrt(1 - rho^2) w_k, rho = exp(-dt / tau): stationary, sd kept
        noise = np.empty_like(white)
        noise[0] = white[0]
        rho = np.exp(-np.diff(times_s) / correlation_s)
        for k in range(1, len(white)):
            noise[k] = rho[k - 1] * noise[k - 1] + np.sqrt(1.0 - rho[k - 1] ** 2) * white[k]
    else:
        noise = white
    return fit_poses(MARKER_LAYOUT_MM, markers + noise)
