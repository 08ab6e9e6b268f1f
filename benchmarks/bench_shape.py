"""Shape module benchmark: the thesis's Tables 2, 3 and 7 side by side with uscal's.

Run: ``.venv/bin/python benchmarks/bench_shape.py [OUT_DIR] [--seeds N]``

1. Table 3 (thesis section 3.8): the three synthetic configurations of appendix
   B.1 with B.1.5's noise, scored on the filtered (posterior) state against the
   true centres in px: the thesis's Hausdorff distance (2D point sets, as its
   ``HausdorffDist(A, M)``) and RMSE (frame by frame), the largest per-frame
   error, and the Hausdorff distance of the prior predictions.
2. Table 2: time per frame of each tracker's step (measurements precomputed) and of
   segmentation + tracking, against the thesis's 223 frames in 0.24 / 0.46 / 1.98 s.
3. ``uscal shape`` end to end (a new process: reading, segmentation, tracking,
   reconstruction, CSV) on a 260-frame sweep of 480 x 400 images.
4. Tracked 3D sweeps with a known calibration (directed distance to the true
   centreline, coverage), clean and with dropouts and distractors, several seeds.
5. Table 7: sweeps along the thesis's four catheters (the spline through their CMM
   points, appendix B.7.2), compared with the CMM points as the thesis did
   (Hausdorff to the raw points) and with the curve.

A PNG of the four reconstructed catheters goes to OUT_DIR (default benchmarks/out).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from uscal._files import write_json
from uscal.calib.nwire.result_io import CalibrationChain
from uscal.shape.cmm import compare, hausdorff, thesis_cmm_points
from uscal.shape.reconstruct import reconstruct
from uscal.shape.segmentation import SegmentationOptions, measure_cross_section
from uscal.shape.tracking import make_tracker, track_images
from uscal.simulate.catheter import (
    THESIS_INSERTION_PX,
    simulate_tracked_sweep,
    thesis_configuration,
    thesis_noise,
)
from uscal.trackers.io import write_sequence

THESIS_TABLE3 = {  # (Hausdorff px, RMSE px) per catheter 1..3
    "kf": [(67, 5), (67, 5), (35, 15)],
    "akf": [(3, 2), (2, 2), (5, 3)],
    "pf": [(6, 3), (8, 3), (6, 3)],
}
THESIS_TABLE2_S = {"kf": 0.24, "akf": 0.46, "pf": 1.98}
THESIS_TABLE7_MM = {  # Hausdorff to the CMM points, T from eq. 4.23 (hand-measured) / 4.22
    "kf": ([11.7, 10.4, 14.9, 16.9], [41.4, 50.0, 36.8, 46.0]),
    "akf": ([11.3, 8.8, 14.9, 16.7], [41.2, 46.7, 36.2, 45.8]),
    "pf": ([11.2, 8.6, 14.8, 16.5], [41.1, 46.5, 35.7, 45.4]),
}
THESIS_ORDER = ("straight", "curvy", "planar", "unplanar")


def table3() -> None:
    print("\n== Table 3: thesis synthetic configurations (B.1 + B.1.5 noise), posterior, px")
    print(f"{'method':<9}{'cath':>5} | {'thesis HD':>9} {'RMSE':>5} | {'uscal HD':>8} "
          f"{'RMSE':>6} {'max':>6} {'prior HD':>8}")
    seg = SegmentationOptions(threshold=0.5, gate_px=None)
    for number in (1, 2, 3):
        cfg = thesis_configuration(number)
        noisy = thesis_noise(cfg.images, seed=number)
        for method, smooth in (("kf", False), ("kf", True), ("akf", False), ("akf", True),
                               ("pf", False)):
            tr = track_images(noisy, method=method, segmentation=seg,
                              initial_px=THESIS_INSERTION_PX, smooth=smooth)
            err = np.linalg.norm(tr.positions_px - cfg.centres_px, axis=1)
            hd = hausdorff(tr.positions_px, cfg.centres_px)
            rmse = float(np.sqrt(np.nanmean(err**2)))
            prior_hd = hausdorff(tr.prior_px, cfg.centres_px)
            thesis = THESIS_TABLE3[method][number - 1] if not smooth else None
            th = f"{thesis[0]:>9} {thesis[1]:>5}" if thesis else f"{'-':>9} {'-':>5}"
            print(f"{tr.method:<9}{number:>5} | {th} | {hd:8.2f} {rmse:6.2f} {np.nanmax(err):6.2f} "
                  f"{prior_hd:8.1f}")


def table2() -> None:
    print("\n== Table 2: speed (configuration 2, 223 frames of 231 x 447)")
    cfg = thesis_configuration(2)
    noisy = thesis_noise(cfg.images, seed=2)
    seg = SegmentationOptions(threshold=0.5, gate_px=None)
    t = time.perf_counter()
    measurements = [measure_cross_section(img, seg) for img in noisy]
    seg_ms = (time.perf_counter() - t) / len(noisy) * 1e3
    print(f"segmentation alone: {seg_ms:.3f} ms/frame")
    print(f"{'method':<7} | {'thesis 223 frames (s)':>21} | {'uscal step (ms/frame)':>21} "
          f"{'223 steps (s)':>13} | {'segm.+tracking 223 (s)':>22}")
    for method in ("kf", "akf", "pf"):
        tracker = make_tracker(method, initial_px=THESIS_INSERTION_PX)
        best = np.inf
        for _ in range(5):
            t = time.perf_counter()
            tracker.run(measurements)
            best = min(best, time.perf_counter() - t)
        t = time.perf_counter()
        track_images(noisy, method=method, segmentation=seg, initial_px=THESIS_INSERTION_PX)
        total = time.perf_counter() - t
        print(f"{method:<7} | {THESIS_TABLE2_S[method]:>21.2f} | {best / 223 * 1e3:>21.3f} "
              f"{best:>13.4f} | {total:>22.3f}")


def end_to_end(folder: Path) -> None:
    print("\n== uscal shape end to end: 260 frames of 480 x 400 (new process, wall time)")
    sim = simulate_tracked_sweep(n_frames=260, image_size=(480, 400), dropout_rate=0.03,
                                 distractor_rate=0.05, tracker_lag_s=0.02, seed=7)
    capture = folder / "sweep.igs.mha"
    write_sequence(sim.sequence, capture)
    cal = folder / "calibration.json"
    write_json(cal, sim.truth.calibration_dict())
    print(f"capture {capture.stat().st_size / 1e6:.1f} MB (zlib)")
    exe = Path(sys.executable).with_name("uscal")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(wall time includes waiting for the CPU; CPU time = user + sys of the process)")
    print(f"{'method':<10}{'wall (s)':>10}{'CPU (s)':>10}   (best of 3)")
    for extra in (["--method", "kf"], ["--method", "akf"], ["--method", "akf", "--smooth"],
                  ["--method", "pf"]):
        walls, cpus = [], []
        for _ in range(3):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t = time.perf_counter()
            command = [str(exe), "shape", str(capture), "--calibration", str(cal), "-o",
                       str(folder / "c.csv"), *extra]
            subprocess.run(command, check=True, capture_output=True)
            walls.append(time.perf_counter() - t)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
        name = extra[1] + ("+rts" if "--smooth" in extra else "")
        print(f"{name:<10}{min(walls):>10.2f}{min(cpus):>10.2f}")


def sweeps(seeds: int) -> None:
    print("\n== Tracked 3D sweeps, 260 frames 480 x 400, 0.1 mm/px, known calibration, "
          "tracker lag 20 ms")
    print("   targets for akf and pf: directed max <= 0.5 mm, mean <= 0.2 mm, coverage <= 1.0 mm")
    print(f"{'case':<26}{'method':<9}{'dir max':>9}{'dir mean':>9}{'cover':>8}"
          f"{'bridged':>8}{'lost':>6}   (worst over {seeds} seeds, mm)")
    for label, dropout, distractor in (("clean", 0.0, 0.0),
                                       ("dropouts 5%", 0.05, 0.0),
                                       ("distractors 10%", 0.0, 0.10),
                                       ("dropouts 5% + distr. 10%", 0.05, 0.10)):
        rows: dict[str, list] = {}
        for seed in range(seeds):
            sim = simulate_tracked_sweep(n_frames=260, dropout_rate=dropout,
                                         distractor_rate=distractor, tracker_lag_s=0.02,
                                         seed=100 + seed)
            tr = sim.truth
            cal = CalibrationChain(tr.image_to_probe, tr.image_size, tr.tracker_lag_s)
            for method, smooth in (("kf", False), ("akf", False), ("akf", True), ("pf", False)):
                c = reconstruct(sim.sequence, cal, method, smooth=smooth)
                r = compare(c, thesis_cmm_points("curvy"), reference_curve_mm=tr.centreline_mm)
                counts = c.counts()
                rows.setdefault(c.method, []).append(
                    (r.directed_max_mm, r.directed_mean_mm, r.coverage_mm, counts["bridged"],
                     counts["lost"]))
        for method, vals in rows.items():
            v = np.array(vals)
            print(f"{label:<26}{method:<9}{v[:, 0].max():>9.3f}{v[:, 1].max():>9.3f}"
                  f"{v[:, 2].max():>8.3f}{int(v[:, 3].max()):>8}{int(v[:, 4].max()):>6}")


def table7(out: Path) -> None:
    print("\n== Table 7: sweeps along the thesis's four catheters (spline through the CMM "
          "points), Hausdorff to the raw CMM points (mm)")
    print(f"{'method':<7}{'catheter':<10} | {'thesis 4.23':>11} {'4.22':>6} | "
          f"{'uscal HD raw':>12} {'half gap':>8} {'dir max':>8} {'dir mean':>8} {'cover':>6}")
    results = {}
    for i, name in enumerate(THESIS_ORDER):
        cmm = thesis_cmm_points(name)
        sim = simulate_tracked_sweep(centreline_mm=cmm, n_frames=260, dropout_rate=0.03,
                                     distractor_rate=0.05, tracker_lag_s=0.02, seed=200 + i)
        tr = sim.truth
        cal = CalibrationChain(tr.image_to_probe, tr.image_size, tr.tracker_lag_s)
        for method in ("kf", "akf", "pf"):
            c = reconstruct(sim.sequence, cal, method)
            r = compare(c, cmm)
            results[(name, method)] = c
            t423, t422 = (THESIS_TABLE7_MM[method][0][i], THESIS_TABLE7_MM[method][1][i])
            print(f"{method:<7}{name:<10} | {t423:>11.1f} {t422:>6.1f} | "
                  f"{r.hausdorff_raw_mm:>12.2f} {r.half_largest_gap_mm:>8.2f} "
                  f"{r.directed_max_mm:>8.3f} {r.directed_mean_mm:>8.3f} {r.coverage_mm:>6.2f}")
    _figure(out / "shape_catheters.png", results)


def _figure(path: Path, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uscal.shape.cmm import cmm_curve

    fig = plt.figure(figsize=(12, 10))
    for i, name in enumerate(THESIS_ORDER):
        ax = fig.add_subplot(2, 2, i + 1, projection="3d")
        cmm = thesis_cmm_points(name)
        curve = cmm_curve(cmm)
        ax.plot(*curve.T, "k-", lw=1, label="CMM spline")
        ax.scatter(*cmm.T, c="k", marker="x", s=25, label="CMM points")
        for method, colour in (("kf", "tab:red"), ("akf", "tab:blue"), ("pf", "tab:green")):
            p = results[(name, method)].points_mm
            ax.plot(*p.T, ".", ms=1.5, color=colour, label=method)
        ax.set_title(name)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        if i == 0:
            ax.legend(fontsize=8)
    fig.suptitle("Simulated sweeps along the thesis's catheters: KF / AKF / PF through the chain")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    print(f"figure: {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path,
                        default=Path(__file__).resolve().parent / "out")
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    table3()
    table2()
    with tempfile.TemporaryDirectory() as tmp:
        end_to_end(Path(tmp))
    sweeps(args.seeds)
    table7(args.out)


if __name__ == "__main__":
    main()
