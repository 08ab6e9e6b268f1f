"""PLUS XML writing has one home: every writer's file has the same header, layout and atomicity."""

from __future__ import annotations

import types
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from uscal._files import outputs
from uscal.calib import read_calibration_config, write_plus_config
from uscal.calib.stylus.io import (
    StylusTipTransform,
    write_pivot_plus_xml,
    write_registration_plus_xml,
)
from uscal.phantoms import builtin_phantom, read_phantom_definition, write_phantom_definition
from uscal.simulate.nwire import simulate_nwire_capture, write_simulated_capture
from uscal.trackers.plus_config import (
    XML_DECLARATION,
    drop_blank_text,
    plus_configuration,
    plus_xml_text,
    transform_element,
    write_plus_xml,
)
from uscal.trackers.repository import (
    TransformRepository,
    read_coordinate_definitions,
    write_coordinate_definitions,
)

TIP_TO_STYLUS = np.array(
    [[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, -2.25], [0.0, 0.0, 1.0, 160.125], [0, 0, 0, 1.0]]
)


def _phantom(folder: Path) -> Path:
    path = folder / "phantom.xml"
    write_phantom_definition(builtin_phantom("fcal-2.0").definition, path)
    return path


def _pivot(folder: Path) -> Path:
    path = folder / "pivot.xml"
    write_pivot_plus_xml(path, TIP_TO_STYLUS, 0.25)
    return path


def _registration(folder: Path) -> Path:
    path = folder / "registration.xml"
    write_registration_plus_xml(
        path,
        np.eye(4),
        0.5,
        phantom=builtin_phantom("fcal-2.0").definition,
        stylus_tip=StylusTipTransform(TIP_TO_STYLUS),
    )
    return path


def _coordinates(folder: Path) -> Path:
    path = folder / "coords.xml"
    repo = TransformRepository().set_transform("StylusTipToStylus", TIP_TO_STYLUS)
    write_coordinate_definitions(repo, path)
    return path


def _simulated(folder: Path) -> Path:
    capture = simulate_nwire_capture(builtin_phantom("fcal-2.0"), n_frames=2, seed=3)
    return write_simulated_capture(capture, folder / "sim").config


def _exported(folder: Path) -> Path:
    config = read_calibration_config(_simulated(folder))
    image_to_probe = np.diag([0.2, 0.21, 1.0, 1.0])
    metrics = types.SimpleNamespace(pre3d=types.SimpleNamespace(mean_mm=0.75))
    result = types.SimpleNamespace(  # the fields write_plus_config reads
        image_to_probe=image_to_probe,
        phantom_to_reference=config.phantom_to_reference,
        calibration=metrics,
        validation=None,
    )
    path = folder / "calibrated.xml"
    write_plus_config(result, config, path)  # type: ignore[arg-type]
    return path


WRITERS: dict[str, Callable[[Path], Path]] = {
    "phantom definition": _phantom,
    "stylus pivot": _pivot,
    "phantom registration": _registration,
    "coordinate definitions": _coordinates,
    "simulated config": _simulated,
    "--plus-xml export": _exported,
}


@pytest.mark.parametrize("kind", list(WRITERS))
def test_every_writer_lays_its_file_out_as_plus_config_does(kind: str, tmp_path: Path) -> None:
    text = WRITERS[kind](tmp_path).read_text(encoding="utf-8")
    assert text.startswith(XML_DECLARATION)
    assert text.endswith(">\n") and not text.endswith("\n\n")
    root = ET.fromstring(text[len(XML_DECLARATION) :])
    drop_blank_text(root)
    assert plus_xml_text(root) == text  # same indentation, element per line, final newline
    assert "\t" not in text


def test_written_transforms_read_back_exactly(tmp_path: Path) -> None:
    matrix = TIP_TO_STYLUS.copy()
    matrix[:3, 3] = [0.1, 1.0 / 3.0, -123.456789012345]
    root = plus_configuration()
    defs = ET.SubElement(root, "CoordinateDefinitions")
    defs.append(transform_element("StylusTip", "Stylus", matrix, error=0.1, date="2026.01.01"))
    path = tmp_path / "c.xml"
    write_plus_xml(root, path)
    repo = read_coordinate_definitions(path)
    read, valid = repo.get_transform("StylusTipToStylus")
    assert valid and np.array_equal(read, matrix)
    element = ET.parse(path).getroot().find("CoordinateDefinitions/Transform")
    assert element is not None
    assert element.attrib == {
        "From": "StylusTip",
        "To": "Stylus",
        "Matrix": element.get("Matrix"),
        "Error": "0.1",
        "Date": "2026.01.01",
    }
    assert list(element.attrib) == ["From", "To", "Matrix", "Error", "Date"]  # PLUS's order
    assert "Error" not in transform_element("A", "B", np.eye(4)).attrib


def test_comments_go_between_declaration_and_element_and_stay_comments(tmp_path: Path) -> None:
    path = tmp_path / "phantom.xml"
    definition = builtin_phantom("fcal-3.1").definition
    write_phantom_definition(definition, path, comments=["made by a--b", "second"])
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[:4] == [
        XML_DECLARATION.strip(),
        "<!-- made by a- -b -->",
        "<!-- second -->",
        "<PhantomDefinition>",
    ]
    assert read_phantom_definition(path).wire_names == definition.wire_names


def test_a_failed_run_leaves_no_plus_file(tmp_path: Path) -> None:
    path = tmp_path / "out" / "config.xml"
    with pytest.raises(RuntimeError), outputs():
        write_plus_xml(plus_configuration(), path)
        raise RuntimeError("a later step of the run fails")
    assert not path.exists()
    write_plus_xml(plus_configuration(), path)
    assert path.read_text(encoding="utf-8") == (
        XML_DECLARATION + '<PlusConfiguration version="2.1" />\n'
    )
