"""The options of a catheter reconstruction, shared by the API and ``uscal shape``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from numpy.typing import ArrayLike

from uscal.shape.segmentation import SegmentationOptions

__all__ = ["ShapeOptions"]


@dataclass(frozen=True, slots=True)
class ShapeOptions:
    """Options of :func:`uscal.shape.reconstruct.reconstruct` and
    :func:`uscal.shape.tracking.track_images` (``uscal shape`` builds one from its flags).

    Attributes
    ----------
    method : str
        A tracker of :data:`uscal.shape.registry.SHAPE_FILTERS`: "kf", "akf" or "pf".
    segmentation : SegmentationOptions, optional
        Threshold, opening, sizes, gate; its ``gate_px`` limits the search
        around the prediction once the tracker runs (None: the largest blob
        anywhere, as the thesis). The first frame of a run searches the whole
        image (largest plausible blob).
    smooth : bool
        Run the RTS smoother over each run (kf and akf only).
    max_gap_frames : int
        Longest run of frames without a measurement that is bridged by the
        tracker's prediction; longer ones are lost.
    max_lost_fraction : float
        Refuse the sweep when more than this fraction of its frames is lost
        (:func:`~uscal.shape.reconstruct.reconstruct`).
    initial_px : (2,) array_like, optional
        Insertion point (u, v) for the first run: the tracker starts there and
        the first cross-section is looked for within the gate around it;
        default: the largest plausible blob of the first frame where there is one.
    seed : int
        Seed of the particle filter.
    tracker_options : mapping, optional
        Keyword arguments of the tracker's class (``dt_s``, ``process_noise``,
        ...); :func:`~uscal.shape.reconstruct.reconstruct` sets ``dt_s`` to the
        sweep's median frame interval unless given.
    """

    method: str = "akf"
    segmentation: SegmentationOptions | None = None
    smooth: bool = False
    max_gap_frames: int = 10
    max_lost_fraction: float = 0.5
    initial_px: ArrayLike | None = None
    seed: int | None = 0
    tracker_options: Mapping[str, Any] | None = None
