"""The one exception type for bad input (docs/conventions.md §4: exit status 2, one line, no traceback)."""

from __future__ import annotations

import os

__all__ = ["InputError"]


class InputError(ValueError):
    """Input that the user has to fix: a file, a field, a row, a value.

    The message is one line and names where the fault is, e.g.
    ``log.csv: row 17, column s3_dx: 'abc' is not a number``.

    Parameters
    ----------
    message : str
        What is wrong and, where it helps, what to do about it.
    path : str or os.PathLike, optional
        The file at fault.
    row : int, optional
        1-based line number in the file (the header is line 1).
    field : str, optional
        Column name or TOML key at fault.
    """

    def __init__(self, message: str, *, path=None, row: int | None = None, field: str | None = None):
        self.path = os.fspath(path) if path is not None else None
        if self.path == "-":
            self.path = "standard input"
        self.row = row
        self.field = field
        self.reason = message
        where = []
        if row is not None:
            where.append(f"line {row}")
        if field is not None:
            where.append(f"{'column' if row is not None else 'field'} {field}")
        prefix = f"{self.path}: " if self.path else ""
        loc = ", ".join(where)
        super().__init__(f"{prefix}{loc + ': ' if loc else ''}{message}")
