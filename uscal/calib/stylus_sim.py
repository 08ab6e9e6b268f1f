"""Simulated tracked-stylus recordings: moved to :mod:`uscal.simulate.stylus`.

This old path re-exports the public names of :mod:`uscal.simulate.stylus` for one
release; import them from there.
"""

from uscal.simulate.stylus import (
    DEFAULT_TIP_MM,
    DivotWander,
    StylusRecording,
    simulate_landmark_recording,
    simulate_pivot_recording,
)

__all__ = [
    "DEFAULT_TIP_MM",
    "DivotWander",
    "StylusRecording",
    "simulate_landmark_recording",
    "simulate_pivot_recording",
]
