"""Detected dots against the simulator's truth dots, over image sizes and spacings.

For each phantom and image geometry: simulate a capture (0.1 mm marker noise),
render it (timed), detect the dots with the segmentation parameters written to
the capture's config.xml, and compare them with the exact wire crossings:
fraction of frames segmented, median and 95th percentile distance (px), mean
offset (px); then calibrate and give the mapped-point error against the truth.

    .venv/bin/python benchmarks/bench_simulated_detection.py [--frames N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.capture_detection import detect_sequence
from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
from uscal.calib.validation import validate_against_truth
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.nwire import device_set_config, simulate_nwire_capture

GEOMETRIES = (
    ((820, 616), (0.0803, 0.0745)),  # the PLUS fCal 2.0 capture
    ((1024, 768), (0.06, 0.065)),
    ((640, 480), (0.1, 0.093)),  # uscal simulate's default
    ((600, 400), (0.12, 0.13)),
    ((400, 300), (0.16, 0.15)),  # the tests'
    ((320, 240), (0.2, 0.19)),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=80)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    print(
        "phantom   image      spacing mm/px    render_s  seg_%  median_px  p95_px  "
        "offset_u,v_px   mean_mm  max_mm"
    )
    for name in ("fcal-2.0", "fcal-3.1"):
        phantom = builtin_phantom(name).definition
        for size, spacing in GEOMETRIES:
            start = time.process_time()
            capture = simulate_nwire_capture(
                phantom,
                seed=args.seed,
                n_frames=args.frames,
                tracker_noise_mm=0.1,
                image_size_px=size,
                spacing_mm_per_px=spacing,
            )
            render_s = time.process_time() - start
            g = capture.geometry
            element = device_set_config(capture).find("Segmentation")
            fiducials = detect_sequence(
                capture.images, phantom, segmentation_parameters_from_element(element)
            )
            ok = np.array([f.ok for f in fiducials])
            found = np.array([f.points_px for f in fiducials])[ok]
            offset = found - g.points_px[ok]
            distance = np.linalg.norm(offset, axis=-1)
            result = calibrate_nwire(
                capture.to_sequence(), phantom, g.phantom_to_reference, fiducials=fiducials
            )
            v = validate_against_truth(result.image_to_probe, g.image_to_probe, size)
            mean_offset = offset.reshape(-1, 2).mean(axis=0)
            print(
                f"{name:9s} {size[0]:4d}x{size[1]:<4d} {spacing[0]:.4f} x {spacing[1]:.4f}"
                f" {render_s:8.2f} {100 * ok.mean():6.1f} {np.median(distance):10.2f}"
                f" {np.percentile(distance, 95):7.2f}   {mean_offset[0]:+.2f},{mean_offset[1]:+.2f}"
                f"    {v.mapped_mean_mm:7.3f} {v.mapped_max_mm:7.3f}",
                flush=True,
            )
    print(
        f"({args.frames} frames per capture, seed {args.seed}, 0.1 mm marker noise; "
        "render_s = CPU seconds to simulate and render)"
    )


if __name__ == "__main__":
    main()
