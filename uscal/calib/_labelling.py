"""Wire labels from the phantom's geometry.

Given one image line per N-wire pattern, each with its three dots in the order
end, middle, end, a *labelling hypothesis* says which pattern each line
belongs to and which end dot is the pattern's wire 1. Every hypothesis is
tested against the phantom: the true one admits ONE map
``x_Phantom = L p + t`` (L: 3x2 mm/px with orthogonal columns, t: mm) from
the image into the Phantom frame that puts every dot on its own wire; the
others do not.

Each labelled dot ``p`` on wire ``w`` (a point ``w0`` and unit direction
``d``) gives two linear equations ``n_i . (L p + t - w0) = 0`` for two unit
vectors ``n_1, n_2`` perpendicular to ``d``, whose residuals are distances in
mm. With K patterns there are 6K equations for the 9 unknowns of (L, t),
solved by least squares under the constraint that the columns of L are
orthogonal (an ultrasound image maps into space with orthogonal axes, of
possibly different spacings). The score of a hypothesis is the RMS distance
of the mapped dots from their wires. A mirrored map is as good as a direct
one, so a probe turned the other way round (image mirrored), or a phantom
entered from its other side, is labelled as well as the usual setup.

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

PARALLEL_PLANES_TOLERANCE = 1e-6
"""Pattern planes whose unit normals' dot product is within this of +-1 are parallel."""


@dataclass(frozen=True, slots=True)
class WireGeometry:
    """Per-wire constraint data of a phantom, Phantom frame, mm.

    Attributes
    ----------
    normals : (K, 3, 2, 3) ndarray of float
        Two unit vectors perpendicular to each wire (pattern, wire, basis, xyz).
    offsets_mm : (K, 3, 2) ndarray of float
        ``n . w0`` for each of them (w0 = the wire's front end point).
    plane_order : (K,) ndarray of int or None
        Patterns sorted by the offset of their planes along the first
        pattern's normal; None when the planes are not parallel.
    """

    normals: NDArray[np.float64]
    offsets_mm: NDArray[np.float64]
    plane_order: NDArray[np.int64] | None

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
        first = phantom.patterns[0].plane_normal
        parallel = all(
            abs(abs(float(p.plane_normal @ first)) - 1.0) < PARALLEL_PLANES_TOLERANCE
            for p in phantom.patterns
        )
        order = None
        if parallel:
            plane_offsets = [float(first @ p.wires[0].front_mm) for p in phantom.patterns]
            order = np.argsort(plane_offsets, kind="stable").astype(np.int64)
        return cls(normals, offsets, order)

    def hypotheses(self) -> Hypotheses:
        """The hypotheses to test for lines sorted by their offset across the image."""
        if self.plane_order is None:
            return Hypotheses.all_for(len(self.normals))
        return Hypotheses.ordered(self.plane_order)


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
        """Every permutation of the lines over the patterns, every end choice: K! 2^K."""
        perms = np.array(list(itertools.permutations(range(k))), dtype=np.int64)
        return cls._with_flips(perms)

    @classmethod
    def ordered(cls, plane_order: NDArray[np.int64]) -> Hypotheses:
        """Hypotheses for lines sorted across the image, patterns with parallel planes: 2 x 2^K.

        Parallel pattern planes cut the image plane along parallel lines in
        the order of the planes, so lines sorted by their offset across the
        image belong to the patterns sorted by plane offset
        (``plane_order``), either way round.
        """
        k = len(plane_order)
        up = np.empty(k, dtype=np.int64)
        up[plane_order] = np.arange(k)
        perms = np.unique(np.stack([up, k - 1 - up]), axis=0)
        return cls._with_flips(perms)

    @classmethod
    def identity(cls, k: int) -> Hypotheses:
        """The one hypothesis "line k is pattern k, its first dot is wire 1"."""
        return cls(np.arange(k, dtype=np.int64)[None, :], np.zeros((1, k), dtype=bool))

    @classmethod
    def _with_flips(cls, perms: NDArray[np.int64]) -> Hypotheses:
        k = perms.shape[1]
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
        Score of the best hypothesis: RMS distance of the mapped dots from
        their wires, mm.
    runner_up_mm : float
        Score of the best hypothesis that labels any dot differently (inf if none).
    image_to_phantom : (4, 4) ndarray of float
        The fitted affine map (columns 0, 1: mm/px; column 2: unit normal; column 3: mm).
    """

    points_px: NDArray[np.float64]
    line_of: NDArray[np.int64]
    score_mm: float
    runner_up_mm: float
    image_to_phantom: NDArray[np.float64]


MAX_SPACING_FACTOR = 2.0
"""A hypothesis whose fitted spacing is off the approximate one by more than this is implausible."""

ROOT_STEPS = 60
"""Most safeguarded Newton steps on the Lagrange multiplier of the orthogonality constraint."""

ROOT_TOLERANCE = 1e-10
"""Relative tolerance on the constraint ``c0 . c1 = 0`` (as ``|P - N| / (P + N)``)."""

CHUNK = 2
"""Hypotheses given the constrained fit at a time, in order of their unconstrained residual."""

# x = (L00, L01, L10, L11, L20, L21, t0, t1, t2); c0 . c1 = x^T Q x
_Q = np.zeros((9, 9))
for _row in range(3):
    _Q[2 * _row, 2 * _row + 1] = _Q[2 * _row + 1, 2 * _row] = 0.5


def fit_orthogonal_affine(m: NDArray[np.float64], c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least squares ``min |A x - b|^2`` subject to orthogonal image axes, for a stack of systems.

    ``x`` = (L row-major 3x2, t); the constraint is ``c0 . c1 = 0`` for the
    columns c0, c1 of L, i.e. ``x^T Q x = 0``. An ultrasound image maps into
    space with orthogonal axes, and the constraint fixes the direction that
    the wires alone may leave free (when the diagonals' dots are nearly
    collinear in the image).

    Parameters
    ----------
    m : (H, 9, 9) ndarray of float
        ``A^T A`` (positive definite).
    c : (H, 9) ndarray of float
        ``A^T b``.

    Returns
    -------
    (H, 9) ndarray of float

    Notes
    -----
    A least-squares problem with one quadratic equality constraint: its
    minimiser solves ``(M + lam Q) x = A^T b`` with ``M + lam Q`` positive
    semi-definite. With ``M = C C^T`` (Cholesky) and ``C^-1 Q C^-T = V D V^T``,
    ``x(lam) = C^-T V (I + lam D)^-1 g`` with ``g = V^T C^-1 A^T b``, and
    ``f(lam) = x^T Q x = sum d_i g_i^2 / (1 + lam d_i)^2`` decreases
    monotonically on ``(-1/d_max, -1/d_min)`` from +inf to -inf. Split as
    ``f = P - N`` (the terms with ``d > 0`` and ``d < 0``), its root is that
    of ``P^-1/2 - N^-1/2``, which is nearly linear near either pole; Newton
    steps on it are kept inside a shrinking bracket (Gander, Golub and
    von Matt, "A constrained eigenvalue problem", Linear Algebra Appl.
    114/115, 1989, doi:10.1016/0024-3795(89)90494-1).
    """
    try:
        chol_inv = np.linalg.inv(np.linalg.cholesky(m))
    except np.linalg.LinAlgError:  # a numerically singular system: no fit (scored inf)
        if len(m) == 1:
            return np.full((1, 9), np.nan)
        return np.concatenate(
            [fit_orthogonal_affine(m[i : i + 1], c[i : i + 1]) for i in range(len(m))]
        )
    w = chol_inv @ _Q @ np.swapaxes(chol_inv, 1, 2)
    d, v = np.linalg.eigh(0.5 * (w + np.swapaxes(w, 1, 2)))
    g = (np.swapaxes(v, 1, 2) @ (chol_inv @ c[..., None]))[..., 0]
    lo = -1.0 / d[:, -1]  # d ascending: d[:, -1] > 0 > d[:, 0]
    hi = -1.0 / d[:, 0]
    weights = d * g * g
    w_pos = np.where(d > 0, weights, 0.0)  # f = P - N, P and N > 0
    w_neg = np.where(d < 0, -weights, 0.0)
    lam = np.zeros_like(lo)  # the unconstrained solution; the bracket holds 0
    with np.errstate(divide="ignore", invalid="ignore"):  # at a pole: the hard case below
        for _ in range(ROOT_STEPS):
            den = 1.0 + lam[:, None] * d
            p = np.sum(w_pos / den**2, axis=1)
            n = np.sum(w_neg / den**2, axis=1)
            if np.all(np.abs(p - n) <= ROOT_TOLERANCE * (p + n)):
                break
            lo = np.where(p > n, lam, lo)
            hi = np.where(p > n, hi, lam)
            # Newton on phi = P^-1/2 - N^-1/2: increasing, nearly linear near either pole
            dp = np.sum(-2.0 * w_pos * d / den**3, axis=1)
            dn = np.sum(-2.0 * w_neg * d / den**3, axis=1)
            phi = 1.0 / np.sqrt(p) - 1.0 / np.sqrt(n)
            slope = -0.5 * dp / (p * np.sqrt(p)) + 0.5 * dn / (n * np.sqrt(n))
            step = lam - phi / slope
            inside = np.isfinite(step) & (step > lo) & (step < hi)
            lam = np.where(inside, step, 0.5 * (lo + hi))
        y = g / (1.0 + lam[:, None] * d)
    for h in np.flatnonzero(~np.all(np.isfinite(y), axis=1)):
        y[h] = _hard_case(d[h], g[h])
    return (np.swapaxes(chol_inv, 1, 2) @ (v @ y[..., None]))[..., 0]


def _hard_case(d: NDArray[np.float64], g: NDArray[np.float64]) -> NDArray[np.float64]:
    """Whitened solution when the root sits on a pole (``g`` has no part along its eigenvector).

    Then ``lam = -1/d_max`` or ``-1/d_min``, the singular components are free
    and take the length that meets the constraint; of the two ends the one with
    the lower cost ``|y|^2 - 2 g . y`` is kept (Gander et al. 1989, the "hard case").
    """
    best = np.full_like(g, np.nan)
    best_cost = np.inf
    for extreme in (d[0], d[-1]):
        lam = -1.0 / extreme
        den = 1.0 + lam * d
        singular = np.abs(den) <= 1e-12 * (1.0 + np.abs(lam * d))
        y = np.where(singular, 0.0, g / np.where(singular, 1.0, den))
        rest = float(np.sum(d * y * y))
        length2 = -rest / extreme
        if length2 < 0 or not np.any(singular):
            continue
        y[np.flatnonzero(singular)[0]] = np.sqrt(length2)
        cost = float(y @ y - 2.0 * g @ y)
        if cost < best_cost:
            best, best_cost = y, cost
    return best


def label_lines(
    line_points_px: NDArray[np.float64],
    geometry: WireGeometry,
    hypotheses: Hypotheses,
    spacing_mm_per_px: float | NDArray[np.float64],
    *,
    max_spacing_factor: float = MAX_SPACING_FACTOR,
) -> Labelling:
    """Score every hypothesis for one line set and return the best.

    Parameters
    ----------
    line_points_px : (K, 3, 2) ndarray of float, px
        Per image line its dots end, middle, end; the lines sorted by their
        offset across the image when ``hypotheses`` are ``geometry.hypotheses()``.
    geometry : WireGeometry
        The phantom's wires.
    hypotheses : Hypotheses
        The hypotheses to test.
    spacing_mm_per_px : float or (2,) ndarray of float
        Approximate pixel spacing, one value or ``(sx, sy)``: conditions the
        fit, and a hypothesis whose fitted spacing on either axis is off by
        more than ``max_spacing_factor`` is rejected.
    max_spacing_factor : float
        > 1; 2 when the spacing is only approximate, less when it is known.

    Returns
    -------
    Labelling
    """
    k = line_points_px.shape[0]
    mean = line_points_px.reshape(-1, 2).mean(axis=0)
    q = (line_points_px - mean) * spacing_mm_per_px  # (K, 3, 2) roughly mm
    # lines[h, pattern, wire] = image point assigned to that wire under hypothesis h
    lines = q[hypotheses.line_of]  # (H, K, 3, 2)
    lines = np.where(hypotheses.reversed_[:, :, None, None], lines[:, :, ::-1, :], lines)
    n = geometry.normals  # (K, 3, 2, 3)
    h = len(hypotheses.line_of)
    a_l = np.einsum("kwbr,hkwc->hkwbrc", n, lines).reshape(h, 6 * k, 6)
    a_t = np.broadcast_to(n.reshape(1, 6 * k, 3), (h, 6 * k, 3))
    a = np.concatenate([a_l, a_t], axis=2)  # (H, 6K, 9)
    b = geometry.offsets_mm.reshape(6 * k)
    m = np.swapaxes(a, 1, 2) @ a
    m = m + 1e-9 * np.trace(m, axis1=1, axis2=2)[:, None, None] * np.eye(9)
    c = np.swapaxes(a, 1, 2) @ b
    # unconstrained fit first: its residual bounds the constrained one from below,
    # so only the hypotheses that may end up first or second get the constrained fit
    free = np.linalg.solve(m, c[..., None])[..., 0]
    r = (a @ free[..., None])[..., 0] - b
    lower = np.sqrt(np.sum(r * r, axis=1) / (3 * k))
    lower = np.where(np.isfinite(lower), lower, np.inf)
    by_lower = np.argsort(lower, kind="stable")
    score = np.full(h, np.inf)
    x = np.zeros((h, 9))
    done = 0
    while done < h:
        chunk = by_lower[done : done + CHUNK]
        done += len(chunk)
        x[chunk] = fit_orthogonal_affine(m[chunk], c[chunk])
        r = (a[chunk] @ x[chunk, :, None])[..., 0] - b
        lin = x[chunk, :6].reshape(-1, 3, 2)
        norm0 = np.linalg.norm(lin[:, :, 0], axis=1)
        norm1 = np.linalg.norm(lin[:, :, 1], axis=1)
        plausible = (
            (norm0 > 1 / max_spacing_factor)
            & (norm0 < max_spacing_factor)
            & (norm1 > 1 / max_spacing_factor)
            & (norm1 < max_spacing_factor)
        )
        rms = np.sqrt(np.sum(r * r, axis=1) / (3 * k))
        score[chunk] = np.where(np.isfinite(rms) & plausible, rms, np.inf)
        second = np.partition(score, 1)[1] if h > 1 else score[0]
        if done < h and lower[by_lower[done]] >= second:
            break
    lin = x[:, :6].reshape(h, 3, 2)
    order = np.argsort(score, kind="stable")
    best = int(order[0])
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
