"""The architecture of ``uscal/``, checked by an AST scan of its source.

- Size limits: no function over 80 lines (its docstring not counted; a
  command's argparse option table aside), no file over 700 lines, no function
  with more than 8 parameters (``self`` / ``cls`` not counted: pass a frozen
  options dataclass instead).
- One-way layering: ``trackers <- phantoms <- calib <- shape <- simulate <-
  commands``, over the base modules (``uscal._errors``, ``_files``, ...); inside
  ``calib``, the workflows import each other only as :mod:`uscal.calib` documents.
- Package faces: every ``__init__.py`` states ``__all__`` as a literal, every
  name in it imports, and no module hides imports in a module ``__getattr__``.

The scan functions take source text, so the tests at the end feed them
synthetic offenders: each rule can fail.
"""

from __future__ import annotations

import ast
import importlib
import re
from collections.abc import Iterable
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "uscal"

MAX_FUNCTION_LINES = 80
MAX_FILE_LINES = 700
MAX_PARAMETERS = 8

# layers from the bottom up: a module may import its own layer and those below it
LAYERS = ("base", "trackers", "phantoms", "calib", "shape", "simulate", "_commands", "cli")

# old import paths kept for one release: each re-exports its new module (tests/simulate)
SHIMS = {
    "uscal.phantoms.simulate": "uscal.simulate.nwire",
    "uscal.phantoms._bmode": "uscal.simulate.bmode",
    "uscal.phantoms._trajectory": "uscal.simulate.trajectory",
    "uscal.shape.simulate": "uscal.simulate.catheter",
}

# inside calib (the uscal.calib docstring): nwire and stylus do not import each
# other, except that the stylus files read a config through nwire.config;
# temporal uses N-wire detection; validation uses nwire; stored_transforms reads
# the results of nwire and stylus; the shared modules (rigid, covariance,
# _resampling) use no workflow; nothing imports the face
CALIB_MAY_IMPORT: dict[str, frozenset[str]] = {
    "shared": frozenset({"shared"}),
    "nwire": frozenset({"nwire", "shared"}),
    "stylus": frozenset({"stylus", "nwire.config", "shared"}),
    "temporal": frozenset({"temporal", "nwire", "shared"}),
    "validation": frozenset({"validation", "nwire", "shared"}),
    "stored_transforms": frozenset({"stored_transforms", "nwire", "stylus", "shared"}),
}

# argparse calls an option table is made of
_OPTION_CALLS = frozenset(
    {
        "add_argument",
        "add_argument_group",
        "add_mutually_exclusive_group",
        "add_parser",
        "add_subparsers",
        "set_defaults",
    }
)


# ---------------------------------------------------------------- the scan


def module_name(path: Path) -> str:
    """``uscal/calib/nwire/config.py`` -> ``uscal.calib.nwire.config`` (packages by folder)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _sources() -> list[tuple[Path, str]]:
    return [(path, path.read_text(encoding="utf-8")) for path in sorted(PACKAGE.rglob("*.py"))]


def _functions(tree: ast.AST) -> Iterable[ast.FunctionDef | ast.AsyncFunctionDef]:
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def _has_docstring(body: list[ast.stmt]) -> bool:
    first = body[0]
    return (
        isinstance(first, ast.Expr)
        and isinstance(first.value, ast.Constant)
        and isinstance(first.value.value, str)
    )


def function_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of the body after the docstring (the signature and docstring not counted)."""
    body = node.body
    assert node.end_lineno is not None
    if _has_docstring(body):
        start = body[1].lineno if len(body) > 1 else node.end_lineno
    else:
        start = body[0].lineno
    return node.end_lineno - start + 1


def parameter_count(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Named parameters (positional and keyword-only), ``self`` / ``cls`` not counted."""
    args = node.args
    count = len(args.posonlyargs) + len(args.args) + len(args.kwonlyargs)
    first = (args.posonlyargs + args.args)[:1]
    if first and first[0].arg in ("self", "cls"):
        count -= 1
    return count


def _is_option_call(value: ast.expr) -> bool:
    """``p.add_argument(...)``, ``parser.add_argument_group(...)``, ``add_x_option(p)``."""
    if not isinstance(value, ast.Call):
        return False
    func = value.func
    if isinstance(func, ast.Attribute):
        return func.attr in _OPTION_CALLS
    # the shared option helpers of uscal._commands (add_phantom_option, add_*_options, ...)
    return isinstance(func, ast.Name) and func.id.startswith("add_")


def is_option_table(node: ast.FunctionDef | ast.AsyncFunctionDef, module: str) -> bool:
    """A command module's ``register`` or an ``add_*_options`` helper that only adds options.

    Exempt from the length limit: an argparse option table grows with the
    options and has no logic to split. Its statements may only be imports (the
    names its ``choices`` come from), argparse calls and their assignments
    (``p = subparsers.add_parser(...)``, ``group = p.add_argument_group(...)``)
    and calls of the shared option helpers (``add_phantom_option(p)``).
    """
    if not module.startswith("uscal._commands."):
        return False
    if node.name != "register" and re.fullmatch(r"add_\w+_options", node.name) is None:
        return False
    body = node.body[1:] if _has_docstring(node.body) else node.body
    for statement in body:
        if isinstance(statement, (ast.Import, ast.ImportFrom)):
            continue
        if isinstance(statement, (ast.Expr, ast.Assign)) and _is_option_call(statement.value):
            continue
        return False
    return True


def size_violations(source: str, module: str) -> list[str]:
    """Every breach of the size limits in one module's ``source``, as readable lines."""
    found = []
    n_lines = len(source.splitlines())
    if n_lines > MAX_FILE_LINES:
        found.append(f"{module}: {n_lines} lines (limit {MAX_FILE_LINES})")
    for node in _functions(ast.parse(source)):
        where = f"{module}:{node.lineno} {node.name}"
        lines = function_lines(node)
        if lines > MAX_FUNCTION_LINES and not is_option_table(node, module):
            found.append(f"{where}: {lines} lines (limit {MAX_FUNCTION_LINES})")
        params = parameter_count(node)
        if params > MAX_PARAMETERS:
            found.append(f"{where}: {params} parameters (limit {MAX_PARAMETERS})")
    return found


def imported_modules(
    source: str, module: str, *, is_package: bool, known: frozenset[str]
) -> set[str]:
    """The uscal modules ``source`` imports anywhere (function-level imports included).

    Relative imports are resolved against ``module``; ``from a import b`` names
    the module ``a.b`` when that is a module of ``known``, else ``a``.
    """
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
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in known else base)
    return {m for m in found if m == "uscal" or m.startswith("uscal.")}


def layer(module: str) -> str:
    """The layer of a uscal module (see :data:`LAYERS`)."""
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else ""
    if top in ("cli", "__main__"):
        return "cli"
    return top if top in LAYERS else "base"


def calib_unit(module: str) -> str | None:
    """The unit of a calib module in :data:`CALIB_MAY_IMPORT` (``face`` for ``uscal.calib``)."""
    parts = module.split(".")
    if parts[:2] != ["uscal", "calib"]:
        return None
    if len(parts) == 2:
        return "face"
    if parts[2:4] == ["nwire", "config"]:
        return "nwire.config"
    if parts[2] in ("nwire", "stylus", "temporal", "validation", "stored_transforms"):
        return parts[2]
    return "shared"


def layering_violations(module: str, imports: Iterable[str]) -> list[str]:
    """Every import of ``module`` that points up the layers or across the calib workflows."""
    found = []
    own = LAYERS.index(layer(module))
    unit = calib_unit(module)
    for target in sorted(imports):
        if SHIMS.get(module) == target:
            continue
        if LAYERS.index(layer(target)) > own:
            found.append(f"{module} imports {target}: {layer(module)} is below {layer(target)}")
        target_unit = calib_unit(target)
        if unit in (None, "face") or target_unit is None:
            continue
        allowed = CALIB_MAY_IMPORT["nwire" if unit == "nwire.config" else unit]
        if target_unit not in allowed and not (
            target_unit == "nwire.config" and "nwire" in allowed
        ):
            found.append(f"{module} imports {target}: calib.{unit} may not use calib.{target_unit}")
    return found


def face_violations(source: str, module: str) -> list[str]:
    """A package face without a literal ``__all__``, or any module with a ``__getattr__``."""
    tree = ast.parse(source)
    found = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == "__getattr__":
            found.append(f"{module}: module-level __getattr__ (hides imports from static tools)")
        targets = node.targets if isinstance(node, ast.Assign) else []
        if any(isinstance(t, ast.Name) and t.id == "__getattr__" for t in targets):
            found.append(f"{module}: module-level __getattr__ (hides imports from static tools)")
    if module.split(".")[-1] != "__init__":
        return found
    names = _literal_all(tree)
    if names is None:
        found.append(f"{module}: no literal __all__ (a list or tuple of names)")
    return found


def _literal_all(tree: ast.Module) -> list[str] | None:
    """The names of a module-level ``__all__ = [...]`` of string literals, else None."""
    for node in tree.body:
        if isinstance(node, ast.Assign):
            targets, value = node.targets, node.value
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            targets, value = [node.target], node.value
        else:
            continue
        if not any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
            continue
        if isinstance(value, (ast.List, ast.Tuple)) and all(
            isinstance(e, ast.Constant) and isinstance(e.value, str) for e in value.elts
        ):
            return [e.value for e in value.elts]  # type: ignore[attr-defined]
        return None
    return None


# ---------------------------------------------------------------- the rules on uscal/


SOURCES = _sources()
KNOWN = frozenset(module_name(path) for path, _ in SOURCES)
INITS = [path for path, _ in SOURCES if path.name == "__init__.py"]


def test_the_scan_sees_the_whole_package() -> None:
    assert {"uscal.trackers.plus_config", "uscal.calib.nwire.config", "uscal.cli"} <= KNOWN
    assert len(SOURCES) > 100


def test_no_file_over_700_lines() -> None:
    found = [
        v
        for path, src in SOURCES
        for v in size_violations(src, module_name(path))
        if " lines (limit 700)" in v
    ]
    assert not found, "\n".join(found)


def test_no_function_over_80_lines() -> None:
    found = [
        v
        for path, src in SOURCES
        for v in size_violations(src, module_name(path))
        if "(limit 80)" in v
    ]
    assert not found, "\n".join(found)


def test_no_function_over_8_parameters() -> None:
    found = [
        v
        for path, src in SOURCES
        for v in size_violations(src, module_name(path))
        if "parameters" in v
    ]
    assert not found, "\n".join(found)


def test_packages_import_only_down_the_layers() -> None:
    found = []
    for path, src in SOURCES:
        name = module_name(path)
        imports = imported_modules(src, name, is_package=path.name == "__init__.py", known=KNOWN)
        found += layering_violations(name, imports)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("old", sorted(SHIMS))
def test_a_shim_imports_only_its_new_module(old: str) -> None:
    # the one exception to the layering: an old path re-exporting a moved module
    path = PACKAGE.parent / (old.replace(".", "/") + ".py")
    imports = imported_modules(path.read_text(encoding="utf-8"), old, is_package=False, known=KNOWN)
    assert imports == {SHIMS[old]}


def test_no_module_hides_imports_and_every_face_lists_its_names() -> None:
    found = []
    for path, src in SOURCES:
        name = module_name(path) + (".__init__" if path.name == "__init__.py" else "")
        found += face_violations(src, name)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("path", INITS, ids=[module_name(p) for p in INITS])
def test_every_name_in_a_face_imports(path: Path) -> None:
    package = module_name(path)
    names = _literal_all(ast.parse(path.read_text(encoding="utf-8")))
    assert names is not None, f"{package}: no literal __all__"
    assert len(names) == len(set(names)), f"{package}: a name is listed twice"
    module = importlib.import_module(package)
    missing = []
    for name in names:  # what ``from package import name`` does: attribute, else submodule
        if hasattr(module, name):
            continue
        try:
            importlib.import_module(f"{package}.{name}")
        except ModuleNotFoundError:
            missing.append(name)
    assert not missing, f"{package}.__all__ names what it cannot import: {missing}"


# ---------------------------------------------------------------- the scan can fail


def _long_function(name: str, lines: int, *, docstring: bool = True) -> str:
    doc = '    """Doc.\n\n    More doc.\n    """\n' if docstring else ""
    body = "".join(f"    x{i} = {i}\n" for i in range(lines - 1)) + "    return 0\n"
    return f"def {name}():\n{doc}{body}"


def test_a_function_over_80_lines_is_found_and_its_docstring_is_not_counted() -> None:
    assert size_violations(_long_function("f", 80), "uscal.calib.x") == []
    assert size_violations(_long_function("f", 80, docstring=False), "uscal.calib.x") == []
    found = size_violations(_long_function("f", 81), "uscal.calib.x")
    assert found == ["uscal.calib.x:1 f: 81 lines (limit 80)"]
    nested = "class A:\n" + "\n".join(
        "    " + line for line in _long_function("m", 90).splitlines()
    )
    assert size_violations(nested, "uscal.shape.y") == ["uscal.shape.y:2 m: 90 lines (limit 80)"]


def test_only_a_pure_option_table_in_a_command_module_is_exempt() -> None:
    adds = "".join(f"    p.add_argument('--o{i}', type=int, help='o')\n" for i in range(90))
    table = (
        "def register(subparsers):\n    '''The options.'''\n"
        "    from uscal.shape.registry import SHAPE_FILTERS\n"
        "    p = subparsers.add_parser('x', help='x')\n"
        "    group = p.add_argument_group('g')\n" + adds + "    add_common_options(p)\n"
    )
    assert size_violations(table, "uscal._commands.x") == []
    helper = table.replace("def register(subparsers)", "def add_tank_options(subparsers)")
    assert size_violations(helper, "uscal._commands.x") == []
    # the same table outside the commands, or with logic in it, counts
    assert len(size_violations(table, "uscal.calib.x")) == 1
    logic = table.replace("    group =", "    if SHAPE_FILTERS:\n        pass\n    group =")
    assert len(size_violations(logic, "uscal._commands.x")) == 1
    other = table.replace("def register(subparsers)", "def run(subparsers)")
    assert len(size_violations(other, "uscal._commands.x")) == 1


def test_a_file_over_700_lines_is_found() -> None:
    assert size_violations("x = 1\n" * 700, "uscal.trackers.z") == []
    assert size_violations("x = 1\n" * 701, "uscal.trackers.z") == [
        "uscal.trackers.z: 701 lines (limit 700)"
    ]


def test_more_than_8_parameters_are_found_self_aside() -> None:
    eight = "def f(a, b, /, c, d, *args, e, f, g, h, **kw):\n    return 0\n"
    assert size_violations(eight, "uscal.shape.q") == []
    method = "class K:\n    def m(self, a, b, c, d, e, f, g, h):\n        return 0\n"
    assert size_violations(method, "uscal.shape.q") == []
    nine = "def f(a, b, c, d, e, f, g, h, *, i=1):\n    return 0\n"
    assert size_violations(nine, "uscal.shape.q") == ["uscal.shape.q:1 f: 9 parameters (limit 8)"]


def test_an_upward_import_is_found_however_it_is_written() -> None:
    known = frozenset({"uscal.calib", "uscal.calib.nwire", "uscal.calib.nwire.metrics"})
    source = (
        "from uscal.calib.nwire import metrics\n"
        "def f():\n    from ..calib import covariance\n    import uscal.shape.filters\n"
    )
    imports = imported_modules(source, "uscal.trackers.io", is_package=False, known=known)
    assert imports == {"uscal.calib.nwire.metrics", "uscal.calib", "uscal.shape.filters"}
    found = layering_violations("uscal.trackers.io", imports)
    assert len(found) == 3 and all("trackers is below" in v for v in found)
    assert layering_violations("uscal.phantoms.cad", {"uscal.simulate.bmode"}) == [
        "uscal.phantoms.cad imports uscal.simulate.bmode: phantoms is below simulate"
    ]
    assert layering_violations("uscal.shape.filters", {"uscal._commands.shape"}) != []
    assert layering_violations("uscal._errors", {"uscal.trackers.se3"}) != []
    # downward imports and the base modules are fine
    assert layering_violations("uscal.shape.reconstruct", {"uscal.calib.covariance"}) == []
    assert layering_violations("uscal.calib.rigid", {"uscal._errors", "uscal"}) == []


def test_calib_workflows_import_each_other_only_as_documented() -> None:
    allowed = {
        "uscal.calib.stylus.io": "uscal.calib.nwire.config",
        "uscal.calib.temporal.lag": "uscal.calib.nwire.capture_detection",
        "uscal.calib.validation": "uscal.calib.nwire.metrics",
        "uscal.calib.nwire.closed_form": "uscal.calib.rigid",
        "uscal.calib.stylus.landmarks": "uscal.calib.rigid",
        "uscal.calib.nwire.calibrate": "uscal.calib.nwire.config",
        "uscal.calib": "uscal.calib.stylus.io",
    }
    for module, target in allowed.items():
        assert layering_violations(module, {target}) == [], (module, target)
    refused = {
        "uscal.calib.nwire.calibrate": "uscal.calib.stylus.pivot",
        "uscal.calib.stylus.io": "uscal.calib.nwire.metrics",
        "uscal.calib.stylus.pivot": "uscal.calib.nwire",
        "uscal.calib.stylus.landmarks": "uscal.calib.temporal.lag",
        "uscal.calib.nwire.config": "uscal.calib.stylus.io",
        "uscal.calib.nwire.metrics": "uscal.calib.validation",
        "uscal.calib.covariance": "uscal.calib.nwire.uncertainty",
        "uscal.calib.temporal.lag": "uscal.calib.stylus",
        "uscal.calib.rigid": "uscal.calib",
    }
    for module, target in refused.items():
        assert len(layering_violations(module, {target})) == 1, (module, target)


def test_a_hidden_import_or_a_face_without_all_is_found() -> None:
    lazy = "def __getattr__(name):\n    return 1\n"
    assert len(face_violations(lazy, "uscal.trackers.io")) == 1
    assert len(face_violations("__getattr__ = dict().get\n", "uscal.x")) == 1
    assert face_violations("__all__ = ['a']\na = 1\n", "uscal.x.__init__") == []
    assert face_violations("__all__: list[str] = []\n", "uscal.x.__init__") == []
    assert len(face_violations("a = 1\n", "uscal.x.__init__")) == 1
    assert len(face_violations("__all__ = sorted(globals())\n", "uscal.x.__init__")) == 1
    method = "class A:\n    def __getattr__(self, name):\n        return 1\n"
    assert face_violations(method, "uscal.x") == []  # a class may; only modules may not
