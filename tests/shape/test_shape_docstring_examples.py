"""The docstring examples of the shape modules run and give what they show."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["uscal.shape.segmentation", "uscal.shape.filters", "uscal.shape.cmm"]


@pytest.mark.parametrize("name", MODULES)
def test_examples(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
