"""The package's shape: stages import only the stages before them, and no module imports a
module that imports it back (docs/architecture.md)."""

import ast
import importlib.util
from pathlib import Path

import pytest

import optosphere

PKG = Path(optosphere.__file__).parent

# Each stage may import the ones before it, never one after it.
STAGES = ["errors", "_native", "io", "geometry", "estimation", "calibration", "simulation", "reports", "cli"]


def _modules() -> dict[str, Path]:
    mods = {}
    for path in PKG.rglob("*.py"):
        parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES.get(name, Path()).name == "__init__.py"


def _is_compiled(name: str) -> bool:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return False
    return spec is not None and not str(spec.origin).endswith(".py")


def _imports(name: str, path: Path) -> set[str]:
    """Modules of the package that ``name`` imports, anywhere in its source (also in functions)."""
    base = name if _is_package(name) else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "optosphere"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parent = base.split(".")
                parent = parent[: len(parent) - node.level + 1]
                target = ".".join(parent + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("optosphere"):
                continue
            for a in node.names:  # ``from . import x``: the submodule x if there is one
                sub = f"{target}.{a.name}"
                out.add(sub if sub in MODULES or _is_compiled(sub) else target)
    return {m for m in out if m in MODULES and m != name}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _stage(name: str) -> str | None:
    parts = name.split(".")
    return parts[1].removesuffix(".py") if len(parts) > 1 else None


def test_no_module_imports_a_module_that_imports_it_back():
    # Depth-first search for a cycle; report it as a chain of modules.
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(GRAPH[m]):
            if state.get(n) == 1:
                pytest.fail("import circle: " + " -> ".join(stack[stack.index(n):] + [n]))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_stages_import_only_earlier_stages():
    bad = []
    for m, deps in GRAPH.items():
        s = _stage(m)
        if s not in STAGES:
            continue
        for d in deps:
            t = _stage(d)
            if t in STAGES and STAGES.index(t) > STAGES.index(s):
                bad.append(f"{m} imports {d}")
    assert not bad, "; ".join(sorted(bad))


def test_the_public_api_of_the_contract_stays():
    import optosphere as osp

    for name in ["Layout", "read_log", "Log", "estimate", "calibrate", "Estimator", "simulate", "Track",
                 "read_attitude", "calibrate_report", "MonitorConfig", "InputError", "__version__"]:
        assert hasattr(osp, name), name
    assert importlib.util.find_spec("optosphere._core") is not None
