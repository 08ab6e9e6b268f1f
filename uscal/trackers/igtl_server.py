"""A PlusServer-like OpenIGTLink server streaming one tracked capture.

For each frame, as ``vtkPlusOpenIGTLinkServer`` does: an IMAGE message (device
``Image``, the 8-bit slice in MF orientation) and one TRANSFORM message per
transform, its PLUS name as the device name, all with the frame's timestamp in
the header; an invalid pose is not sent (``SendValidTransformsOnly="TRUE"``,
PLUS's default). Packing is pyigtl's. The receiving side is
:mod:`uscal.trackers.igtl`.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError
from uscal.trackers.igtl import MessageReceiver, ReceivedMessage
from uscal.trackers.sequence import TrackedSequence

__all__ = ["SequenceServer", "ServeOptions", "ServeReport"]


@dataclass(frozen=True, slots=True)
class ServeOptions:
    """How :class:`SequenceServer` streams a capture.

    Attributes
    ----------
    host : str
        Interface to listen on (``127.0.0.1``: this machine only).
    port : int
        TCP port (0: any free one, see :attr:`SequenceServer.port`).
    rate_hz : float or None
        Frames per second; None: the capture's own timing.
    transforms : tuple of str or None
        PLUS transforms to send per frame (None: every one the capture holds).
    rename : mapping of str to str
        Device names to send instead (``{"Image": "US"}``).
    stop_after : int or None
        Close the connection after this many frames (a server that goes away).
    drop_every, drop_pose_every : int or None
        Leave out the IMAGE (or the TRANSFORMs) of every k-th frame.
    accept_timeout_s : float or None
        How long to wait for a client (None: for ever).
    linger_s : float
        After the last frame the server stops sending (a half close: the
        client sees the end of the stream) and waits this long for the client
        to send its result back and close.
    """

    host: str = "127.0.0.1"
    port: int = 18944
    rate_hz: float | None = None
    transforms: tuple[str, ...] | None = None
    rename: Mapping[str, str] = field(default_factory=dict)
    stop_after: int | None = None
    drop_every: int | None = None
    drop_pose_every: int | None = None
    accept_timeout_s: float | None = None
    linger_s: float = 30.0


@dataclass(frozen=True, slots=True)
class ServeReport:
    """What one client got: frames sent, and the transforms it sent back (by device name)."""

    frames_sent: int
    client_gone: bool
    received: dict[str, NDArray[np.float64]]


class SequenceServer:
    """A PlusServer-like OpenIGTLink server streaming one :class:`TrackedSequence`.

    The socket listens from construction (``port=0`` picks a free one, read
    :attr:`port`); :meth:`serve_one` waits for a client and streams every
    frame to it, then closes the connection.
    """

    def __init__(self, sequence: TrackedSequence, options: ServeOptions = ServeOptions()) -> None:
        if not sequence.has_images:
            raise InputError(f"{sequence.source or 'capture'}: has no images to stream")
        self.sequence = sequence
        self.options = options
        names = options.transforms if options.transforms is not None else sequence.transform_names
        self._poses = _poses_to_send(sequence, tuple(names))
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((options.host, options.port))
        except OSError as exc:
            self._listener.close()
            raise InputError(
                f"cannot listen on {options.host}:{options.port} ({exc.strerror or exc})"
            ) from None
        self._listener.listen(1)
        self.port: int = self._listener.getsockname()[1]

    def close(self) -> None:
        """Stop listening."""
        self._listener.close()

    def serve_one(self) -> ServeReport:
        """Wait for one client, stream the capture to it, close the connection.

        Raises
        ------
        InputError
            No client came within ``accept_timeout_s``.
        """
        self._listener.settimeout(self.options.accept_timeout_s)
        try:
            client, _ = self._listener.accept()
        except TimeoutError:
            raise InputError(
                f"no client connected to port {self.port} within "
                f"{self.options.accept_timeout_s:g} s"
            ) from None
        client.settimeout(None)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        back = MessageReceiver(client)
        sent, gone, linger = [0], False, 0.0
        try:
            self._stream(client, sent)
            if self.options.stop_after is None:
                client.shutdown(socket.SHUT_WR)  # end of stream; the client may still answer
                linger = self.options.linger_s
        except OSError:
            gone = True
        finally:
            received = _drain(back, linger)
            back.close()
        return ServeReport(sent[0], gone, received)

    def _stream(self, client: socket.socket, sent: list[int]) -> None:
        """Send the frames at their times, counting them in ``sent[0]``."""
        from pyigtl import ImageMessage, TransformMessage

        seq, opt = self.sequence, self.options
        times = np.asarray(seq.timestamps_s, dtype=np.float64)
        shift = 0.0 if times.min() >= 0 else float(np.ceil(-times.min()))  # IGTL time is unsigned
        n = seq.n_frames if opt.stop_after is None else min(opt.stop_after, seq.n_frames)
        image_name = opt.rename.get("Image", "Image")
        start = time.perf_counter()
        for i in range(n):
            due = i / opt.rate_hz if opt.rate_hz else times[i] - times[0]
            delay = start + due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            stamp = float(times[i] + shift)
            packets = []
            if not (opt.drop_every and (i + 1) % opt.drop_every == 0):
                image = np.ascontiguousarray(seq.images[i])[np.newaxis]  # (k, j, i) = (1, H, W)
                packets.append(ImageMessage(image, timestamp=stamp, device_name=image_name).pack())
            if not (opt.drop_pose_every and (i + 1) % opt.drop_pose_every == 0):
                for name, (stack, valid) in self._poses.items():
                    if valid[i]:  # SendValidTransformsOnly: an invalid pose is not sent
                        device = opt.rename.get(name, name)
                        message = TransformMessage(stack[i], timestamp=stamp, device_name=device)
                        packets.append(message.pack())
            client.sendall(b"".join(packets))
            sent[0] = i + 1


def _poses_to_send(
    sequence: TrackedSequence, names: tuple[str, ...]
) -> dict[str, tuple[NDArray[np.float64], NDArray[np.bool_]]]:
    """Per-frame matrices and validity of each transform to send (through the repository)."""
    from uscal.trackers.repository import frame_transforms

    out = {}
    for name in names:
        if name in sequence.transforms:
            out[name] = (sequence.transforms[name], np.asarray(sequence.transform_valid[name]))
        else:
            try:
                out[name] = frame_transforms(sequence, name)
            except Exception as exc:  # NoTransformPathError, InputError
                have = ", ".join(sequence.transform_names) or "none"
                raise InputError(f"cannot send {name}: {exc} (the capture has: {have})") from None
    return out


def _drain(receiver: MessageReceiver, linger_s: float) -> dict[str, NDArray[np.float64]]:
    """The TRANSFORMs a client sends (latest per device) until it closes or ``linger_s`` ends."""
    out: dict[str, NDArray[np.float64]] = {}
    end = time.perf_counter() + linger_s
    while True:
        item = receiver.get(max(end - time.perf_counter(), 0.0)) if linger_s else (
            receiver.get_nowait())
        if item is None or item is False:
            return out
        if isinstance(item, ReceivedMessage) and item.matrix is not None:
            out[item.device] = item.matrix
