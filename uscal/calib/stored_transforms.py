"""The transforms a uscal result file stores, by their PLUS names, for ``uscal export``.

- ``uscal.nwire/1`` (``uscal nwire``): ``ImageToProbe`` (px to mm, the
  calibration; its ``tracker_lag_s`` and ``image_size`` come with it) and the
  ``PhantomToReference`` it used; ``ImageToReference`` at one frame of a capture
  is derived from them (:func:`uscal.trackers.calibrated.image_to_reference`);
- ``uscal.phantom_registration/1`` (``uscal register-phantom``):
  ``PhantomToReference`` and the stylus tip it kept as ``StylusTipToStylus``
  (:func:`uscal.calib.stylus.pivot.stylus_tip_to_stylus`, PLUS's axis convention);
- ``uscal.pivot/1`` (``uscal pivot``): ``<Stylus>TipTo<Stylus>`` as recorded
  (``StylusTipToStylus`` unless ``--stylus`` named the tool otherwise);
- a PLUS config (``.xml``, fCal's or ``uscal nwire --plus-xml``'s): every
  transform of its ``CoordinateDefinitions``, and any chain of them
  (``ImageToProbe`` through ``TransducerOriginPixel``, for instance).

Each matrix is checked by its kind as when it is read elsewhere: ``ImageToProbe``
through :func:`uscal.calib.read_calibration_json`, the others as rigid
(:func:`uscal.trackers.se3.as_rigid_transform`).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError

__all__ = ["StoredTransforms", "read_stored_transforms"]

PLUS_CONFIG = "PLUS CoordinateDefinitions"
"""What :attr:`StoredTransforms.schema` says for a PLUS config."""
_CONFIG_FIRST = ("ImageToProbe", "PhantomToReference", "StylusTipToStylus")
NWIRE_SCHEMA = "uscal.nwire/1"
PHANTOM_SCHEMA = "uscal.phantom_registration/1"
PIVOT_SCHEMA = "uscal.pivot/1"
_TIP_KEY = re.compile(r"^([A-Z][A-Za-z0-9_]*)TipTo\1$")


@dataclass(frozen=True, slots=True)
class StoredTransforms:
    """The transforms of one result file.

    Attributes
    ----------
    schema : str
        The file's ``schema``.
    transforms : dict of str to (4, 4) ndarray of float
        By PLUS name (``AToB``: points of A into B; mm, px for the Image frame),
        the file's main transform first.
    calibration : CalibrationChain or None
        The calibrated chain of a ``uscal.nwire/1`` result (lag, image size).
    source : str
        The file name, for messages.
    repository : TransformRepository or None
        A PLUS config's transforms, for the chains :meth:`get` derives.
    """

    schema: str
    transforms: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    calibration: Any = None
    source: str = ""
    repository: Any = None

    def get(self, name: str) -> NDArray[np.float64] | None:
        """Transform ``name`` as stored, or derived through a config's repository; else None."""
        if name in self.transforms:
            return self.transforms[name]
        if self.repository is None:
            return None
        from uscal._errors import NoTransformPathError

        try:
            matrix, _ = self.repository.get_transform(name)
        except (NoTransformPathError, InputError):
            return None
        return np.asarray(matrix, dtype=np.float64)

    @property
    def default_name(self) -> str:
        """The main transform: the one ``uscal export`` writes when none is named."""
        return next(iter(self.transforms))


def _rigid(data: dict[str, Any], key: str, name: str) -> NDArray[np.float64]:
    from uscal.trackers.se3 import as_rigid_transform

    try:
        return as_rigid_transform(data[key], key)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None


def read_stored_transforms(path: str | os.PathLike[str]) -> StoredTransforms:
    """Read the transforms of a ``uscal nwire``, ``register-phantom`` or ``pivot`` JSON.

    Raises
    ------
    InputError
        Missing or unreadable file (not strict JSON), another schema, or a
        matrix that breaks the rule of its kind; the message starts with the file name.
    """
    from uscal._readers import read_json, shown

    name = str(path)
    if str(path).lower().endswith(".xml"):
        return _plus_config(path)
    data = read_json(path, error=InputError)
    if not isinstance(data, dict):
        raise InputError(f"{name}: expected a JSON object, got {type(data).__name__}")
    schema = data.get("schema")
    out: dict[str, NDArray[np.float64]] = {}
    chain = None
    if schema == NWIRE_SCHEMA:
        from uscal.calib.nwire.result_io import read_calibration_json

        chain = read_calibration_json(path)
        out["ImageToProbe"] = chain.image_to_probe
        if "PhantomToReference" in data:
            out["PhantomToReference"] = _rigid(data, "PhantomToReference", name)
    elif schema == PHANTOM_SCHEMA:
        out["PhantomToReference"] = _rigid(data, "PhantomToReference", name)
        stylus = data.get("stylus")
        tip = stylus.get("tip_mm") if isinstance(stylus, dict) else None
        if tip is not None:
            out["StylusTipToStylus"] = _stylus_tip(tip, name)
    elif schema == PIVOT_SCHEMA:
        for key in [k for k in data if _TIP_KEY.match(k)]:
            out[key] = _rigid(data, key, name)
        if not out:
            raise InputError(f"{name}: no <Stylus>TipTo<Stylus> (e.g. StylusTipToStylus)")
    else:
        raise InputError(
            f"{name}: schema must be one of {NWIRE_SCHEMA}, {PHANTOM_SCHEMA}, {PIVOT_SCHEMA} "
            f"(a uscal nwire, register-phantom or pivot result; or give a PLUS config .xml), "
            f"got {shown(schema)}"
        )
    return StoredTransforms(schema=schema, transforms=out, calibration=chain, source=name)


def _stylus_tip(tip: Any, name: str) -> NDArray[np.float64]:
    """StylusTipToStylus of a registration's ``stylus.tip_mm`` (three finite numbers)."""
    from uscal.calib.stylus.pivot import stylus_tip_to_stylus
    from uscal.trackers.se3 import as_rigid_transform

    try:
        arr = np.asarray(tip, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or not np.any(arr):
        raise InputError(f"{name}: stylus.tip_mm must be three finite numbers, not all 0")
    return as_rigid_transform(stylus_tip_to_stylus(arr), "StylusTipToStylus")


def _plus_config(path: str | os.PathLike[str]) -> StoredTransforms:
    """The ``CoordinateDefinitions`` of a PLUS config; ImageToProbe first when it is derivable."""
    from uscal.trackers.repository import read_coordinate_definitions

    repo = read_coordinate_definitions(path)
    recorded = {record.name: np.asarray(record.matrix, dtype=np.float64) for record in repo}
    stored = StoredTransforms(schema=PLUS_CONFIG, source=str(path), repository=repo)
    first = {n: m for n in _CONFIG_FIRST if (m := stored.get(n)) is not None}
    if not first and not recorded:
        raise InputError(f"{path}: its CoordinateDefinitions hold no transform")
    return StoredTransforms(schema=PLUS_CONFIG, transforms={**first, **recorded},
                            source=str(path), repository=repo)
