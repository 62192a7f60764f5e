"""Apache Parquet tables through pyarrow (the optional extra ``optosphere[parquet]``).

The package's one Parquet helper: sensor logs, attitude files and study tables use it.
Columns are named as in the CSV formats (docs: the log and attitude formats), one numeric
column each; "no value" (an empty CSV cell, NaN in the arrays) is a Parquet null, so Pandas,
Polars, DuckDB and Dask see a missing value.  Columns written with 0 decimals in the CSV
(counts, squal, flags, sensor masks) are 32-bit integers when every value of the first rows
written is whole (64-bit beyond 2^31), else float64.  Reading gives float64 with NaN for null,
whatever the column type was.  Compression: LZ4 for integer columns (the fastest codec to read
here; measured ~3x cheaper than snappy for logs of whole counts; every Parquet reader of the last
years takes it), none for float columns (the digits of an attitude do not compress).

Everything here is written atomically (a temporary file, renamed when complete), like the
CSV files.  The CSV path never imports pyarrow.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..errors import InputError
from ._csv import _discard, _PieceWriter, _publish

__all__ = ["SUFFIXES", "is_parquet", "available", "require", "write_table", "write_columns", "read_table",
           "iter_table", "ParquetTableWriter", "column_types"]

#: File name endings taken as Parquet (anything else is CSV).
SUFFIXES = (".parquet", ".pq")
#: Parquet compression codec of the files written.
COMPRESSION = "lz4"
#: Rows per Parquet row group when writing (bounded memory for readers that stream).
ROW_GROUP_ROWS = 262_144


#: Schema metadata key of the comment lines (how the file was made).
COMMENTS_KEY = b"optosphere.comments"


def is_parquet(path) -> bool:
    """True if ``path`` names a Parquet file (by its suffix, ``.parquet`` or ``.pq``)."""
    return str(path).lower().endswith(SUFFIXES)


def available() -> bool:
    """True if pyarrow is installed."""
    try:
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def require(path=None):
    """The ``pyarrow`` and ``pyarrow.parquet`` modules, or an InputError telling how to get them."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise InputError('Parquet files need pyarrow: pip install "optosphere[parquet]" (or use a .csv file)',
                         path=path) from None
    return pa, pq


def _column(pa, values: np.ndarray, integer: bool):
    """One Arrow array of float64 values; NaN -> null; whole values -> int32 (int64 beyond
    its range) if ``integer``."""
    v = np.ascontiguousarray(values, dtype=np.float64)
    nan = np.isnan(v)
    mask = nan if nan.any() else None
    if integer:
        w = np.where(nan, 0.0, v) if mask is not None else v
        if np.array_equal(w, np.round(w)):
            big = float(np.max(np.abs(w))) if len(w) else 0.0
            if big < 2.0**31:
                return pa.array(w.astype(np.int32), mask=mask)
            if big < 2.0**62:
                return pa.array(w.astype(np.int64), mask=mask)
    return pa.array(v, mask=mask)


def _column_of(pa, values: np.ndarray, integer: bool):
    """One Arrow array of one column of a part: integer arrays as they are (int32 when they
    fit), floats as :func:`_column` makes them."""
    if values.dtype.kind in "iu":
        v = np.ascontiguousarray(values)
        if len(v) and (v.max() >= 2**31 or v.min() < -2**31):
            return pa.array(v.astype(np.int64))
        return pa.array(v.astype(np.int32)) if integer else pa.array(v.astype(np.float64))
    return _column(pa, values, integer)


def _batch(pa, columns: Sequence[str], data: np.ndarray, integer: Sequence[bool]):
    data = np.asarray(data, dtype=np.float64)
    if data.ndim != 2 or data.shape[1] != len(columns):
        raise ValueError(f"data has shape {data.shape} for {len(columns)} columns")
    arrays = [_column(pa, data[:, j], integer[j]) for j in range(len(columns))]
    return pa.RecordBatch.from_arrays(arrays, names=list(columns))


class ParquetTableWriter(_PieceWriter):
    """Write a numeric table to a Parquet file in pieces, atomically.

    Parameters
    ----------
    path : path of the ``.parquet`` file (replaced only when :meth:`close` completes)
    columns : sequence of str, length k
    integer : sequence of bool, length k
        Columns to store as int64 (when every value of the first piece is whole; later
        pieces are cast to the same type).

    Use as a context manager: on an exception nothing is left behind.
    """

    def __init__(self, path, columns: Sequence[str], integer: Sequence[bool], comments: Sequence[str] = ()):
        self.pa, self.pq = require(path)
        # How the file was made (a CSV's "#" lines, e.g. the motion model): schema metadata.
        self.meta = {COMMENTS_KEY: "\n".join(comments).encode("utf-8")} if comments else None
        self.path = Path(path)
        if self.path.is_dir():
            raise IsADirectoryError(21, "is a folder, not a file", str(self.path))
        self.columns = list(columns)
        self.integer = list(integer)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        os.close(fd)
        self.writer = None
        self.schema = None
        self.rows = 0

    def write(self, data: np.ndarray) -> None:
        """Append rows ``data`` (n, k) float (NaN: null)."""
        self._write_batch(_batch(self.pa, self.columns, data, self.integer), len(data))

    def write_parts(self, parts: Sequence[np.ndarray]) -> None:
        """Append rows given as column blocks side by side (each (n,) or (n, k_b), float with
        NaN as null, or integer), as :meth:`CsvTableWriter.write_parts`: one Arrow array per
        column straight from its block, no table assembled."""
        arrays = []
        for p in parts:
            p = np.asarray(p)
            cols = [p] if p.ndim == 1 else [p[:, j] for j in range(p.shape[1])]
            for v in cols:
                arrays.append(_column_of(self.pa, v, self.integer[len(arrays)]))
        if len(arrays) != len(self.columns):
            raise ValueError(f"parts give {len(arrays)} columns for {len(self.columns)}")
        n = len(arrays[0]) if arrays else 0
        self._write_batch(self.pa.RecordBatch.from_arrays(arrays, names=self.columns), n)

    def _write_batch(self, batch, n: int) -> None:
        if self.meta is not None:
            batch = batch.replace_schema_metadata(self.meta)
        if self.writer is None:
            self.schema = batch.schema
            # Floats do not compress by dictionary; LZ4 reads fastest (see the module docstring).
            self.writer = self.pq.ParquetWriter(self.tmp, self.schema, compression=_codecs(self.pa, self.schema),
                                                use_dictionary=False)
        elif batch.schema != self.schema:
            # A later piece's column has fractions where the first was whole (or the reverse).
            batch = self.pa.RecordBatch.from_arrays(
                [self._cast(batch.column(j), self.schema.field(j).type) for j in range(len(self.columns))],
                schema=self.schema)
        self.writer.write_batch(batch, row_group_size=ROW_GROUP_ROWS)
        self.rows += n

    def _cast(self, arr, typ):
        if arr.type == typ:
            return arr
        if self.pa.types.is_integer(typ) and not self.pa.types.is_integer(arr.type):
            raise InputError("column values are not whole numbers where the first rows were; "
                             "cannot append them to the file's integer column", path=self.path)
        try:
            return arr.cast(typ)  # int32 <-> int64, int -> float64
        except self.pa.ArrowInvalid:
            raise InputError("column values beyond the range of the first rows' 32-bit integer column",
                             path=self.path) from None

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self.writer is None:  # no rows: still a valid file with the columns
            self.schema = self.pa.schema([(c, self.pa.float64()) for c in self.columns], metadata=self.meta)
            self.writer = self.pq.ParquetWriter(self.tmp, self.schema, compression=COMPRESSION)
        self.writer.close()
        _publish(self.tmp, self.path)

    def abort(self) -> None:
        """Drop everything written (the destination is untouched)."""
        try:
            if self.writer is not None:
                self.writer.close()
        finally:
            _discard(self.tmp)


def _codecs(pa, schema) -> dict:
    """Compression per column: LZ4 for integers (counts, flags, masks: they shrink several
    times), none for float64 (an attitude's digits do not compress: LZ4 gains ~8 % there and
    costs the writer ~15 % of its time)."""
    return {f.name: (COMPRESSION if pa.types.is_integer(f.type) else "none") for f in schema}


def comments(path) -> list[str]:
    """The comment lines a Parquet table was written with (none if it has none)."""
    pa, pf = _open(path)
    meta = pf.schema_arrow.metadata or {}
    text = meta.get(COMMENTS_KEY)
    return text.decode("utf-8", "replace").split("\n") if text else []


def write_table(path, columns: Sequence[str], data: np.ndarray, integer: Sequence[bool] | None = None,
                comments: Sequence[str] = ()) -> None:
    """Write a numeric table ``data`` (n, k) as Parquet, atomically; NaN is written as null.

    ``integer``: per column, store as int64 when every value is whole (default: none).
    """
    data = np.asarray(data, dtype=np.float64)
    integer = [False] * len(columns) if integer is None else list(integer)
    with ParquetTableWriter(path, columns, integer, comments) as w:
        for start in range(0, max(len(data), 1), ROW_GROUP_ROWS):
            if len(data):
                w.write(data[start:start + ROW_GROUP_ROWS])


def write_columns(path, columns: dict) -> None:
    """Write a table of named columns of mixed kinds (a results table), atomically.

    ``columns``: name -> sequence, all of one length; a column of strings is a Parquet
    string, of ints (bool excluded) int64, of other numbers float64 with NaN as null.
    """
    pa, pq = require(path)
    arrays = {}
    for name, values in columns.items():
        vals = list(values)
        if vals and all(isinstance(v, str) for v in vals):
            arrays[name] = pa.array(vals, type=pa.string())
        elif vals and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in vals):
            arrays[name] = pa.array(np.asarray(vals, dtype=np.int64))
        else:
            arrays[name] = _column(pa, np.asarray(vals, dtype=np.float64), False)
    table = pa.table(arrays)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp, compression="snappy")
        _publish(tmp, path)
    except BaseException:
        _discard(tmp)
        raise


def _open(path):
    pa, pq = require(path)
    p = Path(path)
    if p.is_dir():
        raise InputError("is a directory, not a Parquet file", path=p)
    try:
        return pa, pq.ParquetFile(p)
    except FileNotFoundError:
        raise InputError("no such file", path=p) from None
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"not a readable Parquet file ({exc})", path=p) from None


def _select(path, pf, wanted, required: Sequence[str]) -> list[str]:
    head = list(pf.schema_arrow.names)
    missing = [c for c in required if c not in head]
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        raise InputError(f"missing column(s) {shown}", path=path)
    if callable(wanted):
        wanted = wanted(head)
    names = list(wanted) if wanted is not None else head
    for c in names:
        typ = pf.schema_arrow.field(c).type
        import pyarrow as pa

        if not (pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_null(typ)):
            raise InputError(f"column {c!r} has type {typ}, not numbers", path=path, field=c)
    return names


#: Rows converted at a time into the (n, k) result: a block of every column stays in the
#: cache while it is interleaved (column by column over the whole piece, each column's pass
#: would stream the whole result through memory again: ~3x slower for 17 columns).
_BLOCK_ROWS = 8192


def _to_numpy(pa, table_or_batch, names: Sequence[str], out: np.ndarray | None = None) -> np.ndarray:
    """The columns ``names`` as one float64 array (n, k), null -> NaN (into ``out`` if given).

    Each column's values are viewed in place (no Arrow copy or cast where it has no nulls)
    and converted once, by the assignment into the result."""
    n = table_or_batch.num_rows
    out = np.empty((n, len(names))) if out is None else out
    cols = []
    for c in names:
        col = table_or_batch.column(c)
        chunks = col.chunks if isinstance(col, pa.ChunkedArray) else [col]
        parts = []
        for ch in chunks:
            if ch.null_count == 0 and (pa.types.is_integer(ch.type) or pa.types.is_floating(ch.type)):
                parts.append(ch.to_numpy(zero_copy_only=True))
            elif pa.types.is_null(ch.type):
                parts.append(np.full(len(ch), np.nan))
            else:
                parts.append(ch.cast(pa.float64()).to_numpy(zero_copy_only=False))  # null -> NaN
        cols.append(parts[0] if len(parts) == 1 else np.concatenate(parts) if parts else np.zeros(0))
    for r in range(0, n, _BLOCK_ROWS):
        s = slice(r, min(n, r + _BLOCK_ROWS))
        for j, v in enumerate(cols):
            out[s, j] = v[s]
    return out


def column_types(path) -> list[bool]:
    """Per column of a Parquet file: True if it holds integers."""
    pa, pf = _open(path)
    return [pa.types.is_integer(f.type) for f in pf.schema_arrow]


def read_table(path, wanted=None, required: Sequence[str] = ()) -> tuple[list[str], np.ndarray]:
    """Read numeric columns of a Parquet file: ``(names, data (n, k) float64)``, null -> NaN.

    ``wanted``: the columns, a callable that picks them from the file's column names, or
    None for all.  ``required`` columns missing raise InputError.
    """
    pa, pf = _open(path)
    names = _select(path, pf, wanted, required)
    # Row group by row group straight into the result: no Arrow table of the whole file
    # beside it (half the memory, and the values are converted while they are in the cache).
    out = np.empty((pf.metadata.num_rows, len(names)))
    row = 0
    try:
        for g in range(pf.metadata.num_row_groups):
            part = pf.read_row_group(g, columns=names, use_threads=True)
            m = part.num_rows
            if row + m > len(out):
                raise InputError("damaged Parquet data (more rows than its metadata says)", path=path)
            _to_numpy(pa, part, names, out=out[row:row + m])
            row += m
            del part
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"damaged Parquet data ({exc})", path=path) from None
    return names, out[:row]


def iter_table(path, wanted=None, required: Sequence[str] = (), chunk_rows: int = ROW_GROUP_ROWS
               ) -> tuple[list[str], Iterator[np.ndarray]]:
    """As :func:`read_table`, in pieces of exactly ``chunk_rows`` rows (the last one shorter):
    ``(names, iterator)``.

    Read row group by row group, each through a reader of its own: one reader over the whole
    file (``iter_batches``) keeps every column chunk it has read until it is done, so its
    memory grows with the file (measured: ~2x the compressed size of every row group read).
    Memory stays bounded by the piece and one row group's batch, whatever the file's length."""
    pa, pf = _open(path)
    names = _select(path, pf, wanted, required)
    k = len(names)

    def gen():
        buf = np.empty((chunk_rows, k))
        fill = 0
        try:
            for g in range(pf.metadata.num_row_groups):
                for batch in pf.iter_batches(batch_size=chunk_rows, row_groups=[g], columns=names, use_threads=True):
                    start, n = 0, batch.num_rows
                    while start < n:
                        m = min(chunk_rows - fill, n - start)
                        # Converted straight into the piece (one pass over the values).
                        _to_numpy(pa, batch.slice(start, m), names, out=buf[fill:fill + m])
                        fill += m
                        start += m
                        if fill == chunk_rows:
                            yield buf
                            buf, fill = np.empty((chunk_rows, k)), 0
                    del batch
        except (OSError, pa.ArrowException) as exc:
            raise InputError(f"damaged Parquet data ({exc})", path=path) from None
        if fill:
            yield buf[:fill]

    return names, gen()
