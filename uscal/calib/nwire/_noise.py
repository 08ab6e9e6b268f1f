"""Residual models of the all-wire fit: errors shared by the dots of one frame.

The nine dots of a frame share the frame's tracker pose and phantom
registration, so their in-plane residuals (mm, x and y alternating as in
:mod:`uscal.calib.nwire.nonlinear`) are correlated within a frame and independent
between frames. Each model gives the block-diagonal covariance ``C_f`` of one
frame's residuals; the generalised least-squares (GLS) fit minimises the
whitened residuals ``W_f r_f`` with ``W_f = s C_f^(-1/2)`` (``s`` the dot
noise sd, so that ``W r`` stays in mm). The variance components are estimated
from the residuals by the method of moments and the fit repeated until they
settle (iterated feasible GLS; Searle, Casella & McCulloch 1992, ch. 3;
Harville 1977).

- ``"independent"``: ``C_f = s^2 I`` (ordinary least squares).
- ``"frame"``: a per-frame common in-plane shift, per image axis
  ``C = s_c^2 1 1^T + s_i^2 I`` (one-way random effect).
- ``"pose"``: a per-frame random 3D translation ``delta_f ~ N(0, Sigma)`` of
  the frame's wires, ``C_f = A_f Sigma A_f^T + D`` with ``A_f`` minus the
  translation columns of the Jacobian (a wire moved by delta crosses the
  plane at ``Pi delta``, which for an oblique wire includes its elevation).
- ``"rigid"``: a per-frame random rigid motion (rotation and translation,
  6 x 6 ``Sigma``) of the frame's wires relative to the image plane: what a
  tracker's pose error of either tool and a registration error do to a frame.
  ``A_f`` is minus the rotation and translation columns of the Jacobian (a
  rigid motion of the image plane is the inverse rigid motion of the wires).

``D`` is the dot noise, diagonal with one variance per image axis (lateral
and axial localisation differ: the PSF is wider laterally).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "NOISE_MODELS",
    "POSE_COLUMNS",
    "FrameNoise",
    "PoseWhitening",
    "block_diagonal_product",
    "frame_noise_components",
    "pose_noise_components",
]

NOISE_MODELS = ("independent", "frame", "pose", "rigid")
"""Residual models: independent residuals; a per-frame common in-plane shift plus the
rest; a per-frame random 3D translation of the wires plus the rest; a per-frame random
rigid motion (rotation and translation) of the wires plus the rest."""

POSE_COLUMNS = {"pose": slice(3, 6), "rigid": slice(0, 6)}
"""Jacobian columns (rotation 0:3, translation 3:6) spanned by each pose-error model."""


@dataclass(frozen=True, slots=True)
class FrameNoise:
    """Variance components of the in-plane residuals (mm^2).

    Attributes
    ----------
    common_var_mm2 : (2,) ndarray of float
        ``"frame"`` model: variance of the frame's common shift along x, y (NaN otherwise).
    rest_var_mm2 : (2,) ndarray of float
        Variance of each dot's own error along x (lateral) and y (axial).
    pose_cov_mm2 : (3, 3) or (6, 6) ndarray of float, or None
        ``"pose"`` / ``"rigid"`` models: covariance of the frame's random
        translation (mm^2) or rigid motion (rotation rad, translation mm, in
        the Jacobian's parameterisation); None for ``"frame"``.
    model : str
        ``"frame"``, ``"pose"`` or ``"rigid"``.
    """

    common_var_mm2: NDArray[np.float64]
    rest_var_mm2: NDArray[np.float64]
    pose_cov_mm2: NDArray[np.float64] | None = None
    model: str = "frame"


def _frame_slices(frames: NDArray[np.int64]) -> list[slice]:
    """Slices of the consecutive runs of equal frame index (dots of one frame)."""
    starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]])
    ends = np.r_[starts[1:], len(frames)]
    return [slice(int(lo), int(hi)) for lo, hi in zip(starts, ends, strict=True)]


def _frame_projections(
    a: NDArray[np.float64], runs: list[slice]
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]] | tuple[None, None]]:
    """Per frame, ``B = (A^T A)^-1 A^T`` and ``Q = I - A B`` of its rows of ``a`` (k columns),
    or ``(None, None)`` when ``A`` has no more rows than columns or is rank deficient.

    Frames with the same number of dots are done together: the batched SVD, product and
    solve give each frame's matrices as the per-frame calls do (LAPACK runs per matrix).
    """
    k = a.shape[1]
    out: list = [(None, None)] * len(runs)
    sizes = np.array([run.stop - run.start for run in runs])
    for n in np.unique(sizes):
        if 2 * n <= k:
            continue
        which = np.flatnonzero(sizes == n)
        af = np.stack([a[2 * runs[i].start : 2 * runs[i].stop] for i in which])  # (B, 2n, k)
        sv = np.linalg.svd(af, compute_uv=False)
        full_rank = sv[:, -1] > 1e-9 * sv[:, 0]
        which, af = which[full_rank], af[full_rank]
        if not len(which):
            continue
        at = af.transpose(0, 2, 1)
        b = np.linalg.solve(at @ af, at)  # (B, k, 2n)
        q = np.eye(2 * n) - af @ b
        for j, i in enumerate(which):
            out[i] = (b[j], q[j])
    return out


def pose_noise_components(
    residuals_mm: NDArray[np.float64],
    pose_jacobian: NDArray[np.float64],
    frames: NDArray[np.int64],
    *,
    model: str = "pose",
) -> FrameNoise:
    """Moment estimate of a per-frame random pose error plus independent dot noise.

    Model: the residuals of frame f are ``r_f = A_f delta_f + e_f`` with
    ``A_f`` minus the rows of ``pose_jacobian`` of frame f (k columns),
    ``delta_f ~ N(0, Sigma)`` and ``e_f ~ N(0, D)``, ``D`` diagonal with
    ``s_x^2`` on the x rows and ``s_y^2`` on the y rows. With the per-frame
    least-squares ``delta_f = B_f r_f`` (``B_f = (A^T A)^-1 A^T``) and
    residual ``Q_f r_f`` (``Q = I - A B``), the moments are
    ``E[|Q r|^2 on the x rows] = s_x^2 sum_{i,j in x} Q_ij^2 + s_y^2 sum_{i in x, j in y} Q_ij^2``
    (and the same for y), a 2 x 2 linear system, and
    ``Sigma = mean_f(delta_f delta_f^T) - mean_f(B_f D B_f^T)``, projected on
    the positive semi-definite cone. Frames whose ``A_f`` has not full column
    rank (too few dots) are left out of the moments.

    Parameters
    ----------
    residuals_mm : (2M,) ndarray of float, mm
    pose_jacobian : (2M, k) ndarray of float
        d(residuals)/d(pose error), e.g. the translation (k = 3) or rotation
        and translation (k = 6) columns of the fit's Jacobian.
    frames : (M,) ndarray of int
        Frame of each dot, runs of equal values (one run per frame).
    model : str
        Name stored in the result (``"pose"`` or ``"rigid"``).

    Returns
    -------
    FrameNoise
    """
    r = residuals_mm.reshape(-1)
    k = pose_jacobian.shape[1]
    a = -pose_jacobian
    lhs, rhs = np.zeros((2, 2)), np.zeros(2)
    outer, spread_x, spread_y, count = np.zeros((k, k)), np.zeros((k, k)), np.zeros((k, k)), 0
    runs = _frame_slices(frames)
    for run, (b, q) in zip(runs, _frame_projections(a, runs), strict=True):
        if b is None:
            continue
        rf = r[2 * run.start : 2 * run.stop]
        e = q @ rf
        q2 = q**2  # rows / columns alternate x, y
        lhs += [
            [q2[0::2, 0::2].sum(), q2[0::2, 1::2].sum()],
            [q2[1::2, 0::2].sum(), q2[1::2, 1::2].sum()],
        ]
        rhs += [float(e[0::2] @ e[0::2]), float(e[1::2] @ e[1::2])]
        delta = b @ rf
        outer += np.outer(delta, delta)
        spread_x += b[:, 0::2] @ b[:, 0::2].T
        spread_y += b[:, 1::2] @ b[:, 1::2].T
        count += 1
    if count == 0 or abs(np.linalg.det(lhs)) <= 1e-12 * max(np.abs(lhs).max(), 1e-300) ** 2:
        rest = np.full(2, float(np.mean(r**2)))
    else:
        rest = np.maximum(np.linalg.solve(lhs, rhs), 1e-12)
    cov = (outer - rest[0] * spread_x - rest[1] * spread_y) / max(count, 1)
    eig, vec = np.linalg.eigh(0.5 * (cov + cov.T))
    cov = (vec * np.maximum(eig, 0.0)) @ vec.T
    return FrameNoise(
        common_var_mm2=np.full(2, np.nan), rest_var_mm2=rest, pose_cov_mm2=cov, model=model
    )


def block_diagonal_product(
    groups: list[tuple[NDArray[np.intp], NDArray[np.float64]]], x: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``W @ x`` for a block-diagonal ``W`` given as :func:`_size_groups`, (R,) or (R, p).

    Each output row sums its block row's products in column order, starting from 0.0
    (``y_i = 0 + w_i1 x_1 + w_i2 x_2 + ...``, no fused multiply-add): the arithmetic of
    scipy's CSR product (``csr_matvec`` / ``csr_matvecs``) of the block-diagonal CSR matrix
    this replaced, so the same bits. A BLAS product would sum in another order.
    """
    x = np.asarray(x, dtype=np.float64)
    flat = x.reshape(len(x), -1)
    out = np.empty_like(flat)
    for rows, w in groups:  # rows (B, m): the blocks' rows; w (B, m, m)
        xb = flat[rows]  # (B, m, p)
        acc = np.zeros(xb.shape)
        for k in range(w.shape[2]):
            acc += w[:, :, k, None] * xb[:, None, k, :]
        out[rows.reshape(-1)] = acc.reshape(-1, flat.shape[1])
    return out.reshape(x.shape)


def _size_groups(
    blocks: list[NDArray[np.float64]],
) -> list[tuple[NDArray[np.intp], NDArray[np.float64]]]:
    """The square blocks of a block-diagonal matrix grouped by size: per size ``m``, the
    (B, m) row indices of its blocks and their (B, m, m) stack (blocks in diagonal order)."""
    sizes = np.array([len(b) for b in blocks], dtype=np.intp)
    starts = np.cumsum(sizes) - sizes
    groups = []
    for m in np.unique(sizes):
        which = np.flatnonzero(sizes == m)
        rows = starts[which, None] + np.arange(m)
        groups.append((rows, np.stack([blocks[i] for i in which]).reshape(len(which), m, m)))
    return groups


class PoseWhitening:
    """``(res, jac) -> (W res, W jac)`` with ``W`` block-diagonal, one block per frame.

    Built by :func:`pose_whitener`; :meth:`restricted` gives the whitening of a subset
    of its frames without recomputing a block (each block depends on its frame only).
    The products are :func:`block_diagonal_product` (numpy only: no scipy.sparse import).
    """

    __slots__ = ("blocks", "frame_ids", "groups")

    def __init__(self, blocks: list[NDArray[np.float64]], frame_ids: NDArray[np.int64]) -> None:
        self.blocks, self.frame_ids = blocks, frame_ids
        self.groups = _size_groups(blocks)

    def __call__(
        self, res: NDArray[np.float64], jac: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        w_res = block_diagonal_product(self.groups, res)
        return w_res, None if jac is None else block_diagonal_product(self.groups, jac)

    def restricted(self, used: NDArray[np.bool_]) -> PoseWhitening:
        """The whitening of the frames ``used`` (a mask over frame indices) of these."""
        keep = used[self.frame_ids]
        return PoseWhitening(
            [b for b, k in zip(self.blocks, keep, strict=True) if k], self.frame_ids[keep]
        )


def pose_whitener(
    pose_jacobian: NDArray[np.float64], frames: NDArray[np.int64], noise: FrameNoise
) -> PoseWhitening:
    """``(res, jac) -> (W res, W jac)``: ``W = s C^(-1/2)`` per frame, ``C = A Sigma A^T + D``.

    ``A`` is minus ``pose_jacobian`` (at the round's start), ``D`` the dot
    noise (``rest_var_mm2`` on the x and y rows), ``s`` the mean of the two
    axes' sd (so that the whitened residuals stay in mm).
    """
    a = -pose_jacobian
    cov = noise.pose_cov_mm2
    assert cov is not None
    rest = np.maximum(np.asarray(noise.rest_var_mm2, dtype=np.float64), 1e-12)
    gain = float(np.sqrt(rest).mean())
    runs = _frame_slices(frames)
    blocks: list[NDArray[np.float64]] = [np.zeros((0, 0))] * len(runs)
    # frames with the same number of dots are whitened together (batched eigh)
    sizes = np.array([run.stop - run.start for run in runs])
    for n in np.unique(sizes):
        which = np.flatnonzero(sizes == n)
        af = np.stack([a[2 * runs[i].start : 2 * runs[i].stop] for i in which])  # (B, 2n, k)
        c = af @ cov @ af.transpose(0, 2, 1) + np.diag(np.tile(rest, n))
        eig, vec = np.linalg.eigh(c)
        w = (vec / np.sqrt(eig)[:, None, :]) @ vec.transpose(0, 2, 1) * gain
        for j, i in enumerate(which):
            blocks[i] = w[j]
    return PoseWhitening(blocks, np.array([frames[run.start] for run in runs], dtype=np.int64))


def frame_noise_components(
    residuals_mm: NDArray[np.float64], frames: NDArray[np.int64], n_frames: int
) -> FrameNoise:
    """Method-of-moments (one-way ANOVA) estimate of the frame random-effect variances.

    Parameters
    ----------
    residuals_mm : (2M,) ndarray of float, mm
        In-plane residuals (x, y alternating) of M dots.
    frames : (M,) ndarray of int
        Frame of each dot.
    n_frames : int

    Returns
    -------
    FrameNoise
        ``rest_var`` = pooled within-frame variance (``sum (r - mean_f)^2 /
        sum (n_f - 1)``), ``common_var`` = ``mean_f(mean_f^2) - rest_var
        mean_f(1 / n_f)`` (floored at 0).

    References
    ----------
    Searle S. R., Casella G., McCulloch C. E., "Variance Components", Wiley
    1992, sect. 3.5 (ANOVA estimators of the one-way random model).
    """
    r = residuals_mm.reshape(-1, 2)
    count = np.bincount(frames, minlength=n_frames).astype(np.float64)
    has = count > 0
    common, rest = np.zeros(2), np.zeros(2)
    for axis in range(2):
        mean = np.bincount(frames, weights=r[:, axis], minlength=n_frames)[has] / count[has]
        full = np.zeros(n_frames)
        full[has] = mean
        dof = float(np.sum(count[has] - 1.0))
        within = float(np.sum((r[:, axis] - full[frames]) ** 2))
        rest[axis] = within / dof if dof > 0 else float(np.mean(r[:, axis] ** 2))
        spread = rest[axis] * float(np.mean(1.0 / count[has]))
        common[axis] = max(float(np.mean(mean**2)) - spread, 0.0)
    return FrameNoise(common_var_mm2=common, rest_var_mm2=rest)


def frame_whiten(
    res: NDArray[np.float64],
    jac: NDArray[np.float64] | None,
    frames: NDArray[np.int64],
    n_frames: int,
    noise: FrameNoise,
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Residuals (and Jacobian) premultiplied by the inverse square root of the frame covariance.

    Per frame and axis, ``C = s_c^2 1 1^T + s_i^2 I`` (n dots) has
    ``C^(-1/2) = (I - (k / n) 1 1^T) / s_i`` with ``k = 1 - s_i / sqrt(s_i^2 + n s_c^2)``:
    a fraction k of the frame's mean residual is removed. The result is scaled
    by the mean ``s_i`` of the two axes, so it stays in mm (the Huber scale and
    the frame-outlier rule keep their meaning).
    """
    r = res.reshape(-1, 2)
    count = np.bincount(frames, minlength=n_frames).astype(np.float64)
    n = np.maximum(count, 1.0)
    s_i = np.sqrt(np.maximum(noise.rest_var_mm2, 1e-12))
    out_r = np.empty_like(r)
    out_j = None if jac is None else np.empty_like(jac.reshape(len(r), 2, -1))
    j = None if jac is None else jac.reshape(len(r), 2, -1)
    for axis in range(2):
        k = 1.0 - s_i[axis] / np.sqrt(s_i[axis] ** 2 + n * noise.common_var_mm2[axis])
        gain = float(s_i.mean() / s_i[axis])
        coef = (k / n)[frames]
        mean_r = np.bincount(frames, weights=r[:, axis], minlength=n_frames)
        out_r[:, axis] = gain * (r[:, axis] - coef * mean_r[frames])
        if j is not None:
            for col in range(j.shape[2]):
                sums = np.bincount(frames, weights=j[:, axis, col], minlength=n_frames)
                out_j[:, axis, col] = gain * (j[:, axis, col] - coef * sums[frames])
    return out_r.reshape(-1), None if out_j is None else out_j.reshape(len(res), -1)
