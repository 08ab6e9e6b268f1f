"""The simulators form one package that nothing in the library below it imports."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "uscal"

# old import paths kept for one release: each re-exports one simulator module
SHIMS = {
    "uscal.phantoms.simulate": "uscal.simulate.nwire",
    "uscal.phantoms._bmode": "uscal.simulate.bmode",
    "uscal.phantoms._trajectory": "uscal.simulate.trajectory",
    "uscal.shape.simulate": "uscal.simulate.catheter",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported_modules(path: Path) -> set[str]:
    source = path.read_text(encoding="utf-8")
    return _imports(source, _module_name(path), path.name == "__init__.py")


def _imports(source: str, module: str, is_package: bool) -> set[str]:
    """Every module an ``import`` or ``from ... import`` anywhere in ``source`` names
    (function-level imports included; relative imports resolved against ``module``)."""
    package = module if is_package else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                anchor = ".".join(parts[: len(parts) - node.level + 1])
                base = f"{anchor}.{base}" if base else anchor
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def _is_simulate(module: str) -> bool:
    return module == "uscal.simulate" or module.startswith("uscal.simulate.")


def test_no_library_module_outside_simulate_imports_it() -> None:
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = _module_name(path)
        if _is_simulate(name) or name.startswith("uscal._commands") or name in SHIMS:
            continue
        wrong = sorted(m for m in _imported_modules(path) if _is_simulate(m))
        if wrong:
            offenders.append(f"{name}: {', '.join(wrong)}")
    assert not offenders, offenders


def test_the_scan_sees_absolute_relative_and_local_imports() -> None:
    # the rule's check must be able to fail: a calib module importing a simulator every way
    source = "from ..simulate import nwire\n\ndef f():\n    import uscal.simulate.stylus\n"
    imports = _imports(source, "uscal.calib.probe", is_package=False)
    assert {"uscal.simulate", "uscal.simulate.nwire", "uscal.simulate.stylus"} <= imports
    assert _imports("from . import metrics\n", "uscal.calib", True) >= {"uscal.calib.metrics"}


@pytest.mark.parametrize(("old", "new"), sorted(SHIMS.items()))
def test_old_paths_re_export_the_same_objects(old: str, new: str) -> None:
    old_module, new_module = importlib.import_module(old), importlib.import_module(new)
    assert sorted(old_module.__all__) == sorted(new_module.__all__)
    for name in old_module.__all__:
        assert getattr(old_module, name) is getattr(new_module, name), (old, name)
    # a shim imports its new module and nothing else
    path = PACKAGE.parent / (old.replace(".", "/") + ".py")
    assert _imported_modules(path) - {new} <= {f"{new}.{n}" for n in old_module.__all__}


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
