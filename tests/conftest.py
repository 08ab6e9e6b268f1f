"""Shared fixtures: the shared data folder, seeded randomness, random rigid transforms."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uscal.phantoms.builtin import builtin_phantom
from uscal.phantoms.model import PhantomDefinition

REPO = Path(__file__).resolve().parents[1]


def shared_path() -> Path:
    """``$USCAL_SHARED`` or ``<repo>/../shared``: the shared data, read in place."""
    return Path(os.environ.get("USCAL_SHARED", REPO.parent / "shared"))


@pytest.hookimpl(wrapper=True)
def pytest_collect_file(file_path: Path, parent: pytest.Collector) -> object:
    """No doctest collection under ``tests/`` (``--doctest-modules`` is for ``uscal/``).

    The test folders hold several ``conftest.py``: collecting them as doctest modules would
    import them all under the one name ``conftest``. Test modules carry no examples.
    """
    collected = yield
    return [node for node in collected if type(node).__name__ != "DoctestModule"]


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    path = shared_path()
    if not (path / "data" / "plus").is_dir():
        pytest.fail(f"shared data not found at {path} (set USCAL_SHARED)")
    return path


@pytest.fixture(scope="session")
def plus_dir(shared_dir: Path) -> Path:
    """The real PLUS files of ``shared/data/plus``."""
    return shared_dir / "data" / "plus"


@pytest.fixture(scope="session")
def real_capture_path(plus_dir: Path) -> Path:
    return plus_dir / "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha"


@pytest.fixture(scope="session")
def fcal20_config_path(plus_dir: Path) -> Path:
    return plus_dir / "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"


@pytest.fixture(scope="session")
def fcal3_config_path(plus_dir: Path) -> Path:
    return plus_dir / "PlusDeviceSet_fCal_Ultrasonix_C5-2_NDIPolaris_fCal3.xml"


@pytest.fixture(scope="session")
def fcal20_phantom() -> PhantomDefinition:
    """The fCal 2.0 phantom, built in: equal to the definition of ``fcal20_config_path``.

    Tests that need only the phantom (not a real capture or a PLUS config) use this one, so
    they run without the shared data; ``tests/phantoms/test_geometry.py`` checks the equality
    against the shared PLUS config.
    """
    return builtin_phantom("fcal-2.0").definition


@pytest.fixture(scope="session")
def fcal3_phantom() -> PhantomDefinition:
    """The fCal 3.x (Triple-N) phantom, built in: equal to ``fcal3_config_path``'s definition."""
    return builtin_phantom("fcal-3.1").definition


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261212)


@pytest.fixture
def random_rigid(rng: np.random.Generator) -> Callable[..., np.ndarray]:
    """Factory of generic rigid 4x4 transforms (never a pure translation)."""

    def make(scale_mm: float = 100.0) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        t[:3, 3] = rng.normal(0.0, scale_mm, 3)
        return t

    return make
