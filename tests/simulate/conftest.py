"""Fixtures of the simulator tests.

The helpers these tests share with the phantom and shape tests (the fCal 2.0
spec of ``tests/phantoms/test_spec.py``, ``small_sweep`` of
``tests/shape/shape_helpers.py``) are imported by name from those folders, as
pytest does for a folder's own helpers.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

_TESTS = Path(__file__).resolve().parents[1]
for _folder in ("shape", "phantoms"):
    if str(_TESTS / _folder) not in sys.path:
        sys.path.append(str(_TESTS / _folder))

from shape_helpers import small_sweep  # noqa: E402

from uscal.simulate.catheter import SimulatedSweep  # noqa: E402


@pytest.fixture(scope="session")
def sweep() -> SimulatedSweep:
    return small_sweep()


@pytest.fixture
def fcal20_spec() -> dict:
    """fCal 2.0 written as a custom spec (a fresh copy per test)."""
    from test_spec import FCAL20_SPEC

    return json.loads(json.dumps(FCAL20_SPEC))
