"""The simulators' package face and their old import paths.

That nothing below ``uscal.simulate`` imports it, and that each old path imports
only its new module, is checked with the other layering rules by
``tests/test_architecture.py``.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest
from test_architecture import SHIMS

PACKAGE = Path(__file__).resolve().parents[2] / "uscal"


@pytest.mark.parametrize(("old", "new"), sorted(SHIMS.items()))
def test_old_paths_re_export_the_same_objects(old: str, new: str) -> None:
    old_module, new_module = importlib.import_module(old), importlib.import_module(new)
    assert sorted(old_module.__all__) == sorted(new_module.__all__)
    for name in old_module.__all__:
        assert getattr(old_module, name) is getattr(new_module, name), (old, name)


def test_the_package_face_is_cheap_and_lists_every_simulator() -> None:
    code = (
        "import sys, uscal.simulate as s;"
        "heavy = [m for m in ('cv2', 'scipy', 'cadquery', 'matplotlib') if m in sys.modules];"
        "assert not heavy, heavy;"
        "loaded = [m for m in sys.modules if m.startswith('uscal.simulate.')];"
        "assert not loaded, loaded;"
        "print(' '.join(s.__all__))"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    modules = {p.stem for p in (PACKAGE / "simulate").glob("*.py") if not p.stem.startswith("_")}
    assert set(out.stdout.split()) == modules
