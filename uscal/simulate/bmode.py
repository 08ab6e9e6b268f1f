"""B-mode rendering of simulated N-wire frames.

The image is built as a linear echo amplitude (1 = full scale) and then
log-compressed to 8 bits, as a scanner does:

* wire echoes: an anisotropic Gaussian point-spread function, lateral width
  growing linearly with depth (the beam widens past the transducer), axial
  width set by the pulse; a wire crossing the plane obliquely is smeared
  along its in-plane direction by the elevation beam thickness (the PSF
  covariance gains ``sigma_e^2 m m^T`` with ``m`` the wire's in-plane
  direction per mm of elevation); weak lateral side lobes; a ring-down tail of
  decaying copies below the wire (reverberation in the wire);
* speckle: a complex Gaussian field blurred by the PSF (Rayleigh envelope),
  low, as in the water of a phantom tank; the echoes add to it coherently
  (the displayed amplitude is the envelope of the sum), so that speckle does
  not lift the dim edges of an echo more than its core;
* a near-field band (transducer ring-down) at the top, a floor echo where
  the plane meets a plane below the wires, and clutter (short streaks,
  small particles weaker than the wires);
* occasional dropouts: a dark frame (probe lifted) or a dark side (lost
  contact on one edge);
* optionally a convex (curvilinear) probe's fan (:class:`FanGeometry`): the
  scan lines radiate from a virtual apex above the image, so the echo PSF,
  its ring-down tail, the attenuation and the near-field band follow each
  line's direction and depth along it, and every pixel outside the annular
  sector is black (the scanner's fan mask). The pixel grid stays Cartesian
  (scan-converted), so the Image frame and ImageToProbe are as for a linear probe.

Each echo is placed so that the intensity centroid of its displayed blob
(after a grey opening with PLUS's 0.27 mm disk, pixels above 10 % of full
scale, as a PLUS-style detector keeps them) lies at the wire-axis crossing.
A real echo starts at the wire's front surface and rings down below it,
which biases a centroid by a constant depth offset that a calibration absorbs
in ImageToProbe's translation; the simulator removes it so that "error
against the truth" measures the calibration, not that convention.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from uscal._progress import progress

__all__ = [
    "DISPLAY_THRESHOLD",
    "BModeParameters",
    "FanGeometry",
    "compress",
    "render_frames",
]

DISPLAY_THRESHOLD = 0.10
"""Fraction of full scale above which a pixel counts for the echo centroid."""


@dataclass(frozen=True, slots=True)
class FanGeometry:
    """The image sector of a convex (curvilinear) probe, in ImageMm (mm from the first pixel).

    The scan lines start on the transducer face, an arc of radius
    ``radius_mm`` about the virtual apex ``apex_mm`` (above the image), and
    run ``depth_mm`` along their own direction, within ``+-angle_deg / 2`` of
    the image's v axis. A point ``(x, y)`` is on the line at angle
    ``theta = atan2(x - apex_x, y - apex_y)`` at depth ``hypot(...) - radius_mm``.

    Attributes
    ----------
    radius_mm : float
        Radius of curvature of the transducer face (e.g. 40-60 mm for an abdominal probe).
    angle_deg : float
        Full opening angle of the fan, degrees.
    apex_mm : (float, float)
        Virtual apex ``(x, y)`` in ImageMm, mm (y < 0: above the first row).
    depth_mm : float
        Scan depth along each line, mm.
    """

    radius_mm: float
    angle_deg: float
    apex_mm: tuple[float, float]
    depth_mm: float

    @classmethod
    def centred(
        cls, radius_mm: float, angle_deg: float, field_mm: tuple[float, float]
    ) -> FanGeometry:
        """The fan whose face touches the middle of the first row and whose depth reaches the last.

        ``field_mm`` is the image extent ``((w - 1) sx, (h - 1) sy)``, mm.
        """
        return cls(
            radius_mm=float(radius_mm),
            angle_deg=float(angle_deg),
            apex_mm=(0.5 * float(field_mm[0]), -float(radius_mm)),
            depth_mm=float(field_mm[1]),
        )

    def polar(
        self, x_mm: NDArray[np.float64], y_mm: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Depth along the scan line (mm, from the face) and line angle (rad) of ImageMm points."""
        dx = np.asarray(x_mm, dtype=np.float64) - self.apex_mm[0]
        dy = np.asarray(y_mm, dtype=np.float64) - self.apex_mm[1]
        return np.hypot(dx, dy) - self.radius_mm, np.arctan2(dx, dy)

    def inside(
        self, x_mm: NDArray[np.float64], y_mm: NDArray[np.float64], margin_mm: float = 0.0
    ) -> NDArray[np.bool_]:
        """True where an ImageMm point lies in the sector, at least ``margin_mm`` from its edges."""
        depth, theta = self.polar(x_mm, y_mm)
        half = 0.5 * np.deg2rad(self.angle_deg)
        radius = depth + self.radius_mm
        return (
            (depth >= margin_mm)
            & (depth <= self.depth_mm - margin_mm)
            & (radius * np.sin(half - np.abs(theta)) >= margin_mm)
            & (np.abs(theta) <= half)
        )

    def inscribed_rectangle(self, width_mm: float) -> tuple[float, float, float, float]:
        """Largest axis-aligned rectangle ``(x0, y0, x1, y1)`` centred on the apex inside the fan.

        Its top corners are on the fan's side edges and its bottom corners on
        the deepest arc (a one-dimensional search over the top edge's depth);
        it is also kept within ``0 <= x <= width_mm``.
        """
        half = 0.5 * np.deg2rad(self.angle_deg)
        outer = self.radius_mm + self.depth_mm
        best = (0.0, 0.0, 0.0, 0.0)
        best_area = -1.0
        for y0 in np.linspace(0.0, self.depth_mm, 401):
            a = min((y0 - self.apex_mm[1]) * np.tan(half), 0.5 * width_mm)
            if a >= outer:
                continue
            y1 = min(np.sqrt(outer**2 - a**2) + self.apex_mm[1], self.depth_mm)
            area = 2.0 * a * (y1 - y0)
            if y1 > y0 and area > best_area:
                best_area = area
                best = (self.apex_mm[0] - a, float(y0), self.apex_mm[0] + a, float(y1))
        return best


@dataclass(frozen=True, slots=True)
class BModeParameters:
    """Acoustic and display parameters of the renderer (mm, linear amplitude, dB).

    Attributes
    ----------
    lateral_sigma_mm, lateral_sigma_per_mm : float
        Lateral PSF sd at depth 0 and its growth per mm of depth.
    axial_sigma_mm, axial_sigma_per_mm : float
        Axial PSF sd at depth 0 and its growth per mm of depth.
    elevation_sigma_mm, elevation_sigma_per_mm : float
        Elevation beam sd at depth 0 and its growth per mm of depth.
    wire_amplitude : float
        Peak linear amplitude of a wire echo (> 1 saturates the core).
    side_lobe_amplitude, side_lobe_width : float
        Relative amplitude and lateral width factor of the side lobes.
    tail_copies, tail_spacing_mm, tail_decay : int, float, float
        Ring-down copies below each wire, their spacing and amplitude ratio.
    attenuation_per_mm : float
        Net amplitude loss per mm of depth after time-gain compensation.
    speckle_level : float
        Mean speckle amplitude (linear).
    near_field_amplitude, near_field_depth_mm : float
        Near-field band amplitude and its decay depth.
    floor_amplitude, floor_depth_mm : float
        Echo of a plane parallel to the patterns, ``floor_depth_mm`` below the
        last pattern (0 amplitude: none).
    streaks_per_frame, particles_per_frame : float
        Mean numbers of clutter streaks and particles per frame.
    dropout_probability : float
        Probability that a frame is a dropout (dark frame or dark side).
    gain_jitter : float
        SD of the per-frame overall gain (relative).
    dynamic_range_db : float
        Log-compression range: amplitudes from full scale down to this many dB
        below it map to 255..0.
    centroid_opening_radius_mm : float
        Radius of the grey disk opening applied before the blob centroid that
        is placed on the crossing (PLUS's MorphologicalOpeningCircleRadiusMm
        default; 0 = none).
    """

    lateral_sigma_mm: float = 0.2
    lateral_sigma_per_mm: float = 0.006
    axial_sigma_mm: float = 0.12
    axial_sigma_per_mm: float = 0.0015
    elevation_sigma_mm: float = 0.25
    elevation_sigma_per_mm: float = 0.006
    wire_amplitude: float = 3.0
    side_lobe_amplitude: float = 0.05
    side_lobe_width: float = 1.8
    tail_copies: int = 4
    tail_spacing_mm: float = 0.3
    tail_decay: float = 0.45
    attenuation_per_mm: float = 0.008
    speckle_level: float = 0.02
    near_field_amplitude: float = 0.8
    near_field_depth_mm: float = 0.9
    floor_amplitude: float = 0.25
    floor_depth_mm: float = 10.0
    streaks_per_frame: float = 0.4
    particles_per_frame: float = 0.3
    dropout_probability: float = 0.02
    gain_jitter: float = 0.08
    dynamic_range_db: float = 30.0
    centroid_opening_radius_mm: float = 0.27

    def sigmas_mm(self, depth_mm: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        """Lateral, axial and elevation PSF sd at ``depth_mm`` (mm)."""
        depth = np.maximum(depth_mm, 0.0)
        return (
            self.lateral_sigma_mm + self.lateral_sigma_per_mm * depth,
            self.axial_sigma_mm + self.axial_sigma_per_mm * depth,
            self.elevation_sigma_mm + self.elevation_sigma_per_mm * depth,
        )


def compress(amplitude: NDArray[np.float32], dynamic_range_db: float) -> NDArray[np.float32]:
    """Log compression: linear amplitude (1 = full scale) to 0..1 display values."""
    floor = 10.0 ** (-dynamic_range_db / 20.0)
    out = np.log(np.maximum(amplitude, floor)) / np.log(1.0 / floor) + 1.0
    return np.clip(out, 0.0, 1.0)


def _disk(radius_mm: float, spacing_mm_per_px: float) -> NDArray[np.uint8] | None:
    """Disk structuring element of radius ``round(radius_mm / spacing)`` px, or None."""
    radius = round(radius_mm / spacing_mm_per_px)
    if radius < 1:
        return None
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _echo_patch(
    u_mm: NDArray[np.float64],
    v_mm: NDArray[np.float64],
    centre_mm: NDArray[np.float64],
    cov_mm2: NDArray[np.float64],
    lateral_mm: float,
    amplitude: float,
    p: BModeParameters,
    beam: tuple[float, float] = (0.0, 1.0),
) -> NDArray[np.float64]:
    """Linear amplitude of one wire echo on a grid (u_mm, v_mm broadcast), mm.

    ``beam`` is the scan line's unit direction in ImageMm (``(0, 1)``, the v
    axis, for a linear probe): the ring-down tail runs along it and the side
    lobes across it.
    """
    inv = np.linalg.inv(cov_mm2)
    bx, by = beam
    axial_precision = bx * bx * inv[0, 0] + 2.0 * bx * by * inv[0, 1] + by * by * inv[1, 1]
    total = np.zeros(np.broadcast_shapes(u_mm.shape, v_mm.shape))
    for k in range(p.tail_copies + 1):
        du = u_mm - (centre_mm[0] + k * p.tail_spacing_mm * bx)
        dv = v_mm - (centre_mm[1] + k * p.tail_spacing_mm * by)
        q = inv[0, 0] * du * du + 2.0 * inv[0, 1] * du * dv + inv[1, 1] * dv * dv
        weight = amplitude * p.tail_decay**k
        total += weight * np.exp(-0.5 * q)
        if k == 0 and p.side_lobe_amplitude > 0.0:
            wide = lateral_mm * p.side_lobe_width
            across = du * by - dv * bx
            along = du * bx + dv * by
            total += (
                weight
                * p.side_lobe_amplitude
                * np.exp(-0.5 * (across / wide) ** 2 - 0.5 * along * along * axial_precision)
            )
    return total


def render_frames(
    points_px: NDArray[np.float64],
    wire_direction_image: NDArray[np.float64],
    floor_lines: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None],
    *,
    image_size_px: tuple[int, int],
    spacing_mm_per_px: tuple[float, float],
    params: BModeParameters,
    rng: np.random.Generator,
    fan: FanGeometry | None = None,
) -> tuple[NDArray[np.uint8], tuple[str, ...]]:
    """Render N B-mode frames (a linear probe's rectangle, or a convex probe's fan).

    Parameters
    ----------
    points_px : (N, W, 2) ndarray of float
        Wire crossings ``(u, v)`` in px (NaN: not visible, not drawn).
    wire_direction_image : (N, W, 3) ndarray of float
        Unit wire directions in the ImageMm frame (x = u, y = v, z = normal).
    floor_lines : list of ((2,) point_mm, (2,) direction) or None per frame
        The floor plane's trace in the image (ImageMm, mm), or None.
    image_size_px, spacing_mm_per_px : (w, h), (sx, sy)
    params : BModeParameters
    rng : numpy Generator
    fan : FanGeometry or None
        A convex probe's sector (ImageMm): scan lines along the fan's radii,
        black outside it; None for a linear probe.

    Returns
    -------
    images : (N, h, w) ndarray of uint8
    dropout : tuple of str
        Per frame: "" (none), "dark frame" or "dark side".
    """
    width, height = image_size_px
    sx, sy = spacing_mm_per_px
    n_frames = points_px.shape[0]
    cols_mm = (np.arange(width) * sx)[None, :]
    rows_mm = (np.arange(height) * sy)[:, None]
    mask = None
    if fan is None:  # depth along the scan lines (the rows) and position across them
        depth_mm, across_mm = rows_mm, cols_mm
    else:
        line_depth, theta = fan.polar(cols_mm, rows_mm)
        depth_mm, across_mm = np.maximum(line_depth, 0.0), fan.radius_mm * theta
        mask = fan.inside(cols_mm, rows_mm).astype(np.float32)
    depth_profile = np.exp(-params.attenuation_per_mm * depth_mm).astype(np.float32)
    near_field = (
        params.near_field_amplitude
        * np.exp(-depth_mm / params.near_field_depth_mm)
        * (0.75 + 0.25 * np.cos(2.0 * np.pi * depth_mm / 0.45))
    )
    near_field = (
        near_field * (1.0 + 0.15 * np.sin(2 * np.pi * across_mm / 17.0 + rng.uniform(0, 6)))
    ).astype(np.float32)
    # speckle correlation lengths: the PSF at mid depth, in px
    lat_mid, ax_mid, _ = params.sigmas_mm(np.array(0.5 * height * sy))
    blur = (float(lat_mid) / sx, float(ax_mid) / sy)
    # sd of white noise blurred by a 2D Gaussian: 1 / (2 sqrt(pi) sigma) per axis
    blurred_sd = 1.0 / (4.0 * np.pi * blur[0] * blur[1]) ** 0.5
    scale = np.float32(params.speckle_level / np.sqrt(np.pi / 2.0) / blurred_sd)
    floor = np.float32(10.0 ** (-params.dynamic_range_db / 20.0))
    to_display = np.float32(255.0 / -np.log(floor))
    images = np.empty((n_frames, height, width), np.uint8)
    dropouts: list[str] = []
    display = np.empty((height, width), np.float32)
    for i in progress(range(n_frames), total=n_frames, desc="rendering frames"):
        field = rng.standard_normal((2, height, width), dtype=np.float32)
        field *= scale  # Rayleigh envelope of mean speckle_level after the blur
        re = cv2.GaussianBlur(field[0], (0, 0), sigmaX=blur[0], sigmaY=blur[1])
        im = cv2.GaussianBlur(field[1], (0, 0), sigmaX=blur[0], sigmaY=blur[1])
        # echoes add coherently to the in-phase part; the envelope is |re + i im|
        re += near_field
        _add_clutter(re, floor_lines[i], rows_mm, cols_mm, sx, sy, params, rng)
        frame_gain = max(0.2, 1.0 + params.gain_jitter * rng.standard_normal())
        _add_echoes(
            re, points_px[i], wire_direction_image[i], (sx, sy), frame_gain, params, rng, fan
        )
        amplitude = cv2.magnitude(re, im)
        amplitude *= depth_profile * np.float32(frame_gain)
        if mask is not None:  # the scanner shows nothing outside the fan
            amplitude *= mask
        kind = ""
        if rng.random() < params.dropout_probability:
            if rng.random() < 0.5:
                kind = "dark frame"
                amplitude *= np.float32(0.02)
            else:
                kind = "dark side"
                cut = int(rng.uniform(0.3, 0.7) * width)
                if rng.random() < 0.5:
                    amplitude[:, :cut] *= np.float32(0.02)
                else:
                    amplitude[:, cut:] *= np.float32(0.02)
        dropouts.append(kind)
        # log compression (as compress(), fused): 255 (1 + ln(a) / ln(1 / floor)), rounded
        np.maximum(amplitude, floor, out=amplitude)
        cv2.log(amplitude, display)
        display *= to_display
        display += np.float32(255.5)
        np.clip(display, 0.0, 255.0, out=display)
        images[i] = display.astype(np.uint8)
    return images, tuple(dropouts)


def _add_echoes(
    amplitude: NDArray[np.float32],
    points_px: NDArray[np.float64],
    directions: NDArray[np.float64],
    spacing_mm_per_px: tuple[float, float],
    frame_gain: float,
    params: BModeParameters,
    rng: np.random.Generator,
    fan: FanGeometry | None = None,
) -> None:
    """Add the wire echoes of one frame (in place), each centred by its blob centroid.

    ``frame_gain`` and the depth attenuation are applied later to the whole
    frame; they enter here only the displayed blob whose centroid is placed.
    With a ``fan`` the PSF's axial axis and the ring-down tail follow the scan
    line through the echo, and its widths the depth along that line. The
    spacing ``(sx, sy)`` is that of the recorded image, mm/px.
    """
    sx, sy = spacing_mm_per_px
    disk = _disk(params.centroid_opening_radius_mm, 0.5 * (sx + sy))
    height, width = amplitude.shape
    for (u, v), direction in zip(points_px, directions, strict=True):
        if not np.isfinite(u):
            continue
        beam = (0.0, 1.0)
        if fan is None:
            depth = v * sy
        else:
            line_depth, theta = fan.polar(np.array(u * sx), np.array(v * sy))
            depth, beam = max(float(line_depth), 0.0), (float(np.sin(theta)), float(np.cos(theta)))
        lateral, axial, elevation = (float(x) for x in params.sigmas_mm(np.array(depth)))
        # smear along the wire's in-plane direction per mm of elevation
        m = direction[:2] / max(abs(direction[2]), 0.2)
        b = np.array(beam)
        across = np.array([beam[1], -beam[0]])
        cov = (
            lateral**2 * np.outer(across, across)
            + axial**2 * np.outer(b, b)
            + elevation**2 * np.outer(m, m)
        )
        gain = params.wire_amplitude * rng.uniform(0.75, 1.25)
        gain /= np.sqrt(1.0 + elevation**2 * (m @ m) / lateral**2) ** 0.5
        tail = params.tail_copies * params.tail_spacing_mm
        if fan is None:
            reach_u = 3.5 * max(np.sqrt(cov[0, 0]), lateral * params.side_lobe_width) + 0.5
            reach_v = 3.5 * np.sqrt(cov[1, 1]) + tail + 0.5
        else:
            widest = float(np.sqrt(np.linalg.eigvalsh(cov)[-1]))
            reach_u = reach_v = 3.5 * max(widest, lateral * params.side_lobe_width) + tail + 0.5
        u0, u1 = max(0, int(u - reach_u / sx)), min(width, int(u + reach_u / sx) + 2)
        v0, v1 = max(0, int(v - reach_v / sy)), min(height, int(v + reach_v / sy) + 2)
        if u1 <= u0 or v1 <= v0:
            continue
        uu = (np.arange(u0, u1) * sx)[None, :]
        vv = (np.arange(v0, v1) * sy)[:, None]
        centre = np.array([u * sx, v * sy])
        patch_depth = vv if fan is None else np.maximum(fan.polar(uu, vv)[0], 0.0)
        # centroid of the displayed blob of the echo alone, then shift it onto the crossing
        patch = _echo_patch(uu, vv, centre, cov, lateral, gain, params, beam)
        shown = compress(
            (frame_gain * patch * np.exp(-params.attenuation_per_mm * patch_depth)).astype(
                np.float32
            ),
            params.dynamic_range_db,
        )
        if disk is not None:
            shown = cv2.morphologyEx(shown, cv2.MORPH_OPEN, disk)
        weight = np.where(shown > DISPLAY_THRESHOLD, shown, 0.0)
        total = weight.sum()
        if total > 0.0:  # shift the echo so that its blob centroid is the crossing
            offset = np.array([(weight * uu).sum(), (weight * vv).sum()]) / total - centre
            patch = _echo_patch(uu, vv, centre - offset, cov, lateral, gain, params, beam)
        amplitude[v0:v1, u0:u1] += patch.astype(np.float32)


def _add_clutter(
    amplitude: NDArray[np.float32],
    floor_line: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    rows_mm: NDArray[np.float64],
    cols_mm: NDArray[np.float64],
    sx: float,
    sy: float,
    params: BModeParameters,
    rng: np.random.Generator,
) -> None:
    """Floor echo, streaks and particles of one frame (in place)."""
    height, width = amplitude.shape
    axial = params.axial_sigma_mm * 1.5
    if floor_line is not None and params.floor_amplitude > 0.0:
        point, direction = floor_line
        normal = np.array([-direction[1], direction[0]])
        # rows the trace crosses (|distance| < 6 sigma)
        corners = np.array(
            [[0.0, 0.0], [width * sx, 0.0], [0.0, height * sy], [width * sx, height * sy]]
        )
        if np.ptp(np.sign((corners - point) @ normal)) > 0:
            distance = ((cols_mm - point[0]) * normal[0] + (rows_mm - point[1]) * normal[1]).astype(
                np.float32
            )
            rows = np.flatnonzero(np.min(np.abs(distance), axis=1) < 6.0 * axial)
            if rows.size:
                d = distance[rows[0] : rows[-1] + 1]
                texture = (0.7 + 0.3 * np.sin(cols_mm[0] / 1.7 + rng.uniform(0, 6))).astype(
                    np.float32
                )
                amplitude[rows[0] : rows[-1] + 1] += (
                    np.float32(params.floor_amplitude) * texture * np.exp(-0.5 * (d / axial) ** 2)
                )
    for _ in range(rng.poisson(params.streaks_per_frame)):
        length = rng.uniform(8.0, 20.0)
        cu, cv = rng.uniform(0, width * sx), rng.uniform(0.2, 1.0) * height * sy
        angle = rng.uniform(-0.15, 0.15)
        reach_v = 0.5 * length * abs(np.sin(angle)) + 5.0 * axial
        v0, v1 = max(0, int((cv - reach_v) / sy)), min(height, int((cv + reach_v) / sy) + 2)
        if v1 <= v0:
            continue
        du, dv = cols_mm - cu, rows_mm[v0:v1] - cv
        along = du * np.cos(angle) + dv * np.sin(angle)
        across = -du * np.sin(angle) + dv * np.cos(angle)
        inside = np.abs(along) < length / 2
        amplitude[v0:v1] += (
            inside * rng.uniform(0.1, 0.4) * np.exp(-0.5 * (across / axial) ** 2)
        ).astype(np.float32)
    for _ in range(rng.poisson(params.particles_per_frame)):
        cu, cv = rng.uniform(0, width * sx), rng.uniform(0.1, 1.0) * height * sy
        lateral, ax, _ = params.sigmas_mm(np.array(cv))
        r_u, r_v = int(4 * lateral / sx) + 1, int(4 * ax / sy) + 1
        iu, iv = int(cu / sx), int(cv / sy)
        u0, u1, v0, v1 = (
            max(0, iu - r_u),
            min(width, iu + r_u + 1),
            max(0, iv - r_v),
            min(height, iv + r_v + 1),
        )
        if u1 <= u0 or v1 <= v0:
            continue
        du = cols_mm[:, u0:u1] - cu
        dv = rows_mm[v0:v1] - cv
        amplitude[v0:v1, u0:u1] += (
            rng.uniform(0.15, 0.5) * np.exp(-0.5 * (du / lateral) ** 2 - 0.5 * (dv / ax) ** 2)
        ).astype(np.float32)
