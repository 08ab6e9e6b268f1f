"""PLUS PhantomDefinition XML: reading both shared configs, errors, round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uscal._errors import ConfigError, PhantomGeometryError
from uscal.phantoms.model import NWirePattern, PhantomDefinition, Wire
from uscal.phantoms.plus_xml import read_phantom_definition, write_phantom_definition

FCAL20_WIRES = (
    "7:G1_g1",
    "8:L1_h1",
    "9:M1_m1",
    "4:G3_g3",
    "5:H3_l3",
    "6:M3_m3",
    "1:H5_h5",
    "2:L5_i5",
    "3:M5_m5",
)


def test_reads_fcal20_config(fcal20_config_path: Path) -> None:
    d = read_phantom_definition(fcal20_config_path)
    assert d.wire_names == FCAL20_WIRES
    assert d.description["WiringVersion"] == "2.0"
    np.testing.assert_array_equal(d.wires[1].front_mm, [55.0, 0.0, 20.0])
    np.testing.assert_array_equal(d.wires[1].back_mm, [35.0, 40.0, 20.0])
    assert len(d.landmarks) == 8
    np.testing.assert_array_equal(d.landmarks[4].position_mm, [-34.3, 45.0, 15.0])
    # the virtual intersections PLUS uses for fCal 2.0 (plus-calibration-notes 2.1)
    np.testing.assert_allclose(d.patterns[2].intersection_a_mm, [35, 160 / 3, 0], atol=1e-9)
    np.testing.assert_allclose(d.patterns[2].intersection_b_mm, [60, -40 / 3, 0], atol=1e-9)


def test_reads_fcal3_config(fcal3_config_path: Path) -> None:
    d = read_phantom_definition(fcal3_config_path)
    assert d.wire_names[:3] == ("7:G6_g6", "8:J6_g6", "9:J6_j6")
    assert len(d.patterns) == 3 and len(d.landmarks) == 12
    np.testing.assert_array_equal(d.landmarks[11].position_mm, [-73.4, -5.0, -104.5])
    assert d.description["Type"] == "Triple-N"


@pytest.mark.parametrize("which", ["fcal20_config_path", "fcal3_config_path"])
def test_round_trip_of_shared_configs(
    which: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    original = read_phantom_definition(request.getfixturevalue(which))
    out = tmp_path / "definition.xml"
    write_phantom_definition(original, out, comments=["generated -- by a test"])
    again = read_phantom_definition(out)
    assert again == original
    # and writing the re-read definition gives the same bytes
    out2 = tmp_path / "definition2.xml"
    write_phantom_definition(again, out2, comments=["generated -- by a test"])
    assert out2.read_bytes() == out.read_bytes()


def _bare(patterns_xml: str, landmarks_xml: str = "") -> str:
    return (
        f"<PhantomDefinition><Geometry>{patterns_xml}{landmarks_xml}</Geometry></PhantomDefinition>"
    )


def _pattern(*wires: tuple[str, str, str]) -> str:
    body = "".join(
        f'<Wire Name="{n}" EndPointFront="{f}" EndPointBack="{b}"/>' for n, f, b in wires
    )
    return f'<Pattern Type="NWire">{body}</Pattern>'


GOOD = (
    ("1:A1_a1", "0 0 0", "0 40 0"),
    ("2:C1_a1", "20 0 0", "0 40 0"),
    ("3:C1_c1", "20 0 0", "20 40 0"),
)


def test_reads_bare_definition(tmp_path: Path) -> None:
    path = tmp_path / "bare.xml"
    path.write_text(_bare(_pattern(*GOOD)))
    d = read_phantom_definition(path)
    assert d.wire_names == ("1:A1_a1", "2:C1_a1", "3:C1_c1")
    assert d.landmarks == () and d.description == {}


@pytest.mark.parametrize(
    ("xml", "error", "match"),
    [
        ("<PlusConfiguration/>", ConfigError, r"bad\.xml: no <PhantomDefinition> element"),
        ("<PhantomDefinition/>", ConfigError, r"bad\.xml: <PhantomDefinition> has no <Geometry>"),
        (
            "<PhantomDefinition><Geometry/></PhantomDefinition>",
            ConfigError,
            r"bad\.xml: <Geometry> has no <Pattern>",
        ),
        (
            _bare(_pattern(*GOOD[:2])),
            ConfigError,
            r"bad\.xml: pattern 1: an N-wire pattern needs exactly 3 <Wire> elements .* got 2",
        ),
        (_bare(_pattern(*GOOD, GOOD[0])), ConfigError, r"exactly 3 <Wire> elements .* got 4"),
        (
            _bare(_pattern(GOOD[0], ("2:C1_a1", "20 zero 0", "0 40 0"), GOOD[2])),
            ConfigError,
            r"bad\.xml: wire 2:C1_a1: EndPointFront is not numeric: '20 zero 0'",
        ),
        (
            _bare(_pattern(GOOD[0], ("2:C1_a1", "20 0", "0 40 0"), GOOD[2])),
            ConfigError,
            r"bad\.xml: wire 2:C1_a1: EndPointFront must be 3 numbers",
        ),
        (
            _bare(_pattern(GOOD[0], GOOD[1], ("3:C1_c1", "20 0 0", "nan 40 0"))),
            ConfigError,
            r"wire 3:C1_c1: EndPointBack is not finite",
        ),
        (
            _bare(_pattern(*GOOD), '<Landmarks><Landmark Name="#1" Position="1 2"/></Landmarks>'),
            ConfigError,
            r"bad\.xml: landmark #1: Position must be 3 numbers",
        ),
        (
            _bare(_pattern(GOOD[0], GOOD[1], ("3:C1_c1", "20 0 0", "25 40 0"))),
            PhantomGeometryError,
            r"bad\.xml: pattern 1 .*: side wires 1:A1_a1 and 3:C1_c1 are not parallel",
        ),
        (
            _bare(_pattern(GOOD[0], ("2:C1_a1", "20 0 1", "0 40 0"), GOOD[2])),
            PhantomGeometryError,
            r"bad\.xml: pattern 1 .*: diagonal wire 2:C1_a1 does not meet the line of side wire",
        ),
        (
            _bare(_pattern(GOOD[0], ("2:C1_a1", "20 0 0", "20 40 0"), GOOD[2])),
            PhantomGeometryError,
            r"diagonal wire 2:C1_a1 is parallel to side wire 1:A1_a1",
        ),
        (
            _bare('<Pattern Type="CoplanarParallelWires"/>'),
            ConfigError,
            r"pattern 1: Type must be 'NWire'",
        ),
        ("<PhantomDefinition>", ConfigError, r"bad\.xml: not a valid XML file"),
    ],
)
def test_errors_start_with_the_file_name(tmp_path: Path, xml: str, error: type, match: str) -> None:
    path = tmp_path / "bad.xml"
    path.write_text(xml)
    with pytest.raises(error, match=match) as info:
        read_phantom_definition(path)
    assert str(info.value).startswith(str(path))


def test_coplanarity_is_checked(tmp_path: Path) -> None:
    # wire 3 tilts by 5e-4 rad (within PLUS's parallel tolerance) and the diagonal joins
    # the two side wires' front/back end points, so it meets both lines; the back end
    # point of wire 3 is 0.02 mm off the pattern's plane
    path = tmp_path / "tilted.xml"
    path.write_text(
        _bare(
            _pattern(
                ("1:A1_a1", "0 0 0", "0 40 0"),
                ("2:C1_a1", "20 0 0", "0 40 0"),
                ("3:C1_c1", "20 0 0", "20 40 0.02"),
            )
        )
    )
    with pytest.raises(
        PhantomGeometryError, match=r"tilted\.xml: pattern 1 .*: wire 3:C1_c1 is not in the plane"
    ):
        read_phantom_definition(path)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match=r"nowhere\.xml: no such file"):
        read_phantom_definition("nowhere.xml")


def test_writer_refuses_bad_geometry_and_leaves_no_file(tmp_path: Path) -> None:
    w1 = Wire("1", np.array([0.0, 0, 0]), np.array([0.0, 40, 0]))
    w2 = Wire("2", np.array([20.0, 0, 0]), np.array([0.0, 40, 0]))
    w3 = Wire("3", np.array([20.0, 0, 0]), np.array([30.0, 40, 0]))
    bad = PhantomDefinition(patterns=(NWirePattern((w1, w2, w3)),))
    out = tmp_path / "out.xml"
    with pytest.raises(PhantomGeometryError, match="side wires 1 and 3 are not parallel"):
        write_phantom_definition(bad, out)
    assert list(tmp_path.iterdir()) == []
