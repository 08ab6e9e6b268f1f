"""Sub-pixel localisation of the wire echoes: alternatives to the processed-image centroid.

The default detection puts each dot at the intensity-weighted centroid of its
connected component in the processed (line top-hats + disk opening,
thresholded) image, as PLUS. This benchmark keeps the detection and labelling
as they are and moves each labelled dot to another estimate of the echo's
position, then calibrates from the moved dots:

- ``processed-centroid``: the default (no change);
- ``original-centroid``: centroid of the original image minus its local median
  (a 45 x 45 px window outside the footprint), over the component's footprint
  dilated by ``--dilate`` px (the opening clips the echo's flanks);
- ``original-centroid-u``: the same, lateral coordinate only (axial kept);
- ``gaussian``: weighted least-squares fit of a separable 2D Gaussian (a
  quadratic in the log intensity, weights = intensity) to the background-subtracted
  original in a 7 x 7 px window at the original centroid;
- ``axial-peak``: lateral = original centroid, axial = the peak of the
  footprint's row profile (parabola on the log of the three rows at the maximum);
- ``axial-edge``: lateral = original centroid, axial = the upper half-maximum
  crossing of that profile (the echo's leading edge: the reverberation tail
  below a wire pulls the centroid down).

Figures: on the shared real capture, the in-sample 2D RMS and PRE3D of the
default calibration and the K-block contiguous held-out figures (with the
number of blocks in which each is better than the default); on simulated
captures (known dots), the dot error against the truth (median / p95 px, mean
offset, and the median distance once that mean offset is removed: the part
a calibration cannot absorb) and the calibration's mean mapped-point error
against the truth. The simulator places each echo so that its processed-image
centroid is on the wire (``uscal.simulate.bmode``), so a method that finds
the echo elsewhere by a constant offset shows it in the raw error and the
mapped error, not in the centred one.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_dot_localisation.py [--blocks 5]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from uscal.calib.nwire import _dots
from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.capture_detection import detect_sequence
from uscal.calib.nwire.config import read_calibration_config
from uscal.calib.nwire.options import NWireOptions
from uscal.calib.nwire.segmentation import (
    SegmentationParameters,
    segmentation_parameters_from_element,
)
from uscal.calib.validation import validate_against_truth
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.nwire import device_set_config, simulate_nwire_capture
from uscal.trackers.io import read_sequence

PLUS = Path(__file__).resolve().parents[2] / "shared" / "data" / "plus"
CAPTURE = "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"
CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"
METHODS = (
    "processed-centroid",
    "original-centroid",
    "original-centroid-u",
    "gaussian",
    "axial-peak",
    "axial-edge",
)
GEOMETRIES = (
    ((820, 616), (0.0803, 0.0745)),
    ((1024, 768), (0.06, 0.065)),
    ((640, 480), (0.1, 0.093)),
    ((400, 300), (0.16, 0.15)),
)
WINDOW_HALF_PX = 22
GAUSS_HALF_PX = 3


def component_labels(image: NDArray[np.uint8], params: SegmentationParameters) -> NDArray[np.int32]:
    """Connected components of the thresholded processed image (the default dots' footprints)."""
    spacing = params.approximate_spacing_mm_per_pixel
    roi = _dots.roi_bounds(
        image.shape, params.clip_rectangle_origin_px, params.clip_rectangle_size_px
    )
    processed = _dots.enhance_dots(
        image,
        bar_half_length_px=round(params.morphological_opening_bar_size_mm / spacing),
        disk_radius_px=round(params.morphological_opening_circle_radius_mm / spacing),
        roi=roi,
    )
    low, high, _, _ = cv2.minMaxLoc(processed)
    threshold = low + round((high - low) * params.threshold_image_percent / 100.0)
    _, kept = cv2.threshold(processed, max(threshold, 1) - 1, 255, cv2.THRESH_TOZERO)
    return cv2.connectedComponents(kept, connectivity=8, ltype=cv2.CV_32S)[1]


def _gaussian_peak(img: NDArray[np.float64], background: float, gx: int, gy: int):
    s = GAUSS_HALF_PX
    if gy - s < 0 or gx - s < 0 or gy + s >= img.shape[0] or gx + s >= img.shape[1]:
        return None
    sub = np.clip(img[gy - s : gy + s + 1, gx - s : gx + s + 1] - background, 0, None)
    dy, dx = np.mgrid[-s : s + 1, -s : s + 1]
    m = sub > 1
    if m.sum() < 6:
        return None
    a = np.column_stack([np.ones(m.sum()), dx[m], dy[m], dx[m] ** 2, dy[m] ** 2])
    w = sub[m]
    coef = np.linalg.lstsq(a * w[:, None], np.log(sub[m]) * w, rcond=None)[0]
    if coef[3] >= 0 or coef[4] >= 0:
        return None
    ox, oy = -coef[1] / (2 * coef[3]), -coef[2] / (2 * coef[4])
    if abs(ox) > s or abs(oy) > s:
        return None
    return gx + ox, gy + oy


def refine_frame(image, labels, points_px, method, dilate_px):
    """Labelled dots ``points_px`` (3K, 2) moved to ``method``'s estimate."""
    height, width = image.shape
    img = image.astype(np.float64)
    out = points_px.copy()
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
    for k, (x, y) in enumerate(points_px):
        xi, yi = int(np.rint(x)), int(np.rint(y))
        near = labels[max(yi - 3, 0) : yi + 4, max(xi - 3, 0) : xi + 4]
        near = near[near > 0]
        if near.size == 0:
            continue
        label = np.bincount(near).argmax()
        h = WINDOW_HALF_PX
        x0, x1, y0, y1 = (
            max(xi - h, 0),
            min(xi + h + 1, width),
            max(yi - h, 0),
            min(yi + h + 1, height),
        )
        patch = img[y0:y1, x0:x1]
        mask = (labels[y0:y1, x0:x1] == label).astype(np.uint8)
        if dilate_px:
            mask = cv2.dilate(mask, disk)
        background = float(np.median(patch[mask == 0]))
        w = np.clip(patch - background, 0, None) * mask
        if w.sum() <= 0:
            continue
        rows, cols = np.arange(y0, y1), np.arange(x0, x1)
        cx = (w.sum(axis=0) * cols).sum() / w.sum()
        cy = (w.sum(axis=1) * rows).sum() / w.sum()
        if method == "original-centroid":
            out[k] = cx, cy
        elif method == "original-centroid-u":
            out[k, 0] = cx
        elif method == "gaussian":
            peak = _gaussian_peak(img, background, int(np.rint(cx)), int(np.rint(cy)))
            out[k] = peak if peak is not None else (cx, cy)
        elif method == "axial-peak":
            profile = w.sum(axis=1)
            i = int(np.argmax(profile))
            offset = 0.0
            if 0 < i < len(profile) - 1 and profile[i - 1] > 0 and profile[i + 1] > 0:
                lo, mid, hi = np.log(profile[i - 1 : i + 2])
                curvature = lo - 2 * mid + hi
                offset = 0.5 * (lo - hi) / curvature if curvature < 0 else 0.0
            out[k] = cx, rows[i] + offset
        elif method == "axial-edge":
            profile = w.sum(axis=1)
            half = profile.max() / 2
            i = int(np.argmax(profile >= half))
            edge = rows[i]
            if i > 0:
                edge = rows[i - 1] + (half - profile[i - 1]) / (profile[i] - profile[i - 1])
            out[k] = cx, edge
        else:
            raise ValueError(method)
    return out


def refine_all(images, fiducials, params, method, dilate_px):
    points = np.array([f.points_px for f in fiducials], dtype=np.float64)
    if method == "processed-centroid":
        return points
    out = points.copy()
    for i, f in enumerate(fiducials):
        if f.ok:
            out[i] = refine_frame(
                images[i], component_labels(images[i], params), points[i], method, dilate_px
            )
    return out


def real_capture(blocks: int, dilate_px: int) -> None:
    config = read_calibration_config(PLUS / CONFIG)
    sequence = read_sequence(PLUS / CAPTURE)
    fiducials = detect_sequence(sequence.images, config.phantom, config.segmentation)
    print(
        f"1. real capture {CAPTURE}, {blocks}-block held-out figures; "
        f"'blocks better' = blocks where this beats processed-centroid (2D, PRE3D)"
    )
    print(
        f"   {'localisation':21s} used  2D RMS  PRE3D | held-out 2D  PRE3D | blocks better "
        f"| moved px (median)"
    )
    base = np.array([f.points_px for f in fiducials])
    reference = None
    for method in METHODS:
        points = refine_all(sequence.images, fiducials, config.segmentation, method, dilate_px)
        res = calibrate_nwire(
            sequence,
            config.phantom,
            config.phantom_to_reference,
            fiducials=points,
            options=NWireOptions(cross_validate=blocks),
        )
        c, cv = res.calibration, res.cross_validation
        per = np.array([[b["reprojection2d_rms_mm"], b["pre3d_mean_mm"]] for b in cv["per_block"]])
        if reference is None:
            reference = per
        better = (per < reference).sum(axis=0)
        moved = np.nanmedian(np.linalg.norm(points - base, axis=-1))
        print(
            f"   {method:21s} {c.used:4d}  {c.reprojection.rms_mm:6.3f} {c.pre3d.mean_mm:6.3f} |"
            f"      {cv['reprojection2d_mm']['rms']:6.3f} {cv['pre3d_mm']['mean']:6.3f} |"
            f"  {better[0]:2d}/{blocks}  {better[1]:2d}/{blocks}  | {moved:5.2f}",
            flush=True,
        )


def simulated(frames: int, seed: int, dilate_px: int) -> None:
    print(
        f"\n2. simulated captures ({frames} frames, seed {seed}, 0.1 mm marker noise): "
        "dot error vs truth px, calibration error vs truth mm"
    )
    print(
        f"   {'phantom':8s} {'image':9s} {'localisation':21s} median   p95  offset u,v"
        "  centred   mapped mm"
    )
    for name in ("fcal-2.0", "fcal-3.1"):
        phantom = builtin_phantom(name).definition
        for size, spacing in GEOMETRIES:
            capture = simulate_nwire_capture(
                phantom,
                seed=seed,
                n_frames=frames,
                tracker_noise_mm=0.1,
                image_size_px=size,
                spacing_mm_per_px=spacing,
            )
            g = capture.geometry
            params = segmentation_parameters_from_element(
                device_set_config(capture).find("Segmentation")
            )
            fiducials = detect_sequence(capture.images, phantom, params)
            ok = np.array([f.ok for f in fiducials])
            for method in METHODS:
                points = refine_all(capture.images, fiducials, params, method, dilate_px)
                offset = points[ok] - g.points_px[ok]
                distance = np.linalg.norm(offset, axis=-1)
                res = calibrate_nwire(
                    capture.to_sequence(), phantom, g.phantom_to_reference, fiducials=points
                )
                v = validate_against_truth(res.image_to_probe, g.image_to_probe, size)
                mean = offset.reshape(-1, 2).mean(axis=0)
                centred = np.median(np.linalg.norm(offset - mean, axis=-1))
                print(
                    f"   {name:8s} {size[0]:4d}x{size[1]:<4d} {method:21s}"
                    f" {np.median(distance):6.3f}"
                    f" {np.percentile(distance, 95):6.3f}  {mean[0]:+.2f},{mean[1]:+.2f}"
                    f"     {centred:6.3f}    {v.mapped_mean_mm:6.3f}",
                    flush=True,
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blocks", type=int, default=5)
    parser.add_argument("--dilate", type=int, default=2, help="footprint dilation, px")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    start = time.process_time()
    real_capture(args.blocks, args.dilate)
    simulated(args.frames, args.seed, args.dilate)
    print(f"({time.process_time() - start:.0f} CPU s)")


if __name__ == "__main__":
    main()
