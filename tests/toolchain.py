"""Tests that need a tool a user may lack (TSan runtime, cross compiler, QEMU).

On a user's machine such a test skips and says why; under ``CI=true`` the tool is part of
the environment ``.ci/run`` installs, so its absence is a failure, not a skip.
"""

from __future__ import annotations

import os

import pytest


def missing(reason: str) -> None:
    """Skip with ``reason``, or fail with it when the environment variable CI is "true"."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true but {reason}", pytrace=False)
    pytest.skip(reason)
