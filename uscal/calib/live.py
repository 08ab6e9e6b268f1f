"""Live N-wire calibration: per-frame detection and running figures on a tracked stream.

A :class:`LiveCalibration` takes the frames of a live stream one at a time
(:class:`uscal.trackers.igtl.PairedFrame`: an image with its ProbeToReference
at image time + lag), detects the N-wire dots in each (the detection of
``uscal nwire``, with the config's Segmentation), keeps the *accepted* frames
(every wire found and a pose paired) and, now and then, fits ImageToProbe on
them to give the running figures:

- 2D reprojection RMS and PRE3D over the accepted frames (as ``uscal nwire``);
- the 95 % radius of the ImageToProbe error at the image centre, from the
  same uncertainty model as ``uscal nwire``
  (:func:`uscal.calib.uncertainty.add_uncertainty`);
- coverage: the fraction of image cells (8 x 6) that hold an accepted dot, and
  of the phantom's wire lengths (10 bins along each N, from the middle-wire
  ratio ``alpha = |p2 - p1| / |p3 - p1|``, seed thesis eq. 4.8, which says
  where the image plane crosses the wires without any calibration). The 95 %
  radius falls as both grow.

The running fit skips PLUS's frame-wise options (no phantom correction, no
cross-validation) to keep up with the stream; the final result is *not* this
fit: it is ``uscal nwire``'s pipeline run on the saved capture
(:func:`uscal._commands.nwire.calibrate_from_args`), so that an offline run
on that capture gives the same figures.

:func:`run_live` is the loop: it takes every message of a
:class:`~uscal.trackers.igtl.MessageReceiver`, pairs them through a
:class:`~uscal.trackers.igtl.TrackedStream`, feeds the session and stops on the
first of the criteria of :class:`LiveOptions`, the end of the stream or Ctrl-C.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError, UscalError

if TYPE_CHECKING:
    from uscal.calib.config import CalibrationConfig
    from uscal.trackers.igtl import MessageReceiver, PairedFrame, StreamCounts, TrackedStream

__all__ = [
    "MIN_LIVE_FRAMES", "LiveCalibration", "LiveFigures", "LiveOptions", "LiveOutcome", "run_live",
]

logger = logging.getLogger(__name__)

IMAGE_CELLS = (8, 6)
"""Cells across and down the image for the image-area coverage."""

WIRE_BINS = 10
"""Bins along the wires for the wire-length coverage."""

MIN_LIVE_FRAMES = 10
"""Accepted frames a live session needs to calibrate (and before its first running fit)."""


@dataclass(frozen=True, slots=True)
class LiveOptions:
    """When to stop and how often to fit.

    Attributes
    ----------
    target_radius_mm : float or None
        Stop once the running 95 % radius at the image centre is at most this, mm.
    frames : int or None
        Stop after this many accepted frames (segmented, with a valid pose).
    max_seconds : float or None
        Stop after this long, s.
    update_s : float
        Least time between two running fits, s; a fit that takes ``d`` seconds
        waits at least ``2 d`` before the next, so fitting never takes more
        than a third of the time and the stream is kept up with.
    min_fit_frames : int
        Accepted frames before the first running fit.
    device_timeout_s : float
        How long to wait for the image device and the transform devices, s.
    """

    target_radius_mm: float | None = None
    frames: int | None = None
    max_seconds: float | None = None
    update_s: float = 1.0
    min_fit_frames: int = MIN_LIVE_FRAMES
    device_timeout_s: float = 5.0


@dataclass(frozen=True, slots=True)
class LiveFigures:
    """The running state: counts, coverage and the latest fit's figures.

    Attributes
    ----------
    elapsed_s : float
        Since the session started, s.
    received, segmented, accepted : int
        Images received, with every wire found, and also with a pose.
    unpaired, dropped, malformed : int
        Images without a pose, frames missing from the stream (timestamp gaps),
        messages skipped (:class:`uscal.trackers.igtl.StreamCounts`).
    image_coverage, wire_coverage : float
        Fractions 0..1 (module docstring).
    rms2d_mm, pre3d_mm, radius95_mm : float
        Latest running fit: 2D reprojection RMS, PRE3D mean, 95 % radius at
        the image centre (Probe frame), mm; NaN before the first fit.
    fit_frames : int
        Accepted frames in that fit.
    waiting : int
        Images received but not yet detected (waiting for their pose or for
        the loop): a number that keeps growing means the loop is not keeping up.
    """

    elapsed_s: float
    received: int
    segmented: int
    accepted: int
    unpaired: int
    dropped: int
    malformed: int
    image_coverage: float
    wire_coverage: float
    rms2d_mm: float = math.nan
    pre3d_mm: float = math.nan
    radius95_mm: float = math.nan
    fit_frames: int = 0
    waiting: int = 0


@dataclass(frozen=True, slots=True)
class _Fit:
    rms2d_mm: float
    pre3d_mm: float
    radius95_mm: float
    frames: int
    duration_s: float


class LiveCalibration:
    """Detection per frame and running fits of a live N-wire calibration.

    Parameters
    ----------
    config : CalibrationConfig
        From :func:`uscal.calib.read_calibration_config`: phantom,
        PhantomToReference (and its stated error), Segmentation.
    """

    def __init__(self, config: CalibrationConfig) -> None:
        self.config = config
        self.segmented = 0
        self.received = 0
        self._times: list[float] = []
        self._poses: list[NDArray[np.float64]] = []
        self._fiducials: list = []
        self._arrivals: list[float] = []
        self._image_size: tuple[int, int] | None = None
        self._cells = np.zeros(IMAGE_CELLS[::-1], dtype=bool)
        self._bins = np.zeros((len(config.phantom.patterns), WIRE_BINS), dtype=bool)
        self.last_fit: _Fit | None = None
        self.detection_latency_s: list[float] = []
        self.figures_latency_s: list[float] = []
        self._waiting: list[float] = []  # arrivals of accepted frames not yet in a fit

    @property
    def accepted(self) -> int:
        """Frames segmented with a valid pose."""
        return len(self._times)

    def add(self, frame: PairedFrame) -> bool:
        """Detect the dots of one :class:`~uscal.trackers.igtl.PairedFrame`; True if accepted."""
        from uscal.calib import detect_fiducials

        self.received += 1
        found = detect_fiducials(frame.image, self.config.phantom, self.config.segmentation)
        self.detection_latency_s.append(time.perf_counter() - frame.arrival_s)
        if not found.ok:
            return False
        self.segmented += 1
        if frame.probe_to_reference is None:
            return False
        h, w = frame.image.shape
        self._image_size = (w, h)
        self._times.append(frame.timestamp_s)
        self._poses.append(frame.probe_to_reference)
        self._fiducials.append(found)
        self._arrivals.append(frame.arrival_s)
        self._waiting.append(frame.arrival_s)
        self._cover(found.points_px, w, h)
        return True

    def _cover(self, points_px: NDArray[np.float64], width: int, height: int) -> None:
        nx, ny = IMAGE_CELLS
        cx = np.clip((points_px[:, 0] / width * nx).astype(int), 0, nx - 1)
        cy = np.clip((points_px[:, 1] / height * ny).astype(int), 0, ny - 1)
        self._cells[cy, cx] = True
        p = points_px.reshape(-1, 3, 2)
        span = np.linalg.norm(p[:, 2] - p[:, 0], axis=1)
        alpha = np.linalg.norm(p[:, 1] - p[:, 0], axis=1) / np.where(span > 0, span, np.nan)
        for k, a in enumerate(alpha):  # [thesis eq. 4.8] where the plane crosses pattern k
            if np.isfinite(a):
                self._bins[k, min(int(np.clip(a, 0.0, 1.0) * WIRE_BINS), WIRE_BINS - 1)] = True

    def coverage(self) -> tuple[float, float]:
        """(image-area, wire-length) coverage of the accepted frames, 0..1."""
        return float(self._cells.mean()), float(self._bins.mean())

    def fit(self) -> _Fit | None:
        """Fit ImageToProbe on the accepted frames; the running figures (None: cannot yet)."""
        from uscal.calib import calibrate_nwire
        from uscal.calib.uncertainty import add_uncertainty
        from uscal.trackers.sequence import TrackedSequence

        if self._image_size is None:
            return None
        start = time.perf_counter()
        n = self.accepted
        w, h = self._image_size
        sequence = TrackedSequence(
            timestamps_s=np.asarray(self._times),
            # the detections are given: the images are not read again, only their size
            images=np.broadcast_to(np.zeros((1, h, w), np.uint8), (n, h, w)),
            transforms={"ProbeToReference": np.asarray(self._poses)},
            transform_valid={"ProbeToReference": np.ones(n, dtype=bool)},
        )
        cfg = self.config
        try:
            result = calibrate_nwire(
                sequence, cfg.phantom, cfg.phantom_to_reference, segmentation=cfg.segmentation,
                fiducials=list(self._fiducials), refine_phantom="off",
                phantom_to_reference_error_mm=cfg.phantom_to_reference_error_mm,
            )
            result = add_uncertainty(
                result, phantom_to_reference_error_mm=cfg.phantom_to_reference_error_mm
            )
        except UscalError as exc:  # too few or degenerate frames so far: no figures yet
            logger.debug("running fit on %d frames: %s", n, exc)
            return None
        done = time.perf_counter()
        self.figures_latency_s.extend(done - a for a in self._waiting)
        self._waiting.clear()
        radius = result.uncertainty["radius95_mm"]["centre"] if result.uncertainty else math.nan
        self.last_fit = _Fit(
            float(result.calibration.reprojection.rms_mm), float(result.calibration.pre3d.mean_mm),
            float(radius), n, done - start,
        )
        return self.last_fit

    def figures(self, elapsed_s: float, counts: StreamCounts) -> LiveFigures:
        """The running figures with the stream's ``counts`` (StreamCounts)."""
        image_cov, wire_cov = self.coverage()
        fit = self.last_fit
        return LiveFigures(
            elapsed_s, counts.images, self.segmented, self.accepted, counts.unpaired,
            counts.dropped, counts.malformed, image_cov, wire_cov,
            *((fit.rms2d_mm, fit.pre3d_mm, fit.radius95_mm, fit.frames) if fit else
              (math.nan, math.nan, math.nan, 0)),
            waiting=counts.images - self.received,
        )


@dataclass(frozen=True, slots=True)
class LiveOutcome:
    """How the loop ended: why, and the last figures."""

    stop_reason: str
    figures: LiveFigures
    ended: bool


def _stop_reason(session: LiveCalibration, options: LiveOptions, elapsed_s: float) -> str:
    if options.frames is not None and session.accepted >= options.frames:
        return f"{session.accepted} accepted frames (--frames {options.frames})"
    fit = session.last_fit
    if (
        options.target_radius_mm is not None and fit is not None
        and fit.radius95_mm <= options.target_radius_mm
    ):
        return (
            f"95% radius {fit.radius95_mm:.3f} mm at the image centre "
            f"(--target-radius-mm {options.target_radius_mm:g})"
        )
    if options.max_seconds is not None and elapsed_s >= options.max_seconds:
        return f"{options.max_seconds:g} s (--max-seconds)"
    return ""


def _check_devices(
    stream: TrackedStream, receiver: MessageReceiver, elapsed_s: float, timeout_s: float
) -> None:
    """InputError naming the devices seen when the expected ones have not come in time.

    Checked once ``timeout_s`` has passed, and when the stream has ended before it.
    """
    if elapsed_s < timeout_s and not stream.ended:
        return
    when = "before the stream ended" if elapsed_s < timeout_s else f"after {timeout_s:g} s"
    skipped = ""
    if receiver.malformed:  # e.g. 16-bit or RGB images: say so rather than "none seen"
        reason, _ = receiver.malformed_reasons.most_common(1)[0]
        skipped = f"; {receiver.malformed} malformed messages skipped ({reason})"
    if stream.n_images == 0:
        raise InputError(
            f"no IMAGE from device {stream.image_device!r} {when}; devices seen: "
            f"{stream.seen()}{skipped} (see --image-device)"
        )
    if not stream.has_transforms():
        raise InputError(
            f"no TRANSFORM {stream.expected()} {when}; devices seen: "
            f"{stream.seen()}{skipped} (see --transform-device)"
        )


def _take(
    receiver: MessageReceiver, stream: TrackedStream, wait_s: float, limit: int = 64
) -> bool:
    """Move queued messages into ``stream`` (up to ``limit``); False once the stream ended."""
    item = receiver.get(wait_s)
    for _ in range(limit):
        if item is None:
            stream.end()
            return False
        if item is False:
            return True
        stream.add(item)
        item = receiver.get_nowait()
    if item is None:
        stream.end()
        return False
    if item is not False:
        stream.add(item)
    return True


def run_live(
    receiver: MessageReceiver,
    stream: TrackedStream,
    session: LiveCalibration,
    options: LiveOptions,
    on_update: Callable[[LiveFigures], None] | None = None,
) -> LiveOutcome:
    """Feed ``session`` from ``receiver`` through ``stream`` until a stop criterion.

    Returns when the stream ends, a criterion of ``options`` is met, or on
    Ctrl-C (``stop_reason`` "interrupted"). ``on_update`` gets the figures
    after every batch of frames (for the display).

    Raises
    ------
    InputError
        The image device or the transform devices did not send within
        ``options.device_timeout_s`` (the message names the devices seen).
    """
    start = time.perf_counter()
    next_fit = start
    fitted = 0
    live, reason = True, ""
    try:
        while live and not reason:
            live = _take(receiver, stream, 0.05)
            elapsed = time.perf_counter() - start
            for frame in stream.pop_ready():
                session.add(frame)
                if options.frames is not None and session.accepted >= options.frames:
                    break  # the rest are still in the capture, not in the running figures
            _check_devices(stream, receiver, elapsed, options.device_timeout_s)
            now = time.perf_counter()
            if (
                session.accepted >= options.min_fit_frames and session.accepted > fitted
                and (now >= next_fit or not live)
            ):
                fit = session.fit()
                fitted = session.accepted
                wait = max(options.update_s, 2.0 * fit.duration_s) if fit else options.update_s
                next_fit = time.perf_counter() + wait
            reason = _stop_reason(session, options, elapsed)
            if on_update is not None:
                on_update(session.figures(elapsed, stream.counts(receiver.malformed)))
    except KeyboardInterrupt:
        reason = "interrupted (Ctrl-C)"
    if not reason:
        reason = receiver.end_reason or "end of stream"
    elapsed = time.perf_counter() - start
    figures = session.figures(elapsed, stream.counts(receiver.malformed))
    return LiveOutcome(reason, figures, not live)
