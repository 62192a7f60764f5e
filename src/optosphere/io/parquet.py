"""Apache Parquet tables through pyarrow (the optional extra ``optosphere[parquet]``).

The package's one Parquet helper: sensor logs, attitude files and study tables use it.
Columns are named as in the CSV formats (docs: the log and attitude formats), one numeric
column each; "no value" (an empty CSV cell, NaN in the arrays) is a Parquet null, so Pandas,
Polars, DuckDB and Dask see a missing value.  Columns written with 0 decimals in the CSV
(counts, squal, flags, sensor masks) are 32-bit integers when every value is whole (64-bit
beyond 2^31), else float64.  A Parquet file has one type per column: a column whose range the
caller knows is typed before the first row (``types``: an attitude's ``excluded`` mask is
int64), any other by the first piece written (the whole table for :func:`write_table`); a
later value the type cannot hold is an :class:`UnfitValue` error naming its row.  Reading gives float64 with NaN for null,
whatever the column type was.  Compression: LZ4 for integer columns (the fastest codec to read
here; measured ~3x cheaper than snappy for logs of whole counts; every Parquet reader of the last
years takes it), none for float columns (the digits of an attitude do not compress).  Row
groups of :data:`ROW_GROUP_ROWS` rows, pages of :data:`DATA_PAGE_BYTES`, min/max statistics of
the first column only (``t``: what a reader's filter on time uses to skip row groups; those of
every column cost ~10 % of the writing), no dictionary encoding.  Columns the caller declares
``required`` (a value in every row: ``t``, an attitude's integer columns) are written as
required fields, without the definition levels of a nullable one (~15 % of an attitude's
writing for those five columns); a missing value there is a :class:`MissingValue` error.

Reading a log is built for the estimate's pieces: ``t``, the counts and squal straight into
arrays of their own (no (n, k) table), decoded on one thread, integer columns of 32 bits
without nulls taken as whole, finite counts within range without a pass over them, and the
arrays of a piece nothing refers to any more filled again for the next (no fresh memory to
fault in for every piece).

Everything here is written atomically (a temporary file, renamed when complete), like the
CSV files.  The CSV path never imports pyarrow.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..errors import InputError
from ._csv import _discard, _PieceWriter, _publish

__all__ = ["SUFFIXES", "is_parquet", "available", "require", "write_table", "write_columns", "read_table",
           "iter_table", "ParquetTableWriter", "column_types", "Pieces", "MissingValue", "UnfitValue", "TYPES"]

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


class MissingValue(InputError):
    """A column declared required (a value in every row) has none in some row (NaN).

    The message names the first row at fault by its line in the file's CSV form (header =
    line 1, first data row = line 2), as every error about a Parquet table does.

    Attributes
    ----------
    column : str
        Its name.
    """

    def __init__(self, column: str, path=None, row: int | None = None):
        super().__init__(f"no value in this row; column {column!r} needs one in every row", path=path,
                         row=row, field=column)
        self.column = column


class UnfitValue(InputError):
    """A value that the type of its column in the file cannot hold (a fraction or a value
    beyond the range of an integer column), the column's type having been fixed before (by
    the writer's caller, or by the first rows written).  A Parquet file has one type per
    column, so such a value fails the whole file.

    Attributes
    ----------
    column : str
        Its name.
    needs : str
        The Arrow type the column would need for the rows written so far and this piece
        (``"int64"`` or ``"float64"``): what a caller that can write the table again gives
        as the column's type (``optosphere convert`` does).
    """

    def __init__(self, column: str, what: str, needs: str, path=None, row: int | None = None):
        super().__init__(what, path=path, row=row, field=column)
        self.column, self.needs = column, needs


#: The Arrow types a caller may fix for a column up front (``types`` of the writers).
TYPES = ("int32", "int64", "float64")
#: The name in :data:`TYPES` of each Arrow type the writers make (by its ``str``).
_TYPE_NAMES = {"int32": "int32", "int64": "int64", "double": "float64"}
#: Largest magnitude stored in an int64 column from float values (beyond it, float64): float
#: values there are whole anyway and no longer exact integers one by one.
_INT64_FROM_FLOAT = 2.0**62


class _Unfit(Exception):
    """A piece's value at index ``k`` does not fit the type asked for; ``needs``: what would."""

    def __init__(self, k: int, what: str, needs: str):
        super().__init__(what)
        self.k, self.what, self.needs = k, what, needs


def _fit(pa, values: np.ndarray, typ: str, maybe_nan: bool = True):
    """One Arrow array of type ``typ`` (one of :data:`TYPES`) from a column of a piece,
    float (NaN: null) or integer; raises :class:`_Unfit` for a value it cannot hold (the
    first one), so that no later piece changes a type the file's first rows or its writer's
    caller fixed."""
    if values.dtype.kind in "iu":
        v = np.ascontiguousarray(values)
        if typ == "float64":
            return pa.array(v.astype(np.float64))
        if typ == "int32" and len(v) and (v.max() > 2**31 - 1 or v.min() < -2**31):
            k = int(np.argmax((v > 2**31 - 1) | (v < -2**31)))
            raise _Unfit(k, f"{int(v[k])} is beyond the range of the file's 32-bit integer column", "int64")
        if typ == "int64" and v.dtype == np.uint64 and len(v) and v.max() > 2**63 - 1:
            k = int(np.argmax(v > 2**63 - 1))
            raise _Unfit(k, f"{int(v[k])} is beyond the range of the file's 64-bit integer column", "float64")
        want = np.int32 if typ == "int32" else np.int64
        return pa.array(v if v.dtype == want else v.astype(want))
    v = np.ascontiguousarray(values, dtype=np.float64)
    # A NaN makes the sum NaN (so does inf - inf); one reduction instead of a mask as large as
    # the column where there is no NaN, as in nearly every column of an attitude.
    mask = None
    if maybe_nan and len(v) and np.isnan(np.add.reduce(v)):
        nan = np.isnan(v)
        mask = nan if nan.any() else None
    if typ == "float64":
        return pa.array(v, mask=mask)
    w = np.where(mask, 0.0, v) if mask is not None else v
    # In range (inf is not) and whole, the ranges of _whole_range: int32 from -2^31 to
    # 2^31 - 1, int64 within +-2^62.
    # Reductions first (what every piece pays); the value at fault is looked for only then.
    fits = not len(w) or (np.array_equal(w, np.round(w)) and _whole_range(w) in (typ, "int32"))
    if not fits:
        if typ == "int32":
            bad = ~((w < 2.0**31) & (w >= -2.0**31)) | (w != np.round(w))
        else:
            bad = ~((w < _INT64_FROM_FLOAT) & (w > -_INT64_FROM_FLOAT)) | (w != np.round(w))
        k = int(np.argmax(bad))
        whole = np.array_equal(w, np.round(w)) and _whole_range(w) != "float64"
        if w[k] != np.round(w[k]) or not np.isfinite(w[k]):
            what = f"{w[k]!r} is not a whole number, and the file's column is of integers"
        else:
            what = f"{w[k]:.17g} is beyond the range of the file's {typ[3:]}-bit integer column"
        raise _Unfit(k, what, "int64" if whole else "float64")
    return pa.array(w.astype(np.int32 if typ == "int32" else np.int64), mask=mask)


def _column(pa, values: np.ndarray, integer: bool, maybe_nan: bool = True):
    """One Arrow array of float64 values; NaN -> null; whole values -> int32 (int64 beyond
    its range) if ``integer``.  ``maybe_nan=False``: the caller knows there is no NaN."""
    v = np.ascontiguousarray(values, dtype=np.float64)
    # A NaN makes the sum NaN (so does inf - inf: then the exact test below says).  One
    # reduction instead of a mask as large as the column where there is no NaN, as in
    # nearly every column of an attitude.
    if maybe_nan and len(v) and np.isnan(np.add.reduce(v)):
        nan = np.isnan(v)
        mask = nan if nan.any() else None
    else:
        nan = mask = None
    if integer:
        w = np.where(nan, 0.0, v) if mask is not None else v
        if np.array_equal(w, np.round(w)):
            typ = _whole_range(w)
            if typ != "float64":
                return pa.array(w.astype(np.int32 if typ == "int32" else np.int64), mask=mask)
    return pa.array(v, mask=mask)


def _column_of(pa, values: np.ndarray, integer: bool, maybe_nan: bool = True):
    """One Arrow array of one column of a part: integer arrays as they are (int32 when they
    fit), floats as :func:`_column` makes them."""
    if values.dtype.kind in "iu":
        v = np.ascontiguousarray(values)
        if len(v) and (v.max() >= 2**31 or v.min() < -2**31):
            return pa.array(v.astype(np.int64))
        if integer:
            return pa.array(v if v.dtype == np.int32 else v.astype(np.int32))
        return pa.array(v.astype(np.float64))
    return _column(pa, values, integer, maybe_nan)


class ParquetTableWriter(_PieceWriter):
    """Write a numeric table to a Parquet file in pieces, atomically.

    Parameters
    ----------
    path : path of the ``.parquet`` file (replaced only when :meth:`close` completes)
    columns : sequence of str, length k
    integer : sequence of bool, length k
        Columns to store as integers when every value of the first piece is whole (int32,
        int64 beyond its range); later pieces are written as the same type.
    comments : sequence of str
        How the file was made (schema metadata).
    required : sequence of bool, length k, optional
        Columns that have a value in every row (the caller knows: ``t``, integer arrays):
        required Parquet fields, no definition levels to write and read.  A missing value
        (NaN) there raises :class:`MissingValue` (the file is then not written).  Default:
        every column nullable.
    types : sequence of str or None, length k, optional
        Per column, its type fixed up front (one of :data:`TYPES`), or None: decided by the
        first piece as ``integer`` says.  A Parquet file has one type per column, so a
        column typed from its first piece fails the file if a later piece holds a value
        beyond it (the first rows of a 32-sensor attitude excluding none of sensors 31+,
        int32; a later one excluding sensor 31: 2^31): a caller that knows a column's range
        (an attitude's ``excluded`` bit mask) gives its type here, and the file is the same
        whatever the pieces.  A value the type cannot hold raises :class:`UnfitValue`.

    Use as a context manager: on an exception nothing is left behind.
    """

    def __init__(self, path, columns: Sequence[str], integer: Sequence[bool], comments: Sequence[str] = (),
                 required: Sequence[bool] | None = None, types: Sequence[str | None] | None = None):
        self.pa, self.pq = require(path)
        # How the file was made (a CSV's "#" lines, e.g. the motion model): schema metadata.
        self.meta = {COMMENTS_KEY: "\n".join(comments).encode("utf-8")} if comments else None
        self.path = Path(path)
        if self.path.is_dir():
            raise IsADirectoryError(21, "is a folder, not a file", str(self.path))
        self.columns = list(columns)
        self.integer = list(integer)
        self.required = [False] * len(self.columns) if required is None else [bool(r) for r in required]
        if len(self.required) != len(self.columns):
            raise ValueError(f"required has {len(self.required)} values for {len(self.columns)} columns")
        self.types = [None] * len(self.columns) if types is None else [None if t is None else str(t) for t in types]
        if len(self.types) != len(self.columns) or any(t is not None and t not in TYPES for t in self.types):
            raise ValueError(f"types {types!r}: one of {TYPES} or None for each of {len(self.columns)} columns")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        os.close(fd)
        self.writer = None
        self.sink = None
        self.schema = None
        self.rows = 0

    def write(self, data: np.ndarray) -> None:
        """Append rows ``data`` (n, k) float (NaN: null)."""
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2 or data.shape[1] != len(self.columns):
            raise ValueError(f"data has shape {data.shape} for {len(self.columns)} columns")
        self._write_arrays([self._array(j, data[:, j], True) for j in range(len(self.columns))], len(data))

    def write_parts(self, parts: Sequence[np.ndarray]) -> None:
        """Append rows given as column blocks side by side (each (n,) or (n, k_b), float with
        NaN as null, or integer), as :meth:`CsvTableWriter.write_parts`: one Arrow array per
        column straight from its block, no table assembled."""
        arrays = []
        for p in parts:
            p = np.asarray(p)
            cols = [p] if p.ndim == 1 else [p[:, j] for j in range(p.shape[1])]
            # Whether the block may hold a NaN: one pass over it as it lies in memory (a NaN
            # makes the sum NaN); if so, each column is looked at.
            maybe = not (p.dtype.kind == "f" and len(p) and not np.isnan(np.add.reduce(p, axis=None)))
            for v in cols:
                if len(arrays) == len(self.columns):
                    raise ValueError(f"parts give more columns than the {len(self.columns)}")
                arrays.append(self._array(len(arrays), v, maybe))
        if len(arrays) != len(self.columns):
            raise ValueError(f"parts give {len(arrays)} columns for {len(self.columns)}")
        self._write_arrays(arrays, len(arrays[0]) if arrays else 0)

    def _array(self, j: int, values: np.ndarray, maybe_nan: bool):
        """Column ``j`` of a piece as an Arrow array of the column's type in the file (the
        first piece decides the type of a column whose type was not given)."""
        typ = self.types[j]
        if typ is None:
            return _column_of(self.pa, values, self.integer[j], maybe_nan)
        try:
            return _fit(self.pa, values, typ, maybe_nan)
        except _Unfit as u:
            # The line of the row in the file's CSV form (header = line 1), as every error
            # about a Parquet table names a row.
            raise UnfitValue(self.columns[j], u.what, u.needs, path=self.path, row=self.rows + u.k + 2) from None

    def _fields(self, types) -> list:
        return [self.pa.field(c, typ, nullable=not r) for c, typ, r in zip(self.columns, types, self.required)]

    def _write_arrays(self, arrays: list, n: int) -> None:
        """Write one piece's arrays, its required columns checked for nulls (NaN)."""
        for c, a, r in zip(self.columns, arrays, self.required):
            if r and a.null_count:
                k = int(np.argmax(a.is_null().to_numpy(zero_copy_only=False)))
                raise MissingValue(c, path=self.path, row=self.rows + k + 2)
        if self.writer is None:
            # From now on every column's type is fixed: the first piece's (or the caller's).
            self.types = [_TYPE_NAMES[str(a.type)] for a in arrays]
            self._open(self.pa.schema(self._fields([a.type for a in arrays]), metadata=self.meta))
        batch = self.pa.RecordBatch.from_arrays(arrays, schema=self.schema)
        self.writer.write_batch(batch, row_group_size=ROW_GROUP_ROWS)
        self.rows += n

    def _open(self, schema) -> None:
        self.schema = schema
        # The temporary file is opened as it is, not truncated: ext4 writes a file truncated
        # on opening out to disk when it is closed (auto_da_alloc: ~0.15 s for a 1-hour
        # attitude, in the thread that closes it), and mkstemp made it empty already.
        sink = self.pa.OSFile(self.tmp, "ab")
        try:
            self.writer = self.pq.ParquetWriter(sink, schema, **_write_options(self.pa, schema))
        except BaseException:
            sink.close()  # else an open handle keeps abort() from removing the file on Windows
            raise
        self.sink = sink

    def close(self) -> None:
        """Finish the file and move it into place."""
        try:
            if self.writer is None:  # no rows: still a valid file with the columns (of the types given)
                types = [getattr(self.pa, t or "float64")() for t in self.types]
                self._open(self.pa.schema(self._fields(types), metadata=self.meta))
            try:
                self.writer.close()  # the footer: can fail (a full disk)
            finally:
                self.sink.close()
        except BaseException:
            _discard(self.tmp)  # a context manager's exit calls close(), not abort(): nothing left behind
            raise
        _publish(self.tmp, self.path)

    def abort(self) -> None:
        """Drop everything written (the destination is untouched)."""
        try:
            if self.writer is not None:
                try:
                    self.writer.close()
                finally:
                    self.sink.close()
        finally:
            _discard(self.tmp)


def _codecs(pa, schema) -> dict:
    """Compression per column: LZ4 for integers (counts, flags, masks: they shrink several
    times), none for float64 (an attitude's digits do not compress: LZ4 gains ~8 % there and
    costs the writer ~15 % of its time)."""
    return {f.name: (COMPRESSION if pa.types.is_integer(f.type) else "none") for f in schema}


#: Bytes of a data page (pyarrow's default is 1 MiB): pages that stay in the cache while the
#: writer copies them from the encoder into the page and out; ~10 % less writer time.
DATA_PAGE_BYTES = 256 * 1024
#: Values the column writer takes at a time (pyarrow's default is 1024): it computes levels,
#: statistics and the page-size check once per batch of values, ~60 000 times for a 1-hour
#: attitude file at the default; a batch of a whole page of float64 (32 768 x 8 bytes =
#: DATA_PAGE_BYTES) costs ~10 % less writer CPU (measured: 0.42 -> 0.38 s for a 1-hour
#: attitude).  Pages end after a batch, so a page is at most one batch beyond DATA_PAGE_BYTES.
WRITE_BATCH_VALUES = DATA_PAGE_BYTES // 8


def _write_options(pa, schema) -> dict:
    """The ParquetWriter options of every table written here: the codecs of :func:`_codecs`,
    no dictionary (floats do not repeat; counts and flags shrink by LZ4 as much), and
    statistics (min/max per row group) of the first column only, ``t`` in logs and
    attitude files: what a reader's filter on time uses to skip row groups; those of every
    other column cost ~10 % of the writer's time and serve no query of these tables; pages
    of :data:`DATA_PAGE_BYTES` written :data:`WRITE_BATCH_VALUES` values at a time."""
    return {"compression": _codecs(pa, schema), "use_dictionary": False,
            "write_statistics": [schema.names[0]] if len(schema.names) else False,
            "data_page_size": DATA_PAGE_BYTES, "write_batch_size": WRITE_BATCH_VALUES}


def comments(path) -> list[str]:
    """The comment lines a Parquet table was written with (none if it has none)."""
    pa, pf = _open(path)
    meta = pf.schema_arrow.metadata or {}
    text = meta.get(COMMENTS_KEY)
    return text.decode("utf-8", "replace").split("\n") if text else []


def write_table(path, columns: Sequence[str], data: np.ndarray, integer: Sequence[bool] | None = None,
                comments: Sequence[str] = (), required: Sequence[bool] | None = None,
                types: Sequence[str | None] | None = None) -> None:
    """Write a numeric table ``data`` (n, k) as Parquet, atomically; NaN is written as null.

    ``integer``: per column, store as an integer when every value is whole (default: none):
    int32, int64 beyond its range.  ``required``: columns with a value in every row;
    ``types``: columns whose type is given (:class:`ParquetTableWriter`).
    """
    data = np.asarray(data, dtype=np.float64)
    integer = [False] * len(columns) if integer is None else list(integer)
    types = [None] * len(columns) if types is None else list(types)
    # Written in row groups of bounded temporaries, but the whole table is at hand: the type
    # of each integer column is that of all its values (as one piece would make it), not of
    # the first row group's (a count of 2^31 in a later one would not fit an int32 column).
    for j in range(min(len(columns), data.shape[1] if data.ndim == 2 else 0)):
        if types[j] is None and integer[j] and len(data):
            types[j] = _whole_type(data[:, j])
    with ParquetTableWriter(path, columns, integer, comments, required, types) as w:
        for start in range(0, max(len(data), 1), ROW_GROUP_ROWS):
            if len(data):
                w.write(data[start:start + ROW_GROUP_ROWS])


def _whole_type(values: np.ndarray) -> str:
    """The type :func:`_column` gives the float column ``values`` (n,) (NaN: null) as an
    integer column: int32, int64 beyond its range, float64 if a value is not whole."""
    w = values[~np.isnan(values)]
    return _whole_range(w) if np.array_equal(w, np.round(w)) else "float64"


def _whole_range(w: np.ndarray) -> str:
    """The integer type of the whole values ``w`` (no NaN): int32 within its range
    (-2^31 .. 2^31 - 1, as an integer array's :func:`_column_of`), int64 within +-2^62, else
    float64 (inf, or whole floats no longer exact one by one)."""
    if not len(w):
        return "int32"
    lo, hi = float(np.min(w)), float(np.max(w))
    if lo >= -2.0**31 and hi < 2.0**31:
        return "int32"
    return "int64" if lo > -_INT64_FROM_FLOAT and hi < _INT64_FROM_FLOAT else "float64"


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


#: Rows converted at a time into the result: a block of every column stays in the cache while
#: it is interleaved (column by column over the whole piece, each column's pass would stream
#: the whole result through memory again: ~3x slower for 17 columns).
_BLOCK_ROWS = 8192


def _whole32(pa, typ) -> bool:
    """True for an Arrow integer type whose every value is a whole number within +-2^31 (the
    range of a count, docs/conventions.md §3.2): signed up to 32 bits, unsigned up to 16."""
    return ((pa.types.is_signed_integer(typ) and typ.bit_width <= 32)
            or (pa.types.is_unsigned_integer(typ) and typ.bit_width <= 16))


def _fill(pa, table_or_batch, names: Sequence[str], parts: Sequence[np.ndarray], rows: slice
          ) -> tuple[list[bool], list[bool]]:
    """Convert the columns ``names`` into the rows ``rows`` of ``parts`` (C-contiguous (n, w)
    float64 arrays side by side, the columns in order), null -> NaN.  Returns per column
    ``(whole, full)``: every value is a whole number within +-2^31 (an integer type of 32 bits
    or fewer), and the column is an integer column without null (so no value is missing):
    what the log reader need not check again."""
    n = table_or_batch.num_rows
    cols, whole, full = [], [], []
    for c in names:
        col = table_or_batch.column(c)
        chunks = col.chunks if isinstance(col, pa.ChunkedArray) else [col]
        got = []
        for ch in chunks:
            if ch.null_count == 0 and (pa.types.is_integer(ch.type) or pa.types.is_floating(ch.type)):
                got.append(ch.to_numpy(zero_copy_only=True))
            elif pa.types.is_null(ch.type):
                got.append(np.full(len(ch), np.nan))
            else:
                got.append(ch.cast(pa.float64()).to_numpy(zero_copy_only=False))  # null -> NaN
        cols.append(got[0] if len(got) == 1 else np.concatenate(got) if got else np.zeros(0))
        whole.append(all(_whole32(pa, ch.type) for ch in chunks))
        # Only an integer column without nulls is known to hold a value in every row: a float
        # column can hold NaN as a value (pa.array of a NumPy column, polars), null_count 0.
        full.append(all(ch.null_count == 0 and pa.types.is_integer(ch.type) for ch in chunks))
    # A block of rows of a group of w columns at a time: each column cast into a row of
    # ``tmp`` (w, block) (contiguous: the vectorised cast), then the block transposed into
    # the part (in the cache).  Casting straight into the part's strided column is ~25 %
    # slower (a strided store per value).  The rows of ``tmp`` are 8 values longer than a
    # block: a stride of a multiple of 4 KiB would put the w values the transpose reads for
    # one row of the part in the same L1 cache set (measured: 6.6 -> 5.3 ms a piece).
    first = rows.start or 0
    tmp = np.empty((max((p.shape[1] for p in parts), default=0), min(n, _BLOCK_ROWS) + 8))
    for r in range(0, n, _BLOCK_ROWS):
        m = min(n, r + _BLOCK_ROWS) - r
        j = 0
        for p in parts:
            w = p.shape[1]
            if w == 1:
                p[first + r:first + r + m, 0] = cols[j][r:r + m]
            else:
                for i in range(w):
                    tmp[i, :m] = cols[j + i][r:r + m]
                p[first + r:first + r + m] = tmp[:w, :m].T
            j += w
    return whole, full


class Pieces:
    """Column groups of a table, each its own C-contiguous float64 array (what a reader of a
    log wants: ``t`` (n,), counts (n, 2N), squal (n, q), with no copy to make them
    contiguous later).

    Attributes
    ----------
    parts : tuple of ndarray
        One (n, w_g) array per group of ``widths``.
    whole : tuple of bool
        Per group: every value is a whole number within +-2^31 (integer columns of 32 bits or
        fewer), so it is finite and within a count's range.
    full : tuple of bool
        Per group: integer columns without null, so no value is missing (a float column may
        hold NaN values without nulls: never full).
    """

    __slots__ = ("parts", "whole", "full")

    def __init__(self, parts, whole, full):
        self.parts, self.whole, self.full = tuple(parts), tuple(whole), tuple(full)

    def __len__(self) -> int:
        return len(self.parts[0]) if self.parts else 0


def _groups(widths: Sequence[int | None], k: int) -> list[int]:
    """``widths`` with a None (the rest of the columns) resolved, checked to cover ``k``."""
    fixed = sum(w for w in widths if w is not None)
    out = [k - fixed if w is None else w for w in widths]
    if sum(out) != k or min(out, default=0) < 0:
        raise ValueError(f"groups {widths} do not cover {k} columns")
    return out


def _empty_parts(n: int, widths: Sequence[int]) -> list[np.ndarray]:
    return [np.empty((n, w)) for w in widths]


def _refs(arrays: list, i: int) -> int:
    return sys.getrefcount(arrays[i])


# The count _refs gives for an array that only its list refers to (the interpreter's own
# references included; calibrated here, as they differ between Python versions).
_FREE_REFS = _refs([np.empty(0)], 0) if hasattr(sys, "getrefcount") else None


class _Recycler:
    """The arrays of the pieces a reader yields, filled again once nothing else holds them.

    A piece's counts (32 MiB for 262 144 rows of 8 sensors) are beyond glibc's largest mmap
    threshold, so each new piece would be fresh memory that the kernel zeroes page by page
    as it is first written: ~0.15 s of CPU for a 1-hour log, ~40 % of reading it.  Whatever
    still uses a piece holds a reference to its arrays (a view of them, such as a Log's
    counts, an Arrow or C buffer over them), so an array that only this pool refers to is
    free.  At most ``keep`` sets are kept; without reference counts (not CPython), every
    piece is new."""

    def __init__(self, n: int, widths: Sequence[int], keep: int = 6):
        self.n, self.widths, self.keep = n, list(widths), keep
        self.pool: list[list[np.ndarray]] = []

    def take(self) -> list[np.ndarray]:
        if _FREE_REFS is not None:
            for arrays in self.pool:
                if all(_refs(arrays, i) <= _FREE_REFS for i in range(len(arrays))):
                    return arrays
        arrays = _empty_parts(self.n, self.widths)
        if _FREE_REFS is not None and len(self.pool) < self.keep:
            self.pool.append(arrays)
        return arrays


def _fill_parts(pa, batch, names, parts: Sequence[np.ndarray], rows: slice):
    return _fill(pa, batch, names, parts, rows)


def _merge(acc, widths, whole, full):
    """Fold one batch's per-column flags into per-group flags ``acc`` [(whole, full), ...]."""
    j = 0
    for g, w in enumerate(widths):
        acc[g][0] &= all(whole[j:j + w])
        acc[g][1] &= all(full[j:j + w])
        j += w


def column_types(path) -> list[bool]:
    """Per column of a Parquet file: True if it holds integers."""
    pa, pf = _open(path)
    return [pa.types.is_integer(f.type) for f in pf.schema_arrow]


def read_table(path, wanted=None, required: Sequence[str] = (), split: Sequence[int | None] | None = None):
    """Read numeric columns of a Parquet file: ``(names, data (n, k) float64)``, null -> NaN.

    ``wanted``: the columns, a callable that picks them from the file's column names, or
    None for all.  ``required`` columns missing raise InputError.  ``split``: widths of column
    groups (one None: the rest), then ``data`` is :class:`Pieces` (one contiguous array per
    group) instead of one (n, k) array.
    """
    pa, pf = _open(path)
    names = _select(path, pf, wanted, required)
    # Row group by row group straight into the result: no Arrow table of the whole file
    # beside it (half the memory, and the values are converted while they are in the cache).
    total = pf.metadata.num_rows
    widths = _groups(split, len(names)) if split is not None else None
    if widths is None:
        out = np.empty((total, len(names)))
        parts = [out]
    else:
        parts = _empty_parts(total, widths)
        flags = [[True, True] for _ in widths]
    row = 0
    try:
        for g in range(pf.metadata.num_row_groups):
            # One thread: pyarrow's pool of threads decodes the columns of a row group in
            # parallel, but costs ~1.5x the CPU (measured on 2 cores) that the estimate
            # running beside it (estimate's pieces, other processes) would have used.
            part = pf.read_row_group(g, columns=names, use_threads=False)
            m = part.num_rows
            if row + m > total:
                raise InputError("damaged Parquet data (more rows than its metadata says)", path=path)
            whole, full = _fill_parts(pa, part, names, parts, slice(row, row + m))
            if widths is not None:
                _merge(flags, widths, whole, full)
            row += m
            del part
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"damaged Parquet data ({exc})", path=path) from None
    if widths is None:
        return names, out[:row]
    return names, Pieces([p[:row] for p in parts], [f[0] for f in flags], [f[1] for f in flags])


def iter_table(path, wanted=None, required: Sequence[str] = (), chunk_rows: int = ROW_GROUP_ROWS,
               split: Sequence[int | None] | None = None) -> tuple[list[str], Iterator]:
    """As :func:`read_table`, in pieces of exactly ``chunk_rows`` rows (the last one shorter):
    ``(names, iterator)`` of (n, k) arrays, or with ``split`` of :class:`Pieces`.

    Read row group by row group, each through a reader of its own: one reader over the whole
    file (``iter_batches``) keeps every column chunk it has read until it is done, so its
    memory grows with the file (measured: ~2x the compressed size of every row group read).
    Memory stays bounded by the piece and one row group's batch, whatever the file's length.
    A piece's arrays are filled again for a later piece only when nothing refers to them any
    more (the caller may keep a piece: it stays as it is)."""
    pa, pf = _open(path)
    names = _select(path, pf, wanted, required)
    widths = _groups(split, len(names)) if split is not None else [len(names)]

    def gen():
        pool = _Recycler(chunk_rows, widths)
        parts = pool.take()
        flags = [[True, True] for _ in widths]
        fill = 0

        def done(m):
            if split is None:
                return parts[0][:m]
            return Pieces([p[:m] for p in parts], [f[0] for f in flags], [f[1] for f in flags])

        try:
            for g in range(pf.metadata.num_row_groups):
                # One thread (see read_table); a piece's rows of a row group at a time.
                for batch in pf.iter_batches(batch_size=chunk_rows, row_groups=[g], columns=names, use_threads=False):
                    start, n = 0, batch.num_rows
                    while start < n:
                        m = min(chunk_rows - fill, n - start)
                        # Converted straight into the piece (one pass over the values).
                        whole, full = _fill_parts(pa, batch.slice(start, m) if (start or m < n) else batch, names,
                                                  parts, slice(fill, fill + m))
                        _merge(flags, widths, whole, full)
                        fill += m
                        start += m
                        if fill == chunk_rows:
                            yield done(fill)
                            parts, fill = pool.take(), 0
                            flags = [[True, True] for _ in widths]
                    del batch
        except (OSError, pa.ArrowException) as exc:
            raise InputError(f"damaged Parquet data ({exc})", path=path) from None
        if fill:
            yield done(fill)

    return names, gen()
