"""Run ``uscal`` in a child process under a memory cap, for the hostile-input tests.

The child sets ``RLIMIT_AS`` before it imports anything, so an input that
makes a reader allocate without bound fails there (a MemoryError traceback,
exit 1) instead of taking the machine; the test then sees the broken
contract. The child also reports its peak resident memory (Linux ``VmHWM``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

MEMORY_CAP_BYTES = 1_500_000_000
"""Address-space cap of the child: numpy, scipy and cv2 imports need about 0.6 GB of it."""

_CHILD = """
import os, resource, sys
cap = int(os.environ["USCAL_TEST_MEMORY_CAP"])
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
from uscal.cli import main
try:
    code = main(sys.argv[1:])
finally:
    # VmHWM: the peak of this program's memory (ru_maxrss would include the forking parent's)
    with open("/proc/self/status") as status:
        peak = next(line.split()[1] for line in status if line.startswith("VmHWM:"))
    with open(os.environ["USCAL_TEST_RSS_FILE"], "w") as handle:
        handle.write(peak)
sys.exit(code)
"""


@dataclass(frozen=True)
class CappedRun:
    """What a capped ``uscal`` run did."""

    returncode: int
    stdout: str
    stderr: str
    wall_s: float
    peak_rss_mb: float


def run_capped(
    argv: list[str],
    *,
    cap_bytes: int = MEMORY_CAP_BYTES,
    timeout_s: float = 120.0,
    cwd: Path | None = None,
) -> CappedRun:
    """Run ``uscal *argv`` with the address space capped at ``cap_bytes``."""
    fd, rss_file = tempfile.mkstemp(prefix="uscal-rss-")
    os.close(fd)
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "USCAL_TEST_MEMORY_CAP": str(cap_bytes),
        "USCAL_TEST_RSS_FILE": rss_file,
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
    }
    start = time.perf_counter()
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, *argv],
            capture_output=True,
            text=True,
            env=env,
            cwd=cwd or REPO,  # "-c" puts the working folder first on sys.path
            timeout=timeout_s,
            check=False,
        )
        wall = time.perf_counter() - start
        text = Path(rss_file).read_text().strip()
    finally:
        Path(rss_file).unlink(missing_ok=True)
    peak_mb = int(text) / 1024 if text else float("nan")  # VmHWM is in KiB
    return CappedRun(proc.returncode, proc.stdout, proc.stderr, wall, peak_mb)


def assert_refused(run: CappedRun, *, mentions: str = "", max_wall_s: float = 20.0) -> str:
    """Exit 2, exactly one stderr line ``uscal: error: ...`` (no traceback), within ``max_wall_s``.

    The time bound is loose on purpose (the machine is shared): it tells a
    refusal from a read that runs on. Returns the error line.
    """
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2, run.stderr[-2000:]
    assert len(lines) == 1, run.stderr[-2000:]
    assert lines[0].startswith("uscal: error: "), lines[0]
    assert "Traceback" not in run.stderr
    assert mentions in lines[0], lines[0]
    assert run.wall_s < max_wall_s, f"took {run.wall_s:.1f} s"
    return lines[0]
