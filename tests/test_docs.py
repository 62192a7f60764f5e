"""The examples in the docstrings run, and say what they claim."""

import doctest
import importlib
import pkgutil

import pytest

import optosphere

MODULES = ["optosphere"] + [f"optosphere.{m.name}" for m in pkgutil.iter_modules(optosphere.__path__)
                            if not m.name.startswith("_")]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
