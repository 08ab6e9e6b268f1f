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
  (:func:`uscal.calib.nwire.uncertainty.add_uncertainty`);
- coverage: the fraction of image cells (8 x 6) that hold an accepted dot, and
  of the phantom's wire lengths (10 bins along each N, from the middle-wire
  ratio ``alpha = |p2 - p1| / |p3 - p1|``, seed thesis eq. 4.8, which says
  where the image plane crosses the wires without any calibration). The 95 %
  radius falls as both grow.

The running fit runs in a background thread, so that detection keeps up with
the stream meanwhile, and skips the options that re-fit (no phantom
correction, no cross-validation); the final result is *not* this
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
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError, UscalError

if TYPE_CHECKING:
    from uscal.calib.nwire.config import CalibrationConfig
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
    done_s: float  # time.perf_counter() when it finished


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
        self._job: tuple | None = None  # the running fit: (thread, result box, its arrivals)

    @property
    def accepted(self) -> int:
        """Frames segmented with a valid pose."""
        return len(self._times)

    def add(self, frame: PairedFrame) -> bool:
        """Detect the dots of one :class:`~uscal.trackers.igtl.PairedFrame`; True if accepted."""
        from uscal.calib.nwire.detection import detect_fiducials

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

    @property
    def fitting(self) -> bool:
        """Whether a running fit is under way in the background."""
        return self._job is not None

    def start_fit(self) -> None:
        """Start a running fit of the frames accepted so far, in a background thread.

        Detection goes on meanwhile (numpy, scipy and OpenCV release the GIL in their
        heavy parts), so frames arriving during a fit do not wait for it.
        """
        if self._job is not None or self._image_size is None:
            return
        data = (tuple(self._times), tuple(self._poses), tuple(self._fiducials), self._image_size)
        waiting, self._waiting = self._waiting, []
        box: dict = {}

        def work() -> None:
            try:
                box["fit"] = self._fit_on(*data)
            except BaseException as exc:  # a bug: raised again in the loop's thread
                box["error"] = exc

        thread = threading.Thread(target=work, name="live-fit", daemon=True)
        thread.start()
        self._job = (thread, box, waiting)

    def poll_fit(self, *, wait: bool = False) -> _Fit | None:
        """The fit started by :meth:`start_fit` once it is done (None: not done, or no figures)."""
        if self._job is None:
            return None
        thread, box, waiting = self._job
        thread.join(timeout=None if wait else 0.0)
        if thread.is_alive():
            return None
        self._job = None
        if "error" in box:
            raise box["error"]
        fit = box.get("fit")
        if fit is None:
            self._waiting = waiting + self._waiting  # still waiting for figures
            return None
        self.figures_latency_s.extend(fit.done_s - a for a in waiting)
        self.last_fit = fit
        return fit

    def fit(self) -> _Fit | None:
        """A running fit of the accepted frames, waited for (None: no figures yet)."""
        self.poll_fit(wait=True)
        self.start_fit()
        return self.poll_fit(wait=True)

    def _fit_on(self, times, poses, fiducials, image_size) -> _Fit | None:
        """Fit ImageToProbe on these accepted frames: the running figures (None: cannot yet)."""
        from uscal.calib.nwire.calibrate import calibrate_nwire
        from uscal.calib.nwire.options import NWireOptions
        from uscal.calib.nwire.uncertainty import add_uncertainty
        from uscal.trackers.sequence import TrackedSequence

        start = time.perf_counter()
        n = len(times)
        w, h = image_size
        sequence = TrackedSequence(
            timestamps_s=np.asarray(times),
            # the detections are given: the images are not read again, only their size
            images=np.broadcast_to(np.zeros((1, h, w), np.uint8), (n, h, w)),
            transforms={"ProbeToReference": np.asarray(poses)},
            transform_valid={"ProbeToReference": np.ones(n, dtype=bool)},
        )
        cfg = self.config
        try:
            options = NWireOptions(
                segmentation=cfg.segmentation,
                refine_phantom="off",
                phantom_to_reference_error_mm=cfg.phantom_to_reference_error_mm,
            )
            result = calibrate_nwire(
                sequence, cfg.phantom, cfg.phantom_to_reference, options, fiducials=list(fiducials)
            )
            result = add_uncertainty(
                result, phantom_to_reference_error_mm=cfg.phantom_to_reference_error_mm
            )
        except UscalError as exc:  # too few or degenerate frames so far: no figures yet
            logger.debug("running fit on %d frames: %s", n, exc)
            return None
        done = time.perf_counter()
        radius = result.uncertainty["radius95_mm"]["centre"] if result.uncertainty else math.nan
        return _Fit(
            float(result.calibration.reprojection.rms_mm), float(result.calibration.pre3d.mean_mm),
            float(radius), n, done - start, done,
        )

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


def _schedule_fit(
    session: LiveCalibration, options: LiveOptions, state: dict, *, final: bool
) -> None:
    """Collect a finished running fit; start the next one when it is due.

    The next fit starts ``max(update_s, 2 d)`` after the last one took ``d`` seconds,
    so fitting takes at most a third of the time. ``final``: wait for the fit under
    way, then fit every accepted frame and wait for it.
    """
    fit = session.poll_fit(wait=final)
    if fit is not None:
        state["next_fit"] = time.perf_counter() + max(options.update_s, 2.0 * fit.duration_s)
    due = final or time.perf_counter() >= state["next_fit"]
    if (
        not session.fitting and due and session.accepted >= options.min_fit_frames
        and session.accepted > state["fitted"]
    ):
        state["fitted"] = session.accepted
        session.start_fit()
        if final:
            session.poll_fit(wait=True)
        else:
            state["next_fit"] = time.perf_counter() + options.update_s  # until it is done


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
    state = {"next_fit": start, "fitted": 0}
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
            _schedule_fit(session, options, state, final=False)
            reason = _stop_reason(session, options, elapsed)
            if on_update is not None:
                on_update(session.figures(elapsed, stream.counts(receiver.malformed)))
        if not live:  # the stream has ended: figures of every accepted frame
            _schedule_fit(session, options, state, final=True)
    except KeyboardInterrupt:
        reason = "interrupted (Ctrl-C)"
    if not reason:
        reason = receiver.end_reason or "end of stream"
    elapsed = time.perf_counter() - start
    figures = session.figures(elapsed, stream.counts(receiver.malformed))
    return LiveOutcome(reason, figures, not live)
