"""Write simulated stylus recordings: a pivot calibration and a landmark-touch session.

    python examples/stylus_recordings.py -o DIR [--truth truth.json] [--phantom fcal-2.0]
        [--seed 0] [--noise-mm 0.2] [--wrong-touch 3] [--lean-deg 30] [--wander-mm 0.2]
        [--rotation-defect 5e-4]

Writes DIR/pivot.igs.mha (the tip resting in a divot, the shaft swinging in a
40 degree cone for 20 s), DIR/landmarks.igs.mha (every landmark of the phantom
touched in a random order, 4 s each, optionally one touch in the wrong divot)
and DIR/stylus_truth.json (the true tip, PhantomToReference and touches).
With --truth (the truth.json of ``uscal simulate nwire``) the landmark session
uses that capture's PhantomToReference, so that ``uscal register-phantom``
followed by ``uscal nwire`` runs the whole workflow on simulated data.
--lean-deg leans the stylus differently at every divot, --wander-mm lets the
tip wander along the divot's conical wall (RMS, mm; in both recordings), and
--rotation-defect writes the tracker matrices orthonormal only to about that
much, as real trackers do.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from uscal._files import write_json
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.stylus import (
    DivotWander,
    simulate_landmark_recording,
    simulate_pivot_recording,
)
from uscal.trackers.io import write_sequence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    parser.add_argument("--truth", type=Path, help="truth.json of uscal simulate nwire")
    parser.add_argument("--phantom", default="fcal-2.0", help="fcal-2.0 (default) or fcal-3.1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise-mm", type=float, default=0.2, help="tracker noise per axis")
    parser.add_argument("--wrong-touch", type=int, help="index of a touch in the wrong divot")
    parser.add_argument("--lean-deg", type=float, default=0.0, help="stylus lean per divot")
    parser.add_argument("--wander-mm", type=float, default=0.0, help="tip wander in the divots")
    parser.add_argument("--rotation-defect", type=float, default=0.0, help="e.g. 5e-4")
    args = parser.parse_args()

    phantom = builtin_phantom(args.phantom).definition
    phantom_to_reference = None
    if args.truth is not None:
        phantom_to_reference = np.array(json.loads(args.truth.read_text())["PhantomToReference"])
    wander = DivotWander(args.wander_mm) if args.wander_mm > 0 else None
    pivot = simulate_pivot_recording(
        position_noise_mm=args.noise_mm,
        wander=wander,
        rotation_defect=args.rotation_defect,
        seed=args.seed,
    )
    landmarks = simulate_landmark_recording(
        phantom,
        phantom_to_reference=phantom_to_reference,
        position_noise_mm=args.noise_mm,
        wrong_touch=args.wrong_touch,
        lean_deg=args.lean_deg,
        wander=wander,
        rotation_defect=args.rotation_defect,
        seed=args.seed + 1,
    )
    args.output.mkdir(parents=True, exist_ok=True)
    write_sequence(pivot.sequence, args.output / "pivot.igs.mha")
    write_sequence(landmarks.sequence, args.output / "landmarks.igs.mha")
    write_json(
        args.output / "stylus_truth.json",
        {"pivot": pivot.truth_dict(), "landmarks": landmarks.truth_dict()},
    )
    print(f"wrote {args.output}/pivot.igs.mha, landmarks.igs.mha, stylus_truth.json")


if __name__ == "__main__":
    main()
