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
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal.calib._motion import count_motion_reversals, smooth_pose_track
from uscal.calib.nwire._model import (
    LAG_STEP_S,
    _condition,
    _frame_rms,
    _huber_levenberg_marquardt,
    _Model,
    _whitener,
)
from uscal.calib.nwire._noise import (
    NOISE_MODELS,
    POSE_COLUMNS,
    FrameNoise,
    PoseWhitening,
    frame_noise_components,
    pose_noise_components,
)
from uscal.calib.nwire._noise import frame_whiten as _whiten  # noqa: F401  (tests use it)
from uscal.calib.nwire._noise import pose_whitener as _pose_whitener  # noqa: F401
from uscal.calib.nwire.closed_form import complete_image_to_probe
from uscal.calib.nwire.solution import NonlinearSolution, solution_whitener
from uscal.trackers._rotvec import matrix_to_rotvec, rotvec_to_matrix

logger = logging.getLogger(__name__)

__all__ = [
    "LAG_STEP_S",
    "MAX_CONDITION",
    "NOISE_MODELS",
    "FrameNoise",
    "LagTrack",
    "NonlinearSolution",
    "RefineOptions",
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


@dataclass(frozen=True, slots=True)
class RefineOptions:
    """How :func:`refine_nonlinear` refines ImageToProbe (checked on construction).

    Attributes
    ----------
    isotropic : bool
        One spacing for both image axes.
    refine_phantom : bool
        Also estimate a rigid correction of PhantomToReference (6 parameters).
    estimate_lag : bool
        Also estimate the tracker lag; needs the ``lag_track`` of :func:`refine_nonlinear`.
    tracker_lag_s : float
        Fixed lag (``estimate_lag=False``, applied when a ``lag_track`` is given) or
        the starting value, s.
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
    """

    isotropic: bool = False
    refine_phantom: bool = False
    estimate_lag: bool = False
    tracker_lag_s: float = 0.0
    max_lag_s: float = 0.5
    robust_scale_mm: float | None = None
    noise_model: str = "independent"
    n_sigma: float = 3.0
    max_rounds: int = 6
    max_condition: float = MAX_CONDITION
    method_name: str = "nonlinear"

    def __post_init__(self) -> None:
        if self.noise_model not in NOISE_MODELS:
            raise InputError(
                f"noise_model must be one of {', '.join(NOISE_MODELS)}, got {self.noise_model!r}"
            )
        object.__setattr__(self, "tracker_lag_s", float(self.tracker_lag_s))


@dataclass(frozen=True, slots=True)
class LagTrack:
    """The frames' image times and the tracker poses to interpolate at image time + lag.

    Attributes
    ----------
    timestamps_s : (F,) array_like of float, s
        Image times of the frames given to :func:`refine_nonlinear`.
    pose_track : (times_s (T,), ProbeToReference (T, 4, 4), valid (T,))
        The tracker poses (e.g. :func:`smooth_pose_track` of the capture's).
    """

    timestamps_s: ArrayLike
    pose_track: tuple[ArrayLike, ArrayLike, ArrayLike]


@dataclass(frozen=True, slots=True)
class _Data:
    """The refinement's inputs as arrays: dots (F, W, 2), poses, wire lines (Phantom frame)."""

    points_px: NDArray[np.float64]
    probe_to_reference: NDArray[np.float64]
    phantom_to_reference: NDArray[np.float64]
    origins_mm: NDArray[np.float64]
    directions: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class _Rounds:
    """State after the solve / outlier-exclusion rounds."""

    x: NDArray[np.float64]  # parameters, rotation re-centred on r0 (x[:3] = 0)
    r0: NDArray[np.float64]
    used: NDArray[np.bool_]
    noise: FrameNoise | None
    frame_rms_mm: NDArray[np.float64]
    rounds: int
    cost: float
    # residuals and Jacobian at x on every usable frame (the last round's, reused by _solution)
    evaluation: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None


def refine_nonlinear(
    points_px: ArrayLike,
    probe_to_reference: ArrayLike,
    phantom_to_reference: ArrayLike,
    origins_mm: ArrayLike,
    directions: ArrayLike,
    initial_image_to_probe: ArrayLike,
    options: RefineOptions | None = None,
    *,
    lag_track: LagTrack | None = None,
) -> NonlinearSolution:
    """Refine ImageToProbe by minimising the in-plane reprojection of every wire.

    A short pipeline (see the module notes for the model): the poses at image
    time + lag, the parameter seed, the conditioning check, the Huber / GLS solve
    and outlier-exclusion rounds, and with ``estimate_lag`` a second, narrow lag
    search around the first estimate.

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
    options : RefineOptions, optional
        Spacing model, phantom correction, lag, noise model and outlier rule
        (default ``RefineOptions()``: plain robust least squares).
    lag_track : LagTrack, optional
        The frames' times and the tracker poses, for ``estimate_lag`` or a
        fixed non-zero ``tracker_lag_s``.

    Returns
    -------
    NonlinearSolution

    Raises
    ------
    InputError
        Inconsistent shapes, or ``estimate_lag`` without a ``lag_track``.
    DegenerateDataError
        No frame with enough dots, an ill-conditioned problem (with the condition
        number and the weakest parameter), or a sweep whose velocity never
        reverses when estimating the lag.
    """
    opts = RefineOptions() if options is None else options
    data = _as_data(points_px, probe_to_reference, phantom_to_reference, origins_mm, directions)
    p2r, candidate, pose_at_lag = _lag_poses(data, opts, lag_track)
    model = _Model(
        data.points_px,
        p2r,
        data.phantom_to_reference,
        data.origins_mm,
        data.directions,
        isotropic=opts.isotropic,
        refine_phantom=opts.refine_phantom,
        pose_at_lag=pose_at_lag,
    )
    enough = np.count_nonzero(np.isfinite(data.points_px).all(axis=2), axis=1) >= 3
    used = candidate & enough
    if not used.any():
        raise DegenerateDataError(f"{opts.method_name} calibration: no frame with 3 or more dots")
    x, r0, bounds = _initial_parameters(initial_image_to_probe, opts)
    first = _check_conditioning(model, x, r0, used, opts)
    state = _solve_rounds(model, x, r0, used, candidate & enough, bounds, opts, first)
    if opts.estimate_lag and opts.max_lag_s > NARROW_LAG_S:
        return _narrow_lag_search(model, state, data, opts, lag_track)
    return _solution(model, state, candidate & enough, data.phantom_to_reference, opts)


def _as_data(
    points_px: ArrayLike,
    probe_to_reference: ArrayLike,
    phantom_to_reference: ArrayLike,
    origins_mm: ArrayLike,
    directions: ArrayLike,
) -> _Data:
    """The inputs as float arrays, their shapes checked."""
    pts = np.asarray(points_px, dtype=np.float64)
    p2r = np.asarray(probe_to_reference, dtype=np.float64)
    a = np.asarray(origins_mm, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[2] != 2 or pts.shape[1] != len(a):
        raise InputError(f"points_px must have shape (F, {len(a)}, 2), got {pts.shape}")
    if p2r.shape != (len(pts), 4, 4):
        raise InputError(f"probe_to_reference must have shape ({len(pts)}, 4, 4), got {p2r.shape}")
    ph2r = np.asarray(phantom_to_reference, dtype=np.float64)
    return _Data(pts, p2r, ph2r, a, np.asarray(directions, dtype=np.float64))


def _lag_poses(
    data: _Data, opts: RefineOptions, lag_track: LagTrack | None
) -> tuple[NDArray[np.float64], NDArray[np.bool_], Callable[[float], NDArray[np.float64]] | None]:
    """Poses at image time + a fixed lag, the frames with a pose over the lag range, and
    the pose function of an estimated lag (None when the lag is not estimated)."""
    p2r = data.probe_to_reference
    n_frames = len(data.points_px)
    candidate = np.ones(n_frames, dtype=bool)
    fixed_lag_s = opts.tracker_lag_s
    if not (opts.estimate_lag or (fixed_lag_s != 0.0 and lag_track is not None)):
        return p2r, candidate, None
    from uscal.trackers.interpolate import interpolate_poses

    if lag_track is None:
        raise InputError("a tracker lag needs timestamps_s and pose_track")
    times = np.asarray(lag_track.timestamps_s, dtype=np.float64)
    track_t, track_p, track_v = (np.asarray(x) for x in lag_track.pose_track)
    if times.shape != (n_frames,):
        raise InputError(f"timestamps_s must have shape ({n_frames},), got {times.shape}")
    lo = hi = fixed_lag_s
    if opts.estimate_lag:
        reversals, swing = count_motion_reversals(track_p[track_v, :3, 3])
        if reversals == 0:
            raise DegenerateDataError(
                f"--estimate-lag: the sweep's velocity never reverses along its "
                f"principal axis (range {swing:.1f} mm): lag and translation are "
                f"indistinguishable; record a sweep that moves back and forth"
            )
        lo, hi = fixed_lag_s - opts.max_lag_s, fixed_lag_s + opts.max_lag_s
    for lag in (lo, hi, fixed_lag_s):
        _, ok = interpolate_poses(track_t, track_p, track_v, times, lag_s=lag)
        candidate &= ok

    def pose_at(lag: float, _t=times, _c=candidate) -> NDArray[np.float64]:
        poses, _ = interpolate_poses(track_t, track_p, track_v, _t, lag_s=lag)
        out = p2r.copy()
        out[_c] = poses[_c]
        return out

    if opts.estimate_lag:
        return p2r, candidate, pose_at
    return pose_at(fixed_lag_s), candidate, None


def _initial_parameters(
    initial_image_to_probe: ArrayLike, opts: RefineOptions
) -> tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    tuple[NDArray[np.float64], NDArray[np.float64]],
]:
    """Seed parameter vector, seed rotation (x[:3] perturbs it) and the bounds (lag only)."""
    r0, t0, s0 = split_image_to_probe(initial_image_to_probe)
    x = np.concatenate([np.zeros(3), t0, [s0.mean()] if opts.isotropic else s0])
    if opts.refine_phantom:
        x = np.concatenate([x, np.zeros(6)])
    if opts.estimate_lag:
        x = np.concatenate([x, [opts.tracker_lag_s]])
    lower = np.full(len(x), -np.inf)
    upper = np.full(len(x), np.inf)
    if opts.estimate_lag:
        lower[-1] = opts.tracker_lag_s - opts.max_lag_s
        upper[-1] = opts.tracker_lag_s + opts.max_lag_s
    return x, r0, (lower, upper)


def _check_conditioning(
    model: _Model,
    x: NDArray[np.float64],
    r0: NDArray[np.float64],
    used: NDArray[np.bool_],
    opts: RefineOptions,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """DegenerateDataError when the frames do not determine the parameters (DESIGN.md step 6).

    Returns the residuals and Jacobian at ``x`` on ``used`` (where the solver starts).
    """
    model.set_frames(used)
    res0, jac0 = model.evaluate(x, r0, jacobian=True, fixed_lag_s=opts.tracker_lag_s)
    name = opts.method_name
    if 2 * len(model.obs_frame) < len(x):
        raise DegenerateDataError(
            f"{name} calibration: {2 * len(model.obs_frame)} equations for {len(x)} parameters"
        )
    cond = _condition(jac0)
    if cond <= opts.max_condition:
        return res0, jac0
    norms = np.linalg.norm(jac0, axis=0)
    _, sv, vt = np.linalg.svd(jac0 / np.where(norms > 0, norms, 1.0), full_matrices=False)
    weakest = model.names[int(np.argmax(np.abs(vt[-1])))]
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")  # precise, for the message
    wanted = ["rotation, translation and pixel spacing"]
    if opts.refine_phantom:
        wanted.append("the PhantomToReference correction")
    if opts.estimate_lag:
        wanted.append("the tracker lag")
    raise DegenerateDataError(
        f"{name} calibration is ill-conditioned (condition number {cond:.3g} > "
        f"{opts.max_condition:.3g}, weakest parameter {weakest}): the frames do not determine "
        f"{' and '.join(wanted)}; record more varied probe positions and rotations"
    )


def _noise_round(
    res_u: NDArray[np.float64],
    jac_u: NDArray[np.float64],
    frames: NDArray[np.int64],
    n_frames: int,
    opts: RefineOptions,
) -> tuple[FrameNoise, NDArray[np.float64]]:
    """Variance components of the GLS noise model from a round's residuals and Jacobian
    on the frames in use (dot frame ``frames``), and their sizes (to compare)."""
    if opts.noise_model == "frame":
        noise = frame_noise_components(res_u, frames, n_frames)
        return noise, np.concatenate([noise.common_var_mm2, noise.rest_var_mm2])
    noise = pose_noise_components(
        res_u, jac_u[:, POSE_COLUMNS[opts.noise_model]], frames, model=opts.noise_model
    )
    assert noise.pose_cov_mm2 is not None
    return noise, np.concatenate([noise.pose_cov_mm2.ravel(), noise.rest_var_mm2])


def _frame_outliers(
    model: _Model,
    x: NDArray[np.float64],
    r0: NDArray[np.float64],
    noise: FrameNoise | None,
    used: NDArray[np.bool_],
    opts: RefineOptions,
    evaluation: tuple[NDArray[np.float64], NDArray[np.float64]],
) -> tuple[NDArray[np.float64], float, float | None, Any]:
    """Per-frame RMS (whitened under ``noise``), outlier threshold, adaptive Huber scale
    and the whitening of every usable frame (None without a noise model).

    ``model`` must be set to every usable frame and ``evaluation`` be its residuals and
    Jacobian at ``x``; the threshold is ``median + n_sigma * 1.4826 * MAD`` over the
    frames in use.
    """
    lag = opts.tracker_lag_s
    res_all, whitener = evaluation[0], None
    if noise is not None:
        whitener = _whitener(model, x, r0, lag, noise, jac=evaluation[1])
        res_all = whitener(res_all)[0]
    frame_rms = _frame_rms(res_all, model.obs_frame, len(model.points))
    in_use = frame_rms[used]
    med = float(np.median(in_use))
    mad = 1.4826 * float(np.median(np.abs(in_use - med)))
    scale = None
    if opts.robust_scale_mm is None:
        res_used = res_all.reshape(-1, 2)[used[model.obs_frame]].reshape(-1)
        scale = max(2.5 * 1.4826 * float(np.median(np.abs(res_used))), 1e-3)
    return frame_rms, med + opts.n_sigma * max(mad, 1e-6), scale, whitener


def _solve_rounds(
    model: _Model,
    x: NDArray[np.float64],
    r0: NDArray[np.float64],
    used: NDArray[np.bool_],
    usable: NDArray[np.bool_],
    bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
    opts: RefineOptions,
    first: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> _Rounds:
    """Solve, re-estimate the noise model and exclude outlier frames until both settle.

    One evaluation per round on every usable frame serves the noise model (its rows of
    the frames in use), the outlier rule and the next round's whitening (each frame's
    block depends on that frame only: :meth:`PoseWhitening.restricted`).
    """
    lag = opts.tracker_lag_s
    scale = 1.0 if opts.robust_scale_mm is None else float(opts.robust_scale_mm)
    noise: FrameNoise | None = None
    sizes = np.zeros(0)
    rounds, result, whitener = 0, None, None  # first: the model at x on used, if known
    while rounds < opts.max_rounds:
        rounds += 1
        model.set_frames(used)
        if isinstance(whitener, PoseWhitening):
            whitener = whitener.restricted(used)
        elif noise is not None:
            whitener = _whitener(model, x, r0, lag, noise)

        def fun_jac(z, _r0=r0, _w=whitener):
            res_z, jac_z = model.evaluate(z, _r0, jacobian=True, fixed_lag_s=lag)
            return (res_z, jac_z) if _w is None else _w(res_z, jac_z)

        if first is not None and whitener is not None:
            first = whitener(*first)
        result = _huber_levenberg_marquardt(fun_jac, x, *bounds, f_scale=scale, first=first)
        # re-centre the rotation so that w stays small (exact: R = exp([w]) R0)
        _, rot, *_ = model.unpack(result.x, r0)
        r0, x = rot, result.x.copy()
        x[:3] = 0.0
        model.set_frames(usable)
        evaluation = model.evaluate(x, r0, jacobian=True, fixed_lag_s=lag)
        settled = True
        if opts.noise_model != "independent":
            rows = np.repeat(used[model.obs_frame], 2)
            noise, new_sizes = _noise_round(
                evaluation[0][rows],
                evaluation[1][rows],
                model.obs_frame[rows[::2]],
                len(model.points),
                opts,
            )
            # iterated feasible GLS: stop once the variance components settle
            settled = sizes.shape == new_sizes.shape and np.allclose(
                np.sqrt(np.abs(new_sizes)), np.sqrt(np.abs(sizes)), rtol=0.01, atol=1e-4
            )
            sizes = new_sizes
        frame_rms, threshold, new_scale, whitener = _frame_outliers(
            model, x, r0, noise, used, opts, evaluation
        )
        scale = scale if new_scale is None else new_scale
        new_used = usable & (frame_rms <= threshold)
        if (np.array_equal(new_used, used) and settled) or not new_used.any():
            break
        used = new_used
        # the next round starts where this one ended: its rows of the evaluation above
        rows = np.repeat(used[model.obs_frame], 2)
        first = (evaluation[0][rows], evaluation[1][rows])
    assert result is not None
    return _Rounds(x, r0, used, noise, frame_rms, rounds, float(result.cost), evaluation)


def _narrow_lag_search(
    model: _Model, state: _Rounds, data: _Data, opts: RefineOptions, lag_track: LagTrack | None
) -> NonlinearSolution:
    """Solve again within +-NARROW_LAG_S of the first lag estimate (end frames come back).

    Frames near the ends were left out for the whole +-max_lag_s search range.
    """
    _, rot, t, sx, sy, _, _, lag = model.unpack(state.x, state.r0)
    fixed_lag_s, max_lag_s = opts.tracker_lag_s, opts.max_lag_s
    if abs(lag - fixed_lag_s) > 0.98 * max_lag_s:
        raise DegenerateDataError(
            f"--estimate-lag: the estimate ({lag * 1000:.0f} ms) is at the limit of the "
            f"search range ({fixed_lag_s * 1000:.0f} +- {max_lag_s * 1000:.0f} ms): the "
            f"motion does not determine the lag"
        )
    seed = complete_image_to_probe(rot[:, 0] * sx, rot[:, 1] * sy, t)
    narrow = refine_nonlinear(
        data.points_px,
        data.probe_to_reference,
        data.phantom_to_reference,
        data.origins_mm,
        data.directions,
        seed,
        dataclasses.replace(
            opts, estimate_lag=True, tracker_lag_s=float(lag), max_lag_s=NARROW_LAG_S
        ),
        lag_track=lag_track,
    )
    return dataclasses.replace(narrow, rounds=narrow.rounds + state.rounds)


def _solution(
    model: _Model,
    state: _Rounds,
    usable: NDArray[np.bool_],
    phantom_to_reference: NDArray[np.float64],
    opts: RefineOptions,
) -> NonlinearSolution:
    """The solution at the optimum: ImageToProbe, correction, lag, Jacobian, residuals."""
    x, r0, used, fixed_lag_s = state.x, state.r0, state.used, opts.tracker_lag_s
    n_frames = len(model.points)
    frame_rms = state.frame_rms_mm
    model.set_frames(usable)
    assert state.evaluation is not None
    residuals, jac_all = state.evaluation  # at x on every usable frame
    rows = np.repeat(used[model.obs_frame], 2)
    if state.noise is not None:  # report the plain in-plane RMS of every frame
        frame_rms = _frame_rms(residuals, model.obs_frame, n_frames)
    model.set_frames(used)
    res, jac_opt = residuals[rows], jac_all[rows]
    _, rot, t, sx, sy, phi, rho, lag = model.unpack(x, r0)
    image_to_probe = complete_image_to_probe(rot[:, 0] * sx, rot[:, 1] * sy, t)
    image_to_probe[:3, 2] = rot[:, 2]
    correction = np.eye(4)
    if phi is not None:
        correction[:3, :3] = rotvec_to_matrix(phi)
        correction[:3, 3] = rho
    params = x.copy()
    params[:3] = matrix_to_rotvec(rot)
    if not opts.estimate_lag:
        lag = fixed_lag_s
    logger.info(
        "%s calibration: %d rounds, %d of %d frames used, RMS %.3f mm",
        opts.method_name,
        state.rounds,
        int(used.sum()),
        n_frames,
        float(np.sqrt(2.0 * np.mean(res**2))),
    )
    return NonlinearSolution(
        image_to_probe=image_to_probe,
        spacing_mm_per_px=np.array([sx, sy], dtype=np.float64),
        phantom_to_reference=phantom_to_reference @ correction,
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
        rounds=state.rounds,
        cost=state.cost,
        noise=state.noise,
    )
