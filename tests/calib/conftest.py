"""Fixtures shared by the calibration tests: the fCal 2.0 phantom."""

from __future__ import annotations

import pytest

from uscal.phantoms.model import PhantomDefinition


@pytest.fixture(scope="session")
def fcal20_definition(fcal20_phantom: PhantomDefinition) -> PhantomDefinition:
    """The fCal 2.0 phantom: the built-in one, equal to the shared PLUS config's definition.

    Built in so that the simulation tests run without the shared data; the equality with
    ``PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml`` is tested in
    ``tests/phantoms/test_geometry.py``.
    """
    return fcal20_phantom
