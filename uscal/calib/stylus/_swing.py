"""Is a stylus swing enough to determine its tip? Angular ranges and the tilt spread.

Used by the pivot calibrations of :mod:`uscal.calib.stylus.pivot` (and the touch
detection of :mod:`uscal.calib.stylus.touches`) to refuse poses whose rotations
cannot fix the tip offset.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uscal._errors import DegenerateDataError

__all__ = ["angular_range_deg", "shaft_range_deg"]

_RANGE_SUBSAMPLE = 400


def angular_range_deg(rotations: NDArray[np.float64]) -> float:
    """Largest rotation angle between two of the given (N, 3, 3) rotations, degrees.

    Evaluated on at most 400 evenly spaced rotations (enough for a smooth swing).
    """
    r = rotations
    if len(r) > _RANGE_SUBSAMPLE:
        r = r[np.linspace(0, len(r) - 1, _RANGE_SUBSAMPLE).round().astype(int)]
    flat = r.reshape(len(r), 9)
    traces = flat @ flat.T  # tr(R_i^T R_j)
    cos = np.clip((traces - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.min())))


def shaft_range_deg(rotations: NDArray[np.float64], tip_mm: ArrayLike) -> float:
    """Largest angle between two shaft directions ``R_i tip / |tip|``, degrees.

    ``rotations`` (N, 3, 3) are StylusToReference rotations; evaluated on at
    most 400 evenly spaced poses.
    """
    tip = np.asarray(tip_mm, dtype=np.float64)
    norm = float(np.linalg.norm(tip))
    if norm == 0.0:
        return 0.0
    r = rotations
    if len(r) > _RANGE_SUBSAMPLE:
        r = r[np.linspace(0, len(r) - 1, _RANGE_SUBSAMPLE).round().astype(int)]
    shafts = r @ (tip / norm)
    cos = np.clip(shafts @ shafts.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.min())))


def _tilt_spread(rotations: NDArray[np.float64], labels: NDArray[np.intp], k: int) -> NDArray:
    """Singular values (desc.) of the stacked ``R_i - mean_k(R)`` divided by sqrt(N): rad RMS.

    The tip's standard error in direction v is about sigma / (sqrt(N) s(v)), so
    the smallest value says how well the least-determined tip direction is fixed.
    """
    centred = rotations.copy()
    for g in range(k):
        sel = labels == g
        centred[sel] -= rotations[sel].mean(axis=0)
    sv = np.linalg.svd(centred.reshape(-1, 3), compute_uv=False)
    return sv / np.sqrt(len(rotations))


def _check_swing(
    rotations: NDArray[np.float64],
    labels: NDArray[np.intp],
    k: int,
    min_swing_deg: float,
    min_spread_deg: float,
    *,
    after: bool = False,
) -> None:
    """Refuse poses whose rotations cannot determine the tip (DegenerateDataError)."""
    which = "the inlier poses" if after else "the poses"
    if k == 1:
        rng_deg = angular_range_deg(rotations)
        if rng_deg < min_swing_deg:
            raise DegenerateDataError(
                f"stylus swing too small to determine the tip: angular range of {which} "
                f"{rng_deg:.1f} deg, need at least {min_swing_deg:g} deg "
                "(swing the shaft further while the tip rests in the divot)"
            )
    spread = float(np.degrees(_tilt_spread(rotations, labels, k)[-1]))
    if spread < min_spread_deg:
        ranges = f"angular range {angular_range_deg(rotations):.1f} deg, " if k == 1 else ""
        raise DegenerateDataError(
            f"stylus swing does not determine the tip in every direction: {ranges}"
            f"RMS tilt in the weakest direction {spread:.2f} deg, need at least "
            f"{min_spread_deg:g} deg (swing the shaft in two directions, not in one "
            "plane or only about its axis)"
        )
