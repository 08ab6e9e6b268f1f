"""Accuracy study of the default ``uscal nwire`` solver on the shared PLUS capture.

Every alternative estimator is compared on the same dots (uscal's detection,
run once) by the figures it gets in sample and **held out** by K-fold
cross-validation over contiguous time blocks (random folds leak: neighbouring
frames share pose errors). Only the held-out figures (and the simulated truth,
``benchmarks/bench_simulated_accuracy.py``) may select an estimator.

Alternatives (all: rotation, translation, sx, sy; no lag, no phantom correction):

- ``default``: Huber loss with an adaptive scale (2.5 robust sigmas),
  frame outliers beyond median + 3 MAD-sigmas of the frame RMS;
- ``least squares``: plain least squares, no frame excluded;
- ``huber, no outliers``: Huber loss, every frame kept;
- ``huber 1.345 / 4.0``, ``outliers 2.5 / 4.0 MAD``: other loss scales and
  outlier rules;
- ``gls frame``: generalised least squares with the per-frame random effect
  (covariance ``s_c^2 1 1^T + s_i^2 I`` per axis, estimated, iterated);
  ``gls frame, LS`` the same without the Huber loss and outlier rule;
- ``isotropic``: one pixel spacing;
- ``side wires only`` / ``middle wires only``: the all-wire cost on a subset
  of the wires (a check of whether the elevation tilt is real).

For each: frames used, 2D RMS (all segmented / used), PRE3D as PLUS
(lowest 95 %) with its along/across split, held-out 2D RMS and PRE3D, and the
tilt of the image plane's normal from the probe's z axis about the image's u
and v axes (deg). Then a profile of the 2D cost over the tilt about v
(the other seven parameters re-optimised at each angle, in sample and held out).

    .venv/bin/python benchmarks/bench_nwire_study.py [--blocks 5] [--shared DIR]
        [--profile-step-deg 1] [--no-profile]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from uscal.calib.closed_form import affine_lsq, complete_image_to_probe
from uscal.calib.config import read_calibration_config
from uscal.calib.detection import detect_sequence
from uscal.calib.metrics import (
    contiguous_blocks,
    evaluate_set,
    pre3d_statistics,
    reprojection_2d_statistics,
)
from uscal.calib.middle_wire import middle_wire_points, wire_image_points, wire_lines
from uscal.calib.nonlinear import refine_nonlinear, split_image_to_probe
from uscal.calib.nwire import probe_to_reference_of
from uscal.trackers.io import read_sequence
from uscal.trackers.se3 import invert

REPO = Path(__file__).resolve().parents[1]
CAPTURE = "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"
CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"

VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("default", {}),
    ("least squares", dict(robust_scale_mm=1e6, n_sigma=np.inf)),
    ("huber, no outliers", dict(n_sigma=np.inf)),
    ("huber 1.345 sigma", dict(huber_sigmas=1.345)),
    ("huber 4.0 sigma", dict(huber_sigmas=4.0)),
    ("outliers 2.5 MAD", dict(n_sigma=2.5)),
    ("outliers 4.0 MAD", dict(n_sigma=4.0)),
    ("gls frame", dict(noise_model="frame")),
    ("gls frame, LS", dict(noise_model="frame", robust_scale_mm=1e6, n_sigma=np.inf)),
    ("gls pose", dict(noise_model="pose")),
    ("gls pose, LS", dict(noise_model="pose", robust_scale_mm=1e6, n_sigma=np.inf)),
    ("isotropic", dict(isotropic=True)),
    ("side wires only", dict(wires="side")),
    ("middle wires only", dict(wires="middle")),
)


@dataclass
class Data:
    phantom: Any
    phantom_to_reference: np.ndarray
    points_px: np.ndarray  # (N, W, 2)
    segmented: np.ndarray
    probe_to_reference: np.ndarray


def load(plus: Path) -> Data:
    config = read_calibration_config(plus / CONFIG)
    sequence = read_sequence(plus / CAPTURE)
    fid = detect_sequence(sequence.images, config.phantom, config.segmentation)
    pts = np.array([f.points_px for f in fid], dtype=np.float64)
    p2r, pose_ok = probe_to_reference_of(sequence)
    seg = np.array([f.ok for f in fid]) & np.all(np.isfinite(pts), axis=(1, 2)) & pose_ok
    seg &= np.asarray(sequence.image_valid, dtype=bool)
    return Data(config.phantom, config.phantom_to_reference, pts, seg, p2r)


def _wire_mask(n_wires: int, wires: str | None) -> np.ndarray:
    keep = np.ones(n_wires, dtype=bool)
    if wires == "side":
        keep[1::3] = False
    elif wires == "middle":
        keep[:] = False
        keep[1::3] = True
    return keep


def affine_seed(data: Data, idx: np.ndarray) -> np.ndarray:
    """PLUS's affine fit on the frames ``idx`` (the default solver's seed)."""
    p2p = invert(data.probe_to_reference[idx]) @ data.phantom_to_reference
    mw = middle_wire_points(data.points_px[idx], data.phantom)
    mid = np.einsum("fij,fkj->fki", p2p[:, :3, :3], mw.phantom_mm) + p2p[:, None, :3, 3]
    frames = np.repeat(np.arange(len(idx)), len(data.phantom.patterns))
    return affine_lsq(mw.image_px.reshape(-1, 2), mid.reshape(-1, 3), frames).image_to_probe


def fit(data: Data, idx: np.ndarray, **options: Any) -> tuple[np.ndarray, np.ndarray]:
    """(ImageToProbe, used mask over all frames) of one alternative on frames ``idx``."""
    opts = dict(options)
    wires = opts.pop("wires", None)
    huber_sigmas = opts.pop("huber_sigmas", None)
    pts = data.points_px[idx].copy()
    pts[:, ~_wire_mask(pts.shape[1], wires)] = np.nan
    p2r = data.probe_to_reference[idx]
    origins, directions = wire_lines(data.phantom)
    seed = affine_seed(data, idx)
    args = (pts, p2r, data.phantom_to_reference, origins, directions)
    if huber_sigmas is not None:
        # the default adapts its Huber scale to 2.5 robust sigmas: get the sigma from it
        first = refine_nonlinear(*args, seed, **opts)
        r = first.residuals_mm
        sigma = 1.4826 * float(np.median(np.abs(r)))
        sol = refine_nonlinear(
            *args, first.image_to_probe, robust_scale_mm=huber_sigmas * sigma, **opts
        )
    else:
        sol = refine_nonlinear(*args, seed, **opts)
    used = np.zeros(len(data.segmented), dtype=bool)
    used[idx[sol.used]] = True
    return sol.image_to_probe, used


def tilt_deg(image_to_probe: np.ndarray) -> tuple[float, float]:
    """Tilt of the plane's normal from the probe's z axis about the image u and v axes (deg)."""
    rot, _, _ = split_image_to_probe(image_to_probe)
    z = rot.T @ np.array([0.0, 0.0, 1.0])  # probe z in image axes
    return float(np.degrees(np.arctan2(z[1], z[2]))), float(np.degrees(np.arctan2(z[0], z[2])))


def held_out(
    data: Data, m: np.ndarray, sel: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PRE3D error vectors, their wire directions, and 2D residuals (px) of frames ``sel``."""
    p2p = invert(data.probe_to_reference[sel]) @ data.phantom_to_reference
    pts = data.points_px[sel]
    mw = middle_wire_points(pts, data.phantom)
    mid = np.einsum("fij,fkj->fki", p2p[:, :3, :3], mw.phantom_mm) + p2p[:, None, :3, 3]
    mapped = mw.image_px[..., :1] * m[:3, 0] + mw.image_px[..., 1:2] * m[:3, 1] + m[:3, 3]
    dirs = np.einsum("fij,kj->fki", p2p[:, :3, :3], mw.diagonal_direction)
    origins, directions = wire_lines(data.phantom)
    res = pts - wire_image_points(m, p2p, origins, directions)
    return (mapped - mid).reshape(-1, 3), dirs.reshape(-1, 3), res


def cross_validate(data: Data, blocks: int, fitter) -> dict[str, float]:
    """Pooled held-out figures of ``fitter(train_idx) -> ImageToProbe`` over contiguous blocks."""
    errs, dirs, res, m_last = [], [], [], None
    tilts = []
    for block in contiguous_blocks(len(data.segmented), blocks):
        test = np.zeros(len(data.segmented), dtype=bool)
        test[block] = True
        test &= data.segmented
        train = data.segmented & ~test
        m = fitter(np.flatnonzero(train))
        e, d, r = held_out(data, m, test)
        errs.append(e)
        dirs.append(d)
        res.append(r)
        tilts.append(tilt_deg(m)[1])
        m_last = m
    pre = pre3d_statistics(np.concatenate(errs), np.concatenate(dirs))
    rep = reprojection_2d_statistics(np.concatenate(res), m_last, data.phantom.wire_names)
    return {
        "cv_2d": rep.rms_mm,
        "cv_pre3d": pre.mean_mm,
        "cv_along": pre.along_wire_rms_mm,
        "cv_tilt_sd": float(np.std(tilts)),
    }


def in_sample(data: Data, m: np.ndarray, used: np.ndarray) -> dict[str, float]:
    p2p = invert(data.probe_to_reference) @ data.phantom_to_reference
    s = evaluate_set(m, p2p, data.points_px, data.phantom, segmented=data.segmented, used=used)
    tu, tv = tilt_deg(m)
    return {
        "used": int(s.used),
        "2d": s.reprojection.rms_mm,
        "2d_used": s.reprojection_used.rms_mm,
        "pre3d": s.pre3d.mean_mm,
        "pre3d_sd": s.pre3d.std_mm,
        "along": s.pre3d.along_wire_rms_mm,
        "across": s.pre3d.across_wire_rms_mm,
        "tilt_u": tu,
        "tilt_v": tv,
    }


def study(data: Data, blocks: int) -> list[tuple[str, dict[str, float]]]:
    idx = np.flatnonzero(data.segmented)
    rows = []
    m_aff = affine_seed(data, idx)
    row = in_sample(data, m_aff, data.segmented)
    row.update(cross_validate(data, blocks, lambda tr: affine_seed(data, tr)))
    rows.append(("linear (PLUS affine, ref.)", row))
    for label, options in VARIANTS:
        t = time.perf_counter()
        m, used = fit(data, idx, **options)
        row = in_sample(data, m, used)
        row["time_s"] = time.perf_counter() - t
        row.update(cross_validate(data, blocks, lambda tr, o=options: fit(data, tr, **o)[0]))
        rows.append((label, row))
    return rows


def print_table(rows: list[tuple[str, dict[str, float]]], blocks: int) -> None:
    head = (
        f"{'alternative':28s} {'used':>4s} | {'2D':>6s} {'2D use':>6s} | {'PRE3D':>6s} "
        f"{'sd':>5s} {'along':>6s} {'acros':>6s} | {'CV 2D':>6s} {'CV 3D':>6s} {'CValng':>6s} | "
        f"{'tilt u':>6s} {'tilt v':>6s} {'CVtsd':>5s} | {'s':>5s}"
    )
    print(head)
    print("-" * len(head))
    for label, r in rows:
        print(
            f"{label:28s} {r['used']:4d} | {r['2d']:6.3f} {r['2d_used']:6.3f} | {r['pre3d']:6.3f} "
            f"{r['pre3d_sd']:5.3f} {r['along']:6.3f} {r['across']:6.3f} | {r['cv_2d']:6.3f} "
            f"{r['cv_pre3d']:6.3f} {r['cv_along']:6.3f} | {r['tilt_u']:6.2f} {r['tilt_v']:6.2f} "
            f"{r['cv_tilt_sd']:5.2f} | {r.get('time_s', float('nan')):5.2f}"
        )
    print(
        "columns: frames used; 2D RMS mm (all segmented, used); PRE3D mm as PLUS (lowest 95%: "
        "mean, population sd), RMS along / across the diagonal wire; "
        f"{blocks}-block contiguous cross-validation (held out): 2D RMS, PRE3D mean, PRE3D "
        "along-wire RMS (mm); tilt of the plane normal from probe z about image u / v (deg), "
        "sd of the v tilt over the CV folds; solve time (s)"
    )


def _fit_fixed_tilt(
    data: Data, idx: np.ndarray, start: np.ndarray, tilt_v_deg: float
) -> np.ndarray:
    """Least-squares all-wire fit with the tilt about the image v axis held near ``tilt_v_deg``.

    The plane's rotation is ``R = R0 Ry(tilt about v relative to start) R_xz(p)``:
    a rotation about the image v axis sets the tilt, then two free rotations
    (about u and the normal, which change the v tilt only to second order).
    Plain least squares over the frames ``idx``; the table prints the tilt
    actually reached.
    """
    pts = data.points_px[idx]
    p2p = invert(data.probe_to_reference[idx]) @ data.phantom_to_reference
    origins, directions = wire_lines(data.phantom)
    rot0, t0, s0 = split_image_to_probe(start)
    _, tv0 = tilt_deg(start)

    def matrix(p: np.ndarray) -> np.ndarray:
        # rotation about image u changes the u tilt one for one; then free v / normal rotations
        r = rot0 @ Rotation.from_rotvec([0, np.radians(tv0 - tilt_v_deg), 0]).as_matrix()
        r = r @ Rotation.from_euler("xz", p[:2]).as_matrix()
        return complete_image_to_probe(r[:, 0] * p[5], r[:, 1] * p[6], p[2:5])

    def resid(p: np.ndarray) -> np.ndarray:
        m = matrix(p)
        pred = wire_image_points(m, p2p, origins, directions)
        r = (pts - pred) * np.array([p[5], p[6]])
        return r[np.isfinite(r)]

    sol = least_squares(resid, np.concatenate([[0.0, 0.0], t0, s0]), method="lm")
    return matrix(sol.x)


def tilt_profile(data: Data, blocks: int, step_deg: float) -> None:
    """2D cost (in sample and held out) over the tilt about v, other parameters re-fitted."""
    idx = np.flatnonzero(data.segmented)
    m_def, used = fit(data, idx)
    uidx = np.flatnonzero(used)
    _, tu_def = tilt_deg(m_def)
    m_aff = affine_seed(data, idx)
    _, tu_aff = tilt_deg(m_aff)
    lo, hi = min(tu_def, tu_aff) - 2.0, max(tu_def, tu_aff) + 2.0
    angles = np.arange(np.floor(lo), np.ceil(hi) + 1e-9, step_deg)
    print(f"\ntilt profile about the image v axis (default fit {tu_def:.2f} deg, affine "
          f"{tu_aff:.2f} deg); least squares over the default's {len(uidx)} used frames, "
          "other parameters re-fitted")
    head = (f"{'tilt v':>6s} | {'2D used':>7s} {'2D all':>6s} {'PRE3D':>6s} {'along':>6s} | "
            f"{'CV 2D':>6s} {'CV 3D':>6s}")
    print(head)
    print("-" * len(head))
    for ang in angles:
        m = _fit_fixed_tilt(data, uidx, m_def, float(ang))
        s = in_sample(data, m, used)

        def fitter(tr, a=float(ang)):
            tr_used = np.intersect1d(tr, uidx)
            return _fit_fixed_tilt(data, tr_used, m_def, a)

        cv = cross_validate(data, blocks, fitter)
        print(f"{s['tilt_v']:6.2f} | {s['2d_used']:7.4f} {s['2d']:6.4f} {s['pre3d']:6.3f} "
              f"{s['along']:6.3f} | {cv['cv_2d']:6.4f} {cv['cv_pre3d']:6.3f}")


PLUS_DIR = Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared")) / "data" / "plus"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blocks", type=int, default=5, help="cross-validation blocks")
    parser.add_argument("--shared", type=Path, help="the shared data folder (default ../shared)")
    parser.add_argument("--profile-step-deg", type=float, default=1.0,
                        help="step of the tilt profile (deg)")
    parser.add_argument("--no-profile", action="store_true", help="skip the tilt profile")
    args = parser.parse_args()
    plus = PLUS_DIR if args.shared is None else args.shared / "data" / "plus"
    data = load(plus)
    print(f"real capture {CAPTURE}: {len(data.segmented)} frames, "
          f"{int(data.segmented.sum())} segmented (uscal detection)\n")
    print_table(study(data, args.blocks), args.blocks)
    if not args.no_profile:
        tilt_profile(data, args.blocks, args.profile_step_deg)


if __name__ == "__main__":
    main()
