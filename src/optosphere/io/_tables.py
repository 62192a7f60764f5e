"""Numeric tables by file suffix: CSV (``.csv``, ``.csv.gz``; NumPy only) or Parquet (``.parquet``;
pyarrow, the ``parquet`` extra).  Whole or in pieces; writing is always atomic.

In a Parquet file there are no lines: errors name a row by the line it has in the file's CSV
form (header = line 1, first data row = line 2), which is what ``optosphere convert`` writes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from . import parquet
from ._csv import EXACT, CsvTableWriter, _iter_table, _read_table, _Table, leading_comments, write_csv

__all__ = ["read_table", "iter_table", "table_writer", "write_table", "is_parquet", "file_comments"]

is_parquet = parquet.is_parquet

#: Rows per piece when a table is read in pieces (about 60 MB of arrays for 8 sensors).
CHUNK_ROWS = 262_144


def _parquet_line(k: int) -> int:
    return k + 2


def split_views(data: np.ndarray, split: Sequence[int | None]) -> parquet.Pieces:
    """An (n, k) table as :class:`~.parquet.Pieces` of column groups (views: nothing is
    known about their values)."""
    widths = parquet._groups(split, data.shape[1])
    edges = np.cumsum([0] + widths)
    return parquet.Pieces([data[:, a:b] for a, b in zip(edges[:-1], edges[1:])], [False] * len(widths),
                          [False] * len(widths))


def read_table(path, wanted, required: Sequence[str], split: Sequence[int | None] | None = None) -> _Table:
    """The columns ``wanted`` (names, a callable picking them from the header, or None for all).

    ``split``: widths of column groups (one None: the rest); the table's ``data`` is then
    :class:`~.parquet.Pieces` (from Parquet, each group a contiguous array of its own)."""
    if is_parquet(path):
        names, data = parquet.read_table(path, wanted, required, split)
        if len(data) == 0:
            from ..errors import InputError

            raise InputError("has columns but no data rows", path=path)
        return _Table(names, data, _parquet_line, parquet.comments(path))
    table = _read_table(Path(path), wanted, required)
    if split is not None:
        table.data = split_views(table.data, split)
    return table


def iter_table(path, wanted, required: Sequence[str], chunk_rows: int = CHUNK_ROWS,
               split: Sequence[int | None] | None = None
               ) -> tuple[list[str], Iterator[tuple[np.ndarray, callable, int]]]:
    """As :func:`read_table` in pieces: ``(names, iterator of (data, line_of_row, first_row))``,
    ``first_row`` the index of the piece's first row in the whole table; with ``split``,
    ``data`` is :class:`~.parquet.Pieces`."""
    if is_parquet(path):
        names, it = parquet.iter_table(path, wanted, required, chunk_rows, split)

        def gen_pq():
            start = 0
            for data in it:
                yield data, (lambda k, s=start: _parquet_line(s + k)), start
                start += len(data)
            if start == 0:
                from ..errors import InputError

                raise InputError("has columns but no data rows", path=path)

        return names, gen_pq()
    # CSV text is parsed in pieces of its own size (whole lines of about CHUNK_BYTES): they are
    # cut and joined into pieces of exactly chunk_rows rows, so that the pieces of a CSV log
    # and of the same log as Parquet are the same (the estimate in pieces of a multiple of the
    # C core's blocks is the one-piece result bit for bit).
    names, it = _iter_table(Path(path), wanted, required)

    def gen_csv():
        start = 0
        held: list[tuple[np.ndarray, callable, int]] = []  # (data, line_of_row, offset into it)
        have = 0
        for data, line_of_row in it:
            held.append((data, line_of_row, 0))
            have += len(data)
            while have >= chunk_rows:
                piece, lines = _take(held, chunk_rows)
                have -= chunk_rows
                yield (piece if split is None else split_views(piece, split)), lines, start
                start += chunk_rows
        if have:
            piece, lines = _take(held, have)
            yield (piece if split is None else split_views(piece, split)), lines, start

    return names, gen_csv()


def _take(held: list, m: int) -> tuple[np.ndarray, callable]:
    """The first ``m`` rows of the parsed pieces ``held`` (removed from it), and their
    ``line_of_row``."""
    data, lines, off = held[0]
    if len(data) - off >= m:  # within one parsed piece: a view
        if len(data) - off == m:
            held.pop(0)
        else:
            held[0] = (data, lines, off + m)
        return data[off:off + m], (lambda k, f=lines, o=off: f(o + k))
    parts, where = [], []
    got = 0
    while got < m:
        data, lines, off = held[0]
        take = min(m - got, len(data) - off)
        parts.append(data[off:off + take])
        where.append((got, lines, off))
        got += take
        if off + take == len(data):
            held.pop(0)
        else:
            held[0] = (data, lines, off + take)

    def line_of_row(k: int) -> int:
        for first, f, o in reversed(where):
            if k >= first:
                return f(o + k - first)
        raise IndexError(k)

    return np.concatenate(parts), line_of_row


def table_writer(path, columns: Sequence[str], decimals: Sequence[int], comments: Sequence[str] = (),
                 required: Sequence[bool] | None = None, types: Sequence[str | None] | None = None):
    """A writer with ``write(data)`` and context-manager commit, CSV or Parquet by suffix.
    ``decimals`` as :func:`write_csv`; in Parquet, columns of 0 decimals are integers.
    ``comments``: ``#`` lines after a CSV header (schema metadata in Parquet).  ``required``:
    columns with a value in every row, required fields in Parquet (a missing value there is
    :class:`~.parquet.MissingValue`); a CSV has no such notion (an empty cell is written).
    ``types``: per column its Parquet type fixed up front (``"int32"``, ``"int64"``,
    ``"float64"``) or None (the first piece decides): what a caller knowing a column's range
    gives, so that no later piece can hold a value beyond the type (a value the type cannot
    hold is :class:`~.parquet.UnfitValue`); a CSV has no types."""
    if is_parquet(path):
        return parquet.ParquetTableWriter(path, columns, [d == 0 for d in decimals], comments, required, types)
    return CsvTableWriter(path, columns, decimals, comments)


def file_comments(path) -> list[str]:
    """The ``#`` comment lines at the top of a CSV table (a Parquet table's: its metadata)."""
    return parquet.comments(path) if is_parquet(path) else leading_comments(path)


def write_table(path, columns: Sequence[str], data: np.ndarray, decimals: Sequence[int] | int = EXACT,
                progress=None, comments: Sequence[str] = (), required: Sequence[bool] | None = None,
                types: Sequence[str | None] | None = None) -> None:
    """Write a whole numeric table, CSV or Parquet by suffix (``required`` and ``types`` as
    :func:`table_writer`)."""
    if isinstance(decimals, int):
        decimals = [decimals] * len(columns)
    if is_parquet(path):
        parquet.write_table(path, columns, data, [d == 0 for d in decimals], comments, required, types)
        if progress is not None:
            progress(len(data), len(data))
        return
    write_csv(path, columns, data, decimals, progress=progress, comments=comments)
