"""Tracking the cross-section through a stack of images: segmentation + tracker.

Per frame the tracker predicts, the segmentation looks for the cross-section
near the prediction (gating), and the tracker updates with what it found or
with ``None``. A gap of at most ``max_gap_frames`` frames without a
measurement is *bridged* by the tracker's prediction (smoothed when asked);
after a longer gap the frames of the gap are *lost*, the tracker stops, and
it restarts at the next frame where the cross-section is found anywhere in
the image. Frames before the first and after the last measurement of a run
are lost too (nothing on that side to bridge to).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal._options import with_fields
from uscal._progress import progress
from uscal.shape.filters import Track, rts_smooth
from uscal.shape.options import ShapeOptions
from uscal.shape.registry import ShapeFilter, make_tracker, shape_filter, smoothable_names
from uscal.shape.segmentation import CrossSection, SegmentationOptions, measure_cross_section

log = logging.getLogger(__name__)

__all__ = ["STATUSES", "ImageTrack", "describe_frames", "make_tracker", "measure_all",
           "track_images"]

STATUSES = ("measured", "bridged", "lost")


@dataclass(frozen=True, slots=True)
class ImageTrack:
    """The cross-section's centre over a sweep, in image pixels.

    Attributes
    ----------
    positions_px : (N, 2) ndarray of float
        Tracked centre ``(u, v)`` (posterior, or smoothed); NaN where lost.
    covariances_px2 : (N, 2, 2) ndarray of float
        Its covariance; NaN where lost.
    prior_px : (N, 2) ndarray of float
        The one-step prediction for each frame (NaN where the tracker was not running).
    measurements_px : (N, 2) ndarray of float
        Segmented centroids; NaN where nothing was found.
    status : (N,) ndarray of str
        "measured", "bridged" or "lost".
    method : str
        "kf", "akf" or "pf", with "+rts" when smoothed.
    segments : tuple of (start, stop)
        Frame ranges ``[start, stop)`` of each uninterrupted run of the tracker.
    """

    positions_px: NDArray[np.float64]
    covariances_px2: NDArray[np.float64]
    prior_px: NDArray[np.float64]
    measurements_px: NDArray[np.float64]
    status: NDArray[np.str_]
    method: str
    segments: tuple[tuple[int, int], ...]

    @property
    def n_frames(self) -> int:
        return len(self.status)

    def frames_with(self, status: str) -> NDArray[np.intp]:
        """Indices of the frames with ``status``."""
        return np.flatnonzero(self.status == status)


def describe_frames(frames: ArrayLike) -> str:
    """``[3, 4, 5, 9]`` -> ``"3-5, 9"`` (runs of consecutive frame indices)."""
    idx = np.asarray(frames, dtype=int)
    if idx.size == 0:
        return "none"
    breaks = np.flatnonzero(np.diff(idx) != 1)
    starts = np.r_[idx[0], idx[breaks + 1]]
    stops = np.r_[idx[breaks], idx[-1]]
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in zip(starts, stops))


def track_images(
    images: ArrayLike,
    options: ShapeOptions | None = None,
    *,
    image_valid: ArrayLike | None = None,
    show_progress: bool | None = None,
    **fields: Any,
) -> ImageTrack:
    """Segment and track the catheter's cross-section through ``images``.

    Parameters
    ----------
    images : (N, H, W) array_like, uint8 or float
        The transverse frames (MF: u = column, v = row).
    options : ShapeOptions, optional
        The tracker (``method``, ``tracker_options``, ``seed``), the
        segmentation, ``initial_px``, ``max_gap_frames`` and ``smooth``
        (``max_lost_fraction`` is not used here).
    image_valid : (N,) array_like of bool, optional
        False for frames without a usable image (treated as "nothing found").
    show_progress : bool, optional
        Progress bar (default: on a TTY).
    **fields
        Fields of :class:`~uscal.shape.options.ShapeOptions` that replace those of ``options``.

    Returns
    -------
    ImageTrack

    Raises
    ------
    InputError
        Unknown method, smoothing a pf track, bad shapes.
    """
    opts = with_fields(options, ShapeOptions, fields)
    method, smooth, initial_px = opts.method, opts.smooth, opts.initial_px
    max_gap_frames = opts.max_gap_frames
    entry, imgs, valid = _checked(images, opts, image_valid)
    n = len(imgs)
    seg = opts.segmentation or SegmentationOptions()
    gated = seg
    search = dataclasses.replace(seg, gate_px=None)
    tracker = entry.factory(seed=opts.seed, **(opts.tracker_options or {}))

    measurements = np.full((n, 2), np.nan)
    positions = np.full((n, 2), np.nan)
    covs = np.full((n, 2, 2), np.nan)
    prior = np.full((n, 2), np.nan)
    status = np.full(n, "lost", dtype="<U8")
    segments: list[tuple[int, int]] = []
    states: list[Any] = []
    noises: list[NDArray[np.float64]] = []
    start = -1
    last_measured = -1
    first_run = True

    def close(stop: int) -> None:
        """End the run [start, stop): keep frames up to the last measurement."""
        nonlocal start, states, noises
        end = last_measured + 1
        if start >= 0 and end > start:
            run = states[: end - start]
            track = _track_of(run, noises[: end - start], tracker, method)
            if smooth:
                track = rts_smooth(track)
            positions[start:end] = track.positions_px
            covs[start:end] = track.covariances[:, :2, :2]
            prior[start:end] = track.prior_positions_px
            segments.append((start, end))
        status[max(end, start if start >= 0 else 0) : stop] = "lost"
        start, states, noises = -1, [], []

    for k in progress(range(n), total=n, desc="tracking", enabled=show_progress):
        if start < 0:  # not running: search the whole image (or near the insertion point)
            near = first_run and initial_px is not None
            if not valid[k]:
                cs = None
            elif near:
                cs = measure_cross_section(imgs[k], gated, prediction_px=initial_px)
            else:
                cs = measure_cross_section(imgs[k], search)
            if cs is None:
                continue
            tracker.reset(initial_px if near else cs.centre_px)
            first_run = False
            start = k
            tracker.predict()
        else:
            pred = tracker.predict()
            cs = measure_cross_section(imgs[k], gated, prediction_px=pred) if valid[k] else None
        noises.append(np.array(tracker.process_noise, dtype=np.float64))
        states.append(tracker.update(cs))
        if cs is not None:
            measurements[k] = cs.centre_px
            status[k] = "measured"
            if last_measured >= start:
                status[last_measured + 1 : k] = "bridged"
            last_measured = k
        elif k - last_measured > max_gap_frames:
            close(k + 1)
    if start >= 0:
        close(n)
    positions[status == "lost"] = np.nan
    covs[status == "lost"] = np.nan
    return ImageTrack(
        positions_px=positions,
        covariances_px2=covs,
        prior_px=prior,
        measurements_px=measurements,
        status=status,
        method=method + ("+rts" if smooth else ""),
        segments=tuple(segments),
    )


def _checked(
    images: ArrayLike, options: ShapeOptions, image_valid: ArrayLike | None
) -> tuple[ShapeFilter, NDArray[Any], NDArray[np.bool_]]:
    """The registry entry of the method, the (N, H, W) images and the (N,) validity."""
    method = options.method
    entry = shape_filter(method)  # an unknown name is refused first, listing the registered ones
    if options.smooth and not entry.smoothable:
        raise InputError(
            f"smoothing (RTS) works with the {_listing(smoothable_names(), 'and')} trackers, "
            f"not {method}"
        )
    max_gap_frames = options.max_gap_frames
    if int(max_gap_frames) != max_gap_frames or max_gap_frames < 0:
        raise InputError(f"max_gap_frames must be an integer >= 0, got {max_gap_frames}")
    imgs = np.asarray(images)
    if imgs.ndim != 3:
        raise InputError(f"images must have shape (N, H, W), got {imgs.shape}")
    n = len(imgs)
    valid = np.ones(n, bool) if image_valid is None else np.asarray(image_valid, bool)
    if valid.shape != (n,):
        raise InputError(f"image_valid must have shape ({n},), got {valid.shape}")
    return entry, imgs, valid


def _listing(names: tuple[str, ...], conjunction: str) -> str:
    """``("a", "b", "c")`` -> ``"a, b and c"``."""
    if len(names) < 2:
        return "".join(names)
    return f"{', '.join(names[:-1])} {conjunction} {names[-1]}"


def _track_of(states: list, noises: list, tracker: Any, method: str) -> Track:
    from uscal.shape.tracks import _stack

    return _stack(states, noises, tracker.transition, method)


def measure_all(
    images: ArrayLike, segmentation: SegmentationOptions | None = None
) -> list[CrossSection | None]:
    """Segment every frame independently (no gating): the thesis's per-frame measurement."""
    seg = segmentation or SegmentationOptions()
    return [measure_cross_section(img, seg) for img in np.asarray(images)]
