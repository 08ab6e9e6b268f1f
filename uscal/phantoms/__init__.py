"""Phantom geometry: hole grids, wirings, N-wire patterns, landmarks; built-in
fCal 2.0 / 3.1; PLUS PhantomDefinition XML; CAD solids.

Importing this package does not import cadquery: the CAD functions live in
:mod:`uscal.phantoms.cad` and :mod:`uscal.phantoms.generate`, which load it
when they run. The N-wire simulator is :mod:`uscal.simulate.nwire` (old path
:mod:`uscal.phantoms.simulate`, kept for one release).
"""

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
