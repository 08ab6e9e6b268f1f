"""Accuracy of the tracker lag: `uscal temporal` (water tank) and `uscal nwire --estimate-lag`.

Simulated recordings with a known lag (tracker timestamps late by 10-300 ms)
at three noise levels:

- `uscal temporal`: a video-only water-tank recording (11.5 frames/s like
  PLUS's test data, 96 x 80 px, 0.6 mm/px, speckle-like image noise) and a
  tracker-only stream (50 Hz, position noise, timestamp jitter on both),
  :mod:`uscal.simulate.water_tank`; target: within 2 ms;
- `uscal nwire --estimate-lag`: a freehand fCal 2.0 sweep
  (:mod:`uscal.simulate.nwire`, 200 frames at 10 frames/s, marker noise,
  timestamp jitter, 0.3 px dot noise); target: within 5 ms. The marker noise
  is the 3D RMS of each of the four markers of both tools, white at the frame
  rate: NDI specifies 0.25 mm RMS per marker for Polaris Spectra / Vicra and
  0.12 mm for Vega, so "high" (0.3 mm) is beyond a tracker's specification.

Each cell is the largest |error| over the seeds. Both go through the library
functions that the commands wrap (:func:`uscal.calib.temporal.lag.temporal_calibration`,
:func:`uscal.calib.nwire.calibrate.calibrate_nwire`).

Usage: python benchmarks/bench_temporal.py [--seeds 3] [--nwire-seeds 2]
       [--lag-noise-model pose|frame|independent]   (the fit's residual model with the lag)
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np

from uscal.calib.nwire.calibrate import LAG_NOISE_MODEL, calibrate_nwire
from uscal.calib.nwire.options import NWireOptions
from uscal.calib.nwire.uncertainty import UncertaintyOptions, nwire_uncertainty
from uscal.calib.temporal.lag import temporal_calibration
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.nwire import simulate_nwire_geometry
from uscal.simulate.water_tank import simulate_line_recording
from uscal.trackers.sequence import TrackedSequence

LAGS_S = (0.010, 0.030, 0.100, 0.200, 0.300)
# name: (image noise grey levels, tracker position noise mm, timestamp jitter s)
TANK_NOISE = {"low": (10.0, 0.05, 0.0005), "medium": (30.0, 0.15, 0.002),
              "high": (60.0, 0.3, 0.004)}
# name: (marker noise mm 3D RMS, timestamp jitter s)
NWIRE_NOISE = {"low": (0.05, 0.0005), "medium": (0.15, 0.001), "high": (0.3, 0.002)}


def tank_errors(n_seeds: int) -> dict[tuple[str, float], list[float]]:
    out: dict[tuple[str, float], list[float]] = {}
    for level, (img_noise, trk_noise, jitter) in TANK_NOISE.items():
        for lag in LAGS_S:
            errs = []
            for seed in range(n_seeds):
                rec = simulate_line_recording(
                    tracker_lag_s=lag, duration_s=17.4, video_rate_hz=11.5, tracker_rate_hz=50.0,
                    line_noise=img_noise, tracker_noise_mm=trk_noise, jitter_s=jitter,
                    seed=1000 * seed + int(1e3 * lag),
                )
                res = temporal_calibration(rec.video, rec.tracker, n_bootstrap=50)
                errs.append(1e3 * (res.tracker_lag_s - lag))
            out[(level, lag)] = errs
    return out


def nwire_errors(
    n_seeds: int, lag_noise_model: str = LAG_NOISE_MODEL
) -> tuple[dict[tuple[str, float], list[float]], list[float]]:
    phantom = builtin_phantom("fcal-2.0").definition
    out: dict[tuple[str, float], list[float]] = {}
    z_scores: list[float] = []
    for level, (marker_noise, jitter) in NWIRE_NOISE.items():
        for lag in LAGS_S:
            errs = []
            for seed in range(n_seeds):
                s = 500 + 1000 * seed + int(1e3 * lag)
                sim = simulate_nwire_geometry(
                    phantom, n_frames=200, seed=s, tracker_lag_s=lag,
                    tracker_noise_mm=marker_noise, timestamp_jitter_s=jitter,
                )
                n = sim.n_frames
                ones = np.ones(n, dtype=bool)
                seq = TrackedSequence(
                    timestamps_s=sim.timestamps_s, image_valid=ones,
                    transforms={"ProbeToTracker": sim.probe_to_tracker,
                                "ReferenceToTracker": sim.reference_to_tracker_measured},
                    transform_valid={"ProbeToTracker": ones, "ReferenceToTracker": ones},
                )
                rng = np.random.default_rng(s)
                pts = sim.points_px + rng.normal(0.0, 0.3, sim.points_px.shape)
                res = calibrate_nwire(
                    seq,
                    phantom,
                    sim.phantom_to_reference,
                    fiducials=pts,
                    options=NWireOptions(estimate_lag=True, noise_model=lag_noise_model),
                )
                unc = nwire_uncertainty(res, options=UncertaintyOptions(grid=(3, 3)))
                sd = float(unc.sd[list(unc.parameter_names).index("tracker_lag_s")])
                errs.append(1e3 * (res.tracker_lag_s - lag))
                z_scores.append((res.tracker_lag_s - lag) / sd)
            out[(level, lag)] = errs
    return out, z_scores


def _table(title: str, errs: dict[tuple[str, float], list[float]], levels, target_ms: float):
    print(title)
    print("| noise | " + " | ".join(f"{1e3 * lag:.0f} ms" for lag in LAGS_S) + " |")
    print("|---|" + "---|" * len(LAGS_S))
    worst = 0.0
    for level in levels:
        cells = []
        for lag in LAGS_S:
            e = np.abs(errs[(level, lag)])
            worst = max(worst, float(e.max()))
            cells.append(f"{e.max():.2f}")
        print(f"| {level} | " + " | ".join(cells) + " |")
    print(f"largest |error| {worst:.2f} ms (target {target_ms:g} ms)")
    print()
    return worst


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="water-tank seeds per cell")
    parser.add_argument("--nwire-seeds", type=int, default=2, help="N-wire seeds per cell")
    parser.add_argument("--lag-noise-model", choices=("pose", "frame", "independent"),
                        default=LAG_NOISE_MODEL,
                        help=f"residual model of the N-wire fit with the lag (default "
                             f"{LAG_NOISE_MODEL}, as uscal nwire --estimate-lag)")
    args = parser.parse_args(argv)
    logging.getLogger("uscal").setLevel(logging.ERROR)
    t0 = time.time()
    tank = tank_errors(args.seeds)
    t1 = time.time()
    w_tank = _table(
        f"uscal temporal (water tank, 17.4 s at 11.5 frames/s), max |lag error| in ms over "
        f"{args.seeds} seeds ({t1 - t0:.0f} s); noise: image grey levels / tracker mm / jitter ms "
        + ", ".join(f"{k} {v[0]:g}/{v[1]:g}/{1e3 * v[2]:g}" for k, v in TANK_NOISE.items()),
        tank, TANK_NOISE, 2.0,
    )
    nw, z = nwire_errors(args.nwire_seeds, args.lag_noise_model)
    t2 = time.time()
    w_nw = _table(
        f"uscal nwire --estimate-lag (fCal 2.0 sweep, 200 frames), max |lag error| in ms over "
        f"{args.nwire_seeds} seeds ({t2 - t1:.0f} s), noise model {args.lag_noise_model}; "
        f"noise: marker mm / jitter ms "
        + ", ".join(f"{k} {v[0]:g}/{1e3 * v[1]:g}" for k, v in NWIRE_NOISE.items()),
        nw, NWIRE_NOISE, 5.0,
    )
    print(f"--estimate-lag: RMS of error / predicted sd (uncertainty block) = "
          f"{np.sqrt(np.mean(np.square(z))):.2f} over {len(z)} runs (1 = sd well calibrated)")
    ok = w_tank <= 2.0 and w_nw <= 5.0
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
