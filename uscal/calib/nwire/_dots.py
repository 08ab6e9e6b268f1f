"""Candidate dots of an N-wire image: line top-hats, disk opening, threshold, clusters.

This is the first stage of N-fiducial detection (PLUS ``PlusFidSegmentation``):

1. four directional grey openings with a line of ``2 b + 1`` pixels at 0, 45, 90
   and 135 degrees, each subtracted from the working image (clamped at 0), so
   that anything longer than the bar in any direction (a wire seen lengthwise,
   reverberations, the skin line) disappears and the short wire echoes survive;
2. a grey opening with a disk of radius ``r`` that removes speckle;
3. a threshold at ``min + round((max - min) p / 100)`` of the processed image;
4. 8-connected clusters; each cluster is one dot at its centroid weighted by
   the processed intensity / 255, with the sum of those weights as its score.

Everything here works in pixels; :mod:`uscal.calib.nwire.detection` converts the
millimetre parameters. Pixel centres are at integer coordinates (the first
pixel's centre is (0, 0)), ``x`` = column, ``y`` = row.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

EDGE_MARGIN_PX = 8
"""Dots closer than this to the border of the region of interest are dropped (as PLUS)."""

ORIGINAL_SCORE_RADIUS_PX = 3
"""Radius of the disc of raw intensities summed when the original-intensity score is asked for."""


@dataclass(frozen=True, slots=True)
class DotCandidates:
    """Dots found in one image, strongest first.

    Attributes
    ----------
    centres_px : (M, 2) ndarray of float, px
        Intensity-weighted centroids (x = column, y = row).
    scores : (M,) ndarray of float
        Sum of processed intensity / 255 over the cluster (or of the raw
        intensity within 3 px when the original-intensity score is used).
    found : int
        Number of dots before the cap on the number of candidates.
    """

    centres_px: NDArray[np.float64]
    scores: NDArray[np.float64]
    found: int


@lru_cache(maxsize=16)
def _line_kernels(half_length_px: int) -> tuple[NDArray[np.uint8], ...]:
    """Flat line structuring elements of 2 b + 1 pixels at 0, 45, 90 and 135 degrees."""
    n = 2 * half_length_px + 1
    horizontal = np.ones((1, n), np.uint8)
    vertical = np.ones((n, 1), np.uint8)
    diagonal = np.eye(n, dtype=np.uint8)  # 135 deg in image axes (y down)
    anti_diagonal = np.ascontiguousarray(diagonal[:, ::-1])  # 45 deg
    return horizontal, anti_diagonal, vertical, diagonal


@lru_cache(maxsize=16)
def _disk_kernel(radius_px: int) -> NDArray[np.uint8]:
    """Flat disk structuring element: the pixels within ``radius_px`` of the centre (as PLUS)."""
    dy, dx = np.mgrid[-radius_px : radius_px + 1, -radius_px : radius_px + 1]
    return (dx * dx + dy * dy <= radius_px * radius_px).astype(np.uint8)


def roi_bounds(
    shape: tuple[int, int], origin_px: tuple[int, int], size_px: tuple[int, int] | None
) -> tuple[int, int, int, int]:
    """Region of interest ``(x0, y0, x1, y1)`` (half open) clipped to an image of ``shape`` (H, W).

    ``size_px=None`` means "up to the image border".
    """
    height, width = shape
    x0 = min(max(int(origin_px[0]), 0), width)
    y0 = min(max(int(origin_px[1]), 0), height)
    if size_px is None:
        x1, y1 = width, height
    else:
        x1 = min(max(int(origin_px[0]) + int(size_px[0]), x0), width)
        y1 = min(max(int(origin_px[1]) + int(size_px[1]), y0), height)
    return x0, y0, x1, y1


def enhance_dots(
    image: NDArray[np.uint8],
    *,
    bar_half_length_px: int,
    disk_radius_px: int,
    roi: tuple[int, int, int, int],
) -> NDArray[np.uint8]:
    """Dot-enhanced copy of ``image``: line top-hats then a disk opening, 0 outside ``roi``.

    Parameters
    ----------
    image : (H, W) ndarray of uint8
        B-mode image, MF orientation.
    bar_half_length_px : int
        b: the line elements cover pixels -b..+b (PLUS MorphologicalOpeningBarSizeMm / spacing).
    disk_radius_px : int
        Radius of the speckle-removing disk, round(MorphologicalOpeningCircleRadiusMm / spacing);
        the disk holds the pixels within that radius (PLUS ``UpdateParameters``).
    roi : (x0, y0, x1, y1)
        Half-open region of interest, already clipped to the image.

    Returns
    -------
    (H, W) ndarray of uint8
        The processed image; the openings see the image up to ``b`` pixels
        beyond the region of interest so that its edge is not an artificial border.
    """
    out = np.zeros_like(image)
    region, (px0, py0) = _enhanced_region(image, bar_half_length_px, disk_radius_px, roi)
    out[py0 : py0 + region.shape[0], px0 : px0 + region.shape[1]] = region
    return out


def _enhanced_region(
    image: NDArray[np.uint8], bar_half_length_px: int, disk_radius_px: int, roi: tuple[int, ...]
) -> tuple[NDArray[np.uint8], tuple[int, int]]:
    """The part of :func:`enhance_dots` that can be non-zero, and its offset (x, y) in px.

    Everything of the enhanced image outside the returned (possibly empty)
    region is 0, so the later stages need only look at it.
    """
    tophats = _line_tophats(image, bar_half_length_px, roi, bar_half_length_px + disk_radius_px)
    return _disk_opened(tophats, disk_radius_px, roi)


@dataclass(frozen=True, slots=True)
class _TopHats:
    """The line top-hats of a frame on the box that can be non-zero (internal).

    ``work`` covers ``box`` = (x0, y0, x1, y1) of the image (None: nothing non-zero).
    """

    work: NDArray[np.uint8] | None
    box: tuple[int, int, int, int]


def _line_tophats(
    image: NDArray[np.uint8], bar_half_length_px: int, roi: tuple[int, ...], margin: int
) -> _TopHats:
    """The four line top-hats of ``image`` seen up to ``margin`` px beyond ``roi``.

    Openings are anti-extensive, so nothing outside the bounding box of the
    non-zero pixels ever becomes non-zero, and a box grown by the structuring
    elements' reach gives exactly the result of the whole window: only that is processed.
    """
    height, width = image.shape
    x0, y0, x1, y1 = roi
    if x1 <= x0 or y1 <= y0:
        return _TopHats(None, (x0, y0, x0, y0))
    cx0, cy0 = max(x0 - margin, 0), max(y0 - margin, 0)
    cx1, cy1 = min(x1 + margin, width), min(y1 + margin, height)
    bx, by, bw, bh = cv2.boundingRect(image[cy0:cy1, cx0:cx1])
    if bw == 0 or bh == 0:
        return _TopHats(None, (x0, y0, x0, y0))
    cx0, cy0, cx1, cy1 = (
        max(cx0 + bx - margin - 1, cx0),
        max(cy0 + by - margin - 1, cy0),
        min(cx0 + bx + bw + margin + 1, cx1),
        min(cy0 + by + bh + margin + 1, cy1),
    )
    source = image[cy0:cy1, cx0:cx1]
    if bar_half_length_px <= 0:
        return _TopHats(source.copy(), (cx0, cy0, cx1, cy1))
    # two buffers for the whole chain (the image itself is never written); a top-hat is
    # the image minus its opening (>= 0: an opening is anti-extensive), in one call
    work = np.empty_like(source)
    spare = np.empty_like(source)
    for i, kernel in enumerate(_line_kernels(bar_half_length_px)):
        cv2.morphologyEx(source if i == 0 else work, cv2.MORPH_TOPHAT, kernel, dst=spare)
        work, spare = spare, work
    return _TopHats(work, (cx0, cy0, cx1, cy1))


def _disk_opened(
    tophats: _TopHats, disk_radius_px: int, roi: tuple[int, ...]
) -> tuple[NDArray[np.uint8], tuple[int, int]]:
    """The disk opening of the top-hats, on their box within ``roi``, and its offset (x, y)."""
    x0, y0, x1, y1 = roi
    empty = np.zeros((0, 0), np.uint8)
    if tophats.work is None:
        return empty, (x0, y0)
    work = tophats.work
    cx0, cy0, cx1, cy1 = tophats.box
    if disk_radius_px > 0:
        work = cv2.morphologyEx(work, cv2.MORPH_OPEN, _disk_kernel(disk_radius_px))
    px0, py0 = max(x0, cx0), max(y0, cy0)
    px1, py1 = min(x1, cx1), min(y1, cy1)
    if px1 <= px0 or py1 <= py0:
        return empty, (x0, y0)
    return work[py0 - cy0 : py1 - cy0, px0 - cx0 : px1 - cx0], (px0, py0)


def find_dots_radii(
    image: NDArray[np.uint8],
    *,
    bar_half_length_px: int,
    disk_radii_px: tuple[int, ...],
    roi: tuple[int, int, int, int],
    threshold_percent: float,
    max_candidates: int,
    use_original_intensity: bool = False,
    margin_px: int | None = None,
) -> dict[int, DotCandidates]:
    """Candidate dots of one image (PLUS ``PlusFidSegmentation``), strongest first, for each
    disk radius of ``disk_radii_px``: {radius: DotCandidates}.

    Parameters are those of :func:`enhance_dots` plus ``threshold_percent``
    (PLUS ThresholdImagePercent), ``max_candidates`` (NumberOfMaximumFiducialPointCandidates),
    ``use_original_intensity`` (UseOriginalImageIntensityForDotIntensityScore) and
    ``margin_px``: how far beyond the region of interest the openings see (default ``b``
    + the largest radius; pass the same value for every call whose results must agree).

    Notes
    -----
    The line top-hats do not depend on the disk, so they are computed once (most of a
    frame's cost). The result is that of thresholding and clustering the whole enhanced
    image (:func:`enhance_dots`), computed on the part that can be non-zero
    and then on the bounding box of the pixels above the threshold: a
    rectangle keeps the raster order of its pixels, so the clusters, their
    numbering and every sum are the same, and the clustering costs a small
    box instead of the image.
    """
    margin = bar_half_length_px + max(disk_radii_px) if margin_px is None else margin_px
    tophats = _line_tophats(image, bar_half_length_px, roi, margin)
    out = {}
    for radius in disk_radii_px:
        region, offset = _disk_opened(tophats, radius, roi)
        out[radius] = _clusters(
            image, region, offset, roi, threshold_percent, max_candidates, use_original_intensity
        )
    return out


def _clusters(
    image: NDArray[np.uint8],
    region: NDArray[np.uint8],
    offset: tuple[int, int],
    roi: tuple[int, int, int, int],
    threshold_percent: float,
    max_candidates: int,
    use_original_intensity: bool,
) -> DotCandidates:
    """Threshold and 8-connected clusters of an enhanced ``region`` at ``offset`` (x, y) px."""
    empty = DotCandidates(np.zeros((0, 2)), np.zeros(0), 0)
    if region.size == 0:
        return empty
    ox, oy = offset
    low, high, _, _ = cv2.minMaxLoc(region)
    if region.shape != image.shape:
        low = 0.0  # the rest of the enhanced image is 0
    threshold = low + round((high - low) * threshold_percent / 100.0)
    # keep pixels >= threshold (and non-zero: zero pixels never form a dot)
    _, thresholded = cv2.threshold(region, max(threshold, 1) - 1, 255, cv2.THRESH_TOZERO)
    points = cv2.findNonZero(thresholded)
    if points is None:
        return empty
    xy = points.reshape(-1, 2)
    bx0, by0, bw, bh = cv2.boundingRect(points)  # of the points: xy.min/max in one C call
    box = thresholded[by0 : by0 + bh, bx0 : bx0 + bw]
    count, labels = cv2.connectedComponents(box, connectivity=8, ltype=cv2.CV_32S)
    label_of = labels[xy[:, 1] - by0, xy[:, 0] - bx0]
    weight = thresholded[xy[:, 1], xy[:, 0]].astype(np.float64) / 255.0
    xs, ys = xy[:, 0] + ox, xy[:, 1] + oy  # image coordinates
    total = np.bincount(label_of, weights=weight, minlength=count)[1:]
    cx = np.bincount(label_of, weights=weight * xs, minlength=count)[1:] / total
    cy = np.bincount(label_of, weights=weight * ys, minlength=count)[1:] / total
    centres = np.column_stack([cx, cy])
    x0, y0, x1, y1 = roi
    inside = (
        (cx >= x0 + EDGE_MARGIN_PX)
        & (cx <= x1 - 1 - EDGE_MARGIN_PX)
        & (cy >= y0 + EDGE_MARGIN_PX)
        & (cy <= y1 - 1 - EDGE_MARGIN_PX)
    )
    centres = centres[inside]
    scores = total[inside]
    if use_original_intensity and len(centres):
        scores = _original_intensity_scores(image, centres)
    order = np.argsort(-scores, kind="stable")
    found = len(order)
    order = order[:max_candidates]
    return DotCandidates(centres[order], scores[order], found)


def _original_intensity_scores(
    image: NDArray[np.uint8], centres_px: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Sum of raw intensity / 255 within ORIGINAL_SCORE_RADIUS_PX of each centre."""
    r = ORIGINAL_SCORE_RADIUS_PX
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    inside = dx * dx + dy * dy <= r * r
    offsets = np.column_stack([dx[inside], dy[inside]])
    pix = np.rint(centres_px).astype(np.int64)[:, None, :] + offsets[None]
    height, width = image.shape
    valid = (pix[..., 0] >= 0) & (pix[..., 0] < width) & (pix[..., 1] >= 0) & (pix[..., 1] < height)
    values = image[np.clip(pix[..., 1], 0, height - 1), np.clip(pix[..., 0], 0, width - 1)]
    return np.where(valid, values, 0).sum(axis=1) / 255.0
