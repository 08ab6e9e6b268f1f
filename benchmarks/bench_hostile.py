"""Time and memory of refusing hostile sequence files (the audit's class 2 cases).

Run: ``.venv/bin/python benchmarks/bench_hostile.py [--cap-gb 1.5]``

Writes each hostile file into a temporary folder, runs ``uscal info`` on it in
a new process whose address space is capped (``RLIMIT_AS``), and prints a
table: exit code, wall time, the child's peak resident memory (Linux ``VmHWM``)
and the first words of its stderr. A bare ``uscal info --help`` gives the
start-up cost (Python, imports) to subtract. With ``--repo`` another checkout
(e.g. the previous version) is measured the same way.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EYE = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"

CHILD = """
import os, resource, sys
cap = int(os.environ["CAP"])
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
from uscal.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
finally:  # VmHWM: this program's peak (ru_maxrss would count the forking parent's)
    peak = next(x.split()[1] for x in open("/proc/self/status") if x.startswith("VmHWM:"))
    open(os.environ["RSS"], "w").write(peak)
sys.exit(code)
"""


def header(*lines: str, end: str = "LOCAL") -> bytes:
    text = "\n".join(["ObjectType = Image", "NDims = 3", *lines, f"ElementDataFile = {end}"])
    return (text + "\n").encode()


def lying(folder: Path) -> Path:
    path = folder / "lying.igs.mha"
    path.write_bytes(
        header(
            "DimSize = 0 0 9999999",
            "ElementType = MET_UCHAR",
            f"Seq_Frame9999998_ProbeToTrackerTransform = {EYE}",
            "Seq_Frame9999998_ProbeToTrackerTransformStatus = OK",
            "Seq_Frame9999998_Timestamp = 1.0",
        )
    )
    return path


def dev_zero(folder: Path) -> Path:
    path = folder / "zero.mhd"
    path.write_bytes(
        header(
            "DimSize = 100 100 10", "ElementType = MET_UCHAR", "CompressedData = True",
            end="/dev/zero",
        )
    )  # fmt: skip
    return path


def huge_compressed_size(folder: Path) -> Path:
    path = folder / "huge.igs.mha"
    lines = ("DimSize = 100 100 10", "ElementType = MET_UCHAR", "CompressedData = True")
    path.write_bytes(
        header(*lines, "CompressedDataSize = 99999999999999") + zlib.compress(bytes(100))
    )
    return path


def no_end(folder: Path) -> Path:
    path = folder / "noend.igs.mha"
    block = (b"Seq_Frame0000_Note = " + b"a" * 1000 + b"\n") * 1024
    with open(path, "wb") as handle:
        handle.write(b"ObjectType = Image\n")
        while handle.tell() <= (256 << 20):
            handle.write(block)
    return path


def sparse_names(folder: Path) -> Path:
    n = 3000
    lines = [f"Seq_Frame{i:04d}_Timestamp = {i}" for i in range(n)]
    lines += [f"Seq_Frame0000_Tool{k}ToTrackerTransform = {EYE}" for k in range(n)]
    path = folder / "sparse.igs.mha"
    path.write_bytes(header(f"DimSize = 0 0 {n}", "ElementType = MET_UCHAR", *lines))
    return path


CASES: list[tuple[str, Callable[[Path], Path], list[str]]] = [
    ("DimSize 0 0 9999999, one far frame field", lying, []),
    ("ElementDataFile = /dev/zero (compressed)", dev_zero, []),
    ("  ... with --allow-external-data", dev_zero, ["--allow-external-data"]),
    ("CompressedDataSize = 99999999999999", huge_compressed_size, []),
    ("257 MB of lines, no end of header", no_end, []),
    ("3000 transforms named over 3000 frames", sparse_names, []),
]


def run(repo: Path, argv: list[str], cap: int) -> tuple[int | str, float, float, str]:
    fd, rss = tempfile.mkstemp()
    os.close(fd)
    env = {**os.environ, "PYTHONPATH": str(repo), "CAP": str(cap), "RSS": rss}
    start = time.perf_counter()
    try:
        proc = subprocess.run(
            [sys.executable, "-c", CHILD, *argv],
            capture_output=True, text=True, env=env, timeout=300, check=False, cwd=repo,
        )  # fmt: skip
        code: int | str = proc.returncode
        err = proc.stderr.strip().splitlines()
        last = err[-1] if err else ""
    except subprocess.TimeoutExpired:
        code, last = "timeout", ""
    wall = time.perf_counter() - start
    text = Path(rss).read_text().strip()
    Path(rss).unlink(missing_ok=True)
    return code, wall, (int(text) / 1024 if text else float("nan")), last


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cap-gb", type=float, default=1.5, help="address-space cap (GB)")
    parser.add_argument("--repo", type=Path, default=REPO, help="checkout to measure")
    args = parser.parse_args()
    cap = int(args.cap_gb * 1e9)
    print(f"uscal from {args.repo}; address space capped at {args.cap_gb:g} GB")
    print(f"{'case':44s} {'exit':>7s} {'wall s':>7s} {'peak MB':>8s}  stderr (last line)")
    code, wall, peak, _ = run(args.repo, ["info", "--help"], cap)
    print(f"{'uscal info --help (start-up only)':44s} {code!s:>7s} {wall:7.2f} {peak:8.0f}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, make, extra in CASES:
            path = make(Path(tmp))
            code, wall, peak, last = run(args.repo, ["info", str(path), *extra], cap)
            shown = last.replace(str(Path(tmp)) + "/", "")[:90]
            print(f"{label:44s} {code!s:>7s} {wall:7.2f} {peak:8.0f}  {shown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
