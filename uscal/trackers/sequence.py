"""The tracked sequence: images, timestamps and named transforms per frame.

A :class:`TrackedSequence` is what a PLUS sequence file (.igs.mha, .mhd,
.igs.nrrd) or a tracker export holds. Images are stored in the PLUS "MF"
orientation (``u`` = column, ``v`` = row); a file written in another
orientation is flipped on read and the original orientation is recorded.
Transforms follow PLUS: ``AToB`` maps points of frame A into frame B,
``p_B = AToB @ p_A``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError


@dataclass(frozen=True, slots=True)
class TrackedSequence:
    """Images, timestamps and named per-frame transforms of one recording.

    Attributes
    ----------
    timestamps_s : (N,) ndarray of float, s
        The (filtered) ``Timestamp`` of each frame.
    images : (N, H, W) ndarray of uint8, or None
        B-mode frames in MF orientation; None for a tracker-only sequence.
    image_valid : (N,) ndarray of bool
        ``ImageStatus`` (or ``Status``) OK per frame; False for dummy frames.
    transforms : mapping of str to (N, 4, 4) ndarray of float
        Per-frame transforms by PLUS name (``"ProbeToTracker"``), mm.
    transform_valid : mapping of str to (N,) ndarray of bool
        Validity per frame: the file's status was OK *and* the matrix passed
        the checks (finite, a proper rotation up to a rounding defect of 1e-2,
        :data:`uscal.trackers.se3.GROSS_ROTATION_DEFECT`).
    raw_transforms : mapping of str to (N, 4, 4) ndarray of float
        The matrices as the file holds them, for the transforms whose rotations
        were projected to the nearest rotation on reading (``transforms`` holds
        the projected ones, which every computation uses); writers write these,
        so a round trip is lossless.
    rotation_defects : mapping of str to (N,) ndarray of float
        Per frame, the rotation defect of the matrix as read
        (:func:`uscal.trackers.se3.rotation_defect`; NaN where not finite).
    orientation : str
        ``UltrasoundImageOrientation`` of the file as read ("MF", "MFA", "UF", ...);
        images here are always MF.
    frame_fields : mapping of str to tuple of str
        Other per-frame fields, raw text per frame ("" where a frame lacks it),
        kept for lossless round trips (``FrameNumber``, ``UnfilteredTimestamp``...).
    header_fields : mapping of str to str
        Other global header fields, raw text, kept for round trips.
    notes : tuple of str
        What the reader noticed and recorded (an orientation flip, stray bytes
        after the pixel data, transforms marked invalid and why).
    source : str or None
        The file it was read from, for messages.
    """

    timestamps_s: NDArray[np.float64]
    images: NDArray[np.uint8] | None = None
    image_valid: NDArray[np.bool_] | None = None
    transforms: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    transform_valid: Mapping[str, NDArray[np.bool_]] = field(default_factory=dict)
    raw_transforms: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    rotation_defects: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    orientation: str = "MF"
    frame_fields: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    header_fields: Mapping[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    source: str | None = None

    def __post_init__(self) -> None:
        n = len(self.timestamps_s)
        if self.images is not None and (self.images.ndim != 3 or self.images.shape[0] != n):
            raise InputError(
                f"images must have shape ({n}, H, W) for {n} timestamps, got {self.images.shape}"
            )
        if self.image_valid is None:
            object.__setattr__(
                self, "image_valid", np.full(n, self.images is not None, dtype=bool)
            )
        elif len(self.image_valid) != n:
            raise InputError(f"image_valid must have {n} entries, got {len(self.image_valid)}")
        for name, stack in self.transforms.items():
            if stack.shape != (n, 4, 4):
                raise InputError(f"transform {name} must have shape ({n}, 4, 4), got {stack.shape}")
            valid = self.transform_valid.get(name)
            if valid is None or valid.shape != (n,):
                raise InputError(f"transform {name} needs a validity array of shape ({n},)")
        for name, stack in self.raw_transforms.items():
            if name not in self.transforms or stack.shape != (n, 4, 4):
                raise InputError(f"raw transform {name} must match a transform of ({n}, 4, 4)")
        for name, defect in self.rotation_defects.items():
            if name not in self.transforms or defect.shape != (n,):
                raise InputError(f"rotation defects of {name} must have shape ({n},)")

    def largest_rotation_defects(self) -> dict[str, float]:
        """Largest finite rotation defect per transform as read (0.0 when none is known)."""
        out: dict[str, float] = {}
        for name in self.transforms:
            defect = self.rotation_defects.get(name)
            finite = defect[np.isfinite(defect)] if defect is not None else np.empty(0)
            out[name] = float(finite.max()) if len(finite) else 0.0
        return out

    @property
    def n_frames(self) -> int:
        """Number of frames N."""
        return len(self.timestamps_s)

    @property
    def has_images(self) -> bool:
        """True when the sequence carries pixel data (not tracker-only)."""
        return self.images is not None

    @property
    def image_size(self) -> tuple[int, int] | None:
        """``(width, height)`` in px of the images, or None for a tracker-only sequence."""
        if self.images is None:
            return None
        return int(self.images.shape[2]), int(self.images.shape[1])

    @property
    def transform_names(self) -> tuple[str, ...]:
        """Names of the per-frame transforms present, in file order."""
        return tuple(self.transforms)

    def select_frames(self, frames: slice | Sequence[int] | NDArray[np.integer]) -> TrackedSequence:
        """A sequence of the chosen frames (a slice keeps views of the arrays, no copy).

        Parameters
        ----------
        frames : slice or sequence of int
            0-based frame indices (``slice(10, 20)`` = frames 10..19).

        Returns
        -------
        TrackedSequence
            Same fields, restricted to ``frames``; header fields, orientation,
            notes and source are kept.
        """
        index: slice | NDArray[np.intp]
        if isinstance(frames, slice):
            index = frames
        else:
            index = np.asarray(frames, dtype=np.intp)
            if index.ndim != 1:
                raise InputError(f"frames must be a slice or 1-D indices, got shape {index.shape}")
            if len(index) and (index.min() < -self.n_frames or index.max() >= self.n_frames):
                raise InputError(f"frame index out of range for {self.n_frames} frames")
        picked = np.arange(self.n_frames)[index]
        valid = self.image_valid
        assert valid is not None
        return TrackedSequence(
            timestamps_s=self.timestamps_s[index],
            images=None if self.images is None else self.images[index],
            image_valid=valid[index],
            transforms={k: v[index] for k, v in self.transforms.items()},
            transform_valid={k: v[index] for k, v in self.transform_valid.items()},
            raw_transforms={k: v[index] for k, v in self.raw_transforms.items()},
            rotation_defects={k: v[index] for k, v in self.rotation_defects.items()},
            orientation=self.orientation,
            frame_fields={k: tuple(v[i] for i in picked) for k, v in self.frame_fields.items()},
            header_fields=dict(self.header_fields),
            notes=self.notes,
            source=self.source,
        )
