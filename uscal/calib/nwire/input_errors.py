"""The stated-input side of the N-wire uncertainty: residuals as functions of the poses.

:func:`nwire_residual_model` rebuilds the solver's residuals from a result as a function
of ProbeToReference and PhantomToReference, so that a stated pose error of either tool
or of the phantom registration can be propagated to first order
(:mod:`uscal.calib.nwire.uncertainty`, :mod:`uscal.calib.covariance`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError
from uscal.calib.covariance import MEAN_TO_RMS_3D, marker_pose_covariance

__all__ = ["nwire_residual_model", "phantom_registration_covariance"]


def _small_pose(xi: NDArray[np.float64]) -> NDArray[np.float64]:
    """``exp(xi)`` as a 4x4 (rotation vector rad, translation mm)."""
    from uscal.trackers._rotvec import rotvec_to_matrix

    out = np.eye(4)
    out[:3, :3] = rotvec_to_matrix(xi[:3])
    out[:3, 3] = xi[3:]
    return out


_STEPS = np.array([1e-5, 1e-5, 1e-5, 1e-3, 1e-3, 1e-3])
"""Central-difference steps of pose perturbations (rad, mm)."""


def nwire_residual_model(result: Any) -> dict[str, Any]:
    """The pieces of a nonlinear N-wire solution needed for propagation.

    Returns a dict with the solver frames (capture indices), their poses and
    points, the phantom lines, and a function ``residuals(p2r, ph2r)`` giving
    the solver's residual vector (mm, x/y alternating, the solver's order) for
    perturbed poses.
    """
    from uscal.calib.nwire.middle_wire import wire_image_points, wire_lines
    from uscal.trackers.se3 import invert

    sol = result.solution
    frames_capture = np.flatnonzero(result.segmented)
    obs_frame = sol.residual_frame[::2]
    obs_wire = sol.residual_wire[::2]
    origins, directions = wire_lines(result.phantom)
    m = result.fitted_image_to_probe
    spacing = np.linalg.norm(m[:3, :2], axis=0)
    pts = result.points_px[frames_capture]
    p2r = result.probe_to_reference[frames_capture]
    ph2r = result.phantom_to_reference
    reference_to_probe = invert(p2r)  # the phantom's perturbations keep the poses: once

    def residuals(p2r_f: NDArray[np.float64], ph2r_x: NDArray[np.float64]) -> NDArray[np.float64]:
        r2p = reference_to_probe if p2r_f is p2r else invert(p2r_f)
        pred = wire_image_points(m, r2p @ ph2r_x, origins, directions)
        d = pred[obs_frame, obs_wire] - pts[obs_frame, obs_wire]
        return (d * spacing).reshape(-1)

    return {
        "frames_capture": frames_capture,
        "obs_frame": obs_frame,
        "p2r": p2r,
        "ph2r": ph2r,
        "residuals": residuals,
    }


def _phantom_input_jacobian(model: dict[str, Any]) -> NDArray[np.float64]:
    """d r / d xi of a PhantomToReference perturbation ``ph2r @ exp(xi)`` (Phantom frame)."""
    cols = []
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = _STEPS[k]
        plus = model["residuals"](model["p2r"], model["ph2r"] @ _small_pose(xi))
        minus = model["residuals"](model["p2r"], model["ph2r"] @ _small_pose(-xi))
        cols.append((plus - minus) / (2.0 * _STEPS[k]))
    return np.column_stack(cols)


def _tool_input_jacobian(model: dict[str, Any], frame: str) -> NDArray[np.float64]:
    """Per-residual d r / d xi of its own frame's tool error, (R, 6).

    Probe tool: ``ProbeToReference @ exp(xi)`` (Probe frame); reference tool:
    ``exp(-xi) @ ProbeToReference`` (``ReferenceToTracker @ exp(xi)``, Reference frame).
    The same perturbation is applied to every frame at once: each residual
    depends only on its own frame's pose, so each row is its own frame's derivative.
    """
    cols = []
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = _STEPS[k]
        if frame == "Probe":
            plus_p = model["p2r"] @ _small_pose(xi)
            minus_p = model["p2r"] @ _small_pose(-xi)
        else:
            plus_p = _small_pose(-xi) @ model["p2r"]
            minus_p = _small_pose(xi) @ model["p2r"]
        plus = model["residuals"](plus_p, model["ph2r"])
        minus = model["residuals"](minus_p, model["ph2r"])
        cols.append((plus - minus) / (2.0 * _STEPS[k]))
    return np.column_stack(cols)


def phantom_registration_covariance(phantom: Any, error_mm: float) -> NDArray[np.float64]:
    """6x6 covariance of a PhantomToReference perturbation (Phantom frame) from PLUS's Error.

    PLUS's ``Error`` of PhantomToReference is the mean landmark residual
    (FRE) of the landmark registration; for isotropic Gaussian residuals the
    RMS is ``sqrt(3 pi / 8)`` times the mean. The pose covariance follows from
    the landmark geometry (:func:`marker_pose_covariance`); a phantom without
    landmarks uses the eight corners of its wires' bounding box instead.
    """
    if not error_mm >= 0:
        raise InputError(f"the PhantomToReference error must be >= 0 mm, got {error_mm}")
    landmarks = np.array([lm.position_mm for lm in getattr(phantom, "landmarks", ())])
    if len(landmarks) < 3:
        ends = np.array([w.front_mm for w in phantom.wires] + [w.back_mm for w in phantom.wires])
        lo, hi = ends.min(axis=0), ends.max(axis=0)
        landmarks = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
    return marker_pose_covariance(landmarks, fit_rms_mm=float(error_mm) * MEAN_TO_RMS_3D)
