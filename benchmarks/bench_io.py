"""Sequence I/O speed and memory: reading the shared capture, writing and reading every format.

Run: ``.venv/bin/python benchmarks/bench_io.py [--repeats 5] [--shared DIR]``

Prints a table:

* ``read`` of the shared 190-frame 820x616 capture (zlib-compressed .igs.mha):
  median wall time and CPU time over the repeats, and the peak memory the read
  allocates (tracemalloc) relative to the pixel bytes (1.0 = one copy);
* write and read times for each format (.igs.mha, .mhd + .zraw/.raw,
  .igs.nrrd; compressed and raw) with the file sizes;
* ``uscal info`` on the capture as a separate process (wall and CPU time,
  including the Python start-up and imports);
* the import cost of the reader (numpy only) and of the SE(3) module (scipy).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

from uscal.trackers.io import read_sequence, write_sequence

REPO = Path(__file__).resolve().parents[1]
CAPTURE = "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``fn`` over ``repeats`` runs."""
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--shared",
        type=Path,
        default=Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared")),
    )
    args = parser.parse_args()
    capture = args.shared / "data" / "plus" / CAPTURE

    seq = read_sequence(capture)
    assert seq.images is not None
    pixel_mb = seq.images.nbytes / 1e6
    del seq
    wall, cpu = timed(lambda: read_sequence(capture), args.repeats)
    tracemalloc.start()
    seq = read_sequence(capture)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    rows = [
        ("read shared capture (.igs.mha, zlib)", wall, cpu, capture.stat().st_size / 1e6),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for name, compress in [
            ("a.igs.mha", True),
            ("b.igs.mha", False),
            ("c.mhd", True),
            ("d.mhd", False),
            ("e.igs.nrrd", True),
            ("f.igs.nrrd", False),
        ]:
            path = Path(tmp) / name
            w_wall, w_cpu = timed(lambda p=path, c=compress: write_sequence(seq, p, compress=c), 3)
            r_wall, r_cpu = timed(lambda p=path: read_sequence(p), args.repeats)
            size = sum(f.stat().st_size for f in Path(tmp).glob(path.name.split(".")[0] + ".*"))
            label = f"{path.suffix if name.endswith('.mhd') else ''.join(path.suffixes)}"
            kind = "compressed" if compress else "raw"
            rows.append((f"write {label} ({kind})", w_wall, w_cpu, size / 1e6))
            rows.append((f"read  {label} ({kind})", r_wall, r_cpu, size / 1e6))

    cli_walls, cli_cpus = [], []
    for _ in range(3):
        t0 = time.perf_counter()
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run(
            [sys.executable, "-m", "uscal", "info", str(capture)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cli_walls.append(time.perf_counter() - t0)
        cli_cpus.append(c1.ru_utime - c0.ru_utime + c1.ru_stime - c0.ru_stime)

    import_cpu = []
    for code in ("pass", "import uscal.trackers.io", "import uscal.trackers.se3"):
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([sys.executable, "-c", code], check=True)
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        import_cpu.append(c1.ru_utime - c0.ru_utime + c1.ru_stime - c0.ru_stime)

    print(f"shared capture: {CAPTURE}, 190 frames 820 x 616, {pixel_mb:.1f} MB of pixels")
    print(f"{'operation':<40} {'wall s':>8} {'cpu s':>8} {'file MB':>9}")
    for label, w, c, mb in rows:
        print(f"{label:<40} {w:>8.3f} {c:>8.3f} {mb:>9.2f}")
    cli_wall, cli_cpu = statistics.median(cli_walls), statistics.median(cli_cpus)
    print(f"{'uscal info (new process)':<40} {cli_wall:>8.3f} {cli_cpu:>8.3f} {'':>9}")
    print(
        f"import CPU s (new process, minus bare python {import_cpu[0]:.3f} s): "
        f"uscal.trackers.io {import_cpu[1] - import_cpu[0]:.3f} (no scipy), "
        f"uscal.trackers.se3 {import_cpu[2] - import_cpu[0]:.3f} (scipy.spatial)"
    )
    print(
        f"peak memory allocated by one read: {peak / 1e6:.1f} MB = "
        f"{peak / 1e6 / pixel_mb:.2f} x the pixel bytes"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
