"""Fixtures of the shape tests: small simulated tracked sweeps written as PLUS captures."""

from __future__ import annotations

from pathlib import Path

import pytest
from shape_helpers import small_sweep

from uscal._files import write_json
from uscal.simulate.catheter import SimulatedSweep


@pytest.fixture(scope="session")
def sweep() -> SimulatedSweep:
    return small_sweep()


@pytest.fixture(scope="session")
def sweep_files(tmp_path_factory: pytest.TempPathFactory, sweep: SimulatedSweep) -> dict[str, Path]:
    """The small sweep as ``sweep.igs.mha`` and its calibration as ``calibration.json``."""
    from uscal.trackers.io import write_sequence

    folder = tmp_path_factory.mktemp("shape")
    capture = folder / "sweep.igs.mha"
    write_sequence(sweep.sequence, capture)
    calibration = folder / "calibration.json"
    write_json(calibration, sweep.truth.calibration_dict())
    return {"sweep": capture, "calibration": calibration, "folder": folder}
