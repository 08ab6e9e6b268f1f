"""N-fiducial detection on the shared fCal 2.0 capture: frames segmented, labels, speed.

Run (one core):
``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_detection.py [--repeats 3] [--out DIR]``

Prints three tables:

1. The real capture (190 frames, 820x616) with its config: frames segmented
   (PLUS: 184), the failure reasons, whether the labels are those of PLUS's
   image-position rule (lines by midpoint y, dots by x descending) frame by
   frame, the labelling fit (RMS distance of the dots from their wires under
   one orthogonal-axis map into the Phantom frame) and the margin to the
   second-best labelling; then the same images mirrored left-right, up-down
   and both (labels must follow the geometry: the same wire names at the
   mirrored positions), cropped and resized, with the largest and median
   distance of each dot from where it is expected (px of the original image).
2. The USTC capture of another scanner (200 frames, 640x480, stored MN) over the
   iCal 1.0 double-N phantom, with its segmentation-only config: frames segmented
   next to PLUS's baseline (200), the distance of uscal's labelled dots from
   PLUS's where both segment (largest and median, px), how the frames were
   labelled, which pixel spacing was kept, with PLUS's rule (the approximate
   spacing only), and what the spacing rule keeps when the estimate is 12 % off.
3. Simulated captures (``uscal.simulate.nwire``, B-mode renderer) of
   other image sizes, spacings and a probe turned round: frames segmented and
   the distance of the detected dots from the true crossings (median, 95th
   percentile, max, px).
4. End to end: the default calibration (:func:`uscal.calib.nwire.calibrate.calibrate_nwire`)
   on the capture as recorded and mirrored left-right (the probe turned round),
   with uscal's labels and with PLUS's image-position rule: 2D reprojection
   RMS and PRE3D mean of the calibration set.
5. Speed on one core (``cv2.setNumThreads(1)``, set ``OMP_NUM_THREADS=1``):
   frames per second of :func:`detect_sequence` on the 190 frames (and on the
   200 USTC frames), best of the repeats, and the share of the morphology.

``--out DIR`` (default ``benchmarks/out``) receives ``detection_frame0.png``:
frame 0 with the candidate dots and the labelled wires.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
import time
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from uscal.calib.nwire import _dots
from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.capture_detection import detect_capture, detect_sequence
from uscal.calib.nwire.config import read_calibration_config, read_detection_config
from uscal.calib.nwire.dots_io import read_plus_segmentation_baseline
from uscal.calib.nwire.segmentation import (
    segmentation_parameters_from_config,
    segmentation_parameters_from_element,
)
from uscal.phantoms.plus_xml import read_phantom_definition
from uscal.simulate.nwire import segmentation_attributes, simulate_nwire_capture
from uscal.trackers.io import read_sequence

REPO = Path(__file__).resolve().parents[1]
CAPTURE = "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"
CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"
USTC = "USTC_FrameGrabber_ProbeRotationData.igs.mha"
USTC_CONFIG = "PlusDeviceSet_iCal_CalibrationOnly_FrameGrabber.xml"
USTC_BASELINE = "USTC_FrameGrabber_ProbeRotationData_Segmentation_baseline.xml"


def _compare(found, expected: np.ndarray, scale: float = 1.0) -> tuple[int, float, float]:
    ok = np.array([f.ok for f in found])
    points = np.array([f.points_px for f in found])
    both = ok & np.isfinite(expected).all(axis=(1, 2))
    error = np.linalg.norm(points - expected, axis=2)[both] / scale
    if error.size == 0:
        return int(ok.sum()), float("nan"), float("nan")
    return int(ok.sum()), float(np.max(error)), float(np.median(error))


def _overlay(image: np.ndarray, found, names: tuple[str, ...], path: Path) -> None:
    canvas = cv2.cvtColor(cv2.convertScaleAbs(image, alpha=2.5), cv2.COLOR_GRAY2BGR)
    for u, v in found.candidates_px:
        cv2.circle(canvas, (round(u), round(v)), 9, (0, 200, 255), 1, cv2.LINE_AA)
    if found.ok:
        pts = found.points_px
        for k in range(len(pts) // 3):
            a, b = pts[3 * k], pts[3 * k + 2]
            cv2.line(
                canvas, (round(a[0]), round(a[1])), (round(b[0]), round(b[1])), (80, 160, 80), 1
            )
        for (u, v), name in zip(pts, names):
            cv2.drawMarker(canvas, (round(u), round(v)), (0, 0, 255), cv2.MARKER_CROSS, 14, 1)
            cv2.putText(
                canvas,
                name,
                (round(u) + 8, round(v) - 8),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (255, 255, 255),
                1,
            )
    cv2.putText(canvas, found.status, (10, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), canvas)


def _ustc(plus: Path) -> np.ndarray:
    """Section 2: the USTC capture (iCal 1.0 double-N) next to PLUS's baseline; its images."""
    images = read_sequence(plus / USTC).images
    ical = read_detection_config(plus / USTC_CONFIG)
    baseline = read_plus_segmentation_baseline(plus / USTC_BASELINE)
    n = len(images)
    plus_points = baseline.points_for(n)
    plus_ok = np.isfinite(plus_points).all(axis=(1, 2))
    print(f"\n2. USTC capture {USTC} ({n} frames, {images.shape[2]}x{images.shape[1]}, "
          f"iCal 1.0 double-N), config {USTC_CONFIG}")  # fmt: skip
    print(f"   {'case':<42} {'segmented':>10} {'max dev px':>11} {'median px':>10}")
    print(f"   {'PLUS (baseline XML)':<42} {plus_ok.sum():>6}/{n:<3}")
    found = None
    cases = (("uscal (default)", True), ("uscal, PLUS's rule: approximate spacing", False))
    for name, estimate in cases:
        detection = detect_capture(
            images, ical.phantom, ical.segmentation, estimate_spacing=estimate
        )
        found = detection if estimate else found
        ok = np.array([f.ok for f in detection.frames])
        points = np.array([f.points_px for f in detection.frames])
        dev = np.linalg.norm(points - plus_points, axis=2)[ok & plus_ok]
        print(f"   {name:<42} {ok.sum():>6}/{n:<3} {dev.max():>11.3f} {np.median(dev):>10.3f}")
    assert found is not None
    choice = found.spacing
    # the rule that keeps the spacing segmenting more frames, with an estimate 12 % off along u
    estimate = choice.estimate
    assert estimate is not None and estimate.spacing_mm_per_px is not None
    ex, ey = estimate.spacing_mm_per_px
    off = dataclasses.replace(estimate, spacing_mm_per_px=(1.12 * ex, ey))
    wrong = detect_capture(images, ical.phantom, ical.segmentation, spacing_estimate=off).spacing
    print(f"   {'uscal, given an estimate 12 % off along u':<42} "
          f"{wrong.segmented_estimated:>6}/{n:<3} -> kept {wrong.kept} "
          f"({wrong.segmented_approximate}/{n})")  # fmt: skip
    sx, sy = choice.spacing_mm_per_px
    print(f"   spacing kept: {choice.kept} {sx:.4f} x {sy:.4f} mm/px ({choice.reason}; "
          f"approximate {choice.approximate_mm_per_px:g})")  # fmt: skip
    print(f"   labelled by: {dict(Counter(f.labelled_by for f in found.frames if f.ok))}")
    reasons = Counter(f.status for f in found.frames if not f.ok)
    print(f"   failure reasons: {dict(reasons) if reasons else 'none'}")
    return images


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--shared", type=Path, default=Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared"))
    )
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out")
    parser.add_argument("--sim-frames", type=int, default=40)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    plus = args.shared / "data" / "plus"
    images = read_sequence(plus / CAPTURE).images
    phantom = read_phantom_definition(plus / CONFIG)
    params = segmentation_parameters_from_config(plus / CONFIG)
    n, height, width = images.shape

    # ---------------------------------------------------------------- 1. real capture
    found = detect_sequence(images, phantom, params)
    ok = np.array([f.ok for f in found])
    points = np.array([f.points_px for f in found])
    plus_rule = detect_sequence(
        images, phantom, dataclasses.replace(params, labelling="image-position")
    )
    plus_points = np.array([f.points_px for f in plus_rule])
    plus_ok = np.array([f.ok for f in plus_rule])
    same = ok & plus_ok & np.all(np.isclose(points, plus_points, atol=1e-6), axis=(1, 2))
    no_retry = detect_sequence(
        images, phantom, dataclasses.replace(params, retry_circle_radius_factor=1.0)
    )
    scores = np.array([f.labelling_score_mm for f in found if f.ok])
    margins = np.array([f.labelling_runner_up_mm / f.labelling_score_mm for f in found if f.ok])
    print(f"1. real capture {CAPTURE} ({n} frames, {width}x{height}), config {CONFIG}")
    print(f"   {'case':<42} {'segmented':>10} {'max dev px':>11} {'median px':>10}")
    print(f"   {'as recorded (PLUS: 184)':<42} {ok.sum():>6}/{n:<3}")
    print(f"   {'  without the smaller-disk retry':<42} {sum(f.ok for f in no_retry):>6}/{n:<3}")
    print(f"   {'  labels = PLUS image-position rule':<42} {same.sum():>6}/{ok.sum():<3}")
    full = dataclasses.replace(params, clip_rectangle_origin_px=(0, 0), clip_rectangle_size_px=None)
    flips = {
        "mirrored left-right (probe turned round)": (images[:, :, ::-1], (True, False)),
        "mirrored up-down": (images[:, ::-1, :], (False, True)),
        "mirrored both (half turn)": (images[:, ::-1, ::-1], (True, True)),
    }
    for name, (flipped, (lr, ud)) in flips.items():
        expected = points.copy()
        if lr:
            expected[..., 0] = width - 1 - expected[..., 0]
        if ud:
            expected[..., 1] = height - 1 - expected[..., 1]
        expected[~ok] = np.nan
        count, worst, median = _compare(
            detect_sequence(np.ascontiguousarray(flipped), phantom, full), expected
        )
        print(f"   {name:<42} {count:>6}/{n:<3} {worst:>11.3f} {median:>10.3f}")
    crop = np.ascontiguousarray(images[:, 40:600, 100:760])
    expected = points - [100, 40]
    expected[~ok] = np.nan
    count, worst, median = _compare(detect_sequence(crop, phantom, full), expected)
    label = "cropped to 660x560, whole-image ROI"
    print(f"   {label:<42} {count:>6}/{n:<3} {worst:>11.3f} {median:>10.3f}")
    for scale in (0.6, 0.75, 1.5):
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        resized = np.array(
            [cv2.resize(f, None, fx=scale, fy=scale, interpolation=interp) for f in images]
        )
        scaled = dataclasses.replace(full, approximate_spacing_mm_per_pixel=0.078 / scale)
        expected = (points + 0.5) * scale - 0.5
        expected[~ok] = np.nan
        count, worst, median = _compare(detect_sequence(resized, phantom, scaled), expected, scale)
        label = f"resized x{scale} ({resized.shape[2]}x{resized.shape[1]})"
        print(f"   {label:<42} {count:>6}/{n:<3} {worst:>11.3f} {median:>10.3f}")
    print(
        f"   labelling fit: RMS dot-to-wire {np.median(scores):.3f} mm median, "
        f"{scores.max():.3f} mm max; second-best labelling >= {margins.min():.1f}x worse"
    )
    print(f"   labelled by: {dict(Counter(f.labelled_by for f in found if f.ok))}")
    reasons = Counter(f.status for f in found if not f.ok)
    print(f"   failure reasons: {dict(reasons) if reasons else 'none'}")
    _overlay(images[0], found[0], phantom.wire_names, args.out / "detection_frame0.png")

    # ---------------------------------------------------------------- 2. USTC, iCal 1.0
    ustc_images = _ustc(plus)

    # ---------------------------------------------------------------- 3. simulated
    print(f"\n3. simulated captures ({args.sim_frames} frames each): dot error vs truth, px")
    print(f"   {'case':<44} {'segmented':>10} {'median':>7} {'p95':>7} {'max':>7}")
    cases = [
        (
            "640x480, 0.100 x 0.093 mm/px",
            {"image_size_px": (640, 480), "spacing_mm_per_px": (0.1, 0.093)},
        ),
        (
            "820x616, 0.080 x 0.075 mm/px",
            {"image_size_px": (820, 616), "spacing_mm_per_px": (0.08, 0.075)},
        ),
        (
            "820x616, probe turned round",
            {"image_size_px": (820, 616), "spacing_mm_per_px": (0.08, 0.075), "flip_probe": True},
        ),
        (
            "500x420, 0.120 x 0.110 mm/px",
            {"image_size_px": (500, 420), "spacing_mm_per_px": (0.12, 0.11)},
        ),
        (
            "1024x768, 0.060 x 0.055 mm/px",
            {"image_size_px": (1024, 768), "spacing_mm_per_px": (0.06, 0.055)},
        ),
    ]
    for name, options in cases:
        capture = simulate_nwire_capture(phantom, seed=7, n_frames=args.sim_frames, **options)
        g = capture.geometry
        attrs = segmentation_attributes(g.spacing_mm_per_px, g.image_size_px)
        sim_params = segmentation_parameters_from_element(ET.Element("Segmentation", attrs))
        sim_found = detect_sequence(capture.images, phantom, sim_params)
        sim_ok = np.array([f.ok for f in sim_found])
        err = np.linalg.norm(np.array([f.points_px for f in sim_found]) - g.points_px, axis=2)[
            sim_ok
        ]
        err = err[np.isfinite(err)]
        print(
            f"   {name:<44} {sim_ok.sum():>6}/{len(sim_found):<3} {np.median(err):>7.3f} "
            f"{np.percentile(err, 95):>7.3f} {err.max():>7.3f}"
        )

    # ---------------------------------------------------------------- 3. end to end
    config = read_calibration_config(plus / CONFIG)
    sequence = read_sequence(plus / CAPTURE)
    mirrored = dataclasses.replace(
        sequence, images=np.ascontiguousarray(sequence.images[:, :, ::-1])
    )
    logging.getLogger("uscal").setLevel(logging.ERROR)  # the solver's warnings would cut the table
    print("\n4. calibration (default method) from these dots: calibration-set figures")
    header = f"{'segmented':>10} {'used':>5} {'2D RMS mm':>10} {'PRE3D mm':>9}"
    print(f"   {'capture, labels':<44} {header}")
    for name, seq, labelling in (
        ("as recorded, uscal (geometry)", sequence, "geometry"),
        ("mirrored left-right, uscal (geometry)", mirrored, "geometry"),
        ("mirrored left-right, PLUS image-position", mirrored, "image-position"),
    ):
        fiducials = detect_sequence(
            seq.images, phantom, dataclasses.replace(full, labelling=labelling)
        )
        result = calibrate_nwire(seq, phantom, config.phantom_to_reference, fiducials=fiducials)
        cal = result.to_dict()["calibration"]
        print(
            f"   {name:<44} {cal['segmented']:>6}/{n:<3} {cal['used']:>5} "
            f"{cal['reprojection2d_mm']['rms']:>10.3f} {cal['pre3d_mm']['mean']:>9.3f}"
        )

    # ---------------------------------------------------------------- 4. speed
    best, best_cpu = np.inf, np.inf
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        detect_sequence(images, phantom, params, n_jobs=1)  # one core
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    roi = _dots.roi_bounds(
        (height, width), params.clip_rectangle_origin_px, params.clip_rectangle_size_px
    )
    t0 = time.perf_counter()
    for frame in images:
        _dots.enhance_dots(frame, bar_half_length_px=26, disk_radius_px=3, roi=roi)
    morph = time.perf_counter() - t0
    ical = read_detection_config(plus / USTC_CONFIG)
    best_ustc = np.inf
    for _ in range(args.repeats):
        c0 = time.process_time()
        detect_sequence(ustc_images, ical.phantom, ical.segmentation, n_jobs=1)
        best_ustc = min(best_ustc, time.process_time() - c0)
    threads = os.environ.get("OMP_NUM_THREADS", "unset")
    print(
        f"\n5. speed, one core (cv2 threads 1, OMP_NUM_THREADS={threads}), best of {args.repeats}"
    )
    print(f"   wall: {n / best:.0f} frames/s of {width}x{height} ({1000 * best / n:.2f} ms/frame)")
    print(f"   CPU:  {n / best_cpu:.0f} frames per CPU second ({1000 * best_cpu / n:.2f} ms/frame)")
    print(f"   morphology alone: {1000 * morph / n:.2f} ms/frame wall")
    n_ustc, h_ustc, w_ustc = ustc_images.shape
    print(
        f"   USTC: {n_ustc / best_ustc:.0f} frames per CPU second of {w_ustc}x{h_ustc} "
        f"({1000 * best_ustc / n_ustc:.2f} ms/frame)"
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"   (1-min load average {load:.1f} on {os.cpu_count()} CPUs: wall time suffers under load)"
    )
    print(f"\n   overlay: {args.out / 'detection_frame0.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
