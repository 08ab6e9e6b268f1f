"""The PhantomToReference correction decision and the cross-validation over time blocks.

``refine_phantom="auto"`` of :class:`uscal.calib.nwire.options.NWireOptions` fits the
calibration with and without a small rigid correction of PhantomToReference and keeps
the correction only when it predicts held-out contiguous time blocks better
(:func:`_decide_phantom_correction`); the same K-fold cross-validation
(:func:`_cross_validate`) gives ``uscal nwire --cross-validate K``'s held-out figures,
with the decision made again inside each training fold (nested).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import DegenerateDataError
from uscal._progress import progress
from uscal.calib.nwire._inputs import _poses_at_lag
from uscal.calib.nwire._solve import _Fit, _Problem, _solve
from uscal.calib.nwire.metrics import (
    contiguous_blocks,
    pre3d_statistics,
    reprojection_2d_statistics,
)
from uscal.calib.nwire.middle_wire import middle_wire_points, wire_image_points, wire_lines
from uscal.calib.nwire.options import NWireOptions
from uscal.phantoms.model import PhantomDefinition
from uscal.trackers.se3 import invert

__all__ = [
    "DECISION_BLOCKS",
    "DECISION_MARGIN",
    "MAX_CORRECTION_RATIO",
    "MIN_DECISION_FRAMES",
    "correction_rms_mm",
]

DECISION_BLOCKS = 5
"""Contiguous time blocks of the cross-validation that decides ``refine_phantom="auto"``."""

DECISION_MARGIN = 0.05
"""Relative margin of ``refine_phantom="auto"``: the correction is kept only when it
lowers both the held-out 2D RMS and the held-out PRE3D mean by more than this fraction
(and in most blocks). With the exact PhantomToReference the correction only fits noise:
on 7 simulations its held-out figures changed by -0.8 % to +9 % and it was kept in none
of 21; with a PhantomToReference 0.66 mm off it lowered them by 15-52 % in 7 of 7 (seed 0),
but by less than the margin in 9 of 21 (errors ImageToProbe absorbs;
``benchmarks/bench_estimators.py``, ``docs/nwire.md``)."""

MAX_CORRECTION_RATIO = 3.0
"""Largest PhantomToReference correction ``refine_phantom="auto"`` accepts, as a multiple of
the stated registration error (RMS displacement of the wire end points, the measure of
:func:`uscal.simulate.nwire.perturbed_phantom_to_reference`). A larger one is not a
registration error the config could have: the correction is trading with ImageToProbe
(the held-out blocks of one session cannot see that trade), so the uncorrected fit is kept."""

MIN_DECISION_FRAMES = 30
"""Fewest segmented frames on which ``refine_phantom="auto"`` cross-validates (6 per block
of :data:`DECISION_BLOCKS`); on fewer it keeps the uncorrected fit and says so."""


def correction_rms_mm(correction: NDArray[np.float64], phantom: PhantomDefinition) -> float:
    """RMS displacement (mm) of the phantom's wire end points by a rigid correction.

    ``correction`` acts in the Phantom frame (PhantomToReference @ correction), as
    the ``phantom_correction`` of :class:`uscal.calib.nwire.nonlinear.NonlinearSolution`.
    """
    ends = np.array([p for w in phantom.wires for p in (w.front_mm, w.back_mm)])
    moved = ends @ correction[:3, :3].T + correction[:3, 3]
    return float(np.sqrt(np.mean(np.sum((moved - ends) ** 2, axis=1))))


def _fit(
    problem: _Problem, mask: NDArray[np.bool_], opts: NWireOptions
) -> tuple[_Fit, dict[str, Any] | None]:
    """The calibration on ``mask``'s frames with the phantom-correction mode resolved.

    Returns the fit and, for the nonlinear method, the decision record
    (``NWireCalibration.refinement["phantom_correction"]``).
    """
    mode = opts.refine_phantom
    if opts.method != "nonlinear" or mode != "auto":
        on = mode == "on"
        fit = _solve(problem, mask, opts, refine_phantom=on)
        if opts.method != "nonlinear":
            return fit, None
        kept, reason = (
            ("corrected", "estimated as asked") if on else ("uncorrected", "not estimated")
        )
        return fit, {"mode": mode, "kept": kept, "reason": reason}
    return _decide_phantom_correction(problem, mask, opts)


def _held_out(cv: dict[str, Any]) -> dict[str, Any]:
    """The figures of a cross-validation that the phantom-correction decision compares."""
    return {
        "reprojection2d_rms_mm": float(cv["reprojection2d_mm"]["rms"]),
        "pre3d_mean_mm": float(cv["pre3d_mm"]["mean"]),
        "per_block_reprojection2d_rms_mm": [b["reprojection2d_rms_mm"] for b in cv["per_block"]],
        "per_block_pre3d_mean_mm": [b["pre3d_mean_mm"] for b in cv["per_block"]],
    }


def _decide_phantom_correction(
    problem: _Problem, mask: NDArray[np.bool_], opts: NWireOptions
) -> tuple[_Fit, dict[str, Any]]:
    """``refine_phantom="auto"``: keep the PhantomToReference correction only if it predicts.

    Both candidates (without and with the correction) are cross-validated over
    :data:`DECISION_BLOCKS` contiguous blocks of ``mask``'s frames; the corrected
    one is kept only when it lowers both the held-out 2D RMS and the held-out PRE3D
    mean by more than :data:`DECISION_MARGIN` (relative), lower in most blocks on
    both, and no larger than :data:`MAX_CORRECTION_RATIO` times the config's stated
    PhantomToReference error (``phantom_to_reference_error_mm``, when known). A
    correction the frames do not determine (the solver's conditioning check refuses
    it, on all frames or in a fold, or it is implausibly large) keeps the uncorrected
    fit, with that reason.
    """
    plain = _solve(problem, mask, opts, refine_phantom=False)
    record: dict[str, Any] = {
        "mode": "auto",
        "kept": "uncorrected",
        "blocks": DECISION_BLOCKS,
        "margin": DECISION_MARGIN,
    }
    n_frames = int((mask & problem.capture.segmented).sum())
    if n_frames < MIN_DECISION_FRAMES:
        record["reason"] = (
            f"{n_frames} segmented frames, too few to cross-validate the "
            f"correction (needs {MIN_DECISION_FRAMES})"
        )
        return plain, record

    def held_out(fit: _Fit, mode: str) -> dict[str, Any]:
        fold_opts = dataclasses.replace(opts, refine_phantom=mode)
        cv = _cross_validate(
            problem, DECISION_BLOCKS, fit.image_to_probe, fold_opts, mask=mask, quiet=True
        )
        return _held_out(cv)

    try:
        corrected = _solve(problem, mask, opts, refine_phantom=True)
        on = held_out(corrected, "on")
    except DegenerateDataError as exc:
        record["candidates"] = {"corrected": {"refused": str(exc)}}
        record["reason"] = f"the correction is not determined by these frames: {exc}"
        return plain, record
    off = held_out(plain, "off")
    assert corrected.solution is not None
    on["correction_rms_mm"] = correction_rms_mm(
        corrected.solution.phantom_correction, problem.phantom
    )
    record["candidates"] = {"uncorrected": off, "corrected": on}
    record["stated_error_mm"] = opts.phantom_to_reference_error_mm
    kept = _verdict(off, on, opts.phantom_to_reference_error_mm, record)
    return (corrected if kept else plain), record


def _verdict(
    off: dict[str, Any], on: dict[str, Any], stated_error_mm: float | None, record: dict[str, Any]
) -> bool:
    """Whether the corrected candidate is kept; writes ``kept`` and ``reason`` into ``record``."""
    gain_2d = 1.0 - on["reprojection2d_rms_mm"] / off["reprojection2d_rms_mm"]
    gain_3d = 1.0 - on["pre3d_mean_mm"] / off["pre3d_mean_mm"]
    figures = (
        f"held-out 2D {off['reprojection2d_rms_mm']:.3f} -> "
        f"{on['reprojection2d_rms_mm']:.3f} mm, PRE3D {off['pre3d_mean_mm']:.3f} -> "
        f"{on['pre3d_mean_mm']:.3f} mm"
    )
    # paired over the blocks too: a pooled gain that one block carries is not kept
    wins = [
        int(np.sum(np.array(on[f"per_block_{f}"]) < np.array(off[f"per_block_{f}"])))
        for f in ("reprojection2d_rms_mm", "pre3d_mean_mm")
    ]
    tested = len(off["per_block_pre3d_mean_mm"])
    figures += f"; lower in {wins[0]} and {wins[1]} of {tested} blocks"
    size_mm = on["correction_rms_mm"]
    if stated_error_mm is not None and size_mm > MAX_CORRECTION_RATIO * stated_error_mm:
        record["reason"] = (
            f"the correction moves the wires by {size_mm:.2f} mm RMS, more than "
            f"{MAX_CORRECTION_RATIO:g} x the stated registration error ({stated_error_mm:.2f} "
            f"mm): it trades with ImageToProbe, which held-out blocks cannot see ({figures})"
        )
        return False
    if min(gain_2d, gain_3d) > DECISION_MARGIN and 2 * min(wins) > tested:
        record["kept"] = "corrected"
        record["reason"] = (
            f"the correction predicts better on held-out blocks ({figures}, "
            f"both lower by more than {DECISION_MARGIN:.0%} and in most blocks)"
        )
        return True
    record["reason"] = (
        f"the correction does not predict better on held-out blocks (needs "
        f"both figures lower by more than {DECISION_MARGIN:.0%} and in most "
        f"blocks; {figures})"
    )
    return False


def _block_errors(
    problem: _Problem, fit: _Fit, test: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int] | None:
    """PRE3D errors, wire directions and 2D residuals of ``fit`` on a held-out block.

    None when no frame of the block has a pose at image time + the fit's lag.
    """
    capture, phantom = problem.capture, problem.phantom
    p2r, ok = _poses_at_lag(capture, fit.tracker_lag_s, problem.pose_track)
    sel = test & ok
    if not sel.any():
        return None
    p2p = invert(p2r[sel]) @ fit.phantom_to_reference
    pts = capture.points_px[sel]
    mw = middle_wire_points(pts, phantom)
    m = fit.image_to_probe
    mid = np.einsum("fij,fkj->fki", p2p[:, :3, :3], mw.phantom_mm) + p2p[:, None, :3, 3]
    mapped = mw.image_px[..., :1] * m[:3, 0] + mw.image_px[..., 1:2] * m[:3, 1] + m[:3, 3]
    err = (mapped - mid).reshape(-1, 3)
    dirs = np.einsum("fij,kj->fki", p2p[:, :3, :3], mw.diagonal_direction).reshape(-1, 3)
    res = pts - wire_image_points(m, p2p, *wire_lines(phantom))
    return err, dirs, res, int(sel.sum())


def _cross_validate(
    problem: _Problem,
    k: int,
    reference_image_to_probe: NDArray[np.float64],
    opts: NWireOptions,
    *,
    mask: NDArray[np.bool_] | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """K-fold cross-validation over contiguous time blocks (pooled held-out figures).

    The blocks split the frames selected by ``mask`` (default all), in time order;
    each is predicted by a fit on the others. With ``refine_phantom="auto"`` the
    decision is made again inside every training fold (nested cross-validation), so
    the figures are those of the whole procedure, not of its choice on all frames.
    """
    capture, names = problem.capture, problem.phantom.wire_names
    errors, along, residuals, per_block = [], [], [], []
    frames = np.flatnonzero(np.ones(capture.segmented.size, bool) if mask is None else mask)
    blocks = [frames[b] for b in contiguous_blocks(frames.size, k)]
    pieces = blocks if quiet else progress(blocks, total=len(blocks), desc="cross-validation")
    for b, block in enumerate(pieces):
        train = np.zeros(capture.segmented.size, dtype=bool)
        train[frames] = True
        train[block] = False
        test = np.zeros_like(train)
        test[block] = True
        test &= capture.segmented
        if not test.any():
            continue
        fit, decision = _fit(problem, train, opts)
        block_errors = _block_errors(problem, fit, test)
        if block_errors is None:
            continue
        err, dirs, res, tested = block_errors
        errors.append(err)
        along.append(dirs)
        residuals.append(res)
        rep = reprojection_2d_statistics(res, fit.image_to_probe, names)
        per_block.append(
            {
                "block": b,
                "frames": [int(block[0]), int(block[-1])],
                "tested": tested,
                "pre3d_mean_mm": pre3d_statistics(err, dirs).mean_mm,
                "reprojection2d_rms_mm": rep.rms_mm,
                "tracker_lag_s": fit.tracker_lag_s,
            }
        )
        if decision is not None and decision["mode"] == "auto":
            per_block[-1]["phantom_correction"] = decision["kept"]
    if not errors:
        raise DegenerateDataError("cross-validation: no block has segmented frames")
    pre = pre3d_statistics(np.concatenate(errors), np.concatenate(along))
    rep = reprojection_2d_statistics(np.concatenate(residuals), reference_image_to_probe, names)
    out = {"blocks": k, "pre3d_mm": pre.to_dict()}
    rep_d = rep.to_dict()
    out["reprojection2d_mm"] = rep_d["reprojection2d_mm"]
    out["reprojection2d_px"] = rep_d["reprojection2d_px"]
    out["per_block"] = per_block
    if opts.refine_phantom == "auto":
        out["nested"] = True  # the correction decided inside each training fold
    return out
