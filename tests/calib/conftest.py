"""Fixtures shared by the calibration tests: the fCal 2.0 phantom of the shared PLUS config."""

from __future__ import annotations

from pathlib import Path

import pytest

from uscal.phantoms.model import PhantomDefinition
from uscal.phantoms.plus_xml import read_phantom_definition


@pytest.fixture(scope="session")
def fcal20_definition(fcal20_config_path: Path) -> PhantomDefinition:
    """The fCal 2.0 phantom as the shared PLUS config defines it."""
    return read_phantom_definition(fcal20_config_path)
