"""The compiled C core, :mod:`optosphere._core` (csrc/ with its CPython binding), loaded once.

Shared by the C estimation engine and the C recursive least squares; a source checkout
without a build has none, and the NumPy reference runs instead.
"""

from __future__ import annotations

import importlib

try:
    core = importlib.import_module("._core", __package__)
except ImportError as exc:  # pragma: no cover - exercised only without a build
    core = None
    IMPORT_ERROR: ImportError | None = exc
else:
    IMPORT_ERROR = None

__all__ = ["core", "available", "require", "warn_fallback"]


def available() -> bool:
    """True if the compiled core :mod:`optosphere._core` could be imported."""
    return core is not None


def require() -> None:
    """Raise ImportError (saying how to build it) if the compiled core is missing."""
    if core is None:
        raise ImportError(
            "optosphere._core is not built; install the package with `pip install .` "
            "(or `pip install -e .`), which compiles csrc/ with the system's C compiler"
        ) from IMPORT_ERROR


_warned = False


def warn_fallback() -> None:
    """Warn once per process that the NumPy reference runs because the core is not built."""
    global _warned
    if core is None and not _warned:
        _warned = True
        import warnings

        warnings.warn(
            f"optosphere._core is not built ({IMPORT_ERROR}); using the NumPy reference, which is "
            "correct but slower. `pip install .` compiles the C core.",
            RuntimeWarning,
            stacklevel=3,
        )
