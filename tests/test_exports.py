"""The subpackages re-export their entry points lazily and import nothing heavy."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest


@pytest.mark.parametrize("package", ["uscal.calib", "uscal.phantoms", "uscal.trackers"])
def test_every_exported_name_resolves_to_its_module_object(package: str) -> None:
    module = importlib.import_module(package)
    lazy = getattr(module, "_LAZY", getattr(module, "_EXPORTS", {}))
    for name in module.__all__:
        value = getattr(module, name)
        if name in lazy:
            source = lazy[name]
            source = source if source.startswith("uscal.") else f"{package}.{source}"
            assert value is getattr(importlib.import_module(source), name), name
            assert name in importlib.import_module(source).__all__, (source, name)
    assert set(lazy) <= set(module.__all__)
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018


def test_importing_the_subpackages_loads_no_heavy_module() -> None:
    code = (
        "import sys; import uscal.calib, uscal.phantoms, uscal.trackers;"
        "heavy = [m for m in ('cadquery', 'matplotlib', 'trimesh') if m in sys.modules];"
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
