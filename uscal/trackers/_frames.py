"""Whole frames out of a stream of decoded pixel bytes, as they are decoded (internal).

The reader (:mod:`uscal.trackers._reading`) hands the bytes of the pixel data,
in file order, to a :class:`FrameSink`: it gives the place where the next
bytes go (:meth:`FrameSink.view`, never across the end of a frame) and is told
how many came (:meth:`FrameSink.advance`). At the end of each frame the sink
makes it an MF grey ``(H, W)`` uint8 image (colour to BT.601 luma, flipped from
the file's orientation, exactly as the whole-array path does) and passes it to
``on_frame(index, image)``, so that work on a frame (N-fiducial detection) can
start while the next ones are still being inflated. With ``keep=True`` the
frames are written straight into the final ``(N, H, W)`` array (one copy of
the pixels, read once); with ``keep=False`` only the frame being decoded is
held, and each frame handed out is a new array the consumer owns.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from uscal.trackers._plus_keys import _LUMA, _ORIENTATION

FrameCallback = Callable[[int, NDArray[np.uint8]], None]
"""``on_frame(index, image)``: frame ``index`` (0-based) as an MF grey (H, W) uint8 image."""


def grey_frame(colour: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(H, W, C) RGB(A) -> (H, W) grey uint8 (ITU-R BT.601 luma, rounded)."""
    grey = colour[..., :3].astype(np.float32) @ _LUMA
    np.clip(np.rint(grey), 0, 255, out=grey)
    return grey.astype(np.uint8)


def orientation_flips(orientation: str) -> tuple[bool, bool] | None:
    """(flip rows, flip columns) from a PLUS orientation to MF; None when not one."""
    match = _ORIENTATION.match(orientation.strip().upper())
    if match is None:
        return None
    return match.group(2) == "N", match.group(1) == "U"


def flip_frame(frame: NDArray[np.uint8], rows: bool, cols: bool) -> None:
    """Flip one (H, W) frame in place (rows first, as the whole-array path)."""
    if rows:
        frame[:] = frame[::-1].copy()
    if cols:
        frame[:] = frame[:, ::-1].copy()


class FrameSink:
    """Receives the decoded pixel bytes in order and hands out each frame once complete.

    Parameters
    ----------
    width, height, channels, n_frames : int
        The pixel layout of the file (``channels`` 1, 3 or 4).
    flips : (bool, bool)
        Flip rows, flip columns (:func:`orientation_flips`).
    on_frame : callable, optional
        Called with each frame once decoded, in order.
    keep : bool
        Keep every frame in :attr:`images` (N, H, W).
    """

    def __init__(
        self,
        *,
        width: int,
        height: int,
        channels: int,
        n_frames: int,
        flips: tuple[bool, bool],
        on_frame: FrameCallback | None,
        keep: bool,
    ) -> None:
        self.shape = (height, width)
        self.channels = channels
        self.frame_bytes = width * height * channels
        self.n_frames = n_frames
        self.flips = flips
        self.on_frame = on_frame
        self.keep = keep
        self.images: NDArray[np.uint8] | None = None
        self._flat: NDArray[np.uint8] | None = None
        self._frame: NDArray[np.uint8] | None = None
        self._allocated = False
        self.index = 0  # the frame being decoded
        self._filled = 0  # its bytes decoded so far

    def _allocate(self) -> None:
        """The arrays, once the reader has checked the sizes against the file."""
        h, w = self.shape
        if self.keep:
            self.images = np.empty((self.n_frames, h, w), np.uint8)
        if self.keep and self.channels == 1:
            # decoded straight into the final array: the pixels exist once
            self._flat = self.images.reshape(-1)  # type: ignore[union-attr]
        else:
            self._frame = np.empty(self.frame_bytes, np.uint8)
        self._allocated = True

    def view(self, max_bytes: int) -> memoryview:
        """Where the next at most ``max_bytes`` decoded bytes go.

        Straight into the final array it may span frames (bounded chunks, few
        calls even for millions of tiny frames); into the frame buffer it ends
        with the current frame.
        """
        if not self._allocated:
            self._allocate()
        if self._flat is not None:
            start = self.index * self.frame_bytes + self._filled
            return memoryview(self._flat[start : start + max_bytes])
        if self._frame is None:  # handed on with the last frame: a new one
            self._frame = np.empty(self.frame_bytes, np.uint8)
        count = min(max_bytes, self.frame_bytes - self._filled)
        return memoryview(self._frame[self._filled : self._filled + count])

    def room(self, max_bytes: int) -> int:
        """How many of the next at most ``max_bytes`` decoded bytes :meth:`write` takes."""
        if not self._allocated:
            self._allocate()
        if self._flat is not None:
            return max_bytes
        return min(max_bytes, self.frame_bytes - self._filled)

    def write(self, chunk: bytes) -> None:
        """The next decoded bytes (at most :meth:`room`), copied into :meth:`view`; except a
        whole grey frame, not kept and not flipped, which is handed on as ``chunk`` itself
        (a read-only array: no copy of the pixels)."""
        whole = len(chunk) == self.frame_bytes > 0 and not self._filled
        if whole and self._flat is None and self.channels == 1 and not any(self.flips):
            self._frame = np.frombuffer(chunk, np.uint8)
        else:
            self.view(len(chunk))[:] = chunk
        self.advance(len(chunk))

    def advance(self, count: int) -> None:
        """``count`` bytes were written into the last :meth:`view`; hand on the frames completed."""
        self._filled += count
        while self.frame_bytes and self._filled >= self.frame_bytes and self.index < self.n_frames:
            self._filled -= self.frame_bytes
            self._finish_frame()

    def _finish_frame(self) -> None:
        i = self.index
        h, w = self.shape
        if self._flat is not None and self.images is not None:
            frame = self.images[i]
        else:
            assert self._frame is not None
            if self.channels > 1:
                frame = grey_frame(self._frame.reshape(h, w, self.channels))
            else:  # the buffer itself: the next frame is decoded into a new one
                frame, self._frame = self._frame.reshape(h, w), None
        flip_frame(frame, *self.flips)
        if self.images is not None and self._flat is None:
            self.images[i] = frame
            frame = self.images[i]
        self.index += 1
        if self.on_frame is not None:
            self.on_frame(i, frame)
