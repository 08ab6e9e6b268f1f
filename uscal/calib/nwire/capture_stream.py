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

__all__ = ["read_and_detect"]

FrameCallback = Callable[[int, NDArray[np.uint8]], None]
Reader = Callable[[FrameCallback, bool], TrackedSequence]
"""``read(on_frame, keep_images)``: e.g. ``uscal.trackers.io.read_sequence`` of one path."""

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
    read: Reader,
    phantom: PhantomDefinition,
    params: SegmentationParameters | None = None,
    *,
    n_jobs: int | None = None,
    low_memory: bool = False,
    progress: bool | None = None,
) -> StreamedCapture:
    """Read a capture with ``read`` and detect the N-wire dots of every frame while it reads.

    Parameters
    ----------
    read : callable
        ``read(on_frame, keep_images) -> TrackedSequence``, calling
        ``on_frame(index, image)`` with each MF grey frame in order as it is
        decoded (:func:`uscal.trackers.io.read_sequence` with those keywords).
    phantom : PhantomDefinition
    params : SegmentationParameters, optional
    n_jobs : int, optional
        Workers (threads); default every available core. The result does not
        depend on it.
    low_memory : bool
        Keep no frame: each is reduced to its candidate dots as it is decoded.
    progress : bool or None
        Progress bars of the labelling passes (None: only on a terminal).

    Returns
    -------
    StreamedCapture

    Raises
    ------
    InputError
        The capture has no images.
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

        def on_frame(index: int, image: NDArray[np.uint8]) -> None:
            if not shape:
                shape.append(image.shape)
            future = pool.submit(dots_of, image)
            found.append(future)
            if low_memory:  # bounded pixels in flight: wait for the oldest
                in_flight.append(future)
                while len(in_flight) > IN_FLIGHT_PER_WORKER * jobs:
                    in_flight.popleft().result()

        sequence = read(on_frame, not low_memory)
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
