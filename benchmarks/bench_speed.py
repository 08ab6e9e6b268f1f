"""``uscal nwire`` end to end against the hardware's floor, in ratios measured in one run.

Run: ``.venv/bin/python benchmarks/bench_speed.py [--repeats 3] [--sim-frames 400]``

The floor is ``$USCAL_SHARED/tools/floor_detect.py`` (independent of uscal, used as
given): reading and inflating the shared capture's pixels with zlib and numpy, and
PLUS's image pipeline in OpenCV on one thread (four directional line top-hats, a disk
opening, threshold, connected components) over its 190 frames. It prints its read and
detection times; the floor is their sum.

Prints, every figure from this run (absolute times differ 2-3x between machines of a
kind; the ratios are the result):

1. Start-up: wall of ``python -c pass``, ``python -c "import numpy"``, ``import numpy,
   scipy, cv2``, ``uscal --help``, ``uscal info CAPTURE``; ``uscal --help`` / ``import numpy``
   (target <= 1.5).
2. End to end: ``uscal nwire CAPTURE --config XML -o out.json`` with ``--jobs 1`` and
   ``--jobs 2``, best of ``--repeats`` warm runs interleaved with the floor; the ratio to the
   floor (target on 2 cores <= 0.75, moonshot 0.5), and whether the result files are
   byte-identical.
3. Detection per frame on one core (``detect_capture(n_jobs=1)`` in-process, best of the
   repeats) against the floor's PLUS-pipeline frame time (target <= 0.5); the stages of
   one in-process run (read + detect while reading, solve, uncertainty, JSON).
4. Memory: peak RSS of ``uscal nwire`` (``--jobs 2``; with ``--low-memory``; with
   ``--report``, which keeps the frames to draw them) above the libraries' baseline (a
   process that imported numpy, scipy and cv2), against the decoded pixel bytes (target
   <= 1.2); also above numpy and cv2 alone (the run imports no scipy).
5. Scaling on a simulated capture (``uscal simulate nwire --frames N``): detection wall
   time on the first 100, 200 and N frames with 1, 2 and 4 workers (4 workers on a 2-core
   machine are oversubscribed: they show the overhead, not a gain), and ``uscal nwire`` end
   to end on the N frames with 1, 2 and 4 workers.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared"))
PLUS = SHARED / "data" / "plus"
CAPTURE = PLUS / "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"
CONFIG = PLUS / "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"
FLOOR = SHARED / "tools" / "floor_detect.py"
PY = sys.executable
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}


def timed(argv: list[str]) -> tuple[float, str]:
    """(wall s, stdout) of one run."""
    start = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, env=ENV, check=False)
    wall = time.perf_counter() - start
    if done.returncode:
        raise SystemExit(f"{' '.join(argv)} failed: {done.stderr.decode()[-2000:]}")
    return wall, done.stdout.decode()


_HWM = """
import atexit, os, runpy, sys
out, module, *rest = sys.argv[1:]
def _report():
    with open("/proc/self/status") as status:
        hwm = next(line.split()[1] for line in status if line.startswith("VmHWM"))
    with open(out, "w") as handle:
        handle.write(hwm)
atexit.register(_report)
_exit = os._exit
def _report_and_exit(code):  # uscal's entry point leaves by os._exit, past atexit
    _report()
    _exit(code)
os._exit = _report_and_exit
if module == "-c":
    sys.argv = [out]
    exec(rest[0])
else:
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)
"""


def peak_rss_mb(argv: list[str]) -> float:
    """Peak resident memory (MB) of one run of ``argv`` = ``[PY, "-m", module, ...]`` or
    ``[PY, "-c", code]``: the process's own ``VmHWM`` (``ru_maxrss`` of a child would count
    the benchmark's memory at the fork before the exec)."""
    with tempfile.NamedTemporaryFile("r", suffix=".hwm") as out:
        words = argv[1:] if argv[1] == "-c" else argv[2:]
        timed([PY, "-c", _HWM, out.name, *words])
        return int(out.read()) / 1024


def uscal(*words: str) -> list[str]:
    return [PY, "-m", "uscal", *words]


def best(argv: list[str], repeats: int) -> float:
    return min(timed(argv)[0] for _ in range(repeats))


def startup(repeats: int) -> None:
    print("1. Start-up (wall, best of", repeats, "runs)")
    rows = [
        ("python -c pass", [PY, "-c", "pass"]),
        ('python -c "import numpy"', [PY, "-c", "import numpy"]),
        ("import numpy, scipy, cv2", [PY, "-c", "import numpy, scipy, cv2"]),
        ("uscal --help", uscal("--help")),
        ("uscal info CAPTURE", uscal("info", str(CAPTURE))),
        ("import the nwire pipeline", [PY, "-c", "import uscal.calib.nwire.calibrate, "
                                       "uscal.calib.nwire.uncertainty, uscal.trackers.io"]),
    ]  # fmt: skip
    times = {}
    for name, argv in rows:
        timed(argv)  # warm the file cache
        times[name] = best(argv, repeats)
        print(f"   {name:<28} {times[name]:6.3f} s")
    ratio = times["uscal --help"] / times['python -c "import numpy"']
    print(f"   uscal --help / import numpy: {ratio:.2f}x (target <= 1.5)")
    ratio = times["uscal info CAPTURE"] / times['python -c "import numpy"']
    print(f"   uscal info / import numpy:   {ratio:.2f}x")


def floor_once() -> tuple[float, float, int]:
    _, out = timed([PY, str(FLOOR), str(CAPTURE)])
    read_s, detect_s, frames = out.split()
    return float(read_s), float(detect_s), int(frames)


def end_to_end(repeats: int, work: Path) -> tuple[float, int]:
    """Best floor (read + detect) and its frames; prints the end-to-end ratios."""
    print(f"\n2. End to end on {CAPTURE.name} (best of {repeats} warm runs, interleaved)")
    floors: list[tuple[float, float, int]] = []
    walls: dict[int, list[float]] = {1: [], 2: []}
    outputs: dict[int, bytes] = {}
    floor_once()  # warm
    for _ in range(repeats):
        floors.append(floor_once())
        for jobs in walls:
            out = work / f"nwire_j{jobs}.json"
            argv = uscal("nwire", str(CAPTURE), "--config", str(CONFIG), "-o", str(out),
                         "--jobs", str(jobs))  # fmt: skip
            walls[jobs].append(timed(argv)[0])
            outputs[jobs] = out.read_bytes()
    read_s = min(f[0] for f in floors)
    detect_s = min(f[1] for f in floors)
    frames = floors[0][2]
    floor = read_s + detect_s
    print(f"   floor: read {read_s:.3f} s + PLUS pipeline {detect_s:.3f} s = {floor:.3f} s")
    for jobs, values in walls.items():
        w = min(values)
        print(f"   uscal nwire --jobs {jobs}: {w:.3f} s = {w / floor:.2f}x the floor"
              + ("  (target on 2 cores <= 0.75x, moonshot 0.5x)" if jobs == 2 else ""))  # fmt: skip
    same = outputs[1] == outputs[2]
    print(f"   result files of --jobs 1 and --jobs 2 byte-identical: {same}")
    return detect_s, frames


def per_frame(repeats: int, floor_detect_s: float, frames: int, work: Path) -> None:
    import json

    import cv2

    from uscal.calib import read_calibration_config
    from uscal.calib.nwire.calibrate import calibrate_nwire
    from uscal.calib.nwire.capture_detection import detect_capture
    from uscal.calib.nwire.capture_stream import open_capture_stream, read_and_detect
    from uscal.calib.nwire.options import NWireOptions
    from uscal.calib.nwire.uncertainty import add_uncertainty
    from uscal.trackers.io import read_sequence

    cv2.setNumThreads(1)
    config = read_calibration_config(CONFIG)
    images = read_sequence(CAPTURE).images
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        detect_capture(images, config.phantom, config.segmentation, n_jobs=1)
        walls.append(time.perf_counter() - start)
    ms = 1000 * min(walls) / len(images)
    floor_ms = 1000 * floor_detect_s / frames
    print("\n3. Detection per frame on one core (detect_capture(n_jobs=1), best of", repeats, ")")
    print(f"   uscal {ms:.2f} ms/frame; PLUS pipeline (floor) {floor_ms:.2f} ms/frame: "
          f"{ms / floor_ms:.2f}x (target <= 0.5x)")  # fmt: skip
    del images
    stages = {}
    start = time.perf_counter()
    with open_capture_stream(CAPTURE) as stream:
        streamed = read_and_detect(stream, config.phantom, config.segmentation)
    stages["read + detect while reading (all cores)"] = time.perf_counter() - start
    start = time.perf_counter()
    result = calibrate_nwire(
        streamed.sequence,
        config.phantom,
        config.phantom_to_reference,
        NWireOptions(
            segmentation=config.segmentation,
            phantom_to_reference_error_mm=config.phantom_to_reference_error_mm,
        ),
        fiducials=streamed.detection.frames,
    )
    stages["calibrate_nwire (solve, metrics)"] = time.perf_counter() - start
    start = time.perf_counter()
    result = add_uncertainty(
        result, phantom_to_reference_error_mm=config.phantom_to_reference_error_mm
    )
    stages["add_uncertainty"] = time.perf_counter() - start
    start = time.perf_counter()
    (work / "stages.json").write_text(json.dumps(result.to_dict(), indent=2))
    stages["to_dict + JSON"] = time.perf_counter() - start
    print("   stages of one in-process run (warm imports):")
    for name, seconds in stages.items():
        print(f"     {name:<42} {seconds:6.3f} s")


def memory(work: Path) -> None:
    header = CAPTURE.read_bytes()[:4096].decode("latin-1")
    w, h, n = map(int, re.search(r"DimSize = (\d+) (\d+) (\d+)", header).groups())
    decoded_mb = w * h * n / 2**20
    base = peak_rss_mb([PY, "-c", "import numpy, scipy, cv2"])
    # what an nwire run imports of them: no scipy module (tests/calib/nwire/test_parallel.py)
    used = peak_rss_mb([PY, "-c", "import numpy, cv2"])
    print(f"\n4. Memory (decoded pixels {w} x {h} x {n} = {decoded_mb:.1f} MB)")
    print(f"   baseline: import numpy, scipy, cv2 {base:.1f} MB; the libraries uscal nwire "
          f"imports (numpy, cv2, no scipy) {used:.1f} MB")  # fmt: skip
    # the default keeps no frame; --report keeps them all (it draws them)
    for extra in ([], ["--low-memory"], ["--report", str(work / "report")]):
        out = work / "mem.json"
        argv = uscal("nwire", str(CAPTURE), "--config", str(CONFIG), "-o", str(out),
                     "--jobs", "2", *extra)  # fmt: skip
        peak = peak_rss_mb(argv)
        name = " ".join(["uscal nwire --jobs 2", *extra[:1]])
        print(f"   {name:<34} peak {peak:6.1f} MB; above the baseline {peak - base:6.1f} MB = "
              f"{(peak - base) / decoded_mb:.2f}x the pixels (target <= 1.2x); above numpy "
              f"and cv2 {(peak - used) / decoded_mb:.2f}x")  # fmt: skip


def scaling(sim_frames: int, work: Path) -> None:
    import cv2

    from uscal.calib import read_calibration_config
    from uscal.calib.nwire.capture_detection import detect_capture
    from uscal.trackers.io import read_sequence

    cv2.setNumThreads(1)
    folder = work / "sim"
    timed(uscal("simulate", "nwire", "-o", str(folder), "--frames", str(sim_frames),
                "--seed", "11"))  # fmt: skip
    capture, config_path = folder / "capture.igs.mha", folder / "config.xml"
    config = read_calibration_config(config_path)
    images = read_sequence(capture).images
    sizes = sorted({min(100, sim_frames), min(200, sim_frames), sim_frames})
    jobs = (1, 2, 4)
    print(f"\n5. Scaling on a simulated capture ({images.shape[2]} x {images.shape[1]} px)")
    print("   detection wall s (detect_capture, best of 2); rows: frames, columns: workers")
    print("   frames " + "".join(f"{j:>10}" for j in jobs) + "   s/frame (1 worker)")
    for size in sizes:
        row = []
        for j in jobs:
            values = []
            for _ in range(2):
                start = time.perf_counter()
                detect_capture(images[:size], config.phantom, config.segmentation, n_jobs=j)
                values.append(time.perf_counter() - start)
            row.append(min(values))
        print(f"   {size:>6} " + "".join(f"{t:>10.3f}" for t in row) + f"   {row[0] / size:.4f}")
    print(f"   uscal nwire end to end on the {sim_frames} frames:")
    for j in jobs:
        argv = uscal("nwire", str(capture), "--config", str(config_path), "-o",
                     str(work / f"sim_j{j}.json"), "--jobs", str(j))  # fmt: skip
        wall = min(timed(argv)[0] for _ in range(2))
        print(f"     --jobs {j}: {wall:.3f} s")
    same = {(work / f"sim_j{j}.json").read_bytes() for j in jobs}
    print(f"     result files byte-identical across the workers: {len(same) == 1}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sim-frames", type=int, default=400)
    parser.add_argument("--skip-scaling", action="store_true")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores ({len(os.sched_getaffinity(0))} available), "
          f"load average {os.getloadavg()[0]:.2f}; python {sys.version.split()[0]}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        startup(args.repeats)
        detect_s, frames = end_to_end(args.repeats, work)
        per_frame(args.repeats, detect_s, frames, work)
        memory(work)
        if not args.skip_scaling:
            scaling(args.sim_frames, work)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
