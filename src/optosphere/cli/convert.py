"""``optosphere convert IN OUT``: a log or attitude file from CSV to Parquet or back, by suffix."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._common import EXIT_OK, Progress, add_verbosity, check_output

#: Columns whose values are whole numbers in the formats (counts, surface quality, flags,
#: sensor masks): stored as integers in Parquet when they are whole.
_INTEGER = re.compile(r".+_(dx|dy|squal)|n_sensors|flags|chi2_dof|excluded")


def add_parser(sub):
    c = sub.add_parser("convert", help="a log or attitude file between CSV and Parquet",
                       description="Copy the table IN to OUT, the format of each given by its name: .csv, "
                                   ".csv.gz or .parquet (Parquet needs pyarrow: pip install \"optosphere[parquet]\"). "
                                   "Columns and values are kept exactly (an empty CSV cell is a Parquet null); "
                                   "the file is converted in pieces, so it may be larger than memory.")
    c.add_argument("input", metavar="IN", help="the table to read: .csv, .csv.gz or .parquet")
    c.add_argument("output", metavar="OUT", help="the table to write: .csv, .csv.gz or .parquet (never IN)")
    add_verbosity(c)
    return c


def run(a) -> int:
    from ..io import attitude, parquet
    from ..io._csv import EXACT, STDIO
    from ..io._tables import iter_table, table_writer

    prog = Progress.from_args(a)
    src, dst = Path(a.input), Path(a.output)
    check_output(dst, "OUT", inputs=(src,))
    if dst.exists() and src.exists() and os.path.samefile(src, dst):
        raise InputError("OUT is the same file as IN; give another name (IN is never overwritten)", path=dst)
    if not parquet.is_parquet(src) and not parquet.is_parquet(dst):
        raise InputError("neither IN nor OUT is a .parquet file; convert goes between CSV and Parquet", path=dst)
    names, pieces = iter_table(src, None, [])
    types = parquet.column_types(src) if parquet.is_parquet(src) else None
    # The columns a log or attitude file has a value for in every row (t; an attitude's
    # integer columns) are required Parquet fields, as optosphere writes them; one that lacks
    # a value somewhere (a table made elsewhere) is converted again with that column nullable.
    # Only a regular file can be read again: from standard input, a pipe (/dev/stdin, <(...))
    # or a FIFO nothing is required (a second open would hang or read what is left).
    regular = str(src) != STDIO and src.is_file()
    required = attitude.required(names) if regular else [False] * len(names)
    # Parquet types: an attitude's integer columns as optosphere estimate writes them (their
    # ranges are known); any other integer column takes the type of the first piece, and a
    # later piece beyond it (a count of 2^31, a fraction) makes the file be converted again
    # with the type it needs, so the file is the one a single piece gives; from a pipe that
    # is an error naming the row.
    fixed = attitude.parquet_types(names)
    with prog.stage(f"converting {src} -> {dst}"):
        while True:
            try:
                rows = _convert(pieces, src, dst, names, types, required, fixed, table_writer, EXACT)
                break
            except parquet.MissingValue as exc:
                if exc.column not in names or not required[names.index(exc.column)]:
                    raise
                required[names.index(exc.column)] = False
            except parquet.UnfitValue as exc:
                if not regular or exc.column not in names or fixed[names.index(exc.column)] == exc.needs:
                    raise
                fixed[names.index(exc.column)] = exc.needs
            _, pieces = iter_table(src, None, [])
    prog.say(f"{rows} rows x {len(names)} columns -> {dst}")
    return EXIT_OK


def _convert(pieces, src: Path, dst: Path, names, types, required, fixed, table_writer, exact: int) -> int:
    """One pass of the conversion of the table's ``pieces``; returns the rows written.
    ``fixed``: per column a Parquet type (for a column of whole numbers in the first piece;
    ``"float64"`` for any) or None.  A value the writer refuses is named by its line in IN."""
    from ..io import parquet

    rows = 0
    writer = None
    try:
        for data, line_of_row, _ in pieces:
            if writer is None:
                decimals = [_decimals(c, data[:, j], None if types is None else types[j], exact)
                            for j, c in enumerate(names)]
                given = [f if d == 0 or f == "float64" else None for f, d in zip(fixed, decimals)]
                writer = table_writer(dst, names, decimals, required=required, types=given)
            try:
                writer.write(data)
            except (parquet.UnfitValue, parquet.MissingValue) as exc:
                # The writer names the row in OUT's CSV form; the user fixes IN, whose line
                # differs where IN has comment or blank lines (found in review: a log with its
                # motion-model comment was named one line off, in a file never written).
                if exc.row is None:
                    raise
                line = line_of_row(exc.row - 2 - rows)
                if isinstance(exc, parquet.UnfitValue):
                    raise parquet.UnfitValue(exc.column, exc.reason, exc.needs, path=src, row=line) from None
                raise parquet.MissingValue(exc.column, path=src, row=line) from None
            rows += len(data)
        writer.close()
        writer = None
    finally:
        if writer is not None:
            writer.abort()
        close = getattr(pieces, "close", None)
        if close is not None:
            close()  # (the file the reader opened, also when a piece failed)
    return rows


def _decimals(name: str, values: np.ndarray, integer_type: bool | None, exact: int) -> int:
    """0 (a whole-number column) or exact (every digit) for one column."""
    if integer_type is not None:  # from Parquet: the column's own type says
        return 0 if integer_type else exact
    ok = values[~np.isnan(values)]
    return 0 if _INTEGER.fullmatch(name) and np.all(ok == np.round(ok)) else exact
