"""Simulated tracked-stylus recordings with known truth: pivoting, landmark touches.

Two recordings, both tracker-only :class:`~uscal.trackers.sequence.TrackedSequence`
objects with ``StylusToTracker`` and ``ReferenceToTracker`` per frame, as a
PLUS tracker buffer holds them:

- :func:`simulate_pivot_recording`: the tip rests in one divot while the shaft
  swings in a Lissajous cone (two tilt axes at different frequencies) with a
  slow spin about the shaft; optional gross outliers (tracker glitches).
- :func:`simulate_landmark_recording`: the stylus visits phantom landmarks in
  a given order; at each it dwells (tip still, shaft swinging, as PLUS's
  landmark detector expects) and moves to the next one along a lifted path.
  One touch can be put into the wrong divot (an offset from the landmark).

Scene: the tracker looks along its -z axis; the reference marker sits about
1.2 m in front of it and the phantom beside the reference. The shaft points
roughly towards the tracker (+z of Tracker).

Noise model (per tool, per frame, independent): the marker's translation gets
isotropic Gaussian noise of ``position_noise_mm`` per axis, and its rotation a
Gaussian rotation vector of ``rotation_noise_deg`` per axis about the marker
origin (default ``position_noise_mm / 250 mm`` rad: the orientation error moves
a point 250 mm from the marker origin as much as the position error does).
The reference marker is noisy too. Each touch's resting point differs from the
landmark by ``divot_error_mm`` per axis (divot and ball-tip tolerance: the FLE).

Divot model (optional, :class:`DivotWander`): a divot is a cone, and a tip
that slides or rolls in it while the shaft swings does not pivot about one
point. The tip leaves the cone's apex along the wall, by a random,
time-correlated amount (an Ornstein-Uhlenbeck process) and, optionally, by a
part that follows the shaft's tilt. A tilt-following slide is what a pivot fit
cannot tell from a different tip: the stylus then turns about a point off the
tip, and the fitted tip moves along the shaft by about ``coupling x
wall_rms / rms tilt``. ``lean_deg`` tilts the axis the shaft swings about
(the divot's axis) differently at each landmark, as when a user reaches the
divots of a phantom from different sides; only then does an error of the tip
change the touched points' geometry instead of shifting them all alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal._options import with_fields
from uscal.phantoms.model import PhantomDefinition
from uscal.simulate._divot import DivotWander, wander_mm
from uscal.trackers.sequence import TrackedSequence

__all__ = [
    "DEFAULT_TIP_MM",
    "DivotWander",
    "LandmarkOptions",
    "PivotOptions",
    "StylusRecording",
    "simulate_landmark_recording",
    "simulate_pivot_recording",
]

DEFAULT_TIP_MM = np.array([-3.2, 7.5, 187.0])
"""Default simulated tip offset in the Stylus marker frame, mm (a 19 cm stylus)."""

_UP = np.array([0.0, 0.0, 1.0])  # towards the tracker, Tracker frame


@dataclass(frozen=True, slots=True)
class StylusRecording:
    """A simulated stylus recording and its truth.

    Attributes
    ----------
    sequence : TrackedSequence
        ``StylusToTracker`` and ``ReferenceToTracker`` per frame (noisy), tracker-only.
    tip_mm : (3,) ndarray of float, mm
        True tip in the ``Stylus`` frame.
    reference_to_tracker : (4, 4) ndarray of float
        True (noise-free) ReferenceToTracker.
    phantom_to_reference : (4, 4) ndarray of float or None
        True PhantomToReference (landmark recordings).
    touch_points_mm : (K, 3) ndarray of float, mm
        True resting point of the tip at each touch, ``Reference`` frame.
    touch_names : tuple of str
        Landmark touched at each touch (``""`` for a pivot recording).
    touch_frames : (K, 2) ndarray of int
        First and one-past-last frame of each dwell.
    wrong_touch : int or None
        Index of the touch put into the wrong divot.
    outlier_frames : (N,) ndarray of bool
        Frames with an injected gross tracker error.
    """

    sequence: TrackedSequence
    tip_mm: NDArray[np.float64]
    reference_to_tracker: NDArray[np.float64]
    phantom_to_reference: NDArray[np.float64] | None
    touch_points_mm: NDArray[np.float64]
    touch_names: tuple[str, ...]
    touch_frames: NDArray[np.intp]
    wrong_touch: int | None
    outlier_frames: NDArray[np.bool_]

    @property
    def stylus_to_reference(self) -> NDArray[np.float64]:
        """(N, 4, 4) StylusToReference = inv(ReferenceToTracker) @ StylusToTracker (noisy)."""
        ref = self.sequence.transforms["ReferenceToTracker"]
        sty = self.sequence.transforms["StylusToTracker"]
        return np.linalg.solve(ref, sty)

    def truth_dict(self) -> dict[str, Any]:
        """Plain-Python truth for a JSON file (schema ``uscal.stylus_truth/1``)."""
        return {
            "schema": "uscal.stylus_truth/1",
            "tip_mm": self.tip_mm.tolist(),
            "StylusTipToStylus_translation_mm": self.tip_mm.tolist(),
            "ReferenceToTracker": self.reference_to_tracker.tolist(),
            "PhantomToReference": (
                None if self.phantom_to_reference is None else self.phantom_to_reference.tolist()
            ),
            "touches": [
                {
                    "landmark": name,
                    "point_reference_mm": point.tolist(),
                    "frames": [int(a), int(b)],
                    "wrong_divot": i == self.wrong_touch,
                }
                for i, (name, point, (a, b)) in enumerate(
                    zip(self.touch_names, self.touch_points_mm, self.touch_frames)
                )
            ],
            "outlier_frames": np.flatnonzero(self.outlier_frames).tolist(),
        }


def _rigid(rotation: NDArray[np.float64], translation: ArrayLike) -> NDArray[np.float64]:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def _base_rotation(tip_mm: NDArray[np.float64], spin_rad: float) -> NDArray[np.float64]:
    """A rotation R0 (marker -> tracker) with R0 tip = -|tip| up (shaft pointing up)."""
    direction = tip_mm / np.linalg.norm(tip_mm)
    align, _ = Rotation.align_vectors([-_UP], [direction])
    return (Rotation.from_rotvec(spin_rad * _UP) * align).as_matrix()


def _marker_poses(
    tip_points: NDArray[np.float64],
    tilt_rad: NDArray[np.float64],
    spin_rad: NDArray[np.float64],
    base: NDArray[np.float64],
    tip_mm: NDArray[np.float64],
    lean: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """StylusToTracker for tip positions (N, 3), tilts (N, 2) about Tracker x/y, spins (N,).

    ``lean`` (N, 3, 3), optional: a rotation applied after the tilt and spin
    (the axis the shaft swings about is ``lean @ up``).
    """
    tilt = Rotation.from_rotvec(np.c_[tilt_rad, np.zeros(len(tilt_rad))])
    shaft = tilt.apply(_UP)
    spin = Rotation.from_rotvec(shaft * spin_rad[:, None])
    rot = (spin * tilt).as_matrix() @ base
    if lean is not None:
        rot = lean @ rot
    poses = np.tile(np.eye(4), (len(tip_points), 1, 1))
    poses[:, :3, :3] = rot
    poses[:, :3, 3] = tip_points - rot @ tip_mm
    return poses


def _lean_axes(count: int, lean_deg: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """Rotation vectors (count, 3) tilting ``up`` by ``lean_deg`` towards random azimuths."""
    azimuth = rng.uniform(0.0, 2.0 * np.pi, count)
    # about the horizontal axis perpendicular to the azimuth
    axes = np.c_[-np.sin(azimuth), np.cos(azimuth), np.zeros(count)]
    return np.radians(lean_deg) * axes


def _add_noise(
    poses: NDArray[np.float64], position_mm: float, rotation_deg: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    n = len(poses)
    out = poses.copy()
    if rotation_deg > 0:
        dr = Rotation.from_rotvec(rng.normal(0.0, np.radians(rotation_deg), (n, 3))).as_matrix()
        out[:, :3, :3] = dr @ poses[:, :3, :3]
    if position_mm > 0:
        out[:, :3, 3] += rng.normal(0.0, position_mm, (n, 3))
    return out


def _scene(rng: np.random.Generator) -> NDArray[np.float64]:
    """A ReferenceToTracker about 1.2 m in front of the tracker, generic rotation."""
    rot = Rotation.random(random_state=rng).as_matrix()
    return _rigid(rot, [rng.uniform(-100, 100), rng.uniform(-100, 100), -1200.0])


def _sequence(
    stylus_to_tracker: NDArray[np.float64],
    reference_to_tracker: NDArray[np.float64],
    rate_hz: float,
    rotation_defect: float,
    rng: np.random.Generator,
) -> TrackedSequence:
    """The tracker-only sequence; rotation defects (if any) drawn from a child of ``rng``."""
    n = len(stylus_to_tracker)
    if rotation_defect > 0:
        from uscal.simulate.nwire import with_rotation_defects

        child = rng.spawn(1)[0]
        stylus_to_tracker = with_rotation_defects(stylus_to_tracker, rotation_defect, child)
        reference_to_tracker = with_rotation_defects(reference_to_tracker, rotation_defect, child)
    return TrackedSequence(
        timestamps_s=np.arange(n) / rate_hz,
        images=None,
        transforms={
            "StylusToTracker": stylus_to_tracker,
            "ReferenceToTracker": reference_to_tracker,
        },
        transform_valid={
            "StylusToTracker": np.ones(n, dtype=bool),
            "ReferenceToTracker": np.ones(n, dtype=bool),
        },
        source="simulated",
    )


def _inject_outliers(
    poses: NDArray[np.float64], fraction: float, rng: np.random.Generator
) -> NDArray[np.bool_]:
    n = len(poses)
    mask = np.zeros(n, dtype=bool)
    count = round(fraction * n)
    if count:
        idx = rng.choice(n, count, replace=False)
        mask[idx] = True
        direction = rng.normal(size=(count, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        poses[idx, :3, 3] += direction * rng.uniform(5.0, 20.0, (count, 1))
    return mask


def _check_noise(position_noise_mm: float, rotation_noise_deg: float | None) -> float:
    if position_noise_mm < 0:
        raise InputError(f"position_noise_mm must be >= 0, got {position_noise_mm}")
    rot = (
        np.degrees(position_noise_mm / 250.0) if rotation_noise_deg is None else rotation_noise_deg
    )
    if rot < 0:
        raise InputError(f"rotation_noise_deg must be >= 0, got {rot}")
    return float(rot)


def _swing(
    t_s: NDArray[np.float64], swing_deg: float, phase: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lissajous tilts (N, 2), rad, inside a cone of full opening ``swing_deg``, and a spin.

    Each axis tilts by ``swing / (2 sqrt 2)`` at most, so ``|tilt| <= swing / 2``
    and no two shaft directions are more than ``swing_deg`` apart.
    """
    amp = np.radians(swing_deg) / (2.0 * np.sqrt(2.0))
    tilt = np.c_[
        amp * np.sin(2 * np.pi * 0.31 * t_s + phase),
        amp * np.sin(2 * np.pi * 0.47 * t_s + 2.0 * phase + 0.9),
    ]
    spin = np.radians(10.0) * np.sin(2 * np.pi * 0.11 * t_s + phase)
    return tilt, spin


@dataclass(frozen=True, slots=True)
class PivotOptions:
    """Options of :func:`simulate_pivot_recording`.

    Attributes
    ----------
    tip_mm : (3,) array_like of float, mm
        True tip in the ``Stylus`` frame.
    swing_deg : float, degrees
        Full opening of the cone the shaft swings in: no two shaft directions
        are further apart (a Lissajous figure inside the cone, so the measured
        shaft range is a little smaller).
    duration_s, rate_hz : float
        Length of the recording and tracker rate.
    position_noise_mm, rotation_noise_deg : float
        Tracker noise per tool (see the module notes).
    outlier_fraction : float
        Fraction of frames whose stylus position gets a 5-20 mm glitch.
    wander : DivotWander, optional
        The tip slides in the (conical) divot instead of resting at its apex;
        the divot's axis is the swing's axis. Default: a fixed pivot.
    rotation_defect : float
        Write the tracker matrices of both tools orthonormal only to about
        this much, as real trackers do (e.g. 5e-4;
        :func:`uscal.simulate.nwire.with_rotation_defects`); the poses they
        stand for are unchanged. Default 0: exact.
    """

    tip_mm: ArrayLike = tuple(DEFAULT_TIP_MM.tolist())
    swing_deg: float = 40.0
    duration_s: float = 20.0
    rate_hz: float = 20.0
    position_noise_mm: float = 0.2
    rotation_noise_deg: float | None = None
    outlier_fraction: float = 0.0
    wander: DivotWander | None = None
    rotation_defect: float = 0.0


def simulate_pivot_recording(
    options: PivotOptions | None = None,
    *,
    seed: int | np.random.Generator | None = 0,
    **fields: Any,
) -> StylusRecording:
    """A stylus pivoting about a divot fixed to the reference, with tracker noise.

    Parameters
    ----------
    options : PivotOptions or None
        Tip, swing, timing, noise (defaults: :class:`PivotOptions`).
    seed : int or Generator
        Randomness (scene, phases, noise; the wander and the rotation defects
        draw from child generators, so the rest of the recording is the same
        with and without them).

    **fields
        Fields of :class:`PivotOptions` that replace those of ``options``.

    Returns
    -------
    StylusRecording
        One touch (the pivot point: the divot's apex, ``Reference`` frame) spanning all frames.
    """
    opts = with_fields(options, PivotOptions, fields)
    tip_mm, swing_deg, duration_s = opts.tip_mm, opts.swing_deg, opts.duration_s
    rate_hz, position_noise_mm, outlier_fraction = (
        opts.rate_hz,
        opts.position_noise_mm,
        opts.outlier_fraction,
    )
    wander = opts.wander
    rng = np.random.default_rng(seed)
    tip = np.asarray(tip_mm, dtype=np.float64)
    if tip.shape != (3,) or np.linalg.norm(tip) < 1.0:
        raise InputError("tip_mm must be a (3,) vector at least 1 mm long")
    if not 0 <= outlier_fraction < 0.5:
        raise InputError(f"outlier_fraction must be in [0, 0.5), got {outlier_fraction}")
    rot_noise = _check_noise(position_noise_mm, opts.rotation_noise_deg)
    n = round(duration_s * rate_hz)
    if n < 2:
        raise InputError("duration_s * rate_hz must give at least 2 frames")
    reference_to_tracker = _scene(rng)
    pivot_ref = np.array([rng.uniform(80, 160), rng.uniform(-60, 60), rng.uniform(-40, 40)])
    pivot_tracker = reference_to_tracker[:3, :3] @ pivot_ref + reference_to_tracker[:3, 3]
    t_s = np.arange(n) / rate_hz
    tilt, spin = _swing(t_s, swing_deg, rng.uniform(0, 2 * np.pi))
    base = _base_rotation(tip, rng.uniform(0, 2 * np.pi))
    stylus = _marker_poses(np.tile(pivot_tracker, (n, 1)), tilt, spin, base, tip)
    if wander is not None:
        shafts = -stylus[:, :3, :3] @ (tip / np.linalg.norm(tip))
        stylus[:, :3, 3] += wander_mm(
            shafts, _UP, np.ones(n), 1.0 / rate_hz, wander, rng.spawn(1)[0]
        )
    stylus = _add_noise(stylus, position_noise_mm, rot_noise, rng)
    outliers = _inject_outliers(stylus, outlier_fraction, rng)
    reference = _add_noise(
        np.tile(reference_to_tracker, (n, 1, 1)), position_noise_mm, rot_noise, rng
    )
    return StylusRecording(
        sequence=_sequence(stylus, reference, rate_hz, opts.rotation_defect, rng),
        tip_mm=tip.copy(),
        reference_to_tracker=reference_to_tracker,
        phantom_to_reference=None,
        touch_points_mm=pivot_ref[None],
        touch_names=("",),
        touch_frames=np.array([[0, n]], dtype=np.intp),
        wrong_touch=None,
        outlier_frames=outliers,
    )


def _touch_order(
    names: list[str], order: Sequence[int | str] | None, rng: np.random.Generator
) -> list[int]:
    """Landmark indices in touching order (all, shuffled, when ``order`` is None)."""
    if not names:
        raise InputError("the phantom has no landmarks")
    if order is None:
        return [int(i) for i in rng.permutation(len(names))]
    indices = []
    for item in order:
        if isinstance(item, str):
            if item not in names:
                raise InputError(f"unknown landmark {item!r}; the phantom has {', '.join(names)}")
            indices.append(names.index(item))
        else:
            if not 0 <= int(item) < len(names):
                raise InputError(f"landmark index {item} out of range 0..{len(names) - 1}")
            indices.append(int(item))
    return indices


def _touch_motion(
    touch_tracker: NDArray[np.float64],
    leans: Rotation | None,
    dwell_s: float,
    transit_s: float,
    swing_deg: float,
    rate_hz: float,
    rng: np.random.Generator,
) -> tuple[list, list, list, list, list, list]:
    """Tip path, tilts, spins, dwell frames, lean rotation vectors and envelopes of a session.

    Per touch: a transit (lift, move, lower) then a dwell (tip still, shaft
    swinging with a smooth envelope); the lean turns smoothly during the transit.
    """
    n_dwell = round(dwell_s * rate_hz)
    n_transit = round(transit_s * rate_hz)
    tips, tilts, spins, frames, lean_rv, envelopes = [], [], [], [], [], []
    start = touch_tracker[0] + 60.0 * _UP + rng.normal(0, 20, 3)
    previous = start
    count = 0
    for k, target in enumerate(touch_tracker):
        # transit: lift, move, lower (tip height follows a sine bump)
        s = (np.arange(n_transit) + 1) / n_transit
        ease = _smoothstep(s)[:, None]
        path = previous + ease * (target - previous) + (40.0 * np.sin(np.pi * s))[:, None] * _UP
        tips.append(path)
        tilts.append(np.zeros((n_transit, 2)))
        spins.append(np.zeros(n_transit))
        count += n_transit
        if leans is not None:  # turn the shaft from the last divot's axis to this one's
            step = (leans[max(k - 1, 0)].inv() * leans[k]).as_rotvec()
            lean_rv.append(
                (leans[max(k - 1, 0)] * Rotation.from_rotvec(ease * step)).as_rotvec()
            )
        # dwell: tip still, shaft swings with a smooth envelope
        t_s = np.arange(n_dwell) / rate_hz
        tilt, spin = _swing(t_s, swing_deg, rng.uniform(0, 2 * np.pi))
        envelope = _smoothstep(np.minimum(t_s, dwell_s - t_s) / 0.4)[:, None]
        tips.append(np.tile(target, (n_dwell, 1)))
        tilts.append(tilt * envelope)
        spins.append(spin * envelope[:, 0])
        envelopes.append(envelope[:, 0])
        if leans is not None:
            lean_rv.append(np.tile(leans[k].as_rotvec(), (n_dwell, 1)))
        frames.append((count, count + n_dwell))
        count += n_dwell
        previous = target
    return tips, tilts, spins, frames, lean_rv, envelopes


def _smoothstep(x: NDArray[np.float64]) -> NDArray[np.float64]:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True, slots=True)
class LandmarkOptions:
    """Options of :func:`simulate_landmark_recording`.

    Attributes
    ----------
    order : sequence of int or str, optional
        Landmarks to touch, by index or name, in touching order (a subset is
        fine). Default: all landmarks in a random order.
    tip_mm : (3,) array_like of float, mm
        True tip in the ``Stylus`` frame.
    dwell_s, transit_s : float, s
        Time resting in each divot (while swinging) and moving between divots.
    swing_deg : float, degrees
        Full opening of the shaft's swing cone during a dwell.
    rate_hz, position_noise_mm, rotation_noise_deg : as :func:`simulate_pivot_recording`.
    divot_error_mm : float, mm
        Per-axis sd of the resting point about the landmark (fiducial localisation error).
    wrong_touch : int, optional
        Index (in touching order) of a touch put into the wrong divot,
        ``wrong_offset_mm`` from the landmark in a random direction.
    lean_deg : float, degrees
        Each divot's axis (the direction the shaft swings about) leans this
        far from the tracker's line of sight, towards a random azimuth (0: the
        same at every landmark), as when the divots of a phantom's two end
        faces are reached from different sides; the shaft turns smoothly
        between divots.
    wander : DivotWander, optional
        The tip slides along the divot's wall while swinging (default: it
        rests at the apex, the touched point).
    rotation_defect : float
        As :func:`simulate_pivot_recording`.
    """

    order: Sequence[int | str] | None = None
    tip_mm: ArrayLike = tuple(DEFAULT_TIP_MM.tolist())
    dwell_s: float = 4.0
    transit_s: float = 2.0
    swing_deg: float = 30.0
    rate_hz: float = 20.0
    position_noise_mm: float = 0.2
    rotation_noise_deg: float | None = None
    divot_error_mm: float = 0.1
    wrong_touch: int | None = None
    wrong_offset_mm: float = 6.0
    lean_deg: float = 0.0
    wander: DivotWander | None = None
    rotation_defect: float = 0.0


def simulate_landmark_recording(
    phantom: PhantomDefinition,
    options: LandmarkOptions | None = None,
    *,
    phantom_to_reference: ArrayLike | None = None,
    seed: int | np.random.Generator | None = 0,
    **fields: Any,
) -> StylusRecording:
    """A continuous recording of the stylus touching phantom landmarks one by one.

    Parameters
    ----------
    phantom : PhantomDefinition
        Its ``landmarks`` (Phantom frame) are the divots.
    options : LandmarkOptions or None
        Touches, tip, timing, noise (defaults: :class:`LandmarkOptions`).
    phantom_to_reference : (4, 4) array_like, optional
        True PhantomToReference; default a generic random pose near the reference.
    seed : int or Generator
        Randomness; lean, wander and rotation defects draw from child
        generators, so the rest of the recording is the same with and without them.

    **fields
        Fields of :class:`LandmarkOptions` that replace those of ``options``.

    Returns
    -------
    StylusRecording
    """
    opts = with_fields(options, LandmarkOptions, fields)
    tip_mm, dwell_s, transit_s, rate_hz = opts.tip_mm, opts.dwell_s, opts.transit_s, opts.rate_hz
    position_noise_mm, wrong_touch = opts.position_noise_mm, opts.wrong_touch
    lean_deg = opts.lean_deg
    wander = opts.wander
    rng = np.random.default_rng(seed)
    tip = np.asarray(tip_mm, dtype=np.float64)
    if tip.shape != (3,) or np.linalg.norm(tip) < 1.0:
        raise InputError("tip_mm must be a (3,) vector at least 1 mm long")
    rot_noise = _check_noise(position_noise_mm, opts.rotation_noise_deg)
    names = [lm.name for lm in phantom.landmarks]
    indices = _touch_order(names, opts.order, rng)
    if wrong_touch is not None and not 0 <= wrong_touch < len(indices):
        raise InputError(f"wrong_touch must be in 0..{len(indices) - 1}, got {wrong_touch}")
    if dwell_s <= 0 or transit_s <= 0 or rate_hz <= 0:
        raise InputError("dwell_s, transit_s and rate_hz must be positive")
    if not 0.0 <= lean_deg < 90.0:
        raise InputError(f"lean_deg must be in [0, 90), got {lean_deg}")

    reference_to_tracker = _scene(rng)
    if phantom_to_reference is None:
        rot = Rotation.from_rotvec(rng.normal(0, 0.6, 3)).as_matrix()
        p2r = _rigid(rot, rng.uniform(-150, 150, 3) + np.array([0.0, 0.0, 50.0]))
    else:
        p2r = np.asarray(phantom_to_reference, dtype=np.float64)
    landmarks = phantom.landmark_positions_mm[indices]
    touch_ref = landmarks @ p2r[:3, :3].T + p2r[:3, 3]
    touch_ref = touch_ref + rng.normal(0.0, opts.divot_error_mm, touch_ref.shape)
    if wrong_touch is not None:
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        touch_ref[wrong_touch] += opts.wrong_offset_mm * direction
    r2t = reference_to_tracker
    touch_tracker = touch_ref @ r2t[:3, :3].T + r2t[:3, 3]

    extra = rng.spawn(1)[0] if (lean_deg > 0 or wander is not None) else None
    leans = (
        Rotation.from_rotvec(_lean_axes(len(touch_tracker), lean_deg, extra))
        if lean_deg > 0 and extra is not None
        else None
    )
    motion = _touch_motion(touch_tracker, leans, dwell_s, transit_s, opts.swing_deg, rate_hz, rng)
    tips, tilts, spins, frames, lean_rv, envelopes = motion
    base = _base_rotation(tip, rng.uniform(0, 2 * np.pi))
    lean = Rotation.from_rotvec(np.concatenate(lean_rv)).as_matrix() if lean_rv else None
    stylus = _marker_poses(
        np.concatenate(tips), np.concatenate(tilts), np.concatenate(spins), base, tip, lean
    )
    if wander is not None and extra is not None:
        for k, (a, b) in enumerate(frames):
            axis = _UP if leans is None else leans[k].apply(_UP)
            shafts = -stylus[a:b, :3, :3] @ (tip / np.linalg.norm(tip))
            stylus[a:b, :3, 3] += wander_mm(
                shafts, axis, envelopes[k], 1.0 / rate_hz, wander, extra
            )
    stylus = _add_noise(stylus, position_noise_mm, rot_noise, rng)
    n = len(stylus)
    reference = _add_noise(np.tile(r2t, (n, 1, 1)), position_noise_mm, rot_noise, rng)
    return StylusRecording(
        sequence=_sequence(stylus, reference, rate_hz, opts.rotation_defect, rng),
        tip_mm=tip.copy(),
        reference_to_tracker=r2t,
        phantom_to_reference=p2r,
        touch_points_mm=touch_ref,
        touch_names=tuple(names[i] for i in indices),
        touch_frames=np.array(frames, dtype=np.intp),
        wrong_touch=wrong_touch,
        outlier_frames=np.zeros(n, dtype=bool),
    )
