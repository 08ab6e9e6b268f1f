"""Per-frame work on every core: an ordered, deterministic map over frames.

N-fiducial detection treats each frame on its own (only the pixel spacing of
the geometric checks is shared, and it is fixed before a pass starts), so the
frames can be detected in any order and on any number of workers. The results
are taken back in frame order, so a run gives the same output, byte for byte,
whatever the number of workers (``tests/calib/nwire/test_parallel.py``).

Why threads: OpenCV releases the GIL in its morphology, which is most of a
frame's time; the rest (lines, labelling) is small numpy work. Threads share
the pixels without a copy, start in microseconds and can detect a frame as
soon as the reader has inflated it, so they give the memory and start-up a
process pool over shared memory would have to buy back
(``benchmarks/bench_speed.py`` prints the scaling). Each worker runs OpenCV on
one thread (:func:`opencv_threads`) so that ``n_jobs`` workers use ``n_jobs``
cores and not ``n_jobs`` times OpenCV's own pool.
"""

from __future__ import annotations

import functools
import itertools
import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

from uscal._errors import InputError

T = TypeVar("T")
R = TypeVar("R")

MAX_JOBS = 256
"""Most workers accepted (``--jobs``)."""

CHUNK_ITEMS = 4
"""Frames sent to a worker at once (fewer, larger messages between processes)."""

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
    """``map(func, items)`` on ``n_jobs`` workers, results in the order of ``items``.

    ``items`` is consumed lazily (a reader may still be producing them), at
    most :data:`_AHEAD_PER_WORKER` chunks per worker ahead of the result taken
    last. Stopping the iteration early (``break``, ``close()``, an exception)
    cancels the work not started. With ``n_jobs == 1`` nothing is started:
    the plain ``map``. Where ``fork`` exists the workers are forked processes
    (:func:`_forked`), elsewhere threads.
    """
    if n_jobs <= 1:
        yield from map(func, items)
        return
    chunks = _chunks(iter(items), CHUNK_ITEMS)
    if "fork" in multiprocessing.get_all_start_methods():
        pool: Executor = ProcessPoolExecutor(
            max_workers=n_jobs,
            mp_context=multiprocessing.get_context("fork"),
            initializer=_install,
            initargs=(func,),
        )
        call: Callable[[list[T]], list[R]] = _call_installed
    else:  # pragma: no cover - not Linux
        pool = ThreadPoolExecutor(max_workers=n_jobs, thread_name_prefix="uscal-frames")
        call = functools.partial(_call, func)
    window = n_jobs * _AHEAD_PER_WORKER
    pending: deque[Future[list[R]]] = deque()
    try:
        for chunk in chunks:
            pending.append(pool.submit(call, chunk))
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


_installed: list[Callable[..., object]] = []
"""In a forked worker only: the function of the map it serves (set by :func:`_install`)."""


def _install(func: Callable[..., object]) -> None:
    """Worker initialiser: keep ``func`` (inherited by ``fork``, never pickled)."""
    import cv2

    cv2.setNumThreads(1)  # one core per worker
    _installed[:] = [func]


def _call_installed(chunk: list[T]) -> list[object]:
    return _call(_installed[0], chunk)
