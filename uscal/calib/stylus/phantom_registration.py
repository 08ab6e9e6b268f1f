"""PhantomToReference from a recording of stylus touches; the stylus tip chosen held out.

:func:`register_phantom` runs the steps of :mod:`uscal.calib.stylus.landmarks`
on StylusToReference poses: find the touches, match them to the phantom's
landmarks, place each landmark (:mod:`uscal.calib.stylus.landmark_placement`) and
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
  time. Over 96 simulated sessions with a correct given tip the refined
  tip's LOO RMS was at most 8 % lower (the noise of the comparison); with a
  given tip 1 mm off it was at least 33 % lower (24 sessions, the stylus
  leaning 30-45 degrees differently at different divots;
  ``benchmarks/bench_landmark_placement.py``, table 2).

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
from uscal.calib.stylus._placement import DEFAULT_PLACEMENT, PLACEMENT_METHODS
from uscal.calib.stylus.landmark_placement import place_touch_points
from uscal.calib.stylus.landmarks import (
    MIN_LANDMARKS,
    DetectionParameters,
    LandmarkOptions,
    LandmarkRegistration,
    Touch,
    detect_touches,
    estimate_tip_from_dwells,
    match_touches,
    register_landmarks,
)
from uscal.calib.stylus.tip_choice import TipCandidate, TipDecision, choose_tip, sole_tip
from uscal.trackers.se3 import project_rigid

logger = logging.getLogger(__name__)


__all__ = [
    "PhantomRegistration",
    "RegistrationOptions",
    "TipCandidate",
    "TipDecision",
    "choose_tip",
    "register_phantom",
]  # TipCandidate, TipDecision and choose_tip are uscal.calib.stylus.tip_choice's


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
        How each touch places its landmark (:mod:`uscal.calib.stylus.landmark_placement`).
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
        LandmarkOptions(
            fle_mm=options.fle_mm,
            outlier_threshold_mm=options.outlier_threshold_mm,
            reject_outliers=options.reject_outliers,
            quiet=True,
        ),
        names=session.names,
        targets_mm=session.targets_mm,
        target_names=session.target_names,
    )
    nan = np.full(len(session.names), np.nan)
    return TipCandidate(source, tip.copy(), tip_sd.copy(), points, registration, nan)


def _refined_tip(session: _Session) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The tip of the matched touches' swings alone (one pivot per touch, shared tip).

    The given tip is deliberately not used as a prior: a combination would
    inherit the given tip's error, which is what the comparison tests for.
    """
    from uscal.calib.stylus.pivot import calibrate_pivots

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
    if given:
        sd0 = np.zeros(3) if tip_sd_mm is None else np.asarray(tip_sd_mm, dtype=np.float64)
        candidates, decision = _given_and_refined(session, tip0, sd0 * np.ones(3), options)
    else:
        candidates, decision = _estimated(session, options)
    logger.debug("stylus tip: %s", decision.reason)
    for text in candidates[0].registration.warnings:  # the kept fit's (the others' stay quiet)
        logger.warning("%s", text)
    if np.isfinite(decision.tip_change_mm):
        _warn_tip_change(decision, warnings)
    tip_given = tip0 if given else None
    n_frames = len(np.asarray(valid))
    return _result(session, candidates, decision, options, tip_given, warnings, n_frames)


def _given_and_refined(
    session: _Session,
    tip: NDArray[np.float64],
    tip_sd: NDArray[np.float64],
    options: RegistrationOptions,
) -> tuple[tuple[TipCandidate, ...], TipDecision]:
    """Both candidates (the refined one when the swings determine it), the kept one first."""
    given = _candidate("given", tip, tip_sd, session, options)
    refined, why = None, ""
    try:
        tip_r, sd_r = _refined_tip(session)
        refined = _candidate("refined", tip_r, sd_r, session, options)
    except DegenerateDataError as exc:
        why = f"the touches do not determine a tip ({exc})"
    given, refined, decision = choose_tip(
        given,
        refined,
        min_loo_improvement=options.min_loo_improvement,
        refine=options.refine_tip,
        why_not_refined=why,
    )
    pair = (given, refined) if refined is not None else (given,)
    return tuple(sorted(pair, key=lambda c: c.source != decision.kept)), decision


def _estimated(
    session: _Session, options: RegistrationOptions
) -> tuple[tuple[TipCandidate, ...], TipDecision]:
    """No tip given: the touches' own tip is the only candidate."""
    try:
        tip, tip_sd = _refined_tip(session)
    except DegenerateDataError as exc:
        raise DegenerateDataError(
            "no stylus calibration given and the touches' swings do not determine the "
            f"tip ({exc}): give --stylus-calibration"
        ) from None
    only, decision = sole_tip(_candidate("estimated", tip, tip_sd, session, options))
    return (only,), decision


def _warn_tip_change(decision: TipDecision, warnings: list[str]) -> None:
    """Warn when the two tips differ a lot: a bad calibration, or touches that cannot tell."""
    change = decision.tip_change_mm
    if change > 2.0:
        warnings.append(
            f"the touches put the tip {change:.1f} mm from the stylus calibration "
            "(a different stylus, or a bent tip?)"
        )
        logger.warning("%s", warnings[-1])
    if decision.kept == "given" and change > 0.5 and decision.shape_change_mm < 0.1:
        warnings.append(
            f"the touches' own tip is {change:.1f} mm from the given one, but it changes the "
            f"touched points' shape by only {decision.shape_change_mm:.2f} mm: the stylus was "
            "held alike at every divot, so the landmarks cannot tell which tip is right (lean "
            "the stylus differently at different divots, or recalibrate it)"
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
