"""Fixtures of the phantom tests: each built-in phantom generated once per session.

CAD generation takes seconds, so the STL (and the other outputs) of each
built-in phantom are made once, through the CLI, and shared by the tests.
The tessellation is coarser than the default (0.1 mm) to save time; the
checks do not depend on it (holes and divots are exact at their centres).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest

from uscal.cli import main
from uscal.phantoms.builtin import builtin_phantom
from uscal.phantoms.geometry import PhantomGeometry

TEST_TOLERANCE_MM = "0.1"


@dataclass(frozen=True)
class Generated:
    geometry: PhantomGeometry
    folder: Path
    stl: Path
    definition: Path
    parts: Path
    step: Path | None
    stdout: str


def _generate(name: str, folder: Path, step: bool) -> Generated:
    import contextlib
    import io

    stl = folder / f"{name}.stl"
    definition = folder / f"{name}.xml"
    parts = folder / "parts"
    argv = [
        "phantom",
        name,
        "-o",
        str(stl),
        "--definition",
        str(definition),
        "--parts",
        str(parts),
        "--tolerance",
        TEST_TOLERANCE_MM,
    ]
    step_path = None
    if step:
        step_path = folder / f"{name}.step"
        argv += ["--step", str(step_path)]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(argv)
    assert code == 0
    return Generated(
        builtin_phantom(name), folder, stl, definition, parts, step_path, out.getvalue()
    )


@pytest.fixture(scope="session")
def fcal20_generated(tmp_path_factory: pytest.TempPathFactory) -> Generated:
    return _generate("fcal-2.0", tmp_path_factory.mktemp("fcal20"), step=True)


@pytest.fixture(scope="session")
def fcal31_generated(tmp_path_factory: pytest.TempPathFactory) -> Generated:
    return _generate("fcal-3.1", tmp_path_factory.mktemp("fcal31"), step=False)


@pytest.fixture(scope="session", params=["fcal-2.0", "fcal-3.1"])
def generated(request: pytest.FixtureRequest) -> Generated:
    fixture = "fcal20_generated" if request.param == "fcal-2.0" else "fcal31_generated"
    return request.getfixturevalue(fixture)


@pytest.fixture
def fcal20_spec() -> dict:
    """fCal 2.0 written as a custom spec (a fresh copy per test)."""
    from test_spec import FCAL20_SPEC

    return json.loads(json.dumps(FCAL20_SPEC))
