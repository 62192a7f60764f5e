"""The examples in the docstrings run, and say what they claim."""

import doctest
import importlib
import pkgutil

import pytest

import optosphere

# Every Python module of the package, subpackages and private modules included (``__main__``
# modules run the command when imported).
MODULES = ["optosphere"] + sorted(
    m.name for m in pkgutil.walk_packages(optosphere.__path__, "optosphere.")
    if not m.name.endswith("__main__") and importlib.util.find_spec(m.name).origin.endswith(".py"))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
