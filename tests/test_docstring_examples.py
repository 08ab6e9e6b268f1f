"""Every docstring example in ``uscal/`` runs with the suite (``--doctest-modules``).

The examples themselves run as doctest items of the ``uscal`` modules (pyproject's
``testpaths`` holds ``uscal`` and ``addopts`` ``--doctest-modules``); these tests
check that none escapes: each ``>>>`` prompt in the source is one doctest finds, and
none is skipped.
"""

from __future__ import annotations

import doctest
import importlib
import re
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "uscal"

# a prompt holding only a comment is no example (doctest drops it)
_PROMPT = re.compile(r"^\s*>>>(?! *#)(?: |$)", re.MULTILINE)


def _modules_with_prompts() -> list[tuple[str, int]]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        count = len(_PROMPT.findall(path.read_text(encoding="utf-8")))
        if count:
            parts = path.relative_to(REPO).with_suffix("").parts
            found.append((".".join(parts[:-1] if parts[-1] == "__init__" else parts), count))
    return found


MODULES = _modules_with_prompts()


def test_the_suite_collects_the_examples_of_uscal() -> None:
    config = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    options = config["tool"]["pytest"]["ini_options"]
    assert "uscal" in options["testpaths"]
    assert "--doctest-modules" in options["addopts"].split()
    assert len(MODULES) >= 20  # the scan below sees the examples


@pytest.mark.parametrize(("name", "prompts"), MODULES, ids=[m for m, _ in MODULES])
def test_every_example_is_found_and_none_is_skipped(name: str, prompts: int) -> None:
    tests = doctest.DocTestFinder().find(importlib.import_module(name))
    examples = [example for test in tests for example in test.examples]
    # a prompt doctest does not find sits where it never looks (a comment, a plain string)
    assert len(examples) == prompts, f"{name}: {prompts} prompts, {len(examples)} examples found"
    skipped = [e.source.strip() for e in examples if e.options.get(doctest.SKIP)]
    assert not skipped, f"{name}: skipped examples {skipped}"


def test_the_prompt_count_sees_what_doctest_would_miss() -> None:
    source = '"""Doc.\n\n>>> 1 + 1\n2\n>>> # a comment\n"""\nX = """\n>>> 2\n"""\n'
    assert len(_PROMPT.findall(source)) == 2  # the module docstring's and the plain string's
    module = type(importlib)("probe")
    exec(compile(source, "probe", "exec"), module.__dict__)
    tests = doctest.DocTestFinder().find(module)
    assert sum(len(t.examples) for t in tests) == 1  # so the parametrised test would fail
