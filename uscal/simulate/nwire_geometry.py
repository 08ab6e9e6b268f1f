"""The geometry of a simulated tracked N-wire capture: truth chain, motion, poses, dots.

:func:`simulate_nwire_geometry` draws a truth chain, a freehand-like probe
motion over the phantom (:mod:`uscal.simulate.trajectory`), what an optical
tracker reports, and the exact image points where each wire crosses the
image plane; its options are one :class:`NWireSimulationOptions`, shared with
``uscal simulate nwire``. The model (frames, lag convention, tracker noise)
is described in :mod:`uscal.simulate.nwire`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal._options import with_fields
from uscal.phantoms.model import PhantomDefinition
from uscal.simulate._tracker_noise import noisy_poses
from uscal.simulate.bmode import FanGeometry
from uscal.simulate.trajectory import (
    MotionLimits,
    PlaneTrajectory,
    make_trajectory,
    wire_crossings,
)
from uscal.trackers.se3 import as_image_to_probe, as_rigid_transform, invert

__all__ = [
    "NWireSimulationOptions",
    "SimulatedNWire",
    "make_truth_chain",
    "simulate_nwire_geometry",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class NWireSimulationOptions:
    """Options of :func:`simulate_nwire_geometry` and
    :func:`~uscal.simulate.nwire.simulate_nwire_capture` (``uscal simulate nwire``
    builds one from its flags).

    Attributes
    ----------
    n_frames : int
        Number of images N (>= 2).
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
    fan_radius_mm : float or None
        A convex (curvilinear) probe: the images show only the annular sector
        of a transducer face of this radius (mm) whose middle touches the
        first row and whose scan lines reach the last row
        (:meth:`FanGeometry.centred`); the motion keeps the dots inside the
        largest rectangle of the sector, and a crossing outside the sector is
        not visible. None (default): a linear probe.
    fan_angle_deg : float
        Full opening angle of the convex probe's fan, degrees (10-150).


    Raises
    ------
    InputError
        A value out of its range (checked when the options are made).
    """

    n_frames: int = 100
    image_size_px: tuple[int, int] = (640, 480)
    spacing_mm_per_px: tuple[float, float] = (0.1, 0.093)
    frame_rate_hz: float = 10.0
    tracker_lag_s: float = 0.0
    tracker_noise_mm: float | tuple[float, float] = (0.15, 0.15)
    tracker_noise_correlation_s: float = 0.0
    timestamp_jitter_s: float = 0.0005
    max_tilt_deg: float = 15.0
    max_yaw_deg: float = 15.0
    max_roll_deg: float = 12.0
    lose_wires_fraction: float = 0.0
    flip_probe: bool = False
    border_mm: float = 3.0
    speed_of_sound_m_per_s: float = 1540.0
    scanner_speed_of_sound_m_per_s: float = 1540.0
    fan_radius_mm: float | None = None
    fan_angle_deg: float = 70.0

    def __post_init__(self) -> None:
        n_frames = self.n_frames
        integer = isinstance(n_frames, (int, np.integer)) and not isinstance(n_frames, bool)
        if not integer or n_frames < 2:
            raise InputError(f"n_frames must be an integer >= 2, got {n_frames!r}")
        width, height = self.size_px
        if width < 16 or height < 16:
            raise InputError(f"image_size_px must be at least 16 x 16, got {width} x {height}")
        if self.frame_rate_hz <= 0.0 or not np.isfinite(self.frame_rate_hz):
            raise InputError(f"frame_rate_hz must be > 0, got {self.frame_rate_hz}")
        for name, value in (
            ("tracker_noise_mm", min(self.noise_mm)),
            ("tracker_noise_correlation_s", self.tracker_noise_correlation_s),
            ("timestamp_jitter_s", self.timestamp_jitter_s),
            ("border_mm", self.border_mm),
        ):
            if not np.isfinite(value) or value < 0.0:
                raise InputError(f"{name} must be >= 0, got {value}")
        if not np.isfinite(self.tracker_lag_s) or abs(self.tracker_lag_s) > 1.0:
            raise InputError(f"tracker_lag_s must be within +-1 s, got {self.tracker_lag_s}")
        if not 0.0 <= self.lose_wires_fraction <= 0.6:
            raise InputError(
                f"lose_wires_fraction must be within 0..0.6, got {self.lose_wires_fraction}"
            )
        for name in ("max_tilt_deg", "max_yaw_deg", "max_roll_deg"):
            if not 0.0 <= getattr(self, name) <= 45.0:
                raise InputError(f"{name} must be within 0..45 degrees, got {getattr(self, name)}")
        for name in ("speed_of_sound_m_per_s", "scanner_speed_of_sound_m_per_s"):
            if not 300.0 <= getattr(self, name) <= 3000.0:
                raise InputError(f"{name} must be within 300..3000 m/s, got {getattr(self, name)}")
        _ = self.spacing

    @property
    def size_px(self) -> tuple[int, int]:
        """``(width, height)`` checked, px."""
        return _pair(self.image_size_px, "image_size_px", int)

    @property
    def noise_mm(self) -> tuple[float, float]:
        """Marker noise ``(probe, reference)``, mm."""
        return _pair(self.tracker_noise_mm, "tracker_noise_mm")

    @property
    def spacing(self) -> tuple[float, float]:
        """``(sx, sy)`` checked, mm/px."""
        spacing = _pair(self.spacing_mm_per_px, "spacing_mm_per_px")
        if min(spacing) <= 0.0:
            raise InputError(f"spacing_mm_per_px must be > 0, got {self.spacing_mm_per_px!r}")
        return spacing

    def parameters(self, seed: Any) -> dict[str, Any]:
        """The options recorded in ``truth.json`` (primitives)."""
        return {
            "seed": int(seed) if isinstance(seed, (int, np.integer)) else None,
            "n_frames": int(self.n_frames),
            "frame_rate_hz": float(self.frame_rate_hz),
            "tracker_noise_mm": list(self.noise_mm),
            "tracker_noise_correlation_s": float(self.tracker_noise_correlation_s),
            "timestamp_jitter_s": float(self.timestamp_jitter_s),
            "max_tilt_deg": float(self.max_tilt_deg),
            "max_yaw_deg": float(self.max_yaw_deg),
            "max_roll_deg": float(self.max_roll_deg),
            "lose_wires_fraction": float(self.lose_wires_fraction),
            "flip_probe": bool(self.flip_probe),
        }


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
    options: NWireSimulationOptions | None = None,
    *,
    seed: int | np.random.Generator | None = 0,
    image_to_probe: ArrayLike | None = None,
    phantom_to_reference: ArrayLike | None = None,
    reference_to_tracker: ArrayLike | None = None,
    **fields: Any,
) -> SimulatedNWire:
    """Simulate the geometry of a tracked freehand N-wire capture.

    Parameters
    ----------
    phantom : PhantomDefinition or an object with ``.definition`` (a built-in phantom)
        The N-wire phantom, Phantom frame, mm.
    options : NWireSimulationOptions or None
        Image, timing, tracker noise and motion (defaults: :class:`NWireSimulationOptions`).
    seed : int, Generator or None
        Randomness (truth chain, motion, noise); same seed, same capture.
    image_to_probe, phantom_to_reference, reference_to_tracker : (4, 4) array-like or None
        Truth chain; drawn at random (:func:`make_truth_chain`) when None. A
        given ImageToProbe fixes the spacing (the lengths of its first two columns).
    **fields
        Fields of :class:`NWireSimulationOptions` that replace those of ``options``.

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
    >>> sim = simulate_nwire_geometry(ph, NWireSimulationOptions(n_frames=20, tracker_noise_mm=0.0),
    ...                               seed=1)
    >>> sim.points_px.shape, bool(sim.all_visible.all())
    ((20, 9, 2), True)
    """
    definition = _as_phantom(phantom)
    opts = with_fields(options, NWireSimulationOptions, fields)
    width, height = opts.size_px
    rng = np.random.default_rng(seed)
    given = (image_to_probe, phantom_to_reference, reference_to_tracker)
    image_to_probe_t, phantom_to_reference_t, reference_to_tracker_t = _truth_chain(
        rng, opts.spacing, *given
    )
    sx, sy = (float(np.linalg.norm(image_to_probe_t[:3, k])) for k in (0, 1))
    # rows of the recorded images in the medium: sy scaled by medium / scanner
    sy_img = sy * opts.speed_of_sound_m_per_s / opts.scanner_speed_of_sound_m_per_s
    acquisition, timestamps = _timing(rng, opts)
    fan, field_origin_mm, field_mm = _fan_field(
        opts.fan_radius_mm, opts.fan_angle_deg, ((width - 1) * sx, (height - 1) * sy_img)
    )
    trajectory = _trajectory(definition, rng, opts, acquisition, field_mm)
    # ImageMm (image in mm, origin at the first pixel centre) -> Probe, rigid
    image_mm_to_probe = image_to_probe_t @ np.diag([1.0 / sx, 1.0 / sy, 1.0, 1.0])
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
    # a late tracker: the pose recorded with timestamp t was measured at t - lag
    probe_meas, reference_meas = _measured_poses(
        rng,
        opts,
        probe_to_tracker_at(timestamps - opts.tracker_lag_s),
        reference_to_tracker_t,
        timestamps,
    )
    dots = _image_points(definition, image_mm_to_phantom, (sx, sy_img), (width, height), fan)
    parameters = opts.parameters(seed)
    if fan is not None:
        parameters["fan_radius_mm"] = fan.radius_mm
        parameters["fan_angle_deg"] = fan.angle_deg
    sim = SimulatedNWire(
        phantom=definition,
        wire_names=definition.wire_names,
        image_size_px=(width, height),
        spacing_mm_per_px=(sx, sy),
        image_to_probe=image_to_probe_t,
        phantom_to_reference=phantom_to_reference_t,
        reference_to_tracker=reference_to_tracker_t,
        tracker_lag_s=float(opts.tracker_lag_s),
        acquisition_times_s=acquisition,
        timestamps_s=timestamps,
        image_to_phantom=image_mm_to_phantom @ np.diag([sx, sy_img, 1.0, 1.0]),
        probe_to_tracker_true=probe_to_tracker_at(acquisition),
        probe_to_tracker=probe_meas,
        reference_to_tracker_measured=reference_meas,
        **dots,
        parameters=parameters,
        speed_of_sound_m_per_s=(
            float(opts.speed_of_sound_m_per_s),
            float(opts.scanner_speed_of_sound_m_per_s),
        ),
        fan=fan,
    )
    logger.debug(
        "simulated %d frames, %d with every wire visible",
        opts.n_frames,
        int(sim.all_visible.sum()),
    )
    return sim


def _truth_chain(
    rng: np.random.Generator,
    spacing: tuple[float, float],
    image_to_probe: ArrayLike | None,
    phantom_to_reference: ArrayLike | None,
    reference_to_tracker: ArrayLike | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The given transforms of the truth chain, the others drawn (always drawn: same stream)."""
    drawn = make_truth_chain(rng, spacing_mm_per_px=spacing)
    return (
        drawn[0]
        if image_to_probe is None
        else as_image_to_probe(image_to_probe, "image_to_probe", unit_normal=True, tolerance=1e-6),
        drawn[1]
        if phantom_to_reference is None
        else as_rigid_transform(phantom_to_reference, "phantom_to_reference"),
        drawn[2]
        if reference_to_tracker is None
        else as_rigid_transform(reference_to_tracker, "reference_to_tracker"),
    )


def _timing(
    rng: np.random.Generator, options: NWireSimulationOptions
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """True acquisition times and recorded (jittered) timestamps, s."""
    n_frames, jitter_s = options.n_frames, options.timestamp_jitter_s
    period_s = 1.0 / options.frame_rate_hz
    t0_s = float(rng.uniform(100.0, 1000.0))
    periods = period_s * rng.uniform(0.98, 1.02, n_frames - 1)
    acquisition = t0_s + np.concatenate([[0.0], np.cumsum(periods)])
    jitter = (
        np.clip(
            rng.normal(0.0, jitter_s, n_frames),
            -0.4 * period_s * 0.98,
            0.4 * period_s * 0.98,
        )
        if jitter_s > 0
        else np.zeros(n_frames)
    )
    return acquisition, acquisition + jitter


def _trajectory(
    definition: PhantomDefinition,
    rng: np.random.Generator,
    options: NWireSimulationOptions,
    acquisition: NDArray[np.float64],
    field_mm: tuple[float, float],
) -> PlaneTrajectory:
    """The freehand motion over the capture (:func:`make_trajectory`)."""
    return make_trajectory(
        definition,
        rng,
        MotionLimits(
            max_tilt_rad=np.deg2rad(options.max_tilt_deg),
            max_yaw_rad=np.deg2rad(options.max_yaw_deg),
            max_roll_rad=np.deg2rad(options.max_roll_deg),
            flip_probe=options.flip_probe,
            lose_wires_fraction=options.lose_wires_fraction,
            border_mm=options.border_mm,
        ),
        t0_s=float(acquisition[0]),
        duration_s=float(acquisition[-1] - acquisition[0]) or 1.0 / options.frame_rate_hz,
        field_mm=field_mm,
    )


def _measured_poses(
    rng: np.random.Generator,
    options: NWireSimulationOptions,
    probe_to_tracker_recorded: NDArray[np.float64],
    reference_to_tracker: NDArray[np.float64],
    timestamps: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """ProbeToTracker and ReferenceToTracker (N, 4, 4) as the tracker reports them."""
    probe_noise_mm, reference_noise_mm = options.noise_mm
    probe = noisy_poses(
        probe_to_tracker_recorded,
        timestamps,
        rng,
        noise_mm=probe_noise_mm,
        correlation_s=options.tracker_noise_correlation_s,
    )
    reference = noisy_poses(
        np.repeat(reference_to_tracker[None], len(timestamps), axis=0),
        timestamps,
        rng,
        noise_mm=reference_noise_mm,
        correlation_s=options.tracker_noise_correlation_s,
    )
    return probe, reference


def _image_points(
    definition: PhantomDefinition,
    image_mm_to_phantom: NDArray[np.float64],
    spacing_mm_per_px: tuple[float, float],
    size_px: tuple[int, int],
    fan: FanGeometry | None,
) -> dict[str, NDArray[Any]]:
    """The exact wire crossings and their image points (fields of :class:`SimulatedNWire`).

    ``spacing_mm_per_px`` is that of the recorded images (in the medium).
    """
    (sx, sy_img), (width, height) = spacing_mm_per_px, size_px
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
    directions = (back - front) / np.linalg.norm(back - front, axis=1, keepdims=True)
    return {
        "points_px": np.where(visible[..., None], points, np.nan),
        "visible": visible,
        "crossings_phantom_mm": crossings,
        "wire_direction_image": np.einsum(
            "nij,wj->nwi", phantom_to_image_mm[:, :3, :3], directions
        ),
    }
