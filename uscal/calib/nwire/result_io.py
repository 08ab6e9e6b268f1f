"""Reading a calibration result (``uscal.nwire/1`` JSON) for the commands that use one.

``uscal shape`` and ``uscal validate`` need only the calibrated chain from a
result file: ``schema`` and ``ImageToProbe``, and ``image_size`` and
``tracker_lag_s`` when present (DESIGN.md, "Interfaces"); the ``uncertainty``
block's parameter covariance is kept when there is one (for per-point
covariances). Everything else in the file is ignored, so a hand-written file
with just these keys works too.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uscal._errors import InputError

__all__ = ["SCHEMA", "CalibrationChain", "read_calibration_json"]

SCHEMA = "uscal.nwire/1"
"""The schema tag a calibration result must carry."""

MAX_IMAGE_SIDE_PX = 1 << 16
"""Largest image width or height read from a result (B-mode images are < 4096 px)."""

MAX_TRACKER_LAG_S = 10.0
"""Largest tracker lag read from a result (real lags are tens of milliseconds)."""


@dataclass(frozen=True, slots=True)
class CalibrationChain:
    """The part of a calibration result that maps image pixels into the Probe frame.

    Attributes
    ----------
    image_to_probe : (4, 4) ndarray of float
        ``ImageToProbe``: pixels ``(u, v, 0, 1)`` to mm in Probe (carries the spacing).
    image_size : tuple of int (width, height) in px, or None
        The image size the calibration was made for; None when the file does not say.
    tracker_lag_s : float
        Tracker-to-video lag, s (``> 0``: tracker timestamps are late); 0 when absent.
    source : str or None
        The file it was read from, for messages.
    parameter_names : tuple of str, or None
        The calibration's parameters (``uncertainty.parameters``) when the file has
        an uncertainty block; None otherwise.
    parameter_covariance : (P, P) ndarray of float, or None
        Their covariance (``uncertainty.covariance``).
    """

    image_to_probe: NDArray[np.float64]
    image_size: tuple[int, int] | None = None
    tracker_lag_s: float = 0.0
    source: str | None = None
    parameter_names: tuple[str, ...] | None = None
    parameter_covariance: NDArray[np.float64] | None = None

    @property
    def spacing_mm_per_px(self) -> tuple[float, float]:
        """Lengths of the first two columns of ``ImageToProbe`` (mm/px along u and v)."""
        sx, sy = np.linalg.norm(self.image_to_probe[:3, :2], axis=0)
        return float(sx), float(sy)

    def check_image_size(self, image_size: tuple[int, int], what: str = "the images") -> None:
        """Raise InputError when the calibration was made for another image size.

        Parameters
        ----------
        image_size : (width, height) in px of the images the chain is applied to.
        what : how the images are named in the message (e.g. the sweep's file name).
        """
        if self.image_size is not None and tuple(self.image_size) != tuple(image_size):
            w, h = self.image_size
            raise InputError(
                f"{self.source or 'calibration'}: image_size is {w}x{h} px but "
                f"{what} are {image_size[0]}x{image_size[1]} px"
            )


def image_size_field(size: Any, name: str) -> tuple[int, int]:
    """``image_size`` of a result or truth JSON as ``(width, height)`` px, or InputError."""
    if (
        not isinstance(size, list | tuple)
        or len(size) != 2
        or not all(
            isinstance(s, int) and not isinstance(s, bool) and 0 < s <= MAX_IMAGE_SIDE_PX
            for s in size
        )
    ):
        raise InputError(
            f"{name}: image_size must be [width, height] in px (1..{MAX_IMAGE_SIDE_PX}), "
            f"got {str(size)[:60]}"
        )
    return int(size[0]), int(size[1])


def tracker_lag_field(lag: Any, name: str) -> float:
    """``tracker_lag_s`` of a result or truth JSON, s, within +-MAX_TRACKER_LAG_S, or InputError."""
    if (
        not isinstance(lag, int | float)
        or isinstance(lag, bool)
        or not math.isfinite(lag)
        or abs(lag) > MAX_TRACKER_LAG_S
    ):
        raise InputError(
            f"{name}: tracker_lag_s must be a number of seconds within "
            f"+-{MAX_TRACKER_LAG_S:g} s, got {str(lag)[:40]}"
        )
    return float(lag)


def read_calibration_json(path: str | os.PathLike[str]) -> CalibrationChain:
    """Read ``ImageToProbe`` (and ``image_size``, ``tracker_lag_s``) from a result JSON.

    Parameters
    ----------
    path : a ``uscal.nwire/1`` JSON file (as written by ``uscal nwire``).

    Returns
    -------
    CalibrationChain

    Raises
    ------
    InputError
        The file is missing, not strict JSON or hostile (:func:`uscal._readers.read_json`),
        its ``schema`` is not ``uscal.nwire/1``, ``ImageToProbe`` is missing or
        not a rotation times ``diag(sx, sy, sz)`` with plausible spacings
        (:func:`uscal.trackers.se3.as_image_to_probe`), ``image_size`` is not two
        positive integers, or
        ``tracker_lag_s`` is not a finite number, an ``uncertainty`` block without a
        matching ``parameters`` list and ``covariance`` matrix. The message starts with
        the file name.
    """
    from uscal._readers import read_json, shown
    from uscal.trackers._rigid import as_image_to_probe

    name = str(path)
    data = read_json(path, error=InputError)
    if not isinstance(data, dict):
        raise InputError(f"{name}: expected a JSON object, got {type(data).__name__}")
    schema = data.get("schema")
    if schema != SCHEMA:
        raise InputError(f"{name}: schema must be {SCHEMA!r}, got {shown(schema)}")
    if "ImageToProbe" not in data:
        raise InputError(f"{name}: no ImageToProbe")
    try:
        matrix = as_image_to_probe(data["ImageToProbe"])
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None
    size = data.get("image_size")
    image_size = None if size is None else image_size_field(size, name)
    lag = data.get("tracker_lag_s")
    lag = 0.0 if lag is None else tracker_lag_field(lag, name)
    names, covariance = _uncertainty(data.get("uncertainty"), name)
    return CalibrationChain(
        image_to_probe=matrix,
        image_size=image_size,
        tracker_lag_s=float(lag),
        source=name,
        parameter_names=names,
        parameter_covariance=covariance,
    )


def _uncertainty(
    block: object, name: str
) -> tuple[tuple[str, ...] | None, NDArray[np.float64] | None]:
    """``parameters`` and ``covariance`` of an uncertainty block (None when absent/empty)."""
    if not block:
        return None, None
    if not isinstance(block, dict) or "parameters" not in block or "covariance" not in block:
        raise InputError(f"{name}: uncertainty must have parameters and covariance")
    names = block["parameters"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InputError(f"{name}: uncertainty.parameters must be a list of names")
    try:
        cov = np.asarray(block["covariance"], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: uncertainty.covariance must be a matrix of numbers") from None
    p = len(names)
    if cov.shape != (p, p) or not np.all(np.isfinite(cov)):
        raise InputError(
            f"{name}: uncertainty.covariance must be a finite {p}x{p} matrix, got {cov.shape}"
        )
    return tuple(names), cov
