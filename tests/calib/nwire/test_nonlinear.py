"""Nonlinear all-wire refinement: exact Jacobian, recovery of the truth, outliers, refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.nwire._noise import FrameNoise, frame_noise_components, pose_noise_components
from uscal.calib.nwire.metrics import mapped_point_errors
from uscal.calib.nwire.middle_wire import wire_image_points, wire_lines
from uscal.calib.nwire.nonlinear import (
    LagTrack,
    RefineOptions,
    _Model,
    _pose_whitener,
    _whiten,
    count_motion_reversals,
    refine_nonlinear,
    smooth_pose_track,
    solution_whitener,
    split_image_to_probe,
)
from uscal.simulate.nwire import simulate_nwire_geometry
from uscal.trackers.interpolate import interpolate_poses
from uscal.trackers.se3 import invert


@pytest.fixture(scope="module")
def phantom(fcal20_definition):
    return fcal20_definition


@pytest.fixture(scope="module")
def exact(phantom):
    """A noise-free capture (no tracker noise, no timestamp jitter)."""
    return simulate_nwire_geometry(
        phantom, n_frames=60, seed=21, tracker_noise_mm=0.0, timestamp_jitter_s=0.0,
        image_size_px=(700, 500), spacing_mm_per_px=(0.09, 0.082),
    )


def _perturbed(m, rng):
    """A seed a few degrees and millimetres and per cent off."""
    from scipy.spatial.transform import Rotation

    r, t, s = split_image_to_probe(m)
    out = np.eye(4)
    rot = Rotation.from_rotvec(rng.normal(0, 0.04, 3)).as_matrix() @ r
    out[:3, :3] = rot @ np.diag([s[0] * 1.03, s[1] * 0.97, 1.0])
    out[:3, 3] = t + rng.normal(0, 2.0, 3)
    return out


def test_wire_image_points_match_the_simulator(exact, phantom):
    origins, directions = wire_lines(phantom)
    p2p = invert(exact.probe_to_reference_true) @ exact.phantom_to_reference
    pts = wire_image_points(exact.image_to_probe, p2p, origins, directions)
    vis = exact.visible
    np.testing.assert_allclose(pts[vis], exact.points_px[vis], atol=1e-8)


@pytest.mark.parametrize("isotropic", [False, True])
def test_jacobian_matches_finite_differences(exact, phantom, isotropic, rng):
    origins, directions = wire_lines(phantom)
    t = exact.timestamps_s
    p2r = exact.probe_to_reference_true
    ok = np.ones(len(t), dtype=bool)

    def pose_at(lag):
        poses, valid = interpolate_poses(t, p2r, ok, t, lag_s=lag)
        return np.where(valid[:, None, None], poses, p2r)

    model = _Model(
        exact.points_px, p2r, exact.phantom_to_reference, origins, directions,
        isotropic=isotropic, refine_phantom=True, pose_at_lag=pose_at,
    )
    inner = np.zeros(len(t), dtype=bool)
    inner[5:-5] = True
    model.set_frames(inner)
    r0, t0, s0 = split_image_to_probe(exact.image_to_probe)
    x = np.concatenate([
        rng.normal(0, 0.05, 3), t0, [s0.mean()] if isotropic else s0,
        rng.normal(0, 0.03, 3), rng.normal(0, 1.0, 3), [0.023],
    ])
    _, jac = model.evaluate(x, r0, jacobian=True)
    numeric = np.empty_like(jac)
    for i in range(len(x)):
        h = 1e-6 if i < len(x) - 1 else 1e-5
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        numeric[:, i] = (
            model.evaluate(xp, r0, jacobian=False) - model.evaluate(xm, r0, jacobian=False)
        ) / (2 * h)
    scale = np.abs(numeric).max(axis=0)
    # lag column: the interpolant is piecewise smooth, so compare away from the knots
    assert np.all(np.abs(jac - numeric).max(axis=0) <= 1e-5 * scale)


def test_recovers_the_truth_from_a_perturbed_seed(exact, phantom, rng):
    origins, directions = wire_lines(phantom)
    ok = exact.all_visible
    sol = refine_nonlinear(
        exact.points_px[ok], exact.probe_to_reference_true[ok], exact.phantom_to_reference,
        origins, directions, _perturbed(exact.image_to_probe, rng),
    )
    np.testing.assert_allclose(sol.image_to_probe, exact.image_to_probe, atol=1e-7)
    rot = sol.image_to_probe[:3, :3] @ np.diag([1 / sol.spacing_mm_per_px[0],
                                                1 / sol.spacing_mm_per_px[1], 1.0])
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.norm(sol.image_to_probe[:3, 2]) == pytest.approx(1.0, abs=1e-12)
    # the solution exposes what the frame-clustered covariance needs
    assert sol.jacobian.shape == (sol.residuals_mm.size, 8)
    assert sol.residual_frame.shape == sol.residuals_mm.shape
    assert set(np.unique(sol.residual_frame)) == set(np.flatnonzero(sol.used))
    assert sol.parameter_names[6:] == ("sx_mm_per_px", "sy_mm_per_px")


def test_single_frame_determines_pose_and_spacing(exact, phantom, rng):
    origins, directions = wire_lines(phantom)
    k = int(np.flatnonzero(exact.all_visible)[0])
    sol = refine_nonlinear(
        exact.points_px[k : k + 1],
        exact.probe_to_reference_true[k : k + 1],
        exact.phantom_to_reference,
        origins,
        directions,
        _perturbed(exact.image_to_probe, rng),
        options=RefineOptions(n_sigma=np.inf),
    )
    err = mapped_point_errors(sol.image_to_probe, exact.image_to_probe, exact.image_size_px)
    assert err["max_mm"] < 1e-6


def test_noisy_capture_meets_the_accuracy_target(phantom):
    sim = simulate_nwire_geometry(phantom, n_frames=120, seed=4, tracker_noise_mm=0.15)
    origins, directions = wire_lines(phantom)
    rng = np.random.default_rng(4)
    pts = sim.points_px + rng.normal(0, 1.5, sim.points_px.shape)  # ~0.15 mm dot noise
    p2r = invert(sim.reference_to_tracker_measured) @ sim.probe_to_tracker
    sol = refine_nonlinear(
        pts, p2r, sim.phantom_to_reference, origins, directions,
        _perturbed(sim.image_to_probe, rng),
    )
    err = mapped_point_errors(sol.image_to_probe, sim.image_to_probe, sim.image_size_px)
    assert err["mean_mm"] < 0.1


def test_outlier_frames_are_excluded(exact, phantom, rng):
    origins, directions = wire_lines(phantom)
    ok = exact.all_visible
    pts = exact.points_px[ok] + rng.normal(0, 0.5, exact.points_px[ok].shape)
    bad = [3, 17, 30]
    pts[bad] += 40.0  # ~3.5 mm off: mislabelled or mis-segmented frames
    sol = refine_nonlinear(
        pts, exact.probe_to_reference_true[ok], exact.phantom_to_reference,
        origins, directions, exact.image_to_probe,
    )
    assert not sol.used[bad].any()
    assert sol.used.sum() >= ok.sum() - 6
    err = mapped_point_errors(sol.image_to_probe, exact.image_to_probe, exact.image_size_px)
    assert err["mean_mm"] < 0.05


def test_refuses_phantom_correction_without_rotations(phantom):
    sim = simulate_nwire_geometry(
        phantom, n_frames=40, seed=2, max_tilt_deg=0, max_yaw_deg=0, max_roll_deg=0,
        tracker_noise_mm=0.0,
    )
    origins, directions = wire_lines(phantom)
    ok = sim.all_visible
    args = (sim.points_px[ok], sim.probe_to_reference_true[ok], sim.phantom_to_reference,
            origins, directions, sim.image_to_probe)
    with pytest.raises(DegenerateDataError, match=r"ill-conditioned \(condition number .*"
                       r"PhantomToReference correction"):
        refine_nonlinear(*args, options=RefineOptions(refine_phantom=True))
    assert refine_nonlinear(*args).condition_number < 1e3  # the plain problem is fine


def test_estimates_the_lag(phantom):
    sim = simulate_nwire_geometry(phantom, n_frames=150, seed=6, tracker_lag_s=0.12,
                                  tracker_noise_mm=0.05)
    origins, directions = wire_lines(phantom)
    p2r = invert(sim.reference_to_tracker_measured) @ sim.probe_to_tracker
    t = sim.timestamps_s
    ok = np.ones(len(t), dtype=bool)
    track = smooth_pose_track(t, p2r, ok)
    vis = sim.all_visible
    sol = refine_nonlinear(
        sim.points_px[vis],
        p2r[vis],
        sim.phantom_to_reference,
        origins,
        directions,
        sim.image_to_probe,
        options=RefineOptions(estimate_lag=True),
        lag_track=LagTrack(timestamps_s=t[vis], pose_track=track),
    )
    assert sol.tracker_lag_s == pytest.approx(0.12, abs=0.01)
    assert sol.parameter_names[-1] == "tracker_lag_s"
    err = mapped_point_errors(sol.image_to_probe, sim.image_to_probe, sim.image_size_px)
    assert err["mean_mm"] < 0.1


def test_refuses_the_lag_when_the_sweep_never_reverses(phantom):
    sim = simulate_nwire_geometry(phantom, n_frames=60, seed=8, tracker_noise_mm=0.0)
    origins, directions = wire_lines(phantom)
    p2r = sim.probe_to_reference_true
    centred = p2r[:, :3, 3] - p2r[:, :3, 3].mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    order = np.argsort(centred @ axis)  # the same frames as one monotonic pass
    p2r, pts = p2r[order], sim.points_px[order]
    assert count_motion_reversals(p2r[:, :3, 3]) [0] == 0
    t = sim.timestamps_s
    with pytest.raises(DegenerateDataError, match="never reverses"):
        refine_nonlinear(
            pts,
            p2r,
            sim.phantom_to_reference,
            origins,
            directions,
            sim.image_to_probe,
            options=RefineOptions(estimate_lag=True),
            lag_track=LagTrack(timestamps_s=t, pose_track=(t, p2r, np.ones(len(t), bool))),
        )


def test_count_motion_reversals_ignores_noise():
    t = np.linspace(0, 10, 500)
    x = 20 * np.sin(2 * np.pi * t / 4)  # 2.5 periods: 5 reversals
    rng = np.random.default_rng(0)
    pos = np.column_stack([x, 0.2 * x, np.zeros_like(x)]) + rng.normal(0, 0.3, (500, 3))
    reversals, swing = count_motion_reversals(pos)
    assert reversals == 5
    assert swing == pytest.approx(2 * 20 * np.hypot(1, 0.2), rel=0.05)
    assert count_motion_reversals(np.column_stack([t, t, t]))[0] == 0


@settings(deadline=None, max_examples=8)
@given(
    rotvec=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    shift=st.lists(st.floats(-500.0, 500.0), min_size=3, max_size=3),
)
def test_moving_the_reference_frame_changes_nothing(exact, phantom, rotvec, shift):
    """ImageToProbe is equivariant: a rigid change of Reference (poses and phantom) is invisible."""
    from uscal.trackers.se3 import pose_from_rotvec

    change = pose_from_rotvec(rotvec, shift)  # ReferenceToNewReference
    origins, directions = wire_lines(phantom)
    ok = exact.all_visible
    seed = exact.image_to_probe @ np.diag([1.02, 0.98, 1.0, 1.0])
    base = refine_nonlinear(
        exact.points_px[ok], exact.probe_to_reference_true[ok], exact.phantom_to_reference,
        origins, directions, seed,
    )
    moved = refine_nonlinear(
        exact.points_px[ok], change @ exact.probe_to_reference_true[ok],
        change @ exact.phantom_to_reference, origins, directions, seed,
    )
    np.testing.assert_allclose(moved.image_to_probe, base.image_to_probe, atol=1e-7)


# ---------------------------------------------------------------- frame-clustered noise models


def _random_effect_residuals(rng, n_frames, n_wires, common_sd, rest_sd):
    """Residuals (x, y alternating) with a per-frame common shift plus independent noise."""
    frames = np.repeat(np.arange(n_frames), n_wires)
    shift = rng.normal(0, common_sd, (n_frames, 2))
    res = shift[frames] + rng.normal(0, rest_sd, (len(frames), 2))
    return res.reshape(-1), frames


def test_frame_noise_components_recover_the_variances():
    rng = np.random.default_rng(3)
    common, rest = np.array([0.3, 0.1]), np.array([0.15, 0.12])
    res, frames = _random_effect_residuals(rng, 2000, 9, common, rest)
    noise = frame_noise_components(res, frames, 2000)
    # 2000 frames: the ANOVA estimates are within a few per cent (sd ~ 2-3 % here)
    np.testing.assert_allclose(np.sqrt(noise.common_var_mm2), common, rtol=0.06)
    np.testing.assert_allclose(np.sqrt(noise.rest_var_mm2), rest, rtol=0.03)


def test_frame_whitening_makes_the_covariance_white():
    noise = FrameNoise(common_var_mm2=np.array([0.09, 0.01]), rest_var_mm2=np.array([0.02, 0.03]))
    n, frames = 7, np.zeros(7, dtype=np.int64)
    for axis in range(2):
        cov = noise.common_var_mm2[axis] * np.ones((n, n)) + noise.rest_var_mm2[axis] * np.eye(n)
        w = np.empty((n, n))
        for k in range(n):  # the whitening is linear: apply it to unit vectors
            e = np.zeros((n, 2))
            e[k, axis] = 1.0
            w[:, k] = _whiten(e.reshape(-1), None, frames, 1, noise)[0].reshape(n, 2)[:, axis]
        gain = np.sqrt(noise.rest_var_mm2).mean()
        np.testing.assert_allclose(w @ cov @ w.T, gain**2 * np.eye(n), atol=1e-12)


def test_pose_whitening_makes_the_covariance_white(rng):
    a = rng.normal(size=(9, 2, 3))  # minus the translation Jacobian of 9 dots
    frames = np.zeros(9, dtype=np.int64)
    cov3 = np.array([[0.05, 0.01, 0.0], [0.01, 0.1, -0.05], [0.0, -0.05, 0.12]])
    noise = FrameNoise(common_var_mm2=np.full(2, np.nan), rest_var_mm2=np.full(2, 0.02),
                       pose_cov_mm2=cov3)
    apply = _pose_whitener(-a.reshape(18, 3), frames, noise)
    w, _ = apply(np.eye(18))
    af = a.reshape(18, 3)
    cov = af @ cov3 @ af.T + 0.02 * np.eye(18)
    np.testing.assert_allclose(w @ cov @ w.T, 0.02 * np.eye(18), atol=1e-12)


def test_pose_noise_components_recover_the_covariance():
    rng = np.random.default_rng(5)
    n_frames = 3000
    a = rng.normal(size=(n_frames, 9, 2, 3))
    cov3 = np.array([[0.05, 0.01, 0.0], [0.01, 0.1, -0.05], [0.0, -0.05, 0.12]])
    delta = rng.multivariate_normal(np.zeros(3), cov3, n_frames)
    res = np.einsum("fwij,fj->fwi", a, delta) + rng.normal(0, 0.1, (n_frames, 9, 2))
    frames = np.repeat(np.arange(n_frames), 9)
    noise = pose_noise_components(res.reshape(-1), -a.reshape(-1, 3), frames)
    assert noise.rest_var_mm2[0] == pytest.approx(0.01, rel=0.03)
    np.testing.assert_allclose(noise.pose_cov_mm2, cov3, atol=0.012)  # ~3 sd of the estimate


def test_rigid_noise_components_recover_the_covariance_and_the_axis_noise():
    """Six-column (rotation + translation) pose errors and unequal x / y dot noise."""
    rng = np.random.default_rng(6)
    n_frames = 3000
    a = rng.normal(size=(n_frames, 9, 2, 6))
    root = rng.normal(0.0, 0.2, (6, 6))
    cov6 = root @ root.T + 0.01 * np.eye(6)
    delta = rng.multivariate_normal(np.zeros(6), cov6, n_frames)
    dots = rng.normal(0.0, 1.0, (n_frames, 9, 2)) * np.array([0.15, 0.06])  # lateral, axial
    res = np.einsum("fwij,fj->fwi", a, delta) + dots
    frames = np.repeat(np.arange(n_frames), 9)
    noise = pose_noise_components(res.reshape(-1), -a.reshape(-1, 6), frames, model="rigid")
    assert noise.model == "rigid" and noise.pose_cov_mm2.shape == (6, 6)
    np.testing.assert_allclose(noise.rest_var_mm2, [0.15**2, 0.06**2], rtol=0.04)
    # sd of each entry of a 3000-frame moment estimate: about |cov| * sqrt(2 / 3000)
    np.testing.assert_allclose(noise.pose_cov_mm2, cov6, atol=4 * 0.026 * np.abs(cov6).max())


def test_pose_whitening_with_unequal_axis_noise(rng):
    a = rng.normal(size=(9, 2, 6))
    frames = np.zeros(9, dtype=np.int64)
    root = rng.normal(0.0, 0.1, (6, 6))
    cov6 = root @ root.T
    rest = np.array([0.03, 0.005])
    noise = FrameNoise(common_var_mm2=np.full(2, np.nan), rest_var_mm2=rest,
                       pose_cov_mm2=cov6, model="rigid")
    w, _ = _pose_whitener(-a.reshape(18, 6), frames, noise)(np.eye(18))
    af = a.reshape(18, 6)
    cov = af @ cov6 @ af.T + np.diag(np.tile(rest, 9))
    gain = np.sqrt(rest).mean()  # the whitened residuals stay in mm
    np.testing.assert_allclose(w @ cov @ w.T, gain**2 * np.eye(18), atol=1e-12)


@pytest.mark.parametrize("noise_model", ["frame", "pose", "rigid"])
def test_frame_clustered_noise_models_meet_the_accuracy_target(phantom, noise_model):
    """Tracker noise is shared by a frame's wires: GLS handles it at least as well as OLS."""
    sim = simulate_nwire_geometry(phantom, n_frames=120, seed=4, tracker_noise_mm=0.15)
    origins, directions = wire_lines(phantom)
    rng = np.random.default_rng(4)
    pts = sim.points_px + rng.normal(0, 1.5, sim.points_px.shape)
    p2r = invert(sim.reference_to_tracker_measured) @ sim.probe_to_tracker
    seed = _perturbed(sim.image_to_probe, rng)
    args = (pts, p2r, sim.phantom_to_reference, origins, directions, seed)
    gls = refine_nonlinear(*args, options=RefineOptions(noise_model=noise_model))
    ols = refine_nonlinear(*args)
    err = mapped_point_errors(gls.image_to_probe, sim.image_to_probe, sim.image_size_px)
    ref = mapped_point_errors(ols.image_to_probe, sim.image_to_probe, sim.image_size_px)
    assert err["mean_mm"] < 0.1
    assert err["mean_mm"] < 1.1 * ref["mean_mm"]
    assert gls.noise is not None and ols.noise is None
    # tracker noise of 0.15 mm on both tools: a common shift well above zero
    assert gls.noise.model == noise_model
    if noise_model == "frame":
        assert np.all(np.sqrt(gls.noise.common_var_mm2) > 0.05)
    else:
        translation = gls.noise.pose_cov_mm2[-3:, -3:]
        assert np.trace(translation) > 0.05**2
    rot = gls.image_to_probe[:3, :3] @ np.diag([1 / gls.spacing_mm_per_px[0],
                                                1 / gls.spacing_mm_per_px[1], 1.0])
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    # the GLS optimum is a least-squares optimum of the whitened residuals, not of the plain ones
    assert solution_whitener(ols) is None
    whiten = solution_whitener(gls)
    assert whiten is not None

    def gradient(j, r):  # normalised: cosine between each column and the residuals
        return np.abs(j.T @ r / np.linalg.norm(j, axis=0) / np.linalg.norm(r)).max()

    plain = gradient(gls.jacobian, gls.residuals_mm)
    white = gradient(whiten(gls.jacobian), whiten(gls.residuals_mm))
    assert white < 0.1 * plain


def test_rejects_an_unknown_noise_model(exact, phantom):
    origins, directions = wire_lines(phantom)
    with pytest.raises(InputError,
                       match="noise_model must be one of independent, frame, pose, rigid"):
        refine_nonlinear(
            exact.points_px[:5],
            exact.probe_to_reference_true[:5],
            exact.phantom_to_reference,
            origins,
            directions,
            exact.image_to_probe,
            options=RefineOptions(noise_model="clustered"),
        )
