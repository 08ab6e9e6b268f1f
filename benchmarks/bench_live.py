"""Live calibration throughput: does ``uscal live`` keep up with a PlusServer stream?

A simulated fCal 2.0 capture (640 x 480 px, default 300 frames, seeded) is
streamed by :class:`uscal.trackers.igtl_server.SequenceServer` on the loopback
at 15 fps, 30 fps and as fast as it can send; the live loop of ``uscal live``
(:func:`uscal.calib.nwire.live.run_live`: every message taken off the socket,
pairing, dot detection per frame, a running fit with the 95 % radius every
second or so) runs in the same process. The whole process is pinned to one
core (``os.sched_setaffinity``), server thread included, so the figures are
those of one core shared with the sender.

Per rate it prints

- frames received, processed (detected) and their rate over the stream's
  duration, unpaired and dropped frames (a clean stream must have 0 of each);
- the latency from a frame's arrival to its detection (median, 95th
  percentile, max) and to the running figures that include it;
- the running fits: how many, their mean duration, the frames in the last;
- CPU used / wall time (1.0 = the core is saturated).

"Keeps up" means: every frame processed, none dropped or unpaired, and the
backlog bounded: the detection latency never above 1 s. The running fit runs
in a background thread (the next one starts at least twice a fit's duration
after the last), so detection goes on during a fit.
The final ``uscal nwire``
pipeline on the saved capture runs after the stream and is not timed here
(``benchmarks/bench_nwire.py`` times it).

``--display-png PATH`` also renders the live progress display of the 15 fps
run, as the terminal showed it at the end (docs/live-display.png).

    .venv/bin/python benchmarks/bench_live.py [--frames 300] [--core 0] [--display-png PATH]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def _simulate(n_frames: int, folder: Path):
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.simulate.nwire import simulate_nwire_capture, write_simulated_capture
    from uscal.trackers.io import read_sequence

    capture = simulate_nwire_capture(
        builtin_phantom("fcal-2.0"), seed=5, n_frames=n_frames, frame_rate_hz=30.0
    )
    files = write_simulated_capture(capture, folder)
    return read_sequence(files.capture), files.config


def _run(sequence, config, rate_hz: float | None) -> dict:
    from uscal.calib import read_calibration_config
    from uscal.calib.nwire.live import LiveCalibration, LiveOptions, run_live
    from uscal.trackers.igtl import MessageReceiver, TrackedStream, connect
    from uscal.trackers.igtl_server import SequenceServer, ServeOptions

    server = SequenceServer(sequence, ServeOptions(port=0, rate_hz=rate_hz or 10000.0,
                                                   accept_timeout_s=30.0, linger_s=1.0))
    thread = threading.Thread(target=server.serve_one, daemon=True)
    thread.start()
    session = LiveCalibration(read_calibration_config(config))
    stream = TrackedStream()
    receiver = MessageReceiver(connect("127.0.0.1", server.port))
    fits: list[float] = []
    last = [None]

    def on_update(figures) -> None:
        fit = session.last_fit
        if fit is not None and fit is not last[0]:
            fits.append(fit.duration_s)
            last[0] = fit

    wall0, cpu0 = time.perf_counter(), time.process_time()
    outcome = run_live(receiver, stream, session, LiveOptions(), on_update)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    # processing rate over the stream: first arrival to the last frame's detection
    span = max(np.asarray(session.detection_latency_s)[-1] + stream.last_arrival_s
               - stream.first_arrival_s, 1e-9)
    receiver.close()
    thread.join(10.0)
    server.close()
    counts = stream.counts(receiver.malformed)
    det = np.asarray(session.detection_latency_s)
    fig = np.asarray(session.figures_latency_s)
    return {
        "rate": "max" if rate_hz is None else f"{rate_hz:g}",
        "received": counts.images, "processed": session.received,
        "fps": (session.received - 1) / span,
        "unpaired": counts.unpaired, "dropped": counts.dropped,
        "det_med": np.median(det), "det_p95": np.percentile(det, 95), "det_max": det.max(),
        "fig_med": np.median(fig), "fig_p95": np.percentile(fig, 95),
        "fits": len(fits), "fit_mean": float(np.mean(fits)) if fits else float("nan"),
        "fit_frames": outcome.figures.fit_frames, "cpu": cpu / wall,
        "radius": outcome.figures.radius95_mm, "figures": outcome.figures,
    }


def _display_png(figures, path: Path) -> None:
    """The display text as a terminal would show it: light monospace on dark."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uscal._commands.live import display_lines

    lines = display_lines(figures, where="127.0.0.1:18944")
    width = max(len(line) for line in lines)
    fig = plt.figure(figsize=(0.075 * width + 0.3, 0.2 * len(lines) + 0.3), dpi=150)
    fig.patch.set_facecolor("#1e1e1e")
    fig.text(0.02, 0.5, "\n".join(lines), family="monospace", fontsize=8.5, color="#e6e6e6",
             va="center", ha="left")
    fig.savefig(path, facecolor=fig.get_facecolor())
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--core", type=int, default=0, help="the one core to run on")
    parser.add_argument("--display-png", type=Path, help="render the 15 fps run's display here")
    args = parser.parse_args()
    os.sched_setaffinity(0, {args.core})
    with tempfile.TemporaryDirectory() as scratch:
        sequence, config = _simulate(args.frames, Path(scratch))
        rows = [_run(sequence, config, rate) for rate in (15.0, 30.0, None)]
    print(f"uscal live, {args.frames} frames of 640x480 px (fCal 2.0, simulated), one core "
          f"(#{args.core}), server in the same process")
    print(f"{'stream fps':>10} {'recv':>5} {'proc':>5} {'proc fps':>8} {'unpair':>6} "
          f"{'drop':>4} | {'detect latency ms med/p95/max':>30} | {'figures latency s':>17} | "
          f"{'fits':>4} {'fit s':>6} {'frames':>6} | {'cpu':>4} | {'r95 mm':>6}")
    for r in rows:
        print(f"{r['rate']:>10} {r['received']:5d} {r['processed']:5d} {r['fps']:8.1f} "
              f"{r['unpaired']:6d} {r['dropped']:4d} | {1e3 * r['det_med']:8.1f} / "
              f"{1e3 * r['det_p95']:8.1f} / {1e3 * r['det_max']:8.1f} | {r['fig_med']:7.2f} / "
              f"{r['fig_p95']:7.2f} | {r['fits']:4d} {r['fit_mean']:6.3f} {r['fit_frames']:6d} | "
              f"{r['cpu']:4.2f} | {r['radius']:6.3f}")
    for r in rows[:2]:
        rate = float(r["rate"])
        keeps_up = (
            r["processed"] == r["received"] == args.frames and r["dropped"] == 0
            and r["unpaired"] == 0 and r["det_max"] < 1.0
        )
        print(f"{rate:g} fps: {'keeps up' if keeps_up else 'does NOT keep up'} (every frame "
              f"processed, none dropped or unpaired, detection latency < 1 s)")
    if args.display_png is not None:
        _display_png(rows[0]["figures"], args.display_png)
        print(f"wrote {args.display_png}")


if __name__ == "__main__":
    main()
