"""Detection over a whole capture: the pixel spacing estimated from sample frames, then
every frame detected at the chosen spacing (:func:`detect_capture`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal._progress import progress as _progress_bar
from uscal.calib.nwire import _dots
from uscal.calib.nwire._parallel import opencv_threads, ordered_map, resolve_jobs
from uscal.calib.nwire.detection import (
    MIN_SPACING_FRAMES,
    SPACING_ENOUGH_FRAMES,
    SPACING_SAMPLE_FRAMES,
    FrameFiducials,
    _Detector,
    _spacing_variants,
)
from uscal.calib.nwire.segmentation import SegmentationParameters
from uscal.phantoms.model import PhantomDefinition

log = logging.getLogger(__name__)

__all__ = [
    "CaptureDetection",
    "SpacingChoice",
    "SpacingEstimate",
    "detect_capture",
    "detect_sequence",
    "estimate_pixel_spacing",
]


@dataclass(frozen=True, slots=True)
class SpacingEstimate:
    """Pixel spacing of a capture estimated from its N-wire dots.

    Attributes
    ----------
    spacing_mm_per_px : (float, float) or None
        Median over the labelled sample frames of the spacing ``(sx, sy)``
        (mm/px) of each frame's fitted map into the phantom
        (``FrameFiducials.image_to_phantom``); None when fewer than
        :data:`MIN_SPACING_FRAMES` frames were labelled.
    spread_percent : (float, float)
        Robust spread of the per-frame values (1.4826 x median absolute
        deviation), in per cent of the estimate (NaN when there is none).
    frames_used : int
        Sample frames labelled.
    frames_tried : int
        Sample frames detected.
    """

    spacing_mm_per_px: tuple[float, float] | None
    spread_percent: tuple[float, float]
    frames_used: int
    frames_tried: int


def _spread_order(count: int) -> NDArray[np.int64]:
    """0..count-1 in an order whose every prefix is spread over the range (van der Corput)."""

    def radical_inverse(i: int) -> float:
        value, base = 0.0, 0.5
        while i:
            value += base * (i & 1)
            i >>= 1
            base *= 0.5
        return value

    return np.argsort([radical_inverse(i) for i in range(count)], kind="stable").astype(np.int64)


def estimate_pixel_spacing(
    images: ArrayLike,
    phantom: PhantomDefinition,
    params: SegmentationParameters | None = None,
    *,
    max_frames: int = SPACING_SAMPLE_FRAMES,
    enough_frames: int = SPACING_ENOUGH_FRAMES,
    n_jobs: int | None = None,
    caches: list[dict[int, _dots.DotCandidates]] | None = None,
) -> SpacingEstimate:
    """Estimate the pixel spacing ``(sx, sy)`` of a capture from its N-wire dots.

    Up to ``max_frames`` frames spread over the sequence are detected with
    the spacing search of :func:`detect_fiducials` (``search_spacing=True``:
    the approximate spacing first, then each axis 1.2 or 1.44 times larger
    or smaller), until ``enough_frames`` are labelled. Each labelled frame's
    fitted map from the image into the phantom has orthogonal axes of free
    lengths (:mod:`uscal.calib.nwire._labelling`), its pose and its pixel spacing:
    the lengths of its first two columns. Their median over the labelled
    frames is the estimate.

    Parameters
    ----------
    images : (N, H, W) ndarray of uint8
        B-mode frames, MF orientation.
    phantom : PhantomDefinition
    params : SegmentationParameters, optional
        Its ``spacing_mm_per_px`` is ignored; the labelling is always by geometry.
    max_frames, enough_frames : int
        Most sample frames detected, and labelled frames that suffice.
    n_jobs : int, optional
        Threads finding the sample frames' dots (the morphology); default
        every available core. The result does not depend on it: the frames are
        labelled in the same order and the first ``enough_frames`` labelled
        ones are used.
    caches : list of dict, optional
        Per frame, its dots by disk radius (filled here, reused by
        :func:`detect_capture`'s passes: the morphology does not depend on the
        spacing). ``images`` may then be ``None`` for frames whose every
        radius is cached.

    Returns
    -------
    SpacingEstimate

    Raises
    ------
    InputError
        ``images`` is not a 3-D uint8 array, or ``max_frames`` < 1.

    Notes
    -----
    Each frame's fit gives the spacing to about 1 % (nine dots over 20-30 mm,
    0.1-0.3 mm from their wires); the geometric checks tolerate about 10 %, so
    a dozen frames are plenty. The estimate is only used to convert the
    detection's mm tolerances; the calibration estimates the spacing again
    from all frames and the tracking.
    """
    arr = _check_images(images)
    if max_frames < 1:
        raise InputError(f"max_frames must be >= 1, got {max_frames!r}")
    with opencv_threads(1):
        return _estimate(
            _frame_source(arr),
            len(arr),
            phantom,
            params,
            max_frames,
            enough_frames,
            resolve_jobs(n_jobs),
            caches,
        )


def _frame_source(arr: NDArray[np.uint8]) -> Callable[[int], NDArray[np.uint8] | None]:
    """Frame ``i`` of ``arr`` as a C-contiguous (H, W) array (the detector's input)."""
    return lambda i: np.ascontiguousarray(arr[i])


def _estimate(
    frame: Callable[[int], NDArray[np.uint8] | None],
    n: int,
    phantom: PhantomDefinition,
    params: SegmentationParameters | None,
    max_frames: int,
    enough_frames: int,
    n_jobs: int,
    caches: Sequence[dict[int, _dots.DotCandidates]] | None,
) -> SpacingEstimate:
    """:func:`estimate_pixel_spacing` over frames given one by one (``frame(i)``)."""
    base = SegmentationParameters() if params is None else params
    base = dataclasses.replace(base, spacing_mm_per_px=None, labelling="geometry")
    detector = _Detector.prepare(phantom, base)
    variants = _spacing_variants(detector)
    sample = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(np.int64))

    frames = _Frames(frame, [{} for _ in range(n)] if caches is None else caches, n_jobs, None)
    order = [int(i) for i in sample[_spread_order(len(sample))]]
    _find_dots(frames, detector, order)  # the morphology on every core
    found: list[NDArray[np.float64]] = []
    tried = 0
    # in the spread order, stopping at the same frame whatever the number of workers
    for index in order:
        result = detector.detect_any_spacing(frame(index), variants, frames.caches[index])
        tried += 1
        if result.ok and np.all(np.isfinite(result.image_to_phantom)):
            found.append(np.linalg.norm(result.image_to_phantom[:3, :2], axis=0))
            if len(found) >= enough_frames:
                break
    if len(found) < MIN_SPACING_FRAMES:
        return SpacingEstimate(None, (math.nan, math.nan), len(found), tried)
    values = np.array(found)
    median = np.median(values, axis=0)
    spread = 1.4826 * np.median(np.abs(values - median), axis=0) / median * 100
    return SpacingEstimate(
        (float(median[0]), float(median[1])),
        (float(spread[0]), float(spread[1])),
        len(found),
        tried,
    )


def _check_images(images: ArrayLike) -> NDArray[np.uint8]:
    arr = np.asarray(images)
    if arr.ndim != 3 or arr.dtype != np.uint8:
        raise InputError(f"images must be a 3-D uint8 array (N, H, W), got {arr.dtype} {arr.shape}")
    return arr


SPACING_SOURCES = ("estimated", "approximate", "given")


@dataclass(frozen=True, slots=True)
class SpacingChoice:
    """The pixel spacing a capture's geometric checks used, and why it was kept.

    Attributes
    ----------
    kept : {"estimated", "approximate", "given"}
        ``"estimated"``: :func:`estimate_pixel_spacing`; ``"approximate"``:
        the config's ApproximateSpacingMmPerPixel on both axes (PLUS's rule);
        ``"given"``: ``SegmentationParameters.spacing_mm_per_px``.
    spacing_mm_per_px : (float, float)
        The spacing used, ``(sx, sy)`` mm/px.
    approximate_mm_per_px : float
        The config's approximate spacing.
    estimate : SpacingEstimate or None
        The estimate, when one was tried.
    segmented_estimated, segmented_approximate : int or None
        Frames segmented at each spacing; None when that pass was not run to
        the end (not needed, or stopped once it could no longer segment more).
    reason : str
        Why ``kept`` was kept, in one sentence.
    """

    kept: Literal["estimated", "approximate", "given"]
    spacing_mm_per_px: tuple[float, float]
    approximate_mm_per_px: float
    estimate: SpacingEstimate | None
    segmented_estimated: int | None
    segmented_approximate: int | None
    reason: str


@dataclass(frozen=True, slots=True)
class CaptureDetection:
    """N-fiducial detection of every frame of a capture (:func:`detect_capture`).

    Attributes
    ----------
    frames : tuple of FrameFiducials
        One per frame, in capture order.
    spacing : SpacingChoice
        The pixel spacing of the geometric checks and why.
    """

    frames: tuple[FrameFiducials, ...]
    spacing: SpacingChoice

    @property
    def segmented(self) -> int:
        """Frames whose every wire was found and labelled."""
        return sum(f.ok for f in self.frames)


def _find_dots(frames: _Frames, detector: _Detector, indices: Iterable[int]) -> None:
    """The first disk's dots of the frames ``indices`` not cached yet, on ``frames.n_jobs``
    threads (OpenCV releases the GIL), into ``frames.caches``.

    The labelling that follows runs on one thread: it is small numpy work under
    the GIL, and two threads cost 40-80 % more CPU time than one for no gain in
    wall time (``benchmarks/bench_speed.py``, scaling). The smaller retry disk
    is found in the pass, for the few frames that need it.
    """
    radius = detector.disk_radius_px
    if radius in frames.scheduled_radii:  # found (or being found) for every frame already
        return
    todo = [i for i in indices if radius not in frames.caches[i]]
    found = ordered_map(
        lambda i: detector.cached_dots(frames.frame(i), None, radius), todo, frames.n_jobs
    )
    for i, dots in zip(todo, found, strict=True):
        frames.caches[i][radius] = dots


@dataclass(frozen=True, slots=True)
class _Frames:
    """The frames of a capture as the passes see them (internal).

    ``frame(i)`` gives frame ``i``'s pixels (None when they are no longer
    held and ``caches[i]`` has every disk radius); ``caches[i]`` its dots per
    disk radius (a sequence that may wait for them: the reader's workers may still
    be finding them, :mod:`uscal.calib.nwire.capture_stream`); ``n_jobs`` the
    workers; ``scheduled_radii`` the disk radii whose dots every frame's cache has
    or will have.
    """

    frame: Callable[[int], NDArray[np.uint8] | None]
    caches: Sequence[dict[int, _dots.DotCandidates]]
    n_jobs: int
    progress: bool | None
    scheduled_radii: frozenset[int] = frozenset()


def _detect_all(
    detector: _Detector,
    frames: _Frames,
    *,
    desc: str,
    max_failures: int | None = None,
) -> list[FrameFiducials] | None:
    """Every frame with ``detector``, in frame order; None if more than ``max_failures`` fail.

    The dots are found on ``frames.n_jobs`` threads first (:func:`_find_dots`),
    the labelling in frame order.
    """
    frame, caches, progress = frames.frame, frames.caches, frames.progress
    results: list[FrameFiducials] = []
    failures = 0
    n = len(caches)
    _find_dots(frames, detector, range(n))  # the morphology on every core
    found = (detector.detect(frame(i), caches[i]) for i in range(n))
    for result in _progress_bar(found, total=n, desc=desc, enabled=progress):
        results.append(result)
        failures += not result.ok
        if max_failures is not None and failures > max_failures:
            return None
    return results


def detect_capture(
    images: ArrayLike,
    phantom: PhantomDefinition,
    params: SegmentationParameters | None = None,
    *,
    progress: bool | None = None,
    estimate_spacing: bool = True,
    spacing_estimate: SpacingEstimate | None = None,
    n_jobs: int | None = None,
) -> CaptureDetection:
    """:func:`detect_fiducials` on every frame of a capture, at the spacing that segments most.

    Parameters
    ----------
    images : (N, H, W) ndarray of uint8
        B-mode frames, MF orientation.
    phantom : PhantomDefinition
    params : SegmentationParameters, optional
    progress : bool or None
        Show a progress bar: None = only on a terminal.
    estimate_spacing : bool
        When ``params.spacing_mm_per_px`` is None, estimate the pixel spacing
        ``(sx, sy)`` from a sample of frames (:func:`estimate_pixel_spacing`),
        detect every frame with the geometric checks in mm at that spacing and
        also at the approximate spacing on both axes, and keep the spacing that
        segments more frames (a tie keeps the estimate). False = PLUS's rule
        only (the approximate spacing on both axes).
    spacing_estimate : SpacingEstimate, optional
        Use this estimate (e.g. from another capture of the same probe and
        depth) instead of estimating one from ``images``; it is still compared
        with the approximate spacing.
    n_jobs : int, optional
        Threads finding the frames' dots (the morphology, most of a frame's
        cost; :mod:`uscal.calib.nwire._parallel`); default every available
        core. The labelling runs on one thread. The result is the same, byte
        for byte, for any number.

    Returns
    -------
    CaptureDetection
        The frames (each detected on its own; only the spacing is shared) and
        which spacing was kept (:class:`SpacingChoice`).

    Raises
    ------
    InputError
        ``images`` is not a 3-D uint8 array.

    Notes
    -----
    Real probes often have ``sx != sy`` by 5-50 % (the depth setting sets
    ``sy``, the element pitch ``sx``), and a config gives one approximate
    spacing. Converted with it, a 25 mm side-wire distance along x and a
    10 mm plane spacing along y are off by half the aspect error; beyond
    about 15 % the patterns are no longer found. At the estimated spacing
    the checks are exact whatever the aspect, and a labelling whose fitted
    spacing is 15 % off the estimate is rejected. But an estimate is only as
    good as its sample frames, so it must never cost frames: the
    approximate spacing is tried too and wins when it segments more. Why a
    tie keeps the estimate: its checks are the tighter ones (the spacing
    guard is 15 % instead of a factor 2), so at equal counts its labels are
    the better guarded. The dots are found once per frame (the morphology
    uses the approximate spacing either way) and the second pass stops as
    soon as it can no longer segment more frames; it is not run when the
    estimate segments every frame.
    """
    arr = _check_images(images)
    caches: list[dict[int, _dots.DotCandidates]] = [{} for _ in range(len(arr))]
    n = resolve_jobs(n_jobs)
    frames = _Frames(_frame_source(arr), caches, n, progress)
    with opencv_threads(1):
        return detect_frames(frames, phantom, params, estimate_spacing, spacing_estimate)


def detect_frames(
    frames: _Frames,
    phantom: PhantomDefinition,
    params: SegmentationParameters | None,
    estimate_spacing: bool,
    spacing_estimate: SpacingEstimate | None,
) -> CaptureDetection:
    """:func:`detect_capture` of frames given one by one (internal)."""
    base = SegmentationParameters() if params is None else params
    if base.spacing_mm_per_px is not None or not estimate_spacing or not frames.caches:
        return _detect_once(frames, phantom, base)
    if spacing_estimate is None:
        spacing_estimate = _estimate(
            frames.frame,
            len(frames.caches),
            phantom,
            base,
            SPACING_SAMPLE_FRAMES,
            SPACING_ENOUGH_FRAMES,
            frames.n_jobs,
            frames.caches,
        )
    return _detect_both(frames, phantom, base, spacing_estimate)


def _detect_once(
    frames: _Frames, phantom: PhantomDefinition, base: SegmentationParameters
) -> CaptureDetection:
    """One pass at the given spacing, or at the approximate one (PLUS's rule)."""
    given = base.spacing_mm_per_px is not None
    detector = _Detector.prepare(phantom, base)
    found = _detect_all(detector, frames, desc="detecting dots")
    assert found is not None
    count = sum(f.ok for f in found)
    choice = SpacingChoice(
        "given" if given else "approximate",
        (float(detector.spacing_mm_per_px[0]), float(detector.spacing_mm_per_px[1])),
        base.approximate_spacing_mm_per_pixel,
        None,
        None,
        None if given else count,
        "given" if given else "spacing estimation not asked for (PLUS's rule)",
    )
    return CaptureDetection(tuple(found), choice)


def _detect_both(
    source: _Frames,
    phantom: PhantomDefinition,
    base: SegmentationParameters,
    estimate: SpacingEstimate,
) -> CaptureDetection:
    """The estimated spacing first, then the approximate one while it can still segment more."""
    approx = base.approximate_spacing_mm_per_pixel
    plus_rule = _Detector.prepare(phantom, base)
    if estimate.spacing_mm_per_px is None:
        frames = _detect_all(plus_rule, source, desc="detecting dots")
        assert frames is not None
        reason = (
            f"no estimate: only {estimate.frames_used} of {estimate.frames_tried} sample "
            "frames labelled"
        )
        choice = SpacingChoice(
            "approximate",
            (approx, approx),
            approx,
            estimate,
            None,
            sum(f.ok for f in frames),
            reason,
        )
        return CaptureDetection(tuple(frames), choice)
    sx, sy = estimate.spacing_mm_per_px
    estimated = _Detector.prepare(phantom, dataclasses.replace(base, spacing_mm_per_px=(sx, sy)))
    first = _detect_all(estimated, source, desc="detecting dots")
    assert first is not None
    n_first = sum(f.ok for f in first)
    failures = len(source.caches) - n_first
    second = None
    if failures:
        # the approximate spacing only matters if it fails fewer frames: stop once it cannot
        second = _detect_all(
            plus_rule,
            source,
            desc="detecting dots (approximate spacing)",
            max_failures=failures - 1,
        )
    n_second = None if second is None else sum(f.ok for f in second)
    if second is not None and n_second is not None and n_second > n_first:
        kept, frames, spacing = "approximate", second, (approx, approx)
        reason = f"the approximate spacing segments more frames ({n_second} vs {n_first})"
    else:
        kept, frames, spacing = "estimated", first, (sx, sy)
        reason = (
            "the estimate segments every frame"
            if not failures
            else f"the approximate spacing does not segment more frames than the estimate "
            f"({n_first} of {len(source.caches)})"
        )
    log.info(
        "pixel spacing for the checks: %s %.4g x %.4g mm/px (%s; approximate %g)",
        kept,
        *spacing,
        reason,
        approx,
    )
    choice = SpacingChoice(
        kept,
        spacing,
        approx,
        estimate,
        n_first,
        n_second,
        reason,  # type: ignore[arg-type]
    )
    return CaptureDetection(tuple(frames), choice)


def detect_sequence(
    images: ArrayLike,
    phantom: PhantomDefinition,
    params: SegmentationParameters | None = None,
    *,
    progress: bool | None = None,
    estimate_spacing: bool = True,
    n_jobs: int | None = None,
) -> list[FrameFiducials]:
    """The frames of :func:`detect_capture` (same parameters), as a list.

    Returns
    -------
    list of FrameFiducials
        One per frame; :func:`detect_capture` also says which spacing was kept.

    Raises
    ------
    InputError
        ``images`` is not a 3-D uint8 array.
    """
    found = detect_capture(
        images,
        phantom,
        params,
        progress=progress,
        estimate_spacing=estimate_spacing,
        n_jobs=n_jobs,
    )
    log.debug("detected the N-wire dots in %d of %d frames", found.segmented, len(found.frames))
    return list(found.frames)
