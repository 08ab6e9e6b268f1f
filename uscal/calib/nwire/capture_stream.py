"""Read a capture and detect its N-wire dots at once: the dots of each frame are found as
soon as the reader has inflated it (:func:`read_and_detect`).

The morphology (line top-hats, disk opening, clusters; :mod:`uscal.calib.nwire._dots`) is
most of a frame's detection and does not depend on the pixel spacing of the geometric
checks, so it can run on each frame while the next ones are inflated; the spacing
estimate and the labelling passes (:mod:`uscal.calib.nwire.capture_detection`) then start
from the cached dots. The result is that of :func:`detect_capture` on the same frames,
byte for byte (``tests/calib/nwire/test_parallel.py``).

With ``low_memory=True`` the frames are not kept: the dots of every disk radius a
frame may need (the first disk and the retry's smaller one) are found as it is
decoded, and the pixels are dropped; at most a few frames per worker are in memory.
"""

from __future__ import annotations

import dataclasses
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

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
    found: list[Future[_Dots]] = []
    in_flight: deque[Future[_Dots]] = deque()
    shape: list[tuple[int, int]] = []

    def dots_of(image: NDArray[np.uint8]) -> _Dots:
        cache: _Dots = {}
        for radius in radii:
            detector.cached_dots(image, cache, radius)
        return cache

    with opencv_threads(1), ThreadPoolExecutor(jobs, thread_name_prefix="uscal-dots") as pool:
        for _, image in stream.frames():
            if not shape:
                shape.append(image.shape)
            future = pool.submit(dots_of, image)
            found.append(future)
            if low_memory:  # bounded pixels in flight: wait for the oldest
                in_flight.append(future)
                while len(in_flight) > IN_FLIGHT_PER_WORKER * jobs:
                    in_flight.popleft().result()
        sequence = stream.result()
        caches = [future.result() for future in found]
        if not sequence.n_frames or not shape or len(caches) != sequence.n_frames:
            raise InputError(
                f"{sequence.source or 'capture'}: has no images to detect the N-wire dots in"
            )
        images = sequence.images
        frames = _Frames(
            (lambda i: None) if images is None else (lambda i: images[i]), caches, jobs, progress
        )
        detection = detect_frames(frames, phantom, base, True, None)
    height, width = shape[0]
    return StreamedCapture(sequence, detection, (int(width), int(height)))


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
