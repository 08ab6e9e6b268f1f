"""The stylus tips of a phantom registration, and the choice between them by held-out error.

A :class:`TipCandidate` is one stylus tip carried through landmark placement
and registration; :func:`choose_tip` keeps the given tip or the touches' own
(refined) one by their leave-one-landmark-out errors, never by the in-sample
FRE or the swing fit. The method and its evidence are in
:mod:`uscal.calib.stylus.phantom_registration`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal.calib.stylus.landmark_placement import TouchPoints
from uscal.calib.stylus.landmarks import MIN_LANDMARKS, LandmarkRegistration, leave_one_out_errors

__all__ = ["MIN_LOO_GAIN_MM", "TipCandidate", "TipDecision", "choose_tip", "sole_tip"]

MIN_LOO_GAIN_MM = 0.01
"""A refined tip must lower the leave-one-out RMS by at least this much (mm), whatever the ratio."""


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
    better = gain >= min_loo_improvement and rms_g - rms_r >= MIN_LOO_GAIN_MM
    kept = "refined" if better and refine else "given"
    reason = _reason(kept, better, gain, min_loo_improvement, rms_g, rms_r, change, n)
    return given, refined, TipDecision(kept, reason, compared, gain, change, shape)


def _reason(
    kept: str,
    better: bool,
    gain: float,
    needed: float,
    rms_g: float,
    rms_r: float,
    change: float,
    n: int,
) -> str:
    """One line: the tip kept, both leave-one-out figures, why."""
    figures = (
        f"LOO {rms_r:.3f} mm RMS with the refined tip ({change:.2f} mm from the given one), "
        f"{rms_g:.3f} mm with the given tip, over {n} landmarks"
    )
    if kept == "refined":
        return f"kept the refined tip: {figures}"
    if better:
        return f"kept the given tip (refinement turned off): {figures}"
    if gain > 0:
        return (
            f"kept the given tip: {figures}; {100 * gain:.0f} % lower is not enough "
            f"(needs {100 * needed:.0f} %)"
        )
    return f"kept the given tip: {figures}"


def _loo_text(e: NDArray[np.float64]) -> str:
    e = e[np.isfinite(e)]
    return f"{_rms(e):.3f} mm RMS" if e.size else "not computed"


def sole_tip(candidate: TipCandidate) -> tuple[TipCandidate, TipDecision]:
    """The only candidate (no tip given: the touches' own), with its LOO errors over its fit."""
    reg = candidate.registration
    loo = leave_one_out_errors(reg.landmarks_mm, reg.points_mm, reg.used)[0]
    candidate = replace(candidate, loo_errors_mm=loo)
    decision = TipDecision(
        candidate.source,
        "estimated the tip from the touches' swings (no stylus calibration given; LOO "
        f"{_loo_text(loo)})",
        tuple(n for n, u in zip(reg.names, reg.used) if u),
    )
    return candidate, decision
