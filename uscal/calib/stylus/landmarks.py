"""Phantom landmark registration: PhantomToReference from stylus touches of its divots.

Three steps, each usable alone:

1. :func:`detect_touches` finds, in a continuous tracked-stylus recording, the
   segments where the tip rests in a divot while the shaft swings (PLUS's
   landmark detector, ``vtkIGSIOLandmarkDetectionAlgo``: tip positions
   averaged over 0.2 s windows stay within a 1.5 mm box for at least 1 s while
   a point 10 cm up the shaft moves more than 30 mm; touches closer than a
   third of the 15 mm landmark spacing are the same landmark). Each touch's
   pivot point comes from :func:`uscal.calib.stylus.pivot.calibrate_pivots`, which
   can also estimate the tip offset from all touches together when the swings
   determine it.
2. :func:`match_touches` assigns touches to the phantom's landmarks by their
   geometry alone (inter-point distances, then a rigid fit), so the landmarks
   can be touched in any order and some may be left out.
3. :func:`register_landmarks` fits PhantomToReference by the closed-form rigid
   registration (:func:`uscal.calib.rigid.register_rigid`), reports the
   fiducial registration error (FRE) per landmark and overall, flags a
   landmark whose leave-one-out error stands out (a touch of the wrong divot)
   and drops it when enough landmarks remain, and predicts the target
   registration error (TRE) at the N-wires from the fiducial localisation
   error (FLE) by Fitzpatrick's formula.

:func:`uscal.calib.stylus.phantom_registration.register_phantom` runs all three on
StylusToReference poses, with the choice of the stylus tip by held-out error.

References
----------
J. M. Fitzpatrick, J. B. West, C. R. Maurer Jr., "Predicting error in
rigid-body point-based registration", IEEE TMI 17(5):694-702, 1998.
doi:10.1109/42.736021
B. K. P. Horn, J. Opt. Soc. Am. A 4(4):629-642, 1987. doi:10.1364/JOSAA.4.000629
PLUS toolkit: ``vtkPlusPhantomLandmarkRegistrationAlgo`` (Error = mean FRE),
``vtkIGSIOLandmarkDetectionAlgo`` (detector defaults).
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal._validation import as_points
from uscal.calib.rigid import register_rigid
from uscal.calib.stylus.touches import (
    DetectionParameters,
    Touch,
    TouchDetection,
    detect_touches,
    estimate_tip_from_dwells,
)

logger = logging.getLogger(__name__)

__all__ = [
    "DetectionParameters",
    "LandmarkOptions",
    "LandmarkRegistration",
    "Touch",
    "TouchDetection",
    "detect_touches",
    "estimate_tip_from_dwells",
    "expected_tre_mm",
    "leave_one_out_errors",
    "match_touches",
    "register_landmarks",
]

MIN_LANDMARKS = 4
"""Fewest matched, non-coplanar landmarks accepted for a registration."""

_FLE_FLOOR_MM = 0.05


# ----------------------------------------------------------------- TRE (Fitzpatrick)


def expected_tre_mm(
    fiducials_mm: ArrayLike, targets_mm: ArrayLike, fle_mm: float
) -> NDArray[np.float64]:
    """Expected RMS target registration error at target points (Fitzpatrick et al. 1998).

    Parameters
    ----------
    fiducials_mm : (N, 3) array_like of float, mm
        Fiducial (landmark) positions, any frame.
    targets_mm : (M, 3) array_like of float, mm
        Targets in the same frame.
    fle_mm : float, mm
        RMS fiducial localisation error (3D, isotropic, independent).

    Returns
    -------
    (M,) ndarray of float, mm
        ``sqrt(<TRE^2>)`` with ``<TRE^2(r)> = FLE^2 / N (1 + 1/3 sum_k d_k^2 / f_k^2)``
        (their eq. 46), ``d_k`` the distance of the target from the k-th
        principal axis of the fiducial configuration and ``f_k`` the RMS
        distance of the fiducials from that axis.
    """
    fid = as_points(fiducials_mm, 3, "fiducials_mm")
    tgt = as_points(targets_mm, 3, "targets_mm")
    n = len(fid)
    if n < 3:
        raise DegenerateDataError(f"expected TRE needs at least 3 fiducials, got {n}")
    centre = fid.mean(axis=0)
    centred = fid - centre
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt  # rows: principal axes
    proj_f = centred @ axes.T  # (N, 3) coordinates along the axes
    proj_t = (tgt - centre) @ axes.T
    ratio = np.zeros(len(tgt))
    for k in range(3):
        others = [j for j in range(3) if j != k]
        f2 = np.mean(np.sum(proj_f[:, others] ** 2, axis=1))
        d2 = np.sum(proj_t[:, others] ** 2, axis=1)
        if f2 <= 0:
            raise DegenerateDataError("expected TRE: the fiducials are collinear")
        ratio += d2 / f2
    return fle_mm * np.sqrt((1.0 + ratio / 3.0) / n)


# ------------------------------------------------------------------ registration


@dataclass(frozen=True, slots=True)
class LandmarkRegistration:
    """Result of :func:`register_landmarks`.

    Attributes
    ----------
    phantom_to_reference : (4, 4) ndarray of float
        PhantomToReference fitted on the landmarks in :attr:`used`.
    names : tuple of str
        Landmark names, in input order.
    landmarks_mm : (L, 3) ndarray, mm, Phantom frame
    points_mm : (L, 3) ndarray, mm, Reference frame
        The touched (stylus tip) points.
    residuals_mm : (L,) ndarray of float, mm
        FRE per landmark: ``|PhantomToReference landmark - point|`` (all landmarks).
    loo_errors_mm : (L,) ndarray of float, mm
        Leave-one-out error per landmark: its distance from the prediction of
        a fit without it (over the landmarks used; NaN where not computed).
    used : (L,) ndarray of bool
        Landmarks in the final fit.
    flagged : (L,) ndarray of bool
        Landmarks whose residual stands out (likely a touch of the wrong divot).
    fre_mean_mm, fre_rms_mm, fre_max_mm : float, mm
        FRE over the landmarks used; ``fre_mean_mm`` is PLUS's ``Error``.
    fle_mm : float, mm
        FLE used for the TRE: as given, or estimated from the FRE as
        ``FRE_rms sqrt(N / (N - 2))`` (Fitzpatrick 1998, <FRE^2> = (1 - 2/N) FLE^2).
    fle_estimated : bool
        Whether :attr:`fle_mm` was estimated from the FRE.
    target_names : tuple of str
        Names of the TRE targets (N-wire names) or empty.
    tre_mm : (M,) ndarray of float, mm
        Expected RMS TRE at each target.
    warnings : tuple of str
    """

    phantom_to_reference: NDArray[np.float64]
    names: tuple[str, ...]
    landmarks_mm: NDArray[np.float64]
    points_mm: NDArray[np.float64]
    residuals_mm: NDArray[np.float64]
    loo_errors_mm: NDArray[np.float64]
    used: NDArray[np.bool_]
    flagged: NDArray[np.bool_]
    fre_mean_mm: float
    fre_rms_mm: float
    fre_max_mm: float
    fle_mm: float
    fle_estimated: bool
    target_names: tuple[str, ...] = ()
    tre_mm: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    warnings: tuple[str, ...] = ()

    @property
    def tre_max_mm(self) -> float:
        """Largest expected RMS TRE over the targets (NaN without targets)."""
        return float(self.tre_mm.max()) if self.tre_mm.size else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form (the ``registration`` part of ``uscal.phantom_registration/1``)."""
        return {
            "PhantomToReference": self.phantom_to_reference.tolist(),
            "error_mm": self.fre_mean_mm,
            "fre_mm": {"mean": self.fre_mean_mm, "rms": self.fre_rms_mm, "max": self.fre_max_mm},
            "fle_mm": self.fle_mm,
            "fle_estimated": self.fle_estimated,
            "landmarks": [
                {
                    "name": name,
                    "phantom_mm": lm.tolist(),
                    "reference_mm": pt.tolist(),
                    "fre_mm": float(res),
                    "loo_error_mm": None if np.isnan(loo) else float(loo),
                    "used": bool(use),
                    "flagged": bool(flag),
                }
                for name, lm, pt, res, loo, use, flag in zip(
                    self.names,
                    self.landmarks_mm,
                    self.points_mm,
                    self.residuals_mm,
                    self.loo_errors_mm,
                    self.used,
                    self.flagged,
                )
            ],
            "tre_mm": {
                "max": None if not self.tre_mm.size else self.tre_max_mm,
                "targets": {n: float(v) for n, v in zip(self.target_names, self.tre_mm)},
            },
            "warnings": list(self.warnings),
        }


def _check_non_coplanar(
    landmarks: NDArray[np.float64], names: Sequence[str], min_mm: float
) -> None:
    n = len(landmarks)
    if n < MIN_LANDMARKS:
        raise DegenerateDataError(
            f"phantom registration needs at least {MIN_LANDMARKS} landmarks, got {n}"
            + (f" ({', '.join(names)})" if names else "")
        )
    sv = np.linalg.svd(landmarks - landmarks.mean(axis=0), compute_uv=False) / np.sqrt(n)
    if sv[2] < min_mm:
        raise DegenerateDataError(
            f"phantom registration: the {n} landmarks {', '.join(names)} are (nearly) coplanar "
            f"(RMS distance from their plane {sv[2]:.2f} mm < {min_mm:g} mm); touch at least "
            f"{MIN_LANDMARKS} landmarks that are not in one plane"
        )


def leave_one_out_errors(
    landmarks_mm: ArrayLike, points_mm: ArrayLike, use: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Leave-one-landmark-out prediction error of each used landmark and its expected size.

    Parameters
    ----------
    landmarks_mm : (L, 3) array_like of float, mm, ``Phantom`` frame
    points_mm : (L, 3) array_like of float, mm, ``Reference`` frame (the touched points)
    use : (L,) array_like of bool
        The landmarks taking part (at least 4, so that every fit has 3).

    Returns
    -------
    errors_mm : (L,) ndarray of float, mm
        For landmark i: the distance of its touched point from where the
        rigid fit (Horn) on the other used landmarks puts it: a held-out error,
        which a change of the touched points (another stylus tip, another way
        of placing them) cannot lower by fitting them better. NaN where not
        used (all NaN with fewer than 4 used).
    expected_mm : (L,) ndarray of float, mm
        Its expected RMS, ``sqrt(FLE^2 + TRE_i^2)``, with the FLE estimated
        from the other landmarks' residuals (Fitzpatrick 1998).
    """
    return _loo_errors(
        as_points(landmarks_mm, 3, "landmarks_mm"),
        as_points(points_mm, 3, "points_mm"),
        np.asarray(use, dtype=bool),
    )


def _loo_errors(
    landmarks: NDArray[np.float64], points: NDArray[np.float64], use: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`leave_one_out_errors` without the checks."""
    err = np.full(len(landmarks), np.nan)
    expected = np.full(len(landmarks), np.nan)
    idx = np.flatnonzero(use)
    if len(idx) < 4:
        return err, expected
    for i in idx:
        rest = idx[idx != i]
        reg = register_rigid(landmarks[rest], points[rest])
        err[i] = float(np.linalg.norm(reg.apply(landmarks[i : i + 1])[0] - points[i]))
        n_rest = len(rest)
        fle = reg.rms_mm * np.sqrt(n_rest / (n_rest - 2))
        tre = float(expected_tre_mm(landmarks[rest], landmarks[i : i + 1], fle)[0])
        expected[i] = float(np.hypot(fle, tre))
    return err, expected


@dataclass(frozen=True, slots=True)
class LandmarkOptions:
    """How :func:`register_landmarks` fits and screens the landmarks.

    Attributes
    ----------
    fle_mm : float, optional
        Known RMS fiducial localisation error; default: estimated from the FRE.
    outlier_threshold_mm, outlier_ratio : float
        A landmark is flagged when its leave-one-out error (its distance from
        where a fit on the other landmarks puts it) exceeds both
        ``outlier_threshold_mm`` and ``outlier_ratio`` times its expected RMS
        ``sqrt(FLE^2 + TRE^2)`` (FLE estimated from the other landmarks'
        residuals, TRE at that landmark by Fitzpatrick's formula).
    reject_outliers : bool
        Drop flagged landmarks from the fit, one at a time (worst first), as
        long as at least 4 non-coplanar landmarks remain.
    min_out_of_plane_mm : float
        The landmarks used must have an RMS distance of at least this from their best plane.
    quiet : bool
        Log the warnings at DEBUG level only (they are in the result either
        way): for a candidate fit that may not be kept.
    """

    fle_mm: float | None = None
    outlier_threshold_mm: float = 2.0
    outlier_ratio: float = 3.0
    reject_outliers: bool = True
    min_out_of_plane_mm: float = 1.0
    quiet: bool = False

    def __post_init__(self) -> None:
        fle = self.fle_mm
        if fle is not None and (not np.isfinite(fle) or fle < 0):
            raise InputError(f"fle_mm must be a finite non-negative number, got {fle}")


def register_landmarks(
    landmarks_mm: ArrayLike,
    points_mm: ArrayLike,
    options: LandmarkOptions | None = None,
    *,
    names: Sequence[str] | None = None,
    targets_mm: ArrayLike | None = None,
    target_names: Sequence[str] | None = None,
) -> LandmarkRegistration:
    """PhantomToReference from corresponding landmarks (Phantom) and touched points (Reference).

    Parameters
    ----------
    landmarks_mm : (L, 3) array_like of float, mm
        Landmark positions in the ``Phantom`` frame.
    points_mm : (L, 3) array_like of float, mm
        The stylus-tip points in the ``Reference`` frame, same order.
    options : LandmarkOptions, optional
        FLE, outlier screening and coplanarity limit (default ``LandmarkOptions()``).
    names : sequence of str, optional
        Landmark names for messages (default ``#1``, ``#2``, ...).
    targets_mm : (M, 3) array_like, optional
        Points of the ``Phantom`` frame where the expected TRE is wanted (the N-wires).
    target_names : sequence of str, optional

    Returns
    -------
    LandmarkRegistration

    Raises
    ------
    InputError
        Shapes differ, non-finite values, names of the wrong length.
    DegenerateDataError
        Fewer than 4 landmarks, or coplanar ones.
    """
    opts = LandmarkOptions() if options is None else options
    lm = as_points(landmarks_mm, 3, "landmarks_mm")
    pts = as_points(points_mm, 3, "points_mm")
    if lm.shape != pts.shape:
        raise InputError(
            f"landmarks_mm and points_mm must have the same shape, got {lm.shape} and {pts.shape}"
        )
    n = len(lm)
    names = tuple(names) if names is not None else tuple(f"#{i + 1}" for i in range(n))
    if len(names) != n:
        raise InputError(f"names must have {n} entries, got {len(names)}")
    _check_non_coplanar(lm, names, opts.min_out_of_plane_mm)
    use, flagged, warnings = _screen_outliers(lm, pts, names, opts)
    reg = register_rigid(lm[use], pts[use])
    residuals = np.linalg.norm(reg.apply(lm) - pts, axis=1)
    loo, _ = _loo_errors(lm, pts, use)
    r_used = residuals[use]
    n_used = int(use.sum())
    rms = float(np.sqrt(np.mean(r_used**2)))
    if opts.fle_mm is None:
        fle, estimated = rms * np.sqrt(n_used / max(n_used - 2, 1)), True
    else:
        fle, estimated = float(opts.fle_mm), False
    tre, tnames = _expected_tre(lm[use], targets_mm, target_names, fle)
    return LandmarkRegistration(
        phantom_to_reference=reg.source_to_target,
        names=names,
        landmarks_mm=lm.copy(),
        points_mm=pts.copy(),
        residuals_mm=residuals,
        loo_errors_mm=loo,
        used=use,
        flagged=flagged,
        fre_mean_mm=float(r_used.mean()),
        fre_rms_mm=rms,
        fre_max_mm=float(r_used.max()),
        fle_mm=float(fle),
        fle_estimated=estimated,
        target_names=tnames,
        tre_mm=tre,
        warnings=tuple(warnings),
    )


def _screen_outliers(
    lm: NDArray[np.float64],
    pts: NDArray[np.float64],
    names: tuple[str, ...],
    opts: LandmarkOptions,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], list[str]]:
    """Landmarks used and flagged (wrong-divot touches, worst first), with the warnings."""
    n = len(lm)
    use = np.ones(n, dtype=bool)
    flagged = np.zeros(n, dtype=bool)
    warnings: list[str] = []
    while True:
        loo, expected = _loo_errors(lm, pts, use)
        valid = use & ~np.isnan(loo) & ~flagged
        candidates = (
            valid
            & (loo > opts.outlier_threshold_mm)
            & (loo > opts.outlier_ratio * np.maximum(expected, _FLE_FLOOR_MM))
        )
        if not candidates.any():
            break
        worst = int(np.argmax(np.where(candidates, loo, -np.inf)))
        flagged[worst] = True
        keep = use.copy()
        keep[worst] = False
        can_drop = opts.reject_outliers and keep.sum() >= MIN_LANDMARKS
        if can_drop:
            try:
                _check_non_coplanar(
                    lm[keep], [names[i] for i in np.flatnonzero(keep)], opts.min_out_of_plane_mm
                )
            except DegenerateDataError:
                can_drop = False
        action = "left out of the fit" if can_drop else "kept in the fit"
        warnings.append(
            f"landmark {names[worst]}: the touched point is {loo[worst]:.1f} mm from where the "
            f"other landmarks put it (expected about {expected[worst]:.2f} mm): likely the "
            f"wrong divot; {action}"
        )
        logger.log(logging.DEBUG if opts.quiet else logging.WARNING, "%s", warnings[-1])
        if not can_drop:
            break
        use = keep
    return use, flagged, warnings


def _expected_tre(
    landmarks_used_mm: NDArray[np.float64],
    targets_mm: ArrayLike | None,
    target_names: Sequence[str] | None,
    fle_mm: float,
) -> tuple[NDArray[np.float64], tuple[str, ...]]:
    """Expected TRE (mm) at the targets and their names (empty without targets)."""
    if targets_mm is None:
        return np.zeros(0), ()
    tgt = as_points(targets_mm, 3, "targets_mm")
    tre = expected_tre_mm(landmarks_used_mm, tgt, fle_mm)
    tnames = (
        tuple(target_names)
        if target_names is not None
        else tuple(f"target {i + 1}" for i in range(len(tgt)))
    )
    if len(tnames) != len(tgt):
        raise InputError(f"target_names must have {len(tgt)} entries, got {len(tnames)}")
    return tre, tnames


# -------------------------------------------------------------------- matching


def match_touches(
    points_mm: ArrayLike,
    landmarks_mm: ArrayLike,
    *,
    pair_tolerance_mm: float = 3.0,
    match_tolerance_mm: float = 7.0,
    ambiguity_margin_mm: float = 1.0,
) -> NDArray[np.intp]:
    """Assign touched points to landmarks by geometry alone (any order, any subset).

    Parameters
    ----------
    points_mm : (K, 3) array_like of float, mm
        Touched points (Reference frame).
    landmarks_mm : (L, 3) array_like of float, mm
        Landmarks (Phantom frame).
    pair_tolerance_mm : float, mm
        Inter-point distances of a seed triple must match the landmarks' within this.
    match_tolerance_mm : float, mm
        After the rigid fit of a seed triple, a point within this of a landmark
        is assigned to it (one point per landmark).
    ambiguity_margin_mm : float, mm
        Refuse when another assignment of as many points fits with an RMS
        residual (unmatched points counted at ``match_tolerance_mm``) within
        this of the best one.

    Returns
    -------
    (K,) ndarray of int
        Landmark index of each point, -1 for points that match none.

    Raises
    ------
    DegenerateDataError
        Fewer than 3 points; no triple of points matches the landmark
        geometry; or two different assignments fit equally well (a symmetric
        subset of landmarks).

    Notes
    -----
    Every triple of points (not collinear) whose three distances match an
    ordered triple of landmarks seeds a rigid fit (Horn); the fit assigns
    each point to the nearest landmark within ``match_tolerance_mm``. The
    assignment with the most points wins, ties broken by the truncated sum of
    squared residuals; then it is refitted on all its points and reassigned.
    """
    pts = as_points(points_mm, 3, "points_mm")
    lms = as_points(landmarks_mm, 3, "landmarks_mm")
    k, n_lm = len(pts), len(lms)
    if k < 3 or n_lm < 3:
        raise DegenerateDataError(
            f"landmark matching needs at least 3 touches and 3 landmarks, got {k} and {n_lm}"
        )
    seen = _seeded_assignments(pts, lms, pair_tolerance_mm, match_tolerance_mm)
    best: tuple[int, float, NDArray[np.intp]] | None = None
    for key, score in seen.items():
        if best is None or (score[0], -score[1]) > (best[0], -best[1]):
            best = (score[0], score[1], np.frombuffer(key, dtype=np.intp))
    if best is None:
        raise DegenerateDataError(
            f"the {k} touched points match no part of the phantom's landmark geometry "
            f"(no triple of them has the distances of a triple of the {n_lm} landmarks "
            f"within {pair_tolerance_mm:g} mm): wrong phantom, or a scaled print?"
        )
    # ambiguity: a different assignment with as many points and nearly as small residuals
    count_best, cost_best, out_best = best
    rms_best = np.sqrt(cost_best / k)
    for key, (count, cost) in seen.items():
        other = np.frombuffer(key, dtype=np.intp)
        if count == count_best and not np.array_equal(other, out_best):
            if np.sqrt(cost / k) < rms_best + ambiguity_margin_mm:
                raise DegenerateDataError(
                    f"the {k} touched points match the phantom's landmarks in more than one "
                    f"way (a symmetric subset; residuals {rms_best:.2f} and "
                    f"{np.sqrt(cost / k):.2f} mm RMS): touch more landmarks"
                )
    return out_best.copy()


def _assign(
    pts: NDArray[np.float64],
    lms: NDArray[np.float64],
    transform: NDArray[np.float64],
    match_tolerance_mm: float,
) -> tuple[NDArray[np.intp], float]:
    """Each point's nearest free landmark within the tolerance after ``transform``, and the
    truncated sum of squared distances (unmatched points count the tolerance)."""
    k, n_lm = len(pts), len(lms)
    mapped = lms @ transform[:3, :3].T + transform[:3, 3]
    dist = np.linalg.norm(pts[:, None] - mapped[None], axis=2)  # (K, L)
    out = np.full(k, -1, dtype=np.intp)
    taken = np.zeros(n_lm, dtype=bool)
    cost = 0.0
    for flat in np.argsort(dist, axis=None):
        i, j = divmod(int(flat), n_lm)
        if dist[i, j] > match_tolerance_mm:
            break
        if out[i] >= 0 or taken[j]:
            continue
        out[i], taken[j] = j, True
    for i in range(k):
        d = dist[i, out[i]] if out[i] >= 0 else match_tolerance_mm
        cost += min(d, match_tolerance_mm) ** 2
    return out, cost


def _seeded_assignments(
    pts: NDArray[np.float64],
    lms: NDArray[np.float64],
    pair_tolerance_mm: float,
    match_tolerance_mm: float,
) -> dict[bytes, tuple[int, float]]:
    """Every assignment a matching seed triple leads to (refitted on all its points),
    in the order found: ``{assignment bytes: (points matched, cost)}``."""
    k = len(pts)
    dp = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    dl = np.linalg.norm(lms[:, None] - lms[None], axis=2)
    seen: dict[bytes, tuple[int, float]] = {}
    for i, j, m in itertools.combinations(range(k), 3):
        a, b, c = pts[i], pts[j], pts[m]
        if np.linalg.norm(np.cross(b - a, c - a)) < 1.0 * max(dp[i, j], dp[i, m], 1.0):
            continue  # nearly collinear seed
        ok = (
            (np.abs(dl[:, :, None] - dp[i, j]) <= pair_tolerance_mm)
            & (np.abs(dl[None, :, :] - dp[j, m]) <= pair_tolerance_mm)
            & (np.abs(dl[:, None, :] - dp[i, m]) <= pair_tolerance_mm)
        )
        for la, lb, lc in zip(*np.nonzero(ok)):
            if la == lb or lb == lc or la == lc:
                continue
            seed_lm = lms[[la, lb, lc]]
            if np.linalg.norm(np.cross(seed_lm[1] - seed_lm[0], seed_lm[2] - seed_lm[0])) < 1.0:
                continue
            reg = register_rigid(seed_lm, pts[[i, j, m]])
            out, _ = _assign(pts, lms, reg.source_to_target, match_tolerance_mm)
            used = out >= 0
            if used.sum() < 3:
                continue
            try:
                reg = register_rigid(lms[out[used]], pts[used])
            except DegenerateDataError:
                continue
            out, cost = _assign(pts, lms, reg.source_to_target, match_tolerance_mm)
            key = out.tobytes()
            if key not in seen:
                seen[key] = (int((out >= 0).sum()), cost)
    return seen
