"""Accuracy of pivot calibration and phantom landmark registration on simulated recordings.

Prints three tables:

1. Pivot calibration: tip offset error (|estimate - truth|, mm) against tracker
   noise (0.1-0.25 mm per axis, both tools, with an orientation noise of
   noise / 250 mm rad) and swing (30-60 degrees full cone), for the algebraic
   one-step method and the sphere fit, with 5 % of the frames glitched by
   5-20 mm; median / 95th percentile / max over the seeds, and the mean
   residual (PLUS's Error; its own stylus test reports 0.484 mm).
2. Landmark registration of fCal 2.0 (8 landmarks) and fCal 3.1 (12): the
   stylus is calibrated first from its own pivot recording, then the phantom
   is touched in a random order, one touch in two runs in the wrong divot
   (6 mm off). PhantomToReference error = largest distance over the corners of
   the box around the phantom's wires and landmarks, and the rotation error;
   detection (all touches found and matched to the right landmark) and the
   wrong touch flagged (and no good touch flagged).
3. The same without any stylus calibration (the tip estimated from the touches).

Run:  .venv/bin/python benchmarks/bench_pivot_registration.py [--seeds 20] [--landmark-seeds 10]
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from uscal.calib.stylus.phantom_registration import register_phantom
from uscal.calib.stylus.pivot import calibrate_pivot
from uscal.calib.validation import phantom_to_reference_error as volume_error
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.stylus import simulate_landmark_recording, simulate_pivot_recording


def stats(values: list[float]) -> str:
    v = np.asarray(values)
    return f"{np.median(v):6.3f} {np.percentile(v, 95):6.3f} {v.max():6.3f}"


def pivot_table(seeds: int, duration_s: float) -> None:
    print(f"\n1. Pivot calibration: tip error (mm), {seeds} seeds, {duration_s:g} s at 20 Hz, "
          "5 % glitched frames")
    print(f"{'noise mm':>8} {'swing deg':>9} {'method':>9} | {'median':>6} {'p95':>6} {'max':>6} "
          f"| {'Error mm':>8} {'rejected':>8} {'ms':>5}")
    for noise in (0.1, 0.15, 0.2, 0.25):
        for swing in (30.0, 45.0, 60.0):
            for method in ("algebraic", "sphere"):
                errors, residual, rejected, elapsed = [], [], [], 0.0
                for seed in range(seeds):
                    rec = simulate_pivot_recording(
                        swing_deg=swing, position_noise_mm=noise, duration_s=duration_s,
                        outlier_fraction=0.05, seed=seed,
                    )
                    poses = rec.stylus_to_reference
                    start = time.perf_counter()
                    cal = calibrate_pivot(poses, method=method)
                    elapsed += time.perf_counter() - start
                    errors.append(float(np.linalg.norm(cal.tip_mm - rec.tip_mm)))
                    residual.append(cal.mean_mm)
                    rejected.append(cal.n_outliers / cal.n_poses)
                print(f"{noise:8.2f} {swing:9.0f} {method:>9} | {stats(errors)} | "
                      f"{np.mean(residual):8.3f} {100 * np.mean(rejected):7.1f}% "
                      f"{1e3 * elapsed / seeds:5.1f}")


def landmark_table(seeds: int, with_stylus: bool) -> None:
    title = "stylus calibrated first (30 s pivot, 40 deg)"
    if not with_stylus:
        title = "no stylus calibration"
    print(f"\n{2 if with_stylus else 3}. Landmark registration, {title}; {seeds} seeds; "
          "odd seeds touch one wrong divot (6 mm off)")
    print(f"{'phantom':>8} {'noise':>5} | {'vol err mm: med':>14} {'p95':>6} {'max':>6} | "
          f"{'deg: med':>8} {'p95':>6} {'max':>6} | {'tip err':>7} | {'found':>7} "
          f"{'flagged':>7} {'false':>5} {'s':>5}")
    for name in ("fcal-2.0", "fcal-3.1"):
        phantom = builtin_phantom(name).definition
        for noise in (0.1, 0.25):
            vol, ang, tip_err = [], [], []
            found = flagged = false_flags = wrong_runs = 0
            elapsed = 0.0
            for seed in range(seeds):
                rng = np.random.default_rng(1000 + seed)
                tip_true = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(150, 220)])
                tip = tip_sd = None
                if with_stylus:
                    piv = simulate_pivot_recording(
                        tip_mm=tip_true, swing_deg=40.0, duration_s=30.0,
                        position_noise_mm=noise, seed=seed,
                    )
                    cal = calibrate_pivot(piv.stylus_to_reference)
                    tip, tip_sd = cal.tip_mm, cal.tip_sd_mm
                wrong = 3 if seed % 2 else None
                wrong_runs += wrong is not None
                rec = simulate_landmark_recording(
                    phantom, tip_mm=tip_true, position_noise_mm=noise, wrong_touch=wrong,
                    dwell_s=4.0, swing_deg=40.0, seed=seed,
                )
                n = rec.sequence.n_frames
                start = time.perf_counter()
                res = register_phantom(
                    rec.stylus_to_reference, np.ones(n, bool), rec.sequence.timestamps_s,
                    phantom, tip_mm=tip, tip_sd_mm=tip_sd,
                )
                elapsed += time.perf_counter() - start
                e, a = volume_error(phantom, res.phantom_to_reference, rec.phantom_to_reference)
                vol.append(e)
                ang.append(a)
                tip_err.append(float(np.linalg.norm(res.tip_mm - tip_true)))
                found += res.touch_landmarks == rec.touch_names
                reg = res.registration
                flags = {n_ for n_, f in zip(reg.names, reg.flagged) if f}
                if wrong is not None:
                    flagged += flags == {rec.touch_names[wrong]}
                    false_flags += len(flags - {rec.touch_names[wrong]})
                else:
                    false_flags += len(flags)
            print(f"{name:>8} {noise:5.2f} | {stats(vol):>28} | {stats(ang)} | "
                  f"{np.median(tip_err):7.3f} | {found:3d}/{seeds:<3d} "
                  f"{flagged:3d}/{wrong_runs:<3d} {false_flags:5d} {elapsed / seeds:5.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="pivot recordings per cell")
    parser.add_argument("--duration", type=float, default=20.0, help="pivot recording length, s")
    parser.add_argument(
        "--landmark-seeds", type=int, default=10, help="landmark recordings per row"
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    pivot_table(args.seeds, args.duration)
    landmark_table(args.landmark_seeds, with_stylus=True)
    landmark_table(args.landmark_seeds, with_stylus=False)


if __name__ == "__main__":
    main()
