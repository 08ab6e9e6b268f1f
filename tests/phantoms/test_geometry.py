"""Hole grids, wiring and checks of the parametric phantom geometry; the built-ins."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uscal._errors import InputError, PhantomGeometryError
from uscal.phantoms.builtin import BUILTIN_NAMES, builtin_phantom
from uscal.phantoms.geometry import parse_wire_name
from uscal.phantoms.plus_xml import read_phantom_definition


def test_builtins_equal_the_plus_definitions(
    fcal20_config_path: Path, fcal3_config_path: Path
) -> None:
    assert builtin_phantom("fcal-2.0").definition == read_phantom_definition(fcal20_config_path)
    assert builtin_phantom("fcal-3.1").definition == read_phantom_definition(fcal3_config_path)
    assert builtin_phantom("fcal-2.0").definition != read_phantom_definition(fcal3_config_path)


def test_builtin_names() -> None:
    assert BUILTIN_NAMES == ("fcal-2.0", "fcal-3.1")
    with pytest.raises(InputError, match="unknown built-in phantom 'fcal-9'; choose one of"):
        builtin_phantom("fcal-9")


def test_hole_positions_follow_the_grid_formulas() -> None:
    fcal20 = builtin_phantom("fcal-2.0")
    for letter_index, letter in enumerate("ABCDEFGHIJKLMNOPQ"):
        for row in range(1, 6):
            expected = [5.0 * letter_index, 0.0, 5.0 * (5 - row)]
            np.testing.assert_array_equal(fcal20.front.hole(f"{letter}{row}"), expected)
            expected[1] = 40.0
            np.testing.assert_array_equal(fcal20.back.hole(f"{letter.lower()}{row}"), expected)
    fcal31 = builtin_phantom("fcal-3.1")
    np.testing.assert_array_equal(fcal31.front.hole("E14"), [0.0, 0.0, -100.0])  # x = 10 (E - E)
    np.testing.assert_array_equal(fcal31.back.hole("q6"), [120.0, 40.0, -20.0])
    np.testing.assert_array_equal(fcal31.front.hole("Q1"), [80.0, 0.0, 20.0])  # 5 mm block


def test_wire_names_and_unknown_holes() -> None:
    assert parse_wire_name("7:G1_g1") == ("G1", "g1")
    assert parse_wire_name("G1_g1") == ("G1", "g1")
    with pytest.raises(PhantomGeometryError, match="wire 7:G1-g1: the name must be"):
        parse_wire_name("7:G1-g1")
    with pytest.raises(PhantomGeometryError, match="front hole is written in upper case"):
        parse_wire_name("g1_G1")
    fcal20 = builtin_phantom("fcal-2.0")
    with pytest.raises(
        PhantomGeometryError,
        match=r"wire 1:Z9_z9: front hole Z9 is not on the front wall "
        r"\(columns A-Q rows 1-5\)",
    ):
        fcal20.front.hole("Z9", wire="1:Z9_z9")
    with pytest.raises(PhantomGeometryError, match="back hole G1 is not on the back wall"):
        fcal20.back.hole("G1")


def test_landmark_faces_and_depths() -> None:
    fcal20 = builtin_phantom("fcal-2.0")
    for lm, (normal, depth) in zip(fcal20.landmarks, fcal20.landmark_faces()):
        assert depth == pytest.approx(0.7, abs=1e-9)
        assert abs(normal[0]) == 1.0 and np.sign(normal[0]) == np.sign(lm.position_mm[0])
