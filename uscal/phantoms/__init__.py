"""Phantom geometry: hole grids, wirings, N-wire patterns, landmarks; built-in
fCal 2.0 / 3.1; PLUS PhantomDefinition XML; CAD solids; simulated captures."""

from uscal.phantoms.model import Landmark, NWirePattern, PhantomDefinition, Wire

__all__ = ["Landmark", "NWirePattern", "PhantomDefinition", "Wire"]
