"""Files of the stylus workflow: recordings in, stylus calibrations and PLUS configs out.

- :func:`stylus_poses`: StylusToReference per frame of a tracked recording,
  through the transform repository (``inv(ReferenceToTracker) @ StylusToTracker``).
- :func:`read_stylus_calibration`: the tip offset from a ``uscal.pivot/1`` JSON
  or from the ``StylusTip`` -> ``Stylus`` transform of a PLUS config.
- :func:`write_pivot_plus_xml`: a PLUS config fragment holding
  ``<CoordinateDefinitions><Transform From="StylusTip" To="Stylus" .../>``.
- :func:`write_registration_plus_xml`: a complete PLUS config for ``uscal nwire
  --config`` and PLUS: the input config with its Phantom -> Reference transform
  replaced, or a new one holding the phantom definition and the transforms.
"""

from __future__ import annotations

import os
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import ConfigError, InputError, NoTransformPathError
from uscal._readers import read_json, read_xml, shown
from uscal.trackers.plus_config import (
    drop_blank_text,
    plus_configuration,
    transform_element,
    write_plus_xml,
)
from uscal.trackers.se3 import check_rigid

__all__ = [
    "StylusCalibrationFile",
    "StylusTipTransform",
    "plus_date",
    "read_stylus_calibration",
    "stylus_poses",
    "write_pivot_plus_xml",
    "write_registration_plus_xml",
]


def plus_date() -> str:
    """The current time in PLUS's ``Date`` attribute form (``YYMMDD_HHMMSS``)."""
    return time.strftime("%y%m%d_%H%M%S")


def stylus_poses(
    sequence: Any, *, stylus: str = "Stylus", reference: str = "Reference"
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """``<stylus>To<reference>`` per frame of a tracked sequence, with validity.

    Parameters
    ----------
    sequence : TrackedSequence
        A tracker recording; the transform is derived through the transform
        repository (e.g. ``inv(ReferenceToTracker) @ StylusToTracker``).
    stylus, reference : PLUS frame names of the stylus marker and the reference.

    Returns
    -------
    poses : (N, 4, 4) ndarray of float
        ``StylusToReference`` per frame, mm.
    valid : (N,) ndarray of bool
        True where every transform of the chain is valid.

    Raises
    ------
    InputError
        The recording has no chain of transforms from the stylus to the
        reference frame (the message names the file and lists its transforms).
    """
    from uscal.trackers.repository import frame_transforms

    name = f"{stylus}To{reference}"
    try:
        return frame_transforms(sequence, name)
    except NoTransformPathError:
        source = getattr(sequence, "source", None) or "recording"
        have = ", ".join(sequence.transform_names) or "none"
        raise InputError(
            f"{source}: no {name} in the recording (it has: {have}); "
            "name the tools with --stylus and --reference"
        ) from None


@dataclass(frozen=True, slots=True)
class StylusCalibrationFile:
    """A tip offset read from a file.

    Attributes
    ----------
    tip_mm : (3,) ndarray of float, mm
        StylusTipToStylus translation (tip in the ``Stylus`` frame).
    error_mm : float or None
        Its ``Error`` (mean pivot residual), when recorded.
    source : str
        The file.
    tip_sd_mm : (3,) ndarray of float or None
        Standard error of the tip per axis (``uscal.pivot/1`` only).
    """

    tip_mm: NDArray[np.float64]
    error_mm: float | None
    source: str
    tip_sd_mm: NDArray[np.float64] | None = None


def _tip_from_matrix(matrix: Any, where: str) -> NDArray[np.float64]:
    """The tip offset of a StylusTipToStylus checked as rigid (the tracker matrices' rule)."""
    from uscal.trackers._rigid import as_rigid_transform

    try:
        arr = as_rigid_transform(matrix, "StylusTipToStylus")
    except InputError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    tip = arr[:3, 3].copy()
    if np.linalg.norm(tip) == 0:
        raise ConfigError(f"{where}: StylusTipToStylus has a zero translation (no tip offset)")
    return tip


def read_stylus_calibration(
    path: str | os.PathLike[str], *, stylus: str = "Stylus"
) -> StylusCalibrationFile:
    """Tip offset (``Stylus`` frame, mm) from a ``uscal.pivot/1`` JSON or a PLUS XML.

    The XML may be any PLUS config (or fragment) whose ``<CoordinateDefinitions>``
    has ``<stylus>Tip`` -> ``<stylus>`` (either direction).

    Raises
    ------
    ConfigError
        Missing or unreadable file, wrong schema, no such transform; the
        message starts with the file name.
    """
    source = Path(path)
    if not source.is_file():
        raise ConfigError(f"{source}: no such file")
    tip_frame = f"{stylus}Tip"
    if source.suffix.lower() == ".json":
        data = read_json(source, error=ConfigError)
        if not isinstance(data, dict) or data.get("schema") != "uscal.pivot/1":
            schema = data.get("schema") if isinstance(data, dict) else None
            raise ConfigError(
                f"{source}: not a uscal.pivot/1 stylus calibration (schema {shown(schema)})"
            )
        key = f"{tip_frame}To{stylus}"
        matrix = data.get(key, data.get("StylusTipToStylus"))
        if matrix is None:
            raise ConfigError(f"{source}: no {key} in the stylus calibration")
        error = data.get("error_mm")
        sd = data.get("tip_sd_mm")
        sd_arr = None
        if sd is not None:
            try:
                sd_arr = np.asarray(sd, dtype=np.float64)
            except (TypeError, ValueError):
                sd_arr = np.zeros(0)
            if sd_arr.shape != (3,) or not np.all(np.isfinite(sd_arr)) or np.any(sd_arr <= 0):
                raise ConfigError(f"{source}: tip_sd_mm must be three positive numbers")
        return StylusCalibrationFile(
            _tip_from_matrix(matrix, str(source)),
            float(error) if isinstance(error, int | float) else None,
            str(source),
            sd_arr,
        )
    from uscal.calib.nwire.config import stored_transform
    from uscal.trackers.repository import read_coordinate_definitions

    repo = read_coordinate_definitions(source)
    matrix, error = stored_transform(repo, tip_frame, stylus, source)
    return StylusCalibrationFile(_tip_from_matrix(matrix, str(source)), error, str(source))


def _transform_element(
    from_frame: str, to_frame: str, matrix: NDArray[np.float64], error_mm: float | None
) -> ET.Element:
    """A dated ``<Transform>`` (:func:`uscal.trackers.plus_config.transform_element`)."""
    return transform_element(from_frame, to_frame, matrix, error=error_mm, date=plus_date())


def write_pivot_plus_xml(
    path: str | os.PathLike[str],
    stylus_tip_to_stylus: NDArray[np.float64],
    error_mm: float,
    *,
    stylus: str = "Stylus",
) -> None:
    """Write a PLUS config fragment with the ``<stylus>Tip`` -> ``<stylus>`` transform.

    Parameters
    ----------
    path : output XML (written atomically).
    stylus_tip_to_stylus : (4, 4) ndarray of float
        StylusTipToStylus, mm (:func:`uscal.calib.stylus.pivot.stylus_tip_to_stylus`).
    error_mm : the transform's ``Error`` attribute (mean pivot residual, mm).
    stylus : PLUS frame name of the stylus marker.
    """
    root = plus_configuration()
    defs = ET.SubElement(root, "CoordinateDefinitions")
    defs.append(_transform_element(f"{stylus}Tip", stylus, stylus_tip_to_stylus, error_mm))
    write_plus_xml(root, path)


def _replace_transforms(defs: ET.Element, frames: tuple[str, str], element: ET.Element) -> None:
    """Drop every Transform between the two frames (either direction), then append ``element``."""
    for item in list(defs.findall("Transform")):
        pair = (item.get("From"), item.get("To"))
        if pair in (frames, frames[::-1]):
            defs.remove(item)
    defs.append(element)


def _existing_rotation(defs: ET.Element, tip: str, stylus: str) -> NDArray[np.float64] | None:
    """Rotation of an existing ``tip`` -> ``stylus`` Transform (as stylus <- tip), or None."""
    for item in defs.findall("Transform"):
        pair = (item.get("From"), item.get("To"))
        if pair not in ((tip, stylus), (stylus, tip)):
            continue
        try:
            values = np.array([float(v) for v in (item.get("Matrix") or "").split()])
        except ValueError:
            return None
        if values.shape != (16,):
            return None
        matrix = values.reshape(4, 4)
        if not check_rigid(matrix[None])[0][0]:
            return None
        # the config's axes are written back as they were (the tolerance rule only checks them)
        return matrix[:3, :3] if pair == (tip, stylus) else matrix[:3, :3].T
    return None


@dataclass(frozen=True, slots=True)
class StylusTipTransform:
    """A stylus tip to write into a PLUS config: StylusTipToStylus (4, 4) and its Error (mm)."""

    stylus_tip_to_stylus: NDArray[np.float64]
    error_mm: float | None = None


def write_registration_plus_xml(
    path: str | os.PathLike[str],
    phantom_to_reference: NDArray[np.float64],
    error_mm: float,
    *,
    config: str | os.PathLike[str] | None = None,
    phantom: Any = None,
    stylus_tip: StylusTipTransform | None = None,
    stylus: str = "Stylus",
    reference: str = "Reference",
) -> None:
    """A PLUS config with the new Phantom -> Reference transform (and its Error).

    Parameters
    ----------
    path : output file.
    phantom_to_reference : (4, 4) ndarray
    error_mm : float
        PLUS's ``Error`` of the registration (mean landmark residual).
    config : path, optional
        A PLUS device-set config to copy (everything kept, comments too); its
        Phantom <-> Reference transforms are replaced.
    phantom : PhantomDefinition, optional
        Without ``config``: the phantom definition to write into a new config.
    stylus_tip : StylusTipTransform, optional
        Also write the stylus tip used (StylusTipToStylus and its Error). When
        the copied config already has a tip transform, only its translation is
        replaced: its axes are kept (older PLUS configs put the shaft along X,
        and their stylus models are drawn in that frame).
    stylus, reference : str
        Names of the stylus and reference frames.

    Raises
    ------
    ConfigError
        The config cannot be read.
    InputError
        Neither ``config`` nor ``phantom`` given.
    """
    if config is not None:
        root = read_xml(config, error=ConfigError, comments=True)
    elif phantom is not None:
        from uscal.phantoms.plus_xml import phantom_definition_to_xml

        root = plus_configuration()
        root.append(phantom_definition_to_xml(phantom))
    else:
        raise InputError("write_registration_plus_xml needs a config or a phantom definition")
    defs = root if root.tag == "CoordinateDefinitions" else root.find(".//CoordinateDefinitions")
    if defs is None:
        defs = ET.Element("CoordinateDefinitions")
        root.insert(0, defs)
    _replace_transforms(
        defs,
        ("Phantom", reference),
        _transform_element("Phantom", reference, phantom_to_reference, error_mm),
    )
    if stylus_tip is not None:
        matrix = np.array(stylus_tip.stylus_tip_to_stylus, dtype=np.float64)
        old = _existing_rotation(defs, f"{stylus}Tip", stylus)
        if old is not None:
            matrix[:3, :3] = old  # keep the config's tip-frame axes (its stylus model uses them)
        _replace_transforms(
            defs,
            (f"{stylus}Tip", stylus),
            _transform_element(f"{stylus}Tip", stylus, matrix, stylus_tip.error_mm),
        )
    drop_blank_text(root)  # lay a copied file out like a new one
    write_plus_xml(root, path)
