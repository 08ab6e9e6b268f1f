"""Simulated water-tank recordings with a known tracker-to-video lag.

A probe is moved up and down by hand above the flat bottom of a water tank.
The video stream sees the bottom as a bright line whose depth follows the
probe's height; the tracker stream records ``ProbeToTracker`` and
``ReferenceToTracker``. The two streams are recorded separately (a video-only
and a tracker-only sequence, as PLUS's temporal calibration records them) with
their own clocks: the tracker's timestamps are late by ``tracker_lag_s``.

Lag convention (DESIGN.md): the pose that belongs to an image taken at time
``t`` is the tracker pose interpolated at ``t + tracker_lag_s``. Here, a
tracker sample measured at physical time ``tau`` carries the timestamp
``tau + tracker_lag_s + jitter`` and an image taken at ``t`` carries
``t + jitter``.

Frames: ``Reference`` has the tank bottom as the plane z = 0 (z up);
``Probe`` has x lateral and y along the beam (down), and
``ImageToProbe`` maps pixel (u, v) to ``((u - w/2) s, v s + d0, 0)`` mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal._options import with_fields
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "MOTIONS",
    "LineRecording",
    "LineRecordingOptions",
    "Motion",
    "simulate_line_recording",
]

Motion = Literal["freehand", "periodic", "drift"]
MOTIONS: tuple[str, ...] = ("freehand", "periodic", "drift")


@dataclass(frozen=True, slots=True)
class LineRecording:
    """A simulated water-tank recording and its truth.

    Attributes
    ----------
    video : TrackedSequence
        Video-only sequence (images, image timestamps, no transforms).
    tracker : TrackedSequence
        Tracker-only sequence with ``ProbeToTracker`` and ``ReferenceToTracker``.
    tracker_lag_s : float
        The true lag, s (> 0: tracker timestamps late).
    image_to_probe : (4, 4) ndarray, px -> mm
        The ImageToProbe used to render the images.
    line_v_px : (N,) ndarray of float, px
        True row of the bottom line at the centre column of each image.
    height_mm : (N,) ndarray of float, mm
        True probe height above the bottom at each image's physical time.
    """

    video: TrackedSequence
    tracker: TrackedSequence
    tracker_lag_s: float
    image_to_probe: NDArray[np.float64]
    line_v_px: NDArray[np.float64]
    height_mm: NDArray[np.float64]

    def combined(self) -> TrackedSequence:
        """The same recording as one capture, paired the way a tracker with this lag pairs it.

        Each image gets the tracker pose whose *timestamp* equals its own
        timestamp (interpolated linearly in translation and by slerp in
        rotation), i.e. the pose measured ``tracker_lag_s`` before the image:
        what a PLUS capture with an uncalibrated lag holds.
        """
        from scipy.spatial.transform import Slerp

        t_img = self.video.timestamps_s
        t_trk = self.tracker.timestamps_s
        transforms: dict[str, NDArray[np.float64]] = {}
        valid: dict[str, NDArray[np.bool_]] = {}
        inside = (t_img >= t_trk[0]) & (t_img <= t_trk[-1])
        tq = np.clip(t_img, t_trk[0], t_trk[-1])
        for name, stack in self.tracker.transforms.items():
            ok = self.tracker.transform_valid[name]
            tv = t_trk[ok]
            out = np.tile(np.eye(4), (len(t_img), 1, 1))
            slerp = Slerp(tv, Rotation.from_matrix(stack[ok, :3, :3]))
            tq_ok = np.clip(tq, tv[0], tv[-1])
            out[:, :3, :3] = slerp(tq_ok).as_matrix()
            for k in range(3):
                out[:, k, 3] = np.interp(tq_ok, tv, stack[ok, k, 3])
            transforms[name] = out
            valid[name] = inside.copy()
        return TrackedSequence(
            timestamps_s=t_img.copy(),
            images=self.video.images,
            image_valid=self.video.image_valid,
            transforms=transforms,
            transform_valid=valid,
            orientation="MF",
            source="simulated combined capture",
        )


def _height_profile(
    t_s: NDArray[np.float64],
    *,
    motion: str,
    amplitude_mm: float,
    period_s: float,
    duration_s: float,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Extremum times and heights of the motion (for freehand), evaluated later."""
    if motion == "periodic":
        return np.array([]), np.array([])
    if motion == "drift":
        return np.array([0.0, duration_s]), np.array([-amplitude_mm, amplitude_mm])
    # freehand: alternating extremes, half periods and amplitudes varying by hand
    times = [-1.0]
    values = [-amplitude_mm * rng.uniform(0.7, 1.0)]
    sign = 1.0
    while times[-1] < duration_s + 2.0:
        times.append(times[-1] + 0.5 * period_s * rng.uniform(0.6, 1.4))
        values.append(sign * amplitude_mm * rng.uniform(0.55, 1.0))
        sign = -sign
    return np.asarray(times), np.asarray(values)


def _evaluate_height(
    t_s: NDArray[np.float64],
    knots: tuple[NDArray[np.float64], NDArray[np.float64]],
    *,
    motion: str,
    amplitude_mm: float,
    period_s: float,
    phase_rad: float,
) -> NDArray[np.float64]:
    """Height offset (mm) at physical times ``t_s``."""
    if motion == "periodic":
        return amplitude_mm * np.sin(2.0 * np.pi * t_s / period_s + phase_rad)
    kt, kv = knots
    if motion == "drift":
        return np.interp(t_s, kt, kv)
    # cosine easing between extremes: zero velocity at each reversal, C1 in between
    j = np.clip(np.searchsorted(kt, t_s) - 1, 0, len(kt) - 2)
    s = (t_s - kt[j]) / (kt[j + 1] - kt[j])
    w = 0.5 - 0.5 * np.cos(np.pi * np.clip(s, 0.0, 1.0))
    return kv[j] + w * (kv[j + 1] - kv[j])


@dataclass(frozen=True, slots=True)
class LineRecordingOptions:
    """Options of :func:`simulate_line_recording`.

    Attributes
    ----------
    tracker_lag_s : true lag, s (> 0: tracker timestamps late).
    duration_s : length of the video stream, s; the tracker stream covers it
        with 1 s more on each side.
    video_rate_hz, tracker_rate_hz : nominal frame rates, Hz.
    motion : ``"freehand"`` (up and down with varying half periods and
        amplitudes, reversals at zero velocity), ``"periodic"`` (a pure sine:
        its false minima at multiples of the period make the lag ambiguous) or
        ``"drift"`` (one monotone ramp: no reversal).
    amplitude_mm : half swing of the height, mm.
    period_s : (mean) period of the up-and-down motion, s.
    mean_height_mm : mean distance from the transducer face to the bottom, mm.
    tilt_deg : amplitude of a slow hand wobble of the probe, degrees.
    image_size : ``(width, height)`` in px.
    spacing_mm_per_px : isotropic pixel spacing, mm/px.
    line_noise : sd of the additive speckle-like image noise, grey levels
        (the line peaks at about 200 over a background of 30).
    tracker_noise_mm : sd of the tracker's position noise, mm.
    jitter_s : sd of the timestamp jitter of both streams, s (clipped to +-40 % of
        a frame period).
    dropout_fraction : fraction of tracker samples flagged INVALID.
    """

    tracker_lag_s: float
    duration_s: float = 20.0
    video_rate_hz: float = 15.0
    tracker_rate_hz: float = 50.0
    motion: Motion = "freehand"
    amplitude_mm: float = 12.0
    period_s: float = 2.0
    mean_height_mm: float = 30.0
    tilt_deg: float = 3.0
    image_size: tuple[int, int] = (96, 80)
    spacing_mm_per_px: float = 0.6
    line_noise: float = 25.0
    tracker_noise_mm: float = 0.1
    jitter_s: float = 0.001
    dropout_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise InputError(f"motion must be one of {', '.join(MOTIONS)}; got {self.motion!r}")


FACE_MM = 2.0
"""Transducer face to the first pixel row, mm."""


@dataclass(frozen=True, slots=True)
class _HandMotion:
    """The probe's motion over the tank bottom (drawn once; evaluated at any time)."""

    options: LineRecordingOptions
    phase_rad: float
    knots: tuple[NDArray[np.float64], NDArray[np.float64]]
    wobble_hz: NDArray[np.float64]
    wobble_rad: NDArray[np.float64]
    lateral_mm: NDArray[np.float64]

    @classmethod
    def draw(cls, rng: np.random.Generator, options: LineRecordingOptions) -> _HandMotion:
        """A random motion for ``options``."""
        phase = float(rng.uniform(0.0, 2.0 * np.pi))
        knots = _height_profile(
            np.array([]),
            motion=options.motion,
            amplitude_mm=options.amplitude_mm,
            period_s=options.period_s,
            duration_s=options.duration_s,
            rng=rng,
        )
        wobble_f = rng.uniform(0.05, 0.15, size=2)
        wobble_p = rng.uniform(0.0, 2.0 * np.pi, size=2)
        lateral = rng.normal(0.0, 1.0, size=2)
        return cls(options, phase, knots, wobble_f, wobble_p, lateral)

    def probe_to_reference(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """ProbeToReference (N, 4, 4) at physical times ``t``, s."""
        opts = self.options
        base_rot = Rotation.from_euler("x", -90.0, degrees=True)  # probe y (beam) down (-z)
        height = opts.mean_height_mm + _evaluate_height(
            t,
            self.knots,
            motion=opts.motion,
            amplitude_mm=opts.amplitude_mm,
            period_s=opts.period_s,
            phase_rad=self.phase_rad,
        )
        tilt = np.deg2rad(opts.tilt_deg) * np.sin(
            2 * np.pi * self.wobble_hz[None, :] * t[:, None] + self.wobble_rad
        )
        rot = Rotation.from_rotvec(np.column_stack([tilt[:, 0], tilt[:, 1], np.zeros_like(t)]))
        out = np.tile(np.eye(4), (len(t), 1, 1))
        out[:, :3, :3] = (rot * base_rot).as_matrix()
        out[:, 0, 3] = self.lateral_mm[0] + 0.5 * np.sin(0.3 * t)
        out[:, 1, 3] = self.lateral_mm[1]
        out[:, 2, 3] = height
        return out


def simulate_line_recording(
    options: LineRecordingOptions | None = None,
    *,
    seed: int | np.random.Generator | None = 0,
    **fields: Any,
) -> LineRecording:
    """Simulate a video-only and a tracker-only water-tank recording with a known lag.

    Parameters
    ----------
    options : LineRecordingOptions or None
        The recording (its ``tracker_lag_s`` has no default: give the options
        or ``tracker_lag_s=``).
    seed : seed or generator.
    **fields
        Fields of :class:`LineRecordingOptions` that replace those of ``options``.

    Returns
    -------
    LineRecording
    """
    opts = with_fields(options, LineRecordingOptions, fields)
    rng = np.random.default_rng(seed)
    w, _ = opts.image_size
    s = opts.spacing_mm_per_px
    image_to_probe = np.array(
        [[s, 0.0, 0.0, -0.5 * w * s], [0.0, s, 0.0, FACE_MM], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]]
    )
    motion = _HandMotion.draw(rng, opts)
    video, v_line, height_mm = _video(rng, opts, motion)
    return LineRecording(
        video=video,
        tracker=_tracker(rng, opts, motion),
        tracker_lag_s=float(opts.tracker_lag_s),
        image_to_probe=image_to_probe,
        line_v_px=v_line[:, w // 2].copy(),
        height_mm=height_mm,
    )


def _video(
    rng: np.random.Generator, opts: LineRecordingOptions, motion: _HandMotion
) -> tuple[TrackedSequence, NDArray[np.float64], NDArray[np.float64]]:
    """The video stream, the line's row per frame and column (N, w), and the height (N,) mm."""
    w, h = opts.image_size
    s, face_mm, video_rate_hz = opts.spacing_mm_per_px, FACE_MM, opts.video_rate_hz
    # video stream: physical times, recorded timestamps
    n_video = round(opts.duration_s * video_rate_hz)
    t_video = np.arange(n_video) / video_rate_hz
    # jitter clipped to +-40 % of a frame period, so that timestamps stay increasing
    ts_video = t_video + np.clip(
        rng.normal(0.0, opts.jitter_s, n_video), -0.4 / video_rate_hz, 0.4 / video_rate_hz
    )
    poses_v = motion.probe_to_reference(t_video)
    # line of the bottom (z = 0) in each image: solve z(u, v) = 0 per column
    u = np.arange(w, dtype=np.float64)
    x_probe = (u - 0.5 * w) * s
    r = poses_v[:, :3, :3]
    p = poses_v[:, :3, 3]
    # z = p_z + r20 x + r21 (v s + face)  = 0
    v_line = -(p[:, 2:3] + r[:, 2, 0:1] * x_probe[None, :] + r[:, 2, 1:2] * face_mm) / (
        r[:, 2, 1:2] * s
    )
    rows = np.arange(h, dtype=np.float64)
    width_px = 1.2
    profile = np.exp(-0.5 * ((rows[None, :, None] - v_line[:, None, :]) / width_px) ** 2)
    reverb = np.exp(-0.5 * ((rows[None, :, None] - 2.0 * v_line[:, None, :]) / width_px) ** 2)
    below = rows[None, :, None] > v_line[:, None, :] + 2.0 * width_px
    img = 30.0 + 170.0 * profile + 50.0 * reverb - 15.0 * below
    img = img + rng.normal(0.0, opts.line_noise, img.shape)
    images = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    video = TrackedSequence(
        timestamps_s=ts_video,
        images=images,
        image_valid=np.ones(n_video, dtype=bool),
        source="simulated water-tank video",
    )

    return video, v_line, p[:, 2].copy()


def _tracker(
    rng: np.random.Generator, opts: LineRecordingOptions, motion: _HandMotion
) -> TrackedSequence:
    """The tracker stream: 1 s more than the video on each side, late by the lag."""
    tracker_rate_hz = opts.tracker_rate_hz
    reference_to_tracker = np.eye(4)
    reference_to_tracker[:3, :3] = Rotation.from_euler(
        "zyx", [30.0, -20.0, 10.0], degrees=True
    ).as_matrix()
    reference_to_tracker[:3, 3] = [120.0, -40.0, -900.0]
    t0, t1 = -1.0, opts.duration_s + 1.0
    n_trk = round((t1 - t0) * tracker_rate_hz)
    tau = t0 + np.arange(n_trk) / tracker_rate_hz
    ts_trk = tau + opts.tracker_lag_s + np.clip(
        rng.normal(0.0, opts.jitter_s, n_trk), -0.4 / tracker_rate_hz, 0.4 / tracker_rate_hz
    )
    probe_ref = motion.probe_to_reference(tau)
    probe_ref[:, :3, 3] += rng.normal(0.0, opts.tracker_noise_mm, (n_trk, 3))
    probe_to_tracker = reference_to_tracker[None] @ probe_ref
    ref_stack = np.repeat(reference_to_tracker[None], n_trk, axis=0)
    valid = rng.random(n_trk) >= opts.dropout_fraction
    return TrackedSequence(
        timestamps_s=ts_trk,
        images=None,
        transforms={"ProbeToTracker": probe_to_tracker, "ReferenceToTracker": ref_stack},
        transform_valid={"ProbeToTracker": valid, "ReferenceToTracker": np.ones(n_trk, bool)},
        source="simulated tracker",
    )
