"""Built-in phantoms: fCal 2.0 (wiring 2.0) and fCal 3.1 (Triple-N wiring).

Their wire end points, landmarks and ``<Description>`` equal the PLUS
definitions of ``PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml`` and
``PlusDeviceSet_fCal_Ultrasonix_C5-2_NDIPolaris_fCal3.xml`` exactly
(``builtin_phantom(name).definition == read_phantom_definition(config)``).

fCal 2.0
    PLUS's ``<Planes>`` of this phantom are given in the frame of its STL
    model, and the model's ``ModelToObjectTransform`` is a pure translation:
    Phantom = Model + (-35, -10, -5) mm. The planes then put the faces at:
    outside marked end x = -35, outside unmarked end x = 105, inside unmarked
    end x = 90, outside posterior (front) y = -10, inside posterior y = 0,
    outside anterior (back) y = 50, inferior z = -5, superior z = 30. The
    inner face of the back wall is y = 40 (the wires' back end points), so
    both walls are 10 mm thick. The inside face of the marked end is not in
    the planes; uscal makes both end blocks 15 mm thick (x = -20 inside), so
    the cavity is 110 x 40 mm and open at top and bottom. The hole grid is the
    fCal 2.0 grid: 5 mm pitch, columns A-Q (x = 5 (letter - A) = 0..80 mm),
    rows 1-5 (z = 5 (5 - row) = 20..0 mm), on both walls. Body: 140 x 60 x 35 mm.
    The landmarks are 0.7 mm deep divots in the two end faces.

fCal 3.1
    The body of the published model ``fCal_3.1.stl`` (Phantom frame = model
    frame): 220 x 76 x 150 mm over its pegs, x = -73.926..146.074,
    y = -18..58 (plates y = -10..0 and 40..50), z = -119.5..30.5. Each plate
    holds 238 holes in 14 rows x 17 columns A-Q: rows 1-5 at 5 mm pitch
    (x = 5 (letter - A) = 0..80, z = 5 (5 - row) = 20..0, the fCal 2.0 grid)
    and rows 6-14 at 10 mm pitch (x = 10 (letter - E) = -40..120,
    z = -10 (row - 4) = -20..-100). The parts (two plates, six end blocks)
    are described in :mod:`uscal.phantoms._fcal31`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uscal.phantoms.geometry import FrameBody, HoleGrid, LandmarkSpec, PhantomGeometry, Wall
from uscal.phantoms.registry import builtin_factory, builtin_names

__all__ = ["BUILTIN_NAMES", "builtin_phantom"]

BUILTIN_NAMES = builtin_names()
"""Names accepted by :func:`builtin_phantom` (the registry's built-ins when this module was
imported; :func:`uscal.phantoms.registry.builtin_names` is the current list)."""

COLUMNS_A_Q = "ABCDEFGHIJKLMNOPQ"

FCAL31_X_MIN_MM = -73.92643
"""x of the fCal 3.1 model's marked end face (``fCal_3.1.stl``), mm."""

FCAL31_X_MAX_MM = 146.07357
"""x of the fCal 3.1 model's other end face, mm (220 mm from the first)."""

FCAL31_END_BLOCK_MM = 20.0
"""Thickness of the fCal 3.1 end blocks along x (their inner faces bound the cavity), mm."""


def _walls(
    grids_front: Sequence[HoleGrid], grids_back: Sequence[HoleGrid], thickness_mm: float
) -> tuple[Wall, Wall]:
    front = Wall.create(
        name="front",
        normal=(0.0, -1.0, 0.0),
        thickness_mm=thickness_mm,
        column_axis=(1.0, 0.0, 0.0),
        row_axis=(0.0, 0.0, -1.0),
        grids=grids_front,
    )
    back = Wall.create(
        name="back",
        normal=(0.0, 1.0, 0.0),
        thickness_mm=thickness_mm,
        column_axis=(1.0, 0.0, 0.0),
        row_axis=(0.0, 0.0, -1.0),
        grids=grids_back,
    )
    return front, back


def _grid(
    y_mm: float, *, origin_x_mm: float, origin_z_mm: float, pitch_mm: float, rows: Sequence[int]
) -> HoleGrid:
    return HoleGrid.create(
        columns=COLUMNS_A_Q,
        rows=rows,
        origin_mm=(origin_x_mm, y_mm, origin_z_mm),
        column_pitch_mm=pitch_mm,
        row_pitch_mm=pitch_mm,
    )


def _landmarks(
    values: Sequence[tuple[str, tuple[float, float, float]]],
) -> tuple[LandmarkSpec, ...]:
    out = []
    for name, position in values:
        point = np.array(position, dtype=np.float64)
        point.flags.writeable = False
        out.append(LandmarkSpec(name, point))
    return tuple(out)


def fcal20() -> PhantomGeometry:
    """The fCal 2.0 phantom, wiring 2.0 (three N-wires at z = 20, 10, 0 mm)."""
    grid_front = _grid(0.0, origin_x_mm=0.0, origin_z_mm=20.0, pitch_mm=5.0, rows=range(1, 6))
    grid_back = _grid(40.0, origin_x_mm=0.0, origin_z_mm=20.0, pitch_mm=5.0, rows=range(1, 6))
    front, back = _walls([grid_front], [grid_back], 10.0)
    return PhantomGeometry.create(
        name="fcal-2.0",
        front=front,
        back=back,
        patterns=[
            ("7:G1_g1", "8:L1_h1", "9:M1_m1"),
            ("4:G3_g3", "5:H3_l3", "6:M3_m3"),
            ("1:H5_h5", "2:L5_i5", "3:M5_m5"),
        ],
        landmarks=_landmarks(
            [
                ("#1", (104.3, 5.0, 20.0)),
                ("#2", (104.3, 45.0, 20.0)),
                ("#3", (104.3, 45.0, 0.0)),
                ("#4", (104.3, -5.0, 0.0)),
                ("#5", (-34.3, 45.0, 15.0)),
                ("#6", (-34.3, -5.0, 20.0)),
                ("#7", (-34.3, -5.0, 0.0)),
                ("#8", (-34.3, 45.0, 0.0)),
            ]
        ),
        body=FrameBody.create(
            outer_min_mm=(-35.0, -10.0, -5.0),
            outer_max_mm=(105.0, 50.0, 30.0),
            cavity_min_mm=(-20.0, 0.0, -5.0),
            cavity_max_mm=(90.0, 40.0, 30.0),
        ),
        description={
            "Name": "fCAL",
            "Type": "Multi-N",
            "Version": "2.0",
            "WiringVersion": "2.0",
            "Institution": "Queen's University PerkLab",
        },
    )


def fcal31() -> PhantomGeometry:
    """The fCal 3.1 phantom, Triple-N wiring (z = -20, -30, -40 mm), body of ``fCal_3.1.stl``."""
    grids = []
    for y in (0.0, 40.0):
        grids.append(
            (
                _grid(y, origin_x_mm=0.0, origin_z_mm=20.0, pitch_mm=5.0, rows=range(1, 6)),
                _grid(y, origin_x_mm=-40.0, origin_z_mm=-20.0, pitch_mm=10.0, rows=range(6, 15)),
            )
        )
    front, back = _walls(grids[0], grids[1], 10.0)
    return PhantomGeometry.create(
        name="fcal-3.1",
        front=front,
        back=back,
        patterns=[
            ("7:G6_g6", "8:J6_g6", "9:J6_j6"),
            ("4:G7_g7", "5:G7_j7", "6:J7_j7"),
            ("1:H8_h8", "2:J8_h8", "3:J8_j8"),
        ],
        landmarks=_landmarks(
            [
                ("#1", (145.5, -5.0, 15.5)),
                ("#2", (145.5, -5.0, -39.5)),
                ("#3", (145.1, -5.0, -114.5)),
                ("#4", (145.1, 45.0, 20.5)),
                ("#5", (145.1, 45.0, -9.5)),
                ("#6", (145.1, 45.0, -114.5)),
                ("#7", (-73.0, 45.0, 20.5)),
                ("#8", (-73.0, 45.0, -9.5)),
                ("#9", (-73.0, 45.0, -114.5)),
                ("#10", (-73.0, -5.0, 20.5)),
                ("#11", (-73.0, -5.0, -39.5)),
                ("#12", (-73.4, -5.0, -104.5)),
            ]
        ),
        body=FrameBody.create(
            outer_min_mm=(FCAL31_X_MIN_MM, -10.0, -119.5),
            outer_max_mm=(FCAL31_X_MAX_MM, 50.0, 30.5),
            cavity_min_mm=(FCAL31_X_MIN_MM + FCAL31_END_BLOCK_MM, 0.0, -119.5),
            cavity_max_mm=(FCAL31_X_MAX_MM - FCAL31_END_BLOCK_MM, 40.0, 30.5),
        ),
        description={
            "Name": "fCAL",
            "Type": "Triple-N",
            "Version": "3.0",
            "WiringVersion": "1.0",
            "Institution": "Queen's University PerkLab",
        },
        style="fcal-3.1",
    )


def builtin_phantom(name: str) -> PhantomGeometry:
    """The built-in phantom ``name`` (``"fcal-2.0"``, ``"fcal-3.1"``: the ``builtins`` of
    :data:`uscal.phantoms.registry.PHANTOM_STYLES`).

    Returns
    -------
    PhantomGeometry
        Hole grids, wiring, landmarks and body; ``.definition`` is the PLUS
        ``PhantomDefinition`` (equal to the one of the matching PLUS config).

    Raises
    ------
    InputError
        Unknown name (the message lists the built-in names).

    Examples
    --------
    >>> phantom = builtin_phantom("fcal-2.0")
    >>> phantom.definition.wire_names[:3]
    ('7:G1_g1', '8:L1_h1', '9:M1_m1')
    >>> phantom.definition.wires[1].front_mm.tolist()
    [55.0, 0.0, 20.0]
    """
    return builtin_factory(name)()
