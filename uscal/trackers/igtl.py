"""OpenIGTLink transport of a tracked ultrasound stream, as PlusServer sends it.

What PlusServer sends for each tracked frame (``vtkPlusOpenIGTLinkServer``):
an ``IMAGE`` message (device name ``Image`` by default: one 8-bit slice, the
B-mode frame in PLUS's MF orientation) and one ``TRANSFORM`` message per
configured transform, the device name being the PLUS transform name
(``ProbeToTracker``, ``ReferenceToTracker`` or ``ProbeToReference``); every
message carries the frame's timestamp in its OpenIGTLink header. With
``SendValidTransformsOnly="TRUE"`` (PLUS's default) a transform whose status is
invalid is not sent at all, so a missing pose is a gap in the stream, not a
flagged message.

Two halves, no calibration in either:

- :class:`uscal.trackers.igtl_server.SequenceServer` streams a
  :class:`TrackedSequence` that way at its frame rate (or a chosen one), for
  ``uscal simulate serve`` and the tests;
- :class:`MessageReceiver` takes *every* message off a client socket in a
  thread into a FIFO queue (pyigtl's ``OpenIGTLinkClient`` keeps only the
  latest message per device name, which silently loses frames), and
  :class:`TrackedStream` pairs the images with poses by timestamp: each
  transform stream is interpolated at the image time + lag
  (:func:`uscal.trackers.interpolate.interpolate_poses`) between two
  consecutive samples of that stream, so an image whose pose was not sent has
  none. Malformed messages (bad CRC, a body pyigtl cannot unpack, an image
  that is not 8-bit 2-D) are counted and skipped.

Message packing and parsing are pyigtl's (``MessageBase.parse_header``,
``unpack``, ``pack``); only the receive loop is ours.

References
----------
OpenIGTLink protocol v2/v3, http://openigtlink.org/protocols (header: 58
bytes, big endian, CRC-64 ECMA-182 of the body). PLUS ``PlusServer``
configuration, ``SendValidTransformsOnly``.
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError
from uscal.trackers.interpolate import interpolate_poses
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "DEFAULT_TRANSFORM_SETS",
    "MessageReceiver",
    "PairedFrame",
    "ReceivedMessage",
    "StreamCounts",
    "TrackedStream",
    "connect",
    "send_transform",
]

logger = logging.getLogger(__name__)

HEADER_SIZE = 58
"""Bytes of an OpenIGTLink header (version, type, device, timestamp, body size, CRC)."""

MAX_BODY_BYTES = 256 * 1024 * 1024
"""Largest message body accepted (a 4K RGB frame is 25 MB): a larger size is a corrupt header."""

DEFAULT_TRANSFORM_SETS: tuple[tuple[str, ...], ...] = (
    ("ProbeToTracker", "ReferenceToTracker"),
    ("ProbeToReference",),
)
"""The PLUS transforms a live calibration accepts, in order of preference."""

GAP_FACTOR = 1.5
"""A pose is interpolated only between consecutive samples of its stream: samples further
apart than this many median periods mean a pose in between was not sent."""


# ------------------------------------------------------------------ receiving


@dataclass(frozen=True, slots=True)
class ReceivedMessage:
    """One message taken off the socket.

    Attributes
    ----------
    kind : str
        OpenIGTLink message type (``"IMAGE"``, ``"TRANSFORM"``, ...).
    device : str
        Device name.
    timestamp_s : float
        Header timestamp, s.
    arrival_s : float
        ``time.perf_counter()`` when its last byte arrived (latency figures).
    image : (H, W) ndarray of uint8 or None
        IMAGE: the slice, MF orientation (row 0 at the top, as PLUS sends it).
    matrix : (4, 4) ndarray of float or None
        TRANSFORM: the matrix (float32 on the wire), mm.
    """

    kind: str
    device: str
    timestamp_s: float
    arrival_s: float
    image: NDArray[np.uint8] | None = None
    matrix: NDArray[np.float64] | None = None


class MalformedMessage(Exception):
    """A message whose body was read but cannot be used (the stream stays in step)."""


class _Closed(Exception):
    """The peer closed the connection."""


def _recv_exactly(sock: socket.socket, size: int) -> bytes:
    chunks, got = [], 0
    while got < size:
        chunk = sock.recv(min(size - got, 1 << 20))
        if not chunk:
            raise _Closed
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def read_message(sock: socket.socket) -> ReceivedMessage:
    """Read one whole message from a blocking socket.

    Raises
    ------
    MalformedMessage
        Bad CRC, unknown layout, an image that is not one 8-bit slice; its
        bytes were consumed, so the next message can be read.
    ConnectionError
        A header that cannot be followed (corrupt size) or the peer gone.
    """
    from pyigtl.messages import CRC64, MessageBase

    header = _recv_exactly(sock, HEADER_SIZE)
    try:
        fields = MessageBase.parse_header(header)
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConnectionError(f"unreadable OpenIGTLink header ({exc})") from None
    size = fields["body_size"]
    if size > MAX_BODY_BYTES:
        raise ConnectionError(f"OpenIGTLink body of {size} bytes announced: corrupt header")
    body = _recv_exactly(sock, size)
    arrival = time.perf_counter()
    kind, device = fields["message_type"], fields["device_name"]
    if CRC64(body) != int.from_bytes(header[50:58], "big"):
        raise MalformedMessage(f"{kind} {device}: CRC mismatch")
    if kind not in ("IMAGE", "TRANSFORM"):
        return ReceivedMessage(kind, device, fields["timestamp"], arrival)
    message = MessageBase.create_message(kind)
    try:
        message.unpack(fields, body)
    except Exception as exc:  # pyigtl raises struct.error, ValueError, NotImplementedError...
        raise MalformedMessage(f"{kind} {device}: cannot unpack ({type(exc).__name__})") from None
    if kind == "TRANSFORM":
        matrix = np.asarray(message.matrix, dtype=np.float64)
        return ReceivedMessage(kind, device, fields["timestamp"], arrival, matrix=matrix)
    image = np.asarray(message.image)
    if image.ndim == 3 and image.shape[0] == 1:
        image = image[0]
    if image.ndim != 2 or image.dtype != np.uint8:
        raise MalformedMessage(
            f"IMAGE {device}: not one 8-bit slice ({image.dtype}, shape {image.shape})"
        )
    return ReceivedMessage(kind, device, fields["timestamp"], arrival, image=image)


def connect(host: str, port: int, *, timeout_s: float = 5.0) -> socket.socket:
    """A TCP connection to an OpenIGTLink server.

    Raises
    ------
    InputError
        Nothing listens there (or the host is unknown) within ``timeout_s``.
    """
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputError(
            f"cannot connect to the OpenIGTLink server {host}:{port} ({reason}): is PlusServer "
            "(or uscal simulate serve) running there?"
        ) from None
    sock.settimeout(None)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


class MessageReceiver:
    """Takes every message off ``sock`` in a thread into an unbounded FIFO queue.

    Nothing is dropped: a slow consumer makes the queue grow instead. The
    queue yields :class:`ReceivedMessage` items and, once the connection has
    ended, ``None`` (then :attr:`end_reason` says why).
    """

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self._queue: queue.Queue[ReceivedMessage | None] = queue.Queue()
        self.malformed = 0
        self.malformed_reasons: Counter[str] = Counter()
        self.end_reason = ""
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="igtl-receiver", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        try:
            while not self._stopping.is_set():
                try:
                    self._queue.put(read_message(self._sock))
                except MalformedMessage as exc:
                    self.malformed += 1
                    self.malformed_reasons[str(exc)] += 1
        except _Closed:
            self.end_reason = "the server closed the connection"
        except (ConnectionError, OSError) as exc:
            self.end_reason = "stopped" if self._stopping.is_set() else f"connection lost ({exc})"
        finally:
            self._queue.put(None)

    def get(self, timeout_s: float) -> ReceivedMessage | bool | None:
        """The next message, ``None`` at the end of the stream, False when none came in time."""
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return False

    def get_nowait(self) -> ReceivedMessage | bool | None:
        """As :meth:`get` without waiting."""
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            return False

    @property
    def sock(self) -> socket.socket:
        """The connection (to send a result back on)."""
        return self._sock

    def stop(self) -> None:
        """Take no more messages (the one being read is still queued); the socket stays open."""
        self._stopping.set()

    def close(self) -> None:
        """Stop the thread and close the socket (idempotent)."""
        self._stopping.set()
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        self._thread.join(timeout=5.0)


def send_transform(sock: socket.socket, name: str, matrix: NDArray[np.float64]) -> None:
    """Send one TRANSFORM message (e.g. ``ImageToProbe`` back to PlusServer, as fCal does)."""
    from pyigtl import TransformMessage

    sock.sendall(TransformMessage(np.asarray(matrix), device_name=name).pack())


# ------------------------------------------------------------------ pairing


@dataclass(frozen=True, slots=True)
class PairedFrame:
    """One received image with its pose.

    Attributes
    ----------
    index : int
        Position among the received images (0-based), = frame of the saved capture.
    timestamp_s : float
        Image timestamp, s.
    arrival_s : float
        ``time.perf_counter()`` at its arrival.
    image : (H, W) ndarray of uint8
    probe_to_reference : (4, 4) ndarray of float or None
        Pose at image time + lag (None: no pose could be paired), mm.
    """

    index: int
    timestamp_s: float
    arrival_s: float
    image: NDArray[np.uint8]
    probe_to_reference: NDArray[np.float64] | None


@dataclass(frozen=True, slots=True)
class StreamCounts:
    """What the stream delivered and what could not be used.

    Attributes
    ----------
    images : int
        IMAGE messages of the image device kept (frames of the capture).
    paired, unpaired : int
        Images with and without a pose at image time + lag.
    dropped : int
        Frames missing from the image stream, from its timestamp gaps (a gap of
        ``k`` median periods, ``k >= 1.5``, counts ``round(k) - 1`` frames).
    malformed : int
        Messages counted and skipped: unreadable, out of time order, another
        image size.
    devices : dict of str to int
        Messages per ``"TYPE device"`` seen.
    """

    images: int
    paired: int
    unpaired: int
    dropped: int
    malformed: int
    devices: dict[str, int]


@dataclass(slots=True)
class _PoseTrack:
    times_s: list[float] = field(default_factory=list)
    matrices: list[NDArray[np.float64]] = field(default_factory=list)

    def add(self, t: float, matrix: NDArray[np.float64]) -> bool:
        if self.times_s and t <= self.times_s[-1]:
            return False
        self.times_s.append(t)
        self.matrices.append(matrix)
        return True

    def max_gap_s(self) -> float:
        if len(self.times_s) < 2:
            return 0.0
        return GAP_FACTOR * float(np.median(np.diff(self.times_s)))

    def at(self, query_s: NDArray[np.float64], lag_s: float) -> tuple[NDArray, NDArray]:
        """Poses at ``query_s + lag_s``, from the samples around those times only."""
        t = np.asarray(self.times_s)
        if len(query_s) == 0 or len(t) == 0:
            return interpolate_poses(t, np.zeros((len(t), 4, 4)), np.ones(len(t), bool),
                                     query_s, lag_s=lag_s)
        # the bracketing samples of every query are inside [first - 1, last + 1]: a window
        # keeps a long session's pairing O(batch) instead of O(session)
        lo = max(int(np.searchsorted(t, query_s.min() + lag_s)) - 1, 0)
        hi = min(int(np.searchsorted(t, query_s.max() + lag_s, side="right")) + 1, len(t))
        stack = np.asarray(self.matrices[lo:hi])
        return interpolate_poses(
            t[lo:hi], stack, np.ones(hi - lo, bool), query_s, lag_s=lag_s,
            max_gap_s=self.max_gap_s(),
        )


def parse_transform_devices(texts: list[str] | None) -> tuple[tuple[str, str], ...] | None:
    """``DEVICE`` or ``DEVICE=AToB`` texts as (device, PLUS name) pairs; None = the defaults.

    Raises
    ------
    InputError
        A name that is not a PLUS transform name ``AToB``.

    Examples
    --------
    >>> parse_transform_devices(["Probe=ProbeToTracker", "ReferenceToTracker"])
    (('Probe', 'ProbeToTracker'), ('ReferenceToTracker', 'ReferenceToTracker'))
    """
    if not texts:
        return None
    pairs = []
    for text in texts:
        device, _, name = text.partition("=")
        name = name or device
        if not device or "To" not in name.strip("To"):
            raise InputError(
                f"--transform-device {text!r}: give DEVICE or DEVICE=AToB with a PLUS transform "
                "name such as ProbeToTracker"
            )
        pairs.append((device, name))
    return tuple(pairs)


class TrackedStream:
    """Images and poses of a live stream, paired by timestamp.

    Parameters
    ----------
    image_device : str
        Device name of the IMAGE messages.
    transform_devices : tuple of (device, PLUS name), optional
        The TRANSFORM devices that give ProbeToReference; default: PLUS's
        ``ProbeToTracker`` + ``ReferenceToTracker`` when both are seen, else
        ``ProbeToReference`` (:data:`DEFAULT_TRANSFORM_SETS`).
    lag_s : float, s
        Tracker lag: an image taken at ``t`` gets the poses at ``t + lag_s``.
    """

    def __init__(
        self,
        image_device: str = "Image",
        transform_devices: tuple[tuple[str, str], ...] | None = None,
        *,
        lag_s: float = 0.0,
    ) -> None:
        self.image_device = image_device
        if transform_devices is None:
            self._candidates = tuple(tuple((n, n) for n in s) for s in DEFAULT_TRANSFORM_SETS)
        else:
            self._candidates = (tuple(transform_devices),)
        self.lag_s = float(lag_s)
        self.chosen: tuple[tuple[str, str], ...] | None = None
        self._tracks: dict[str, _PoseTrack] = {}
        self._times: list[float] = []
        self._arrivals: list[float] = []
        self._images: list[NDArray[np.uint8]] = []
        self._next = 0  # first image not yet paired
        self.paired = 0
        self.unpaired = 0
        self.malformed = 0
        self.devices: Counter[str] = Counter()
        self.ended = False

    # ---------------------------------------------------------------- input

    def add(self, message: ReceivedMessage) -> None:
        """Take one message (images of another device or size are counted, not kept)."""
        self.devices[f"{message.kind} {message.device}"] += 1
        if message.kind == "IMAGE" and message.device == self.image_device:
            image = message.image
            assert image is not None
            if (self._times and message.timestamp_s <= self._times[-1]) or (
                self._images and image.shape != self._images[0].shape
            ):
                self.malformed += 1
                return
            self._times.append(message.timestamp_s)
            self._arrivals.append(message.arrival_s)
            self._images.append(image)
        elif message.kind == "TRANSFORM" and message.matrix is not None:
            track = self._tracks.setdefault(message.device, _PoseTrack())
            if not track.add(message.timestamp_s, message.matrix):
                self.malformed += 1

    def end(self) -> None:
        """The stream is over: the remaining images are paired with what there is."""
        self.ended = True

    # ---------------------------------------------------------------- state

    @property
    def first_arrival_s(self) -> float:
        """``time.perf_counter()`` at the first image's arrival (NaN before it)."""
        return self._arrivals[0] if self._arrivals else float("nan")

    @property
    def last_arrival_s(self) -> float:
        """``time.perf_counter()`` at the last image's arrival (NaN before it)."""
        return self._arrivals[-1] if self._arrivals else float("nan")

    @property
    def n_images(self) -> int:
        """Images received (and kept)."""
        return len(self._images)

    def has_transforms(self) -> bool:
        """Whether every device of one accepted transform set has sent a sample."""
        return self._choose() is not None

    def seen(self) -> str:
        """The devices seen so far, for messages (``"IMAGE Image x10, ..."``)."""
        if not self.devices:
            return "no message at all"
        return ", ".join(f"{name} x{count}" for name, count in sorted(self.devices.items()))

    def expected(self) -> str:
        """The transform devices expected, for messages."""
        return " or ".join("+".join(d for d, _ in s) for s in self._candidates)

    def _choose(self) -> tuple[tuple[str, str], ...] | None:
        if self.chosen is None:
            for candidate in self._candidates:
                if all(device in self._tracks for device, _ in candidate):
                    self.chosen = candidate
                    break
        return self.chosen

    def counts(self, malformed_messages: int = 0) -> StreamCounts:
        """The counts so far (``malformed_messages``: the receiver's own count)."""
        return StreamCounts(
            images=self.n_images,
            paired=self.paired,
            unpaired=self.unpaired,
            dropped=_dropped_frames(np.asarray(self._times)),
            malformed=self.malformed + malformed_messages,
            devices=dict(self.devices),
        )

    # ---------------------------------------------------------------- pairing

    def pop_ready(self) -> list[PairedFrame]:
        """Images whose pose can now be decided (every one once the stream has ended)."""
        chosen = self._choose()
        if self._next >= len(self._times) or (chosen is None and not self.ended):
            return []
        times = np.asarray(self._times[self._next:])
        if chosen is None:
            ready = len(times)
        elif self.ended:
            ready = len(times)
        else:
            latest = min(self._tracks[d].times_s[-1] for d, _ in chosen)
            ready = int(np.searchsorted(times + self.lag_s, latest, side="right"))
        if ready == 0:
            return []
        poses, valid = self._probe_to_reference(times[:ready], chosen, self.lag_s)
        out = []
        for k in range(ready):
            i = self._next + k
            pose = poses[k] if valid[k] else None
            out.append(PairedFrame(i, self._times[i], self._arrivals[i], self._images[i], pose))
        self.paired += int(valid.sum())
        self.unpaired += int(ready - valid.sum())
        self._next += ready
        return out

    def _poses(
        self, query_s: NDArray[np.float64], chosen: tuple[tuple[str, str], ...], lag_s: float
    ) -> dict[str, tuple[NDArray[np.float64], NDArray[np.bool_]]]:
        """Each chosen transform (by PLUS name) at ``query_s + lag_s``: (matrices, valid)."""
        return {name: self._tracks[device].at(query_s, lag_s) for device, name in chosen}

    def _probe_to_reference(
        self, query_s: NDArray[np.float64], chosen: tuple[tuple[str, str], ...] | None,
        lag_s: float,
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """ProbeToReference at ``query_s + lag_s`` through the transform repository."""
        if chosen is None:
            return np.full((len(query_s), 4, 4), np.nan), np.zeros(len(query_s), bool)
        from uscal.trackers.repository import frame_transforms

        poses = self._poses(query_s, chosen, lag_s)
        sequence = TrackedSequence(
            timestamps_s=query_s,
            transforms={name: np.where(ok[:, None, None], m, np.eye(4))
                        for name, (m, ok) in poses.items()},
            transform_valid={name: ok for name, (_, ok) in poses.items()},
        )
        return frame_transforms(sequence, "ProbeToReference")

    def to_sequence(self, *, source: str | None = None) -> TrackedSequence:
        """Every received image with each chosen transform at image time (lag not applied).

        As PLUS records a capture: the lag stays a property of the calibration
        (``uscal nwire --tracker-lag``), not of the file.
        """
        if not self._images:
            raise InputError("no image was received: nothing to save")
        times = np.asarray(self._times)
        chosen = self._choose() or ()
        transforms, valid = {}, {}
        for name, (matrices, ok) in self._poses(times, chosen, 0.0).items():
            transforms[name] = np.where(ok[:, None, None], matrices, np.eye(4))
            valid[name] = ok
        return TrackedSequence(
            timestamps_s=times,
            images=np.stack(self._images),
            transforms=transforms,
            transform_valid=valid,
            header_fields={"UltrasoundImageOrientation": "MF"},
            source=source,
        )


def _dropped_frames(times_s: NDArray[np.float64]) -> int:
    """Frames missing from a stream of times: gaps of ``k >= 1.5`` median periods."""
    if len(times_s) < 3:
        return 0
    steps = np.diff(times_s)
    period = float(np.median(steps))
    if period <= 0:
        return 0
    ratio = steps / period
    return int(np.sum(np.where(ratio >= GAP_FACTOR, np.rint(ratio) - 1, 0)))
