"""Simulated tracked N-wire captures: moved to :mod:`uscal.simulate.nwire`.

This old path re-exports the public names of :mod:`uscal.simulate.nwire` for one
release; import them from there.
"""

from uscal.simulate.nwire import (
    MARKER_LAYOUT_MM,
    BModeParameters,
    CaptureFiles,
    FanGeometry,
    NWireSimulationOptions,
    SimulatedCapture,
    SimulatedNWire,
    device_set_config,
    make_truth_chain,
    perturbed_phantom_to_reference,
    segmentation_attributes,
    simulate_nwire_capture,
    simulate_nwire_geometry,
    with_rotation_defects,
    write_simulated_capture,
)

__all__ = [
    "MARKER_LAYOUT_MM",
    "BModeParameters",
    "CaptureFiles",
    "FanGeometry",
    "NWireSimulationOptions",
    "SimulatedCapture",
    "SimulatedNWire",
    "device_set_config",
    "make_truth_chain",
    "perturbed_phantom_to_reference",
    "segmentation_attributes",
    "simulate_nwire_capture",
    "simulate_nwire_geometry",
    "with_rotation_defects",
    "write_simulated_capture",
]
