"""Dimensions of the published fCal 3.1 model's parts (``fCal_3.1.stl``), mm, Phantom frame.

Measured on the published model (plane sections and its eight shells, with
trimesh) and used by :mod:`uscal.phantoms.cad` to rebuild it. The model is
an assembly of eight printable parts:

- two plates (front y = -10..0, back y = 40..50), 220 x 150 mm, each with
  the 238 wire holes, V grooves that take the end blocks' tongues, six pin
  holes (7 mm), the inner bottom edge rounded (5 mm), mushroom pegs on the
  outer face (front: 2, stem 6 mm / head 10 mm; back: 4, stem 8 / head 12 mm)
  and the landmark divots in their end faces;
- six end blocks between the plates (y = 0..40), with 4 mm V tongues (6 mm
  wide) that sit in the plates' grooves and a 7 mm pin hole along y; the
  upper marked block also holds the sensor holes.

The published wire holes are not round: each is a triangular channel (base
2.128 mm on the row's z, apex 2 mm above it) whose lower corner is the wire's
end point on the inner face, slanted by 20 degrees towards -x as it runs out
through the plate. uscal keeps these channels (the model's shape) and adds a
round hole along the wall normal through every end point, so a wire can be
strung straight out of each hole.

Only numbers live here (no cadquery), so importing it is free.
"""

from __future__ import annotations

import math

X_MIN = -73.92643
X_MAX = 146.07357
Z_MIN = -119.5
Z_MAX = 30.5
PLATE_THICKNESS = 10.0
INNER_BOTTOM_FILLET = 5.0

CHANNEL_BASE = 2.128
"""Width of a wire channel's triangular section along x, mm."""
CHANNEL_HEIGHT = 2.0
"""Height of the triangle above the row's z, mm."""
CHANNEL_SLANT_RAD = math.radians(20.0)
"""Channels run towards -x by tan(20 deg) per mm of depth into the plate."""

TILE_X = (-15.5, 32.9, 94.5)
TILE_Z = (-55.0,)
"""Where the plates' faces are split for meshing, mm: between hole columns / rows, and
where a split must cross the 5 mm grid (x = 32.9) through the middle of a channel's
faces, never tangent to a round hole."""

TONGUE_BASE = 6.0
TONGUE_HEIGHT = 4.0
GROOVE_CLEARANCE = 0.1
"""Fit clearance of the plates' V grooves around the blocks' tongues, mm."""

PIN_DIAMETER = 7.0
PIN_CLEARANCE = 0.2
"""Plates' pin holes are this much wider than the blocks', mm."""

# (x_min, x_max, z_min, z_max, tongue axis, tongue positions, pin (x, z))
# tongue axis "x": tongues run along x at the listed z; "z": along z at the listed x.
BLOCKS = {
    "block-marked-upper": (
        X_MIN,
        -18.92643,
        5.5,
        30.5,
        "z",
        (-49.92643, -27.92643),
        (-38.92643, 20.5),
    ),
    "block-marked-middle": (
        X_MIN,
        -53.92643,
        -54.5,
        -14.5,
        "x",
        (-45.5, -23.5),
        (-63.92643, -34.5),
    ),
    "block-marked-lower": (
        X_MIN,
        -53.92643,
        -104.5,
        -64.5,
        "x",
        (-95.5, -73.5),
        (-63.92643, -84.5),
    ),
    "block-upper": (106.07357, X_MAX, 10.5, 30.5, "z", (115.07357, 137.07357), (126.07357, 20.5)),
    "block-middle": (126.07357, X_MAX, -54.5, -14.5, "x", (-45.5, -23.5), (136.07357, -34.5)),
    "block-lower": (126.07357, X_MAX, -104.5, -64.5, "x", (-95.5, -73.5), (136.07357, -84.5)),
}

# Sensor holes of the upper marked block (vertical, through): (x, y, diameter) and
# square pockets (x_min, x_max, y_min, y_max).
UPPER_BLOCK_ROUND_HOLES = ((-27.2, 19.7, 10.0), (-27.3, 7.35, 5.0))
UPPER_BLOCK_SQUARE_HOLES = ((-64.0, -54.0, 12.0, 22.0), (-30.4, -25.4, 30.5, 35.5))

# Mushroom pegs on the plates' outer faces: (x, z), stem diameter, head diameter,
# stem length, head length, head edge fillet.
FRONT_PEGS = (((-28.92643, -2.5), (-53.92643, -109.5)), 6.0, 10.0, 5.0, 3.0, 1.0)
BACK_PEGS = (
    ((-18.92643, -2.0), (96.07357, -2.0), (-53.92643, -110.0), (126.07357, -110.0)),
    8.0,
    12.0,
    5.0,
    3.0,
    1.0,
)

BACK_EXTRA_HOLE = (-64.0, 23.5, 5.0)
"""A 5 mm hole through the back plate only: (x, z, diameter)."""
