"""Per-frame work on every core: an ordered, deterministic map over frames.

N-fiducial detection treats each frame on its own (only the pixel spacing of
the geometric checks is shared, and it is fixed before a pass starts), so the
frames can be detected in any order and on any number of workers. The results
are taken back in frame order, so a run gives the same output, byte for byte,
whatever the number of workers (``tests/calib/nwire/test_parallel.py``).

Why threads: OpenCV releases the GIL in its morphology (about half of a
frame's time), and zlib releases it while inflating; the rest (lines,
labelling) is small numpy work under the GIL, which is why only the dots are
found on several threads and the labelling runs on one
(:func:`uscal.calib.nwire.capture_detection._find_dots`). Threads share the pixels
without a copy, start in microseconds and can detect a frame as soon as the
reader has inflated it. A pool of forked processes was measured too (the
labelling passes on 2 workers, fork after the dots): it cost 40-70 % more
CPU time than the threads for the same frames (copy-on-write faults and
results sent back), more than the GIL costs the threads on 2 cores
(``benchmarks/bench_speed.py`` prints the scaling). Each worker runs OpenCV on
one thread (:func:`opencv_threads`) so that ``n_jobs`` workers use ``n_jobs``
cores and not ``n_jobs`` times OpenCV's own pool.
"""

from __future__ import annotations

import itertools
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

from uscal._errors import InputError

T = TypeVar("T")
R = TypeVar("R")

MAX_JOBS = 256
"""Most workers accepted (``--jobs``)."""

CHUNK_ITEMS = 2
"""Frames given to a worker at once."""

_AHEAD_PER_WORKER = 3
"""Chunks queued per worker: keeps every worker busy while bounding the work done past an
early stop and the results held out of order."""


def available_cores() -> int:
    """Cores this process may run on (``os.sched_getaffinity``; ``os.cpu_count`` elsewhere)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):  # not Linux
        return max(os.cpu_count() or 1, 1)


def resolve_jobs(n_jobs: int | None) -> int:
    """Workers to use: ``n_jobs``, or every available core when None.

    Raises
    ------
    InputError
        ``n_jobs`` is not a whole number within 1..:data:`MAX_JOBS`.
    """
    if n_jobs is None:
        return available_cores()
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or not 1 <= n_jobs <= MAX_JOBS:
        raise InputError(f"n_jobs must be a whole number within 1..{MAX_JOBS}, got {n_jobs!r}")
    return n_jobs


@contextmanager
def opencv_threads(count: int) -> Iterator[None]:
    """OpenCV's own thread pool set to ``count`` threads inside the block, restored after."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(count)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def ordered_map(func: Callable[[T], R], items: Iterable[T], n_jobs: int) -> Iterator[R]:
    """``map(func, items)`` on ``n_jobs`` threads, results in the order of ``items``.

    ``items`` is consumed lazily (a reader may still be producing them), at
    most :data:`_AHEAD_PER_WORKER` chunks of :data:`CHUNK_ITEMS` per worker
    ahead of the result taken last. Stopping the iteration early (``break``,
    ``close()``, an exception) cancels the work not started. With
    ``n_jobs == 1`` no thread is started: the plain ``map``.
    """
    if n_jobs <= 1:
        yield from map(func, items)
        return
    chunks = _chunks(iter(items), CHUNK_ITEMS)
    window = n_jobs * _AHEAD_PER_WORKER
    pending: deque[Future[list[R]]] = deque()
    pool = ThreadPoolExecutor(max_workers=n_jobs, thread_name_prefix="uscal-frames")
    try:
        for chunk in chunks:
            pending.append(pool.submit(_call, func, chunk))
            if len(pending) >= window:
                yield from pending.popleft().result()
        while pending:
            yield from pending.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _chunks(items: Iterator[T], size: int) -> Iterator[list[T]]:
    while chunk := list(itertools.islice(items, size)):
        yield chunk


def _call(func: Callable[[T], R], chunk: list[T]) -> list[R]:
    return [func(item) for item in chunk]
