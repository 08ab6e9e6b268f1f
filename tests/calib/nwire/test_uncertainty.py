"""Uncertainty: sandwich covariance, stated inputs, propagation, radius95, block bootstrap."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.covariance import (
    RADIUS95_ISOTROPIC,
    ExpectationOptions,
    ToolError,
    block_bootstrap,
    calibration_reproducibility,
    correlated_input_covariance,
    first_order_sensitivity,
    image_landmarks_px,
    image_point_jacobian,
    marker_pose_covariance,
    point_covariance,
    pose_point_jacobian,
    radius95,
    reference_point_covariance,
    sandwich_covariance,
)
from uscal.calib.nwire.uncertainty import (
    UncertaintyOptions,
    nwire_residual_model,
    nwire_uncertainty,
    write_uncertainty_report,
)
from uscal.calib.rigid import register_rigid

# ----------------------------------------------------------------------------- sandwich


def test_sandwich_matches_ols_for_independent_errors(rng: np.random.Generator) -> None:
    x = np.column_stack([np.ones(4000), rng.normal(size=4000), rng.normal(size=4000)])
    r = rng.normal(0.0, 0.5, 4000)  # residuals with known sd
    cov = sandwich_covariance(x, r, np.arange(4000))
    ols = 0.25 * np.linalg.inv(x.T @ x)
    # the sandwich variance of a mean of 4000 squares has a relative sd ~ sqrt(2/4000)*2
    np.testing.assert_allclose(np.diag(cov), np.diag(ols), rtol=0.12)


def test_clustering_sees_errors_shared_by_a_frame(rng: np.random.Generator) -> None:
    """Errors shared within frames: per-residual clustering is optimistic, per-frame is right."""
    n_frames, per = 300, 10
    frames = np.repeat(np.arange(n_frames), per)
    x = np.column_stack([np.ones(n_frames * per), rng.normal(size=n_frames * per)])
    estimates = []
    for _ in range(300):
        e = np.repeat(rng.normal(0.0, 1.0, n_frames), per) + rng.normal(0.0, 0.3, len(frames))
        estimates.append(np.linalg.lstsq(x, e, rcond=None)[0][0])
    true_var = np.var(estimates)
    e = np.repeat(rng.normal(0.0, 1.0, n_frames), per) + rng.normal(0.0, 0.3, len(frames))
    beta = np.linalg.lstsq(x, e, rcond=None)[0]
    r = e - x @ beta
    per_frame = sandwich_covariance(x, r, frames)[0, 0]
    per_residual = sandwich_covariance(x, r, np.arange(len(frames)))[0, 0]
    assert per_frame == pytest.approx(true_var, rel=0.3)
    assert per_residual < 0.3 * true_var


def test_bandwidth_sees_errors_shared_by_neighbouring_frames(rng: np.random.Generator) -> None:
    n = 600
    x = np.ones((n, 1))
    rho = math.exp(-1.0 / 5.0)  # AR(1) over frames, correlation length 5 frames

    def ar1() -> np.ndarray:
        w = rng.normal(size=n)
        out = np.empty(n)
        out[0] = w[0]
        for k in range(1, n):
            out[k] = rho * out[k - 1] + math.sqrt(1 - rho**2) * w[k]
        return out

    true_var = (1 + rho) / (1 - rho) / n  # variance of the mean of an AR(1)
    e = ar1()
    r = e - e.mean()
    plain = sandwich_covariance(x, r, np.arange(n))[0, 0]
    hac = sandwich_covariance(x, r, np.arange(n), bandwidth=30)[0, 0]
    assert plain < 0.3 * true_var
    assert hac == pytest.approx(true_var, rel=0.5)


def test_sandwich_refuses_too_few_frames() -> None:
    with pytest.raises(DegenerateDataError, match="needs more than 3 frames"):
        sandwich_covariance(np.eye(6, 3), np.ones(6), np.array([0, 0, 1, 1, 2, 2]))


def test_first_order_sensitivity_is_exact_for_linear_models(rng: np.random.Generator) -> None:
    """theta(x) = argmin |A theta - (b + D x)|: d theta / dx = pinv(A) D, and J = A, dr/dx = -D."""
    a = rng.normal(size=(40, 3))
    d = rng.normal(size=(40, 2))
    b = rng.normal(size=40)
    sens = first_order_sensitivity(a, -d)
    dx = np.array([0.3, -0.2])
    t0 = np.linalg.lstsq(a, b, rcond=None)[0]
    t1 = np.linalg.lstsq(a, b + d @ dx, rcond=None)[0]
    np.testing.assert_allclose(t1 - t0, sens @ dx, atol=1e-12)


def test_correlated_input_covariance_limits(rng: np.random.Generator) -> None:
    a = rng.normal(size=(20, 3, 2))
    sigma = np.array([[2.0, 0.3], [0.3, 1.0]])
    t = np.arange(20) * 0.1
    white = correlated_input_covariance(a, sigma, t, correlation_s=0.0)
    np.testing.assert_allclose(white, sum(ai @ sigma @ ai.T for ai in a), atol=1e-12)
    bias = correlated_input_covariance(a, sigma, t, correlation_s=math.inf)
    total = a.sum(axis=0)
    np.testing.assert_allclose(bias, total @ sigma @ total.T, atol=1e-10)
    seen = correlated_input_covariance(a, sigma, t, correlation_s=0.0, seen_bandwidth=3)
    np.testing.assert_allclose(seen, 0.0, atol=1e-12)  # white errors are in the residuals


# ----------------------------------------------------------------------------- stated inputs


def test_marker_pose_covariance_matches_monte_carlo_of_rigid_fits(
    rng: np.random.Generator,
) -> None:
    markers = np.array([[0.0, 0, 0], [0, 28.59, 41.02], [0, 0, 88.0], [0, -44.32, 40.45]])
    sd = 0.2
    xis, rms = [], []
    for _ in range(3000):
        noisy = markers + rng.normal(0.0, sd, markers.shape)
        fit = register_rigid(markers, noisy)  # T with T @ markers ~ noisy: T = exp(xi)
        t = fit.source_to_target
        xis.append(np.concatenate([Rotation.from_matrix(t[:3, :3]).as_rotvec(), t[:3, 3]]))
        rms.append(fit.rms_mm)
    mc = np.cov(np.array(xis), rowvar=False)
    pred = marker_pose_covariance(markers, marker_sd_mm=sd)
    np.testing.assert_allclose(np.sqrt(np.diag(mc)), np.sqrt(np.diag(pred)), rtol=0.06)
    # the per-tool RMS a tracker reports gives the same covariance on average
    from_rms = marker_pose_covariance(markers, fit_rms_mm=float(np.sqrt(np.mean(np.square(rms)))))
    np.testing.assert_allclose(np.diag(from_rms), np.diag(pred), rtol=0.08)


def test_marker_pose_covariance_refusals() -> None:
    with pytest.raises(DegenerateDataError, match="collinear"):
        marker_pose_covariance(np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 2.0]]), marker_sd_mm=0.1)
    with pytest.raises(InputError, match="exactly one"):
        marker_pose_covariance(np.eye(3), marker_sd_mm=0.1, fit_rms_mm=0.1)


def test_lever_arm_grows_the_reference_error() -> None:
    markers = np.array([[0.0, 0, 0], [0, 28.59, 41.02], [0, 0, 88.0], [0, -44.32, 40.45]])
    tool = ToolError("Probe", markers, 0.1)
    near = np.array([[0.0, 0.0, 40.0]])
    far = np.array([[0.0, 0.0, 240.0]])
    zero = np.zeros((1, 3, 3))
    c_near = reference_point_covariance(zero, near, np.eye(4), tools=[tool])
    c_far = reference_point_covariance(zero, far, np.eye(4), tools=[tool])
    assert np.trace(c_far[0]) > 4.0 * np.trace(c_near[0])
    # a rotated ProbeToReference rotates the covariance
    rot = np.eye(4)
    rot[:3, :3] = Rotation.from_rotvec([0.3, -0.5, 1.0]).as_matrix()
    c_rot = reference_point_covariance(zero, far, rot, tools=[tool])
    np.testing.assert_allclose(c_rot[0], rot[:3, :3] @ c_far[0] @ rot[:3, :3].T, atol=1e-12)


# ----------------------------------------------------------------------------- propagation


def test_image_point_jacobian_matches_finite_differences(rng: np.random.Generator) -> None:
    rot = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    t = np.array([12.0, -30.0, 55.0])
    s = np.array([0.11, 0.093])

    def image_to_probe(e: np.ndarray, tt: np.ndarray, ss: np.ndarray) -> np.ndarray:
        r = Rotation.from_rotvec(e).as_matrix() @ rot
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r[:, 0] * ss[0], r[:, 1] * ss[1], r[:, 2], tt
        return m

    names = ("rot_x_rad", "rot_y_rad", "rot_z_rad", "tx_mm", "ty_mm", "tz_mm",
             "sx_mm_per_px", "sy_mm_per_px", "tracker_lag_s")
    uv = np.array([[0.0, 0.0], [639.0, 479.0], [320.0, 12.0]])
    g = image_point_jacobian(image_to_probe(np.zeros(3), t, s), uv, names)
    x0 = np.concatenate([np.zeros(3), t, s])

    def mapped(x: np.ndarray) -> np.ndarray:
        m = image_to_probe(x[:3], x[3:6], x[6:8])
        return uv[:, :1] * m[:3, 0] + uv[:, 1:2] * m[:3, 1] + m[:3, 3]

    for k in range(8):
        h = 1e-6
        dx = np.zeros(8)
        dx[k] = h
        fd = (mapped(x0 + dx) - mapped(x0 - dx)) / (2 * h)
        np.testing.assert_allclose(g[:, :, k], fd, atol=1e-5)
    assert np.all(g[:, :, 8] == 0.0)  # the lag does not move an image point


def test_radius95_known_values(rng: np.random.Generator) -> None:
    assert radius95(np.eye(3) * 4.0) == pytest.approx(2.0 * RADIUS95_ISOTROPIC, rel=1e-6)
    assert RADIUS95_ISOTROPIC == pytest.approx(2.80, abs=0.005)
    assert radius95(np.diag([1.0, 0.0, 0.0])) == pytest.approx(1.959964, rel=1e-5)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T
    z = rng.multivariate_normal(np.zeros(3), cov, size=400_000)
    mc = np.quantile(np.linalg.norm(z, axis=1), 0.95)
    assert radius95(cov) == pytest.approx(mc, rel=0.005)
    assert radius95(np.stack([cov, 4 * cov])).tolist() == pytest.approx(
        [float(radius95(cov)), 2 * float(radius95(cov))], rel=1e-6
    )


def test_point_covariance_shapes() -> None:
    g = pose_point_jacobian(np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]))
    c = point_covariance(g, np.eye(6))
    assert c.shape == (2, 3, 3)
    np.testing.assert_allclose(c[1], np.eye(3))  # at the origin only the translation acts


# ----------------------------------------------------------------------------- bootstrap


def test_block_bootstrap_sees_time_correlation(rng: np.random.Generator) -> None:
    n = 400
    rho = math.exp(-1.0 / 8.0)
    w = rng.normal(size=n)
    x = np.empty(n)
    x[0] = w[0]
    for k in range(1, n):
        x[k] = rho * x[k - 1] + math.sqrt(1 - rho**2) * w[k]
    true_sd = math.sqrt((1 + rho) / (1 - rho) / n)

    def refit(idx: np.ndarray) -> np.ndarray:
        return np.array([x[idx].mean()])

    blocks = block_bootstrap(refit, n, n_resamples=300, block_length=40, seed=1)
    independent = block_bootstrap(refit, n, n_resamples=300, block_length=1, seed=1)
    sd_blocks = float(np.sqrt(blocks.covariance[0, 0]))
    sd_indep = float(np.sqrt(independent.covariance[0, 0]))
    assert sd_blocks == pytest.approx(true_sd, rel=0.35)
    assert sd_indep < 0.5 * true_sd  # an independent-frame bootstrap is several times too small


def test_block_bootstrap_counts_refused_resamples() -> None:
    calls = {"n": 0}

    def refit(idx: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] % 4 == 0:
            raise DegenerateDataError("degenerate resample")
        return np.array([float(idx.mean())])

    res = block_bootstrap(refit, 50, n_resamples=20, block_length=5, seed=0)
    assert res.failures == 5 and len(res.samples) == 15


def test_calibration_reproducibility() -> None:
    pts = np.zeros((4, 2, 3))
    pts[:, 0, 0] = [1.0, -1.0, 1.0, -1.0]  # point 0 spread by 1 mm about its mean
    assert calibration_reproducibility(pts).tolist() == pytest.approx([1.0, 0.0])


# ----------------------------------------------------------------------------- N-wire


@pytest.fixture(scope="module")
def nwire_result():
    from uscal.calib.nwire.calibrate import calibrate_nwire
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.simulate.nwire import simulate_nwire_geometry
    from uscal.trackers.sequence import TrackedSequence

    phantom = builtin_phantom("fcal-2.0").definition
    sim = simulate_nwire_geometry(phantom, n_frames=60, seed=3, tracker_noise_mm=0.15,
                                  tracker_noise_correlation_s=1.0)
    n = sim.n_frames
    ones = np.ones(n, dtype=bool)
    seq = TrackedSequence(
        timestamps_s=sim.timestamps_s, image_valid=ones,
        transforms={"ProbeToTracker": sim.probe_to_tracker,
                    "ReferenceToTracker": sim.reference_to_tracker_measured},
        transform_valid={"ProbeToTracker": ones, "ReferenceToTracker": ones},
    )
    pts = sim.points_px + np.random.default_rng(3).normal(0.0, 0.3, sim.points_px.shape)
    res = calibrate_nwire(seq, phantom, sim.phantom_to_reference, fiducials=pts)
    return sim, res


def test_residual_model_reproduces_the_solver(nwire_result) -> None:
    _, res = nwire_result
    model = nwire_residual_model(res)
    r = model["residuals"](model["p2r"], model["ph2r"])
    np.testing.assert_allclose(r, res.solution.residuals_mm, atol=1e-9)


def test_nwire_uncertainty_block(nwire_result, tmp_path: Path) -> None:
    from uscal.trackers.markers import MARKER_LAYOUT_MM

    sim, res = nwire_result
    tools = [ToolError("Probe", MARKER_LAYOUT_MM, 0.106, correlation_s=1.0),
             ToolError("Reference", MARKER_LAYOUT_MM, 0.106, correlation_s=1.0)]
    unc = nwire_uncertainty(
        res,
        options=UncertaintyOptions(
            phantom_to_reference_error_mm=0.2,
            tools=tools,
            n_bootstrap=12,
            grid=(9, 7),
        ),
    )
    d = json.loads(json.dumps(unc.to_dict()))
    assert d["parameters"][:3] == ["rot_x_rad", "rot_y_rad", "rot_z_rad"]
    p = len(d["parameters"])
    assert np.array(d["covariance"]).shape == (p, p)
    assert np.all(np.linalg.eigvalsh(np.array(d["covariance"])) > 0)
    r95 = d["radius95_mm"]
    assert len(r95["corners"]) == 4
    assert r95["max"] >= max([r95["centre"], *r95["corners"]]) - 1e-12
    # each stated term adds to the capture's own covariance
    assert np.all(unc.sd >= np.sqrt(np.diag(unc.capture_covariance)))
    assert d["components"]["phantom_registration"]["error_mm"] == 0.2
    # sandwich and block bootstrap agree on the order of magnitude (12 resamples only)
    ratios = np.array(d["bootstrap"]["sd_ratio_to_capture"], dtype=float)
    assert np.all((ratios > 0.3) & (ratios < 3.0))
    assert 0.0 < d["cr_mm"]["centre"] < 1.0
    # a true error of a few tenths of a mm, within a few radii at the centre
    lm = image_landmarks_px(unc.image_size)
    m, m_true = res.fitted_image_to_probe, sim.image_to_probe
    err = np.linalg.norm(
        (lm[:, :1] * (m - m_true)[:3, 0] + lm[:, 1:2] * (m - m_true)[:3, 1] + (m - m_true)[:3, 3]),
        axis=1,
    )
    assert np.all(err < 3.0 * np.array([r95["centre"], *r95["corners"]]))
    # Reference covariance: the calibration's, rotated, plus the tools' (lever arms)
    pose = res.probe_to_reference[0]
    c_ref = unc.reference_covariance(lm, pose)
    c_probe = unc.probe_covariance(lm)
    assert np.all(np.trace(c_ref, axis1=1, axis2=2) > np.trace(c_probe, axis1=1, axis2=2))
    files = write_uncertainty_report(unc, tmp_path)
    assert files[0].name == "error_map.png"
    assert files[0].read_bytes()[:4] == b"\x89PNG"


def test_nwire_uncertainty_needs_the_nonlinear_method(nwire_result) -> None:
    import dataclasses

    _, res = nwire_result
    with pytest.raises(InputError, match="needs the nonlinear calibration"):
        nwire_uncertainty(dataclasses.replace(res, solution=None, method="linear"))


def test_add_uncertainty_fills_the_result_block(nwire_result, tmp_path: Path) -> None:
    from uscal.calib.nwire.uncertainty import add_uncertainty, default_tools, write_error_map_of

    _, res = nwire_result
    assert res.uncertainty == {}
    assert write_error_map_of(res, tmp_path / "none.png") is None
    filled = add_uncertainty(res, phantom_to_reference_error_mm=0.66,
                             tools=default_tools(0.0767, 0.4134))
    d = json.loads(json.dumps(filled.to_dict()))["uncertainty"]
    assert d["parameters"] == list(res.solution.parameter_names)
    assert d["components"]["tracker"]["tools"][1]["fit_rms_mm"] == pytest.approx(0.4134)
    # larger stated inputs, larger radius than the capture alone
    assert d["radius95_mm"]["centre"] > d["radius95_capture_only_mm"]["centre"]
    path = write_error_map_of(filled, tmp_path / "error_map.png")
    assert path is not None and path.read_bytes()[:4] == b"\x89PNG"


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(0.01, 10.0), min_size=3, max_size=3),
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    st.floats(0.1, 10.0),
)
def test_radius95_invariants(eigenvalues: list[float], rotvec: list[float], k: float) -> None:
    """radius95 depends on the eigenvalues only, scales with the sd, lies between 1.96 and 2.80."""
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    cov = rot @ np.diag(eigenvalues) @ rot.T
    r = float(radius95(cov))
    assert float(radius95(np.diag(eigenvalues))) == pytest.approx(r, rel=1e-6)
    assert float(radius95(k**2 * cov)) == pytest.approx(k * r, rel=1e-6)
    sd_max = math.sqrt(max(eigenvalues))
    assert 1.959 * sd_max <= r <= RADIUS95_ISOTROPIC * sd_max * (1 + 1e-9)


def test_sandwich_expectation_sees_what_the_residuals_keep(rng: np.random.Generator) -> None:
    from uscal.calib.covariance import sandwich_expectation

    n = 300
    j = np.column_stack([np.ones(n), rng.normal(size=n)])
    d = np.ones((n, 1))  # the input error shifts every residual of its frame
    frames = np.arange(n)
    t = np.arange(n) * 0.1
    sigma = np.array([[0.04]])
    # an error shared by all frames is absorbed by the intercept: the residuals never see it
    bias = sandwich_expectation(
        j,
        d,
        frames,
        sigma,
        t,
        options=ExpectationOptions(correlation_s=math.inf, bandwidth=5),
    )
    np.testing.assert_allclose(bias, 0.0, atol=1e-12)
    # independent errors: the sandwich sees them (= the least-squares covariance)
    white = sandwich_expectation(
        j,
        d,
        frames,
        sigma,
        t,
        options=ExpectationOptions(correlation_s=0.0, bandwidth=0, n_draws=400),
    )
    np.testing.assert_allclose(np.diag(white), np.diag(0.04 * np.linalg.inv(j.T @ j)), rtol=0.1)
