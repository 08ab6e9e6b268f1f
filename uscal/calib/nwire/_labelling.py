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

A hypothesis is *plausible* when the fitted spacing of both image axes is
within a factor of the given one (2 for an approximate spacing, 1.15 for a
known one). With two patterns whose side wires all run along one axis (a
double-N: iCal 1.0, fCal 1.0), 6K = 12 equations do not fix the 9 unknowns:
the map's row along the wires is seen only by the two diagonal dots, so one
direction of (L, t) is free and the orthogonality constraint meets it twice.
Both maps fit alike; they tilt the image plane about different axes and the
wrong one lengthens an image axis by tens of per cent. The constrained
minimiser is whichever the solver lands on, so an implausible one is replaced
by the other solution, or, failing that, by the best map at exactly the given
spacing (a rigid fit, which has no free direction); of two maps that fit alike
the one nearer the given spacing is reported. Neither replacement fits better
than the minimiser. A phantom without a free direction (three N-wires) keeps
the plain rule: there an implausible spacing means a misfit (a wrong dot),
which a forced spacing would hide.

Collinear ratios survive any affine map, so this is the same model that gives
the middle-wire point ``A + alpha (B - A)`` (PLUS ``AddPositionsPerImage``;
seed thesis eqs. 4.8-4.9): the fit just uses all wires at once.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uscal.calib.nwire._multiplier import multipliers
from uscal.phantoms.model import PhantomDefinition

PARALLEL_PLANES_TOLERANCE = 1e-6
"""Pattern planes whose unit normals' dot product is within this of +-1 are parallel."""


FREE_DIRECTION_RATIO = 1e-10
"""``A^T A`` with an eigenvalue below this times its largest leaves a direction free."""


def leaves_free_direction(phantom: PhantomDefinition, normals: NDArray[np.float64]) -> bool:
    """Whether the dots of one image leave one direction of the image-to-phantom map free.

    The map (9 unknowns) is fitted to two equations per dot. When every side
    wire runs along one axis, the map's component along that axis (3
    unknowns: the image plane's tilt and position along the wires) is seen
    only by the diagonals' dots, one per pattern: a double-N (iCal 1.0,
    fCal 1.0) fixes two of the three and leaves one free, whatever the
    image. Tested on the cut of the wires by the plane through their
    midpoints' centroid, perpendicular to their mean direction.

    Parameters
    ----------
    phantom : PhantomDefinition
    normals : (K, 3, 2, 3) ndarray of float
        As :attr:`WireGeometry.normals`.
    """
    wires = [w for p in phantom.patterns for w in p.wires]
    first = wires[0].direction
    axis = np.mean([w.direction * np.sign(w.direction @ first) for w in wires], axis=0)
    axis /= np.linalg.norm(axis)
    centre = np.mean([0.5 * (w.front_mm + w.back_mm) for w in wires], axis=0)
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    along = np.array([w.direction @ axis for w in wires])
    if np.any(np.abs(along) < 1e-6):
        return False
    cuts = np.array(
        [w.front_mm + (centre - w.front_mm) @ axis / a * w.direction for w, a in zip(wires, along)]
    )
    image = np.column_stack([(cuts - centre) @ e1, (cuts - centre) @ e2])  # (3K, 2) mm
    n = normals.reshape(-1, 2, 3)  # (3K, basis, xyz)
    a_l = np.einsum("wbr,wc->wbrc", n, image).reshape(-1, 6)
    a = np.concatenate([a_l, n.reshape(-1, 3)], axis=1)
    eig = np.linalg.eigvalsh(a.T @ a)
    return bool(eig[0] <= FREE_DIRECTION_RATIO * eig[-1])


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
    free_direction : bool
        The dots of one image leave one direction of the map free
        (:func:`leaves_free_direction`): a double-N such as iCal 1.0 or fCal 1.0.
    """

    normals: NDArray[np.float64]
    offsets_mm: NDArray[np.float64]
    plane_order: NDArray[np.int64] | None
    free_direction: bool = False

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
        return cls(normals, offsets, order, leaves_free_direction(phantom, normals))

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
    lam = multipliers(d, g)  # f = P - N: the terms with d > 0 and d < 0
    with np.errstate(divide="ignore", invalid="ignore"):  # at a pole: the hard case below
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


def _second_solution(m: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """The other constrained point on the line through ``x`` along the weakest direction of ``m``.

    When the dots leave one direction ``n`` of the map free (``A n = 0``: a
    double-N phantom such as iCal, whose side wires all run along one axis,
    fixes the tilt of the image plane about that axis only through the two
    diagonals' dots), every ``x + s n`` fits alike and the constraint
    ``x^T Q x = 0`` is met at two of them: ``x`` and the ``s`` that solves
    ``s^2 n^T Q n + 2 s x^T Q n + x^T Q x = 0`` with the larger ``|s|``. The two
    maps tilt the image plane about different axes and give different pixel
    spacings; only the spacing can tell them apart. For a well-determined fit
    the second point fits worse, and is then not taken.

    Parameters
    ----------
    m : (H, 9, 9) ndarray of float
        ``A^T A``.
    x : (H, 9) ndarray of float
        Constrained solutions (:func:`fit_orthogonal_affine`).

    Returns
    -------
    (H, 9) ndarray of float
        NaN rows where the line does not meet the constraint again.
    """
    _, vectors = np.linalg.eigh(m)
    n = vectors[:, :, 0]  # eigenvalues ascending: the weakest direction
    qn = n @ _Q
    alpha = np.einsum("hi,hi->h", n, qn)
    beta = np.einsum("hi,hi->h", x, qn)
    gamma = np.einsum("hi,ij,hj->h", x, _Q, x)
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.sqrt(beta * beta - alpha * gamma)
        s = -(beta + np.copysign(root, beta)) / alpha  # the root away from s = 0
    return np.where(np.isfinite(s)[:, None], x + s[:, None] * n, np.nan)


RIGID_STEPS = 8
"""Gauss-Newton steps of the fit at the given spacing: on the USTC capture they leave the
RMS within 3e-5 mm of its value after 30 (4 steps: 2e-3 mm)."""


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``[v]x`` for a stack of 3-vectors (..., 3) -> (..., 3, 3)."""
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            np.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def fit_at_spacing(
    a: NDArray[np.float64], b: NDArray[np.float64], x_start: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Least squares ``min |A x - b|^2`` over maps whose image axes are orthonormal.

    In the scaled coordinates of :func:`label_lines` (pixels times the
    spacing) a map at exactly that spacing has ``L^T L = I``: the image
    plane's pose is all that is left (a rigid fit of the dots to their
    wires, mirrored or not as ``x_start``). Solved by Gauss-Newton on
    ``L = exp([w]x) L_k`` and ``t``, from the orthonormal factor of
    ``x_start``'s ``L`` (polar decomposition).

    Parameters
    ----------
    a : (H, E, 9) ndarray of float
    b : (E,) ndarray of float
    x_start : (H, 9) ndarray of float
        Start maps (e.g. the orthogonal-axis fits of :func:`fit_orthogonal_affine`).

    Returns
    -------
    (H, 9) ndarray of float
        NaN rows where ``x_start`` is not finite.
    """
    finite = np.all(np.isfinite(x_start), axis=1)
    lin = np.where(finite[:, None], x_start[:, :6], np.array([1.0, 0, 0, 1, 0, 0]))
    u, _, vt = np.linalg.svd(lin.reshape(-1, 3, 2), full_matrices=False)
    l_k = u @ vt  # (H, 3, 2), orthonormal columns
    t = np.where(finite[:, None], x_start[:, 6:], 0.0)
    a_l, a_t = a[:, :, :6], a[:, :, 6:]
    for _ in range(RIGID_STEPS):
        r = (a_l @ l_k.reshape(-1, 6, 1))[..., 0] + (a_t @ t[..., None])[..., 0] - b
        # d L[:, j] = w x c_j = -[c_j]x w: rows of vec(L) (row-major) against w
        d = -np.swapaxes(_skew(np.swapaxes(l_k, 1, 2)), 1, 2).reshape(-1, 6, 3)
        jac = np.concatenate([a_l @ d, a_t], axis=2)  # (H, E, 6)
        step = _solve_normal(jac, -r)
        w, t = step[:, :3], t + step[:, 3:]
        angle = np.linalg.norm(w, axis=1)
        k = _skew(w / np.where(angle > 0, angle, 1.0)[:, None])
        rot = (
            np.eye(3)
            + np.sin(angle)[:, None, None] * k
            + (1 - np.cos(angle))[:, None, None] * (k @ k)
        )  # Rodrigues
        l_k = rot @ l_k
    out = np.concatenate([l_k.reshape(-1, 6), t], axis=1)
    return np.where(finite[:, None], out, np.nan)


def _solve_normal(jac: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares steps of a stack of small systems through their normal equations."""
    jtj = np.swapaxes(jac, 1, 2) @ jac
    jtj = jtj + 1e-12 * np.trace(jtj, axis1=1, axis2=2)[:, None, None] * np.eye(jtj.shape[-1])
    return np.linalg.solve(jtj, (np.swapaxes(jac, 1, 2) @ rhs[..., None]))[..., 0]


FIT_TIE_RELATIVE = 1e-6
"""Two constrained maps whose RMS differ by less than this fraction fit alike."""


def _evaluate(
    a: NDArray[np.float64], b: NDArray[np.float64], x: NDArray[np.float64], log_limit: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Score (RMS mm; inf when implausible), spacing deviation and RMS of maps ``x`` (H, 9).

    The deviation is ``|log|x0|| + |log|x1||`` of the map's column lengths in
    the scaled coordinates (0 = exactly the given spacing); a map is
    plausible when each ``|log|`` is below ``log_limit``.
    """
    r = (a @ x[..., None])[..., 0] - b
    with np.errstate(divide="ignore", invalid="ignore"):
        log_norms = np.abs(np.log(np.linalg.norm(x[:, :6].reshape(-1, 3, 2), axis=1)))
        rms = np.sqrt(np.sum(r * r, axis=1) / (len(b) / 2))  # 2 equations per dot
    plausible = np.all(log_norms < log_limit, axis=1) & np.isfinite(rms)
    return np.where(plausible, rms, np.inf), log_norms.sum(axis=1), rms


def _constrained_fits(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    m: NDArray[np.float64],
    c: NDArray[np.float64],
    max_spacing_factor: float,
    rescue_below_mm: float,
    free_direction: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Best plausible orthogonal-axis map of each hypothesis and its score (RMS mm, inf if none).

    The constrained minimiser (:func:`fit_orthogonal_affine`) when it is
    plausible (both fitted spacings within ``max_spacing_factor`` of the given
    one). When it is not but fits within ``rescue_below_mm`` and the phantom
    leaves a direction free (``free_direction``), the tilt the minimiser chose
    may be what lengthened an axis: then the second constrained point along
    that direction (:func:`_second_solution`) if it is plausible, else the map
    at exactly the given spacing (:func:`fit_at_spacing`), which has no such
    freedom. Neither fits better than the minimiser (both are among the maps
    it ranges over), so the lower bounds of :func:`label_lines` still hold.
    Without a free direction the minimiser is the one map that fits best, and
    an implausible spacing means the dots do not fit the phantom (a wrong dot
    bends the map): forcing the spacing would only hide that, so it stays
    rejected.
    """
    log_limit = float(np.log(max_spacing_factor))
    x = fit_orthogonal_affine(m, c)
    score, _, rms = _evaluate(a, b, x, log_limit)
    for refit in (_second_solution, None) if free_direction else ():
        rescue = np.flatnonzero(np.isinf(score) & (rms <= rescue_below_mm))
        if not len(rescue):
            break
        if refit is None:
            again = fit_at_spacing(a[rescue], b, x[rescue])
        else:
            again = refit(m[rescue], x[rescue])
        again_score, _, _ = _evaluate(a[rescue], b, again, log_limit)
        ok = np.isfinite(again_score)
        x[rescue[ok]] = again[ok]
        score[rescue[ok]] = again_score[ok]
    return x, score


def _nearer_alike(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    m: NDArray[np.float64],
    x: NDArray[np.float64],
    max_spacing_factor: float,
) -> NDArray[np.float64]:
    """``x`` (9,), or the second constrained map (:func:`_second_solution`) if it fits alike
    (RMS within :data:`FIT_TIE_RELATIVE`) and its spacing is nearer the given one.

    Both maps then explain the dots equally well (a free tilt); only the
    spacing can choose, and the map carries the frame's spacing estimate.
    """
    log_limit = float(np.log(max_spacing_factor))
    pair = np.stack([x, _second_solution(m[None], x[None])[0]])
    score, deviation, _ = _evaluate(np.stack([a, a]), b, pair, log_limit)
    if np.isfinite(score[1]) and score[1] <= score[0] * (1 + FIT_TIE_RELATIVE):
        if deviation[1] < deviation[0]:
            return pair[1]
    return x


def label_lines(
    line_points_px: NDArray[np.float64],
    geometry: WireGeometry,
    hypotheses: Hypotheses,
    spacing_mm_per_px: float | NDArray[np.float64],
    *,
    max_spacing_factor: float = MAX_SPACING_FACTOR,
    max_score_mm: float = np.inf,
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
    max_score_mm : float
        Scores above this are of no interest (the caller rejects them): a
        hypothesis whose orthogonal-axis fit is implausible is fitted again at
        exactly ``spacing_mm_per_px`` only when it fits within this.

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
        x[chunk], score[chunk] = _constrained_fits(
            a[chunk],
            b,
            m[chunk],
            c[chunk],
            max_spacing_factor,
            max_score_mm,
            geometry.free_direction,
        )
        second = np.partition(score, 1)[1] if h > 1 else score[0]
        if done < h and lower[by_lower[done]] >= second:
            break
    order = np.argsort(score, kind="stable")
    best = int(order[0])
    runner_up = float(score[order[1]]) if h > 1 else np.inf
    points = lines[best] / spacing_mm_per_px + mean
    x_best = x[best]
    if geometry.free_direction and np.isfinite(score[best]):
        x_best = _nearer_alike(a[best], b, m[best], x_best, max_spacing_factor)
    lin_px = x_best[:6].reshape(3, 2) * spacing_mm_per_px
    t_px = x_best[6:] - lin_px @ mean
    normal = _cross3(lin_px[:, 0], lin_px[:, 1])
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


def _cross3(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.cross`` of two 3-vectors on Python floats (the same operations, a tenth of the time)."""
    (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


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
