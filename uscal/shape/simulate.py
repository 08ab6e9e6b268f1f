"""Simulated transverse catheter sweeps: moved to :mod:`uscal.simulate.catheter`.

This old path re-exports the public names of :mod:`uscal.simulate.catheter` for one
release; import them from there.
"""

from uscal.simulate.catheter import (
    THESIS_FRAME_SHAPE,
    THESIS_INSERTION_PX,
    THESIS_N_FRAMES,
    THESIS_RADIUS_PX,
    SimulatedSweep,
    SweepOptions,
    SweepTruth,
    ThesisConfiguration,
    default_image_to_probe,
    simulate_tracked_sweep,
    thesis_configuration,
    thesis_noise,
)

__all__ = [
    "THESIS_FRAME_SHAPE",
    "THESIS_INSERTION_PX",
    "THESIS_N_FRAMES",
    "THESIS_RADIUS_PX",
    "SimulatedSweep",
    "SweepOptions",
    "SweepTruth",
    "ThesisConfiguration",
    "default_image_to_probe",
    "simulate_tracked_sweep",
    "thesis_configuration",
    "thesis_noise",
]
