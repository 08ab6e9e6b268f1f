"""Custom phantoms from JSON/YAML specs, and the errors that name the wire at fault."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from uscal._errors import ConfigError, PhantomGeometryError
from uscal.phantoms.builtin import builtin_phantom
from uscal.phantoms.spec import phantom_from_spec, read_phantom_spec

# fCal 2.0 written as a spec: must give the built-in's definition
FCAL20_SPEC = {
    "name": "fcal-2.0-copy",
    "walls": {"front_y_mm": 0, "back_y_mm": 40, "thickness_mm": 10},
    "grids": [
        {
            "columns": "ABCDEFGHIJKLMNOPQ",
            "rows": [1, 2, 3, 4, 5],
            "origin_mm": [0, 20],
            "pitch_mm": 5,
        }
    ],
    "wiring": [
        ["7:G1_g1", "8:L1_h1", "9:M1_m1"],
        ["4:G3_g3", "5:H3_l3", "6:M3_m3"],
        ["1:H5_h5", "2:L5_i5", "3:M5_m5"],
    ],
    "landmarks": {
        "#1": [104.3, 5.0, 20.0],
        "#2": [104.3, 45.0, 20.0],
        "#3": [104.3, 45.0, 0.0],
        "#4": [104.3, -5.0, 0.0],
        "#5": [-34.3, 45.0, 15.0],
        "#6": [-34.3, -5.0, 20.0],
        "#7": [-34.3, -5.0, 0.0],
        "#8": [-34.3, 45.0, 0.0],
    },
    "body": {"x_mm": [-35, 105], "z_mm": [-5, 30], "end_block_mm": 15},
    "description": {
        "Name": "fCAL",
        "Type": "Multi-N",
        "Version": "2.0",
        "WiringVersion": "2.0",
        "Institution": "Queen's University PerkLab",
    },
}


def _spec(**changes: object) -> dict:
    spec = json.loads(json.dumps(FCAL20_SPEC))
    spec.update(changes)
    return spec


def test_spec_reproduces_fcal20() -> None:
    phantom = phantom_from_spec(FCAL20_SPEC)
    assert phantom.definition == builtin_phantom("fcal-2.0").definition
    np.testing.assert_array_equal(phantom.body.outer_min_mm, [-35, -10, -5])


def test_thesis_five_row_layout_from_yaml(tmp_path: Path) -> None:
    # one N-wire per row on all five rows of the fCal 2.0 grid, default body
    wiring = [
        [
            f"{3 * r + 1}:G{r + 1}_g{r + 1}",
            f"{3 * r + 2}:L{r + 1}_h{r + 1}",
            f"{3 * r + 3}:M{r + 1}_m{r + 1}",
        ]
        for r in range(5)
    ]
    spec = {"name": "five-rows", "grids": FCAL20_SPEC["grids"], "wiring": wiring}
    path = tmp_path / "five.yaml"
    path.write_text(yaml.safe_dump(spec))
    phantom = read_phantom_spec(path)
    assert len(phantom.definition.patterns) == 5
    np.testing.assert_array_equal(phantom.body.outer_min_mm, [-20.0, -10.0, -5.0])
    np.testing.assert_array_equal(phantom.body.outer_max_mm, [100.0, 50.0, 30.0])


@pytest.mark.parametrize(
    ("changes", "error", "match"),
    [
        (
            {"wiring": [["1:G1_g1", "2:L1_h1", "3:Z1_z1"]]},
            PhantomGeometryError,
            r"wire 3:Z1_z1: front hole Z1 is not on the front wall",
        ),
        (
            {"wiring": [["1:G1_g1", "2:L1_h1", "3:M1_n1"]]},
            PhantomGeometryError,
            r"side wires 1:G1_g1 and 3:M1_n1 are not parallel",
        ),
        (
            {"wiring": [["1:G1_g1", "2:L1_h2", "3:M1_m1"]]},
            PhantomGeometryError,
            r"diagonal wire 2:L1_h2 does not meet the line of side wire",
        ),
        (
            {"wiring": [["1:G1_g1", "2:L1_h1", "3:M1_m1"], ["4:G3_g3", "5:H3_l4", "6:M4_m4"]]},
            PhantomGeometryError,
            r"wire 5:H3_l4",
        ),
        (
            {"body": {"x_mm": [40, 105], "z_mm": [-5, 30], "end_block_mm": 15}},
            PhantomGeometryError,
            r"wire 7:G1_g1: its front end point \(30, 0, 20\) is outside the "
            r"body: x must be within 56\.\.89 mm",
        ),
        (
            {"body": {"x_mm": [-35, 105], "z_mm": [5, 30]}},
            PhantomGeometryError,
            r"wire 1:H5_h5: its front end point \(35, 0, 0\) is outside the body",
        ),
        (
            {"wiring": [["1:G1_g1", "2:L1_h1"]]},
            PhantomGeometryError,
            r"pattern 1: an N-wire has exactly 3 wires",
        ),
        ({"colour": "red"}, ConfigError, r"spec: unknown key\(s\) colour"),
        ({"landmarks": {"#1": [104.3, 5.0]}}, ConfigError, r"landmark #1 must be a list of 3"),
        (
            {"landmarks": {"#1": [110.0, 5.0, 20.0]}},
            PhantomGeometryError,
            r"landmark #1: its divot tip .*outside the body",
        ),
        (
            {"grids": [{"columns": "AAB", "rows": [1], "origin_mm": [0, 0], "pitch_mm": 5}]},
            PhantomGeometryError,
            r"grids\[1\]: hole grid: columns must be distinct letters",
        ),
    ],
)
def test_bad_specs_name_the_wire(tmp_path: Path, changes: dict, error: type, match: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_spec(**changes)))
    with pytest.raises(error, match=match) as info:
        read_phantom_spec(path)
    assert str(info.value).startswith(f"{path}: ")


def test_non_parallel_pattern_planes_are_refused() -> None:
    # a pattern tilted out of the z = const planes: its side wires run from row 3 to row 4
    wiring = [["1:G1_g1", "2:L1_h1", "3:M1_m1"], ["4:G3_g4", "5:H3_l4", "6:M3_m4"]]
    with pytest.raises(
        PhantomGeometryError,
        match=r"pattern 2 \(4:G3_g4, 5:H3_l4, 6:M3_m4\): its plane is not parallel",
    ):
        phantom_from_spec(_spec(wiring=wiring))


def test_unreadable_specs(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match=r"bad\.json: not JSON"):
        read_phantom_spec(bad)
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("grids: [unclosed")
    with pytest.raises(ConfigError, match=r"bad\.yaml: not valid YAML"):
        read_phantom_spec(bad_yaml)
    with pytest.raises(ConfigError, match=r"missing\.json: no such file"):
        read_phantom_spec(tmp_path / "missing.json")
