"""The generated phantoms: printable, strung, landmarks in divots, fCal 3.1 = published shape.

These are the "must hold" properties of the phantom issue, checked on the
STL files that ``uscal phantom`` writes (see conftest.py), with trimesh.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from uscal._errors import InputError
from uscal.phantoms.cad import MIN_HOLE_DIAMETER_MM, check_hole_diameter
from uscal.phantoms.meshcheck import landmark_divots, surface_agreement, wire_clearance
from uscal.phantoms.plus_xml import read_phantom_definition

EXTENSION_MM = 0.3
# STL vertices are float32: at |x| ~ 150 mm one unit in the last place is 1.5e-5 mm
STL_PRECISION_MM = 1e-4


def _hits(mesh: trimesh.Trimesh, start: np.ndarray, stop: np.ndarray) -> int:
    """Triangles crossed by the segment start -> stop (rays cast with trimesh)."""
    direction = stop - start
    length = np.linalg.norm(direction)
    locations, _, _ = mesh.ray.intersects_location(
        start[None], (direction / length)[None], multiple_hits=True
    )
    if len(locations) == 0:
        return 0
    along = (locations - start) @ (direction / length)
    return int(np.count_nonzero((along >= -1e-9) & (along <= length + 1e-9)))


@pytest.fixture(scope="module")
def meshes(fcal20_generated, fcal31_generated) -> dict[str, trimesh.Trimesh]:
    return {g.geometry.name: trimesh.load(g.stl) for g in (fcal20_generated, fcal31_generated)}


def test_meshes_are_printable(generated, meshes) -> None:
    mesh = meshes[generated.geometry.name]
    assert mesh.is_watertight
    assert mesh.volume > 0
    for part in sorted(generated.parts.glob("*.stl")):
        piece = trimesh.load(part)
        assert piece.is_watertight, part.name
        assert piece.volume > 0, part.name


def test_every_wire_can_be_strung(generated, meshes) -> None:
    mesh = meshes[generated.geometry.name]
    definition = generated.geometry.definition
    for wire in definition.wires:
        d = wire.direction
        # the straight segment, extended 0.3 mm into both holes, crosses no solid
        assert (
            _hits(mesh, wire.front_mm - EXTENSION_MM * d, wire.back_mm + EXTENSION_MM * d) == 0
        ), wire.name
        # through each end point a hole runs right through its wall along the normal
        for wall, point in (
            (generated.geometry.front, wire.front_mm),
            (generated.geometry.back, wire.back_mm),
        ):
            n = wall.normal
            assert _hits(mesh, point - 1.0 * n, point + (wall.thickness_mm + 2.0) * n) == 0, (
                wire.name,
                wall.name,
            )
            # ... while 3 mm above the end point the same ray meets the wall (the test can fail)
            up = np.array([0.0, 0.0, 3.0])
            assert (
                _hits(mesh, point - 1.0 * n + up, point + (wall.thickness_mm + 2.0) * n + up) >= 2
            )
    assert all(check.ok for check in wire_clearance(mesh, generated.geometry))


def test_diagonal_wires_share_holes_on_fcal31(fcal31_generated) -> None:
    # fCal 3.1's diagonals start or end in a side wire's hole and bend at its inner edge
    holes = [(front, back) for _, front, back in fcal31_generated.geometry.wire_holes()]
    assert holes[1][1] == holes[0][1] and holes[1][0] == holes[2][0]


def test_end_points_equal_the_plus_definitions(generated, plus_dir: Path) -> None:
    config = {
        "fcal-2.0": "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml",
        "fcal-3.1": "PlusDeviceSet_fCal_Ultrasonix_C5-2_NDIPolaris_fCal3.xml",
    }
    plus = read_phantom_definition(plus_dir / config[generated.geometry.name])
    model = generated.geometry.definition
    written = read_phantom_definition(generated.definition)
    for other in (model, written):
        assert other.wire_names == plus.wire_names
        for a, b in zip(other.wires, plus.wires):
            np.testing.assert_allclose(a.front_mm, b.front_mm, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a.back_mm, b.back_mm, rtol=0, atol=1e-9)
        assert [lm.name for lm in other.landmarks] == [lm.name for lm in plus.landmarks]
        np.testing.assert_allclose(
            other.landmark_positions_mm, plus.landmark_positions_mm, rtol=0, atol=1e-9
        )
    assert model == plus and written == plus


def test_landmarks_lie_at_the_bottom_of_divots(generated, meshes) -> None:
    mesh = meshes[generated.geometry.name]
    positions = generated.geometry.definition.landmark_positions_mm
    # each landmark is on the surface ...
    _, distance, _ = trimesh.proximity.closest_point(mesh, positions)
    assert np.all(distance < STL_PRECISION_MM), distance
    # ... where a ray along the face normal first meets it, and the surface rises around it
    for check, (_normal, depth) in zip(
        landmark_divots(mesh, generated.geometry), generated.geometry.landmark_faces()
    ):
        assert check.tip_error_mm < STL_PRECISION_MM, check
        assert 0.2 < check.rim_rise_mm <= 0.25 + 1e-3, check  # 90 degree cone: rise = radius
        assert 0 < depth <= 1.0


def test_fcal31_matches_the_published_model(fcal31_generated, meshes, plus_dir: Path) -> None:
    published = trimesh.load(plus_dir / "fCal_3.1.stl")
    generated = meshes["fcal-3.1"]
    np.testing.assert_allclose(generated.bounds, published.bounds, rtol=0, atol=0.5)
    # 10000 points: the fractions (about 0.98) have a sampling sd of 0.14 %
    near_published = surface_agreement(
        generated, published, thresholds_mm=[0.5], n_points=10000, seed=1
    )
    near_generated = surface_agreement(
        published, generated, thresholds_mm=[1.0], n_points=10000, seed=2
    )
    assert near_published[0] >= 0.95, near_published
    assert near_generated[0] >= 0.90, near_generated


def test_fcal31_has_238_holes_per_plate_in_14_rows_and_17_columns(fcal31_generated) -> None:
    for wall in fcal31_generated.geometry.walls:
        holes = wall.holes()
        assert len(holes) == 238
        rows = {int(name[1:]) for name in holes}
        columns = {name[0] for name in holes}
        assert rows == set(range(1, 15)) and len(columns) == 17


def test_fcal31_parts_are_the_published_pieces(fcal31_generated) -> None:
    names = sorted(p.name for p in fcal31_generated.parts.glob("*.stl"))
    assert len(names) == 8
    assert "fcal-3.1-front-plate.stl" in names and "fcal-3.1-block-marked-upper.stl" in names
    total = sum(trimesh.load(p).volume for p in fcal31_generated.parts.glob("*.stl"))
    assert total == pytest.approx(trimesh.load(fcal31_generated.stl).volume, rel=1e-6)


def test_fcal20_body_has_the_documented_size(fcal20_generated, meshes) -> None:
    np.testing.assert_allclose(
        meshes["fcal-2.0"].bounds, [[-35, -10, -5], [105, 50, 30]], atol=1e-4
    )
    assert fcal20_generated.step is not None and fcal20_generated.step.stat().st_size > 0
    assert "watertight yes" in fcal20_generated.stdout


@pytest.mark.parametrize("diameter", [0.0, 0.3, MIN_HOLE_DIAMETER_MM - 0.01, 3.5])
def test_hole_diameter_must_be_printable(diameter: float) -> None:
    with pytest.raises(InputError, match=r"hole diameter must be within 0\.6\.\.3 mm"):
        check_hole_diameter(diameter)
