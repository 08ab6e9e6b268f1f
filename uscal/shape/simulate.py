"""Simulated transverse sweeps with known truth.

Two kinds:

- :func:`thesis_configuration` — the seed thesis's three synthetic catheters
  exactly as its appendix B.1 codes them (231 x 447 frames, a disc of radius
  10 px, 223 frames, straight then curved), with :func:`thesis_noise`, the
  corruption of B.1.5 as coded. Used to reproduce the thesis's Table 3.
- :func:`simulate_tracked_sweep` — a tracked freehand sweep over a 3D catheter
  (a 3 mm tube along a smooth centreline in Reference), a probe path, a known
  calibration and tracker lag, rendered as B-mode transverse images (bright
  cross-section with a comet-tail artefact below it, speckle, occasional
  dropouts and distractors); the result is a :class:`TrackedSequence` (write it
  with ``uscal.trackers.io.write_sequence`` as a PLUS capture) and its truth.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from uscal._errors import InputError
from uscal.trackers.sequence import TrackedSequence

log = logging.getLogger(__name__)

THESIS_FRAME_SHAPE = (231, 447)
"""(rows v, columns u) of the thesis's synthetic frames (appendix B.1)."""

THESIS_N_FRAMES = 223
THESIS_RADIUS_PX = 10
THESIS_INSERTION_PX = (59.0, 39.0)
"""The insertion point (u, v) = MATLAB's (60, 40) in 0-based pixel coordinates."""


@dataclass(frozen=True, slots=True)
class ThesisConfiguration:
    """One synthetic catheter of the thesis (appendix B.1).

    Attributes
    ----------
    images : (223, 231, 447) ndarray of float
        The clean frames (1 inside the disc, 0 outside), as B.1 builds them.
    centres_px : (223, 2) ndarray of float
        The truth the thesis scores against: ``regionprops`` centroids of the clean
        discs (``MM``), 0-based ``(u, v)``. Where a disc is cut by the image border
        (configuration 3) this is the centroid of what is left, as in the thesis.
    nominal_px : (223, 2) ndarray of float
        The disc centres B.1 places (0-based ``(u, v)``).
    number : int
        1, 2 or 3.
    """

    images: NDArray[np.float64]
    centres_px: NDArray[np.float64]
    nominal_px: NDArray[np.float64]
    number: int


def thesis_configuration(number: int) -> ThesisConfiguration:
    """The thesis's synthetic catheter configuration 1, 2 or 3 (appendix B.1.1-B.1.3).

    Configuration 1: 194 frames at (v, u) = (40, 60), then 29 frames with
    ``v = floor(40 + 1.5^j)``, j = 1, 1.4, 1.8, ...; configuration 2: the same
    curve in u. Configuration 3: 192 frames along the diagonal (40 + c, 60 + c),
    c = 0..191 — its straight part runs to v = 231, the image's last row, so the
    last discs are cut in half by the border (kept as coded; the truth is then
    the centroid of the visible half) — then 31 frames with
    ``v = floor(233 - 1.5^j)``, ``u = floor(253 - jj^1.5)``, jj = 0, 1, ...
    MATLAB's 1-based (v, u) become 0-based (u - 1, v - 1) here.

    Parameters
    ----------
    number : 1, 2 or 3
    """
    if number not in (1, 2, 3):
        raise InputError(f"thesis configuration must be 1, 2 or 3, got {number}")
    nominal = []  # MATLAB (v, u), 1-based
    if number in (1, 2):
        nominal += [(40, 60)] * 194
        j = 1.0
        for _ in range(195, 224):
            off = int(np.floor(40 + 1.5**j)) if number == 1 else int(np.floor(60 + 1.5**j))
            nominal.append((off, 60) if number == 1 else (40, off))
            j += 0.4
    else:
        nominal += [(40 + c, 60 + c) for c in range(192)]
        j, jj = 1.0, 0
        for _ in range(193, 224):
            nominal.append((int(np.floor(233 - 1.5**j)), int(np.floor(253 - jj**1.5))))
            j += 0.4
            jj += 1
    rows, cols = THESIS_FRAME_SHAPE
    r = THESIS_RADIUS_PX
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disc = (xx**2 + yy**2) <= r * r  # strel('disk', r, 0)
    images = np.zeros((len(nominal), rows, cols))
    centres = np.zeros((len(nominal), 2))
    for k, (v1, u1) in enumerate(nominal):
        v0, u0 = v1 - 1, u1 - 1
        img = images[k]
        ys, xs = yy[disc] + v0, xx[disc] + u0
        keep = (ys >= 0) & (ys < rows) & (xs >= 0) & (xs < cols)
        img[ys[keep], xs[keep]] = 1.0
        centres[k] = xs[keep].mean(), ys[keep].mean()
    nominal_px = np.array([(u - 1.0, v - 1.0) for v, u in nominal])
    return ThesisConfiguration(images, centres, nominal_px, number)


def thesis_noise(
    images: ArrayLike, *, seed: int | np.random.Generator | None = 0
) -> NDArray[np.float64]:
    """Corrupt clean frames as the thesis's appendix B.1.5 codes it.

    ``kernelStd = 1.8``, ``kernelRadius = ceil(5 * kernelStd) = 9``, a 19 x 19
    Gaussian kernel whose sigma is ``kernelRadius`` = 9 px (``fspecial``'s third
    argument), zero-padded ``imfilter``; then ``imnoise(J, 'speckle', 0.05)``
    (``J + sqrt(12 * 0.05) * J * (U - 0.5)``, U uniform) and
    ``imnoise(J, 'gaussian', 0.2)`` (mean 0.2, variance 0.01), each clipped to
    [0, 1] as MATLAB's ``imnoise`` does for double images. Threshold the result
    at 0.5 (``Corrupted > thresholdF``) for the thesis's binary frames.

    Parameters
    ----------
    images : (N, H, W) array_like of float in [0, 1]
    seed : randomness

    Returns
    -------
    (N, H, W) ndarray of float in [0, 1]
    """
    rng = np.random.default_rng(seed)
    imgs = np.asarray(images, dtype=np.float64)
    radius = int(np.ceil(5 * 1.8))
    ax = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-(ax**2) / (2.0 * radius**2))
    kernel = np.outer(g, g)
    kernel /= kernel.sum()
    out = np.empty_like(imgs)
    for k in range(len(imgs)):
        j = cv2.filter2D(imgs[k], -1, kernel, borderType=cv2.BORDER_CONSTANT)
        j = np.clip(j + np.sqrt(12 * 0.05) * j * (rng.random(j.shape) - 0.5), 0.0, 1.0)
        j = np.clip(j + 0.2 + np.sqrt(0.01) * rng.standard_normal(j.shape), 0.0, 1.0)
        out[k] = j
    return out
