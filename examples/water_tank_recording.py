"""Write a simulated water-tank recording with a known tracker lag (for ``uscal temporal``).

    python examples/water_tank_recording.py -o DIR [--lag 0.12] [--seed 0]
        [--motion freehand|periodic|drift] [--duration 20] [--video-rate 15]

Writes DIR/video.igs.mha (video-only: the tank bottom as a bright line that
follows the probe's up-and-down motion), DIR/tracker.igs.mha (tracker-only:
ProbeToTracker and ReferenceToTracker, timestamps late by --lag),
DIR/combined.igs.mha (one capture, paired with that lag uncorrected) and
DIR/lag_truth.json (the true lag). ``--motion periodic`` and ``drift`` make
recordings that ``uscal temporal`` must refuse.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uscal._files import write_json
from uscal.simulate.water_tank import MOTIONS, simulate_line_recording
from uscal.trackers.io import write_sequence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    parser.add_argument("--lag", type=float, default=0.12, help="true tracker lag, s")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--motion", choices=MOTIONS, default="freehand")
    parser.add_argument("--duration", type=float, default=20.0, help="video length, s")
    parser.add_argument("--video-rate", type=float, default=15.0, help="frames per second")
    args = parser.parse_args()

    rec = simulate_line_recording(
        tracker_lag_s=args.lag, duration_s=args.duration, video_rate_hz=args.video_rate,
        motion=args.motion, seed=args.seed,
    )
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    write_sequence(rec.video, out / "video.igs.mha")
    write_sequence(rec.tracker, out / "tracker.igs.mha")
    write_sequence(rec.combined(), out / "combined.igs.mha")
    write_json(out / "lag_truth.json", {"tracker_lag_s": rec.tracker_lag_s, "motion": args.motion,
                                        "seed": args.seed})
    print(f"wrote {out}/video.igs.mha, tracker.igs.mha, combined.igs.mha, lag_truth.json")


if __name__ == "__main__":
    main()
