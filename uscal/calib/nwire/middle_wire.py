"""Middle-wire points and wire/image-plane intersections of an N-wire phantom.

Two pieces of geometry shared by every N-wire calibration method:

- **Middle-wire points** (DESIGN.md step 2; PLUS ``AddPositionsPerImage``; seed
  thesis eqs. 4.8-4.9). For one N pattern with side wires 1, 3 and diagonal 2,
  and image points p1, p2, p3 where the image plane crosses them,
  ``alpha = |p2 - p1| / |p3 - p1|``. A ratio of collinear lengths survives any
  affine map, so it can be taken in pixels. With A = where the diagonal's line
  meets wire 1's line and B = where it meets wire 3's line, the diagonal is
  crossed at ``A + alpha (B - A)`` in the Phantom frame.
- **Wire / image-plane intersections**: where each (infinite) wire line crosses
  the image plane, in pixels, for a given ImageToProbe and per-frame
  PhantomToProbe. This is the forward model of the 2D in-plane reprojection
  error (PLUS ``ReprojectionError2D``) and of the nonlinear calibration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import InputError
from uscal.phantoms.model import PhantomDefinition

__all__ = [
    "MiddleWirePoints",
    "middle_wire_points",
    "wire_image_points",
    "wire_lines",
]


@dataclass(frozen=True, slots=True)
class MiddleWirePoints:
    """Middle-wire points of N frames with K N-wire patterns.

    Attributes
    ----------
    alpha : (N, K) ndarray of float
        ``|p2 - p1| / |p3 - p1|`` per frame and pattern (NaN where a dot is missing).
    phantom_mm : (N, K, 3) ndarray of float, mm, Phantom frame
        ``A + alpha (B - A)``: where the image plane crosses each diagonal wire.
    image_px : (N, K, 2) ndarray of float, px, Image frame
        The segmented diagonal-wire dot p2 (the image point that corresponds).
    diagonal_direction : (K, 3) ndarray of float, Phantom frame
        Unit direction A -> B of each pattern's diagonal (the direction along
        which an error of p2 moves the middle-wire point).
    """

    alpha: NDArray[np.float64]
    phantom_mm: NDArray[np.float64]
    image_px: NDArray[np.float64]
    diagonal_direction: NDArray[np.float64]


def _as_frame_points(points_px: ArrayLike, n_wires: int) -> NDArray[np.float64]:
    pts = np.asarray(points_px, dtype=np.float64)
    if pts.ndim == 2:
        pts = pts[None]
    if pts.ndim != 3 or pts.shape[1:] != (n_wires, 2):
        raise InputError(f"points_px must have shape (N, {n_wires}, 2), got {pts.shape}")
    return pts


def middle_wire_points(points_px: ArrayLike, phantom: PhantomDefinition) -> MiddleWirePoints:
    """Middle-wire points ``A + alpha (B - A)`` of every frame and pattern.

    Parameters
    ----------
    points_px : (N, 3K, 2) or (3K, 2) array_like of float, px
        Segmented dots in ``phantom.wire_names`` order (side, diagonal, side per
        pattern); NaN rows where a dot is missing.
    phantom : PhantomDefinition
        The K N-wire patterns, Phantom frame, mm.

    Returns
    -------
    MiddleWirePoints
        NaN where any dot of a pattern is missing or p1 == p3.

    Notes
    -----
    ``alpha = |p2 - p1| / |p3 - p1|`` (PLUS ``AddPositionsPerImage``; seed thesis
    eqs. 4.8-4.9). A and B are the meeting points of the diagonal's line with
    the side wires' lines (computed once per pattern), so the diagonal need not
    touch the side wires.

    Examples
    --------
    >>> from uscal.phantoms.model import NWirePattern, PhantomDefinition, Wire
    >>> import numpy as np
    >>> w = lambda n, f, b: Wire(n, np.array(f, float), np.array(b, float))
    >>> ph = PhantomDefinition((NWirePattern((w("1", [0, 0, 0], [0, 40, 0]),
    ...     w("2", [20, 0, 0], [0, 40, 0]), w("3", [20, 0, 0], [20, 40, 0]))),))
    >>> mw = middle_wire_points([[100, 50], [125, 50], [200, 50]], ph)
    >>> np.round(mw.phantom_mm[0, 0], 6).tolist()
    [5.0, 30.0, 0.0]
    """
    n_wires = len(phantom.wire_names)
    pts = _as_frame_points(points_px, n_wires)
    n_frames, k = pts.shape[0], len(phantom.patterns)
    triples = pts.reshape(n_frames, k, 3, 2)
    p1, p2, p3 = triples[:, :, 0], triples[:, :, 1], triples[:, :, 2]
    span = np.linalg.norm(p3 - p1, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = np.linalg.norm(p2 - p1, axis=-1) / span
    alpha = np.where(span > 0, alpha, np.nan)
    a = np.array([p.intersection_a_mm for p in phantom.patterns])  # (K, 3)
    b = np.array([p.intersection_b_mm for p in phantom.patterns])
    # [thesis eq. 4.9] X = A + alpha (B - A)
    middle = a[None] + alpha[..., None] * (b - a)[None]
    direction = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    return MiddleWirePoints(
        alpha=alpha, phantom_mm=middle, image_px=p2.copy(), diagonal_direction=direction
    )


def wire_lines(phantom: PhantomDefinition) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Front end points (W, 3) and unit directions (W, 3) of all wires, Phantom frame, mm."""
    origins = np.array([w.front_mm for w in phantom.wires], dtype=np.float64)
    directions = np.array([w.direction for w in phantom.wires], dtype=np.float64)
    return origins, directions


def wire_image_points(
    image_to_probe: ArrayLike,
    phantom_to_probe: ArrayLike,
    origins_mm: ArrayLike,
    directions: ArrayLike,
) -> NDArray[np.float64]:
    """Where each wire line crosses the image plane, in pixels.

    Parameters
    ----------
    image_to_probe : (4, 4) array_like of float
        ImageToProbe, (u, v, 0, 1) px -> Probe mm; any invertible affine map
        of the image plane (orthogonal or not).
    phantom_to_probe : (N, 4, 4) array_like of float
        PhantomToProbe per frame: ``inv(ProbeToReference) @ PhantomToReference``.
    origins_mm, directions : (W, 3) array_like of float, Phantom frame
        A point on each wire and its direction (see :func:`wire_lines`).

    Returns
    -------
    (N, W, 2) ndarray of float, px
        ``(u, v)`` of each crossing; NaN where a wire is parallel to the plane.

    Notes
    -----
    Solves ``c0 u + c1 v + t = P (a + s d)`` for ``(u, v, s)`` per frame and
    wire, with ``c0, c1, t`` the first, second and fourth columns of
    ImageToProbe and ``P`` the PhantomToProbe of the frame (PLUS
    ``ReprojectionError2D`` intersects the same lines with the plane z = 0 of
    the Image frame).
    """
    m = np.asarray(image_to_probe, dtype=np.float64)
    p = np.asarray(phantom_to_probe, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    a = np.asarray(origins_mm, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    a_probe = np.einsum("nij,wj->nwi", p[:, :3, :3], a) + p[:, None, :3, 3]
    d_probe = np.einsum("nij,wj->nwi", p[:, :3, :3], d)
    n, w = a_probe.shape[:2]
    system = np.empty((n, w, 3, 3))
    system[..., 0] = m[:3, 0]
    system[..., 1] = m[:3, 1]
    system[..., 2] = -d_probe
    rhs = a_probe - m[:3, 3]
    det = np.linalg.det(system)
    scale = np.linalg.norm(m[:3, 0]) * np.linalg.norm(m[:3, 1])
    ok = np.abs(det) > 1e-9 * scale
    system[~ok] = np.eye(3)
    sol = np.linalg.solve(system, rhs[..., None])[..., 0]
    out = sol[..., :2]
    out[~ok] = np.nan
    return out
