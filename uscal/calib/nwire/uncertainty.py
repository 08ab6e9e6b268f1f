"""The N-wire calibration's uncertainty: its covariance, 95 % radius map and report.

The generic machinery (cluster-robust sandwich, stated-input propagation, point
covariances, the 95 % radius, the moving-block bootstrap) is in
:mod:`uscal.calib.covariance`, whose docstring gives the method and references;
this module applies it to the N-wire residual model of :mod:`uscal.calib.nwire.nonlinear`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal._files import all_or_nothing
from uscal.calib._resampling import default_block_length
from uscal.calib.covariance import (
    MEAN_TO_RMS_3D,
    RADIUS95_ISOTROPIC,
    BootstrapResult,
    ToolError,
    block_bootstrap,
    calibration_reproducibility,
    correlated_input_covariance,
    first_order_sensitivity,
    image_grid_px,
    image_landmarks_px,
    image_point_jacobian,
    marker_pose_covariance,
    point_covariance,
    pose_point_jacobian,
    radius95,
    reference_point_covariance,
    sandwich_covariance,
    sandwich_expectation,
)

logger = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- figure


def write_error_map(
    radius_mm: ArrayLike,
    image_size: tuple[int, int],
    path: str | Path,
    *,
    title: str = "95% error radius of mapped image points (Probe frame)",
) -> Path:
    """PNG map of the 95% radius over the image (``radius_mm`` on a regular (ny, nx) grid)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uscal._files import atomic_path

    r = np.asarray(radius_mm, dtype=np.float64)
    w, h = image_size
    fig, ax = plt.subplots(figsize=(6, 4.8 * h / max(w, 1) + 0.8))
    im = ax.imshow(
        r,
        extent=(-0.5, w - 0.5, h - 0.5, -0.5),
        origin="upper",
        cmap="viridis",
        interpolation="bilinear",
        aspect="equal",
    )
    levels = np.linspace(float(r.min()), float(r.max()), 6)
    if levels[-1] > levels[0]:
        ny, nx = r.shape
        cs = ax.contour(
            np.linspace(0, w - 1, nx),
            np.linspace(0, h - 1, ny),
            r,
            levels=levels[1:-1],
            colors="w",
            linewidths=0.6,
        )
        ax.clabel(cs, fmt="%.2f", fontsize=7)
    fig.colorbar(im, ax=ax, label="radius95 (mm)")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return target


def summarize_radius(radius_landmarks_mm: ArrayLike, radius_grid_mm: ArrayLike) -> dict[str, Any]:
    """``{"centre", "corners": [4], "max"}`` of the 95% radius (mm) for the JSON."""
    lm = np.asarray(radius_landmarks_mm, dtype=np.float64)
    grid = np.asarray(radius_grid_mm, dtype=np.float64)
    return {
        "centre": float(lm[0]),
        "corners": [float(x) for x in lm[1:5]],
        "max": float(max(float(grid.max()), float(lm.max()))),
    }


# ----------------------------------------------------------------------------- N-wire workflow


def _small_pose(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """``exp(xi)`` as a 4x4 (rotation vector rad, translation mm)."""
    from uscal.calib.nwire._rotvec import rotvec_to_matrix

    out = np.eye(4)
    out[:3, :3] = rotvec_to_matrix(xi[:3])
    out[:3, 3] = xi[3:]
    return out


_STEPS = np.array([1e-5, 1e-5, 1e-5, 1e-3, 1e-3, 1e-3])
"""Central-difference steps of pose perturbations (rad, mm)."""


@dataclass(frozen=True, slots=True)
class NWireUncertainty:
    """Uncertainty of an N-wire calibration (see the module notes).

    Attributes
    ----------
    parameter_names : tuple of str
        The solver's parameters (rotation as a left perturbation, rad).
    parameters : (P,) ndarray
        Their values.
    covariance : (P, P) ndarray
        Total: capture (sandwich) + phantom registration + tracker tools.
    capture_covariance, phantom_covariance, tracker_covariance : (P, P) ndarray
        The three parts.
    bandwidth_frames : int
        Neighbouring frames whose errors the sandwich takes as correlated.
    n_frames : int
        Frames (clusters) used.
    image_size : (int, int)
    radius95_landmarks_mm : (5,) ndarray
        95% radius in Probe at the image centre and the four corners.
    radius95_grid_mm : (ny, nx) ndarray
        95% radius on a regular grid of pixel centres over the image.
    grid_px : (ny*nx, 2) ndarray
    phantom_error_mm : float or None
        The stated PhantomToReference Error (mean landmark residual).
    tools : tuple of ToolError
    bootstrap : BootstrapResult or None
    bootstrap_covariance : (P, P) ndarray or None
    cr_mm : (5,) ndarray or None
        Calibration reproducibility at the centre and corners (block resamples).
    """

    parameter_names: tuple[str, ...]
    parameters: NDArray[np.float64]
    covariance: NDArray[np.float64]
    capture_covariance: NDArray[np.float64]
    phantom_covariance: NDArray[np.float64]
    tracker_covariance: NDArray[np.float64]
    bandwidth_frames: int
    n_frames: int
    image_size: tuple[int, int]
    radius95_landmarks_mm: NDArray[np.float64]
    radius95_grid_mm: NDArray[np.float64]
    grid_px: NDArray[np.float64]
    image_to_probe: NDArray[np.float64]
    phantom_error_mm: float | None
    tools: tuple[ToolError, ...]
    bootstrap: BootstrapResult | None
    bootstrap_covariance: NDArray[np.float64] | None
    cr_mm: NDArray[np.float64] | None

    @property
    def sd(self) -> NDArray[np.float64]:
        """(P,) standard deviations of the parameters (total)."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def probe_covariance(self, points_px: ArrayLike) -> NDArray[np.float64]:
        """(K, 3, 3) covariance in Probe of image points (K, 2) px mapped by ImageToProbe."""
        g = image_point_jacobian(self.image_to_probe, points_px, self.parameter_names)
        return point_covariance(g, self.covariance)

    def reference_covariance(
        self, points_px: ArrayLike, probe_to_reference: ArrayLike
    ) -> NDArray[np.float64]:
        """(K, 3, 3) covariance in Reference of image points at one probe pose.

        The calibration's covariance mapped through ProbeToReference, plus the
        tools' pose errors at each point (their lever arms).
        """
        uv = np.asarray(points_px, dtype=np.float64)
        m = self.image_to_probe
        p_probe = uv[:, :1] * m[:3, 0] + uv[:, 1:2] * m[:3, 1] + m[:3, 3]
        return reference_point_covariance(
            self.probe_covariance(uv), p_probe, probe_to_reference, tools=self.tools
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``uncertainty`` block of the ``uscal.nwire/1`` JSON."""

        def sd_of(c: NDArray[np.float64]) -> list[float]:
            return [float(x) for x in np.sqrt(np.clip(np.diag(c), 0.0, None))]

        out: dict[str, Any] = {
            "parameters": list(self.parameter_names),
            "values": [float(x) for x in self.parameters],
            "covariance": [[float(x) for x in row] for row in self.covariance],
            "sd": sd_of(self.covariance),
            "radius95_mm": summarize_radius(self.radius95_landmarks_mm, self.radius95_grid_mm),
            "frame": "Probe",
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "components": {
                "capture": {
                    "sd": sd_of(self.capture_covariance),
                    "clustered_by": "frame",
                    "bandwidth_frames": int(self.bandwidth_frames),
                    "frames": int(self.n_frames),
                },
                "phantom_registration": {
                    "sd": sd_of(self.phantom_covariance),
                    "error_mm": self.phantom_error_mm,
                },
                "tracker": {
                    "sd": sd_of(self.tracker_covariance),
                    "tools": [
                        {
                            "frame": t.frame,
                            "fit_rms_mm": float(t.fit_rms_mm),
                            "markers": len(t.markers_mm),
                            "correlation_s": (
                                None if math.isinf(t.correlation_s) else float(t.correlation_s)
                            ),
                        }
                        for t in self.tools
                    ],
                },
            },
            "radius95_capture_only_mm": summarize_radius(
                radius95(self._landmark_cov(self.capture_covariance)),
                np.zeros(1),
            ),
            "bootstrap": None,
            "cr_mm": None,
        }
        if self.bootstrap is not None and self.bootstrap_covariance is not None:
            sd_b = np.sqrt(np.clip(np.diag(self.bootstrap_covariance), 0.0, None))
            sd_c = np.sqrt(np.clip(np.diag(self.capture_covariance), 0.0, None))
            out["bootstrap"] = {
                "resamples": len(self.bootstrap.samples),
                "failures": int(self.bootstrap.failures),
                "block_length": int(self.bootstrap.block_length),
                "sd": [float(x) for x in sd_b],
                "sd_ratio_to_capture": [
                    float(b / c) if c > 0 else None for b, c in zip(sd_b, sd_c)
                ],
            }
        if self.cr_mm is not None:
            out["cr_mm"] = {
                "centre": float(self.cr_mm[0]),
                "corners": [float(x) for x in self.cr_mm[1:5]],
                "mean": float(np.mean(self.cr_mm)),
            }
        return out

    def _landmark_cov(self, cov: NDArray[np.float64]) -> NDArray[np.float64]:
        g = image_point_jacobian(
            self.image_to_probe, image_landmarks_px(self.image_size), self.parameter_names
        )
        return point_covariance(g, cov)


def _predicted_px(
    image_to_probe: NDArray[np.float64],
    probe_to_reference: NDArray[np.float64],
    phantom_to_reference: NDArray[np.float64],
    origins: NDArray[np.float64],
    directions: NDArray[np.float64],
) -> NDArray[np.float64]:
    from uscal.calib.nwire.middle_wire import wire_image_points
    from uscal.trackers.se3 import invert

    return wire_image_points(
        image_to_probe, invert(probe_to_reference) @ phantom_to_reference, origins, directions
    )


def nwire_residual_model(result: Any) -> dict[str, Any]:
    """The pieces of a nonlinear N-wire solution needed for propagation.

    Returns a dict with the solver frames (capture indices), their poses and
    points, the phantom lines, and a function ``residuals(p2r, ph2r)`` giving
    the solver's residual vector (mm, x/y alternating, the solver's order) for
    perturbed poses.
    """
    from uscal.calib.nwire.middle_wire import wire_lines

    sol = result.solution
    frames_capture = np.flatnonzero(result.segmented)
    obs_frame = sol.residual_frame[::2]
    obs_wire = sol.residual_wire[::2]
    origins, directions = wire_lines(result.phantom)
    m = result.fitted_image_to_probe
    spacing = np.linalg.norm(m[:3, :2], axis=0)
    pts = result.points_px[frames_capture]
    p2r = result.probe_to_reference[frames_capture]
    ph2r = result.phantom_to_reference

    def residuals(p2r_f: NDArray[np.float64], ph2r_x: NDArray[np.float64]) -> NDArray[np.float64]:
        pred = _predicted_px(m, p2r_f, ph2r_x, origins, directions)
        d = pred[obs_frame, obs_wire] - pts[obs_frame, obs_wire]
        return (d * spacing).reshape(-1)

    return {
        "frames_capture": frames_capture,
        "obs_frame": obs_frame,
        "p2r": p2r,
        "ph2r": ph2r,
        "residuals": residuals,
    }


def _phantom_input_jacobian(model: dict[str, Any]) -> NDArray[np.float64]:
    """d r / d xi of a PhantomToReference perturbation ``ph2r @ exp(xi)`` (Phantom frame)."""
    cols = []
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = _STEPS[k]
        plus = model["residuals"](model["p2r"], model["ph2r"] @ _small_pose(xi))
        minus = model["residuals"](model["p2r"], model["ph2r"] @ _small_pose(-xi))
        cols.append((plus - minus) / (2.0 * _STEPS[k]))
    return np.column_stack(cols)


def _tool_input_jacobian(model: dict[str, Any], frame: str) -> NDArray[np.float64]:
    """Per-residual d r / d xi of its own frame's tool error, (R, 6).

    Probe tool: ``ProbeToReference @ exp(xi)`` (Probe frame); reference tool:
    ``exp(-xi) @ ProbeToReference`` (``ReferenceToTracker @ exp(xi)``, Reference frame).
    The same perturbation is applied to every frame at once: each residual
    depends only on its own frame's pose, so each row is its own frame's derivative.
    """
    cols = []
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = _STEPS[k]
        if frame == "Probe":
            plus_p = model["p2r"] @ _small_pose(xi)
            minus_p = model["p2r"] @ _small_pose(-xi)
        else:
            plus_p = _small_pose(-xi) @ model["p2r"]
            minus_p = _small_pose(xi) @ model["p2r"]
        plus = model["residuals"](plus_p, model["ph2r"])
        minus = model["residuals"](minus_p, model["ph2r"])
        cols.append((plus - minus) / (2.0 * _STEPS[k]))
    return np.column_stack(cols)


def phantom_registration_covariance(phantom: Any, error_mm: float) -> NDArray[np.float64]:
    """6x6 covariance of a PhantomToReference perturbation (Phantom frame) from PLUS's Error.

    PLUS's ``Error`` of PhantomToReference is the mean landmark residual
    (FRE) of the landmark registration; for isotropic Gaussian residuals the
    RMS is ``sqrt(3 pi / 8)`` times the mean. The pose covariance follows from
    the landmark geometry (:func:`marker_pose_covariance`); a phantom without
    landmarks uses the eight corners of its wires' bounding box instead.
    """
    if not error_mm >= 0:
        raise InputError(f"the PhantomToReference error must be >= 0 mm, got {error_mm}")
    landmarks = np.array([lm.position_mm for lm in getattr(phantom, "landmarks", ())])
    if len(landmarks) < 3:
        ends = np.array([w.front_mm for w in phantom.wires] + [w.back_mm for w in phantom.wires])
        lo, hi = ends.min(axis=0), ends.max(axis=0)
        landmarks = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
    return marker_pose_covariance(landmarks, fit_rms_mm=float(error_mm) * MEAN_TO_RMS_3D)


def nwire_uncertainty(
    result: Any,
    *,
    phantom_to_reference_error_mm: float | None = None,
    phantom_covariance: ArrayLike | None = None,
    tools: Sequence[ToolError] = (),
    bandwidth_frames: int | None = None,
    n_bootstrap: int = 0,
    block_length: int | None = None,
    grid: tuple[int, int] = (21, 16),
    pose_track: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
    seed: int | np.random.Generator | None = 0,
) -> NWireUncertainty:
    """Uncertainty of an N-wire calibration (:class:`~uscal.calib.nwire.NWireCalibration`).

    Parameters
    ----------
    result : NWireCalibration
        A ``method="nonlinear"`` result (it carries the solver's Jacobian,
        residuals and frame of each residual at the optimum).
    phantom_to_reference_error_mm : float, optional
        PLUS's ``Error`` of PhantomToReference (mean landmark residual, mm).
    phantom_covariance : (6, 6) array_like, optional
        Or the covariance of a PhantomToReference perturbation directly
        (rotation vector rad, translation mm; Phantom frame).
    tools : ToolError sequence
        Stated pose errors of the probe and reference tools.
    bandwidth_frames : int, optional
        Neighbouring frames taken as correlated in the sandwich; default the
        frames in one second (:func:`default_block_length` - 1, at least 1).
    n_bootstrap : int
        Moving-block bootstrap resamples to check the sandwich and give the
        calibration reproducibility (0 = none; each resample is a re-fit).
    block_length : int, optional
        Frames per bootstrap block (default: one second of frames).
    grid : (nx, ny)
        Size of the radius95 map over the image.
    pose_track : (times_s, ProbeToReference, valid), optional
        The tracker poses the lag was estimated on (for the bootstrap of a
        ``--estimate-lag`` result: each resample re-estimates the lag).
    seed : seed or generator of the bootstrap.

    Returns
    -------
    NWireUncertainty

    Raises
    ------
    InputError
        Not a nonlinear result, or both phantom error forms given.
    DegenerateDataError
        Too few frames for a clustered covariance.
    """
    sol = getattr(result, "solution", None)
    if sol is None:
        raise InputError(
            f"uncertainty needs the nonlinear calibration (the {result.method} method has "
            "no Jacobian at an optimum)"
        )
    if phantom_to_reference_error_mm is not None and phantom_covariance is not None:
        raise InputError("give the PhantomToReference error or its covariance, not both")
    names = tuple(sol.parameter_names)
    from uscal.calib.nwire.nonlinear import solution_whitener

    # a GLS fit (frame noise model) is least squares on whitened residuals: whiten J, r, dr/dx
    whiten = solution_whitener(sol) or (lambda a: a)
    jac = whiten(sol.jacobian)
    model = nwire_residual_model(result)
    if phantom_to_reference_error_mm is not None or phantom_covariance is not None or tools:
        mismatch = float(
            np.max(
                np.abs(model["residuals"](model["p2r"], model["ph2r"]) - sol.residuals_mm),
                initial=0.0,
            )
        )
        if mismatch > 1e-6:
            logger.warning(
                "uncertainty: the poses of the result reproduce the solver's residuals only to "
                "%.3g mm; the stated-input terms are linearised at these poses",
                mismatch,
            )
    frames_solver = sol.residual_frame
    times = result.timestamps_s[model["frames_capture"]]
    n_clusters = len(np.unique(frames_solver))
    used_times = result.timestamps_s[result.used]
    rate = (1.0 / float(np.median(np.diff(used_times)))) if len(used_times) > 2 else None
    if bandwidth_frames is None:
        bandwidth_frames = max(
            1, default_block_length(max(n_clusters, 2), samples_per_second=rate) - 1
        )
    cov_capture = sandwich_covariance(
        jac, whiten(sol.residuals_mm), frames_solver, bandwidth=bandwidth_frames
    )
    n_par = len(names)
    cov_phantom = np.zeros((n_par, n_par))
    sigma_phantom = None
    if phantom_covariance is not None:
        sigma_phantom = np.asarray(phantom_covariance, dtype=np.float64)
        if sigma_phantom.shape != (6, 6):
            raise InputError(f"phantom_covariance must be (6, 6), got {sigma_phantom.shape}")
    elif phantom_to_reference_error_mm is not None:
        sigma_phantom = phantom_registration_covariance(
            result.phantom, phantom_to_reference_error_mm
        )
    if sigma_phantom is not None:
        a_ph = first_order_sensitivity(jac, whiten(_phantom_input_jacobian(model)))
        cov_phantom = a_ph @ sigma_phantom @ a_ph.T
    cov_tracker = np.zeros((n_par, n_par))
    if tools:
        bread = jac.T @ jac
        for tool in tools:
            d = whiten(_tool_input_jacobian(model, tool.frame))
            per_res = jac[:, :, None] * d[:, None, :]  # (R, P, 6)
            per_frame = np.zeros((len(times), n_par, 6))
            np.add.at(per_frame, frames_solver, per_res)
            a_f = -np.linalg.solve(bread[None], per_frame)  # (F, P, 6)
            full = correlated_input_covariance(
                a_f, tool.pose_covariance, times, correlation_s=tool.correlation_s
            )
            # the part of it the sandwich above already reports from the residuals
            seen = sandwich_expectation(
                jac,
                d,
                frames_solver,
                tool.pose_covariance,
                times,
                correlation_s=tool.correlation_s,
                bandwidth=bandwidth_frames,
                seed=seed,
            )
            lam, vec = np.linalg.eigh(0.5 * ((full - seen) + (full - seen).T))
            cov_tracker += (vec * np.clip(lam, 0.0, None)) @ vec.T
    total = cov_capture + cov_phantom + cov_tracker
    total = 0.5 * (total + total.T)

    size = tuple(result.image_size) if result.image_size is not None else None
    if size is None:
        pts = result.points_px[np.isfinite(result.points_px).all(axis=2)]
        size = (int(np.ceil(pts[:, 0].max())) + 1, int(np.ceil(pts[:, 1].max())) + 1)
    m = result.fitted_image_to_probe
    nx, ny = grid
    w, h = size
    uu, vv = np.meshgrid(np.linspace(0, w - 1, nx), np.linspace(0, h - 1, ny))
    grid_px = np.column_stack([uu.ravel(), vv.ravel()])
    cov_grid = point_covariance(image_point_jacobian(m, grid_px, names), total)
    r_grid = radius95(cov_grid).reshape(ny, nx)
    cov_lm = point_covariance(image_point_jacobian(m, image_landmarks_px(size), names), total)
    r_lm = radius95(cov_lm)

    boot = boot_cov = cr = None
    if n_bootstrap > 0:
        boot, samples_m = _nwire_bootstrap(
            result,
            n_bootstrap=n_bootstrap,
            block_length=block_length,
            seed=seed,
            frames_per_second=rate,
            pose_track=pose_track,
        )
        boot_cov = boot.covariance
        lm = image_landmarks_px(size)
        mapped = (
            lm[None, :, :1] * samples_m[:, None, :3, 0]
            + lm[None, :, 1:2] * samples_m[:, None, :3, 1]
            + samples_m[:, None, :3, 3]
        )
        cr = calibration_reproducibility(mapped)
    logger.info(
        "uncertainty: radius95 centre %.3f mm, max %.3f mm", float(r_lm[0]), float(r_grid.max())
    )
    return NWireUncertainty(
        parameter_names=names,
        parameters=np.asarray(sol.parameters, dtype=np.float64),
        covariance=total,
        capture_covariance=cov_capture,
        phantom_covariance=cov_phantom,
        tracker_covariance=cov_tracker,
        bandwidth_frames=int(bandwidth_frames),
        n_frames=int(n_clusters),
        image_size=(int(size[0]), int(size[1])),
        radius95_landmarks_mm=r_lm,
        radius95_grid_mm=r_grid,
        grid_px=grid_px,
        image_to_probe=m,
        phantom_error_mm=(
            None if phantom_to_reference_error_mm is None else float(phantom_to_reference_error_mm)
        ),
        tools=tuple(tools),
        bootstrap=boot,
        bootstrap_covariance=boot_cov,
        cr_mm=cr,
    )


def _nwire_bootstrap(
    result: Any,
    *,
    n_bootstrap: int,
    block_length: int | None,
    seed: int | np.random.Generator | None,
    frames_per_second: float | None,
    pose_track: tuple[ArrayLike, ArrayLike, ArrayLike] | None,
) -> tuple[BootstrapResult, NDArray[np.float64]]:
    """Block bootstrap of a nonlinear N-wire calibration over its used frames.

    Each resample re-fits from the optimum on the resampled frames (no new
    outlier exclusion) and returns the parameter deviations in the solver's
    parameterisation (rotation as ``log(R_b R^T)``); the re-fitted
    ImageToProbe matrices are returned too, for the reproducibility.
    """
    from scipy.spatial.transform import Rotation

    from uscal.calib.nwire.middle_wire import wire_lines
    from uscal.calib.nwire.nonlinear import refine_nonlinear

    sol = result.solution
    names = tuple(sol.parameter_names)
    isotropic = "s_mm_per_px" in names
    refine_phantom = "phantom_tx_mm" in names
    estimate_lag = "tracker_lag_s" in names
    if estimate_lag and pose_track is None:
        raise InputError("the bootstrap of a lag estimate needs the pose track (pose_track=)")
    track = None if pose_track is None else tuple(np.asarray(x) for x in pose_track)
    used = np.flatnonzero(result.used)
    origins, directions = wire_lines(result.phantom)
    m0 = result.fitted_image_to_probe
    r0 = m0[:3, :3] / np.linalg.norm(m0[:3, :3], axis=0)
    ph2r_input = result.phantom_to_reference @ np.linalg.inv(sol.phantom_correction)
    matrices: list[NDArray[np.float64]] = []

    def refit(idx: NDArray[np.intp]) -> NDArray[np.float64]:
        frames = used[idx]
        kwargs: dict[str, Any] = {}
        p2r = result.probe_to_reference[frames]
        if estimate_lag:
            assert track is not None
            kwargs = {
                "estimate_lag": True,
                "timestamps_s": result.timestamps_s[frames],
                "pose_track": track,
                "tracker_lag_s": float(result.tracker_lag_s),
            }
        if sol.noise is not None:  # a GLS fit: re-estimate its variance components too
            kwargs["noise_model"] = sol.noise.model
        s = refine_nonlinear(
            result.points_px[frames],
            p2r,
            ph2r_input,
            origins,
            directions,
            m0,
            isotropic=isotropic,
            refine_phantom=refine_phantom,
            n_sigma=np.inf,
            max_rounds=1 if sol.noise is None else 4,
            method_name="bootstrap",
            **kwargs,
        )
        mb = s.image_to_probe
        rb = mb[:3, :3] / np.linalg.norm(mb[:3, :3], axis=0)
        dev = np.asarray(s.parameters, dtype=np.float64) - np.asarray(sol.parameters)
        dev[:3] = Rotation.from_matrix(rb @ r0.T).as_rotvec()
        matrices.append(mb)
        return dev

    boot = block_bootstrap(
        refit,
        len(used),
        n_resamples=n_bootstrap,
        block_length=block_length,
        frames_per_second=frames_per_second,
        seed=seed,
    )
    return boot, np.stack(matrices)


@all_or_nothing
def write_uncertainty_report(unc: NWireUncertainty, directory: str | Path) -> list[Path]:
    """Write ``error_map.png`` (the 95% radius over the image) into ``directory``."""
    from uscal._files import output_folder

    out = output_folder(directory)
    target = write_error_map(unc.radius95_grid_mm, unc.image_size, out / "error_map.png")
    return [target]


def add_uncertainty(
    result: Any,
    *,
    phantom_to_reference_error_mm: float | None = None,
    tools: Sequence[ToolError] = (),
    n_bootstrap: int = 0,
    seed: int | np.random.Generator | None = 0,
) -> Any:
    """The N-wire result with its ``uncertainty`` block filled (nonlinear method only).

    A linear or Besl result (no Jacobian at an optimum) is returned unchanged.
    See :func:`nwire_uncertainty` for the options.
    """
    import dataclasses

    if getattr(result, "solution", None) is None:
        return result
    unc = nwire_uncertainty(
        result,
        phantom_to_reference_error_mm=phantom_to_reference_error_mm,
        tools=tools,
        n_bootstrap=n_bootstrap,
        seed=seed,
    )
    return dataclasses.replace(result, uncertainty=unc.to_dict())


def default_tools(probe_rms_mm: float, reference_rms_mm: float) -> list[ToolError]:
    """Stated errors of a probe and a reference tool with a common 4-marker passive layout.

    The layout is :data:`uscal.trackers.markers.MARKER_LAYOUT_MM` (an NDI
    passive tool, markers spread over ~90 mm, origin at the first marker); the
    error is taken as constant over the capture.
    """
    from uscal.trackers.markers import MARKER_LAYOUT_MM

    return [
        ToolError("Probe", MARKER_LAYOUT_MM, float(probe_rms_mm)),
        ToolError("Reference", MARKER_LAYOUT_MM, float(reference_rms_mm)),
    ]


def radius95_map_of(result: Any, *, grid: tuple[int, int] = (41, 31)) -> NDArray[np.float64]:
    """The 95% radius (mm, Probe frame) over the image of a result whose ``uncertainty`` is set.

    Recomputed from the JSON-level block (``parameters``, ``covariance``) and
    the fitted ImageToProbe, so it needs nothing but the result; (ny, nx) grid
    of pixel centres spanning the image.
    """
    block = result.uncertainty
    if not block:
        raise InputError("the result has no uncertainty block")
    names = tuple(block["parameters"])
    cov = np.asarray(block["covariance"], dtype=np.float64)
    w, h = block.get("image_size") or result.image_size
    nx, ny = grid
    uu, vv = np.meshgrid(np.linspace(0, w - 1, nx), np.linspace(0, h - 1, ny))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    g = image_point_jacobian(result.fitted_image_to_probe, uv, names)
    return radius95(point_covariance(g, cov)).reshape(ny, nx)


def write_error_map_of(result: Any, path: str | Path) -> Path | None:
    """Write the error-map PNG of an N-wire result (None when it has no uncertainty block)."""
    block = getattr(result, "uncertainty", None)
    if not block:
        return None
    size = block.get("image_size") or result.image_size
    return write_error_map(radius95_map_of(result), (int(size[0]), int(size[1])), path)


__all__ = [
    "MEAN_TO_RMS_3D",
    "RADIUS95_ISOTROPIC",
    "BootstrapResult",
    "NWireUncertainty",
    "ToolError",
    "add_uncertainty",
    "block_bootstrap",
    "calibration_reproducibility",
    "correlated_input_covariance",
    "default_tools",
    "first_order_sensitivity",
    "image_grid_px",
    "image_landmarks_px",
    "image_point_jacobian",
    "marker_pose_covariance",
    "nwire_residual_model",
    "nwire_uncertainty",
    "phantom_registration_covariance",
    "point_covariance",
    "pose_point_jacobian",
    "radius95",
    "radius95_map_of",
    "reference_point_covariance",
    "sandwich_covariance",
    "sandwich_expectation",
    "summarize_radius",
    "write_error_map",
    "write_error_map_of",
    "write_uncertainty_report",
]
