"""The result of the N-wire calibration: :class:`NWireCalibration` and its ``uscal.nwire/1`` JSON.

Filled by :func:`uscal.calib.nwire.calibrate.calibrate_nwire`; the schema is DESIGN.md's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal.calib.nwire.closed_form import AffineFit, BeslFit
from uscal.calib.nwire.metrics import SetMetrics
from uscal.calib.nwire.solution import NonlinearSolution
from uscal.phantoms.model import PhantomDefinition

__all__ = ["SCHEMA", "NWireCalibration"]

SCHEMA = "uscal.nwire/1"


@dataclass(frozen=True, slots=True)
class NWireCalibration:
    """Result of :func:`calibrate_nwire`.

    Attributes
    ----------
    image_to_probe : (4, 4) ndarray of float
        ImageToProbe for use at the scanner's speed of sound: (u, v, 0, 1) px
        -> Probe mm; third column the unit normal.
    spacing_mm_per_px : (2,) ndarray of float
        Lengths of its first two columns.
    fitted_image_to_probe : (4, 4) ndarray of float
        As fitted in the phantom's medium (before the speed-of-sound scaling);
        the figures are computed with it.
    method : str
        ``"nonlinear"``, ``"linear"`` or ``"besl"``.
    image_size : (int, int) or None
        ``(w, h)`` px.
    speed_of_sound_m_per_s : dict
        ``{"scanner": c_scanner, "assumed": c_medium}``.
    phantom_to_reference : (4, 4) ndarray of float
        As used (refined when asked).
    tracker_lag_s : float
    calibration : SetMetrics
    validation : SetMetrics or None
    cross_validation : dict or None
        ``{"blocks", "pre3d_mm", "reprojection2d_mm", "reprojection2d_px", "per_block"}``.
    uncertainty : dict
        Filled by :mod:`uscal.calib.nwire.uncertainty` when asked (empty otherwise).
    solution : NonlinearSolution or None
        Jacobian, residuals and frame index per residual at the optimum
        (method ``nonlinear``), for the frame-clustered covariance. The solver
        saw the segmented frames only: its ``residual_frame``, ``used`` and
        ``frame_rms_mm`` index ``np.flatnonzero(segmented)``
        (:attr:`residual_capture_frame` gives the capture's frame numbers).
    affine : AffineFit or None
        The PLUS-style affine fit (when there were enough frames for it).
    besl : BeslFit or None
    phantom : PhantomDefinition
    points_px : (N, W, 2) ndarray of float
        Dots of the calibration capture (NaN where missing).
    segmented, used : (N,) ndarray of bool
    status : tuple of str
        Per frame ``"ok"`` or the reason it was not segmented.
    timestamps_s : (N,) ndarray of float
    probe_to_reference : (N, 4, 4) ndarray of float
        Poses of the frames as used (at image time + lag).
    validation_frames : dict or None
        ``points_px``, ``segmented``, ``status``, ``timestamps_s`` of the validation capture.
    fiducials : tuple or None
        The detector's per-frame results (dots, candidates) when it ran.
    notes : tuple of str
    refinement : dict or None
        The PhantomToReference correction decision (nonlinear method):
        ``{"phantom_correction": {"mode", "kept", "reason", "blocks", "margin",
        "candidates": {"uncorrected" | "corrected": held-out figures or "refused"}}}``.
    pose_track : (times_s, ProbeToReference, valid) or None
        The tracker's pose samples the lag was estimated against (``estimate_lag``
        only): what a bootstrap of the lag refits on (:func:`nwire_uncertainty`).
        Not written to the JSON.
    """

    image_to_probe: NDArray[np.float64]
    spacing_mm_per_px: NDArray[np.float64]
    fitted_image_to_probe: NDArray[np.float64]
    method: str
    image_size: tuple[int, int] | None
    speed_of_sound_m_per_s: dict[str, float]
    phantom_to_reference: NDArray[np.float64]
    tracker_lag_s: float
    calibration: SetMetrics
    validation: SetMetrics | None
    cross_validation: dict[str, Any] | None
    solution: NonlinearSolution | None
    affine: AffineFit | None
    besl: BeslFit | None
    phantom: PhantomDefinition
    points_px: NDArray[np.float64]
    segmented: NDArray[np.bool_]
    used: NDArray[np.bool_]
    status: tuple[str, ...]
    timestamps_s: NDArray[np.float64]
    probe_to_reference: NDArray[np.float64]
    validation_frames: dict[str, Any] | None = None
    fiducials: tuple[Any, ...] | None = field(default=None, repr=False)
    uncertainty: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    refinement: dict[str, Any] | None = None
    pose_track: tuple[Any, Any, Any] | None = field(default=None, repr=False)

    @property
    def residual_capture_frame(self) -> NDArray[np.int64] | None:
        """Capture frame (0..N-1) of each residual of :attr:`solution` (None without one)."""
        if self.solution is None:
            return None
        return np.flatnonzero(self.segmented)[self.solution.residual_frame]

    def _frames(self) -> list[dict[str, Any]]:
        names = self.phantom.wire_names
        out: list[dict[str, Any]] = []

        def add(kind: str, pts, status, times, used) -> None:
            for i in range(len(pts)):
                points = {
                    name: [float(pts[i, j, 0]), float(pts[i, j, 1])]
                    for j, name in enumerate(names)
                    if np.all(np.isfinite(pts[i, j]))
                }
                out.append(
                    {
                        "set": kind,
                        "index": i,
                        "timestamp": float(times[i]),
                        "status": status[i],
                        "used": bool(used[i]),
                        "points": points,
                    }
                )

        add("calibration", self.points_px, self.status, self.timestamps_s, self.used)
        if self.validation_frames is not None:
            v = self.validation_frames
            add(
                "validation",
                v["points_px"],
                v["status"],
                v["timestamps_s"],
                np.zeros(len(v["points_px"]), dtype=bool),
            )
        return out

    @property
    def noise_model(self) -> str | None:
        """Residual model of the nonlinear fit (one of ``NOISE_MODELS``); None for the others."""
        if self.solution is None:
            return None
        noise = self.solution.noise
        return "independent" if noise is None else noise.model

    def to_dict(self) -> dict[str, Any]:
        """The ``uscal.nwire/1`` JSON content (primitives only, no NaN)."""
        return {
            "schema": SCHEMA,
            "method": self.method,
            "noise_model": self.noise_model,
            "ImageToProbe": self.image_to_probe.tolist(),
            "spacing_mm_per_px": [float(s) for s in self.spacing_mm_per_px],
            "image_size": list(self.image_size) if self.image_size is not None else None,
            "speed_of_sound_m_per_s": dict(self.speed_of_sound_m_per_s),
            "PhantomToReference": self.phantom_to_reference.tolist(),
            "tracker_lag_s": float(self.tracker_lag_s),
            "calibration": self.calibration.to_dict(),
            "validation": self.validation.to_dict() if self.validation is not None else None,
            "cross_validation": self.cross_validation,
            "refinement": self.refinement,
            "uncertainty": dict(self.uncertainty),
            "notes": list(self.notes),
            "frames": self._frames(),
        }
