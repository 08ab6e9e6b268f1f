"""Simulated tracked N-wire captures with known truth.

Real captures never tell the true ``ImageToProbe``. This module makes a
capture whose every transform is known: a truth chain (``ImageToProbe`` with
a generic rotation and ``sx != sy``, ``PhantomToReference``,
``ReferenceToTracker``, a tracker lag), a freehand-like probe motion over the
phantom, the exact image points where each wire crosses the image plane, and
what an optical tracker would have reported (marker noise, timestamp jitter,
late timestamps).

Frames and conventions (DESIGN.md): ``AToB`` maps points of A into B; the
Image frame is in pixels (``u`` = column, ``v`` = row, first pixel centre at
(0, 0)); ``ImageToProbe``'s first two columns have lengths ``sx``, ``sy``
mm/px. Lag: ``tracker_lag_s > 0`` means the tracker timestamps are late, i.e.
the pose that belongs to an image taken at ``t`` is the recorded tracker pose
interpolated at ``t + tracker_lag_s``. The stored per-frame transforms are
therefore the true poses at ``timestamp - tracker_lag_s`` (plus noise).

Tracker noise model: each tool carries four retro-reflective markers (the
layout of a common passive tool, spread over ~90 mm); every marker position
measured in the Tracker frame gets isotropic Gaussian noise whose 3D RMS is
``tracker_noise_mm`` (Polaris-like: 0.1-0.25 mm), optionally correlated over
time (first-order autoregressive with correlation time
``tracker_noise_correlation_s``); the reported pose is the least-squares
rigid fit of the tool's marker layout to the noisy markers (Arun et al.
1987, the SVD form of Horn's method), as a tracker does.

Layers: :func:`simulate_nwire_geometry` (truth, motion, poses, exact dots;
the motion is in :mod:`uscal.simulate.trajectory`),
:func:`simulate_nwire_capture` (plus B-mode frames rendered by
:mod:`uscal.simulate.bmode`) and :func:`write_simulated_capture`
(``capture.igs.mha``, a PLUS device-set ``config.xml`` and ``truth.json`` of
schema ``uscal.truth/1``).
"""

from __future__ import annotations

import logging
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal._files import all_or_nothing, output_folder, write_json
from uscal.phantoms.model import PhantomDefinition
from uscal.simulate.bmode import BModeParameters, FanGeometry, render_frames
from uscal.simulate.trajectory import (
    PlaneTrajectory,
    make_trajectory,
    nominal_image_axes,
    wire_crossings,
)
from uscal.trackers.markers import MARKER_LAYOUT_MM
from uscal.trackers.se3 import as_image_to_probe, as_rigid_transform, invert
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "MARKER_LAYOUT_MM",
    "BModeParameters",
    "CaptureFiles",
    "FanGeometry",
    "SimulatedCapture",
    "SimulatedNWire",
    "device_set_config",
    "make_truth_chain",
    "perturbed_phantom_to_reference",
    "segmentation_attributes",
    "simulate_nwire_capture",
    "simulate_nwire_geometry",
    "with_rotation_defects",
    "write_simulated_capture",
]

logger = logging.getLogger(__name__)

@dataclass(frozen=True, slots=True)
class SimulatedNWire:
    """Geometry of a simulated tracked N-wire capture: truth and what was recorded.

    Attributes
    ----------
    phantom : PhantomDefinition
        The phantom (Phantom frame, mm).
    wire_names : tuple of str
        PLUS wire names in pattern order (the column order of ``points_px``).
    image_size_px : (int, int)
        ``(width, height)`` of the images, px.
    spacing_mm_per_px : (float, float)
        True ``(sx, sy)``, mm/px.
    image_to_probe : (4, 4) ndarray of float
        True ImageToProbe (pixels -> Probe mm; columns 0, 1 of lengths sx, sy),
        for the speed of sound the scanner assumes.
    phantom_to_reference : (4, 4) ndarray of float
        True PhantomToReference (rigid), mm.
    reference_to_tracker : (4, 4) ndarray of float
        True ReferenceToTracker (rigid, constant over the capture), mm.
    tracker_lag_s : float
        True lag: tracker timestamps are late by this much (s).
    acquisition_times_s : (N,) ndarray of float
        True acquisition time of each image, s.
    timestamps_s : (N,) ndarray of float
        Recorded image timestamps (acquisition time + jitter), strictly increasing, s.
    image_to_phantom : (N, 4, 4) ndarray of float
        True ImageToPhantom of the recorded images at acquisition time
        (columns 0, 1 of lengths ``imaging_spacing_mm_per_px``).
    probe_to_tracker_true : (N, 4, 4) ndarray of float
        Noise-free ProbeToTracker at acquisition time.
    probe_to_tracker : (N, 4, 4) ndarray of float
        Recorded ProbeToTracker: true pose at ``timestamp - tracker_lag_s`` + noise.
    reference_to_tracker_measured : (N, 4, 4) ndarray of float
        Recorded ReferenceToTracker: true pose + noise.
    points_px : (N, 3K, 2) ndarray of float
        Exact image points ``(u, v)`` where each wire crosses the image plane, px;
        NaN where the wire is not visible.
    visible : (N, 3K) ndarray of bool
        True where the crossing lies between the wire's end points and inside
        the image (``0 <= u <= w - 1``, ``0 <= v <= h - 1``).
    crossings_phantom_mm : (N, 3K, 3) ndarray of float
        The crossing points in the Phantom frame (on the wire lines), mm.
    wire_direction_image : (N, 3K, 3) ndarray of float
        Unit wire directions in the ImageMm frame (x along u, y along v,
        z = normal): how obliquely each wire meets the plane.
    parameters : dict
        The options the capture was made with (seed, noise, motion), primitives.
    speed_of_sound_m_per_s : (float, float)
        ``(medium, scanner)``: in a medium slower than the scanner assumes
        (water at room temperature, 1480 m/s) the images are stretched in
        depth by ``scanner / medium``.
    fan : FanGeometry or None
        The image sector of a convex probe (ImageMm of the recorded images);
        None for a linear probe (the whole rectangle).
    """

    phantom: PhantomDefinition
    wire_names: tuple[str, ...]
    image_size_px: tuple[int, int]
    spacing_mm_per_px: tuple[float, float]
    image_to_probe: NDArray[np.float64]
    phantom_to_reference: NDArray[np.float64]
    reference_to_tracker: NDArray[np.float64]
    tracker_lag_s: float
    acquisition_times_s: NDArray[np.float64]
    timestamps_s: NDArray[np.float64]
    image_to_phantom: NDArray[np.float64]
    probe_to_tracker_true: NDArray[np.float64]
    probe_to_tracker: NDArray[np.float64]
    reference_to_tracker_measured: NDArray[np.float64]
    points_px: NDArray[np.float64]
    visible: NDArray[np.bool_]
    crossings_phantom_mm: NDArray[np.float64]
    wire_direction_image: NDArray[np.float64]
    parameters: dict[str, Any] = field(default_factory=dict)
    speed_of_sound_m_per_s: tuple[float, float] = (1540.0, 1540.0)
    fan: FanGeometry | None = None

    @property
    def n_frames(self) -> int:
        """Number of frames N."""
        return len(self.timestamps_s)

    @property
    def imaging_spacing_mm_per_px(self) -> tuple[float, float]:
        """``(sx, sy)`` of the images as recorded in the medium, mm/px.

        Equal to ``spacing_mm_per_px`` unless the medium's speed of sound
        differs from the scanner's; then ``sy`` is scaled by medium / scanner.
        """
        medium, scanner = self.speed_of_sound_m_per_s
        return self.spacing_mm_per_px[0], self.spacing_mm_per_px[1] * medium / scanner

    @property
    def image_to_probe_in_medium(self) -> NDArray[np.float64]:
        """(4, 4) ImageToProbe of the recorded images (the v column scaled by medium / scanner)."""
        medium, scanner = self.speed_of_sound_m_per_s
        out = self.image_to_probe.copy()
        out[:3, 1] *= medium / scanner
        return out

    @property
    def probe_to_reference_true(self) -> NDArray[np.float64]:
        """(N, 4, 4) noise-free ProbeToReference at acquisition time."""
        return invert(self.reference_to_tracker) @ self.probe_to_tracker_true

    @property
    def all_visible(self) -> NDArray[np.bool_]:
        """(N,) True where every wire is visible."""
        return np.all(self.visible, axis=1)

    def truth_dict(self) -> dict[str, Any]:
        """The ``uscal.truth/1`` JSON content (DESIGN.md), primitives only.

        ``points`` holds ``[u, v]`` per wire per frame, ``null`` where a wire is
        not visible. Extra keys: ``timestamps_s`` (recorded), ``ReferenceToTracker``
        and ``parameters``.
        """
        points = [
            [[float(u), float(v)] if ok else None for (u, v), ok in zip(frame, vis, strict=True)]
            for frame, vis in zip(self.points_px, self.visible, strict=True)
        ]
        return {
            "schema": "uscal.truth/1",
            "ImageToProbe": self.image_to_probe.tolist(),
            "spacing_mm_per_px": [float(s) for s in self.spacing_mm_per_px],
            "image_size": [int(s) for s in self.image_size_px],
            "PhantomToReference": self.phantom_to_reference.tolist(),
            "tracker_lag_s": float(self.tracker_lag_s),
            "wires": list(self.wire_names),
            "points": points,
            "timestamps_s": [float(t) for t in self.timestamps_s],
            "ReferenceToTracker": self.reference_to_tracker.tolist(),
            "speed_of_sound_m_per_s": {
                "medium": float(self.speed_of_sound_m_per_s[0]),
                "scanner": float(self.speed_of_sound_m_per_s[1]),
            },
            "parameters": dict(self.parameters),
        }


def _random_rigid(rng: np.random.Generator, translation_mm: NDArray[np.float64]) -> NDArray:
    t = np.eye(4)
    t[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    t[:3, 3] = translation_mm
    return t


def make_truth_chain(
    rng: np.random.Generator, *, spacing_mm_per_px: tuple[float, float]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Draw a generic truth chain: ImageToProbe, PhantomToReference, ReferenceToTracker.

    ImageToProbe has a generic rotation, a translation of a few cm (image
    origin to probe marker) and columns 0, 1 scaled by ``sx``, ``sy``; the third
    column is the unit normal ``c0 x c1 / |c0 x c1|``. PhantomToReference is a
    generic rigid transform of ~10 cm; ReferenceToTracker puts the reference
    1-1.6 m in front of the camera (negative z, as a Polaris reports).

    Returns
    -------
    image_to_probe, phantom_to_reference, reference_to_tracker : (4, 4) ndarrays
    """
    sx, sy = spacing_mm_per_px
    rigid = _random_rigid(rng, rng.uniform(-60.0, 60.0, 3))
    image_to_probe = rigid.copy()
    image_to_probe[:3, 0] *= sx
    image_to_probe[:3, 1] *= sy
    phantom_to_reference = _random_rigid(rng, rng.uniform(-120.0, 120.0, 3))
    reference_to_tracker = _random_rigid(
        rng, np.array([rng.uniform(-200, 200), rng.uniform(-200, 200), rng.uniform(-1600, -1000)])
    )
    return image_to_probe, phantom_to_reference, reference_to_tracker


def _fit_poses(model_mm: NDArray[np.float64], measured_mm: NDArray[np.float64]) -> NDArray:
    """(N, 4, 4) least-squares rigid maps of ``model_mm`` (M, 3) onto ``measured_mm`` (N, M, 3).

    Arun, Huang & Blostein 1987 (doi:10.1109/TPAMI.1987.4767965), batched.
    """
    cm = model_mm.mean(axis=0)
    cq = measured_mm.mean(axis=1)
    h = np.einsum("mi,nmj->nij", model_mm - cm, measured_mm - cq[:, None, :])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", vt, u)))
    fix = np.ones((len(h), 3))
    fix[:, 2] = d
    rot = np.einsum("nji,nj,nkj->nik", vt, fix, u)  # V diag(1,1,d) U^T
    poses = np.zeros((len(h), 4, 4))
    poses[:, :3, :3] = rot
    poses[:, :3, 3] = cq - rot @ cm
    poses[:, 3, 3] = 1.0
    return poses


def _noisy_poses(
    poses: NDArray[np.float64],
    times_s: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    noise_mm: float,
    correlation_s: float,
) -> NDArray[np.float64]:
    """Tool poses as an optical tracker reports them (see the module docstring)."""
    if noise_mm == 0.0:
        return poses.copy()
    markers = np.einsum("nij,mj->nmi", poses[:, :3, :3], MARKER_LAYOUT_MM) + poses[:, None, :3, 3]
    sd = noise_mm / np.sqrt(3.0)  # 3D RMS -> per axis
    white = rng.normal(0.0, sd, markers.shape)
    if correlation_s > 0.0:
        # e_k = rho e_{k-1} + sqrt(1 - rho^2) w_k, rho = exp(-dt / tau): stationary, sd kept
        noise = np.empty_like(white)
        noise[0] = white[0]
        rho = np.exp(-np.diff(times_s) / correlation_s)
        for k in range(1, len(white)):
            noise[k] = rho[k - 1] * noise[k - 1] + np.sqrt(1.0 - rho[k - 1] ** 2) * white[k]
    else:
        noise = white
    return _fit_poses(MARKER_LAYOUT_MM, markers + noise)


def _as_phantom(phantom: Any) -> PhantomDefinition:
    definition = getattr(phantom, "definition", phantom)
    if not isinstance(definition, PhantomDefinition):
        raise InputError(
            "phantom must be a PhantomDefinition or have a .definition, "
            f"got {type(phantom).__name__}"
        )
    return definition


def _pair(value: ArrayLike, name: str, kind: type = float) -> tuple:
    arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if arr.size == 1:
        arr = np.repeat(arr, 2)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be one or two finite numbers, got {value!r}")
    return tuple(kind(a) for a in arr)


def _fan_field(
    radius_mm: float | None, angle_deg: float, image_mm: tuple[float, float]
) -> tuple[FanGeometry | None, tuple[float, float], tuple[float, float]]:
    """The convex probe's fan (or None), and the origin and size of the field the dots move in, mm.

    For a linear probe the field is the whole image; for a convex one the
    largest rectangle inside the fan (:meth:`FanGeometry.inscribed_rectangle`).
    """
    if radius_mm is None:
        return None, (0.0, 0.0), image_mm
    if not np.isfinite(radius_mm) or radius_mm <= 0.0:
        raise InputError(f"the convex fan's radius must be > 0 mm, got {radius_mm}")
    if not np.isfinite(angle_deg) or not 10.0 <= angle_deg <= 150.0:
        raise InputError(
            f"the convex fan's opening angle must be within 10..150 degrees, got {angle_deg}"
        )
    fan = FanGeometry.centred(radius_mm, angle_deg, image_mm)
    x0, y0, x1, y1 = fan.inscribed_rectangle(image_mm[0])
    return fan, (x0, y0), (x1 - x0, y1 - y0)


def simulate_nwire_geometry(
    phantom: Any,
    *,
    n_frames: int = 100,
    seed: int | np.random.Generator | None = 0,
    image_size_px: tuple[int, int] = (640, 480),
    spacing_mm_per_px: tuple[float, float] = (0.1, 0.093),
    frame_rate_hz: float = 10.0,
    tracker_lag_s: float = 0.0,
    tracker_noise_mm: float | tuple[float, float] = (0.15, 0.15),
    tracker_noise_correlation_s: float = 0.0,
    timestamp_jitter_s: float = 0.0005,
    max_tilt_deg: float = 15.0,
    max_yaw_deg: float = 15.0,
    max_roll_deg: float = 12.0,
    lose_wires_fraction: float = 0.0,
    flip_probe: bool = False,
    border_mm: float = 3.0,
    speed_of_sound_m_per_s: float = 1540.0,
    scanner_speed_of_sound_m_per_s: float = 1540.0,
    image_to_probe: ArrayLike | None = None,
    phantom_to_reference: ArrayLike | None = None,
    reference_to_tracker: ArrayLike | None = None,
    fan_radius_mm: float | None = None,
    fan_angle_deg: float = 70.0,
) -> SimulatedNWire:
    """Simulate the geometry of a tracked freehand N-wire capture.

    Parameters
    ----------
    phantom : PhantomDefinition or an object with ``.definition`` (a built-in phantom)
        The N-wire phantom, Phantom frame, mm.
    n_frames : int
        Number of images N (>= 2).
    seed : int, Generator or None
        Randomness (truth chain, motion, noise); same seed, same capture.
    image_size_px : (int, int)
        ``(width, height)``, px.
    spacing_mm_per_px : (float, float)
        True ``(sx, sy)``, mm/px (the image must hold the wire crossings).
    frame_rate_hz : float
        Mean image rate; frame periods vary by +-2 %.
    tracker_lag_s : float
        Tracker timestamps are late by this much, s (DESIGN.md convention).
    tracker_noise_mm : float or (float, float)
        3D RMS noise of each tracked marker, for the probe and the reference
        tool (one value: both), mm. 0 = noise-free.
    tracker_noise_correlation_s : float
        Correlation time of the marker noise (0 = white), s.
    timestamp_jitter_s : float
        SD of the recorded image timestamp about the true acquisition time, s
        (clipped to +-40 % of a frame period, so timestamps stay increasing).
    max_tilt_deg, max_yaw_deg, max_roll_deg : float
        Amplitudes of the elevation tilt (about ``u``), yaw (about ``v``) and
        in-plane roll (about the normal) of the image plane, degrees.
    lose_wires_fraction : float
        Fraction (0..0.6) of the capture spent in blocks where the probe slides
        off the side or past the wire ends, so that some wires are not visible.
    flip_probe : bool
        Probe turned round (image ``u`` reversed relative to the PLUS layout).
    border_mm : float
        Least distance of the dots from the image edges outside lost blocks, mm.
    speed_of_sound_m_per_s, scanner_speed_of_sound_m_per_s : float
        Speed of sound in the phantom's medium and the one the scanner assumes,
        m/s; depths in the images are scaled by scanner / medium.
    image_to_probe, phantom_to_reference, reference_to_tracker : (4, 4) array-like or None
        Truth chain; drawn at random (:func:`make_truth_chain`) when None. A
        given ImageToProbe fixes the spacing (the lengths of its first two columns).
    fan_radius_mm : float or None
        A convex (curvilinear) probe: the images show only the annular sector
        of a transducer face of this radius (mm) whose middle touches the
        first row and whose scan lines reach the last row
        (:meth:`FanGeometry.centred`); the motion keeps the dots inside the
        largest rectangle of the sector, and a crossing outside the sector is
        not visible. None (default): a linear probe.
    fan_angle_deg : float
        Full opening angle of the convex probe's fan, degrees (10-150).

    Returns
    -------
    SimulatedNWire

    Raises
    ------
    InputError
        Bad option values, or an image too small for the phantom.

    Examples
    --------
    >>> from uscal.phantoms.model import NWirePattern, PhantomDefinition, Wire
    >>> import numpy as np
    >>> def wire(name, f, b):
    ...     return Wire(name, np.array(f, float), np.array(b, float))
    >>> ph = PhantomDefinition(patterns=tuple(
    ...     NWirePattern((wire(f"{i}a", [30, 0, z], [30, 40, z]),
    ...                   wire(f"{i}b", [55, 0, z], [35, 40, z]),
    ...                   wire(f"{i}c", [60, 0, z], [60, 40, z])))
    ...     for i, z in enumerate([20, 10, 0])))
    >>> sim = simulate_nwire_geometry(ph, n_frames=20, seed=1, tracker_noise_mm=0.0)
    >>> sim.points_px.shape, bool(sim.all_visible.all())
    ((20, 9, 2), True)
    """
    definition = _as_phantom(phantom)
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 2:
        raise InputError(f"n_frames must be an integer >= 2, got {n_frames!r}")
    width, height = _pair(image_size_px, "image_size_px", int)
    if width < 16 or height < 16:
        raise InputError(f"image_size_px must be at least 16 x 16, got {width} x {height}")
    if frame_rate_hz <= 0.0 or not np.isfinite(frame_rate_hz):
        raise InputError(f"frame_rate_hz must be > 0, got {frame_rate_hz}")
    probe_noise_mm, reference_noise_mm = _pair(tracker_noise_mm, "tracker_noise_mm")
    for name, value in (
        ("tracker_noise_mm", min(probe_noise_mm, reference_noise_mm)),
        ("tracker_noise_correlation_s", tracker_noise_correlation_s),
        ("timestamp_jitter_s", timestamp_jitter_s),
        ("border_mm", border_mm),
    ):
        if not np.isfinite(value) or value < 0.0:
            raise InputError(f"{name} must be >= 0, got {value}")
    if not np.isfinite(tracker_lag_s) or abs(tracker_lag_s) > 1.0:
        raise InputError(f"tracker_lag_s must be within +-1 s, got {tracker_lag_s}")
    if not 0.0 <= lose_wires_fraction <= 0.6:
        raise InputError(f"lose_wires_fraction must be within 0..0.6, got {lose_wires_fraction}")
    for name, value in (
        ("max_tilt_deg", max_tilt_deg),
        ("max_yaw_deg", max_yaw_deg),
        ("max_roll_deg", max_roll_deg),
    ):
        if not 0.0 <= value <= 45.0:
            raise InputError(f"{name} must be within 0..45 degrees, got {value}")
    for name, value in (
        ("speed_of_sound_m_per_s", speed_of_sound_m_per_s),
        ("scanner_speed_of_sound_m_per_s", scanner_speed_of_sound_m_per_s),
    ):
        if not 300.0 <= value <= 3000.0:
            raise InputError(f"{name} must be within 300..3000 m/s, got {value}")
    rng = np.random.default_rng(seed)

    spacing = _pair(spacing_mm_per_px, "spacing_mm_per_px")
    if min(spacing) <= 0.0:
        raise InputError(f"spacing_mm_per_px must be > 0, got {spacing_mm_per_px!r}")

    # truth chain
    drawn = make_truth_chain(rng, spacing_mm_per_px=spacing)
    image_to_probe_t = (
        drawn[0]
        if image_to_probe is None
        else as_image_to_probe(image_to_probe, "image_to_probe", unit_normal=True, tolerance=1e-6)
    )
    phantom_to_reference_t = (
        drawn[1]
        if phantom_to_reference is None
        else as_rigid_transform(phantom_to_reference, "phantom_to_reference")
    )
    reference_to_tracker_t = (
        drawn[2]
        if reference_to_tracker is None
        else as_rigid_transform(reference_to_tracker, "reference_to_tracker")
    )
    sx, sy = (float(np.linalg.norm(image_to_probe_t[:3, k])) for k in (0, 1))
    # ImageMm (image in mm, origin at the first pixel centre) -> Probe, rigid
    image_mm_to_probe = image_to_probe_t @ np.diag([1.0 / sx, 1.0 / sy, 1.0, 1.0])
    # rows of the recorded images in the medium: sy scaled by medium / scanner
    sy_img = sy * speed_of_sound_m_per_s / scanner_speed_of_sound_m_per_s

    # timing: true acquisition times, recorded timestamps
    period_s = 1.0 / frame_rate_hz
    t0_s = float(rng.uniform(100.0, 1000.0))
    periods = period_s * rng.uniform(0.98, 1.02, n_frames - 1)
    acquisition = t0_s + np.concatenate([[0.0], np.cumsum(periods)])
    jitter = (
        np.clip(
            rng.normal(0.0, timestamp_jitter_s, n_frames),
            -0.4 * period_s * 0.98,
            0.4 * period_s * 0.98,
        )
        if timestamp_jitter_s > 0
        else np.zeros(n_frames)
    )
    timestamps = acquisition + jitter
    duration_s = float(acquisition[-1] - acquisition[0]) or period_s

    fan, field_origin_mm, field_mm = _fan_field(
        fan_radius_mm, fan_angle_deg, ((width - 1) * sx, (height - 1) * sy_img)
    )
    trajectory: PlaneTrajectory = make_trajectory(
        definition,
        rng,
        t0_s=t0_s,
        duration_s=duration_s,
        field_mm=field_mm,
        max_tilt_rad=np.deg2rad(max_tilt_deg),
        max_yaw_rad=np.deg2rad(max_yaw_deg),
        max_roll_rad=np.deg2rad(max_roll_deg),
        flip_probe=flip_probe,
        lose_wires_fraction=lose_wires_fraction,
        border_mm=border_mm,
    )
    probe_to_image_mm = invert(image_mm_to_probe)
    phantom_to_tracker = reference_to_tracker_t @ phantom_to_reference_t  # PhantomToTracker
    # the motion is drawn in the field (the fan's rectangle): ImageMm = field + its origin
    image_mm_to_field = np.eye(4)
    image_mm_to_field[:2, 3] = -np.asarray(field_origin_mm)

    def image_mm_to_phantom_at(times: NDArray[np.float64]) -> NDArray[np.float64]:
        return trajectory.image_mm_to_phantom(times) @ image_mm_to_field

    def probe_to_tracker_at(times: NDArray[np.float64]) -> NDArray[np.float64]:
        # ProbeToTracker = PhantomToTracker @ ImageMmToPhantom @ ProbeToImageMm
        return phantom_to_tracker @ image_mm_to_phantom_at(times) @ probe_to_image_mm

    image_mm_to_phantom = image_mm_to_phantom_at(acquisition)
    probe_to_tracker_true = probe_to_tracker_at(acquisition)
    # a late tracker: the pose recorded with timestamp t was measured at t - lag
    probe_to_tracker_recorded = probe_to_tracker_at(timestamps - tracker_lag_s)
    probe_to_tracker_meas = _noisy_poses(
        probe_to_tracker_recorded,
        timestamps,
        rng,
        noise_mm=probe_noise_mm,
        correlation_s=tracker_noise_correlation_s,
    )
    reference_to_tracker_meas = _noisy_poses(
        np.repeat(reference_to_tracker_t[None], n_frames, axis=0),
        timestamps,
        rng,
        noise_mm=reference_noise_mm,
        correlation_s=tracker_noise_correlation_s,
    )

    # exact wire crossings and their image points
    front = np.array([w.front_mm for w in definition.wires])
    back = np.array([w.back_mm for w in definition.wires])
    crossings, s = wire_crossings(image_mm_to_phantom, front, back)
    phantom_to_image_mm = invert(image_mm_to_phantom)
    local = (
        np.einsum("nij,nwj->nwi", phantom_to_image_mm[:, :3, :3], crossings)
        + (phantom_to_image_mm[:, None, :3, 3])
    )
    points = np.stack([local[..., 0] / sx, local[..., 1] / sy_img], axis=-1)
    visible = (
        (s >= 0.0)
        & (s <= 1.0)
        & (points[..., 0] >= 0.0)
        & (points[..., 0] <= width - 1)
        & (points[..., 1] >= 0.0)
        & (points[..., 1] <= height - 1)
    )
    if fan is not None:
        visible &= fan.inside(local[..., 0], local[..., 1])
    points = np.where(visible[..., None], points, np.nan)
    directions = (back - front) / np.linalg.norm(back - front, axis=1, keepdims=True)
    wire_dir_image = np.einsum("nij,wj->nwi", phantom_to_image_mm[:, :3, :3], directions)
    image_to_phantom = image_mm_to_phantom @ np.diag([sx, sy_img, 1.0, 1.0])

    parameters = {
        "seed": seed if isinstance(seed, (int, np.integer)) else None,
        "n_frames": int(n_frames),
        "frame_rate_hz": float(frame_rate_hz),
        "tracker_noise_mm": [probe_noise_mm, reference_noise_mm],
        "tracker_noise_correlation_s": float(tracker_noise_correlation_s),
        "timestamp_jitter_s": float(timestamp_jitter_s),
        "max_tilt_deg": float(max_tilt_deg),
        "max_yaw_deg": float(max_yaw_deg),
        "max_roll_deg": float(max_roll_deg),
        "lose_wires_fraction": float(lose_wires_fraction),
        "flip_probe": bool(flip_probe),
    }
    if fan is not None:
        parameters["fan_radius_mm"] = fan.radius_mm
        parameters["fan_angle_deg"] = fan.angle_deg
    if parameters["seed"] is not None:
        parameters["seed"] = int(parameters["seed"])
    sim = SimulatedNWire(
        phantom=definition,
        wire_names=definition.wire_names,
        image_size_px=(width, height),
        spacing_mm_per_px=(sx, sy),
        image_to_probe=image_to_probe_t,
        phantom_to_reference=phantom_to_reference_t,
        reference_to_tracker=reference_to_tracker_t,
        tracker_lag_s=float(tracker_lag_s),
        acquisition_times_s=acquisition,
        timestamps_s=timestamps,
        image_to_phantom=image_to_phantom,
        probe_to_tracker_true=probe_to_tracker_true,
        probe_to_tracker=probe_to_tracker_meas,
        reference_to_tracker_measured=reference_to_tracker_meas,
        points_px=points,
        visible=visible,
        crossings_phantom_mm=crossings,
        wire_direction_image=wire_dir_image,
        parameters=parameters,
        speed_of_sound_m_per_s=(
            float(speed_of_sound_m_per_s),
            float(scanner_speed_of_sound_m_per_s),
        ),
        fan=fan,
    )
    logger.debug(
        "simulated %d frames, %d with every wire visible", n_frames, int(sim.all_visible.sum())
    )
    return sim


@dataclass(frozen=True, slots=True)
class SimulatedCapture:
    """A simulated tracked N-wire capture: geometry, B-mode images and dropouts.

    Attributes
    ----------
    geometry : SimulatedNWire
        Truth chain, motion, recorded poses and exact dots.
    images : (N, H, W) ndarray of uint8
        B-mode frames, MF orientation.
    dropout : tuple of str
        Per frame: "" or the kind of dropout ("dark frame", "dark side").
    bmode : BModeParameters
        The renderer's parameters.
    """

    geometry: SimulatedNWire
    images: NDArray[np.uint8]
    dropout: tuple[str, ...]
    bmode: BModeParameters

    @property
    def n_frames(self) -> int:
        """Number of frames N."""
        return self.geometry.n_frames

    def to_sequence(self, *, rotation_defect: float = 0.0, seed: int = 0) -> TrackedSequence:
        """The capture as a :class:`TrackedSequence` (ProbeToTracker, ReferenceToTracker).

        ``rotation_defect`` > 0 writes the tracker matrices as a real tracker
        does, orthonormal only to about that much (:func:`with_rotation_defects`,
        seeded by ``seed``); the poses they stand for are unchanged.
        """
        g = self.geometry
        n = g.n_frames
        rng = np.random.default_rng(seed)
        return TrackedSequence(
            timestamps_s=g.timestamps_s.copy(),
            images=self.images,
            image_valid=np.ones(n, dtype=bool),
            transforms={
                "ProbeToTracker": with_rotation_defects(g.probe_to_tracker, rotation_defect, rng),
                "ReferenceToTracker": with_rotation_defects(
                    g.reference_to_tracker_measured, rotation_defect, rng
                ),
            },
            transform_valid={
                "ProbeToTracker": np.ones(n, dtype=bool),
                "ReferenceToTracker": np.ones(n, dtype=bool),
            },
            orientation="MF",
            frame_fields={"FrameNumber": tuple(str(i) for i in range(n))},
        )

    def truth_dict(self) -> dict[str, Any]:
        """``uscal.truth/1`` content (see :meth:`SimulatedNWire.truth_dict`) + ``dropout``."""
        truth = self.geometry.truth_dict()
        truth["dropout"] = list(self.dropout)
        return truth


def _floor_lines(
    geometry: SimulatedNWire, depth_below_mm: float
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]] | None]:
    """Trace in each image (ImageMm, mm) of a plane ``depth_below_mm`` below the last pattern."""
    _, v_axis, _ = nominal_image_axes(geometry.phantom)
    last = geometry.phantom.patterns[-1]
    normal = last.plane_normal
    if normal @ v_axis < 0:
        normal = -normal
    point = np.mean([w.front_mm for w in last.wires], axis=0) + depth_below_mm * normal
    sx, sy = geometry.imaging_spacing_mm_per_px
    lines: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None] = []
    for pose in geometry.image_to_phantom:
        e_u, e_v = pose[:3, 0] / sx, pose[:3, 1] / sy
        n_uv = np.array([normal @ e_u, normal @ e_v])
        size = float(np.linalg.norm(n_uv))
        if size < 0.3:  # plane nearly parallel to the image: no clean trace
            lines.append(None)
            continue
        c = normal @ (point - pose[:3, 3])
        lines.append((c * n_uv / size**2, np.array([-n_uv[1], n_uv[0]]) / size))
    return lines


def simulate_nwire_capture(
    phantom: Any,
    *,
    seed: int | np.random.Generator | None = 0,
    bmode: BModeParameters | None = None,
    **geometry_options: Any,
) -> SimulatedCapture:
    """Simulate a tracked N-wire capture with B-mode images.

    Parameters
    ----------
    phantom : PhantomDefinition or a built-in phantom (with ``.definition``)
    seed : int, Generator or None
        One seed drives the geometry, the noise and the rendering.
    bmode : BModeParameters or None
        Renderer parameters (defaults: :class:`BModeParameters`).
    **geometry_options
        Keyword options of :func:`simulate_nwire_geometry` (``n_frames``,
        ``image_size_px``, ``spacing_mm_per_px``, ``tracker_noise_mm``, ...).

    Returns
    -------
    SimulatedCapture
    """
    rng = np.random.default_rng(seed)
    geometry = simulate_nwire_geometry(phantom, seed=rng, **geometry_options)
    if isinstance(seed, (int, np.integer)):
        geometry.parameters["seed"] = int(seed)
    params = BModeParameters() if bmode is None else bmode
    images, dropout = render_frames(
        geometry.points_px,
        geometry.wire_direction_image,
        _floor_lines(geometry, params.floor_depth_mm),
        image_size_px=geometry.image_size_px,
        spacing_mm_per_px=geometry.imaging_spacing_mm_per_px,
        params=params,
        rng=rng,
        fan=geometry.fan,
    )
    return SimulatedCapture(geometry=geometry, images=images, dropout=dropout, bmode=params)


CAPTURE_FILE = "capture.igs.mha"
CONFIG_FILE = "config.xml"
TRUTH_FILE = "truth.json"


def segmentation_attributes(
    spacing_mm_per_px: tuple[float, float], image_size_px: tuple[int, int]
) -> dict[str, str]:
    """PLUS ``<Segmentation>`` attributes suited to a simulated image.

    The approximate spacing is the mean of ``sx`` and ``sy`` (a config's
    spacing is only approximate); the disk radius is PLUS's 0.27 mm rounded to
    at least one pixel; the region of interest leaves a 2 mm frame round the
    image (the near-field band and the edges). Everything else is PLUS's default.
    """
    sx, sy = spacing_mm_per_px
    width, height = image_size_px
    spacing = 0.5 * (sx + sy)
    radius_px = max(1, round(0.27 / spacing))
    margin = (round(2.0 / sx), round(2.0 / sy))
    return {
        "ApproximateSpacingMmPerPixel": f"{spacing:.6g}",
        "MorphologicalOpeningCircleRadiusMm": f"{radius_px * spacing:.6g}",
        "MorphologicalOpeningBarSizeMm": "2.0",
        "ClipRectangleOrigin": f"{margin[0]} {margin[1]}",
        "ClipRectangleSize": f"{width - 2 * margin[0]} {height - 2 * margin[1]}",
        "MaxLinePairDistanceErrorPercent": "10",
        "AngleToleranceDegrees": "10",
        "MaxAngleDifferenceDegrees": "10",
        "MinThetaDegrees": "-70",
        "MaxThetaDegrees": "70",
        "MaxLineShiftMm": "10.0",
        "ThresholdImagePercent": "10",
        "CollinearPointsMaxDistanceFromLineMm": "0.6",
        "UseOriginalImageIntensityForDotIntensityScore": "FALSE",
        "NumberOfMaximumFiducialPointCandidates": "20",
    }


def device_set_config(
    capture: SimulatedCapture,
    *,
    phantom_to_reference: ArrayLike | None = None,
    sequence_file: str = CAPTURE_FILE,
) -> ET.Element:
    """A PLUS device-set ``<PlusConfiguration>`` for a simulated capture.

    It holds a ``SavedDataSource`` device that plays ``sequence_file``,
    ``<CoordinateDefinitions>`` with Phantom -> Reference, ``<Segmentation>``
    (:func:`segmentation_attributes`), the ``<PhantomDefinition>`` and the
    frame names of PLUS's probe calibration algorithm.

    Parameters
    ----------
    capture : SimulatedCapture
    phantom_to_reference : (4, 4) array-like or None
        The PhantomToReference the config states (default: the truth; pass a
        perturbed one to simulate a phantom registration error).
    sequence_file : str
        File name of the capture, relative to the config.
    """
    from uscal.phantoms.plus_xml import phantom_definition_to_xml
    from uscal.trackers.plus_config import plus_configuration
    from uscal.trackers.repository import TransformRepository, coordinate_definitions_element

    g = capture.geometry
    matrix = g.phantom_to_reference if phantom_to_reference is None else phantom_to_reference
    root = plus_configuration()
    collection = ET.SubElement(root, "DataCollection", {"StartupDelaySec": "1.0"})
    ET.SubElement(
        collection,
        "DeviceSet",
        {
            "Name": "uscal simulated N-wire capture",
            "Description": "Simulated tracked freehand capture with known truth (uscal simulate)",
        },
    )
    device = ET.SubElement(
        collection,
        "Device",
        {
            "Id": "TrackedVideoDevice",
            "Type": "SavedDataSource",
            "SequenceFile": sequence_file,
            "UseData": "IMAGE_AND_TRANSFORM",
            "UseOriginalTimestamps": "TRUE",
            "RepeatEnabled": "FALSE",
        },
    )
    sources = ET.SubElement(device, "DataSources")
    ET.SubElement(sources, "DataSource", {"Type": "Video", "Id": "Video"})
    channels = ET.SubElement(device, "OutputChannels")
    ET.SubElement(
        channels, "OutputChannel", {"Id": "TrackedVideoStream", "VideoDataSourceId": "Video"}
    )
    repo = TransformRepository().set_transform("PhantomToReference", matrix)
    root.append(coordinate_definitions_element(repo))
    ET.SubElement(
        root,
        "Segmentation",
        segmentation_attributes(g.imaging_spacing_mm_per_px, g.image_size_px),
    )
    root.append(phantom_definition_to_xml(g.phantom))
    ET.SubElement(
        root,
        "vtkPlusProbeCalibrationAlgo",
        {
            "ImageCoordinateFrame": "Image",
            "ProbeCoordinateFrame": "Probe",
            "PhantomCoordinateFrame": "Phantom",
            "ReferenceCoordinateFrame": "Reference",
        },
    )
    return root


@dataclass(frozen=True, slots=True)
class CaptureFiles:
    """Paths of the files :func:`write_simulated_capture` wrote."""

    capture: Path
    config: Path
    truth: Path


def with_rotation_defects(
    transforms: ArrayLike, defect: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Rigid transforms as a real tracker writes them: rotations orthonormal only to ~``defect``.

    Each rotation block ``R`` becomes ``R (I + E)`` with ``E`` symmetric, entries
    uniform in ``[-defect / 2, defect / 2]``, so ``|R^T R - I|`` is up to about
    ``defect`` and ``det`` about ``1 +- 1.5 defect`` (EM trackers and float
    pipelines write 1.0001-1.0005). The nearest rotation of the result is ``R``
    to second order (the polar factor of ``I + E`` is ``I``); translations are kept.

    Parameters
    ----------
    transforms : (N, 4, 4) array_like of float
    defect : float
        0 returns a copy unchanged; must be in [0, 0.1).
    rng : numpy.random.Generator
    """
    stack = np.array(transforms, dtype=np.float64)
    if not 0.0 <= defect < 0.1:
        raise InputError(f"rotation defect must be in [0, 0.1), got {defect}")
    if defect == 0.0 or not len(stack):
        return stack
    e = rng.uniform(-defect / 2, defect / 2, (len(stack), 3, 3))
    e = (e + np.swapaxes(e, 1, 2)) / 2
    stack[:, :3, :3] = stack[:, :3, :3] @ (np.eye(3) + e)
    return stack


@all_or_nothing
def write_simulated_capture(
    capture: SimulatedCapture,
    directory: str | os.PathLike[str],
    *,
    phantom_to_reference: ArrayLike | None = None,
    rotation_defect: float = 0.0,
) -> CaptureFiles:
    """Write ``capture.igs.mha``, ``config.xml`` and ``truth.json`` into ``directory``.

    Each file appears whole or not at all; when one fails, the ones already
    written by this call are removed, so the folder never holds a mixed set.

    Parameters
    ----------
    capture : SimulatedCapture
    directory : folder (created if missing).
    phantom_to_reference : (4, 4) array-like or None
        PhantomToReference stated in the config (default: the truth).
    rotation_defect : float
        Write the tracker matrices orthonormal only to about this much, as real
        trackers do (see :meth:`SimulatedCapture.to_sequence`); default exact.

    Returns
    -------
    CaptureFiles
    """
    from uscal.trackers.io import write_sequence
    from uscal.trackers.plus_config import write_plus_xml

    folder = output_folder(directory)
    files = CaptureFiles(folder / CAPTURE_FILE, folder / CONFIG_FILE, folder / TRUTH_FILE)
    write_sequence(capture.to_sequence(rotation_defect=rotation_defect), files.capture)
    config = device_set_config(capture, phantom_to_reference=phantom_to_reference)
    write_plus_xml(config, files.config)
    write_json(files.truth, capture.truth_dict())
    logger.info("wrote %s, %s, %s", *(p.name for p in (files.capture, files.config, files.truth)))
    return files


def perturbed_phantom_to_reference(
    geometry: SimulatedNWire,
    *,
    error_mm: float,
    seed: int | np.random.Generator | None = 0,
) -> NDArray[np.float64]:
    """PhantomToReference with a simulated registration error, for the config file.

    A random small rigid motion of the phantom about the centroid of its wire
    end points (rotation and translation drawn with equal weight), scaled so
    that the RMS displacement of the wire end points is ``error_mm``.

    Returns
    -------
    (4, 4) ndarray of float
        ``PhantomToReference @ E`` with E the perturbation in the Phantom frame.
    """
    if not np.isfinite(error_mm) or error_mm < 0.0:
        raise InputError(f"error_mm must be >= 0, got {error_mm}")
    rng = np.random.default_rng(seed)
    ends = np.array([p for w in geometry.phantom.wires for p in (w.front_mm, w.back_mm)])
    centre = ends.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((ends - centre) ** 2, axis=1))))
    rotvec = rng.normal(0.0, 1.0 / spread, 3)
    shift = rng.normal(0.0, 1.0, 3)
    scale = 1.0
    for _ in range(6):  # the displacement is nearly linear in the scale: converges fast
        rot = Rotation.from_rotvec(rotvec * scale).as_matrix()
        moved = (ends - centre) @ rot.T + centre + shift * scale
        rms = float(np.sqrt(np.mean(np.sum((moved - ends) ** 2, axis=1))))
        if rms == 0.0:
            break
        scale *= error_mm / rms
    rot = Rotation.from_rotvec(rotvec * scale).as_matrix()
    perturbation = np.eye(4)
    perturbation[:3, :3] = rot
    perturbation[:3, 3] = centre - rot @ centre + shift * scale
    return geometry.phantom_to_reference @ perturbation
