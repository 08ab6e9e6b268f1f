"""Accuracy of ``uscal nwire`` against the simulator's truth: tracker noise and number of frames.

For each setting and seed: simulate a freehand capture (B-mode images, tracker
noise on both tools, 0.5 ms timestamp jitter), detect the dots, calibrate with
the default method, and compare with the true ImageToProbe over the 9 x 9 grid
of pixel centres. Prints a table (mean over seeds of the mean and max mapped
point error, and the worst seed) and writes ``simulated_accuracy.png``.

    .venv/bin/python benchmarks/bench_simulated_accuracy.py [--out DIR] [--seeds K]
"""

from __future__ import annotations

import argparse
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.options import NWireOptions
from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
from uscal.calib.validation import validate_against_truth
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.nwire import segmentation_attributes, simulate_nwire_capture

NOISES_MM = (0.0, 0.05, 0.1, 0.15, 0.25)
FRAMES = (25, 50, 100, 150, 200, 300)
NOISE_FOR_FRAMES_MM = 0.15
TARGET_MEAN_MM = 0.04  # the default estimator's target (0.1-0.2 mm noise, 80-150 frames)
FRAMES_FOR_NOISE = 150


def run_one(phantom_name: str, *, seed: int, n_frames: int, noise_mm: float) -> dict[str, float]:
    phantom = builtin_phantom(phantom_name).definition
    capture = simulate_nwire_capture(
        phantom,
        seed=seed,
        n_frames=n_frames,
        tracker_noise_mm=noise_mm,
        timestamp_jitter_s=0.0005 if noise_mm > 0 else 0.0,
    )
    g = capture.geometry
    element = ET.Element(
        "Segmentation", segmentation_attributes(g.spacing_mm_per_px, g.image_size_px)
    )
    params = segmentation_parameters_from_element(element)
    result = calibrate_nwire(
        capture.to_sequence(),
        phantom,
        g.phantom_to_reference,
        options=NWireOptions(segmentation=params),
    )
    v = validate_against_truth(result.image_to_probe, g.image_to_probe, g.image_size_px)
    return {
        "mean": v.mapped_mean_mm,
        "max": v.mapped_max_mm,
        "rot": v.rotation_error_deg,
        "segmented": result.calibration.segmented,
    }


def sweep(phantom: str, settings: list[tuple[int, float]], seeds: int) -> list[dict]:
    rows = []
    for n_frames, noise in settings:
        runs = [run_one(phantom, seed=s, n_frames=n_frames, noise_mm=noise) for s in range(seeds)]
        means = np.array([r["mean"] for r in runs])
        maxes = np.array([r["max"] for r in runs])
        rows.append(
            {
                "frames": n_frames,
                "noise_mm": noise,
                "mean_mm": float(means.mean()),
                "max_mm": float(maxes.mean()),
                "worst_mean_mm": float(means.max()),
                "worst_max_mm": float(maxes.max()),
                "rot_deg": float(np.mean([r["rot"] for r in runs])),
                "segmented": float(np.mean([r["segmented"] / n_frames for r in runs])),
            }
        )
        r = rows[-1]
        print(
            f"{phantom:9s} {n_frames:6d} {noise:9.2f} {r['mean_mm']:9.3f} {r['max_mm']:8.3f} "
            f"{r['worst_mean_mm']:10.3f} {r['worst_max_mm']:9.3f} {r['rot_deg']:8.3f} "
            f"{100 * r['segmented']:6.1f}",
            flush=True,
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--phantom", default="fcal-2.0", choices=("fcal-2.0", "fcal-3.1"))
    args = parser.parse_args()
    start = time.perf_counter()
    print("phantom   frames  noise_mm  mean_mm   max_mm  worst_mean  worst_max  rot_deg  seg_%")
    by_noise = sweep(args.phantom, [(FRAMES_FOR_NOISE, n) for n in NOISES_MM], args.seeds)
    by_frames = sweep(args.phantom, [(f, NOISE_FOR_FRAMES_MM) for f in FRAMES], args.seeds)
    print(f"({args.seeds} seeds per row, 640x480 px images, {time.perf_counter() - start:.0f} s); "
          f"target of the default: mean <= {TARGET_MEAN_MM} mm at 0.1-0.2 mm noise, 80-150 frames")

    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, rows, key, label in (
        (
            axes[0],
            by_noise,
            "noise_mm",
            f"tracker noise per marker, mm ({FRAMES_FOR_NOISE} frames)",
        ),
        (axes[1], by_frames, "frames", f"frames (tracker noise {NOISE_FOR_FRAMES_MM} mm)"),
    ):
        x = [r[key] for r in rows]
        ax.plot(x, [r["mean_mm"] for r in rows], "o-", label="mean over the image")
        ax.plot(x, [r["max_mm"] for r in rows], "s-", label="max over the image")
        ax.plot(x, [r["worst_max_mm"] for r in rows], "^:", label="max, worst seed")
        ax.axhline(TARGET_MEAN_MM, color="grey", lw=0.8, ls="--")
        ax.axhline(0.3, color="grey", lw=0.8, ls="--")
        ax.set_xlabel(label)
        ax.set_ylabel("mapped-point error vs truth, mm")
        ax.grid(alpha=0.3)
    axes[1].set_xscale("log")
    axes[1].xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    axes[1].set_xticks(FRAMES, [str(f) for f in FRAMES])
    axes[0].legend()
    fig.suptitle(f"uscal nwire on simulated {args.phantom} captures ({args.seeds} seeds)")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "simulated_accuracy.png"
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
