"""Cross-section measurement in one transverse B-mode image.

The seed thesis (section 5.1, appendix B.6) thresholds each frame, labels the
blobs and takes the largest one as the catheter's cross-section, with its
centroid as the measurement and the major/minor axis lengths of the blob as
the diameters of an equivalent ellipse (round catheters) or the sides of an
equivalent rectangle (square ones). Here the same is done with OpenCV, plus
what a tracker needs: a morphological opening that removes speckle-sized
specks, a size window, and gating — only blobs whose centroid lies within
``gate_px`` of the tracker's prediction compete — so that a distractor
elsewhere in the image is not taken for the catheter. When nothing plausible
is there the answer is ``None`` ("no measurement").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError


@dataclass(frozen=True, slots=True)
class CrossSection:
    """One segmented catheter cross-section, in image pixels (u = column, v = row).

    Attributes
    ----------
    centre_px : (2,) ndarray of float, px
        Centroid ``(u, v)`` of the blob (pixel centres at integer coordinates).
    area_px : float
        Number of pixels of the blob.
    axes_px : (2,) ndarray of float, px
        Major and minor diameters of the ellipse with the blob's second moments
        (``4 sqrt(lambda)``, as MATLAB's ``regionprops``/``iblobs`` report them).
    rectangle_sides_px : (2,) ndarray of float, px
        Sides of the rectangle with the same second moments (``sqrt(12 lambda)``),
        the thesis's "equivalent rectangle" of a square catheter.
    angle_rad : float
        Angle of the major axis from the +u axis towards +v.
    contour_px : (M, 2) ndarray of float, px
        The blob's outer boundary pixels ``(u, v)`` in order (OpenCV ``findContours``).
    """

    centre_px: NDArray[np.float64]
    area_px: float
    axes_px: NDArray[np.float64]
    rectangle_sides_px: NDArray[np.float64]
    angle_rad: float
    contour_px: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SegmentationOptions:
    """How a cross-section is segmented (see :func:`measure_cross_section`).

    Attributes
    ----------
    threshold : float or "otsu"
        Intensity level (a pixel belongs to a blob when ``value > threshold``, the
        thesis's ``I > T``), in the units of the image (0-255 for uint8), or
        ``"otsu"`` for Otsu's level per frame.
    open_radius_px : int
        Radius of the elliptical structuring element of the morphological opening
        (0: no opening).
    min_area_px, max_area_px : float
        Plausible blob sizes; ``max_area_px=None`` means no upper limit.
    gate_px : float or None
        Largest distance from the tracker's prediction to a blob's centroid, px
        (used only when a prediction is given); None = anywhere in the image.
    weighted : bool
        Centre = centroid weighted by the intensity above the threshold (a fainter
        comet tail that is still above the threshold pulls the centre less; the
        anti-aliased rim counts by its brightness); False: the binary centroid, as
        the thesis's ``iblobs``.
    """

    threshold: float | Literal["otsu"] = 128.0
    open_radius_px: int = 1
    min_area_px: float = 12.0
    max_area_px: float | None = None
    gate_px: float | None = 40.0
    weighted: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.threshold, str):
            if self.threshold != "otsu":
                raise InputError(f"threshold must be a number or 'otsu', got {self.threshold!r}")
        elif not np.isfinite(self.threshold):
            raise InputError("threshold must be finite")
        if self.open_radius_px < 0:
            raise InputError(f"open_radius_px must be >= 0, got {self.open_radius_px}")
        if self.min_area_px < 1:
            raise InputError(f"min_area_px must be >= 1, got {self.min_area_px}")
        if self.max_area_px is not None and self.max_area_px < self.min_area_px:
            raise InputError("max_area_px must be >= min_area_px")
        if self.gate_px is not None and not self.gate_px > 0:
            raise InputError(f"gate_px must be > 0, got {self.gate_px}")


def _kernel(radius: int) -> NDArray[np.uint8]:
    size = 2 * radius + 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def threshold_level(image: ArrayLike, options: SegmentationOptions) -> float:
    """The intensity level ``options`` asks for in ``image`` (Otsu's computed here)."""
    img = np.asarray(image)
    if options.threshold != "otsu":
        return float(options.threshold)
    if img.dtype == np.uint8:
        level, _ = cv2.threshold(img, 0, 1, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        return float(level)
    lo, hi = float(np.min(img)), float(np.max(img))
    if not hi > lo:
        return hi
    scaled = np.clip((img - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
    level, _ = cv2.threshold(scaled, 0, 1, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    return lo + float(level) * (hi - lo) / 255.0


def binarize(image: ArrayLike, options: SegmentationOptions) -> NDArray[np.uint8]:
    """Threshold and open ``image``: the binary mask (0/1, uint8) the blobs come from.

    Parameters
    ----------
    image : (H, W) ndarray, uint8 or float
    options : SegmentationOptions
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"image must have shape (H, W), got {img.shape}")
    mask = (img > threshold_level(img, options)).astype(np.uint8)
    if options.open_radius_px > 0:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _kernel(options.open_radius_px))
    return mask


def measure_cross_section(
    image: ArrayLike,
    options: SegmentationOptions | None = None,
    *,
    prediction_px: ArrayLike | None = None,
) -> CrossSection | None:
    """Segment the catheter's cross-section in one image (thesis section 5.1).

    Threshold, morphological opening, connected components (8-connected); among
    the blobs of plausible size the largest one is the cross-section. When
    ``prediction_px`` and ``options.gate_px`` are given, only blobs whose centroid
    lies within the gate compete, and their areas are discounted by
    ``exp(-d^2 / (2 (gate/2)^2))`` of their distance d from the prediction, so that a
    larger distractor at the edge of the gate does not win over the catheter.

    Parameters
    ----------
    image : (H, W) ndarray of uint8 or float
        The B-mode frame (MF orientation: u = column, v = row).
    options : SegmentationOptions, optional
        Threshold, opening, sizes, gate (defaults: level 128, radius 1, gate 40 px).
    prediction_px : (2,) array_like of float, px, optional
        The tracker's predicted centre ``(u, v)``; used with ``options.gate_px``.

    Returns
    -------
    CrossSection or None
        None when no blob is plausible (a missing measurement).

    References
    ----------
    Seed thesis, section 5.1 and appendix B.6 (``iblobs``: largest blob, centroid,
    equivalent ellipse/rectangle).

    Notes
    -----
    With a prediction and a gate, only a window of twice the gate around the
    prediction is segmented (speed); a blob that reaches the window's edge is
    measured again on the whole image, so the answer is the same. Otsu's level
    is then the window's.

    Examples
    --------
    >>> import numpy as np
    >>> img = np.zeros((60, 80), np.uint8)
    >>> yy, xx = np.mgrid[:60, :80]
    >>> img[(xx - 30.0) ** 2 + (yy - 20.0) ** 2 <= 36] = 200
    >>> cs = measure_cross_section(img)
    >>> np.round(cs.centre_px, 3).tolist()
    [30.0, 20.0]
    """
    options = options or SegmentationOptions()
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"image must have shape (H, W), got {img.shape}")
    pred = None
    if prediction_px is not None and options.gate_px is not None:
        pred = np.asarray(prediction_px, dtype=np.float64)
        if not np.all(np.isfinite(pred)):
            pred = None
    if pred is not None:
        # only a window around the prediction (twice the gate) is segmented; when a blob
        # that reaches into the gate is cut by the window's edge (inside the image), the
        # whole image is segmented instead, so the answer is the same
        half = int(np.ceil(2.0 * options.gate_px)) + options.open_radius_px + 1
        h, w = img.shape
        u0, v0 = max(int(pred[0]) - half, 0), max(int(pred[1]) - half, 0)
        u1, v1 = min(int(pred[0]) + half + 1, w), min(int(pred[1]) + half + 1, h)
        if u0 < u1 and v0 < v1 and (u1 - u0) * (v1 - v0) < img.size:
            inner = (u0 > 0, v0 > 0, u1 < w, v1 < h)
            cs, cut = _measure(img[v0:v1, u0:u1], options, pred - (u0, v0), inner)
            if not cut:
                return None if cs is None else _shifted(cs, u0, v0)
    return _measure(img, options, pred, None)[0]


def _shifted(cs: CrossSection, du: int, dv: int) -> CrossSection:
    return CrossSection(
        centre_px=cs.centre_px + np.array([du, dv]),
        area_px=cs.area_px,
        axes_px=cs.axes_px,
        rectangle_sides_px=cs.rectangle_sides_px,
        angle_rad=cs.angle_rad,
        contour_px=cs.contour_px + np.array([du, dv]),
    )


def _measure(
    img: NDArray,
    options: SegmentationOptions,
    pred: NDArray[np.float64] | None,
    inner_edges: tuple[bool, bool, bool, bool] | None,
) -> tuple[CrossSection | None, bool]:
    """The cross-section in ``img``, and whether a blob that reaches into the gate is cut
    by one of the ``inner_edges`` (left, top, right, bottom) of this window."""
    level = threshold_level(img, options)
    mask = (img > level).astype(np.uint8)
    if options.open_radius_px > 0:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _kernel(options.open_radius_px))
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None, False
    areas = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    ok = areas >= options.min_area_px
    if inner_edges is not None and pred is not None:
        x, y, bw, bh = (stats[1:, i] for i in range(4))
        rows, cols = mask.shape
        cut = ((x == 0) & inner_edges[0]) | ((y == 0) & inner_edges[1]) | (
            (x + bw == cols) & inner_edges[2]) | ((y + bh == rows) & inner_edges[3])
        g = options.gate_px
        near = ((x <= pred[0] + g) & (x + bw >= pred[0] - g)
                & (y <= pred[1] + g) & (y + bh >= pred[1] - g))
        if np.any(ok & cut & near):
            return None, True
    if options.max_area_px is not None:
        ok &= areas <= options.max_area_px
    score = areas
    if pred is not None:
        dist = np.hypot(centroids[1:, 0] - pred[0], centroids[1:, 1] - pred[1])
        ok &= dist <= options.gate_px
        # the largest blob, discounted by its distance from the prediction: a blob at
        # the gate's edge must be 7 times larger than one at the prediction to win
        score = areas * np.exp(-0.5 * (dist / (0.5 * options.gate_px)) ** 2)
    if not np.any(ok):
        return None, False
    index = int(np.argmax(np.where(ok, score, -1.0))) + 1
    x0, y0, w, h = (int(s) for s in stats[index, :4])
    blob = (labels[y0 : y0 + h, x0 : x0 + w] == index).astype(np.uint8)
    weights = None
    if options.weighted:
        patch = img[y0 : y0 + h, x0 : x0 + w].astype(np.float64)
        weights = np.where(blob > 0, np.clip(patch - level, 0.0, None), 0.0)
    return _describe(blob, x0, y0, weights), False


def _describe(
    blob: NDArray[np.uint8], x0: int, y0: int, weights: NDArray[np.float64] | None = None
) -> CrossSection:
    """Centroid, second moments and contour of a binary blob cropped at (x0, y0).

    With ``weights`` (intensity above the threshold) the centre is the weighted
    centroid; the equivalent ellipse stays the binary blob's.
    """
    m = cv2.moments(blob, binaryImage=True)
    area = m["m00"]
    cu, cv = m["m10"] / area, m["m01"] / area
    centre = (cu, cv)
    if weights is not None and weights.sum() > 0:
        mw = cv2.moments(weights.astype(np.float32), binaryImage=False)
        centre = (mw["m10"] / mw["m00"], mw["m01"] / mw["m00"])
    # normalised central moments; + 1/12 is the second moment of a unit pixel (regionprops)
    mu20 = m["mu20"] / area + 1.0 / 12.0
    mu02 = m["mu02"] / area + 1.0 / 12.0
    mu11 = m["mu11"] / area
    cov = np.array([[mu20, mu11], [mu11, mu02]])
    evals, evecs = np.linalg.eigh(cov)
    lam = np.clip(evals[::-1], 0.0, None)
    major = evecs[:, 1]
    contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contour = max(contours, key=len).reshape(-1, 2).astype(np.float64)
    contour += (x0, y0)
    return CrossSection(
        centre_px=np.array([centre[0] + x0, centre[1] + y0]),
        area_px=float(area),
        axes_px=4.0 * np.sqrt(lam),
        rectangle_sides_px=np.sqrt(12.0 * lam),
        angle_rad=float(np.arctan2(major[1], major[0])),
        contour_px=contour,
    )
