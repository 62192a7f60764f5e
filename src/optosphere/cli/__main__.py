"""``python -m optosphere.cli``: the same as the ``optosphere`` command."""

from . import entry

entry()
