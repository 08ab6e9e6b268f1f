"""A capture read on a background thread, its frames handed out as they are inflated.

:class:`FrameStream` starts reading at once (``read_sequence`` with ``on_frame``), so
that the reading overlaps whatever the caller does meanwhile (importing the
calibration modules, reading a config: both hold the GIL little while zlib inflates
without it), and hands out each frame as soon as it is decoded
(:meth:`FrameStream.frames`). The sequence itself, or the reader's error, comes from
:meth:`FrameStream.result`.
"""

from __future__ import annotations

import contextvars
import queue
import threading
from collections.abc import Callable, Iterator

import numpy as np
from numpy.typing import NDArray

from uscal.trackers._frames import FrameCallback
from uscal.trackers.sequence import TrackedSequence

__all__ = ["FrameStream"]

Reader = Callable[[FrameCallback, bool], TrackedSequence]
"""``read(on_frame, keep_images)``: ``uscal.trackers.io.read_sequence`` of one path."""

_END = object()


class _Stopped(Exception):
    """Raised inside the reader when the stream was closed (internal)."""


class FrameStream:
    """Frames of a capture, in order, as a background thread reads it.

    Parameters
    ----------
    read : callable
        ``read(on_frame, keep_images) -> TrackedSequence``.
    keep_images : bool
        Passed to ``read``: keep every frame in the sequence, or none.
    max_queued : int, optional
        Frames decoded and not taken yet, at most (the reader waits); default
        no bound (with ``keep_images`` the frames are views of the kept array:
        queuing them costs nothing).

    Notes
    -----
    The reader runs in a copy of the caller's :mod:`contextvars` context, so
    that the output transaction of :mod:`uscal._files` sees the files it reads.
    Use as a context manager (or call :meth:`close`) so that a caller who
    stops early also stops the reader.
    """

    def __init__(self, read: Reader, *, keep_images: bool = True, max_queued: int = 0) -> None:
        self._queue: queue.Queue[object] = queue.Queue(maxsize=max(max_queued, 0))
        self._closed = threading.Event()
        self._sequence: TrackedSequence | None = None
        self._error: BaseException | None = None
        context = contextvars.copy_context()
        self._thread = threading.Thread(
            target=context.run, args=(self._run, read, keep_images), name="uscal-reader"
        )
        self._thread.daemon = True
        self._thread.start()

    def _run(self, read: Reader, keep_images: bool) -> None:
        def on_frame(index: int, image: NDArray[np.uint8]) -> None:
            while True:  # wait for room, unless the stream is closed meanwhile
                if self._closed.is_set():
                    raise _Stopped
                try:
                    self._queue.put((index, image), timeout=0.1)
                    return
                except queue.Full:
                    continue

        try:
            self._sequence = read(on_frame, keep_images)
        except _Stopped:
            pass
        except BaseException as exc:  # handed to the caller by result()
            self._error = exc
        finally:
            self._put_end()

    def _put_end(self) -> None:
        while True:
            try:
                self._queue.put(_END, timeout=0.1)
                return
            except queue.Full:
                if self._closed.is_set():
                    return

    def frames(self) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        """``(index, image)`` of each frame as it is decoded, until the reader ends."""
        while not self._closed.is_set():
            item = self._queue.get()
            if item is _END:
                return
            yield item  # type: ignore[misc]

    def result(self) -> TrackedSequence:
        """The sequence read (after every frame), or the reader's error raised here.

        The stream hands the sequence over and keeps no reference to it, so that its
        frames are freed as soon as the caller lets go of them (``uscal nwire`` drops
        them before the fit); a second call raises RuntimeError.
        """
        self._thread.join()
        if self._error is not None:
            raise self._error
        if self._sequence is None:
            raise RuntimeError("FrameStream.result() was already called")
        sequence, self._sequence = self._sequence, None
        return sequence

    def close(self) -> None:
        """Stop the reader (if still reading) and wait for it."""
        self._closed.set()
        while self._thread.is_alive():
            try:
                self._queue.get(timeout=0.1)
            except queue.Empty:
                pass
        self._thread.join()

    def __enter__(self) -> FrameStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
