"""Freehand-like motion of an image plane over an N-wire phantom, and wire crossings.

The trajectory is a closed-form function of time, so the pose of the image
plane can be evaluated at any instant (the image acquisition times, or the
times at which a late tracker sampled the probe). It is built in the
``Phantom`` frame:

* a nominal orientation: image ``u`` axis from the last side wire towards the
  first (PLUS labels wire 1 at the largest ``u``), image ``v`` axis (depth)
  from pattern 0 towards the last pattern (pattern 0 is nearest the
  transducer), normal ``u x v`` along the wires;
* smooth rotations about the image's own axes: elevation tilt (about ``u``),
  yaw (about ``v``) and in-plane roll (about the normal), each a sum of
  sinusoids with random phases and 1-3 cycles per capture;
* a sweep of the plane along the wires with 2-3.5 back-and-forth cycles per
  capture (so the motion reverses several times), kept inside the range where
  the plane crosses every wire between its end points;
* an in-plane offset that moves the dots around the image while keeping them
  inside it (or, in "lost" blocks, pushes some wires out of the image or past
  the wire ends on purpose).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal.phantoms.model import PhantomDefinition

__all__ = [
    "MotionLimits",
    "PlaneTrajectory",
    "make_trajectory",
    "nominal_image_axes",
    "wire_crossings",
]


@dataclass(frozen=True, slots=True)
class _Sinusoids:
    """``sum_k a_k sin(2 pi f_k x + phi_k) / sum_k a_k`` for ``x`` in capture units (0..1)."""

    amplitudes: NDArray[np.float64]
    cycles: NDArray[np.float64]
    phases_rad: NDArray[np.float64]

    @classmethod
    def random(
        cls, rng: np.random.Generator, *, n: int, min_cycles: float, max_cycles: float
    ) -> _Sinusoids:
        return cls(
            amplitudes=rng.uniform(0.4, 1.0, n),
            cycles=rng.uniform(min_cycles, max_cycles, n),
            phases_rad=rng.uniform(0.0, 2.0 * np.pi, n),
        )

    def __call__(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        arg = 2.0 * np.pi * np.outer(x, self.cycles) + self.phases_rad
        return (np.sin(arg) @ self.amplitudes) / self.amplitudes.sum()


@dataclass(frozen=True, slots=True)
class _LostBlocks:
    """Raised-cosine windows in capture units (0..1) where wires are lost on purpose."""

    centres: NDArray[np.float64]
    half_widths: NDArray[np.float64]
    kinds: NDArray[np.int64]  # 0 = slide off the side of the image, 1 = past the wire ends
    signs: NDArray[np.float64]

    def windows(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, B) window values in 0..1."""
        if self.centres.size == 0:
            return np.zeros((x.size, 0))
        r = np.abs(x[:, None] - self.centres) / self.half_widths
        return np.where(r < 1.0, 0.5 * (1.0 + np.cos(np.pi * np.minimum(r, 1.0))), 0.0)


@dataclass(frozen=True, slots=True)
class PlaneTrajectory:
    """A smooth freehand-like motion of the image plane over a phantom.

    Call :meth:`image_mm_to_phantom` to get the rigid pose of the image
    (origin at the first pixel centre, axes ``u``, ``v`` in mm, normal) in the
    Phantom frame at any times.
    """

    wire_front_mm: NDArray[np.float64]  # (W, 3)
    wire_back_mm: NDArray[np.float64]  # (W, 3)
    centre_mm: NDArray[np.float64]  # (3,) centroid of the wire midpoints
    along_wires: NDArray[np.float64]  # (3,) unit, mean side-wire direction
    nominal_rotation: NDArray[np.float64]  # (3, 3) columns u, v, normal in Phantom
    t0_s: float
    duration_s: float
    tilt_rad: _Sinusoids
    yaw_rad: _Sinusoids
    roll_rad: _Sinusoids
    max_tilt_rad: float
    max_yaw_rad: float
    max_roll_rad: float
    sweep: _Sinusoids
    sweep_cycles: float
    sweep_phase_rad: float
    wire_range: tuple[float, float]  # allowed line parameter of every crossing (0 = front)
    offset_u: _Sinusoids
    offset_v: _Sinusoids
    field_mm: tuple[float, float]  # image extent (w-1) sx, (h-1) sy
    extent_mm: tuple[float, float]  # half extents of the dot cloud about its mean
    border_mm: float
    lost: _LostBlocks

    def _capture_units(self, times_s: NDArray[np.float64]) -> NDArray[np.float64]:
        return (np.asarray(times_s, dtype=np.float64) - self.t0_s) / self.duration_s

    def rotations(self, times_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 3, 3) image axes (columns u, v, normal) in the Phantom frame."""
        x = self._capture_units(times_s)
        angles = np.column_stack(
            [
                self.max_tilt_rad * self.tilt_rad(x),
                self.max_yaw_rad * self.yaw_rad(x),
                self.max_roll_rad * self.roll_rad(x),
            ]
        )
        # intrinsic rotations about the image's own u, v, normal axes
        local = Rotation.from_euler("XYZ", angles).as_matrix()
        return np.einsum("ij,njk->nik", self.nominal_rotation, local)

    def _plane_offset_range(self, normals: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """Range of the plane's offset ``d`` along the wires where every wire is crossed.

        The plane through ``centre + d along_wires`` with normal n meets wire i
        at parameter ``s_i(d) = a_i + b_i d`` (0 = front, 1 = back end).
        """
        direction = self.wire_back_mm - self.wire_front_mm  # (W, 3)
        denom = normals @ direction.T  # (N, W)
        a = ((self.centre_mm - self.wire_front_mm) @ normals.T).T / denom
        b = (normals @ self.along_wires)[:, None] / denom
        lo_s, hi_s = self.wire_range
        d1 = (lo_s - a) / b
        d2 = (hi_s - a) / b
        d_lo = np.max(np.minimum(d1, d2), axis=1)
        d_hi = np.min(np.maximum(d1, d2), axis=1)
        return d_lo, d_hi

    def image_mm_to_phantom(self, times_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 4, 4) rigid ImageMm -> Phantom poses at ``times_s``.

        ImageMm is the Image frame in mm: origin at the first pixel centre,
        x along ``u`` (columns), y along ``v`` (rows, depth), z = x cross y.
        """
        times_s = np.atleast_1d(np.asarray(times_s, dtype=np.float64))
        x = self._capture_units(times_s)
        rot = self.rotations(times_s)
        normals = rot[:, :, 2]
        d_lo, d_hi = self._plane_offset_range(normals)
        if np.any(d_hi <= d_lo):
            raise InputError(
                "the image plane cannot cross every wire at the requested tilt/yaw; "
                "reduce the rotation amplitudes"
            )
        sweep = 0.5 + 0.5 * (
            0.8 * np.sin(2.0 * np.pi * self.sweep_cycles * x + self.sweep_phase_rad)
            + 0.2 * self.sweep(x)
        )
        windows = self.lost.windows(x)
        for w, sign in zip(
            windows[:, self.lost.kinds == 1].T, self.lost.signs[self.lost.kinds == 1], strict=True
        ):
            # past the wire ends: the plane goes 30 % of the crossing range beyond it
            sweep = (1.0 - w) * sweep + w * (0.5 + 0.8 * sign)
        d = d_lo + sweep * (d_hi - d_lo)
        plane_point = self.centre_mm + d[:, None] * self.along_wires  # (N, 3)
        # mean in-plane position of the wire crossings (unclipped lines)
        direction = self.wire_back_mm - self.wire_front_mm
        s = np.einsum("nk,nwk->nw", normals, plane_point[:, None, :] - self.wire_front_mm) / (
            normals @ direction.T
        )
        crossings = self.wire_front_mm + s[..., None] * direction  # (N, W, 3)
        mean_crossing = crossings.mean(axis=1)
        # where that mean lies in the image (mm from the first pixel centre)
        slack_u = self.field_mm[0] - 2.0 * (self.extent_mm[0] + self.border_mm)
        slack_v = self.field_mm[1] - 2.0 * (self.extent_mm[1] + self.border_mm)
        target_u = self.field_mm[0] / 2.0 + 0.5 * slack_u * self.offset_u(x)
        target_v = self.field_mm[1] / 2.0 + 0.5 * slack_v * self.offset_v(x)
        for w, sign in zip(
            windows[:, self.lost.kinds == 0].T, self.lost.signs[self.lost.kinds == 0], strict=True
        ):
            # slide off the side: the dot cloud's mean goes near the image edge, so
            # the outer wires on that side leave the image
            edge = 0.5 * self.field_mm[0] + sign * (
                0.5 * self.field_mm[0] - 0.25 * self.extent_mm[0]
            )
            target_u = (1.0 - w) * target_u + w * edge
        origin = mean_crossing - target_u[:, None] * rot[:, :, 0] - target_v[:, None] * rot[:, :, 1]
        poses = np.zeros((times_s.size, 4, 4))
        poses[:, :3, :3] = rot
        poses[:, :3, 3] = origin
        poses[:, 3, 3] = 1.0
        return poses


def nominal_image_axes(phantom: PhantomDefinition) -> tuple[NDArray, NDArray, NDArray]:
    """Image axes ``u``, ``v``, normal in the Phantom frame for the nominal probe pose.

    ``v`` (depth) runs from pattern 0 towards the last pattern, ``u`` from
    side wire 3 towards side wire 1 of pattern 0 (as in PLUS's labelling),
    both made perpendicular to the mean side-wire direction.
    """
    side_dirs = np.array([w.direction for p in phantom.patterns for w in (p.wires[0], p.wires[2])])
    along = side_dirs.mean(axis=0)
    along /= np.linalg.norm(along)

    def perp(vec: NDArray[np.float64]) -> NDArray[np.float64]:
        out = vec - (vec @ along) * along
        return out / np.linalg.norm(out)

    first = phantom.patterns[0]
    u_axis = perp(first.wires[0].front_mm - first.wires[2].front_mm)
    if len(phantom.patterns) > 1:
        centres = np.array(
            [np.mean([w.front_mm for w in p.wires], axis=0) for p in phantom.patterns]
        )
        v_axis = centres[-1] - centres[0]
        v_axis = v_axis - (v_axis @ along) * along - (v_axis @ u_axis) * u_axis
        if np.linalg.norm(v_axis) < 1e-6:
            v_axis = np.cross(along, u_axis)
        v_axis /= np.linalg.norm(v_axis)
    else:
        v_axis = np.cross(along, u_axis)
        v_axis /= np.linalg.norm(v_axis)
    normal = np.cross(u_axis, v_axis)
    return u_axis, v_axis, normal


def _wire_range(
    phantom: PhantomDefinition, margin: float, min_separation_mm: float
) -> tuple[float, float]:
    """Line-parameter range where every wire is crossed and a pattern's dots stay apart.

    Where a diagonal meets a side wire at a face (fCal 3.1), the two dots merge
    into one echo near that face; a freehand user keeps away from it, and so
    does the simulated sweep: within the range, the points at the same
    parameter of a pattern's diagonal and side wires are at least
    ``min_separation_mm`` apart.
    """
    s = np.linspace(0.0, 1.0, 401)
    ok = np.ones_like(s, dtype=bool)
    for pattern in phantom.patterns:
        pts = [w.front_mm + s[:, None] * (w.back_mm - w.front_mm) for w in pattern.wires]
        ok &= np.linalg.norm(pts[1] - pts[0], axis=1) >= min_separation_mm
        ok &= np.linalg.norm(pts[2] - pts[1], axis=1) >= min_separation_mm
    lo, hi = margin, 1.0 - margin
    bad_low = s[(s < 0.5) & ~ok]
    bad_high = s[(s >= 0.5) & ~ok]
    if bad_low.size:
        lo = max(lo, float(bad_low.max()) + 0.01)
    if bad_high.size:
        hi = min(hi, float(bad_high.min()) - 0.01)
    if hi - lo < 0.2:
        raise InputError(
            f"the phantom's wires are closer than {min_separation_mm:g} mm over most of "
            "their length"
        )
    return lo, hi


@dataclass(frozen=True, slots=True)
class MotionLimits:
    """How far the freehand motion of :func:`make_trajectory` goes.

    Attributes
    ----------
    max_tilt_rad, max_yaw_rad, max_roll_rad : float, rad
        Amplitudes of the elevation tilt (about ``u``), yaw (about ``v``) and
        in-plane roll (about the normal) of the image plane.
    flip_probe : bool
        Probe turned round (image ``u`` reversed).
    lose_wires_fraction : float
        Fraction of the capture spent in blocks where some wires are not visible.
    border_mm : float, mm
        Least distance of the dots from the field's edges outside lost blocks.
    wire_margin : float
        Fraction of the wires' length kept clear at each end.
    min_separation_mm : float, mm
        Least separation of the dots along the wires.
    """

    max_tilt_rad: float
    max_yaw_rad: float
    max_roll_rad: float
    flip_probe: bool = False
    lose_wires_fraction: float = 0.0
    border_mm: float = 3.0
    wire_margin: float = 0.04
    min_separation_mm: float = 3.0


def make_trajectory(
    phantom: PhantomDefinition,
    rng: np.random.Generator,
    limits: MotionLimits,
    *,
    t0_s: float,
    duration_s: float,
    field_mm: tuple[float, float],
) -> PlaneTrajectory:
    """Draw a random freehand-like trajectory (see the module docstring).

    Parameters
    ----------
    phantom : PhantomDefinition
    rng : Generator
    limits : MotionLimits
    t0_s, duration_s : float, s
        Start and length of the motion.
    field_mm : (float, float), mm
        Width and height of the field the dots move in.

    Raises
    ------
    InputError
        When the image is too small to hold the wire crossings of the phantom.
    """
    flip_probe, lose_wires_fraction = limits.flip_probe, limits.lose_wires_fraction
    border_mm = limits.border_mm
    wires = phantom.wires
    front = np.array([w.front_mm for w in wires])
    back = np.array([w.back_mm for w in wires])
    u_axis, v_axis, normal = nominal_image_axes(phantom)
    if flip_probe:  # probe turned round its depth axis: u reversed, normal reversed
        u_axis, normal = -u_axis, -normal
    nominal = np.column_stack([u_axis, v_axis, normal])
    side_dirs = np.array([w.direction for p in phantom.patterns for w in (p.wires[0], p.wires[2])])
    along = side_dirs.mean(axis=0)
    along /= np.linalg.norm(along)
    centre = 0.5 * (front + back).mean(axis=0)

    def sinus(n: int, lo: float, hi: float) -> _Sinusoids:
        return _Sinusoids.random(rng, n=n, min_cycles=lo, max_cycles=hi)

    n_lost = 0
    if lose_wires_fraction > 0.0:
        n_lost = max(1, round(lose_wires_fraction * 6))
    half = np.full(n_lost, lose_wires_fraction / max(n_lost, 1))
    centres = (np.arange(n_lost) + 0.5) / max(n_lost, 1) + rng.uniform(-0.02, 0.02, n_lost)
    lost = _LostBlocks(
        centres=centres,
        half_widths=np.maximum(half, 1e-3),
        kinds=(np.arange(n_lost) % 2).astype(np.int64),
        signs=rng.choice([-1.0, 1.0], n_lost),
    )
    # half extents of the dot cloud: evaluate the motion once without the offset
    probe = PlaneTrajectory(
        wire_front_mm=front,
        wire_back_mm=back,
        centre_mm=centre,
        along_wires=along,
        nominal_rotation=nominal,
        t0_s=t0_s,
        duration_s=duration_s,
        tilt_rad=sinus(3, 0.6, 2.5),
        yaw_rad=sinus(3, 0.6, 2.5),
        roll_rad=sinus(3, 0.6, 2.0),
        max_tilt_rad=limits.max_tilt_rad,
        max_yaw_rad=limits.max_yaw_rad,
        max_roll_rad=limits.max_roll_rad,
        sweep=sinus(3, 1.0, 4.0),
        sweep_cycles=float(rng.uniform(2.0, 3.5)),
        sweep_phase_rad=float(rng.uniform(0.0, 2.0 * np.pi)),
        wire_range=_wire_range(phantom, limits.wire_margin, limits.min_separation_mm),
        offset_u=sinus(3, 0.5, 2.0),
        offset_v=sinus(3, 0.5, 2.0),
        field_mm=field_mm,
        extent_mm=(0.0, 0.0),
        border_mm=border_mm,
        lost=_LostBlocks(np.zeros(0), np.zeros(0), np.zeros(0, np.int64), np.zeros(0)),
    )
    times = t0_s + duration_s * np.linspace(-0.05, 1.05, 600)
    poses = probe.image_mm_to_phantom(times)
    dots = wire_crossings(poses, front, back)[0]
    rel = dots - dots.mean(axis=1, keepdims=True)
    in_plane = np.einsum("nwk,nkj->nwj", rel, poses[:, :3, :3])[..., :2]
    extent = np.max(np.abs(in_plane), axis=(0, 1))
    need = 2.0 * (extent + border_mm)
    if need[0] > field_mm[0] or need[1] > field_mm[1]:
        raise InputError(
            f"the image ({field_mm[0]:.1f} x {field_mm[1]:.1f} mm) is too small for the "
            f"phantom's wire crossings (need {need[0]:.1f} x {need[1]:.1f} mm with the "
            "border): enlarge the image or the spacing, or reduce the rotations"
        )
    return replace(probe, extent_mm=(float(extent[0]), float(extent[1])), lost=lost)


def wire_crossings(
    image_mm_to_phantom: NDArray[np.float64],
    front_mm: NDArray[np.float64],
    back_mm: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Where each wire's line crosses each image plane.

    Parameters
    ----------
    image_mm_to_phantom : (N, 4, 4) ndarray of float
        Rigid poses of the image planes (z = 0 of ImageMm) in the Phantom frame.
    front_mm, back_mm : (W, 3) ndarray of float
        Wire end points, Phantom frame, mm.

    Returns
    -------
    points_mm : (N, W, 3) ndarray of float
        Crossing points in the Phantom frame (on the infinite lines), mm.
    s : (N, W) ndarray of float
        Line parameter of each crossing: 0 at the front end, 1 at the back end.

    Notes
    -----
    With plane normal n and a point o on it, ``s = n.(o - F) / n.(B - F)``.
    """
    normals = image_mm_to_phantom[:, :3, 2]
    origins = image_mm_to_phantom[:, :3, 3]
    direction = back_mm - front_mm
    s = np.einsum("nk,nwk->nw", normals, origins[:, None, :] - front_mm) / (normals @ direction.T)
    return front_mm + s[..., None] * direction, s
