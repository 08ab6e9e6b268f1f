"""PLUS ``<CoordinateDefinitions>``: read into and written from a transform repository.

The element holds ``<Transform From= To= Matrix= Error= Date=/>`` items, the
static edges of a :class:`~uscal.trackers.repository.TransformRepository`;
:func:`config_transform` checks each matrix by what its frames are.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import ConfigError, InputError, TransformCycleError
from uscal._validation import as_transform
from uscal.trackers._rigid import MAX_TRANSLATION_MM, invert, is_pixel_frame

if TYPE_CHECKING:
    from uscal.trackers.repository import TransformRepository

__all__ = [
    "config_transform",
    "coordinate_definitions_element",
    "read_coordinate_definitions",
    "write_coordinate_definitions",
]


def _find_coordinate_definitions(root: ET.Element) -> ET.Element | None:
    if root.tag == "CoordinateDefinitions":
        return root
    return root.find(".//CoordinateDefinitions")


def read_coordinate_definitions(
    source: str | os.PathLike[str] | ET.Element,
) -> TransformRepository:
    """Read PLUS ``<CoordinateDefinitions>`` into a :class:`TransformRepository`.

    Parameters
    ----------
    source : path or xml.etree.ElementTree.Element
        A PLUS device-set config (the first ``CoordinateDefinitions`` element
        anywhere in it is used), a file holding only that element, or the
        element itself.

    Returns
    -------
    TransformRepository
        One edge per ``<Transform From="A" To="B" Matrix="16 numbers"
        [Error="..."] [Date="..."]/>``, valid, with ``error`` and ``date`` kept.

    Raises
    ------
    ConfigError
        Unreadable or hostile XML (:func:`uscal._readers.read_xml`), no
        ``CoordinateDefinitions``, a transform without From/To/Matrix, a matrix
        that is not 16 numbers or breaks the rule of its frames
        (:func:`config_transform`: rigid between physical frames), an Error
        that is not a distance, or transforms that form a cycle. The message
        starts with the file name.
    """
    if isinstance(source, ET.Element):
        root, label = source, "CoordinateDefinitions"
    else:
        from uscal._readers import read_xml

        label = str(source)
        root = read_xml(source, error=ConfigError)
    from uscal.trackers.repository import TransformRepository  # it re-exports this module

    element = _find_coordinate_definitions(root)
    if element is None:
        raise ConfigError(f"{label}: no <CoordinateDefinitions> element")
    repo = TransformRepository()
    for number, item in enumerate(element.findall("Transform"), start=1):
        frm, to, text = item.get("From"), item.get("To"), item.get("Matrix")
        if not frm or not to or text is None:
            raise ConfigError(
                f"{label}: CoordinateDefinitions Transform {number} needs From, To and Matrix"
            )
        where = f"{label}: CoordinateDefinitions {frm}To{to}"
        try:
            values = [float(v) for v in text.split()]
        except ValueError:
            raise ConfigError(f"{where}: Matrix is not numbers: {text[:60]!r}") from None
        if len(values) != 16:
            raise ConfigError(f"{where}: Matrix must have 16 numbers, got {len(values)}")
        error_text = item.get("Error")
        try:
            error = float(error_text) if error_text not in (None, "") else None
        except ValueError:
            raise ConfigError(f"{where}: Error is not a number: {error_text[:40]!r}") from None
        if error is not None and not (np.isfinite(error) and error >= 0.0):
            raise ConfigError(f"{where}: Error must be a distance >= 0 mm, got {error_text!r}")
        try:
            matrix = config_transform(frm, to, np.array(values).reshape(4, 4))
            repo.set(frm, to, matrix, error=error, date=item.get("Date"))
        except (InputError, TransformCycleError) as exc:
            raise ConfigError(f"{where}: {exc}") from None
    return repo


def config_transform(from_frame: str, to_frame: str, matrix: ArrayLike) -> NDArray[np.float64]:
    """Check a transform read from a config by what its frames are; return it as used.

    - ``ImageToProbe`` (or ``ProbeToImage``): a rotation times the pixel
      spacings (:func:`uscal.trackers.se3.as_image_to_probe`);
    - any other transform with a pixel frame (``ImageToTransducerOriginPixel``,
      ``TransducerOriginPixelToTransducerOrigin``: translations, flips, scales):
      affine, invertible and within :data:`MAX_TRANSLATION_MM`;
    - every other one is between physical frames in mm and must be rigid, with
      the tracker matrices' tolerance rule (a rounding defect up to 1e-2 is
      projected to the nearest rotation; a scale, shear, reflection or zero
      matrix is refused): :func:`uscal.trackers.se3.as_rigid_transform`.

    Raises
    ------
    InputError
        The matrix breaks the rule of its kind, with the reason.
    """
    from uscal.trackers._rigid import as_image_to_probe, as_rigid_transform

    name = f"{from_frame}To{to_frame}"
    arr = as_transform(matrix, name)
    if {from_frame, to_frame} == {"Image", "Probe"}:
        if from_frame == "Image":
            return as_image_to_probe(arr, name)
        return invert(as_image_to_probe(invert(arr), f"inverse of {name}"))
    if is_pixel_frame(from_frame) or is_pixel_frame(to_frame):
        if abs(np.linalg.det(arr[:3, :3])) < 1e-12:
            raise InputError(f"{name} is singular (its 3x3 part has determinant 0)")
        largest = float(np.max(np.abs(arr[:3, 3])))
        if largest > MAX_TRANSLATION_MM:  # px or mm: beyond any image or room
            raise InputError(
                f"{name} has a translation of {largest:.3g}, beyond {MAX_TRANSLATION_MM:g} "
                "(px or mm)"
            )
        return arr
    return as_rigid_transform(arr, name)


def coordinate_definitions_element(repo: TransformRepository) -> ET.Element:
    """The PLUS ``<CoordinateDefinitions>`` element of the repository's static edges.

    Matrices are written with the shortest text that reads back exactly;
    ``Error`` and ``Date`` are written when known. Per-frame (stack) and
    non-persistent edges are left out.
    """
    from uscal.trackers.plus_config import transform_element

    element = ET.Element("CoordinateDefinitions")
    for rec in repo:
        if rec.matrix.ndim == 2 and rec.persistent:
            element.append(
                transform_element(
                    rec.from_frame, rec.to_frame, rec.matrix, error=rec.error, date=rec.date
                )
            )
    return element


def write_coordinate_definitions(repo: TransformRepository, path: str | os.PathLike[str]) -> None:
    """Write ``<CoordinateDefinitions>`` (:func:`coordinate_definitions_element`) to ``path``.

    The file is laid out and written atomically as every PLUS XML uscal writes
    (:func:`uscal.trackers.plus_config.write_plus_xml`).
    """
    from uscal.trackers.plus_config import write_plus_xml

    write_plus_xml(coordinate_definitions_element(repo), path)
