"""Landmark placement and the choice of the stylus tip, on simulated touches with a wandering tip.

A divot is a cone: a tip that slides or rolls in it while the shaft swings
does not pivot about one point (``uscal.simulate.stylus.DivotWander``). The
simulated sessions touch every landmark of the phantom for 4 s with a 40 degree
swing, 20 Hz, tracker noise per axis on both markers (orientation noise
noise / 250 mm rad), each touch 0.1 mm (per axis) from its landmark, and the
stylus leaning differently at every divot (``lean_deg``: each divot's axis
that far from the line of sight, towards a random azimuth). The error of a
registration is the largest distance, over the corners of the box around the
phantom's wires and landmarks, between the points mapped by the estimated and
by the true PhantomToReference (``uscal.calib.validation.phantom_to_reference_error``).

Tables:

1. Landmark placement (``--landmark-placement``): the true tip given, so that
   only the placement differs: the touch's pivot point, the tip mean over its
   steadiest 1 s (PLUS averages over its 1 s detection time), or a robust
   (biweight) blend; for several wanders of the tip. The last lines say which
   placement has the lowest error over the rows: that is uscal's default.
2. Choice of the tip by leave-one-landmark-out error: a given tip that is
   right or 0.5 / 1 mm off (random direction), against the touches' own tip,
   for several leans and wanders: how often the refined tip is kept, and the
   error of the registration kept, of the given tip's and of the refined tip's.
3. The issue's targets: with a wandering tip and a given tip 1 mm off, the kept
   registration within 0.3 mm over the phantom; with a correct given tip,
   refinement never kept.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_landmark_placement.py [--seeds 12]
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from uscal._progress import progress
from uscal.calib.stylus._placement import DEFAULT_PLACEMENT, PLACEMENT_METHODS
from uscal.calib.stylus.phantom_registration import (
    PhantomRegistration,
    RegistrationOptions,
    register_phantom,
)
from uscal.calib.validation import phantom_to_reference_error
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.stylus import DivotWander, StylusRecording, simulate_landmark_recording

WANDERS: dict[str, DivotWander | None] = {
    "none (apex)": None,
    "random 0.2 mm": DivotWander(0.2, 0.5, 0.0),
    "random 0.3 mm": DivotWander(0.3, 0.5, 0.0),
    "random 0.3 mm, 1 s": DivotWander(0.3, 1.0, 0.0),
    "tilt-coupled 0.3 mm": DivotWander(0.3, 0.5, 0.7),
    "settling 0.7 mm": DivotWander(0.2, 0.5, 0.0, settle_mm=0.7),
}
"""Tip wanders along the divot wall (RMS mm; OU correlation 0.5 s unless said;
tilt-coupled: 70 % of it follows the shaft's tilt; settling: lands and leaves
0.7 mm up the wall, 0.3 s time constant)."""


def session(
    phantom_name: str,
    seed: int,
    noise_mm: float,
    lean_deg: float,
    wander: DivotWander | None,
    protocol: tuple[float, float] = (4.0, 40.0),
) -> StylusRecording:
    """A simulated session; ``protocol`` = (seconds per touch, swing cone in degrees)."""
    return simulate_landmark_recording(
        builtin_phantom(phantom_name).definition,
        seed=seed,
        lean_deg=lean_deg,
        wander=wander,
        dwell_s=protocol[0],
        swing_deg=protocol[1],
        position_noise_mm=noise_mm,
    )


def given_tip(rec: StylusRecording, offset_mm: float, seed: int) -> np.ndarray:
    direction = np.random.default_rng(10_000 + seed).normal(size=3)
    return rec.tip_mm + offset_mm * direction / np.linalg.norm(direction)


def register(
    rec: StylusRecording, phantom_name: str, tip_mm: np.ndarray, placement: str
) -> PhantomRegistration:
    n = rec.sequence.n_frames
    return register_phantom(
        rec.stylus_to_reference,
        np.ones(n, bool),
        rec.sequence.timestamps_s,
        builtin_phantom(phantom_name).definition,
        tip_mm=tip_mm,
        options=RegistrationOptions(placement=placement),
    )


def error_mm(phantom_name: str, estimate: np.ndarray, rec: StylusRecording) -> float:
    phantom = builtin_phantom(phantom_name).definition
    return phantom_to_reference_error(phantom, estimate, rec.phantom_to_reference)[0]


def stats(values: list[float]) -> str:
    v = np.asarray(values)
    return f"{np.median(v):6.3f} {np.percentile(v, 95):6.3f} {v.max():6.3f}"


def placement_table(seeds: int, lean_deg: float) -> None:
    print(f"\n1. Landmark placement, fCal 2.0, true tip given, lean {lean_deg:g} deg, {seeds} "
          "seeds: error over the phantom, mm (median / p95 / max)")
    print(f"{'noise':>5} {'tip wander':>20} | " + " | ".join(f"{m:^20}" for m in PLACEMENT_METHODS))
    medians: dict[str, list[float]] = {m: [] for m in PLACEMENT_METHODS}
    p95s: dict[str, list[float]] = {m: [] for m in PLACEMENT_METHODS}
    cells = [(noise, name) for noise in (0.1, 0.2) for name in WANDERS]
    for noise, name in progress(cells, desc="placement"):
        row = []
        for method in PLACEMENT_METHODS:
            errs = []
            for seed in range(seeds):
                rec = session("fcal-2.0", seed, noise, lean_deg, WANDERS[name])
                res = register(rec, "fcal-2.0", rec.tip_mm, method)
                given = next(c for c in res.candidates if c.source == "given")
                errs.append(error_mm("fcal-2.0", given.registration.phantom_to_reference, rec))
            medians[method].append(float(np.median(errs)))
            p95s[method].append(float(np.percentile(errs, 95)))
            row.append(stats(errs))
        print(f"{noise:5.2f} {name:>20} | " + " | ".join(row))
    score = {m: float(np.mean(medians[m])) for m in PLACEMENT_METHODS}
    best = min(score, key=score.get)
    print("mean over the rows of the median (p95): " + ", ".join(
        f"{m} {score[m]:.3f} ({np.mean(p95s[m]):.3f})" for m in PLACEMENT_METHODS))
    print(f"lowest: {best}; uscal's default (DEFAULT_PLACEMENT): {DEFAULT_PLACEMENT}"
          + ("" if best == DEFAULT_PLACEMENT else "  <-- the default is NOT the lowest"))


def choice_row(
    phantom_name: str, seeds: int, noise: float, lean: float, wander: DivotWander | None,
    offset: float, protocol: tuple[float, float] = (4.0, 40.0),
) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {"kept": [], "given": [], "refined": [], "gain": [], "chosen": []}
    for seed in range(seeds):
        rec = session(phantom_name, seed, noise, lean, wander, protocol)
        res = register(rec, phantom_name, given_tip(rec, offset, seed), DEFAULT_PLACEMENT)
        by = {c.source: c for c in res.candidates}
        out["kept"].append(error_mm(phantom_name, res.phantom_to_reference, rec))
        out["given"].append(error_mm(phantom_name, by["given"].registration.phantom_to_reference,
                                     rec))
        if "refined" in by:
            out["refined"].append(
                error_mm(phantom_name, by["refined"].registration.phantom_to_reference, rec))
            out["gain"].append(res.decision.loo_improvement)
        out["chosen"].append(float(res.tip_source == "refined"))
    return out


def choice_table(seeds: int) -> None:
    print(f"\n2. Tip choice by leave-one-landmark-out error, fCal 2.0, noise 0.2 mm, "
          f"placement {DEFAULT_PLACEMENT}, {seeds} seeds: error over the phantom, mm")
    print(f"{'lean':>4} {'tip wander':>20} {'given off':>9} | {'refined kept':>12} | "
          f"{'kept: med':>9} {'p95':>6} {'max':>6} | {'given med':>9} | {'refined med':>11} | "
          f"{'LOO gain med':>12}")
    cells = [(lean, name, off) for lean in (0.0, 15.0, 30.0, 45.0)
             for name in ("random 0.2 mm", "tilt-coupled 0.3 mm") for off in (0.0, 0.5, 1.0)]
    null_gains: list[float] = []
    off_gains: list[float] = []
    for lean, name, off in progress(cells, desc="tip choice"):
        r = choice_row("fcal-2.0", seeds, 0.2, lean, WANDERS[name], off)
        if off == 0.0:
            null_gains += r["gain"]
        elif off == 1.0 and lean >= 30.0 and name.startswith("random"):
            off_gains += r["gain"]
        print(f"{lean:4.0f} {name:>20} {off:9.1f} | {int(sum(r['chosen'])):5d} of {seeds:<4d} | "
              f"{stats(r['kept']):>23} | {np.median(r['given']):9.3f} | "
              f"{np.median(r['refined']):11.3f} | {100 * np.median(r['gain']):11.0f}%")
    print(f"correct given tip: largest LOO gain of the refined tip {100 * max(null_gains):.0f}% "
          f"over {len(null_gains)} sessions (the refined tip needs 20%); given 1 mm off, lean "
          f">= 30 deg, random wander: smallest gain {100 * min(off_gains):.0f}% over "
          f"{len(off_gains)} sessions")


def target_table(seeds: int) -> None:
    print(f"\n3. Targets: lean 30 deg, random wander 0.2 mm (0.5 s), placement "
          f"{DEFAULT_PLACEMENT}, {seeds} seeds; touches of 4 s in a 40 deg cone, or 6 s in 50 deg")
    print(f"{'phantom':>8} {'noise':>5} {'touch':>9} | given 1 mm off: kept within 0.3 mm "
          f"{'median':>6} {'max':>6} | correct given tip: refined kept {'kept max':>8}")
    cells = [(p, n, t) for p in ("fcal-2.0", "fcal-3.1") for n in (0.1, 0.2)
             for t in ((4.0, 40.0), (6.0, 50.0))]
    for phantom_name, noise, protocol in progress(cells, desc="targets"):
        wander = WANDERS["random 0.2 mm"]
        off = choice_row(phantom_name, seeds, noise, 30.0, wander, 1.0, protocol)
        ok = choice_row(phantom_name, seeds, noise, 30.0, wander, 0.0, protocol)
        within = int(np.sum(np.asarray(off["kept"]) <= 0.3))
        touch = f"{protocol[0]:g} s {protocol[1]:g}"
        print(f"{phantom_name:>8} {noise:5.2f} {touch:>9} | {within:>15d} of {seeds:<4d} "
              f"{np.median(off['kept']):6.3f} {max(off['kept']):6.3f} | "
              f"{int(sum(ok['chosen'])):>16d} of {seeds:<4d} {max(ok['kept']):8.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=12, help="sessions per cell")
    parser.add_argument("--lean", type=float, default=30.0, help="lean of table 1, degrees")
    parser.add_argument("--tables", default="123", help="which tables to print (e.g. 13)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    start = time.perf_counter()
    if "1" in args.tables:
        placement_table(args.seeds, args.lean)
    if "2" in args.tables:
        choice_table(args.seeds)
    if "3" in args.tables:
        target_table(args.seeds)
    print(f"\n({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
