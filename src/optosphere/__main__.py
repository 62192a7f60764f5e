"""``python -m optosphere``: the same as the ``optosphere`` command."""

from .cli import entry

entry()
