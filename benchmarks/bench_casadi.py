"""casadi for the N-wire refinement: exact derivatives by AD against the hand-derived Jacobian.

DESIGN.md names casadi ("nonlinear least squares, casadi for exact
derivatives, or scipy.optimize.least_squares") for the nonlinear refinement.
This benchmark writes the residual of :class:`uscal.calib.nwire.nonlinear._Model`
symbolically in casadi (module notes of :mod:`uscal.calib.nwire.nonlinear`; PLUS
"2D" cost, Carbajal et al. 2013): for one dot (u, v) of a wire ``a + s d``
(Phantom frame), ``G = inv(ProbeToReference) @ PhantomToReference``,

    a_c = exp([phi]x) a + rho,  d_c = exp([phi]x) d      (phantom correction)
    a' = R^T (G a_c - t),       d' = R^T G_rot d_c         (image-mm frame)
    q  = a' - (a'_z / d'_z) d'                              (crossing of z = 0)
    r  = (q_x - sx u, q_y - sy v)                           (mm)

with ``R = exp([w]x) R0`` (Rodrigues). With the lag estimated, G is the
interpolated pose at the current lag, linearised as ``G + (lag - lag0) dG/dt``
with dG/dt the same 1 ms central difference of the piecewise interpolant as
the hand-derived Jacobian (the interpolant is not written symbolically). The
Jacobian comes from casadi's algorithmic differentiation; the function is
mapped over all dots and evaluated on numpy buffers without copies (casadi's
DM conversion is element-wise, slower than the evaluation), by casadi's
virtual machine ("casadi") or compiled by the system C compiler ("casadi-jit",
compile time included in the fit, as in every fresh ``uscal nwire`` process).
The GLS noise models whiten the same residuals and Jacobian (linear maps of
them, :mod:`uscal.calib.nwire._noise`), so they are covered by the fits below.

On the shared real capture (fCal 2.0, 190 frames) it prints

1. equality: the largest relative difference (max |casadi - hand| / max |hand|,
   per residual vector and per Jacobian column) over every evaluation of the
   solver in each fit variant, and at 5 seeded random parameters around each
   fit's start;
2. the results of ``calibrate_nwire`` (ImageToProbe, PhantomToReference, lag)
   solved with each backend: largest relative difference to the hand-derived one;
3. speed, interleaved, best of ``--repeats``: one residual + Jacobian
   evaluation at the optimum, the fit (``calibrate_nwire`` with the detected
   dots) and the whole ``uscal nwire`` work (read, detection, fit), as ratios
   casadi / hand.

    .venv/bin/python benchmarks/bench_casadi.py [--repeats 3] [--shared DIR]

casadi is not a dependency of uscal (the measurement decided; ``docs/nwire.md``):
install it with ``pip install uscal[bench]``. Without it the script says so
and exits 0.

References
----------
Andersson J. A. E., Gillis J., Horn G., Rawlings J. B., Diehl M., "CasADi: a
software framework for nonlinear optimization and optimal control", Math.
Prog. Comp. 11:1-36, 2019. doi:10.1007/s12532-018-0139-4
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

import uscal.calib.nwire.nonlinear as nonlinear
from uscal.calib.nwire.calibrate import DEFAULT_NOISE_MODEL, calibrate_nwire
from uscal.calib.nwire.capture_detection import detect_sequence
from uscal.calib.nwire.config import read_calibration_config
from uscal.calib.nwire.nonlinear import LAG_STEP_S, _Model
from uscal.calib.nwire.options import NWireOptions
from uscal.trackers.io import read_sequence

REPO = Path(__file__).resolve().parents[1]
PLUS_DIR = Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared")) / "data" / "plus"
CAPTURE = "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"
CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"

VARIANTS = (
    (f"default ({DEFAULT_NOISE_MODEL})", dict()),
    ("independent", dict(noise_model="independent")),
    ("frame", dict(noise_model="frame")),
    ("pose", dict(noise_model="pose")),
    ("--isotropic", dict(isotropic=True)),
    ("--refine-phantom", dict(refine_phantom=True)),
    ("--estimate-lag", dict(estimate_lag=True)),
    ("--lag --phantom", dict(estimate_lag=True, refine_phantom=True)),
)
TIMED = ("default", "--lag --phantom")
"""Variants whose fit is timed (the default command and the largest model)."""

TOLERANCE = 1e-9
"""Relative difference asked by the architecture issue."""

def _rodrigues(w):
    """exp([w]x) for a casadi (3, 1) vector; the Taylor branch near 0 keeps AD finite."""
    import casadi as ca

    theta2 = ca.dot(w, w)
    small = theta2 < 1e-16
    theta = ca.sqrt(ca.if_else(small, 1.0, theta2))
    a = ca.if_else(small, 1.0 - theta2 / 6.0, ca.sin(theta) / theta)
    b = ca.if_else(small, 0.5 - theta2 / 24.0, (1.0 - ca.cos(theta)) / theta**2)
    k = ca.skew(w)
    return ca.SX.eye(3) + a * k + b * (k @ k)


@lru_cache(maxsize=8)
def dot_residual_function(isotropic: bool, refine_phantom: bool, lag: bool):
    """``casadi.Function`` (x, r0, g, dg, lag0, a, d, uv) -> (r (2,), vec(J^T) (2P,)).

    Inputs: x the (P,) parameters in :class:`uscal.calib.nwire.nonlinear._Model`
    order; r0 (9,) R0 row-major; g, dg (12,) PhantomToProbe and its time
    derivative (rotation row-major, then translation, mm and mm/s); lag0 (s)
    the lag at which g was evaluated; a (3,) mm and d (3,) the wire (Phantom
    frame); uv (2,) px the dot. Outputs the residual (mm) and its Jacobian
    (rows x then y, each over the P parameters).
    """
    import casadi as ca

    n_par = 6 + (1 if isotropic else 2) + (6 if refine_phantom else 0) + (1 if lag else 0)
    x = ca.SX.sym("x", n_par)
    r0, g, dg = ca.SX.sym("r0", 9), ca.SX.sym("g", 12), ca.SX.sym("dg", 12)
    lag0, a, d, uv = ca.SX.sym("lag0"), ca.SX.sym("a", 3), ca.SX.sym("d", 3), ca.SX.sym("uv", 2)
    rot = _rodrigues(x[0:3]) @ ca.reshape(r0, 3, 3).T
    t = x[3:6]
    sx, sy = (x[6], x[6]) if isotropic else (x[6], x[7])
    i = 7 if isotropic else 8
    if refine_phantom:
        rc = _rodrigues(x[i : i + 3])
        a_c, d_c = rc @ a + x[i + 3 : i + 6], rc @ d
        i += 6
    else:
        a_c, d_c = a, d
    g_all = g + (x[i] - lag0) * dg if lag else g
    g_rot, g_t = ca.reshape(g_all[0:9], 3, 3).T, g_all[9:12]
    a_i = rot.T @ (g_rot @ a_c + g_t - t)
    d_i = rot.T @ (g_rot @ d_c)
    q = a_i - (a_i[2] / d_i[2]) * d_i
    res = ca.vertcat(q[0] - sx * uv[0], q[1] - sy * uv[1])
    jac_t = ca.densify(ca.jacobian(res, x).T)
    return ca.Function(
        "nwire_dot_residual", [x, r0, g, dg, lag0, a, d, uv], [res, ca.reshape(jac_t, -1, 1)]
    )


@lru_cache(maxsize=16)
def _compiled(isotropic: bool, refine_phantom: bool, lag: bool, jit: bool, jacobian: bool):
    """:func:`dot_residual_function` (without the Jacobian output unless ``jacobian``),
    compiled by the system C compiler when ``jit``."""
    import casadi as ca

    f = dot_residual_function(isotropic, refine_phantom, lag)
    args = f.sx_in()
    outs = f.call(args) if jacobian else f.call(args)[:1]
    opts = {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"]}} if jit else {}
    return ca.Function("nwire_dot", args, outs, opts)


@lru_cache(maxsize=64)
def _mapped(key: tuple[bool, bool, bool, bool, bool], n_dots: int):
    """The dot function of ``_compiled(*key)`` over ``n_dots`` dots (x, r0, lag0 shared)."""
    return _compiled(*key).map("nwire_dots", "serial", n_dots, [0, 1, 4], [])


def _clear_caches() -> None:
    """Forget the built and compiled functions (as a fresh ``uscal nwire`` process)."""
    _mapped.cache_clear()
    _compiled.cache_clear()
    dot_residual_function.cache_clear()


def _pack(g: NDArray[np.float64]) -> NDArray[np.float64]:
    """(M, 4, 4) transforms -> (M, 12): rotation row-major, then translation.

    C-ordered (M, k) numpy is casadi's column-major (k, M): passed without copy.
    """
    return np.ascontiguousarray(np.concatenate([g[:, :3, :3].reshape(-1, 9), g[:, :3, 3]], axis=1))


def _call(f, inputs: list[NDArray[np.float64]], outputs: list[NDArray[np.float64]]) -> None:
    """Evaluate ``f`` on numpy buffers (zero-copy; casadi's DM conversion is element-wise)."""
    buffer, trigger = f.buffer()
    keep = [np.ascontiguousarray(a, dtype=np.float64).reshape(-1) for a in inputs]
    for i, a in enumerate(keep):
        buffer.set_arg(i, memoryview(a).cast("B"))
    for i, out in enumerate(outputs):
        buffer.set_res(i, memoryview(out).cast("B"))
    trigger()


def casadi_evaluate(
    model: _Model,
    x: NDArray[np.float64],
    r0: NDArray[np.float64],
    *,
    jacobian: bool,
    fixed_lag_s: float = 0.0,
    jit: bool = False,
):
    """``model.evaluate`` (residuals mm, Jacobian) computed by the casadi function.

    The poses (and their central-difference time derivative with the lag) are
    computed as in :meth:`uscal.calib.nwire.nonlinear._Model.evaluate`; ``jit``
    compiles the function with the system C compiler.
    """
    lag = float(x[-1]) if model.pose_at_lag is not None else fixed_lag_s
    g = model._phantom_to_probe(lag)[model.obs_frame]
    m = len(model.obs_frame)
    if jacobian and model.pose_at_lag is not None:
        g_plus = model._phantom_to_probe(lag + LAG_STEP_S)[model.obs_frame]
        g_minus = model._phantom_to_probe(lag - LAG_STEP_S)[model.obs_frame]
        dg = _pack((g_plus - g_minus) / (2.0 * LAG_STEP_S))
    else:
        dg = np.zeros((m, 12))
    key = (model.isotropic, model.refine_phantom, model.pose_at_lag is not None, jit, jacobian)
    f = _mapped(key, m)
    res, jac = np.empty(2 * m), np.empty((2 * m, len(model.names)))
    inputs = [
        x, np.asarray(r0).reshape(9), _pack(g), dg, np.array([lag]),
        model.origins[model.obs_wire], model.directions[model.obs_wire], model.obs_uv,
    ]
    _call(f, inputs, [res, jac] if jacobian else [res])
    return (res, jac) if jacobian else res


def _model_class(backend: str) -> type[_Model]:
    """The solver's model class for ``backend``: "hand" (uscal's), "casadi" or "casadi-jit"."""
    if backend == "hand":
        return _Model
    jit = backend == "casadi-jit"

    class CasadiModel(_Model):
        def evaluate(self, x, r0, *, jacobian: bool, fixed_lag_s: float = 0.0):
            return casadi_evaluate(self, x, r0, jacobian=jacobian, fixed_lag_s=fixed_lag_s, jit=jit)

    return CasadiModel


@contextlib.contextmanager
def _backend(model_class: type[_Model]):
    """``refine_nonlinear`` with ``model_class`` for its residuals and Jacobian (restored after)."""
    saved = nonlinear._Model
    nonlinear._Model = model_class
    try:
        yield
    finally:
        nonlinear._Model = saved


def _relative(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """max |a - b| / max |b| per column (vectors: one column); the largest over columns."""
    a2, b2 = np.atleast_2d(a.T).T, np.atleast_2d(b.T).T
    scale = np.abs(b2).max(axis=0)
    return float((np.abs(a2 - b2).max(axis=0) / np.where(scale > 0, scale, 1.0)).max())


def _random_steps(names: tuple[str, ...], rng: np.random.Generator) -> NDArray[np.float64]:
    """A random parameter step: 0.05 rad, 2 mm, 2 % of spacing, 20 ms of lag (sd)."""
    sd = {"rad": 0.05, "mm": 2.0, "px": 0.0015, "_s": 0.02}
    return np.array([rng.normal(0.0, next(v for k, v in sd.items() if n.endswith(k)))
                     for n in names])


def _checking_model(seen: dict[str, float], rng: np.random.Generator) -> type[_Model]:
    """A model that evaluates both ways, records the differences in ``seen``, returns hand's."""

    class Both(_Model):
        def evaluate(self, x, r0, *, jacobian: bool, fixed_lag_s: float = 0.0):
            hand = _Model.evaluate(self, x, r0, jacobian=True, fixed_lag_s=fixed_lag_s)
            alt = casadi_evaluate(self, x, r0, jacobian=True, fixed_lag_s=fixed_lag_s)
            seen["res"] = max(seen["res"], _relative(alt[0], hand[0]))
            seen["jac"] = max(seen["jac"], _relative(alt[1], hand[1]))
            if seen["calls"] == 0:  # random parameters around the start
                for _ in range(5):
                    z = x + _random_steps(self.names, rng)
                    h = _Model.evaluate(self, z, r0, jacobian=True, fixed_lag_s=fixed_lag_s)
                    c = casadi_evaluate(self, z, r0, jacobian=True, fixed_lag_s=fixed_lag_s)
                    seen["random"] = max(seen["random"], _relative(c[0], h[0]),
                                         _relative(c[1], h[1]))
            if not jacobian:  # the residual-only function too
                alone = casadi_evaluate(self, x, r0, jacobian=False, fixed_lag_s=fixed_lag_s)
                seen["res"] = max(seen["res"], _relative(alone, hand[0]))
            seen["calls"] += 1
            return hand if jacobian else hand[0]

    return Both


def _capturing_model(captured: dict[str, tuple]) -> type[_Model]:
    """uscal's model, keeping its last evaluation's arguments in ``captured["call"]``."""

    class Capture(_Model):
        def evaluate(self, x, r0, *, jacobian: bool, fixed_lag_s: float = 0.0):
            captured["call"] = (self, x.copy(), r0.copy(), fixed_lag_s)
            return _Model.evaluate(self, x, r0, jacobian=jacobian, fixed_lag_s=fixed_lag_s)

    return Capture


def equality(sequence, config, fiducials) -> float:
    """Print and return the largest relative difference of residuals / Jacobian / results."""
    rng = np.random.default_rng(13)
    worst = 0.0
    print(f"{'variant':20s} {'calls':>5s} {'res':>8s} {'jac':>8s} {'random':>8s} | "
          f"{'ImageToProbe':>12s} {'Phantom':>8s} {'lag':>8s}")
    for label, options in VARIANTS:
        seen: dict[str, float] = {"calls": 0, "res": 0.0, "jac": 0.0, "random": 0.0}
        with _backend(_checking_model(seen, rng)):
            calibrate_nwire(sequence, config.phantom, config.phantom_to_reference,
                            NWireOptions(**options), fiducials=fiducials)
        fits = {}
        for backend in ("hand", "casadi"):
            with _backend(_model_class(backend)):
                fits[backend] = calibrate_nwire(sequence, config.phantom,
                                                config.phantom_to_reference,
                                                NWireOptions(**options), fiducials=fiducials)
        hand, alt = fits["hand"], fits["casadi"]
        d_i2p = _relative(alt.image_to_probe[:3].ravel(), hand.image_to_probe[:3].ravel())
        d_ph = _relative(alt.phantom_to_reference[:3].ravel(),
                         hand.phantom_to_reference[:3].ravel())
        d_lag = abs(alt.tracker_lag_s - hand.tracker_lag_s) / max(abs(hand.tracker_lag_s), 1e-300)
        if hand.tracker_lag_s == 0.0 == alt.tracker_lag_s:
            d_lag = 0.0
        row = [seen["res"], seen["jac"], seen["random"], d_i2p, d_ph, d_lag]
        worst = max(worst, *row)
        print(f"{label:20s} {seen['calls']:5d} {row[0]:8.1e} {row[1]:8.1e} {row[2]:8.1e} | "
              f"{row[3]:12.1e} {row[4]:8.1e} {row[5]:8.1e}")
    verdict = "meets" if worst <= TOLERANCE else "MISSES"
    print(f"largest relative difference {worst:.1e}: {verdict} the {TOLERANCE:g} asked")
    return worst


def _best(times: dict[str, list[float]]) -> dict[str, float]:
    return {k: min(v) for k, v in times.items()}


def speed(sequence, config, fiducials, repeats: int) -> dict[str, float]:
    """Print the interleaved best-of-``repeats`` times; return the casadi / hand fit ratios."""
    backends = ("hand", "casadi", "casadi-jit")
    ratios: dict[str, float] = {}
    for label, options in VARIANTS:
        if not label.startswith(TIMED):
            continue
        captured: dict[str, tuple] = {}
        with _backend(_capturing_model(captured)):
            calibrate_nwire(sequence, config.phantom, config.phantom_to_reference,
                            NWireOptions(**options), fiducials=fiducials)
        model, x, r0, lag = captured["call"]
        casadi_evaluate(model, x, r0, jacobian=True, fixed_lag_s=lag, jit=True)  # compile
        per_call: dict[str, list[float]] = {b: [] for b in backends}
        fit: dict[str, list[float]] = {b: [] for b in backends}
        n_calls = 50
        for _ in range(repeats):
            for backend in backends:
                evaluate = _model_class(backend).evaluate
                t0 = time.perf_counter()
                for _ in range(n_calls):
                    evaluate(model, x, r0, jacobian=True, fixed_lag_s=lag)
                per_call[backend].append((time.perf_counter() - t0) / n_calls)
            for backend in backends:
                _clear_caches()  # a fresh process builds (and compiles) its functions
                with _backend(_model_class(backend)):
                    t0 = time.perf_counter()
                    calibrate_nwire(sequence, config.phantom, config.phantom_to_reference,
                                    NWireOptions(**options), fiducials=fiducials)
                    fit[backend].append(time.perf_counter() - t0)
        call_b, fit_b = _best(per_call), _best(fit)
        print(f"{label} ({len(model.obs_frame)} dots, {len(x)} parameters), best of {repeats}:")
        for backend in backends:
            print(f"  {backend:10s} residual + Jacobian {call_b[backend] * 1e3:7.2f} ms "
                  f"(x {call_b[backend] / call_b['hand']:.2f})   fit {fit_b[backend]:6.2f} s "
                  f"(x {fit_b[backend] / fit_b['hand']:.2f})")
        for backend in backends[1:]:
            ratios[f"{label} {backend}"] = fit_b[backend] / fit_b["hand"]
    return ratios


def whole_command(plus: Path, repeats: int) -> dict[str, float]:
    """Read, detection and the default fit (the work of ``uscal nwire``), interleaved."""
    backends = ("hand", "casadi", "casadi-jit")
    wall: dict[str, list[float]] = {b: [] for b in backends}
    for repeat in range(repeats + 1):  # the first round warms the file cache up, untimed
        for backend in backends:
            _clear_caches()
            with _backend(_model_class(backend)):
                t0 = time.perf_counter()
                config = read_calibration_config(plus / CONFIG)
                sequence = read_sequence(plus / CAPTURE)
                fiducials = detect_sequence(sequence.images, config.phantom, config.segmentation)
                calibrate_nwire(sequence, config.phantom, config.phantom_to_reference,
                                fiducials=fiducials)
                if repeat > 0:
                    wall[backend].append(time.perf_counter() - t0)
    best = _best(wall)
    print(f"whole uscal nwire work (read, detection, default fit), best of {repeats}:")
    for backend in backends:
        print(f"  {backend:10s} {best[backend]:6.2f} s (x {best[backend] / best['hand']:.2f})")
    return {b: best[b] / best["hand"] for b in backends[1:]}


def main() -> int:
    global PLUS_DIR
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timing repeats (best of)")
    parser.add_argument("--shared", type=Path, help="the shared data folder (default ../shared)")
    args = parser.parse_args()
    if args.shared is not None:
        PLUS_DIR = args.shared / "data" / "plus"
    try:
        import casadi
    except ImportError:
        print("casadi is not installed (pip install uscal[bench]): nothing to measure")
        return 0
    print(f"casadi {casadi.__version__}, capture {CAPTURE}")
    config = read_calibration_config(PLUS_DIR / CONFIG)
    sequence = read_sequence(PLUS_DIR / CAPTURE)
    fiducials = detect_sequence(sequence.images, config.phantom, config.segmentation)
    worst = equality(sequence, config, fiducials)
    ratios = speed(sequence, config, fiducials, args.repeats)
    ratios.update({f"whole {k}": v for k, v in whole_command(PLUS_DIR, args.repeats).items()})
    slower = {k: v for k, v in ratios.items() if v > 1.0}
    if worst <= TOLERANCE and not slower:
        print("casadi matches and is not slower: use it for the Jacobians")
    else:
        print("casadi " + ("matches" if worst <= TOLERANCE else "does not match") + " but is "
              + ("slower: " + ", ".join(f"{k} x {v:.2f}" for k, v in slower.items())
                 if slower else "not slower")
              + ": keep the hand-derived Jacobians")
    return 0


if __name__ == "__main__":
    sys.exit(main())
