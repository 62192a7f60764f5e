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


def _project_text_files():
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    for top in ("src", "docs", "examples", "csrc", "tests"):
        for p in sorted((root / top).rglob("*")):
            if p.suffix in {".py", ".md", ".c", ".h", ".toml", ".txt"} and "egg-info" not in str(p):
                yield p
    yield root / "README.md"


def test_references_to_the_contract_point_at_the_shipped_document():
    # The contract ships as docs/conventions.md; "SPEC" is a file the project does not contain,
    # and every "docs/conventions.md §N" cited names a section that exists.
    import re
    from pathlib import Path

    conventions = (Path(__file__).resolve().parent.parent / "docs" / "conventions.md").read_text()
    sections = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", conventions, flags=re.M))
    assert {"1", "2", "3", "3.1", "3.2", "3.3", "3.6", "4", "5"} <= sections
    for p in _project_text_files():
        if p.name == "test_docs.py":
            continue
        text = p.read_text(encoding="utf-8", errors="replace")
        assert not re.search(r"\bSPEC\b", text), f"{p} cites SPEC"
        for ref in re.findall(r"conventions\.md §(\d+(?:\.\d+)?)", text):
            assert ref in sections, f"{p} cites docs/conventions.md §{ref}, which does not exist"
