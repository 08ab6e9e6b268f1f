"""PLUS ``<PhantomDefinition>`` XML: read it into a :class:`PhantomDefinition`, write it.

The format (PLUS ``docs/algorithms/AlgorithmProbeCalibration.md``, parsed by
``PlusFidPatternRecognition::ReadPhantomDefinition``)::

    <PhantomDefinition>
      <Description Name="fCAL" Type="Multi-N" Version="2.0" WiringVersion="2.0"
                   Institution="..."/>
      <Geometry>
        <Pattern Type="NWire">
          <Wire Name="7:G1_g1" EndPointFront="30.0 0.0 20.0" EndPointBack="30.0 40.0 20.0"/>
          ... exactly 3 wires: side, diagonal, side ...
        </Pattern>
        ...
        <Landmarks> <Landmark Name="#1" Position="104.3 5.0 20.0"/> ... </Landmarks>
      </Geometry>
    </PhantomDefinition>

All coordinates are mm in the ``Phantom`` frame. The element may be the root
of the file (a bare definition) or sit anywhere inside a PLUS device-set
configuration (``<PlusConfiguration>``). ``<Planes>`` and ``<References>`` (used
only by PLUS's experimental linear-object registration) are not read.

The reader applies PLUS's checks (see :mod:`uscal.phantoms._checks`): side
wires parallel, the diagonal meets both side wires' lines, each pattern's end
points coplanar.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from uscal._errors import ConfigError, PhantomGeometryError
from uscal.phantoms._checks import check_definition
from uscal.phantoms.model import Landmark, NWirePattern, PhantomDefinition, Wire
from uscal.trackers.plus_config import write_plus_xml

__all__ = [
    "DESCRIPTION_ATTRIBUTES",
    "parse_phantom_definition",
    "phantom_definition_to_xml",
    "read_phantom_definition",
    "write_phantom_definition",
]

DESCRIPTION_ATTRIBUTES = ("Name", "Type", "Version", "WiringVersion", "Institution")
"""The attributes of ``<Description>``, in the order PLUS files write them."""


def _point(text: str | None, what: str) -> NDArray[np.float64]:
    """Parse ``"x y z"`` into a (3,) float array; ConfigError naming ``what`` otherwise."""
    if text is None:
        raise ConfigError(f"{what} is missing")
    parts = text.split()
    if len(parts) != 3:
        raise ConfigError(f"{what} must be 3 numbers 'x y z' in mm, got {text.strip()!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(f"{what} is not numeric: {text.strip()!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{what} is not finite: {text.strip()!r}")
    point = np.array(values, dtype=np.float64)
    point.flags.writeable = False
    return point


def parse_phantom_definition(element: ET.Element) -> PhantomDefinition:
    """Build a :class:`PhantomDefinition` from a ``<PhantomDefinition>`` element.

    Parameters
    ----------
    element : the ``<PhantomDefinition>`` element (or an ancestor that holds one).

    Returns
    -------
    PhantomDefinition
        Patterns and wires in file order (PLUS order), landmarks in file order,
        the ``<Description>`` attributes.

    Raises
    ------
    ConfigError
        Missing elements or attributes, a pattern without exactly 3 wires,
        non-numeric points (the message names the wire or landmark).
    PhantomGeometryError
        A pattern that breaks one of PLUS's geometry rules.
    """
    if element.tag != "PhantomDefinition":
        found = element.find(".//PhantomDefinition")
        if found is None:
            raise ConfigError(f"no <PhantomDefinition> element (root is <{element.tag}>)")
        element = found
    description_el = element.find("Description")
    description: dict[str, str] = {}
    if description_el is not None:
        description = {k: v for k, v in description_el.attrib.items()}
    geometry = element.find("Geometry")
    if geometry is None:
        raise ConfigError("<PhantomDefinition> has no <Geometry> element")
    pattern_elements = geometry.findall("Pattern")
    if not pattern_elements:
        raise ConfigError("<Geometry> has no <Pattern> element")
    patterns = []
    for index, pattern_el in enumerate(pattern_elements, start=1):
        kind = pattern_el.get("Type")
        if kind != "NWire":
            raise ConfigError(
                f"pattern {index}: Type must be 'NWire' (uscal handles N-wire phantoms), "
                f"got {kind!r}"
            )
        wire_elements = pattern_el.findall("Wire")
        if len(wire_elements) != 3:
            raise ConfigError(
                f"pattern {index}: an N-wire pattern needs exactly 3 <Wire> elements "
                f"(side, diagonal, side), got {len(wire_elements)}"
            )
        wires = []
        for position, wire_el in enumerate(wire_elements, start=1):
            name = wire_el.get("Name")
            if not name:
                raise ConfigError(f"pattern {index}, wire {position}: Name is missing")
            front = _point(wire_el.get("EndPointFront"), f"wire {name}: EndPointFront")
            back = _point(wire_el.get("EndPointBack"), f"wire {name}: EndPointBack")
            wires.append(Wire(name=name, front_mm=front, back_mm=back))
        patterns.append(NWirePattern(wires=(wires[0], wires[1], wires[2])))
    landmarks = []
    landmarks_el = geometry.find("Landmarks")
    if landmarks_el is not None:
        for position, landmark_el in enumerate(landmarks_el.findall("Landmark"), start=1):
            name = landmark_el.get("Name")
            if not name:
                raise ConfigError(f"landmark {position}: Name is missing")
            point = _point(landmark_el.get("Position"), f"landmark {name}: Position")
            landmarks.append(Landmark(name=name, position_mm=point))
    definition = PhantomDefinition(
        patterns=tuple(patterns), landmarks=tuple(landmarks), description=description
    )
    check_definition(definition)
    return definition


def read_phantom_definition(path: str | os.PathLike[str]) -> PhantomDefinition:
    """Read the ``<PhantomDefinition>`` of a PLUS device-set config or a bare definition.

    Parameters
    ----------
    path : a PLUS ``PlusDeviceSet_*.xml`` configuration, or an XML file whose
        root is ``<PhantomDefinition>``.

    Returns
    -------
    PhantomDefinition
        Wire end points and landmarks in the Phantom frame, mm, in file order.

    Raises
    ------
    ConfigError
        The file is missing or not XML, or its definition is incomplete or
        malformed; the message starts with the file name.
    PhantomGeometryError
        The definition breaks PLUS's geometry rules (side wires not parallel,
        diagonal missing a side wire's line, pattern not coplanar); the message
        starts with the file name and names the wires.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> xml = '''<PhantomDefinition><Geometry><Pattern Type="NWire">
    ...   <Wire Name="1:A1_a1" EndPointFront="0 0 0" EndPointBack="0 40 0"/>
    ...   <Wire Name="2:B1_a1" EndPointFront="10 0 0" EndPointBack="0 40 0"/>
    ...   <Wire Name="3:B1_b1" EndPointFront="10 0 0" EndPointBack="10 40 0"/>
    ... </Pattern></Geometry></PhantomDefinition>'''
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = pathlib.Path(tmp) / "n.xml"
    ...     _ = path.write_text(xml)
    ...     read_phantom_definition(path).wire_names
    ('1:A1_a1', '2:B1_a1', '3:B1_b1')
    """
    from uscal._readers import read_xml

    path = Path(path)
    root = read_xml(path, error=ConfigError)
    try:
        return parse_phantom_definition(root)
    except PhantomGeometryError as exc:
        raise PhantomGeometryError(f"{path}: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _format_point(point: NDArray[np.float64]) -> str:
    # repr of a float is the shortest text that reads back to the same float
    return " ".join(repr(float(v)) for v in point)


def phantom_definition_to_xml(definition: PhantomDefinition) -> ET.Element:
    """The ``<PhantomDefinition>`` element of ``definition`` (exact float text)."""
    root = ET.Element("PhantomDefinition")
    if definition.description:
        ordered = {
            k: definition.description[k]
            for k in DESCRIPTION_ATTRIBUTES
            if k in definition.description
        }
        ordered.update({k: v for k, v in definition.description.items() if k not in ordered})
        ET.SubElement(root, "Description", ordered)
    geometry = ET.SubElement(root, "Geometry")
    for pattern in definition.patterns:
        pattern_el = ET.SubElement(geometry, "Pattern", {"Type": "NWire"})
        for wire in pattern.wires:
            ET.SubElement(
                pattern_el,
                "Wire",
                {
                    "Name": wire.name,
                    "EndPointFront": _format_point(wire.front_mm),
                    "EndPointBack": _format_point(wire.back_mm),
                },
            )
    if definition.landmarks:
        landmarks_el = ET.SubElement(geometry, "Landmarks")
        for landmark in definition.landmarks:
            ET.SubElement(
                landmarks_el,
                "Landmark",
                {"Name": landmark.name, "Position": _format_point(landmark.position_mm)},
            )
    ET.indent(root, space="  ")
    return root


def write_phantom_definition(
    definition: PhantomDefinition,
    path: str | os.PathLike[str],
    *,
    comments: Sequence[str] = (),
) -> None:
    """Write ``definition`` as a bare PLUS ``<PhantomDefinition>`` XML file, atomically.

    The element can be pasted into a PLUS device-set configuration as it is.
    Coordinates are written as the shortest decimal text that reads back to
    the same float, so :func:`read_phantom_definition` returns equal end points.

    Parameters
    ----------
    definition : the phantom definition (checked with PLUS's rules first).
    path : the output ``.xml`` file.
    comments : lines written as an XML comment before the element (e.g. the
        generator and its parameters).

    Raises
    ------
    PhantomGeometryError
        ``definition`` breaks PLUS's geometry rules (nothing is written).
    """
    check_definition(definition)
    write_plus_xml(phantom_definition_to_xml(definition), path, comments=comments)
