"""Helpers of the shape tests (imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

from uscal.shape.cmm import thesis_cmm_points
from uscal.simulate.catheter import SimulatedSweep, simulate_tracked_sweep


def small_sweep(**kwargs) -> SimulatedSweep:
    """60 frames of 240 x 200 px at 0.2 mm/px (the 3 mm tube is 15 px wide) along the
    first 37 mm of the thesis's curvy catheter: about 0.4 mm per frame, a slow hand."""
    options = dict(n_frames=60, image_size=(240, 200), spacing_mm_per_px=0.2, seed=11,
                   centreline_mm=thesis_cmm_points("curvy")[:6])
    options.update(kwargs)
    return simulate_tracked_sweep(**options)
