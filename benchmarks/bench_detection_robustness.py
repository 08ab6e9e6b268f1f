"""N-fiducial detection with non-square pixels: before and after estimating the spacing.

For each phantom, image size and pixel spacing (square; one axis 1.2 or 1.44
times the other, either way round), a simulated capture is detected with the
segmentation parameters of its config.xml, whose ApproximateSpacingMmPerPixel
is either the mean of sx and sy or sx alone:

- *before*: PLUS's rule, every mm tolerance converted with the approximate
  spacing on both axes (``detect_sequence(..., estimate_spacing=False)``);
- *after*: uscal's default, the spacing (sx, sy) estimated from a sample of
  frames first, then every check done in mm at that spacing (or at the
  approximate spacing, if that segments more frames: the last lines say which
  spacing each capture kept).

Columns: frames segmented, median distance of the detected dots from the
simulator's exact crossings (px), and the mean mapped-point error of the
default calibration (``calibrate_nwire`` on those dots) against the truth
over the image (``uscal.calib.validation.validate_against_truth``), mm; *exact*
is the same calibration on the simulator's exact dots of the frames detected
after: what the tracker noise and the poses alone leave.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_detection_robustness.py \
        [--frames N] [--seed S] [--phantom fcal-2.0 fcal-3.1 CONFIG.xml]

``--phantom ../shared/data/plus/PlusDeviceSet_iCal_CalibrationOnly_FrameGrabber.xml``
simulates the iCal 1.0 double-N of that config.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter

import numpy as np

from uscal._errors import UscalError
from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.capture_detection import detect_capture, estimate_pixel_spacing
from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
from uscal.calib.validation import validate_against_truth
from uscal.phantoms.builtin import builtin_phantom
from uscal.phantoms.model import PhantomDefinition
from uscal.phantoms.plus_xml import read_phantom_definition
from uscal.simulate.nwire import device_set_config, simulate_nwire_capture

SIZES = {  # image size -> square spacing (mm/px) that holds the phantom
    (320, 240): 0.2,
    (512, 512): 0.1,
    (640, 480): 0.1,
    (1024, 768): 0.0625,
}

ASPECTS = (  # (label, factor on sx, factor on sy)
    ("square", 1.0, 1.0),
    ("sx=1.2sy", 1.2, 1.0),
    ("sy=1.2sx", 1.0, 1.2),
    ("sx=1.44sy", 1.44, 1.0),
    ("sy=1.44sx", 1.0, 1.44),
)


def _truth_error(capture, phantom, fiducials) -> float:
    """Mean mapped-point error (mm) of the default calibration from these dots vs the truth."""
    g = capture.geometry
    try:
        result = calibrate_nwire(
            capture.to_sequence(), phantom, g.phantom_to_reference, fiducials=fiducials
        )
    except UscalError:  # too few frames segmented for a calibration
        return np.nan
    return validate_against_truth(
        result.image_to_probe, g.image_to_probe, g.image_size_px
    ).mapped_mean_mm


def _evaluate(capture, phantom, params, *, estimate: bool):
    """Frames segmented, median dot error (px), mean mapped-point error vs truth (mm), ok,
    and the spacing kept ("estimated", "approximate")."""
    g = capture.geometry
    detection = detect_capture(capture.images, phantom, params, estimate_spacing=estimate)
    fiducials = list(detection.frames)
    ok = np.array([f.ok for f in fiducials])
    found = np.array([f.points_px for f in fiducials])[ok]
    distance = np.linalg.norm(found - g.points_px[ok], axis=-1)
    median = float(np.median(distance)) if ok.any() else np.nan
    truth = _truth_error(capture, phantom, fiducials)
    return int(ok.sum()), median, truth, ok, detection.spacing.kept


def _phantom(name: str) -> PhantomDefinition:
    """A builtin phantom (``fcal-2.0``), or the PhantomDefinition of a PLUS config (``*.xml``)."""
    if name.lower().endswith(".xml"):
        return read_phantom_definition(name)
    return builtin_phantom(name).definition


def _label(name: str, phantom: PhantomDefinition) -> str:
    """The phantom's column: the builtin name, or the config's Description Name and Version."""
    if not name.lower().endswith(".xml"):
        return name
    d = phantom.description
    return f"{d.get('Name', 'config')}-{d.get('Version', '')}".rstrip("-")[:9]


def _cell(value: float, fmt: str) -> str:
    return "-" if not np.isfinite(value) else format(value, fmt)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument(
        "--phantom", nargs="+", default=["fcal-2.0", "fcal-3.1"],
        help="builtin phantoms, or PLUS configs (*.xml) whose PhantomDefinition to simulate",
    )
    args = parser.parse_args()
    print(
        "phantom   image      spacing mm/px    aspect     config  est. spacing     "
        "| segmented  before  after | median px  before  after | vs truth mm  before  after"
        "  exact"
    )
    totals = {"before": [0, 0], "after": [0, 0]}
    worst = {"before": 0.0, "after": 0.0}
    kept: Counter[str] = Counter()  # which spacing the default kept, per capture
    start = time.process_time()
    for name in args.phantom:
        phantom = _phantom(name)
        name = _label(name, phantom)
        for size, base in SIZES.items():
            for label, fx, fy in ASPECTS:
                spacing = (round(base * fx, 6), round(base * fy, 6))
                capture = simulate_nwire_capture(
                    phantom,
                    seed=args.seed,
                    n_frames=args.frames,
                    tracker_noise_mm=0.1,
                    image_size_px=size,
                    spacing_mm_per_px=spacing,
                )
                element = device_set_config(capture).find("Segmentation")
                mean_params = segmentation_parameters_from_element(element)
                configs = [("mean", mean_params)]
                if fx != fy:
                    configs.append(
                        (
                            "sx",
                            dataclasses.replace(
                                mean_params, approximate_spacing_mm_per_pixel=spacing[0]
                            ),
                        )
                    )
                for config, params in configs:
                    est = estimate_pixel_spacing(capture.images, phantom, params)
                    est_text = (
                        f"{est.spacing_mm_per_px[0]:.4f} x {est.spacing_mm_per_px[1]:.4f}"
                        if est.spacing_mm_per_px
                        else "none"
                    )
                    before = _evaluate(capture, phantom, params, estimate=False)
                    after = _evaluate(capture, phantom, params, estimate=True)
                    kept[after[4]] += 1
                    exact_dots = np.where(
                        after[3][:, None, None], capture.geometry.points_px, np.nan
                    )
                    exact = _truth_error(capture, phantom, exact_dots)
                    for key, figures in (("before", before), ("after", after)):
                        totals[key][0] += figures[0]
                        totals[key][1] += args.frames
                        if np.isfinite(figures[2]):
                            worst[key] = max(worst[key], figures[2])
                        else:
                            worst[key] = np.inf
                    print(
                        f"{name:9s} {size[0]:4d}x{size[1]:<4d} {spacing[0]:.4f} x {spacing[1]:.4f}"
                        f"  {label:10s} {config:5s}  {est_text:16s} |"
                        f"    {before[0]:3d}/{args.frames:<3d} {after[0]:3d}/{args.frames:<3d} |"
                        f"       {_cell(before[1], '.2f'):>5}  {_cell(after[1], '.2f'):>5} |"
                        f"         {_cell(before[2], '.3f'):>6} {_cell(after[2], '.3f'):>6}"
                        f" {_cell(exact, '.3f'):>6}",
                        flush=True,
                    )
    for key in ("before", "after"):
        seg, total = totals[key]
        print(
            f"{key:6s}: {seg}/{total} frames segmented ({100 * seg / total:.1f} %), "
            f"worst mean error vs truth {_cell(worst[key], '.3f')} mm ('-' = some capture "
            "had too few frames to calibrate)"
        )
    print(f"after : spacing kept per capture: {dict(kept)}")
    print(
        f"({args.frames} frames per capture, seed {args.seed}, 0.1 mm marker noise; "
        f"{time.process_time() - start:.0f} CPU s)"
    )


if __name__ == "__main__":
    main()
