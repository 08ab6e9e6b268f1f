"""Writing PLUS XML: the one place where uscal's PLUS files get their header, layout and write.

Every PLUS XML file uscal writes goes through :func:`write_plus_xml`: the
phantom definition (:func:`uscal.phantoms.write_phantom_definition`), the
device-set config of a simulated capture (:func:`uscal.simulate.write_simulated_capture`),
the stylus and phantom registration configs (``uscal pivot`` / ``uscal
register-phantom``), the calibrated config of ``uscal nwire --plus-xml`` and
``<CoordinateDefinitions>`` (:func:`uscal.trackers.repository.write_coordinate_definitions`).
So they all look as PLUS's own ``vtkPlusConfig`` files look:

- the declaration ``<?xml version="1.0" encoding="utf-8"?>``, then optional
  comments (generator, parameters), then the element;
- two-space indentation, one element per line, a final newline;
- written whole or not at all (:func:`uscal._files.atomic_output`, which
  joins the command's output transaction), never half a file.

A device-set config's root is ``<PlusConfiguration version="2.1">``
(:func:`plus_configuration`); a ``<Transform From= To= Matrix= Error= Date=/>``
of ``<CoordinateDefinitions>`` is built by :func:`transform_element`, with the
matrix as the shortest text that reads back to the same doubles.

Examples
--------
>>> import numpy as np
>>> root = plus_configuration()
>>> defs = ET.SubElement(root, "CoordinateDefinitions")
>>> defs.append(transform_element("StylusTip", "Stylus", np.eye(4), error=0.25))
>>> print(plus_xml_text(root), end="")
<?xml version="1.0" encoding="utf-8"?>
<PlusConfiguration version="2.1">
  <CoordinateDefinitions>
    <Transform From="StylusTip" To="Stylus" Matrix="1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1" Error="0.25" />
  </CoordinateDefinitions>
</PlusConfiguration>
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence

from numpy.typing import ArrayLike

from uscal._files import atomic_output

__all__ = [
    "PLUS_CONFIGURATION_VERSION",
    "XML_DECLARATION",
    "drop_blank_text",
    "plus_configuration",
    "plus_xml_text",
    "transform_element",
    "write_plus_xml",
]

XML_DECLARATION = '<?xml version="1.0" encoding="utf-8"?>\n'
"""The first line of every PLUS XML file uscal writes."""

PLUS_CONFIGURATION_VERSION = "2.1"
"""The ``version`` of ``<PlusConfiguration>`` (PLUS 2.x device-set configs)."""


def plus_configuration() -> ET.Element:
    """An empty PLUS device-set root, ``<PlusConfiguration version="2.1">``."""
    return ET.Element("PlusConfiguration", {"version": PLUS_CONFIGURATION_VERSION})


def transform_element(
    from_frame: str,
    to_frame: str,
    matrix: ArrayLike,
    *,
    error: float | None = None,
    date: str | None = None,
) -> ET.Element:
    """A ``<Transform>`` of PLUS's ``<CoordinateDefinitions>``, ``from_frame`` -> ``to_frame``.

    Parameters
    ----------
    from_frame, to_frame : PLUS frame names (``StylusTip``, ``Stylus``): the
        matrix maps points of ``from_frame`` into ``to_frame``.
    matrix : (4, 4) array_like of float, mm; written row by row with the
        shortest text that reads back to the same doubles
        (:func:`uscal.trackers.io.format_number`).
    error : the ``Error`` attribute (mm), left out when None.
    date : the ``Date`` attribute as given, left out when None.
    """
    import numpy as np

    from uscal.trackers.io import format_number

    attrs = {
        "From": from_frame,
        "To": to_frame,
        "Matrix": " ".join(format_number(float(v)) for v in np.asarray(matrix).ravel()),
    }
    if error is not None:
        attrs["Error"] = format_number(float(error))
    if date is not None:
        attrs["Date"] = date
    return ET.Element("Transform", attrs)


def drop_blank_text(root: ET.Element) -> None:
    """Remove whitespace-only text and tails under ``root`` (in place).

    A file read back keeps its own line breaks as text; without them
    :func:`plus_xml_text` lays the copied elements out like new ones (an empty
    leaf is written ``<X />``).
    """
    for item in root.iter():
        if item.text is not None and not item.text.strip():
            item.text = None
        if item.tail is not None and not item.tail.strip():
            item.tail = None


def plus_xml_text(root: ET.Element, *, comments: Sequence[str] = ()) -> str:
    """The text of a PLUS XML file holding ``root`` (indents ``root`` in place).

    Parameters
    ----------
    root : the element written (``<PlusConfiguration>``, ``<PhantomDefinition>``,
        ``<CoordinateDefinitions>``).
    comments : lines written as XML comments between the declaration and the
        element (``--`` becomes ``- -``, which a comment may not hold).
    """
    ET.indent(root, space="  ")
    lines = [XML_DECLARATION]
    lines.extend(f"<!-- {line.replace('--', '- -')} -->\n" for line in comments)
    lines.append(ET.tostring(root, encoding="unicode"))
    lines.append("\n")
    return "".join(lines)


def write_plus_xml(
    root: ET.Element, path: str | os.PathLike[str], *, comments: Sequence[str] = ()
) -> None:
    """Write ``root`` as a PLUS XML file (:func:`plus_xml_text`), atomically.

    The file appears whole or not at all (:func:`uscal._files.atomic_output`:
    inside a command's output transaction it is committed with the others).
    """
    text = plus_xml_text(root, comments=comments)
    with atomic_output(path) as handle:
        handle.write(text)
