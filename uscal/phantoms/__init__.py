"""Phantom geometry: hole grids, wirings, N-wire patterns, landmarks; built-in
fCal 2.0 / 3.1; PLUS PhantomDefinition XML; CAD solids.

Importing this package does not import cadquery: the CAD functions live in
:mod:`uscal.phantoms.cad` and :mod:`uscal.phantoms.generate`, which load it
when they run. The N-wire simulator moved to :mod:`uscal.simulate.nwire`; its
entry points (:func:`simulate_nwire_capture`, :func:`simulate_nwire_geometry`,
:func:`write_simulated_capture`, ...) stay importable from here for one release,
through the old-path module :mod:`uscal.phantoms.simulate`, on first use.
"""

from importlib import import_module
from typing import Any

from uscal.phantoms.builtin import BUILTIN_NAMES, builtin_phantom
from uscal.phantoms.geometry import FrameBody, HoleGrid, LandmarkSpec, PhantomGeometry, Wall
from uscal.phantoms.model import Landmark, NWirePattern, PhantomDefinition, Wire
from uscal.phantoms.plus_xml import read_phantom_definition, write_phantom_definition
from uscal.phantoms.spec import phantom_from_spec, read_phantom_spec

__all__ = [
    "BUILTIN_NAMES",
    "FrameBody",
    "HoleGrid",
    "Landmark",
    "LandmarkSpec",
    "NWirePattern",
    "PhantomDefinition",
    "PhantomGeometry",
    "Wall",
    "Wire",
    "builtin_phantom",
    "phantom_from_spec",
    "read_phantom_definition",
    "read_phantom_spec",
    "write_phantom_definition",
]

_LAZY = {
    "simulate_nwire_capture": "uscal.phantoms.simulate",
    "simulate_nwire_geometry": "uscal.phantoms.simulate",
    "write_simulated_capture": "uscal.phantoms.simulate",
    "SimulatedCapture": "uscal.phantoms.simulate",
    "SimulatedNWire": "uscal.phantoms.simulate",
    "BModeParameters": "uscal.phantoms.simulate",
    "CaptureFiles": "uscal.phantoms.simulate",
}
__all__ += sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'uscal.phantoms' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
