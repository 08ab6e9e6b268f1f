"""Wire labels from the phantom's geometry.

Given one image line per N-wire pattern, each with its three dots in the order
end, middle, end, a *labelling hypothesis* says which pattern each line
belongs to and which end dot is the pattern's wire 1. Every hypothesis is
tested against the phantom: the true one admits ONE affine map
``x_Phantom = L p + t`` (L: 3x2 mm/px, t: mm) from the image into the
Phantom frame that puts every dot on its own wire; the others do not.

Each labelled dot ``p`` on wire ``w`` (a point ``w0`` and unit direction
``d``) gives two linear equations ``n_i . (L p + t - w0) = 0`` for two unit
vectors ``n_1, n_2`` perpendicular to ``d``, whose residuals are distances in
mm. With K patterns there are 6K equations for the 9 unknowns of (L, t),
solved by linear least squares. The score of a hypothesis is the RMS distance
of the mapped dots from their wires, combined with the departure of L from a
map with orthogonal columns (shear, expressed in mm over the extent of the
dots): an ultrasound image maps into space with orthogonal axes. The same map
with the image mirrored is as good, so a probe turned the other way round, or
a phantom entered from its other side, is labelled as well as the usual setup.

Collinear ratios survive any affine map, so this is the same model that gives
the middle-wire point ``A + alpha (B - A)`` (PLUS ``AddPositionsPerImage``;
seed thesis eqs. 4.8-4.9): the fit just uses all wires at once.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uscal.phantoms.model import PhantomDefinition


@dataclass(frozen=True, slots=True)
class WireGeometry:
    """Per-wire constraint data of a phantom, Phantom frame, mm.

    Attributes
    ----------
    normals : (K, 3, 2, 3) ndarray of float
        Two unit vectors perpendicular to each wire (pattern, wire, basis, xyz).
    offsets_mm : (K, 3, 2) ndarray of float
        ``n . w0`` for each of them (w0 = the wire's front end point).
    """

    normals: NDArray[np.float64]
    offsets_mm: NDArray[np.float64]

    @classmethod
    def from_phantom(cls, phantom: PhantomDefinition) -> WireGeometry:
        """Constraint data of every wire of ``phantom``."""
        k = len(phantom.patterns)
        normals = np.zeros((k, 3, 2, 3))
        offsets = np.zeros((k, 3, 2))
        for pk, pattern in enumerate(phantom.patterns):
            for w, wire in enumerate(pattern.wires):
                d = wire.direction
                helper = np.eye(3)[int(np.argmin(np.abs(d)))]
                n1 = np.cross(d, helper)
                n1 /= np.linalg.norm(n1)
                n2 = np.cross(d, n1)
                normals[pk, w] = (n1, n2)
                offsets[pk, w] = (n1 @ wire.front_mm, n2 @ wire.front_mm)
        return cls(normals, offsets)


@dataclass(frozen=True, slots=True)
class Hypotheses:
    """All labelling hypotheses for K patterns: permutations x end choices.

    ``line_of[h, k]`` is the line assigned to pattern k; ``reversed_[h, k]``
    says whether that line's last end dot is wire 1.
    """

    line_of: NDArray[np.int64]
    reversed_: NDArray[np.bool_]

    @classmethod
    def all_for(cls, k: int) -> Hypotheses:
        perms = np.array(list(itertools.permutations(range(k))), dtype=np.int64)
        flips = np.array(list(itertools.product((False, True), repeat=k)), dtype=bool)
        line_of = np.repeat(perms, len(flips), axis=0)
        reversed_ = np.tile(flips, (len(perms), 1))
        return cls(line_of, reversed_)


@dataclass(frozen=True, slots=True)
class Labelling:
    """The best labelling of one line set.

    Attributes
    ----------
    points_px : (K, 3, 2) ndarray of float
        The dots in pattern order, wire 1, 2, 3 of each pattern.
    line_of : (K,) ndarray of int
        Which input line each pattern got.
    score_mm : float
        Score of the best hypothesis (RMS distance of the dots from their wires
        combined with the shear of the map), mm.
    residual_mm : float
        RMS distance of the mapped dots from their wires alone, mm.
    runner_up_mm : float
        Score of the best hypothesis that labels any dot differently (inf if none).
    image_to_phantom : (4, 4) ndarray of float
        The fitted affine map (columns 0, 1: mm/px; column 2: unit normal; column 3: mm).
    """

    points_px: NDArray[np.float64]
    line_of: NDArray[np.int64]
    score_mm: float
    residual_mm: float
    runner_up_mm: float
    image_to_phantom: NDArray[np.float64]


MAX_SPACING_FACTOR = 2.0
"""A hypothesis whose fitted spacing is off the approximate one by more than this is implausible."""

GAUSS_NEWTON_STEPS = 10
"""Gauss-Newton steps of the orthogonality-constrained fit (it starts at the affine solution)."""


def _fit_orthogonal_affine(
    a: NDArray[np.float64], b: NDArray[np.float64], *, shear_weight: float
) -> NDArray[np.float64]:
    """Minimise ``|A x - b|^2 + (w cos(c0, c1))^2`` for a stack of systems, Gauss-Newton.

    ``x`` = (L row-major 3x2, t); ``c0, c1`` are the columns of L; ``w`` turns
    the cosine of the angle between the image axes into mm (it is the extent
    of the dots times sqrt(number of dots), so the penalty is on the same
    per-dot scale as the distances). The cosine term pins the direction in
    which the wires alone leave the map free (dots of the diagonals nearly
    collinear in the image): a real image maps with orthogonal axes.

    Parameters
    ----------
    a : (H, R, 9) ndarray of float
    b : (R,) ndarray of float

    Returns
    -------
    (H, 9) ndarray of float
    """
    ata = np.einsum("hri,hrj->hij", a, a)
    atb = np.einsum("hri,r->hi", a, b)
    eye = np.eye(9)
    ridge = 1e-9 * np.trace(ata, axis1=1, axis2=2)[:, None, None] * eye
    x = np.linalg.solve(ata + ridge, atb[..., None])[..., 0]
    for _ in range(GAUSS_NEWTON_STEPS):
        lin = x[:, :6].reshape(-1, 3, 2)
        c0, c1 = lin[:, :, 0], lin[:, :, 1]
        n01 = np.maximum(np.linalg.norm(c0, axis=1) * np.linalg.norm(c1, axis=1), 1e-12)
        p = shear_weight * np.einsum("hi,hi->h", c0, c1) / n01  # (H,)
        g = np.zeros_like(x)  # gradient of p, the norms held fixed
        g[:, 0:6:2] = shear_weight * c1 / n01[:, None]
        g[:, 1:6:2] = shear_weight * c0 / n01[:, None]
        r = np.einsum("hri,hi->hr", a, x) - b
        lhs = ata + ridge + g[:, :, None] * g[:, None, :]
        rhs = np.einsum("hri,hr->hi", a, r) + g * p[:, None]
        x = x - np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return x


def label_lines(
    line_points_px: NDArray[np.float64],
    geometry: WireGeometry,
    hypotheses: Hypotheses,
    spacing_mm_per_px: float,
) -> Labelling:
    """Score every hypothesis for one line set and return the best.

    Parameters
    ----------
    line_points_px : (K, 3, 2) ndarray of float, px
        Per image line its dots end, middle, end.
    geometry : WireGeometry
        The phantom's wires.
    hypotheses : Hypotheses
        The hypotheses to test (``Hypotheses.all_for(K)``).
    spacing_mm_per_px : float
        Approximate pixel spacing; only conditions the fit.

    Returns
    -------
    Labelling
    """
    k = line_points_px.shape[0]
    mean = line_points_px.reshape(-1, 2).mean(axis=0)
    q = (line_points_px - mean) * spacing_mm_per_px  # (K, 3, 2) roughly mm
    # q_h[h, pattern, wire] = image point assigned to that wire under hypothesis h
    lines = q[hypotheses.line_of]  # (H, K, 3, 2)
    lines = np.where(hypotheses.reversed_[:, :, None, None], lines[:, :, ::-1, :], lines)
    n = geometry.normals  # (K, 3, 2, 3)
    h = len(hypotheses.line_of)
    a_l = np.einsum("kwbr,hkwc->hkwbrc", n, lines).reshape(h, 6 * k, 6)
    a_t = np.broadcast_to(n.reshape(1, 6 * k, 3), (h, 6 * k, 3))
    a = np.concatenate([a_l, a_t], axis=2)  # (H, 6K, 9)
    b = geometry.offsets_mm.reshape(6 * k)
    extent_mm = float(np.sqrt(np.mean(np.sum(q.reshape(-1, 2) ** 2, axis=1))))
    x = _fit_orthogonal_affine(a, b, shear_weight=np.sqrt(3 * k) * extent_mm)
    r = np.einsum("hri,hi->hr", a, x) - b
    residual = np.sqrt(np.sum(r * r, axis=1) / (3 * k))
    lin = x[:, :6].reshape(h, 3, 2)
    c0, c1 = lin[:, :, 0], lin[:, :, 1]
    norm0 = np.linalg.norm(c0, axis=1)
    norm1 = np.linalg.norm(c1, axis=1)
    cos = np.einsum("hi,hi->h", c0, c1) / np.maximum(norm0 * norm1, 1e-12)
    # shear as a displacement: cos(angle between the axes) over the extent of the dots
    shear_mm = np.abs(cos) * extent_mm
    score = np.sqrt(residual**2 + shear_mm**2)
    plausible = (
        (norm0 > 1 / MAX_SPACING_FACTOR)
        & (norm0 < MAX_SPACING_FACTOR)
        & (norm1 > 1 / MAX_SPACING_FACTOR)
        & (norm1 < MAX_SPACING_FACTOR)
    )
    score = np.where(np.isfinite(score) & plausible, score, np.inf)
    order = np.argsort(score, kind="stable")
    best = int(order[0])
    # runner-up: the best hypothesis that puts some dot on another wire; with
    # symmetric phantoms two hypotheses can label identically only if they are equal
    runner_up = float(score[order[1]]) if h > 1 else np.inf
    points = lines[best] / spacing_mm_per_px + mean
    lin_px = lin[best] * spacing_mm_per_px
    t_px = x[best, 6:] - lin_px @ mean
    normal = np.cross(lin_px[:, 0], lin_px[:, 1])
    normal /= max(np.linalg.norm(normal), 1e-12)
    image_to_phantom = np.eye(4)
    image_to_phantom[:3, 0] = lin_px[:, 0]
    image_to_phantom[:3, 1] = lin_px[:, 1]
    image_to_phantom[:3, 2] = normal
    image_to_phantom[:3, 3] = t_px
    return Labelling(
        points_px=points,
        line_of=hypotheses.line_of[best].copy(),
        score_mm=float(score[best]),
        residual_mm=float(residual[best]),
        runner_up_mm=runner_up,
        image_to_phantom=image_to_phantom,
    )


def label_by_image_position(line_points_px: NDArray[np.float64]) -> NDArray[np.float64]:
    """PLUS's labels: lines by midpoint y ascending, dots within a line by x descending.

    Parameters
    ----------
    line_points_px : (K, 3, 2) ndarray of float, px

    Returns
    -------
    (K, 3, 2) ndarray of float
        The dots in pattern order (pattern 0 = the line nearest the top of the
        image, i.e. the transducer), wires 1, 2, 3 = decreasing x.
    """
    mid_y = line_points_px[:, :, 1].mean(axis=1)
    ordered = line_points_px[np.argsort(mid_y, kind="stable")]
    by_x = np.argsort(-ordered[:, :, 0], axis=1, kind="stable")
    return np.take_along_axis(ordered, by_x[:, :, None], axis=1)
