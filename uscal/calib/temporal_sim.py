"""Simulated water-tank recordings: moved to :mod:`uscal.simulate.water_tank`.

This old path re-exports the public names of :mod:`uscal.simulate.water_tank` for one
release; import them from there.
"""

from uscal.simulate.water_tank import (
    MOTIONS,
    LineRecording,
    Motion,
    simulate_line_recording,
)

__all__ = [
    "MOTIONS",
    "LineRecording",
    "Motion",
    "simulate_line_recording",
]
