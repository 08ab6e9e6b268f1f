"""PhantomToReference from a recording of stylus touches; the stylus tip chosen held out.

:func:`register_phantom` runs the steps of :mod:`uscal.calib.registration`
on StylusToReference poses: find the touches, match them to the phantom's
landmarks, place each landmark (:mod:`uscal.calib.landmark_placement`) and
register. The stylus tip (StylusTipToStylus translation) is the one thing the
recording can also change: the touches' swings give a tip of their own.

Refining the tip from the swings fits the swings better by construction, and
that says nothing about the registration: a tip that slides or rolls in a
conical divot while the shaft swings does not pivot about one point, and the
swing fit then moves the tip along the shaft (on a real eight-landmark
recording by 1.35 mm, which raised the landmark FRE from 0.32 to 1.17 mm).
So when a tip is given and the touches determine one, both tips are carried
through the registration, and the one that predicts held-out landmarks better
is kept:

- for each tip, each landmark in turn is left out, PhantomToReference is
  fitted on the others, and the distance of the left-out touched point from
  where that fit puts it is its leave-one-out (LOO) error;
- the refined tip is kept only when its LOO RMS over the landmarks both fits
  use is at least 20 % (``min_loo_improvement``) and 0.01 mm lower than the
  given tip's; otherwise the given tip stays. The given tip is the hypothesis
  to beat: with a correct one, refinement only adds the swings' noise, and
  picking the lower of two nearly equal figures would take it half the
  time. On simulated sessions with a correct given tip the refined tip's LOO
  RMS was never more than 16 % lower (noise of the comparison); a given tip
  1 mm off raises its LOO RMS by 30-80 % over the refined one's when the
  stylus leans 30-45 degrees differently at different divots
  (``benchmarks/bench_landmark_placement.py``).

The in-sample FRE and the swing residuals of both tips are reported, never
used to choose. The comparison is only as strong as the touches are varied:
with the stylus held alike at every divot, a tip error shifts every touched
point by the same vector, which no landmark can see (:attr:`TipDecision.shape_change_mm`
says how much the tips change the touched points' shape).

References
----------
J. M. Fitzpatrick, J. B. West, C. R. Maurer Jr., "Predicting error in
rigid-body point-based registration", IEEE TMI 17(5):694-702, 1998.
doi:10.1109/42.736021 (FLE, FRE and TRE; the leave-one-out error of a
landmark estimates FLE and TRE at that landmark together).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError, InputError
from uscal._validation import check_choice
from uscal.calib.landmark_placement import (
    DEFAULT_PLACEMENT,
    PLACEMENT_METHODS,
    TouchPoints,
    place_touch_points,
)
from uscal.calib.registration import (
    MIN_LANDMARKS,
    DetectionParameters,
    LandmarkRegistration,
    Touch,
    detect_touches,
    estimate_tip_from_dwells,
    leave_one_out_errors,
    match_touches,
    register_landmarks,
)
from uscal.trackers.se3 import project_rigid

logger = logging.getLogger(__name__)

MIN_LOO_GAIN_MM = 0.01
"""A refined tip must lower the leave-one-out RMS by at least this much (mm), whatever the ratio."""

__all__ = [
    "PhantomRegistration",
    "RegistrationOptions",
    "TipCandidate",
    "TipDecision",
    "choose_tip",
    "register_phantom",
]


@dataclass(frozen=True, slots=True)
class RegistrationOptions:
    """Options of :func:`register_phantom` (the CLI builds one from its flags).

    Attributes
    ----------
    refine_tip : bool
        Offer the touches' own tip as a candidate against a given one (the
        held-out test decides). False keeps the given tip; the refined one is
        still computed and reported when the touches determine it.
    placement : {"pivot", "steady", "robust"}
        How each touch places its landmark (:mod:`uscal.calib.landmark_placement`).
    steady_window_s : float, s
        Window of the ``"steady"`` and ``"robust"`` placements.
    min_loo_improvement : float
        The refined tip is kept only when its leave-one-out RMS is lower than
        the given tip's by at least this fraction (and 0.01 mm).
    detection : DetectionParameters
    fle_mm, reject_outliers, outlier_threshold_mm : see :func:`register_landmarks`.
    pair_tolerance_mm, match_tolerance_mm : see :func:`match_touches`.
    """

    refine_tip: bool = True
    placement: str = DEFAULT_PLACEMENT
    steady_window_s: float = 1.0
    min_loo_improvement: float = 0.2
    detection: DetectionParameters = field(default_factory=DetectionParameters)
    fle_mm: float | None = None
    reject_outliers: bool = True
    outlier_threshold_mm: float = 2.0
    pair_tolerance_mm: float = 3.0
    match_tolerance_mm: float = 7.0

    def __post_init__(self) -> None:
        check_choice(self.placement, PLACEMENT_METHODS, "placement")
        if not np.isfinite(self.steady_window_s) or self.steady_window_s <= 0:
            raise InputError(f"steady_window_s must be positive, got {self.steady_window_s}")
        if not 0.0 <= self.min_loo_improvement < 1.0:
            raise InputError(
                f"min_loo_improvement must be in [0, 1), got {self.min_loo_improvement}"
            )


@dataclass(frozen=True, slots=True)
class TipCandidate:
    """One stylus tip carried through the registration.

    Attributes
    ----------
    source : str
        ``"given"``, ``"refined"`` (the touches' own tip) or ``"estimated"``
        (no tip given: the touches' tip is the only one).
    tip_mm, tip_sd_mm : (3,) ndarray of float, mm
        The tip (``Stylus`` frame) and its standard error per axis (zeros when unknown).
    points : TouchPoints
        The landmark point of every matched touch (landmark order) with this tip.
    registration : LandmarkRegistration
        PhantomToReference fitted with these points.
    loo_errors_mm : (L,) ndarray of float, mm
        Leave-one-out error of each landmark over the landmarks compared
        (:attr:`TipDecision.compared`; NaN elsewhere).
    """

    source: str
    tip_mm: NDArray[np.float64]
    tip_sd_mm: NDArray[np.float64]
    points: TouchPoints
    registration: LandmarkRegistration
    loo_errors_mm: NDArray[np.float64]

    def loo_summary_mm(self) -> dict[str, float | None]:
        """RMS, mean and max of the leave-one-out errors (None when not computed)."""
        e = self.loo_errors_mm[np.isfinite(self.loo_errors_mm)]
        if not e.size:
            return {"rms": None, "mean": None, "max": None}
        return {"rms": _rms(e), "mean": float(e.mean()), "max": float(e.max())}

    def to_dict(self, kept: bool) -> dict[str, Any]:
        """One entry of ``stylus.candidates`` in ``uscal.phantom_registration/1``."""
        reg = self.registration
        return {
            "source": self.source,
            "kept": kept,
            "tip_mm": self.tip_mm.tolist(),
            "tip_sd_mm": self.tip_sd_mm.tolist(),
            "fre_mm": {"mean": reg.fre_mean_mm, "rms": reg.fre_rms_mm, "max": reg.fre_max_mm},
            "loo_error_mm": self.loo_summary_mm(),
            "landmarks_used": int(reg.used.sum()),
            "touch_spread_rms_mm": float(np.sqrt(np.mean(self.points.spread_rms_mm**2))),
        }


@dataclass(frozen=True, slots=True)
class TipDecision:
    """Which tip was kept, and why.

    Attributes
    ----------
    kept : str
        The source of the tip kept.
    reason : str
        One line, with both leave-one-out figures.
    compared : tuple of str
        Landmarks of the comparison (used in the fits of every candidate).
    loo_improvement : float
        ``1 - LOO_rms(refined) / LOO_rms(given)`` over the compared landmarks
        (NaN without a comparison).
    tip_change_mm : float, mm
        Distance between the refined and the given tip (NaN without both).
    shape_change_mm : float, mm
        RMS residual of the rigid fit of one candidate's touched points onto
        the other's: how much the tip difference changes the points' shape,
        the only part the landmarks can see (NaN without both).
    """

    kept: str
    reason: str
    compared: tuple[str, ...] = ()
    loo_improvement: float = float("nan")
    tip_change_mm: float = float("nan")
    shape_change_mm: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return None if not np.isfinite(v) else float(v)

        return {
            "kept": self.kept,
            "reason": self.reason,
            "compared_landmarks": list(self.compared),
            "loo_improvement": num(self.loo_improvement),
            "tip_change_mm": num(self.tip_change_mm),
            "shape_change_mm": num(self.shape_change_mm),
        }


def _rms(e: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(e**2)))


def choose_tip(
    given: TipCandidate,
    refined: TipCandidate | None,
    *,
    min_loo_improvement: float = 0.2,
    refine: bool = True,
    why_not_refined: str = "",
) -> tuple[TipCandidate, TipCandidate | None, TipDecision]:
    """Keep the given or the refined tip by their leave-one-landmark-out errors.

    Parameters
    ----------
    given, refined : TipCandidate
        Same touches, same landmarks, in the same order; ``refined`` may be None
        (the swings do not determine a tip: ``why_not_refined`` says why).
    min_loo_improvement : float
        The refined tip must lower the LOO RMS by this fraction (and by
        :data:`MIN_LOO_GAIN_MM`).
    refine : bool
        False: compare and report, but keep the given tip.

    Returns
    -------
    (given, refined, decision)
        The candidates with their ``loo_errors_mm`` over the compared
        landmarks, and the decision.

    Notes
    -----
    Compared landmarks: those used in both fits (a landmark one tip flags as
    a wrong divot is left out of both), at least 4. The refined tip is kept
    when ``rms(e_r) <= (1 - min_loo_improvement) rms(e_g)`` and ``rms(e_g) -
    rms(e_r) >= 0.01 mm``.
    """
    from uscal.calib.rigid import register_rigid

    lm = given.registration.landmarks_mm
    names = given.registration.names
    common = given.registration.used.copy()
    if refined is not None:
        common &= refined.registration.used
    compared = tuple(n for n, c in zip(names, common) if c)
    e_g, _ = leave_one_out_errors(lm, given.registration.points_mm, common)
    given = replace(given, loo_errors_mm=e_g)
    if refined is None:
        reason = f"kept the given tip (LOO {_loo_text(e_g)}); not refined: {why_not_refined}"
        return given, None, TipDecision("given", reason, compared)
    e_r, _ = leave_one_out_errors(lm, refined.registration.points_mm, common)
    refined = replace(refined, loo_errors_mm=e_r)
    change = float(np.linalg.norm(refined.tip_mm - given.tip_mm))
    pts_g, pts_r = given.registration.points_mm[common], refined.registration.points_mm[common]
    n = int(common.sum())
    shape = register_rigid(pts_r, pts_g).rms_mm if n >= 3 else float("nan")
    if n < MIN_LANDMARKS:
        reason = (
            f"kept the given tip: only {n} landmarks are used by both tips, too few to "
            "compare them held out"
        )
        decision = TipDecision(
            "given", reason, compared, tip_change_mm=change, shape_change_mm=shape
        )
        return given, refined, decision
    rms_g, rms_r = _rms(e_g[common]), _rms(e_r[common])
    gain = 1.0 - rms_r / rms_g if rms_g > 0 else 0.0
    figures = (
        f"LOO {rms_r:.3f} mm RMS with the refined tip ({change:.2f} mm from the given one), "
        f"{rms_g:.3f} mm with the given tip, over {n} landmarks"
    )
    better = gain >= min_loo_improvement and rms_g - rms_r >= MIN_LOO_GAIN_MM
    if better and refine:
        kept, reason = "refined", f"kept the refined tip: {figures}"
    elif better:
        kept, reason = "given", f"kept the given tip (refinement turned off): {figures}"
    elif gain > 0:
        kept = "given"
        reason = (
            f"kept the given tip: {figures}; {100 * gain:.0f} % lower is not enough "
            f"(needs {100 * min_loo_improvement:.0f} %)"
        )
    else:
        kept, reason = "given", f"kept the given tip: {figures}"
    return given, refined, TipDecision(kept, reason, compared, gain, change, shape)


def _loo_text(e: NDArray[np.float64]) -> str:
    e = e[np.isfinite(e)]
    return f"{_rms(e):.3f} mm RMS" if e.size else "not computed"


# --------------------------------------------------------------------- result


@dataclass(frozen=True, slots=True)
class PhantomRegistration:
    """Result of :func:`register_phantom`: detection, matching, tip choice and registration.

    Attributes
    ----------
    registration : LandmarkRegistration
        With the tip kept (landmark names from the phantom).
    touches : tuple of Touch
        Every detected touch, in time order; ``pivot_mm`` is its landmark
        point with the tip kept (matched touches) or with the first tip.
    touch_landmarks : tuple of str or None
        The landmark each touch matched (None: no landmark).
    candidates : tuple of TipCandidate
        Every tip carried through the registration (the kept one first).
    decision : TipDecision
    placement : str
        How the landmarks were placed.
    tip_given_mm : (3,) ndarray of float or None
    n_frames, n_valid : int
        Frames in the recording and frames with a valid StylusToReference.
    warnings : tuple of str
    """

    registration: LandmarkRegistration
    touches: tuple[Touch, ...]
    touch_landmarks: tuple[str | None, ...]
    candidates: tuple[TipCandidate, ...]
    decision: TipDecision
    placement: str
    tip_given_mm: NDArray[np.float64] | None
    n_frames: int
    n_valid: int
    warnings: tuple[str, ...]

    @property
    def kept(self) -> TipCandidate:
        """The candidate whose tip was kept."""
        return self.candidates[0]

    @property
    def tip_mm(self) -> NDArray[np.float64]:
        """The tip kept (Stylus frame, mm)."""
        return self.kept.tip_mm

    @property
    def tip_sd_mm(self) -> NDArray[np.float64]:
        """Standard error of the tip kept (zeros when unknown). A tip error moves
        every touched point by about the same vector when the stylus is held alike
        at every divot: a common shift that the FRE and the TRE formula leave out."""
        return self.kept.tip_sd_mm

    @property
    def tip_source(self) -> str:
        """``"given"``, ``"refined"`` or ``"estimated"``."""
        return self.kept.source

    @property
    def phantom_to_reference(self) -> NDArray[np.float64]:
        """The registered PhantomToReference (4, 4)."""
        return self.registration.phantom_to_reference

    def to_dict(self) -> dict[str, Any]:
        """The ``uscal.phantom_registration/1`` JSON content (without provenance)."""
        reg = self.registration.to_dict()
        return {
            "schema": "uscal.phantom_registration/1",
            "PhantomToReference": reg.pop("PhantomToReference"),
            "error_mm": reg.pop("error_mm"),
            **reg,
            "stylus": {
                "tip_mm": self.tip_mm.tolist(),
                "tip_sd_mm": self.tip_sd_mm.tolist(),
                "StylusTipToStylus_source": self.tip_source,
                "tip_given_mm": None if self.tip_given_mm is None else self.tip_given_mm.tolist(),
                "candidates": [c.to_dict(kept=i == 0) for i, c in enumerate(self.candidates)],
                "decision": self.decision.to_dict(),
            },
            "landmark_placement": self.placement,
            "frames": {"total": self.n_frames, "valid": self.n_valid},
            "touches": [
                {**t.to_dict(), "landmark": name}
                for t, name in zip(self.touches, self.touch_landmarks)
            ],
            "warnings": list(self.warnings),
        }


# ------------------------------------------------------------------- workflow


@dataclass(frozen=True, slots=True)
class _Session:
    """The valid frames, the touches and their landmarks (shared by every candidate)."""

    poses: NDArray[np.float64]
    times_s: NDArray[np.float64]
    frame_index: NDArray[np.intp]  # valid frame -> caller's frame
    touches: tuple[Touch, ...]
    assignment: NDArray[np.intp]  # landmark index per touch, -1 none
    order: NDArray[np.intp]  # matched touches in landmark order
    landmarks_mm: NDArray[np.float64]
    names: tuple[str, ...]
    targets_mm: NDArray[np.float64] | None
    target_names: tuple[str, ...] | None


def _first_tip(
    poses: NDArray[np.float64], times: NDArray[np.float64], tip_mm: ArrayLike | None
) -> tuple[NDArray[np.float64], bool]:
    """(tip, given): the given tip checked, or a first estimate from the recording."""
    if tip_mm is None:
        if len(poses) < 10:
            raise DegenerateDataError(f"only {len(poses)} frames with a valid StylusToReference")
        return estimate_tip_from_dwells(poses, times), False
    tip = np.asarray(tip_mm, dtype=np.float64)
    if tip.shape != (3,) or not np.all(np.isfinite(tip)) or np.linalg.norm(tip) == 0:
        raise InputError("tip_mm must be a finite, non-zero (3,) vector")
    return tip.copy(), True


def _session(
    stylus_to_reference: ArrayLike,
    valid: ArrayLike,
    times_s: ArrayLike,
    phantom: Any,
    tip_mm: ArrayLike | None,
    options: RegistrationOptions,
    warnings: list[str],
) -> tuple[_Session, NDArray[np.float64], bool]:
    """Valid frames, first tip, touches (detected with it) and their landmarks."""
    poses_all = np.asarray(stylus_to_reference, dtype=np.float64)
    valid_arr = np.asarray(valid, dtype=bool)
    times_all = np.asarray(times_s, dtype=np.float64)
    n = len(poses_all)
    if poses_all.shape != (n, 4, 4) or valid_arr.shape != (n,) or times_all.shape != (n,):
        raise InputError(f"stylus_to_reference must be (N, 4, 4) with valid and times_s of ({n},)")
    landmarks = phantom.landmark_positions_mm
    names = tuple(lm.name for lm in phantom.landmarks)
    if len(landmarks) < MIN_LANDMARKS:
        raise InputError(
            f"the phantom has {len(landmarks)} landmarks; a registration needs at least "
            f"{MIN_LANDMARKS}"
        )
    # every computation uses rigid poses: rounding defects projected, gross ones left out
    projected, _, rigid, _ = project_rigid(poses_all)
    idx = np.flatnonzero(valid_arr & rigid)
    if not len(idx):
        raise DegenerateDataError(
            f"none of the {n} frames has a valid StylusToReference (a tool not seen, or "
            "matrices that are not rotations)"
        )
    poses, times = projected[idx], times_all[idx]
    tip0, given = _first_tip(poses, times, tip_mm)
    detection = detect_touches(poses, times, tip0, params=options.detection, refine_tip=False)
    warnings.extend(detection.warnings)
    _check_touch_count(len(detection.touches), options, given)
    points = np.array([t.pivot_mm for t in detection.touches])
    assignment = match_touches(
        points,
        landmarks,
        pair_tolerance_mm=options.pair_tolerance_mm,
        match_tolerance_mm=options.match_tolerance_mm,
    )
    matched = np.flatnonzero(assignment >= 0)
    for i in np.flatnonzero(assignment < 0):
        t = detection.touches[i]
        warnings.append(
            f"touch {i + 1} at {t.start_s:.1f}-{t.end_s:.1f} s matches no landmark of the "
            "phantom; not used"
        )
        logger.warning("%s", warnings[-1])
    if len(matched) < MIN_LANDMARKS:
        raise DegenerateDataError(
            f"only {len(matched)} of {len(detection.touches)} touches match the phantom's "
            f"landmark geometry, need at least {MIN_LANDMARKS}"
        )
    order = matched[np.argsort(assignment[matched])]
    wires = phantom.wires
    targets = np.array(
        [p for w in wires for p in (w.front_mm, 0.5 * (w.front_mm + w.back_mm), w.back_mm)]
    )
    target_names = tuple(f"{w.name}:{part}" for w in wires for part in ("front", "middle", "back"))
    session = _Session(
        poses=poses,
        times_s=times,
        frame_index=idx,
        touches=detection.touches,
        assignment=assignment,
        order=order,
        landmarks_mm=landmarks[assignment[order]],
        names=tuple(names[j] for j in assignment[order]),
        targets_mm=targets if len(targets) else None,
        target_names=target_names if len(targets) else None,
    )
    missing = [names[j] for j in range(len(names)) if j not in set(assignment.tolist())]
    if missing:
        warnings.append(f"landmarks not touched: {', '.join(missing)}")
        logger.info("%s", warnings[-1])
    return session, tip0, given


def _check_touch_count(found: int, options: RegistrationOptions, given: bool) -> None:
    if found >= MIN_LANDMARKS:
        return
    hint = (
        "; is the stylus calibration the one of this stylus? without one the tip is "
        "estimated from the recording)"
        if given
        else ")"
    )
    raise DegenerateDataError(
        f"found {found} landmark touches in the recording, need at least {MIN_LANDMARKS} "
        f"non-coplanar ones (rest the tip in each divot for more than "
        f"{options.detection.detection_time_s:g} s while swinging the shaft{hint}"
    )


def _candidate(
    source: str,
    tip: NDArray[np.float64],
    tip_sd: NDArray[np.float64],
    session: _Session,
    options: RegistrationOptions,
) -> TipCandidate:
    """Place the matched touches' landmarks with ``tip`` and register them."""
    frames = [session.touches[i].frames for i in session.order]
    points = place_touch_points(
        session.poses,
        session.times_s,
        frames,
        tip,
        method=options.placement,
        window_s=options.steady_window_s,
    )
    registration = register_landmarks(
        session.landmarks_mm,
        points.points_mm,
        names=session.names,
        fle_mm=options.fle_mm,
        targets_mm=session.targets_mm,
        target_names=session.target_names,
        outlier_threshold_mm=options.outlier_threshold_mm,
        reject_outliers=options.reject_outliers,
        quiet=True,
    )
    nan = np.full(len(session.names), np.nan)
    return TipCandidate(source, tip.copy(), tip_sd.copy(), points, registration, nan)


def _refined_tip(session: _Session) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The tip of the matched touches' swings alone (one pivot per touch, shared tip).

    The given tip is deliberately not used as a prior: a combination would
    inherit the given tip's error, which is what the comparison tests for.
    """
    from uscal.calib.pivot import calibrate_pivots

    frames = [session.touches[i].frames for i in session.order]
    sel = np.concatenate(frames)
    labels = np.concatenate([np.full(len(f), k) for k, f in enumerate(frames)])
    multi = calibrate_pivots(session.poses[sel], labels)
    return multi.tip_mm, multi.tip_sd_mm


def register_phantom(
    stylus_to_reference: ArrayLike,
    valid: ArrayLike,
    times_s: ArrayLike,
    phantom: Any,
    *,
    tip_mm: ArrayLike | None = None,
    tip_sd_mm: ArrayLike | None = None,
    options: RegistrationOptions | None = None,
) -> PhantomRegistration:
    """PhantomToReference from a continuous recording of landmark touches.

    Parameters
    ----------
    stylus_to_reference : (N, 4, 4) array_like of float
        StylusToReference per frame (e.g. from
        ``uscal.trackers.repository.frame_transforms(sequence, "StylusToReference")``).
    valid : (N,) array_like of bool
        Frames whose StylusToReference is valid.
    times_s : (N,) array_like of float, s
    phantom : PhantomDefinition
        Its landmarks (Phantom frame) and wires (TRE targets: each wire's
        midpoint and end points).
    tip_mm : (3,) array_like, optional
        A given stylus tip (StylusTipToStylus translation, e.g. from
        ``uscal pivot`` or a PLUS config); without one the tip is estimated
        from the touches (``"estimated"``).
    tip_sd_mm : (3,) array_like, optional
        Standard error of ``tip_mm`` (reported only).
    options : RegistrationOptions, optional

    Returns
    -------
    PhantomRegistration

    Raises
    ------
    DegenerateDataError
        Fewer than 4 touches found, touches that match no landmark geometry,
        coplanar landmarks, no stylus tip obtainable.
    InputError
        Bad shapes; a phantom without landmarks.

    Notes
    -----
    With a given tip whose touches also determine one, both are carried
    through placement and registration and :func:`choose_tip` keeps one by
    leave-one-landmark-out error (see the module notes).
    """
    options = options or RegistrationOptions()
    warnings: list[str] = []
    session, tip0, given = _session(
        stylus_to_reference, valid, times_s, phantom, tip_mm, options, warnings
    )
    if not given:
        try:
            tip_e, sd_e = _refined_tip(session)
        except DegenerateDataError as exc:
            raise DegenerateDataError(
                "no stylus calibration given and the touches' swings do not determine the "
                f"tip ({exc}): give --stylus-calibration"
            ) from None
        only = _candidate("estimated", tip_e, sd_e, session, options)
        reg = only.registration
        only = replace(
            only, loo_errors_mm=leave_one_out_errors(reg.landmarks_mm, reg.points_mm, reg.used)[0]
        )
        decision = TipDecision(
            "estimated",
            "estimated the tip from the touches' swings (no stylus calibration given; LOO "
            f"{_loo_text(only.loo_errors_mm)})",
            tuple(n for n, u in zip(reg.names, reg.used) if u),
        )
        candidates: tuple[TipCandidate, ...] = (only,)
    else:
        sd0 = np.zeros(3) if tip_sd_mm is None else np.asarray(tip_sd_mm, dtype=np.float64)
        given_c = _candidate("given", tip0, sd0 * np.ones(3), session, options)
        refined_c, why = None, ""
        try:
            tip_r, sd_r = _refined_tip(session)
            refined_c = _candidate("refined", tip_r, sd_r, session, options)
        except DegenerateDataError as exc:
            why = f"the touches do not determine a tip ({exc})"
        given_c, refined_c, decision = choose_tip(
            given_c,
            refined_c,
            min_loo_improvement=options.min_loo_improvement,
            refine=options.refine_tip,
            why_not_refined=why,
        )
        pair = (given_c, refined_c) if refined_c is not None else (given_c,)
        candidates = tuple(sorted(pair, key=lambda c: c.source != decision.kept))
    logger.debug("stylus tip: %s", decision.reason)
    for text in candidates[0].registration.warnings:  # the kept fit's (the others' stay quiet)
        logger.warning("%s", text)
    if decision.kept == "given" and np.isfinite(decision.tip_change_mm):
        _warn_unseen_tip_change(decision, warnings)
    tip_given = tip0 if given else None
    n_frames = len(np.asarray(valid))
    return _result(session, candidates, decision, options, tip_given, warnings, n_frames)


def _warn_unseen_tip_change(decision: TipDecision, warnings: list[str]) -> None:
    """Warn when the tips differ a lot but the touches cannot tell which is right."""
    if decision.tip_change_mm > 0.5 and decision.shape_change_mm < 0.1:
        warnings.append(
            f"the touches' own tip is {decision.tip_change_mm:.1f} mm from the given one, but "
            f"it changes the touched points' shape by only {decision.shape_change_mm:.2f} mm: "
            "the stylus was held alike at every divot, so the landmarks cannot tell which tip "
            "is right (lean the stylus differently at different divots, or recalibrate it)"
        )
        logger.warning("%s", warnings[-1])


def _result(
    session: _Session,
    candidates: tuple[TipCandidate, ...],
    decision: TipDecision,
    options: RegistrationOptions,
    tip_given: NDArray[np.float64] | None,
    warnings: list[str],
    n_frames: int,
) -> PhantomRegistration:
    """Touches in the caller's frame numbering, with the kept tip's landmark points."""
    kept = candidates[0]
    touches = list(session.touches)
    for k, i in enumerate(session.order):
        touches[i] = replace(
            touches[i],
            pivot_mm=kept.points.points_mm[k],
            pivot_sd_mm=float(kept.points.sd_mm[k]),
            residual_rms_mm=float(kept.points.spread_rms_mm[k]),
        )
    touches = [replace(t, frames=session.frame_index[t.frames]) for t in touches]
    names = tuple(_landmark_names(session))
    return PhantomRegistration(
        registration=kept.registration,
        touches=tuple(touches),
        touch_landmarks=names,
        candidates=candidates,
        decision=decision,
        placement=options.placement,
        tip_given_mm=tip_given,
        n_frames=n_frames,
        n_valid=len(session.frame_index),
        warnings=tuple(warnings) + kept.registration.warnings,
    )


def _landmark_names(session: _Session) -> list[str | None]:
    by_index = dict(zip(session.assignment[session.order].tolist(), session.names))
    return [by_index.get(int(j)) if j >= 0 else None for j in session.assignment]
