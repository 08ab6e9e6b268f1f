"""``uscal nwire`` on the shared PLUS capture and on simulated captures: accuracy and speed.

Real data (``../shared/data/plus``): the fCal 2.0 freehand capture with its
config, every method and option; for each, frames segmented / used, the 2D
reprojection RMS (all segmented frames, as PLUS, and used frames), split into
the per-frame common shift (mean residual of the frame's nine wires: pose or
registration error no calibration removes) and the rest, PRE3D as PLUS
(lowest 95 %: mean and population SD) with its untrimmed mean and the
along/across-wire split, and the same figures held out by K-fold
cross-validation over contiguous time blocks. Then the wall time of the
default command (start-up, reading, detection, solving, JSON).

Simulated captures (B-mode rendered by :mod:`uscal.simulate.nwire`, other
image sizes, spacings and poses; tracker noise 0.15 mm): error of mapped image
points against the truth over the 9 x 9 grid of pixel centres, default method,
dots from uscal's own detection. The choice of the default estimator (by truth
and held-out evidence, never by in-sample figures) is ``bench_estimators.py``.

    .venv/bin/python benchmarks/bench_nwire.py [--blocks 5] [--sim-seeds 3] [--shared DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from uscal.calib.nwire.calibrate import DEFAULT_NOISE_MODEL, calibrate_nwire
from uscal.calib.nwire.capture_detection import detect_sequence
from uscal.calib.nwire.config import read_calibration_config
from uscal.calib.nwire.metrics import mapped_point_errors
from uscal.calib.nwire.options import NWireOptions
from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
from uscal.simulate.nwire import segmentation_attributes, simulate_nwire_capture
from uscal.trackers.io import read_sequence

REPO = Path(__file__).resolve().parents[1]
CAPTURE = "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"
CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"

VARIANTS = (
    ("linear (PLUS affine)", dict(method="linear")),
    ("besl (thesis)", dict(method="besl")),
    (f"nonlinear (default, {DEFAULT_NOISE_MODEL})", dict()),
    ("nonlinear, independent", dict(noise_model="independent")),
    ("nonlinear --isotropic", dict(isotropic=True)),
    ("nonlinear --estimate-lag", dict(estimate_lag=True)),
    ("nonlinear --refine-phantom", dict(refine_phantom=True)),
    ("nonlinear --lag --phantom", dict(estimate_lag=True, refine_phantom=True)),
)

SIMULATED = (  # (image size, spacing)
    ((820, 616), (0.08, 0.075)),
    ((640, 480), (0.1, 0.093)),
    ((1024, 768), (0.06, 0.055)),
    ((512, 512), (0.12, 0.1)),
)


def real_data(plus: Path, blocks: int) -> None:
    t0 = time.perf_counter()
    config = read_calibration_config(plus / CONFIG)
    sequence = read_sequence(plus / CAPTURE)
    t1 = time.perf_counter()
    fiducials = detect_sequence(sequence.images, config.phantom, config.segmentation)
    t2 = time.perf_counter()
    calibrate_nwire(sequence, config.phantom, config.phantom_to_reference, fiducials=fiducials)
    t3 = time.perf_counter()
    n = sequence.n_frames
    print(f"real capture {CAPTURE}: {n} frames")
    print(f"  read {t1 - t0:.2f} s, detection {t2 - t1:.2f} s ({n / (t2 - t1):.0f} frames/s), "
          f"default solve + figures {t3 - t2:.2f} s")
    head = (f"{'variant':28s} {'seg':>4s} {'used':>4s} | {'2D rms':>6s} {'used':>6s} {'px':>5s} "
            f"{'shift':>6s} {'rest':>6s} | {'PRE3D':>6s} {'sd':>5s} {'used':>6s} {'untr':>6s} "
            f"{'along':>6s} {'acros':>6s} | {'CV 2D':>6s} {'CV 3D':>6s} | {'lag ms':>6s}")
    print("\n" + head)
    print("-" * len(head))
    for label, options in VARIANTS:
        res = calibrate_nwire(
            sequence, config.phantom, config.phantom_to_reference,
            NWireOptions(cross_validate=blocks, **options), fiducials=fiducials,
        )
        c, cv = res.calibration, res.cross_validation
        r, p = c.reprojection, c.pre3d
        print(
            f"{label:28s} {c.segmented:4d} {c.used:4d} | {r.rms_mm:6.3f} "
            f"{c.reprojection_used.rms_mm:6.3f} {r.rms_px:5.2f} {r.common_shift_rms_mm:6.3f} "
            f"{r.rest_rms_mm:6.3f} | {p.mean_mm:6.3f} {p.std_mm:5.3f} {c.pre3d_used.mean_mm:6.3f} "
            f"{p.mean_untrimmed_mm:6.3f} {p.along_wire_rms_mm:6.3f} {p.across_wire_rms_mm:6.3f} | "
            f"{cv['reprojection2d_mm']['rms']:6.3f} {cv['pre3d_mm']['mean']:6.3f} | "
            f"{res.tracker_lag_s * 1000:6.1f}"
        )
    print("columns: 2D RMS mm over all segmented frames (as PLUS) and over used frames, px; "
          "common per-frame shift and rest (mm RMS); PRE3D mm as PLUS (lowest 95%: mean, "
          "population sd), over used frames, untrimmed, along/across the diagonal wire; "
          f"{blocks}-block contiguous cross-validation (held out): 2D RMS mm, PRE3D mean mm")
    print("PLUS baseline on this capture (linear): PRE3D 0.479 +- 0.227 mm, 2D RMS 6.3 px; "
          "target: >= 184 segmented. In-sample figures are reported, not targeted: the default "
          "estimator is chosen by truth and held-out evidence (benchmarks/bench_estimators.py)")


def cli_wall_time(plus: Path, repeats: int = 3) -> None:
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        for _ in range(repeats):
            t = time.perf_counter()
            proc = subprocess.run(
                [sys.executable, "-m", "uscal", "nwire", str(plus / CAPTURE), "--config",
                 str(plus / CONFIG), "-o", str(out)],
                capture_output=True, text=True, check=False,
            )
            times.append(time.perf_counter() - t)
            if proc.returncode != 0:
                print(proc.stderr)
                return
        code = (
            "import sys; from uscal.cli import main; "
            f"main(['nwire', {str(plus / CAPTURE)!r}, '--config', {str(plus / CONFIG)!r}, "
            f"'-o', {str(out)!r}]); print('cadquery' in sys.modules, file=sys.stderr)"
        )
        check = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                               check=False)
        cadquery = check.stderr.strip().splitlines()[-1] if check.stderr.strip() else "?"
    print(f"\n`uscal nwire CAPTURE --config XML -o result.json` wall time: "
          f"best {min(times):.2f} s, median {np.median(times):.2f} s of {repeats} "
          f"(target 3 s); cadquery imported: {cadquery}")


def simulated(seeds: int) -> None:
    from uscal.phantoms.plus_xml import read_phantom_definition

    phantom = read_phantom_definition(PLUS_DIR / CONFIG)
    print(f"\nsimulated captures (rendered B-mode, tracker noise 0.15 mm, {seeds} seeds each, "
          "100 frames): mapped-point error over the 9 x 9 grid, default method")
    print(f"{'image':>10s} {'spacing':>13s} | {'seg':>7s} | {'mean':>6s} {'p95':>6s} {'max':>6s}"
          f" | {'worst mean':>10s}")
    for size, spacing in SIMULATED:
        means, p95, mx, seg = [], [], [], []
        for seed in range(seeds):
            cap = simulate_nwire_capture(phantom, seed=100 + seed, n_frames=100,
                                         image_size_px=size, spacing_mm_per_px=spacing,
                                         tracker_noise_mm=0.15)
            g = cap.geometry
            params = segmentation_parameters_from_element(
                ET.Element("Segmentation", segmentation_attributes(spacing, size))
            )
            res = calibrate_nwire(
                cap.to_sequence(),
                phantom,
                g.phantom_to_reference,
                options=NWireOptions(segmentation=params),
            )
            err = mapped_point_errors(res.image_to_probe, g.image_to_probe, size)
            means.append(err["mean_mm"])
            p95.append(err["p95_mm"])
            mx.append(err["max_mm"])
            seg.append(res.calibration.segmented)
        print(f"{size[0]:4d}x{size[1]:<5d} {spacing[0]:.3f}x{spacing[1]:.3f} | "
              f"{np.mean(seg):7.1f} | {np.mean(means):6.3f} {np.mean(p95):6.3f} "
              f"{np.mean(mx):6.3f} | {np.max(means):10.3f}")
    print("target (default estimator): mean mapped-point error <= 0.04 mm per capture "
          "(benchmarks/bench_estimators.py has the full grid)")


PLUS_DIR = Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared")) / "data" / "plus"


def main() -> None:
    global PLUS_DIR
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blocks", type=int, default=5, help="cross-validation blocks")
    parser.add_argument("--sim-seeds", type=int, default=3, help="seeds per simulated setting")
    parser.add_argument("--shared", type=Path, help="the shared data folder (default ../shared)")
    args = parser.parse_args()
    if args.shared is not None:
        PLUS_DIR = args.shared / "data" / "plus"
    real_data(PLUS_DIR, args.blocks)
    cli_wall_time(PLUS_DIR)
    if args.sim_seeds > 0:
        simulated(args.sim_seeds)


if __name__ == "__main__":
    main()
