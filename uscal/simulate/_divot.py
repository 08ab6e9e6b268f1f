"""The divot model of the stylus simulations (:mod:`uscal.simulate.stylus`).

A divot is a cone, and a tip that slides or rolls in it while the shaft swings
does not pivot about one point: the tip leaves the cone's apex along the
wall, by a random, time-correlated amount (an Ornstein-Uhlenbeck process)
and, optionally, by a part that follows the shaft's tilt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError

__all__ = ["DivotWander", "wander_mm"]


@dataclass(frozen=True, slots=True)
class DivotWander:
    """A tip that slides or rolls along the wall of a conical divot while the shaft swings.

    Attributes
    ----------
    wall_rms_mm : float, mm
        RMS distance of the tip from the cone's apex, measured along the wall
        (a few tenths of a mm for a real stylus in a printed divot).
    correlation_s : float, s
        Correlation time of the random part (Ornstein-Uhlenbeck, ``exp(-dt /
        correlation_s)`` from frame to frame); 0 makes every frame independent.
    tilt_coupling : float
        In [-1, 1]: the share (correlation) of the displacement that follows
        the shaft's tilt, towards the side the shaft is tilted to (negative:
        away from it); the rest is random.
    half_angle_deg : float, degrees
        Half-angle of the cone (45: a 90-degree countersink, as uscal's
        printed phantoms have). A tip ``w`` mm along the wall is ``w
        sin(half_angle)`` off the axis and ``w cos(half_angle)`` above the apex.
    settle_mm, settle_s : float, mm and s
        A touch begins with the tip ``settle_mm`` up the wall (it lands on
        the wall and slides down into the apex) and ends the same way (it
        climbs out as the user lifts it), with a time constant of
        ``settle_s``; the direction is random per touch and per end. Default
        0: the tip lands in the apex.
    """

    wall_rms_mm: float = 0.3
    correlation_s: float = 0.5
    tilt_coupling: float = 0.0
    half_angle_deg: float = 45.0
    settle_mm: float = 0.0
    settle_s: float = 0.3

    def __post_init__(self) -> None:
        if not np.isfinite(self.wall_rms_mm) or self.wall_rms_mm < 0:
            raise InputError(f"wall_rms_mm must be >= 0, got {self.wall_rms_mm}")
        if not np.isfinite(self.correlation_s) or self.correlation_s < 0:
            raise InputError(f"correlation_s must be >= 0, got {self.correlation_s}")
        if not -1.0 <= self.tilt_coupling <= 1.0:
            raise InputError(f"tilt_coupling must be in [-1, 1], got {self.tilt_coupling}")
        if not 0.0 < self.half_angle_deg < 90.0:
            raise InputError(f"half_angle_deg must be in (0, 90), got {self.half_angle_deg}")
        if not np.isfinite(self.settle_mm) or self.settle_mm < 0:
            raise InputError(f"settle_mm must be >= 0, got {self.settle_mm}")
        if not np.isfinite(self.settle_s) or self.settle_s <= 0:
            raise InputError(f"settle_s must be positive, got {self.settle_s}")


def _ou_2d(n: int, dt_s: float, correlation_s: float, rng: np.random.Generator) -> NDArray:
    """A stationary 2D Ornstein-Uhlenbeck series (n, 2) with E|u|^2 = 1."""
    phi = float(np.exp(-dt_s / correlation_s)) if correlation_s > 0 else 0.0
    shocks = rng.normal(0.0, np.sqrt(0.5), (n, 2))
    out = np.empty((n, 2))
    out[0] = shocks[0]
    gain = np.sqrt(1.0 - phi * phi)
    for i in range(1, n):  # u_i = phi u_(i-1) + sqrt(1 - phi^2) e_i
        out[i] = phi * out[i - 1] + gain * shocks[i]
    return out


def wander_mm(
    shafts: NDArray[np.float64],
    axis: NDArray[np.float64],
    envelope: NDArray[np.float64],
    dt_s: float,
    wander: DivotWander,
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """Displacement (n, 3) of the tip from the apex of a divot whose axis is ``axis``.

    ``shafts`` (n, 3): unit shaft directions (tip to marker) of the dwell's
    frames; ``envelope`` (n,) in [0, 1] scales the random part (the tip sits in
    the apex when the swing starts and stops). The wall vector ``w`` (in the
    plane normal to the axis; its length is the distance along the wall) is
    ``wall_rms (c lateral / rms|lateral| + sqrt(1 - c^2) u)``, with ``lateral``
    the shaft's tilt away from the axis and ``u`` the OU process, plus the
    settling slides at both ends; the tip then sits at ``sin(a) w + cos(a)
    |w| axis`` from the apex (``a`` the half-angle).
    """
    n = len(shafts)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    lateral = shafts - np.outer(shafts @ axis, axis)
    rms = float(np.sqrt(np.mean(np.sum(lateral**2, axis=1))))
    c = wander.tilt_coupling
    wall = np.zeros((n, 3))
    if c != 0.0 and rms > 0:
        wall += c * lateral / rms
    if abs(c) < 1.0:
        u = _ou_2d(n, dt_s, wander.correlation_s, rng) * envelope[:, None]
        wall += np.sqrt(1.0 - c * c) * (u[:, :1] * e1 + u[:, 1:] * e2)
    wall *= wander.wall_rms_mm
    if wander.settle_mm > 0:
        t_s = np.arange(n) * dt_s
        for profile in (np.exp(-t_s / wander.settle_s), np.exp(-(t_s[-1] - t_s) / wander.settle_s)):
            angle = rng.uniform(0.0, 2.0 * np.pi)
            direction = np.cos(angle) * e1 + np.sin(angle) * e2
            wall += wander.settle_mm * profile[:, None] * direction
    half = np.radians(wander.half_angle_deg)
    return np.sin(half) * wall + np.cos(half) * np.linalg.norm(wall, axis=1)[:, None] * axis
