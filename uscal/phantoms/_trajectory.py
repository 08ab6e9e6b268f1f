"""Plane trajectories over an N-wire phantom: moved to :mod:`uscal.simulate.trajectory`.

This old path re-exports the public names of :mod:`uscal.simulate.trajectory` for one
release; import them from there.
"""

from uscal.simulate.trajectory import (
    MotionLimits,
    PlaneTrajectory,
    make_trajectory,
    nominal_image_axes,
    wire_crossings,
)

__all__ = [
    "MotionLimits",
    "PlaneTrajectory",
    "make_trajectory",
    "nominal_image_axes",
    "wire_crossings",
]
