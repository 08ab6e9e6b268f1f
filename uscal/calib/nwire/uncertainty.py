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
    ExpectationOptions,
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
from uscal.calib.nwire.error_map import (
    radius95_map_of,
    summarize_radius,
    write_error_map,
    write_error_map_of,
    write_uncertainty_report,
)
from uscal.calib.nwire.input_errors import (
    _phantom_input_jacobian,
    _tool_input_jacobian,
    nwire_residual_model,
    phantom_registration_covariance,
)

logger = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- N-wire workflow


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


@dataclass(frozen=True, slots=True)
class UncertaintyOptions:
    """What :func:`nwire_uncertainty` propagates and how (``uscal nwire --tracker-rms``, ...).

    Attributes
    ----------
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
    seed : seed or generator of the bootstrap (and of the sandwich expectation).
    """

    phantom_to_reference_error_mm: float | None = None
    phantom_covariance: ArrayLike | None = None
    tools: Sequence[ToolError] = ()
    bandwidth_frames: int | None = None
    n_bootstrap: int = 0
    block_length: int | None = None
    grid: tuple[int, int] = (21, 16)
    seed: int | np.random.Generator | None = 0

    def __post_init__(self) -> None:
        if self.phantom_to_reference_error_mm is not None and self.phantom_covariance is not None:
            raise InputError("give the PhantomToReference error or its covariance, not both")


@dataclass(frozen=True, slots=True)
class _Sandwich:
    """The capture's own covariance and what the stated-input terms need of the fit."""

    covariance: NDArray[np.float64]
    jacobian: NDArray[np.float64]  # whitened
    whiten: Any
    model: dict[str, Any]
    bandwidth_frames: int
    n_clusters: int
    frames_per_second: float | None


def nwire_uncertainty(
    result: Any,
    options: UncertaintyOptions | None = None,
    *,
    pose_track: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
) -> NWireUncertainty:
    """Uncertainty of an N-wire calibration (:class:`~uscal.calib.nwire.NWireCalibration`).

    The pipeline: the cluster-robust sandwich of the capture's residuals, the
    stated PhantomToReference and tool errors propagated to first order (less the
    part the sandwich already sees), the 95 % radius over the image, and an
    optional block bootstrap.

    Parameters
    ----------
    result : NWireCalibration
        A ``method="nonlinear"`` result (it carries the solver's Jacobian,
        residuals and frame of each residual at the optimum).
    options : UncertaintyOptions, optional
        Stated input errors, sandwich bandwidth, bootstrap and map size
        (default ``UncertaintyOptions()``: the capture's own scatter only).
    pose_track : (times_s, ProbeToReference, valid), optional
        The tracker poses the lag was estimated on (for the bootstrap of a
        ``--estimate-lag`` result: each resample re-estimates the lag).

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
    opts = UncertaintyOptions() if options is None else options
    sol = getattr(result, "solution", None)
    if sol is None:
        raise InputError(
            f"uncertainty needs the nonlinear calibration (the {result.method} method has "
            "no Jacobian at an optimum)"
        )
    names = tuple(sol.parameter_names)
    fit = _capture_sandwich(result, opts)
    cov_phantom = _phantom_term(result, fit, opts)
    cov_tracker = _tracker_term(result, fit, opts)
    total = fit.covariance + cov_phantom + cov_tracker
    total = 0.5 * (total + total.T)
    size, grid_px, r_grid, r_lm = _radius_maps(result, total, names, opts.grid)
    boot = cr = None
    if opts.n_bootstrap > 0:
        boot, cr = _bootstrap_term(result, size, fit.frames_per_second, opts, pose_track)
    logger.info(
        "uncertainty: radius95 centre %.3f mm, max %.3f mm", float(r_lm[0]), float(r_grid.max())
    )
    err = opts.phantom_to_reference_error_mm
    return NWireUncertainty(
        parameter_names=names,
        parameters=np.asarray(sol.parameters, dtype=np.float64),
        covariance=total,
        capture_covariance=fit.covariance,
        phantom_covariance=cov_phantom,
        tracker_covariance=cov_tracker,
        bandwidth_frames=int(fit.bandwidth_frames),
        n_frames=int(fit.n_clusters),
        image_size=(int(size[0]), int(size[1])),
        radius95_landmarks_mm=r_lm,
        radius95_grid_mm=r_grid,
        grid_px=grid_px,
        image_to_probe=result.fitted_image_to_probe,
        phantom_error_mm=None if err is None else float(err),
        tools=tuple(opts.tools),
        bootstrap=boot,
        bootstrap_covariance=None if boot is None else boot.covariance,
        cr_mm=cr,
    )


def _capture_sandwich(result: Any, opts: UncertaintyOptions) -> _Sandwich:
    """Frame-clustered sandwich covariance of the fit from its own residuals."""
    from uscal.calib.nwire.nonlinear import solution_whitener

    sol = result.solution
    # a GLS fit (frame noise model) is least squares on whitened residuals: whiten J, r, dr/dx
    whiten = solution_whitener(sol) or (lambda a: a)
    jac = whiten(sol.jacobian)
    model = nwire_residual_model(result)
    if (
        opts.phantom_to_reference_error_mm is not None
        or opts.phantom_covariance is not None
        or (opts.tools)
    ):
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
    n_clusters = len(np.unique(frames_solver))
    used_times = result.timestamps_s[result.used]
    rate = (1.0 / float(np.median(np.diff(used_times)))) if len(used_times) > 2 else None
    bandwidth_frames = opts.bandwidth_frames
    if bandwidth_frames is None:
        bandwidth_frames = max(
            1, default_block_length(max(n_clusters, 2), samples_per_second=rate) - 1
        )
    cov_capture = sandwich_covariance(
        jac, whiten(sol.residuals_mm), frames_solver, bandwidth=bandwidth_frames
    )
    return _Sandwich(cov_capture, jac, whiten, model, bandwidth_frames, n_clusters, rate)


def _phantom_term(result: Any, fit: _Sandwich, opts: UncertaintyOptions) -> NDArray[np.float64]:
    """Covariance of the parameters from the stated PhantomToReference error (first order)."""
    n_par = fit.jacobian.shape[1]
    sigma_phantom = None
    if opts.phantom_covariance is not None:
        sigma_phantom = np.asarray(opts.phantom_covariance, dtype=np.float64)
        if sigma_phantom.shape != (6, 6):
            raise InputError(f"phantom_covariance must be (6, 6), got {sigma_phantom.shape}")
    elif opts.phantom_to_reference_error_mm is not None:
        sigma_phantom = phantom_registration_covariance(
            result.phantom, opts.phantom_to_reference_error_mm
        )
    if sigma_phantom is None:
        return np.zeros((n_par, n_par))
    a_ph = first_order_sensitivity(fit.jacobian, fit.whiten(_phantom_input_jacobian(fit.model)))
    return a_ph @ sigma_phantom @ a_ph.T


def _tracker_term(result: Any, fit: _Sandwich, opts: UncertaintyOptions) -> NDArray[np.float64]:
    """Covariance from the stated tool pose errors, less what the sandwich already sees."""
    jac = fit.jacobian
    n_par = jac.shape[1]
    cov_tracker = np.zeros((n_par, n_par))
    if not opts.tools:
        return cov_tracker
    frames_solver = result.solution.residual_frame
    times = result.timestamps_s[fit.model["frames_capture"]]
    bread = jac.T @ jac
    for tool in opts.tools:
        d = fit.whiten(_tool_input_jacobian(fit.model, tool.frame))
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
            ExpectationOptions(
                correlation_s=tool.correlation_s,
                bandwidth=fit.bandwidth_frames,
                seed=opts.seed,
            ),
        )
        lam, vec = np.linalg.eigh(0.5 * ((full - seen) + (full - seen).T))
        cov_tracker += (vec * np.clip(lam, 0.0, None)) @ vec.T
    return cov_tracker


def _radius_maps(
    result: Any, total: NDArray[np.float64], names: tuple[str, ...], grid: tuple[int, int]
) -> tuple[tuple[int, int], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Image size, grid points, 95 % radius on the grid and at the image landmarks (mm)."""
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
    return size, grid_px, r_grid, radius95(cov_lm)


def _bootstrap_term(
    result: Any,
    size: tuple[int, int],
    rate: float | None,
    opts: UncertaintyOptions,
    pose_track: tuple[ArrayLike, ArrayLike, ArrayLike] | None,
) -> tuple[BootstrapResult, Any]:
    """Block bootstrap of the fit and the calibration reproducibility at the landmarks."""
    boot, samples_m = _nwire_bootstrap(
        result,
        n_bootstrap=opts.n_bootstrap,
        block_length=opts.block_length,
        seed=opts.seed,
        frames_per_second=rate,
        pose_track=pose_track,
    )
    lm = image_landmarks_px(size)
    mapped = (
        lm[None, :, :1] * samples_m[:, None, :3, 0]
        + lm[None, :, 1:2] * samples_m[:, None, :3, 1]
        + samples_m[:, None, :3, 3]
    )
    return boot, calibration_reproducibility(mapped)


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
    from uscal.calib.nwire.nonlinear import LagTrack, RefineOptions, refine_nonlinear

    sol = result.solution
    names = tuple(sol.parameter_names)
    isotropic = "s_mm_per_px" in names
    refine_phantom = "phantom_tx_mm" in names
    estimate_lag = "tracker_lag_s" in names
    if pose_track is None:
        pose_track = getattr(result, "pose_track", None)  # kept by calibrate_nwire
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
        fields: dict[str, Any] = {}
        lag_track = None
        p2r = result.probe_to_reference[frames]
        if estimate_lag:
            assert track is not None
            fields = {"estimate_lag": True, "tracker_lag_s": float(result.tracker_lag_s)}
            lag_track = LagTrack(result.timestamps_s[frames], track)
        if sol.noise is not None:  # a GLS fit: re-estimate its variance components too
            fields["noise_model"] = sol.noise.model
        s = refine_nonlinear(
            result.points_px[frames],
            p2r,
            ph2r_input,
            origins,
            directions,
            m0,
            RefineOptions(
                isotropic=isotropic,
                refine_phantom=refine_phantom,
                n_sigma=np.inf,
                max_rounds=1 if sol.noise is None else 4,
                method_name="bootstrap",
                **fields,
            ),
            lag_track=lag_track,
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
    options = UncertaintyOptions(
        phantom_to_reference_error_mm=phantom_to_reference_error_mm,
        tools=tools,
        n_bootstrap=n_bootstrap,
        seed=seed,
    )
    unc = nwire_uncertainty(result, options)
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


__all__ = [
    "MEAN_TO_RMS_3D",
    "RADIUS95_ISOTROPIC",
    "BootstrapResult",
    "NWireUncertainty",
    "ToolError",
    "UncertaintyOptions",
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
