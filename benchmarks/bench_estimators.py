"""Which N-wire estimator is ``uscal nwire``'s default: truth on simulations, held-out on real data.

Every estimator of ImageToProbe (rotation, translation, sx, sy) is compared on

A. simulated captures with known truth (:func:`uscal.simulate.nwire.simulate_nwire_capture`:
   rendered B-mode frames, uscal's own detection, marker noise on both tools):
   a grid of image sizes and pixel spacings (square and anisotropic), linear
   probes and convex (curvilinear) fans, marker noise 0.1-0.2 mm and 80-150
   frames. The figure is the mean error of mapped image points against the
   truth over a 9 x 9 grid of pixel centres (one number per simulation), the
   only true accuracy;
B. the shared real PLUS capture (fCal 2.0, 190 frames) with its config:
   2D reprojection and PRE3D held out by K-fold cross-validation over
   contiguous time blocks (random folds leak: neighbouring frames share pose
   errors), next to PLUS's linear calibration (``--method linear`` reproduces
   it). In-sample figures are printed for reference only.

Every simulated capture is calibrated twice: with its exact PhantomToReference
and with one off by the config's stated error (0.66 mm; the estimators of
REGISTRATION_ESTIMATORS, all of them with ``--full``). The phantom correction
of the default fit is compared off / on (always) / auto (kept only when it
predicts held-out blocks better; on the real capture its held-out figures are
nested: the decision is made again inside each training fold).

The default is then derived from the printed numbers (see :func:`choose` and
:func:`choose_phantom_correction`): the estimators whose simulated truth error
is not distinguishable from the best one's (paired bootstrap over the
simulations) are kept; among them the one that is no worse than PLUS's linear
fit on both held-out figures, else the one nearest to it. The phantom
correction ``auto`` (or ``on``) is the default only if its truth error is not
distinguishably worse than ``off`` on both simulation families and its real
held-out 2D and PRE3D are both no worse than linear. The run says whether
that is the library's default.

    .venv/bin/python benchmarks/bench_estimators.py [--quick | --full] [--blocks 5]
        [--shared DIR]

``--quick`` (1 simulation per setting, about 3 min), default (3, about 8 min),
``--full`` (6 per setting, every estimator with the wrong registration). Exit code 1
when the library's default (noise model or phantom correction) is not what this
run's evidence chooses; the per-simulation target of the default (mean error
<= 0.04 mm) is reported with the simulations where it is missed.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uscal._progress import progress
from uscal.calib.nwire.calibrate import (
    DEFAULT_NOISE_MODEL,
    DEFAULT_PHANTOM_CORRECTION,
    calibrate_nwire,
)
from uscal.calib.nwire.capture_detection import detect_sequence
from uscal.calib.nwire.config import read_calibration_config
from uscal.calib.nwire.metrics import mapped_point_errors
from uscal.calib.nwire.nonlinear import split_image_to_probe
from uscal.calib.nwire.options import NWireOptions
from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.nwire import (
    perturbed_phantom_to_reference,
    segmentation_attributes,
    simulate_nwire_capture,
)
from uscal.trackers.io import read_sequence

REPO = Path(__file__).resolve().parents[1]
CAPTURE = "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"
CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"

ESTIMATORS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("linear", "PLUS affine fit (--method linear)", dict(method="linear")),
    ("besl", "Besl/Horn, seed thesis (--method besl)", dict(method="besl")),
    ("independent", "all-wire LS (old default)", dict(noise_model="independent",
                                                      refine_phantom="off")),
    ("frame", "GLS, per-frame in-plane shift", dict(noise_model="frame", refine_phantom="off")),
    ("pose", "GLS, per-frame 3D translation", dict(noise_model="pose", refine_phantom="off")),
    ("rigid", "GLS, per-frame rigid motion", dict(noise_model="rigid", refine_phantom="off")),
    ("rigid+phantom", "rigid, --phantom-correction on (always)",
     dict(noise_model="rigid", refine_phantom="on")),
    ("rigid+auto", "rigid, --phantom-correction auto (kept when it predicts held-out blocks)",
     dict(noise_model="rigid", refine_phantom="auto")),
)
"""(key, description, calibrate_nwire options) of every estimator compared."""

PHANTOM_MODES = {"off": "rigid", "on": "rigid+phantom", "auto": "rigid+auto"}
"""``refine_phantom`` mode of the default noise model -> its row in ESTIMATORS."""

NOISE_CANDIDATES = ("linear", "besl", "independent", "frame", "pose", "rigid")
"""The 8-parameter estimators (no phantom correction) among which the noise model is chosen."""

REGISTRATION_ESTIMATORS = ("linear", "rigid", "rigid+phantom", "rigid+auto")
"""Estimators also run with the stated PhantomToReference off by the config's error
(all of them with ``--full``)."""

Setting = tuple[str, tuple[int, int], tuple[float, float], tuple[float, float] | None]

SETTINGS: tuple[Setting, ...] = (
    ("640x480", (640, 480), (0.10, 0.093), None),
    ("820x616", (820, 616), (0.08, 0.075), None),
    ("1024x768", (1024, 768), (0.06, 0.055), None),
    ("512x512 an", (512, 512), (0.12, 0.10), None),
    ("480x360 an", (480, 360), (0.16, 0.12), None),
    ("convex R40", (800, 600), (0.12, 0.11), (40.0, 70.0)),
    ("convex R50", (640, 480), (0.15, 0.14), (50.0, 60.0)),
)
"""(label, image size px, true spacing mm/px, convex fan (radius mm, angle deg) or None);
"an": anisotropic pixels (sx / sy = 1.2, 1.33)."""

CONDITIONS: tuple[tuple[float, int], ...] = (
    (0.15, 100), (0.2, 80), (0.1, 150), (0.2, 150), (0.1, 80), (0.15, 120),
)
"""(marker noise mm, frames) of the simulations: the k-th of setting i takes
``CONDITIONS[(i + k) % 6]``, so that every run covers the range of noise and frames."""

FLOOR = "no tracker noise"
"""Reference row (not a candidate): the library default fitted on the noise-free tracker
poses of the same captures, the part of the error that comes from the dots alone; the rest
is the tracker's marker noise, which every frame carries once and which averages out only
as 1 / sqrt(frames)."""

STATED_ERROR_MM = 0.66
"""The shared config's PhantomToReference Error (0.660751 mm), as the simulations state it."""

TARGET_MM = 0.04
"""Target of the default: mean mapped-point error per simulation (issue "Field robustness")."""


@dataclass
class SimRun:
    """One simulated capture and the truth error of every estimator on it."""

    setting: str
    noise_mm: float
    frames: int
    segmented: int
    errors_mm: dict[str, float] = field(default_factory=dict)
    registration_errors_mm: dict[str, float] = field(default_factory=dict)
    floor_mm: float = float("nan")
    auto_kept: dict[str, str] = field(default_factory=dict)  # family -> fit auto kept
    correction_mm: dict[str, float] = field(default_factory=dict)  # family -> size it estimated
    auto_reason: dict[str, str] = field(default_factory=dict)


def _calibrate(sequence, phantom, ph2r, fiducials, options) -> Any | None:
    from uscal._errors import DegenerateDataError

    try:
        return calibrate_nwire(sequence, phantom, ph2r, NWireOptions(**options),
                               fiducials=fiducials)
    except DegenerateDataError:  # e.g. the phantom correction refused as ill-conditioned
        return None


def _noise_free(capture) -> Any:
    """The capture's sequence with the true (noise-free) tracker poses at acquisition time."""
    g = capture.geometry
    seq = capture.to_sequence()
    seq.transforms["ProbeToTracker"] = g.probe_to_tracker_true.copy()
    seq.transforms["ReferenceToTracker"] = np.repeat(g.reference_to_tracker[None], g.n_frames, 0)
    return seq


def simulate_one(
    setting_index: int, seed: int, registration_error_mm: float | None, every: bool = False
) -> SimRun:
    """Simulate, detect once, and calibrate with every estimator (truth error of each)."""
    label, size, spacing, fan = SETTINGS[setting_index]
    noise, frames = CONDITIONS[(setting_index + seed) % len(CONDITIONS)]
    phantom = builtin_phantom("fcal-2.0").definition
    fan_options = {} if fan is None else dict(fan_radius_mm=fan[0], fan_angle_deg=fan[1])
    capture = simulate_nwire_capture(
        phantom, seed=1000 + 100 * setting_index + seed, n_frames=frames, image_size_px=size,
        spacing_mm_per_px=spacing, tracker_noise_mm=noise, **fan_options,
    )
    g = capture.geometry
    params = segmentation_parameters_from_element(
        ET.Element("Segmentation", segmentation_attributes(spacing, size))
    )
    sequence = capture.to_sequence()
    fiducials = detect_sequence(sequence.images, phantom, params)
    run = SimRun(label, noise, frames, int(sum(f.ok for f in fiducials)))
    wrong = None
    if registration_error_mm:
        wrong = perturbed_phantom_to_reference(g, error_mm=registration_error_mm, seed=seed)
    for key, _, options in ESTIMATORS:
        for family, ph2r, out in (("exact", g.phantom_to_reference, run.errors_mm),
                                  ("off", wrong, run.registration_errors_mm)):
            if ph2r is None or (family == "off" and not every
                                and key not in REGISTRATION_ESTIMATORS):
                continue
            stated = {} if key != "rigid+auto" else dict(
                phantom_to_reference_error_mm=registration_error_mm or STATED_ERROR_MM)
            res = _calibrate(sequence, phantom, ph2r, fiducials, {**options, **stated})
            out[key] = (np.nan if res is None else
                        mapped_point_errors(res.image_to_probe, g.image_to_probe, size)["mean_mm"])
            if key == "rigid+auto" and res is not None:
                decision = res.refinement["phantom_correction"]
                run.auto_kept[family] = decision["kept"]
                run.auto_reason[family] = decision["reason"]
                corrected = decision.get("candidates", {}).get("corrected", {})
                run.correction_mm[family] = corrected.get("correction_rms_mm", np.nan)
    res = _calibrate(_noise_free(capture), phantom, g.phantom_to_reference, fiducials,
                     dict(noise_model=DEFAULT_NOISE_MODEL))
    if res is not None:
        run.floor_mm = mapped_point_errors(res.image_to_probe, g.image_to_probe, size)["mean_mm"]
    return run


def simulations(
    per_setting: int, registration_error_mm: float | None, every: bool = False
) -> list[SimRun]:
    jobs = [(i, k) for i in range(len(SETTINGS)) for k in range(per_setting)]
    return [simulate_one(s, k, registration_error_mm, every)
            for s, k in progress(jobs, total=len(jobs), desc="simulations")]


def print_truth_table(runs: list[SimRun]) -> None:
    labels = [s[0] for s in SETTINGS]
    print(f"A. truth: mean mapped-point error per simulation (mm, 9 x 9 grid), mean over the "
          f"simulations of each setting; {len(runs)} rendered fCal 2.0 captures, uscal detection, "
          "marker noise 0.1-0.2 mm, 80-150 frames")
    head = (f"{'estimator':18s} | " + " ".join(f"{x:>10s}" for x in labels)
            + f" | {'mean':>6s} {'median':>6s} {'p90':>6s} {'max':>6s} {'<=0.04':>6s}")
    print(head)
    print("-" * len(head))
    for key, _, _ in ESTIMATORS:
        per = [np.nanmean([r.errors_mm[key] for r in runs if r.setting == x]) for x in labels]
        a = np.array([r.errors_mm[key] for r in runs])
        ok = np.isfinite(a)
        print(f"{key:18s} | " + " ".join(f"{x:10.3f}" for x in per)
              + f" | {np.nanmean(a):6.3f} {np.nanmedian(a):6.3f} {np.nanpercentile(a, 90):6.3f} "
              f"{np.nanmax(a):6.3f} {np.mean(a[ok] <= TARGET_MM):6.0%}"
              + ("" if ok.all() else f"  ({int((~ok).sum())} refused)"))
    floor = np.array([r.floor_mm for r in runs])
    per = [np.nanmean([r.floor_mm for r in runs if r.setting == x]) for x in labels]
    print(f"{'(' + FLOOR + ')':18s} | " + " ".join(f"{x:10.3f}" for x in per)
          + f" | {np.nanmean(floor):6.3f} {np.nanmedian(floor):6.3f} "
          f"{np.nanpercentile(floor, 90):6.3f} {np.nanmax(floor):6.3f}")
    print("estimators: " + "; ".join(f"{k} = {d}" for k, d, _ in ESTIMATORS)
          + f"; ({FLOOR}) = {DEFAULT_NOISE_MODEL} on the true tracker poses (reference only)")
    segmented = np.array([r.segmented / r.frames for r in runs])
    print(f"frames segmented: {segmented.mean():.1%} on average, lowest {segmented.min():.1%}")
    if runs and runs[0].registration_errors_mm:
        print("\nwith a PhantomToReference off by the config's stated error (same captures): "
              "mean (max) mapped-point error, mm")
        print("  " + "; ".join(
            f"{k} {np.nanmean([r.registration_errors_mm[k] for r in runs]):.3f} "
            f"({np.nanmax([r.registration_errors_mm[k] for r in runs]):.3f})"
            for k, _, _ in ESTIMATORS if k in runs[0].registration_errors_mm))
    for family, what in (("exact", "exact PhantomToReference"), ("off", "PhantomToReference off")):
        kept = [r.auto_kept[family] for r in runs if family in r.auto_kept]
        size = np.array([r.correction_mm.get(family, np.nan) for r in runs])
        if kept:
            print(f"rigid+auto kept the correction in {kept.count('corrected')} of {len(kept)} "
                  f"simulations with the {what}; the correction it estimated moves the wires "
                  f"by {np.nanmedian(size):.2f} mm RMS (median), {np.nanmax(size):.2f} max")
        expected = "uncorrected" if family == "exact" else "corrected"
        for r in runs:
            if r.auto_kept.get(family, expected) != expected:
                print(f"  {r.setting} {r.noise_mm:g} mm {r.frames} fr: kept the "
                      f"{r.auto_kept[family]} fit: {r.auto_reason[family]}")


def default_distribution(runs: list[SimRun], key: str) -> None:
    """Distribution of one estimator's truth error and where it exceeds the target."""
    a = np.array([r.errors_mm[key] for r in runs])
    q = np.nanpercentile(a, [10, 25, 50, 75, 90])
    print(f"\ntruth error of {key} over the {len(a)} simulations (mm): p10 {q[0]:.3f}, p25 "
          f"{q[1]:.3f}, median {q[2]:.3f}, p75 {q[3]:.3f}, p90 {q[4]:.3f}, max {np.nanmax(a):.3f}; "
          f"target <= {TARGET_MM} mm met in {int(np.sum(a <= TARGET_MM))} of {len(a)}"
          + ("" if np.all(a <= TARGET_MM) else ", MISSED in the others"))
    over = [r for r in runs if not r.errors_mm[key] <= TARGET_MM]
    if over:
        print("  exceeded: " + "; ".join(
            f"{r.setting} {r.noise_mm:g} mm {r.frames} fr: {r.errors_mm[key]:.4f}" for r in over))
    for noise, frames in sorted({(r.noise_mm, r.frames) for r in runs}):
        sel = [r for r in runs if (r.noise_mm, r.frames) == (noise, frames)]
        err = np.array([r.errors_mm[key] for r in sel])
        floor = np.array([r.floor_mm for r in sel])
        print(f"  marker noise {noise:g} mm, {frames} frames: mean {np.nanmean(err):.3f}, max "
              f"{np.nanmax(err):.3f} mm ({len(sel)} simulations; {FLOOR}: {np.nanmean(floor):.3f})")


def tilt_about_v_deg(image_to_probe: np.ndarray) -> float:
    """Angle of the image plane's normal from the probe's z axis about the image v axis (deg)."""
    rot, _, _ = split_image_to_probe(image_to_probe)
    z = rot.T @ np.array([0.0, 0.0, 1.0])
    return float(np.degrees(np.arctan2(z[0], z[2])))


def real_capture(plus: Path, blocks: int) -> dict[str, dict[str, float]]:
    """In-sample and block cross-validated figures of every estimator on the shared capture."""
    config = read_calibration_config(plus / CONFIG)
    sequence = read_sequence(plus / CAPTURE)
    fiducials = detect_sequence(sequence.images, config.phantom, config.segmentation)
    rows: dict[str, dict[str, float]] = {}
    for key, _, options in progress(ESTIMATORS, total=len(ESTIMATORS), desc="real capture"):
        t = time.perf_counter()
        stated = {} if key != "rigid+auto" else dict(
            phantom_to_reference_error_mm=config.phantom_to_reference_error_mm)
        res = calibrate_nwire(sequence, config.phantom, config.phantom_to_reference,
                              NWireOptions(cross_validate=blocks, **options, **stated),
                              fiducials=fiducials)
        c, cv = res.calibration, res.cross_validation
        rows[key] = {
            "used": c.used, "2d_mm": c.reprojection.rms_mm, "2d_px": c.reprojection.rms_px,
            "pre3d": c.pre3d.mean_mm, "cv_2d_mm": cv["reprojection2d_mm"]["rms"],
            "cv_2d_px": cv["reprojection2d_px"]["rms"], "cv_pre3d": cv["pre3d_mm"]["mean"],
            "tilt": tilt_about_v_deg(res.fitted_image_to_probe),
            "time_s": time.perf_counter() - t,
        }
        if key == "rigid+auto":
            decision = res.refinement["phantom_correction"]
            folds = [b.get("phantom_correction") for b in cv["per_block"]]
            print(f"\nrigid+auto on all frames: kept the {decision['kept']} fit: "
                  f"{decision['reason']}; held out (nested: decided again in each training "
                  f"fold) the correction was kept in {folds.count('corrected')} of "
                  f"{len(folds)} folds")
    print(f"\nB. real capture {CAPTURE} ({sequence.n_frames} frames), {blocks}-block contiguous "
          "cross-validation (held out); in-sample figures for reference only")
    head = (f"{'estimator':14s} {'used':>4s} | {'2D mm':>6s} {'px':>5s} {'PRE3D':>6s} | "
            f"{'CV 2D':>6s} {'px':>5s} {'CV 3D':>6s} | {'vs linear 2D / 3D':>17s} | "
            f"{'tilt v':>6s} {'s':>5s}")
    print(head)
    print("-" * len(head))
    lin = rows["linear"]
    for key, r in rows.items():
        d2, d3 = r["cv_2d_mm"] - lin["cv_2d_mm"], r["cv_pre3d"] - lin["cv_pre3d"]
        print(f"{key:14s} {r['used']:4d} | {r['2d_mm']:6.3f} {r['2d_px']:5.2f} {r['pre3d']:6.3f} | "
              f"{r['cv_2d_mm']:6.3f} {r['cv_2d_px']:5.2f} {r['cv_pre3d']:6.3f} | "
              f"{d2:+8.3f} {d3:+8.3f} | {r['tilt']:6.2f} {r['time_s']:5.1f}")
    print("PLUS's own linear calibration of this capture: PRE3D 0.479 +- 0.227 mm, 2D 6.3 px "
          "(in sample); uscal's linear reproduces it (row 'linear')")
    return rows


def _paired_ci(diff: np.ndarray, rng: np.random.Generator, n: int = 4000) -> tuple[float, float]:
    """95% percentile-bootstrap interval of the mean of paired differences."""
    idx = rng.integers(0, len(diff), (n, len(diff)))
    means = diff[idx].mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def choose(runs: list[SimRun], real: dict[str, dict[str, float]]) -> str:
    """The default estimator, derived from the figures above (printed with the reasons).

    1. Truth first: the estimator with the lowest mean truth error, and every
       estimator whose paired difference from it (same simulations) has a 95%
       bootstrap interval that includes 0 (not distinguishable).
    2. Among those, held-out on the real capture: no worse than the linear
       fit on both 2D and PRE3D if any is; else the smallest relative excess
       over linear (worst of the two figures). Ties: lower truth error.
    """
    rng = np.random.default_rng(0)
    truth = {k: np.array([r.errors_mm[k] for r in runs]) for k in NOISE_CANDIDATES}
    ok = np.all([np.isfinite(v) for v in truth.values()], axis=0)
    means = {k: float(v[ok].mean()) for k, v in truth.items()}
    best = min(means, key=means.get)
    print(f"\nC. choice. Truth (paired over {int(ok.sum())} simulations): best mean error {best} "
          f"{means[best]:.4f} mm")
    tied = []
    for key in means:
        lo, hi = (0.0, 0.0) if key == best else _paired_ci(truth[key][ok] - truth[best][ok], rng)
        same = lo <= 0.0 <= hi
        tied += [key] if same else []
        if key != best:
            print(f"  {key:14s} mean {means[key]:.4f} mm, minus {best}: 95% interval "
                  f"[{lo:+.4f}, {hi:+.4f}] -> {'not distinguishable' if same else 'worse'}")
    lin = real["linear"]

    def excess(key: str) -> float:
        r = real[key]
        return max(r["cv_2d_mm"] / lin["cv_2d_mm"] - 1.0, r["cv_pre3d"] / lin["cv_pre3d"] - 1.0)

    chosen = min(tied, key=lambda k: (excess(k) > 0.0, max(excess(k), 0.0), means[k]))
    r = real[chosen]
    both = excess(chosen) <= 0.0
    print(f"  kept on truth: {', '.join(tied)}")
    print(f"default: {chosen}: truth {means[chosen]:.4f} mm (linear {means['linear']:.4f}, old "
          f"default {means['independent']:.4f}); held out 2D {r['cv_2d_mm']:.3f} vs linear "
          f"{lin['cv_2d_mm']:.3f} mm, PRE3D {r['cv_pre3d']:.3f} vs {lin['cv_pre3d']:.3f} mm: "
          + ("no worse than linear on both" if both else
             f"NOT no worse than linear on both (worst excess {excess(chosen):+.1%})"))
    passing = [k for k in NOISE_CANDIDATES if excess(k) <= 0.0 and k != "linear"]
    print("  estimators no worse than linear on both held-out figures: "
          + (", ".join(f"{k} (truth {means[k]:.3f} mm)" for k in passing) or "none"))
    library = DEFAULT_NOISE_MODEL
    print(f"library default (uscal nwire): noise model {library!r} -> "
          + ("matches" if chosen == library else "DIFFERS from this run's choice"))
    return chosen


def choose_phantom_correction(runs: list[SimRun], real: dict[str, dict[str, float]]) -> str:
    """The default ``refine_phantom`` mode of the default fit, derived from the figures above.

    ``auto`` or ``on`` is the default only when, against ``off`` (the same noise
    model without the correction), its truth error is not distinguishably worse
    (the 95% paired-bootstrap interval of the difference includes or lies below 0)
    on the simulations with the exact PhantomToReference and on those with it off
    by the stated error, and its held-out 2D and PRE3D on the real capture (nested
    for ``auto``) are both no worse than PLUS's linear fit. ``auto`` is tried first
    (it reduces to ``off`` when the correction does not predict); else ``off``.
    """
    rng = np.random.default_rng(1)
    lin, base = real["linear"], PHANTOM_MODES["off"]
    print(f"\nD. phantom correction of the default fit ({base}): off / on / auto")
    chosen = "off"
    for mode in ("auto", "on"):
        key, reasons = PHANTOM_MODES[mode], []
        for family, what in (("errors_mm", "exact"), ("registration_errors_mm", "off")):
            a = np.array([getattr(r, family).get(key, np.nan) for r in runs])
            b = np.array([getattr(r, family).get(base, np.nan) for r in runs])
            ok = np.isfinite(a) & np.isfinite(b)
            if not ok.any():
                reasons.append(f"no simulations with the PhantomToReference {what}")
                continue
            lo, hi = _paired_ci(a[ok] - b[ok], rng)
            worse = lo > 0.0
            print(f"  {mode:4s} truth, PhantomToReference {what:5s}: mean {a[ok].mean():.4f} mm "
                  f"vs off {b[ok].mean():.4f}, difference 95% interval [{lo:+.4f}, {hi:+.4f}]"
                  f" -> {'WORSE' if worse else 'no worse'}")
            reasons += [f"truth worse with the PhantomToReference {what}"] if worse else []
        r = real[key]
        for fig, name in (("cv_2d_mm", "2D"), ("cv_pre3d", "PRE3D")):
            if r[fig] > lin[fig]:
                reasons.append(f"held-out {name} {r[fig]:.3f} > linear {lin[fig]:.3f} mm")
        print(f"  {mode:4s} real held out 2D {r['cv_2d_mm']:.3f} / PRE3D {r['cv_pre3d']:.3f} mm "
              f"(linear {lin['cv_2d_mm']:.3f} / {lin['cv_pre3d']:.3f}); off "
              f"{real[base]['cv_2d_mm']:.3f} / {real[base]['cv_pre3d']:.3f} -> "
              + ("; ".join(reasons) if reasons else "meets every condition"))
        if not reasons:
            chosen = mode
            break
    library = DEFAULT_PHANTOM_CORRECTION
    print(f"default phantom correction: {chosen}; library default (uscal nwire): {library!r} -> "
          + ("matches" if chosen == library else "DIFFERS from this run's choice"))
    return chosen


PLUS_DIR = Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared")) / "data" / "plus"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="1 simulation per setting")
    size.add_argument("--full", action="store_true",
                      help="6 simulations per setting, with the registration-error column")
    parser.add_argument("--blocks", type=int, default=5, help="cross-validation blocks (K)")
    parser.add_argument("--shared", type=Path, help="the shared data folder (default ../shared)")
    args = parser.parse_args()
    logging.getLogger("uscal").setLevel(logging.ERROR)  # the affine fit's shear warnings
    plus = PLUS_DIR if args.shared is None else args.shared / "data" / "plus"
    per_setting = 1 if args.quick else 6 if args.full else 3
    reg = float(read_calibration_config(plus / CONFIG).phantom_to_reference_error_mm or 0.66)
    start = time.perf_counter()
    runs = simulations(per_setting, reg, every=args.full)
    print_truth_table(runs)
    real = real_capture(plus, args.blocks)
    chosen = choose(runs, real)
    correction = choose_phantom_correction(runs, real)
    for key in dict.fromkeys((DEFAULT_NOISE_MODEL, chosen)):
        default_distribution(runs, key)
    print(f"({time.perf_counter() - start:.0f} s)")
    agree = chosen == DEFAULT_NOISE_MODEL and correction == DEFAULT_PHANTOM_CORRECTION
    return 0 if agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
