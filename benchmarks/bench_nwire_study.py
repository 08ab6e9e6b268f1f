"""Accuracy study of the all-wire ``uscal nwire`` estimators on the shared PLUS capture.

Every alternative estimator is compared on the same dots (uscal's detection,
run once) by the figures it gets in sample and **held out** by K-fold
cross-validation over contiguous time blocks (random folds leak: neighbouring
frames share pose errors). Only the held-out figures (and the simulated truth,
``benchmarks/bench_simulated_accuracy.py``) may select an estimator.

Alternatives (all: rotation, translation, sx, sy; no lag, no phantom correction):

- ``old default``: the default before the estimator was chosen by evidence
  (``benchmarks/bench_estimators.py``): every residual alike, Huber loss with
  an adaptive scale (2.5 robust sigmas), frame outliers beyond median + 3
  MAD-sigmas of the frame RMS; the least-squares, Huber and outlier variants
  below are variants of it;
- ``gls rigid (default)``: today's default, generalised least squares with one
  random rigid pose error per frame (same loss and outlier rule);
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

from uscal.calib.nwire.calibrate import probe_to_reference_of
from uscal.calib.nwire.capture_detection import detect_sequence
from uscal.calib.nwire.closed_form import affine_lsq, complete_image_to_probe
from uscal.calib.nwire.config import read_calibration_config
from uscal.calib.nwire.metrics import (
    contiguous_blocks,
    evaluate_set,
    pre3d_statistics,
    reprojection_2d_statistics,
)
from uscal.calib.nwire.middle_wire import middle_wire_points, wire_image_points, wire_lines
from uscal.calib.nwire.nonlinear import RefineOptions, refine_nonlinear, split_image_to_probe
from uscal.calib.nwire.options import NWireOptions
from uscal.trackers.io import read_sequence
from uscal.trackers.se3 import invert

REPO = Path(__file__).resolve().parents[1]
CAPTURE = "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"
CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"

DEFAULT = "gls rigid (default)"
OLD = "old default"

VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    (DEFAULT, dict(noise_model="rigid")),
    ("gls rigid, LS", dict(noise_model="rigid", robust_scale_mm=1e6, n_sigma=np.inf)),
    (OLD, {}),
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
        first = refine_nonlinear(*args, seed, RefineOptions(**opts))
        r = first.residuals_mm
        sigma = 1.4826 * float(np.median(np.abs(r)))
        sol = refine_nonlinear(
            *args, first.image_to_probe,
            RefineOptions(robust_scale_mm=huber_sigmas * sigma, **opts),
        )
    else:
        sol = refine_nonlinear(*args, seed, RefineOptions(**opts))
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


def paired_blocks(data: Data, blocks: int,
                  labels: tuple[str, ...] = (OLD, "gls frame", "gls pose")) -> None:
    """Per held-out block, each alternative's 2D RMS and PRE3D minus the default's."""
    options = dict(VARIANTS)

    def per_block(opts: dict[str, Any]) -> np.ndarray:
        out = []
        for block in contiguous_blocks(len(data.segmented), blocks):
            test = np.zeros(len(data.segmented), dtype=bool)
            test[block] = True
            test &= data.segmented
            m, _ = fit(data, np.flatnonzero(data.segmented & ~test), **opts)
            e, d, r = held_out(data, m, test)
            out.append((reprojection_2d_statistics(r, m, data.phantom.wire_names).rms_mm,
                        pre3d_statistics(e, d).mean_mm))
        return np.array(out)

    base = per_block(options[DEFAULT])
    print(f"\nheld-out blocks, paired with the default ({blocks} blocks): alternative minus "
          "default, mm")
    for label in labels:
        diff = per_block(options[label]) - base
        print(f"{label:12s} 2D   {' '.join(f'{x:+.3f}' for x in diff[:, 0])}  "
              f"(worse in {int(np.sum(diff[:, 0] > 0))} of {blocks})")
        print(f"{'':12s} PRE3D {' '.join(f'{x:+.3f}' for x in diff[:, 1])}  "
              f"(worse in {int(np.sum(diff[:, 1] > 0))} of {blocks})")


def residual_anatomy(data: Data) -> None:
    """The default fit's 2D residuals split into common shift, per-wire offset and scatter."""
    idx = np.flatnonzero(data.segmented)
    m, used = fit(data, idx, **dict(VARIANTS)[DEFAULT])
    p2p = invert(data.probe_to_reference[used]) @ data.phantom_to_reference
    origins, directions = wire_lines(data.phantom)
    res_px = data.points_px[used] - wire_image_points(m, p2p, origins, directions)
    spacing = np.linalg.norm(m[:3, :2], axis=0)
    res = res_px * spacing  # mm along the image axes
    shift = res.mean(axis=1, keepdims=True)
    rest = res - shift
    offset = rest.mean(axis=0)  # per wire, constant over the frames
    scatter = rest - offset

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(x**2, axis=-1))))

    axes = np.sqrt(np.mean(scatter**2, axis=(0, 1)))
    print(f"\nresiduals of the default fit over its {int(used.sum())} used frames (mm RMS): "
          f"all {rms(res):.3f} = common shift {rms(shift):.3f} + rest {rms(rest):.3f}; rest = "
          f"per-wire offset {rms(offset):.3f} + scatter {rms(scatter):.3f} (u {axes[0]:.3f} mm "
          f"= {axes[0] / spacing[0]:.2f} px, v {axes[1]:.3f} mm = {axes[1] / spacing[1]:.2f} px)")
    print("per-wire offsets (px, u / v): " + ", ".join(
        f"{name.split(':')[-1]} {o[0] / spacing[0]:+.2f}/{o[1] / spacing[1]:+.2f}"
        for name, o in zip(data.phantom.wire_names, offset, strict=True)
    ))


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
    print(f"\ntilt profile about the image v axis (old default fit {tu_def:.2f} deg, affine "
          f"{tu_aff:.2f} deg); least squares over the old default's {len(uidx)} used frames, "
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


def compare_calibrations(data: Data, plus: Path) -> None:
    """How far apart the alternatives map image points, and the plane tilt of each.

    Mapped points: mean distance over a 9 x 9 grid of the image between the
    8-parameter fits. The phantom-corrected fits (``--refine-phantom``, with
    and without the lag), which explain the held-out frames best, are compared
    by their rotation only: their translation trades with the phantom
    correction's (a shift of ImageToProbe that the correction compensates).
    """
    from uscal.calib.nwire.calibrate import calibrate_nwire
    from uscal.calib.nwire.metrics import mapped_point_errors

    idx = np.flatnonzero(data.segmented)
    fits: dict[str, np.ndarray] = {"linear (PLUS affine)": affine_seed(data, idx)}
    for label in (OLD, "gls frame", "gls pose", DEFAULT):
        fits[label] = fit(data, idx, **dict(VARIANTS)[label])[0]
    corrected: dict[str, np.ndarray] = {}
    for label, extra in (("--refine-phantom", {}),
                         ("gls frame --refine-phantom", {"noise_model": "frame"})):
        corrected[label] = fit(data, idx, refine_phantom=True, **extra)[0]
    config = read_calibration_config(plus / CONFIG)
    sequence = read_sequence(plus / CAPTURE)
    pts = np.where(data.segmented[:, None, None], data.points_px, np.nan)
    res = calibrate_nwire(
        sequence,
        config.phantom,
        config.phantom_to_reference,
        fiducials=pts,
        options=NWireOptions(estimate_lag=True, refine_phantom=True),
    )
    corrected["--refine-phantom --estimate-lag"] = res.image_to_probe
    size = tuple(int(x) for x in sequence.images.shape[:0:-1])
    labels = list(fits)
    width = max(len(x) for x in [*labels, *corrected])
    print(f"\nmapped points: mean distance (mm) between calibrations over a 9 x 9 grid of the "
          f"{size[0]} x {size[1]} image; plane tilt from probe z about image u / v (deg); "
          "rotation from the old default and from --refine-phantom (deg)")
    head = (f"{'':{width}s} {'tilt u':>6s} {'tilt v':>6s} {'rot-d':>5s} {'rot-p':>5s} | "
            + " ".join(f"{k + 1:>5d}" for k in range(len(labels))))
    print(head)
    print("-" * len(head))
    r_def = split_image_to_probe(fits[OLD])[0]
    r_ph = split_image_to_probe(corrected["--refine-phantom"])[0]

    def angle(m: np.ndarray, r: np.ndarray) -> float:
        rot = split_image_to_probe(m)[0]
        return float(np.degrees(Rotation.from_matrix(r.T @ rot).magnitude()))

    for i, name in enumerate([*labels, *corrected]):
        m = fits.get(name, corrected.get(name))
        tu, tv = tilt_deg(m)
        row = ""
        if name in fits:
            row = " ".join(
                f"{mapped_point_errors(m, fits[b], size)['mean_mm']:5.2f}" for b in labels
            ) + f"   ({i + 1})"
        print(f"{name:{width}s} {tu:6.2f} {tv:6.2f} {angle(m, r_def):5.2f} "
              f"{angle(m, r_ph):5.2f} | {row}")


SIMULATED = (  # (image size, spacing), as benchmarks/bench_nwire.py
    ((820, 616), (0.08, 0.075)),
    ((640, 480), (0.1, 0.093)),
    ((1024, 768), (0.06, 0.055)),
    ((512, 512), (0.12, 0.1)),
)

SIM_VARIANTS = (DEFAULT, OLD, "least squares", "gls frame", "gls pose", "middle wires only")


def registration_error(phantom: Any, error_mm: float, rng: np.random.Generator) -> np.ndarray:
    """A random rigid error (Phantom frame) whose RMS displacement of the wire ends is ``error_mm``.

    Direction of the rotation vector and of the translation uniform, rotation
    and translation contributing alike before scaling.
    """
    ends = np.concatenate([[w.front_mm, w.back_mm] for p in phantom.patterns for w in p.wires])
    centre = ends.mean(axis=0)
    radius = float(np.sqrt(np.mean(np.sum((ends - centre) ** 2, axis=1))))
    rotvec = rng.normal(size=3)
    shift = rng.normal(size=3)
    rotvec *= 1.0 / (radius * np.linalg.norm(rotvec))
    shift /= np.linalg.norm(shift)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    out[:3, 3] = centre - out[:3, :3] @ centre + shift
    moved = ends @ out[:3, :3].T + out[:3, 3]
    rms = float(np.sqrt(np.mean(np.sum((moved - ends) ** 2, axis=1))))
    # scale rotation angle and translation together to the stated RMS
    out[:3, :3] = Rotation.from_rotvec(rotvec * error_mm / rms).as_matrix()
    out[:3, 3] = centre - out[:3, :3] @ centre + shift * error_mm / rms
    return out


def simulated_truth(plus: Path, seeds: int) -> None:
    """Mapped-point error against the truth of each alternative on rendered captures.

    uscal's simulator (B-mode images, tracker noise 0.15 mm on both tools) and
    uscal's detection; each capture is calibrated with the true PhantomToReference
    and with one off by a random rigid error of the config's stated size.
    """
    import xml.etree.ElementTree as ET

    from uscal.calib.nwire.metrics import mapped_point_errors
    from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
    from uscal.simulate.nwire import segmentation_attributes, simulate_nwire_capture

    config = read_calibration_config(plus / CONFIG)
    error_mm = float(config.phantom_to_reference_error_mm or 0.0)
    phantom = config.phantom
    options = dict(VARIANTS)
    errors: dict[tuple[str, bool], list[float]] = {}
    for size, spacing in SIMULATED:
        for seed in range(seeds):
            cap = simulate_nwire_capture(phantom, seed=100 + seed, n_frames=100,
                                         image_size_px=size, spacing_mm_per_px=spacing,
                                         tracker_noise_mm=0.15)
            g = cap.geometry
            params = segmentation_parameters_from_element(
                ET.Element("Segmentation", segmentation_attributes(spacing, size))
            )
            seq = cap.to_sequence()
            fid = detect_sequence(seq.images, phantom, params)
            pts = np.array([f.points_px for f in fid], dtype=np.float64)
            p2r, pose_ok = probe_to_reference_of(seq)
            seg = np.array([f.ok for f in fid]) & np.all(np.isfinite(pts), axis=(1, 2)) & pose_ok
            wrong = g.phantom_to_reference @ registration_error(
                phantom, error_mm, np.random.default_rng(1000 + seed)
            )
            for off, ph2r in ((False, g.phantom_to_reference), (True, wrong)):
                data = Data(phantom, ph2r, pts, seg, p2r)
                for label in SIM_VARIANTS:
                    m, _ = fit(data, np.flatnonzero(seg), **options[label])
                    err = mapped_point_errors(m, g.image_to_probe, size)["mean_mm"]
                    errors.setdefault((label, off), []).append(err)
                    if not off:
                        errors.setdefault((label, size), []).append(err)
    print(f"\nsimulated truth ({len(SIMULATED)} image sizes / spacings x {seeds} seeds, 100 "
          "rendered frames, tracker noise 0.15 mm, uscal detection): mean mapped-point error "
          "over the 9 x 9 grid, mm")
    sizes = " ".join(f"{f'{w}x{h}':>9s}" for (w, h), _ in SIMULATED)
    head = (f"{'alternative':28s} | {sizes} | {'mean':>6s} {'worst':>6s} | {'reg. error':>10s} "
            f"{'worst':>6s}")
    print(head)
    print("-" * len(head))
    for label in SIM_VARIANTS:
        a, b = errors[(label, False)], errors[(label, True)]
        per = " ".join(f"{np.mean(errors[(label, size)]):9.3f}" for size, _ in SIMULATED)
        print(f"{label:28s} | {per} | {np.mean(a):6.3f} {np.max(a):6.3f} | {np.mean(b):10.3f} "
              f"{np.max(b):6.3f}")
    print("columns: true PhantomToReference (mean per image size, over all, worst capture); "
          f"one off by a random rigid error of the config's stated {error_mm:.2f} mm (RMS over "
          "the wire ends). target (default): mean <= 0.04 mm")


PLUS_DIR = Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared")) / "data" / "plus"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blocks", type=int, default=5, help="cross-validation blocks")
    parser.add_argument("--shared", type=Path, help="the shared data folder (default ../shared)")
    parser.add_argument("--profile-step-deg", type=float, default=1.0,
                        help="step of the tilt profile (deg)")
    parser.add_argument("--no-profile", action="store_true", help="skip the tilt profile")
    parser.add_argument("--sim-seeds", type=int, default=2,
                        help="seeds per simulated setting (0: skip the simulated truth)")
    args = parser.parse_args()
    plus = PLUS_DIR if args.shared is None else args.shared / "data" / "plus"
    data = load(plus)
    print(f"real capture {CAPTURE}: {len(data.segmented)} frames, "
          f"{int(data.segmented.sum())} segmented (uscal detection)\n")
    print_table(study(data, args.blocks), args.blocks)
    paired_blocks(data, args.blocks)
    residual_anatomy(data)
    if not args.no_profile:
        tilt_profile(data, args.blocks, args.profile_step_deg)
    compare_calibrations(data, plus)
    if args.sim_seeds > 0:
        simulated_truth(plus, args.sim_seeds)


if __name__ == "__main__":
    main()
