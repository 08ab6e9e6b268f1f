"""Simulated transverse sweeps with known truth.

Two kinds:

- :func:`thesis_configuration` — the seed thesis's three synthetic catheters
  exactly as its appendix B.1 codes them (231 x 447 frames, a disc of radius
  10 px, 223 frames, straight then curved), with :func:`thesis_noise`, the
  corruption of B.1.5 as coded. Used to reproduce the thesis's Table 3.
- :func:`simulate_tracked_sweep` — a tracked freehand sweep over a 3D catheter
  (a 3 mm tube along a smooth centreline in Reference), a probe path, a known
  calibration and tracker lag, rendered as B-mode transverse images (bright
  cross-section with a comet-tail artefact below it, speckle, occasional
  dropouts and distractors); the result is a :class:`TrackedSequence` (write it
  with ``uscal.trackers.io.write_sequence`` as a PLUS capture) and its truth.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal._options import with_fields
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "THESIS_FRAME_SHAPE",
    "THESIS_INSERTION_PX",
    "THESIS_N_FRAMES",
    "THESIS_RADIUS_PX",
    "SimulatedSweep",
    "SweepOptions",
    "SweepTruth",
    "ThesisConfiguration",
    "default_image_to_probe",
    "simulate_tracked_sweep",
    "thesis_configuration",
    "thesis_noise",
]

log = logging.getLogger(__name__)

THESIS_FRAME_SHAPE = (231, 447)
"""(rows v, columns u) of the thesis's synthetic frames (appendix B.1)."""

THESIS_N_FRAMES = 223
THESIS_RADIUS_PX = 10
THESIS_INSERTION_PX = (59.0, 39.0)
"""The insertion point (u, v) = MATLAB's (60, 40) in 0-based pixel coordinates."""


@dataclass(frozen=True, slots=True)
class ThesisConfiguration:
    """One synthetic catheter of the thesis (appendix B.1).

    Attributes
    ----------
    images : (223, 231, 447) ndarray of float
        The clean frames (1 inside the disc, 0 outside), as B.1 builds them.
    centres_px : (223, 2) ndarray of float
        The truth the thesis scores against: ``regionprops`` centroids of the clean
        discs (``MM``), 0-based ``(u, v)``. Where a disc is cut by the image border
        (configuration 3) this is the centroid of what is left, as in the thesis.
    nominal_px : (223, 2) ndarray of float
        The disc centres B.1 places (0-based ``(u, v)``).
    number : int
        1, 2 or 3.
    """

    images: NDArray[np.float64]
    centres_px: NDArray[np.float64]
    nominal_px: NDArray[np.float64]
    number: int


def thesis_configuration(number: int) -> ThesisConfiguration:
    """The thesis's synthetic catheter configuration 1, 2 or 3 (appendix B.1.1-B.1.3).

    Configuration 1: 194 frames at (v, u) = (40, 60), then 29 frames with
    ``v = floor(40 + 1.5^j)``, j = 1, 1.4, 1.8, ...; configuration 2: the same
    curve in u. Configuration 3: 192 frames along the diagonal (40 + c, 60 + c),
    c = 0..191 — its straight part runs to v = 231, the image's last row, so the
    last discs are cut in half by the border (kept as coded; the truth is then
    the centroid of the visible half) — then 31 frames with
    ``v = floor(233 - 1.5^j)``, ``u = floor(253 - jj^1.5)``, jj = 0, 1, ...
    MATLAB's 1-based (v, u) become 0-based (u - 1, v - 1) here.

    Parameters
    ----------
    number : 1, 2 or 3
    """
    if number not in (1, 2, 3):
        raise InputError(f"thesis configuration must be 1, 2 or 3, got {number}")
    nominal = []  # MATLAB (v, u), 1-based
    if number in (1, 2):
        nominal += [(40, 60)] * 194
        j = 1.0
        for _ in range(195, 224):
            off = int(np.floor(40 + 1.5**j)) if number == 1 else int(np.floor(60 + 1.5**j))
            nominal.append((off, 60) if number == 1 else (40, off))
            j += 0.4
    else:
        nominal += [(40 + c, 60 + c) for c in range(192)]
        j, jj = 1.0, 0
        for _ in range(193, 224):
            nominal.append((int(np.floor(233 - 1.5**j)), int(np.floor(253 - jj**1.5))))
            j += 0.4
            jj += 1
    rows, cols = THESIS_FRAME_SHAPE
    r = THESIS_RADIUS_PX
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disc = (xx**2 + yy**2) <= r * r  # strel('disk', r, 0)
    images = np.zeros((len(nominal), rows, cols))
    centres = np.zeros((len(nominal), 2))
    for k, (v1, u1) in enumerate(nominal):
        v0, u0 = v1 - 1, u1 - 1
        img = images[k]
        ys, xs = yy[disc] + v0, xx[disc] + u0
        keep = (ys >= 0) & (ys < rows) & (xs >= 0) & (xs < cols)
        img[ys[keep], xs[keep]] = 1.0
        centres[k] = xs[keep].mean(), ys[keep].mean()
    nominal_px = np.array([(u - 1.0, v - 1.0) for v, u in nominal])
    return ThesisConfiguration(images, centres, nominal_px, number)


def thesis_noise(
    images: ArrayLike, *, seed: int | np.random.Generator | None = 0
) -> NDArray[np.float64]:
    """Corrupt clean frames as the thesis's appendix B.1.5 codes it.

    ``kernelStd = 1.8``, ``kernelRadius = ceil(5 * kernelStd) = 9``, a 19 x 19
    Gaussian kernel whose sigma is ``kernelRadius`` = 9 px (``fspecial``'s third
    argument), zero-padded ``imfilter``; then ``imnoise(J, 'speckle', 0.05)``
    (``J + sqrt(12 * 0.05) * J * (U - 0.5)``, U uniform) and
    ``imnoise(J, 'gaussian', 0.2)`` (mean 0.2, variance 0.01), each clipped to
    [0, 1] as MATLAB's ``imnoise`` does for double images. Threshold the result
    at 0.5 (``Corrupted > thresholdF``) for the thesis's binary frames.

    Parameters
    ----------
    images : (N, H, W) array_like of float in [0, 1]
    seed : randomness

    Returns
    -------
    (N, H, W) ndarray of float in [0, 1]
    """
    rng = np.random.default_rng(seed)
    imgs = np.asarray(images, dtype=np.float64)
    radius = int(np.ceil(5 * 1.8))
    ax = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-(ax**2) / (2.0 * radius**2))
    kernel = np.outer(g, g)
    kernel /= kernel.sum()
    out = np.empty_like(imgs)
    for k in range(len(imgs)):
        j = cv2.filter2D(imgs[k], -1, kernel, borderType=cv2.BORDER_CONSTANT)
        j = np.clip(j + np.sqrt(12 * 0.05) * j * (rng.random(j.shape) - 0.5), 0.0, 1.0)
        j = np.clip(j + 0.2 + np.sqrt(0.01) * rng.standard_normal(j.shape), 0.0, 1.0)
        out[k] = j
    return out


# ---------------------------------------------------------------- tracked 3D sweeps


@dataclass(frozen=True, slots=True)
class SweepTruth:
    """What a simulated tracked sweep was made from.

    Attributes
    ----------
    centreline_mm : (K, 3) ndarray of float, mm
        The catheter's centreline in Reference, densely sampled (0.05 mm).
    points_mm : (N, 3) ndarray of float, mm
        Where the centreline crosses each image plane (Reference).
    centres_px : (N, 2) ndarray of float, px
        The same points in the Image frame ``(u, v)``.
    image_to_probe : (4, 4) ndarray of float
        The calibration used.
    image_to_reference : (N, 4, 4) ndarray of float
        True ImageToReference of every image.
    tracker_lag_s : float
        Lag between the recorded tracker stream and the images (> 0: tracker late).
    image_size : (width, height), px
    dropout_frames, distractor_frames : (D,) ndarray of int
        Frames with the cross-section blanked out / with a distractor blob.
    diameter_mm : float
        The tube's diameter.
    """

    centreline_mm: NDArray[np.float64]
    points_mm: NDArray[np.float64]
    centres_px: NDArray[np.float64]
    image_to_probe: NDArray[np.float64]
    image_to_reference: NDArray[np.float64]
    tracker_lag_s: float
    image_size: tuple[int, int]
    dropout_frames: NDArray[np.intp]
    distractor_frames: NDArray[np.intp]
    diameter_mm: float

    def calibration_dict(self) -> dict:
        """The calibration as a minimal ``uscal.nwire/1`` JSON object (what shape reads)."""
        sx, sy = np.linalg.norm(self.image_to_probe[:3, :2], axis=0)
        return {
            "schema": "uscal.nwire/1",
            "ImageToProbe": self.image_to_probe.tolist(),
            "spacing_mm_per_px": [float(sx), float(sy)],
            "image_size": list(self.image_size),
            "tracker_lag_s": self.tracker_lag_s,
        }


@dataclass(frozen=True, slots=True)
class SimulatedSweep:
    """A simulated tracked sweep (:func:`simulate_tracked_sweep`): the capture and its truth."""

    sequence: TrackedSequence
    truth: SweepTruth


def default_image_to_probe(
    spacing_mm_per_px: float = 0.1, image_size: tuple[int, int] = (480, 400)
) -> NDArray[np.float64]:
    """A plausible ImageToProbe for simulations: image below the probe face, slightly tilted.

    The image's top centre sits 5 mm below the probe origin; the u axis along
    the probe's x, v along -z (into the body), rotated by a few degrees so that
    no axis is exactly aligned.
    """
    rot = Rotation.from_euler("xyz", [90.0 + 1.5, -2.0, 3.0], degrees=True).as_matrix()
    w, _ = image_size
    t = np.eye(4)
    t[:3, 0] = rot[:, 0] * spacing_mm_per_px
    t[:3, 1] = rot[:, 1] * spacing_mm_per_px
    t[:3, 2] = rot[:, 2]
    t[:3, 3] = -rot[:, 0] * spacing_mm_per_px * (w - 1) / 2.0 + np.array([0.0, 0.0, -5.0])
    return t


def _smooth_noise(
    rng: np.random.Generator, n_terms: int = 3, base_hz: float = 0.15
) -> tuple[NDArray, NDArray, NDArray]:
    """A random smooth function of time: a sum of sines (amplitudes, frequencies in Hz,
    phases), the k-th term at about ``k * base_hz`` with amplitude ``1 / k``."""
    k = np.arange(1, n_terms + 1)
    amp = rng.normal(0.0, 1.0, n_terms) / k
    freq = rng.uniform(0.6, 1.4, n_terms) * base_hz * k
    phase = rng.uniform(0, 2 * np.pi, n_terms)
    return amp, freq, phase


def _eval_noise(params: tuple[NDArray, NDArray, NDArray], time_s: NDArray) -> NDArray:
    amp, freq, phase = params
    arg = 2 * np.pi * freq[:, None] * time_s[None, :] + phase[:, None]
    return np.sum(amp[:, None] * np.sin(arg), axis=0)


@dataclass(frozen=True, slots=True)
class SweepOptions:
    """Options of :func:`simulate_tracked_sweep`.

    Attributes
    ----------
    n_frames, image_size, spacing_mm_per_px, frame_rate_hz : sweep and images
        (``image_size`` is (width, height), px; the spacing is isotropic, mm/px).
    diameter_mm : the tube's diameter, mm.
    tracker_lag_s : lag of the recorded tracker stream, s.
    tilt_deg : largest tilt of the image plane from transverse, degrees.
    dropout_rate, distractor_rate : fractions of frames affected.
    speckle : add speckle (False: clean images, for tests of the geometry).
    section_intensity, tail_intensity : grey levels of the cross-section and of the
        comet tail's first band (the tail fades over 6 mm; default 225 and 115: the
        thesis's thresholds of 120-140 separate them).
    """

    n_frames: int = 260
    image_size: tuple[int, int] = (480, 400)
    spacing_mm_per_px: float = 0.1
    diameter_mm: float = 3.0
    frame_rate_hz: float = 25.0
    tracker_lag_s: float = 0.0
    tilt_deg: float = 8.0
    dropout_rate: float = 0.0
    distractor_rate: float = 0.0
    speckle: bool = True
    section_intensity: float = 225.0
    tail_intensity: float = 115.0

    def __post_init__(self) -> None:
        if self.n_frames < 2:
            raise InputError(f"n_frames must be >= 2, got {self.n_frames}")
        if not 0.0 <= self.dropout_rate < 1.0 or not 0.0 <= self.distractor_rate < 1.0:
            raise InputError("dropout_rate and distractor_rate must be in [0, 1)")


@dataclass(frozen=True, slots=True)
class _SweepPath:
    """The image plane's motion along the catheter (see :func:`simulate_tracked_sweep`)."""

    curve: NDArray[np.float64]
    arclength: NDArray[np.float64]
    tangents: NDArray[np.float64]
    margin: float
    speed: tuple[float, float]
    wobble: tuple[tuple[NDArray, NDArray, NDArray], ...]  # tilt a, tilt b, roll, drift u, v
    t0_s: float
    duration_s: float
    size_px: tuple[int, int]
    spacing_mm_per_px: float
    tilt_deg: float

    @classmethod
    def draw(
        cls, rng: np.random.Generator, curve: NDArray[np.float64], options: SweepOptions
    ) -> _SweepPath:
        """A random path along ``curve`` (mm, Reference) for ``options``."""
        arclength = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))]
        total = float(arclength[-1])
        tangents = np.gradient(curve, arclength, axis=0)
        tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
        speed = (float(rng.uniform(1.0, 2.5)), float(rng.uniform(0, 2 * np.pi)))
        tilt_a, tilt_b, roll = (_smooth_noise(rng, base_hz=0.3) for _ in range(3))
        drift_u, drift_v = _smooth_noise(rng, base_hz=0.15), _smooth_noise(rng, base_hz=0.15)
        return cls(
            curve=curve,
            arclength=arclength,
            tangents=tangents,
            margin=min(6.0, 0.1 * total),
            speed=speed,
            wobble=(tilt_a, tilt_b, roll, drift_u, drift_v),
            t0_s=100.0 + float(rng.uniform(0, 10)),
            duration_s=(options.n_frames - 1) / options.frame_rate_hz,
            size_px=(int(options.image_size[0]), int(options.image_size[1])),
            spacing_mm_per_px=float(options.spacing_mm_per_px),
            tilt_deg=options.tilt_deg,
        )

    def _along(self, tau: NDArray) -> tuple[NDArray, NDArray]:
        """Curve point and unit tangent (M, 3) at the path's progress ``tau``."""
        curve, arclength, total = self.curve, self.arclength, float(self.arclength[-1])
        speed_f, speed_phase = self.speed
        # monotonic progress with a varying speed (0.47..1.53 of the mean)
        om = 2 * np.pi * speed_f
        frac = tau + 0.4 * (np.sin(om * tau + speed_phase) - np.sin(speed_phase)
                            - tau * (np.sin(om + speed_phase) - np.sin(speed_phase))) / om
        s = np.clip(self.margin + (total - 2 * self.margin) * frac, 0.0, total)
        c = np.stack([np.interp(s, arclength, curve[:, i]) for i in range(3)], axis=1)
        tg = np.stack([np.interp(s, arclength, self.tangents[:, i]) for i in range(3)], axis=1)
        tg /= np.linalg.norm(tg, axis=1, keepdims=True)
        return c, tg

    def pose(self, times: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """ImageToReference (M, 4, 4), curve point (M, 3), image position (M, 2) at times."""
        tau = (times - self.t0_s) / self.duration_s  # not clipped: the tracker starts earlier
        ts = tau * self.duration_s  # s since the start
        c, tg = self._along(tau)
        tilt_a, tilt_b, roll, drift_u, drift_v = self.wobble
        (w, h), sp = self.size_px, self.spacing_mm_per_px
        down = np.array([0.0, 0.0, -1.0])
        a = down - (tg @ down)[:, None] * tg
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        lat = np.cross(a, tg)
        base = np.stack([lat, a, tg], axis=2)  # columns: u axis, v axis, normal
        k = np.deg2rad(self.tilt_deg) / 1.8
        rotvec = (
            k * _eval_noise(tilt_a, ts)[:, None] * lat
            + k * _eval_noise(tilt_b, ts)[:, None] * a
            + 0.5 * k * _eval_noise(roll, ts)[:, None] * tg
        )
        rot = Rotation.from_rotvec(rotvec).as_matrix() @ base
        uv = np.stack(
            [w / 2.0 + 0.18 * w * np.tanh(_eval_noise(drift_u, ts) / 2),
             0.42 * h + 0.12 * h * np.tanh(_eval_noise(drift_v, ts) / 2)], axis=1
        )
        m = np.tile(np.eye(4), (len(times), 1, 1))
        m[:, :3, 0] = rot[:, :, 0] * sp
        m[:, :3, 1] = rot[:, :, 1] * sp
        m[:, :3, 2] = rot[:, :, 2]
        m[:, :3, 3] = c - uv[:, :1] * m[:, :3, 0] - uv[:, 1:] * m[:, :3, 1]
        return m, c, uv


def simulate_tracked_sweep(
    options: SweepOptions | None = None,
    *,
    centreline_mm: ArrayLike | None = None,
    image_to_probe: ArrayLike | None = None,
    seed: int | np.random.Generator | None = 0,
    **fields: Any,
) -> SimulatedSweep:
    """Simulate a tracked transverse sweep along a 3D catheter, with known truth.

    The catheter is a tube of ``diameter_mm`` around ``centreline_mm`` (default:
    the spline through the thesis's curvy catheter's CMM points). The image
    plane moves along it, roughly transverse (its normal along the tangent,
    tilted by up to ``tilt_deg`` with smooth random wobble and rolling), the
    catheter drifting across the image as a freehand sweep does, at a speed that
    varies. Each image is rendered as B-mode: the tube's cross-section bright
    (anti-aliased, so its centroid is sub-pixel exact), a fainter comet-tail
    artefact with reverberation bands below it (deeper = larger v), Rayleigh
    speckle on a dark background; ``dropout_rate`` of the frames lose the
    cross-section (probe contact lost: runs of 1-3 frames), and ``distractor_rate``
    of the frames show a bright blob as large as the catheter or larger, at least
    10 mm away from it, for 1-4 frames.

    Poses: ``ProbeToReference = ImageToReference @ inv(ImageToProbe)``; the
    capture stores ``ProbeToTracker = ReferenceToTracker @ ProbeToReference``
    sampled at ``t - tracker_lag_s`` (tracker late by the lag) and a constant
    ``ReferenceToTracker``, as PLUS does.

    Parameters
    ----------
    options : SweepOptions or None
        The sweep, the images and their artefacts (defaults: :class:`SweepOptions`).
    centreline_mm : (M, 3) array_like of float, mm, optional
        Points the centreline's spline passes through, in Reference.
    image_to_probe : (4, 4) array_like, optional
        The calibration (default :func:`default_image_to_probe`).
    seed : randomness.
    **fields
        Fields of :class:`SweepOptions` that replace those of ``options``.

    Returns
    -------
    SimulatedSweep
    """
    from uscal.shape.cmm import cmm_curve, thesis_cmm_points

    opts = with_fields(options, SweepOptions, fields)
    rng = np.random.default_rng(seed)
    w, h = (int(opts.image_size[0]), int(opts.image_size[1]))
    sp = float(opts.spacing_mm_per_px)
    pts = thesis_cmm_points("curvy") if centreline_mm is None else np.asarray(centreline_mm, float)
    curve = cmm_curve(pts, step_mm=0.05)
    i2p = default_image_to_probe(sp, (w, h)) if image_to_probe is None else np.asarray(
        image_to_probe, float
    )
    path = _SweepPath.draw(rng, curve, opts)
    times = path.t0_s + np.arange(opts.n_frames) / opts.frame_rate_hz
    image_to_reference, points, centres = path.pose(times)
    recorded, _, _ = path.pose(times - opts.tracker_lag_s)
    dropouts = _events(rng, opts.n_frames, opts.dropout_rate, 1, 3)
    distractors = _events(rng, opts.n_frames, opts.distractor_rate, 1, 4)
    images = _render(rng, opts, curve, (image_to_reference, points, centres), dropouts, distractors)
    truth = SweepTruth(
        centreline_mm=curve,
        points_mm=points,
        centres_px=centres,
        image_to_probe=i2p,
        image_to_reference=image_to_reference,
        tracker_lag_s=float(opts.tracker_lag_s),
        image_size=(w, h),
        dropout_frames=np.flatnonzero(dropouts),
        distractor_frames=np.flatnonzero(distractors),
        diameter_mm=float(opts.diameter_mm),
    )
    sequence = _sequence(times, images, _probe_to_reference(recorded, sp, i2p), sp)
    return SimulatedSweep(sequence, truth)


def _probe_to_reference(
    image_to_reference: NDArray, sp: float, image_to_probe: NDArray
) -> NDArray:
    """``ImageToReference @ inv(ImageToProbe)`` (N, 4, 4), rigid."""
    i2p = image_to_probe
    i2p_rot = i2p[:3, :3] / np.r_[np.linalg.norm(i2p[:3, :2], axis=0), 1.0]
    m = image_to_reference
    out = np.tile(np.eye(4), (len(m), 1, 1))
    r_img = m[:, :3, :3] / np.r_[sp, sp, 1.0]
    rot = r_img @ i2p_rot.T
    out[:, :3, :3] = rot
    out[:, :3, 3] = m[:, :3, 3] - rot @ i2p[:3, 3]
    return out


def _sequence(
    times: NDArray, images: NDArray, probe_to_reference: NDArray, sp: float
) -> TrackedSequence:
    """The capture as PLUS records it: ProbeToTracker and a constant ReferenceToTracker."""
    n_frames = len(times)
    ref_to_tracker = np.eye(4)
    rot = Rotation.from_euler("zyx", [30.0, -20.0, 10.0], degrees=True)
    ref_to_tracker[:3, :3] = rot.as_matrix()
    ref_to_tracker[:3, 3] = [150.0, -80.0, -1200.0]
    return TrackedSequence(
        timestamps_s=times,
        images=images,
        transforms={
            "ProbeToTracker": ref_to_tracker @ probe_to_reference,
            "ReferenceToTracker": np.repeat(ref_to_tracker[None], n_frames, axis=0),
        },
        transform_valid={
            "ProbeToTracker": np.ones(n_frames, bool),
            "ReferenceToTracker": np.ones(n_frames, bool),
        },
        orientation="MF",
        header_fields={"ElementSpacing": f"{sp:g} {sp:g} 1"},
        source="simulated sweep",
    )


def _distractor_blobs(
    rng: np.random.Generator,
    distractors: NDArray[np.bool_],
    centres: NDArray,
    options: SweepOptions,
) -> dict[int, tuple[float, float, float]]:
    """Centre (u, v) and radius of the distractor blob of each frame that shows one, px."""
    w, h = (int(options.image_size[0]), int(options.image_size[1]))
    sp, radius_mm = float(options.spacing_mm_per_px), options.diameter_mm / 2.0
    distractor_at: dict[int, tuple[float, float, float]] = {}
    for k in np.flatnonzero(distractors):
        if k == 0 or not distractors[k - 1]:
            for _ in range(100):
                du, dv = rng.uniform(0.1 * w, 0.9 * w), rng.uniform(0.15 * h, 0.9 * h)
                if np.hypot(du - centres[k, 0], dv - centres[k, 1]) * sp > 10.0 + 2 * radius_mm:
                    break
            size = rng.uniform(1.0, 1.6) * radius_mm / sp
        distractor_at[int(k)] = (du, dv, size)
    return distractor_at


def _render(
    rng: np.random.Generator,
    options: SweepOptions,
    curve: NDArray,
    planes: tuple[NDArray, NDArray, NDArray],
    dropouts: NDArray[np.bool_],
    distractors: NDArray[np.bool_],
) -> NDArray[np.uint8]:
    """The B-mode frames (N, h, w); ``planes`` = ImageToReference, curve point, centre px."""
    from uscal.shape.cmm import _Polylines

    image_to_reference, points, centres = planes
    n_frames, speckle = options.n_frames, options.speckle
    w, h = (int(options.image_size[0]), int(options.image_size[1]))
    radius_mm = options.diameter_mm / 2.0
    images = np.empty((n_frames, h, w), dtype=np.uint8)
    distractor_at = _distractor_blobs(rng, distractors, centres, options)
    vv, uu = np.mgrid[0:h, 0:w]
    for k in range(n_frames):
        img = _background(rng, h, w, speckle)
        if not dropouts[k]:
            near = int(np.argmin(np.linalg.norm(curve - points[k], axis=1)))
            span = int(np.ceil(4.0 * radius_mm / 0.05)) + 2
            local = _Polylines([curve[max(near - span, 0) : near + span + 1]])
            _draw_section(img, image_to_reference[k], centres[k], local, options, rng)
        if k in distractor_at:
            du, dv, size = distractor_at[k]
            blob = np.clip(size - np.hypot(uu - du, (vv - dv) * 0.8) + 0.5, 0.0, 1.0)
            grain = rng.uniform(0.85, 1.0, img.shape) if speckle else 1.0
            img = np.maximum(img, 215.0 * blob * grain)
        images[k] = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return images


def _events(rng: np.random.Generator, n: int, rate: float, shortest: int, longest: int) -> NDArray:
    """Boolean (n,) mask of runs of ``shortest..longest`` frames covering about ``rate`` of n,
    never in the first 3 frames (the tracker's acquisition)."""
    mask = np.zeros(n, bool)
    if rate <= 0:
        return mask
    target = round(rate * n)
    for _ in range(10 * n):
        if mask.sum() >= target:
            break
        length = int(rng.integers(shortest, longest + 1))
        start = int(rng.integers(3, max(n - length, 4)))
        if not mask[max(start - 2, 0) : start + length + 2].any():
            mask[start : start + length] = True
    return mask


def _background(rng: np.random.Generator, h: int, w: int, speckle: bool) -> NDArray[np.float64]:
    """Dark water/gel background with Rayleigh speckle of a grain of about 2 px."""
    if not speckle:
        return np.full((h, w), 12.0)
    field = rng.rayleigh(1.0, (h, w)).astype(np.float32)
    field = cv2.GaussianBlur(field, (0, 0), 0.8)
    return (18.0 * field / 1.25).astype(np.float64)


def _draw_section(
    img: NDArray[np.float64],
    image_to_reference: NDArray[np.float64],
    centre_px: NDArray[np.float64],
    lines: Any,
    options: SweepOptions,
    rng: np.random.Generator,
) -> None:
    """Draw the tube's cross-section (anti-aliased) and its comet tail into ``img``."""
    radius_mm, sp = options.diameter_mm / 2.0, float(options.spacing_mm_per_px)
    speckle, levels = options.speckle, (options.section_intensity, options.tail_intensity)
    h, w = img.shape
    half = int(np.ceil(2.0 * radius_mm / sp)) + 4
    u0, v0 = round(float(centre_px[0])), round(float(centre_px[1]))
    ua, ub = max(u0 - half, 0), min(u0 + half + 1, w)
    va, vb = max(v0 - half, 0), min(v0 + half + 1, h)
    if ua >= ub or va >= vb:
        return
    vv, uu = np.mgrid[va:vb, ua:ub]
    p = (image_to_reference[:3, 0] * uu[..., None] + image_to_reference[:3, 1] * vv[..., None]
         + image_to_reference[:3, 3])
    d, _ = lines.distance(p.reshape(-1, 3))
    cover = np.clip((radius_mm - d.reshape(uu.shape)) / sp + 0.5, 0.0, 1.0)
    grain = rng.uniform(0.9, 1.0, cover.shape) if speckle else 1.0
    patch = img[va:vb, ua:ub]
    np.maximum(patch, levels[0] * cover * grain, out=patch)
    # comet tail: below each column's lowest section pixel, fading with reverberation bands
    cols = np.flatnonzero(cover.max(axis=0) > 0.5)
    if cols.size == 0:
        return
    width = cover.max(axis=0)[cols]
    bottom = va + np.array([np.flatnonzero(cover[:, c] > 0.5).max() for c in cols])
    depth_px = int(np.ceil(6.0 / sp))
    dz = np.arange(1, depth_px + 1)
    bands = (0.55 + 0.45 * np.cos(2 * np.pi * dz * sp / 0.9)) ** 2  # reverberations, 0.9 mm
    profile = levels[1] * np.exp(-dz * sp / 2.5) * bands
    lateral = np.sin(np.pi * (np.arange(cols.size) + 0.5) / cols.size) * width
    for j, c in enumerate(cols):
        rows = bottom[j] + dz
        keep = rows < h
        col = ua + c
        values = profile[keep] * lateral[j]
        if speckle:
            values = values * rng.uniform(0.7, 1.1, values.shape)
        img[rows[keep], col] = np.maximum(img[rows[keep], col], values)
