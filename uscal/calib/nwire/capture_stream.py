"""Read a capture and detect its N-wire dots at once: the dots of each frame are found as
soon as the reader has inflated it (:func:`read_and_detect`).

The morphology (line top-hats, disk opening, clusters; :mod:`uscal.calib.nwire._dots`) is
most of a frame's detection and does not depend on the pixel spacing of the geometric
checks, so it can run on each frame while the next ones are inflated; the spacing
estimate and the labelling passes (:mod:`uscal.calib.nwire.capture_detection`) then start
from the dots as soon as the reader ends (a frame no worker has started is done by the
thread that asks for it: :class:`_PendingDots`). The result is that of
:func:`detect_capture` on the same frames, byte for byte (``tests/calib/nwire/test_parallel.py``).

With ``low_memory=True`` (what ``uscal nwire`` does unless a report draws the frames)
the frames are not kept: the dots of every disk a frame may need (the first disk and
the retry's smaller one, sharing the line top-hats: ``_Detector.all_dots``) are found
as it is decoded, and the pixels are dropped; at most a few frames per worker are in
memory.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import overload

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError
from uscal.calib.nwire import _dots
from uscal.calib.nwire._parallel import opencv_threads, resolve_jobs
from uscal.calib.nwire.capture_detection import CaptureDetection, _Frames, detect_frames
from uscal.calib.nwire.detection import _Detector
from uscal.calib.nwire.segmentation import SegmentationParameters
from uscal.phantoms.model import PhantomDefinition
from uscal.trackers.sequence import TrackedSequence
from uscal.trackers.streaming import FrameStream

__all__ = ["StreamedCapture", "open_capture_stream", "read_and_detect"]

FrameCallback = Callable[[int, NDArray[np.uint8]], None]

IN_FLIGHT_PER_WORKER = 4
"""With ``low_memory``, frames handed to a worker and not done yet, at most (per worker):
the reader waits beyond that, so the pixels held stay a few frames."""

_Dots = dict[int, _dots.DotCandidates]


@dataclasses.dataclass(frozen=True, slots=True)
class StreamedCapture:
    """A capture read by :func:`read_and_detect`.

    Attributes
    ----------
    sequence : TrackedSequence
        As read; ``images`` None with ``low_memory``.
    detection : CaptureDetection
        The dots of every frame, as :func:`detect_capture` gives them.
    image_size : (int, int)
        ``(width, height)`` px of the frames (also without ``images``).
    """

    sequence: TrackedSequence
    detection: CaptureDetection
    image_size: tuple[int, int]


def read_and_detect(
    stream: FrameStream,
    phantom: PhantomDefinition,
    params: SegmentationParameters | None = None,
    *,
    n_jobs: int | None = None,
    low_memory: bool = False,
    progress: bool | None = None,
) -> StreamedCapture:
    """Detect the N-wire dots of every frame of a capture while ``stream`` reads it.

    Parameters
    ----------
    stream : FrameStream
        The capture being read (:func:`open_capture_stream`), with
        ``keep_images=not low_memory``.
    phantom : PhantomDefinition
    params : SegmentationParameters, optional
    n_jobs : int, optional
        Workers (threads); default every available core. The result does not
        depend on it.
    low_memory : bool
        The stream keeps no frame: each is reduced to its candidate dots (every
        disk radius it may need) as it is decoded.
    progress : bool or None
        Progress bars of the labelling passes (None: only on a terminal).

    Returns
    -------
    StreamedCapture

    Raises
    ------
    InputError
        The capture has no images.
    SequenceFormatError
        The reader's error.
    """
    jobs = resolve_jobs(n_jobs)
    base = SegmentationParameters() if params is None else params
    detector = _Detector.prepare(phantom, base)
    radii = detector.disk_radii_px if low_memory else (detector.disk_radius_px,)
    shape: list[tuple[int, int]] = []

    def dots_of(image: NDArray[np.uint8]) -> _Dots:
        if low_memory:  # the pixels are dropped: every disk now (the top-hats are shared)
            return detector.all_dots(image)
        return {detector.disk_radius_px: detector.cached_dots(image, None, detector.disk_radius_px)}

    with opencv_threads(1), ThreadPoolExecutor(jobs, thread_name_prefix="uscal-dots") as pool:
        pending = _PendingDots(pool, dots_of)
        for _, image in stream.frames():
            if not shape:
                shape.append(image.shape)
            pending.submit(image)
            if low_memory:  # bounded pixels in flight: wait for the oldest
                pending.wait_oldest(IN_FLIGHT_PER_WORKER * jobs)
        sequence = stream.result()
        if not sequence.n_frames or not shape or len(pending) != sequence.n_frames:
            raise InputError(
                f"{sequence.source or 'capture'}: has no images to detect the N-wire dots in"
            )
        images = sequence.images
        frames = _Frames(
            (lambda i: None) if images is None else (lambda i: images[i]),
            pending,
            jobs,
            progress,
            frozenset(radii),
        )
        # the labelling starts now, in frame order, while the workers still find dots
        detection = detect_frames(frames, phantom, base, True, None)
    height, width = shape[0]
    return StreamedCapture(sequence, detection, (int(width), int(height)))


class _PendingDots(Sequence[_Dots]):
    """The dots of each frame submitted, found on a thread pool; ``self[i]`` waits for frame
    ``i``'s (internal).

    A frame whose dots no worker has started yet is taken back and done at once on
    the calling thread, so the labelling, which asks for the frames in order, never
    waits behind frames it does not need yet (the spacing estimate's sample frames
    are spread over the capture). Each frame's dots are the same whoever finds
    them, so the result does not depend on the timing.
    """

    def __init__(self, pool: ThreadPoolExecutor, dots_of: Callable[[NDArray[np.uint8]], _Dots]):
        self._pool, self._dots_of = pool, dots_of
        self._futures: list[Future[_Dots]] = []
        self._images: dict[int, NDArray[np.uint8]] = {}  # frames whose dots are not found yet
        self._oldest = 0

    def submit(self, image: NDArray[np.uint8]) -> None:
        """Find the dots of the next frame, ``image``, on the pool."""
        index = len(self._futures)
        self._images[index] = image
        future = self._pool.submit(self._dots_of, image)
        future.add_done_callback(lambda _: self._images.pop(index, None))
        self._futures.append(future)

    def wait_oldest(self, in_flight: int) -> None:
        """Wait until at most ``in_flight`` submitted frames are not done."""
        while len(self._futures) - self._oldest > in_flight:
            self._futures[self._oldest].result()
            self._oldest += 1

    def __len__(self) -> int:
        return len(self._futures)

    @overload
    def __getitem__(self, index: int) -> _Dots: ...
    @overload
    def __getitem__(self, index: slice) -> list[_Dots]: ...
    def __getitem__(self, index: int | slice) -> _Dots | list[_Dots]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        future = self._futures[index]
        image = self._images.get(index)  # before cancel(): its callback drops the frame
        if image is not None and future.cancel():  # not started: do it here, not wait
            done: Future[_Dots] = Future()
            done.set_result(self._dots_of(image))
            self._futures[index] = future = done
        return future.result()


def open_capture_stream(
    path: str | os.PathLike[str],
    *,
    low_memory: bool = False,
    n_jobs: int | None = None,
    allow_external_data: bool = False,
) -> FrameStream:
    """Start reading a PLUS capture on a background thread, for :func:`read_and_detect`.

    With ``low_memory`` no frame is kept and at most a few per worker wait
    to be detected (the reader waits beyond that).
    """
    from uscal.trackers.io import read_sequence

    def read(on_frame: FrameCallback, keep_images: bool) -> TrackedSequence:
        return read_sequence(
            path,
            allow_external_data=allow_external_data,
            on_frame=on_frame,
            keep_images=keep_images,
        )

    queued = IN_FLIGHT_PER_WORKER * resolve_jobs(n_jobs) if low_memory else 0
    return FrameStream(read, keep_images=not low_memory, max_queued=queued)
