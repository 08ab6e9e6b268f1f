"""Write an N-wire calibration into a PLUS device-set config (``uscal nwire --plus-xml``).

The output is the input config with, in ``<CoordinateDefinitions>``, a
``<Transform From="Image" To="Probe" Matrix=... Error=... Date=...>``
(replacing any ImageToProbe or ProbeToImage there), so fCal and 3D Slicer
(SlicerIGT) users can load it directly. Two PLUS conventions are followed:

- the third column of ImageToProbe is the unit normal scaled by the mean of the
  two pixel spacings, ``normalize(c0 x c1) (|c0| + |c1|) / 2``
  (``vtkPlusProbeCalibrationAlgo``), so that the matrix is invertible with
  comparable scales; uscal's own JSON keeps it a unit vector;
- ``Error`` is the PRE3D mean of the validation set, or of the calibration set
  when there is no validation capture (PLUS's ``ProbeCalibration`` tool
  reuses the calibration frames then).

With ``--refine-phantom`` the refined PhantomToReference replaces the one of
the config (its ``Error`` is kept).
"""

from __future__ import annotations

import datetime as _dt
import os
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import ConfigError
from uscal.trackers.plus_config import write_plus_xml

if TYPE_CHECKING:
    from uscal.calib.nwire.calibrate import NWireCalibration
    from uscal.calib.nwire.config import CalibrationConfig

__all__ = ["plus_image_to_probe", "write_plus_config"]


def plus_image_to_probe(image_to_probe: ArrayLike) -> NDArray[np.float64]:
    """ImageToProbe with PLUS's third column: unit normal times the mean spacing."""
    m = np.array(image_to_probe, dtype=np.float64)
    sx, sy = np.linalg.norm(m[:3, 0]), np.linalg.norm(m[:3, 1])
    normal = np.cross(m[:3, 0], m[:3, 1])
    m[:3, 2] = normal / np.linalg.norm(normal) * (sx + sy) / 2.0
    return m


def _matrix_text(matrix: NDArray[np.float64]) -> str:
    return "  ".join(" ".join(f"{v:.10g}" for v in row) for row in matrix)


def _set_transform(
    element: ET.Element, frm: str, to: str, matrix: NDArray[np.float64], **attrs: str
) -> None:
    for item in list(element.findall("Transform")):
        pair = (item.get("From"), item.get("To"))
        if pair in ((frm, to), (to, frm)):
            kept = {k: v for k, v in item.attrib.items() if k not in ("From", "To", "Matrix")}
            element.remove(item)
            attrs = {**kept, **attrs}
    new = ET.SubElement(element, "Transform", {"From": frm, "To": to})
    new.set("Matrix", _matrix_text(matrix))
    for key, value in attrs.items():
        new.set(key, value)


def write_plus_config(
    result: NWireCalibration, config: CalibrationConfig, path: str | os.PathLike[str]
) -> None:
    """Write ``config``'s PLUS XML with the calibration's ImageToProbe to ``path``.

    Parameters
    ----------
    result : NWireCalibration
    config : CalibrationConfig
        The config the calibration read (its file is the template).
    path : output XML (written atomically).

    Raises
    ------
    ConfigError
        The template config cannot be read again.
    """
    from uscal._readers import read_xml

    root = read_xml(config.source, error=ConfigError)
    coords = root.find(".//CoordinateDefinitions")
    if coords is None:
        coords = ET.SubElement(root, "CoordinateDefinitions")
    metrics = result.validation if result.validation is not None else result.calibration
    error = metrics.pre3d.mean_mm
    date = _dt.datetime.now(_dt.UTC).strftime("%Y.%m.%d %H:%M:%S")
    attrs = {"Date": date}
    if np.isfinite(error):
        attrs["Error"] = f"{error:.6g}"
    _set_transform(coords, "Image", "Probe", plus_image_to_probe(result.image_to_probe), **attrs)
    if not np.allclose(result.phantom_to_reference, config.phantom_to_reference, atol=0.0):
        _set_transform(coords, "Phantom", "Reference", result.phantom_to_reference, Date=date)
    write_plus_xml(root, path)
