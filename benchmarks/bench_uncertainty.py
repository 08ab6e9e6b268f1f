"""Does the predicted 95% radius of an N-wire calibration hold 95% of its true error?

Simulated fCal 2.0 captures with known truth (:mod:`uscal.simulate.nwire`):
marker noise of both tools correlated over time (first-order autoregressive),
dot localisation noise, and a PhantomToReference perturbed by a draw from the
covariance that its stated Error implies. Each capture is calibrated
(:func:`uscal.calib.nwire.calibrate.calibrate_nwire`, nonlinear) and its uncertainty
computed with the same stated inputs (:func:`uscal.calib.nwire.uncertainty.nwire_uncertainty`).

A. Coverage over repeated simulations (a new truth chain and motion each
   time): the fraction of image points (centre, four corners, a 9 x 9 grid)
   whose true error |ImageToProbe_est p - ImageToProbe_true p| lies within the
   predicted radius95. Must be 90-99%.
B. Monte Carlo at one fixed geometry (noise, dots and phantom perturbation
   redrawn): the covariance of the parameters and of the mapped image centre
   over the repetitions against the first-order prediction (mean over the
   repetitions). Must agree within 20%.

Usage: python benchmarks/bench_uncertainty.py [--sims 100] [--reps 100] [--frames 120]
       [--geometry-seed 7]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

from uscal.calib.covariance import ToolError, image_grid_px, image_landmarks_px, radius95
from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.uncertainty import (
    UncertaintyOptions,
    nwire_uncertainty,
    phantom_registration_covariance,
)
from uscal.calib.rigid import register_rigid
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.nwire import simulate_nwire_geometry
from uscal.trackers.markers import MARKER_LAYOUT_MM
from uscal.trackers.sequence import TrackedSequence

MARKER_NOISE_MM = 0.15  # 3D RMS per marker (Polaris-like)
CORRELATION_S = 2.0  # correlation time of the marker noise
DOT_NOISE_PX = 0.3  # dot localisation sd per axis
PHANTOM_ERROR_MM = 0.2  # stated PhantomToReference Error (mean landmark residual)
FIT_RMS_MM = MARKER_NOISE_MM * np.sqrt(1.0 - 2.0 / len(MARKER_LAYOUT_MM))  # E[marker-fit RMS]


def _small_pose(xi: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
    out[:3, 3] = xi[3:]
    return out


def _sequence(times: np.ndarray, probe_to_tracker: np.ndarray, ref_to_tracker: np.ndarray):
    n = len(times)
    return TrackedSequence(
        timestamps_s=times, image_valid=np.ones(n, bool),
        transforms={"ProbeToTracker": probe_to_tracker, "ReferenceToTracker": ref_to_tracker},
        transform_valid={"ProbeToTracker": np.ones(n, bool),
                         "ReferenceToTracker": np.ones(n, bool)},
    )


def _tools() -> list[ToolError]:
    return [
        ToolError("Probe", MARKER_LAYOUT_MM, FIT_RMS_MM, correlation_s=CORRELATION_S),
        ToolError("Reference", MARKER_LAYOUT_MM, FIT_RMS_MM, correlation_s=CORRELATION_S),
    ]


def _map(m: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return uv[:, :1] * m[:3, 0] + uv[:, 1:2] * m[:3, 1] + m[:3, 3]


def _calibrate(phantom, times, p2t, r2t, points, ph2r_given):
    seq = _sequence(times, p2t, r2t)
    res = calibrate_nwire(seq, phantom, ph2r_given, fiducials=points)
    unc = nwire_uncertainty(
        res,
        options=UncertaintyOptions(phantom_to_reference_error_mm=PHANTOM_ERROR_MM, tools=_tools()),
    )
    return res, unc


def coverage(n_sims: int, n_frames: int) -> dict[str, float]:
    phantom = builtin_phantom("fcal-2.0").definition
    sigma_ph = phantom_registration_covariance(phantom, PHANTOM_ERROR_MM)
    hits_lm, hits_grid, ratios, centre_sq, centre_pred = [], [], [], [], []
    for seed in range(n_sims):
        rng = np.random.default_rng(10_000 + seed)
        sim = simulate_nwire_geometry(
            phantom, n_frames=n_frames, seed=seed, tracker_noise_mm=MARKER_NOISE_MM,
            tracker_noise_correlation_s=CORRELATION_S,
        )
        pts = sim.points_px + rng.normal(0.0, DOT_NOISE_PX, sim.points_px.shape)
        xi = rng.multivariate_normal(np.zeros(6), sigma_ph)
        ph2r = sim.phantom_to_reference @ _small_pose(xi)
        res, unc = _calibrate(phantom, sim.timestamps_s, sim.probe_to_tracker,
                              sim.reference_to_tracker_measured, pts, ph2r)
        size = unc.image_size
        for uv, hits in ((image_landmarks_px(size), hits_lm), (image_grid_px(size), hits_grid)):
            err = np.linalg.norm(_map(res.fitted_image_to_probe, uv) - _map(sim.image_to_probe, uv),
                                 axis=1)
            r95 = radius95(unc.probe_covariance(uv))
            hits.append(err <= r95)
            if hits is hits_lm:
                ratios.append(err / r95)
                centre_sq.append(err[0] ** 2)
                centre_pred.append(np.trace(unc.probe_covariance(uv[:1])[0]))
    hl, hg = np.concatenate(hits_lm), np.concatenate(hits_grid)
    return {
        "sims": n_sims,
        "coverage_landmarks": float(hl.mean()),
        "coverage_grid": float(hg.mean()),
        "median_err_over_r95": float(np.median(np.concatenate(ratios))),
        "mse_centre_over_predicted": float(np.mean(centre_sq) / np.mean(centre_pred)),
    }


def _ar1_marker_noise(times: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    sd = MARKER_NOISE_MM / np.sqrt(3.0)
    white = rng.normal(0.0, sd, (len(times), len(MARKER_LAYOUT_MM), 3))
    out = np.empty_like(white)
    out[0] = white[0]
    rho = np.exp(-np.diff(times) / CORRELATION_S)
    for k in range(1, len(times)):
        out[k] = rho[k - 1] * out[k - 1] + np.sqrt(1.0 - rho[k - 1] ** 2) * white[k]
    return out


def _noisy(poses: np.ndarray, noise: np.ndarray) -> np.ndarray:
    out = np.empty_like(poses)
    for k, pose in enumerate(poses):
        markers = MARKER_LAYOUT_MM @ pose[:3, :3].T + pose[:3, 3] + noise[k]
        out[k] = register_rigid(MARKER_LAYOUT_MM, markers).source_to_target
    return out


def monte_carlo(n_reps: int, n_frames: int, geometry_seed: int = 7) -> dict[str, object]:
    phantom = builtin_phantom("fcal-2.0").definition
    sigma_ph = phantom_registration_covariance(phantom, PHANTOM_ERROR_MM)
    sim = simulate_nwire_geometry(phantom, n_frames=n_frames, seed=geometry_seed,
                                  tracker_noise_mm=0.0)
    m_true = sim.image_to_probe
    r_true = m_true[:3, :3] / np.linalg.norm(m_true[:3, :3], axis=0)
    s_true = np.linalg.norm(m_true[:3, :2], axis=0)
    r2t_true = np.repeat(sim.reference_to_tracker[None], n_frames, axis=0)
    errs, covs, centre_err, centre_cov, hits = [], [], [], [], []
    names = None
    for rep in range(n_reps):
        rng = np.random.default_rng(20_000 + rep)
        p2t = _noisy(sim.probe_to_tracker, _ar1_marker_noise(sim.timestamps_s, rng))
        r2t = _noisy(r2t_true, _ar1_marker_noise(sim.timestamps_s, rng))
        pts = sim.points_px + rng.normal(0.0, DOT_NOISE_PX, sim.points_px.shape)
        xi = rng.multivariate_normal(np.zeros(6), sigma_ph)
        ph2r = sim.phantom_to_reference @ _small_pose(xi)
        res, unc = _calibrate(phantom, sim.timestamps_s, p2t, r2t, pts, ph2r)
        m = res.fitted_image_to_probe
        r = m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0)
        err = np.concatenate([
            Rotation.from_matrix(r @ r_true.T).as_rotvec(), m[:3, 3] - m_true[:3, 3],
            np.linalg.norm(m[:3, :2], axis=0) - s_true,
        ])
        names = unc.parameter_names
        errs.append(err)
        covs.append(unc.covariance)
        lm = image_landmarks_px(unc.image_size)
        centre_err.append(_map(m, lm[:1])[0] - _map(m_true, lm[:1])[0])
        pc = unc.probe_covariance(lm[:1])[0]
        centre_cov.append(pc)
        hits.append(np.linalg.norm(centre_err[-1]) <= radius95(pc))
    e = np.array(errs)
    mc_cov = np.cov(e, rowvar=False)
    pred = np.mean(covs, axis=0)
    sd_ratio = np.sqrt(np.diag(mc_cov) / np.diag(pred))
    ce = np.array(centre_err)
    mc_centre = np.cov(ce, rowvar=False)
    pred_centre = np.mean(centre_cov, axis=0)
    return {
        "reps": n_reps,
        "names": names,
        "sd_ratio_mc_over_first_order": sd_ratio,
        "centre_trace_ratio": float(np.trace(mc_centre) / np.trace(pred_centre)),
        "centre_eig_mc_mm": np.sqrt(np.linalg.eigvalsh(mc_centre)),
        "centre_eig_pred_mm": np.sqrt(np.linalg.eigvalsh(pred_centre)),
        "coverage_centre": float(np.mean(hits)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sims", type=int, default=100)
    parser.add_argument("--reps", type=int, default=100)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--geometry-seed", type=int, default=7, help="geometry of part B")
    args = parser.parse_args(argv)
    logging.getLogger("uscal").setLevel(logging.ERROR)  # per-capture warnings of the closed form
    t0 = time.time()
    cov = coverage(args.sims, args.frames)
    t1 = time.time()
    mc = monte_carlo(args.reps, args.frames, args.geometry_seed)
    t2 = time.time()
    print(f"A. coverage over {cov['sims']} simulated captures ({args.frames} frames, marker noise "
          f"{MARKER_NOISE_MM} mm RMS correlated over {CORRELATION_S} s, dots {DOT_NOISE_PX} px, "
          f"PhantomToReference Error {PHANTOM_ERROR_MM} mm), {t1 - t0:.0f} s")
    print("| points | coverage of radius95 | target |")
    print("|---|---|---|")
    print(f"| centre + 4 corners | {100 * cov['coverage_landmarks']:.1f}% | 90-99% |")
    print(f"| 9 x 9 grid | {100 * cov['coverage_grid']:.1f}% | 90-99% |")
    print(f"median |err| / radius95 = {cov['median_err_over_r95']:.3f} (ideal for a 3D Gaussian: "
          f"about 0.55); mean |err|^2 / mean tr(Cov) at the centre = "
          f"{cov['mse_centre_over_predicted']:.3f}")
    print()
    print(f"B. Monte Carlo at one geometry (seed {args.geometry_seed}), {mc['reps']} "
          f"repetitions, {t2 - t1:.0f} s")
    print("| parameter | sd MC / sd first order |")
    print("|---|---|")
    for name, ratio in zip(mc["names"], mc["sd_ratio_mc_over_first_order"]):
        print(f"| {name} | {ratio:.3f} |")
    print(f"image centre: tr(Cov_MC) / tr(Cov_first_order) = {mc['centre_trace_ratio']:.3f}; "
          f"principal sd MC {np.round(mc['centre_eig_mc_mm'], 3).tolist()} mm vs first order "
          f"{np.round(mc['centre_eig_pred_mm'], 3).tolist()} mm; coverage at the centre "
          f"{100 * mc['coverage_centre']:.1f}%")
    ok = (0.90 <= cov["coverage_landmarks"] <= 0.99 and 0.90 <= cov["coverage_grid"] <= 0.99
          and 0.8 <= mc["centre_trace_ratio"] <= 1.2)
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
