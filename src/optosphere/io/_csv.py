"""Numeric CSV tables: reading with exact error locations, atomic writing (the C fast path and its NumPy reference).

Real logs come from microcontrollers: CRLF line ends, a byte-order mark, comment lines,
empty cells where a sensor gave no reading, a last line cut short by a power loss, a header
repeated after a logger restart.  Everything that is not a valid log is refused with the
line and column at fault; nothing is written unless it is written whole.
"""

from __future__ import annotations

import gzip
import io
import os
import re
import sys
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import InputError

__all__ = ["write_csv", "atomic_write_text", "CsvTableWriter", "EXACT", "MAX_COUNT", "STDIO"]

#: Largest plausible |count| of one reading: 2^31, the range of a 32-bit delta register
#: (the C core's OSP_MAX_COUNT).  Anything larger is a corrupted value, refused before it
#: can overflow the arithmetic or spoil the monitor's running window sums.
MAX_COUNT = 2.0**31
#: The file name that means standard input (reading) or standard output (writing).
STDIO = "-"
#: ``decimals`` value of :func:`write_csv` for the shortest text that reads back to the same
#: double (exact round trip, e.g. ``0.001``, ``1700000000.000123``, ``0.30000000000000004``).
EXACT = -1

try:  # the C file path (built by pip install); the NumPy path below is the reference
    from . import _fastio
except ImportError:  # pragma: no cover - a source checkout without a build
    _fastio = None


# ---------------------------------------------------------------------- writing


def atomic_write_text(path: str | os.PathLike, text: str, *, durable: bool = False) -> None:
    """Write ``text`` to ``path`` whole or not at all (temporary file, then rename).

    ``durable``: also sync the file's data and then the folder's entry to disk, so that
    after a power cut the path holds the old text or the new one, not an empty file (a
    rename can reach the disk before the data it names).  Costs a disk round trip: for small
    files that must survive the machine, such as a recording's summary.
    """
    _atomic_write(path, lambda f: f.write(text.encode("utf-8")), durable=durable)


def _cannot_write(exc: OSError, path) -> OSError:
    """The error of writing ``path``, naming the file the user asked for (not a temporary file)."""
    return OSError(exc.errno, f"cannot write: {exc.strerror or exc}", str(path))


def _temporary_beside(path: Path) -> tuple[int, str]:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    except OSError as exc:
        raise _cannot_write(exc, path) from None


def _publish(tmp: str, path: Path) -> None:
    """Move a finished temporary file into place as an ordinary file (mkstemp makes 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)


def _sync_folder(folder: Path) -> None:
    """fsync a folder so a rename in it is on disk (POSIX; Windows has no folder handles)."""
    if os.name != "posix":
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _discard(tmp: str) -> None:
    """Remove a temporary file that will not be published (gone already: fine)."""
    try:
        os.unlink(tmp)
    except OSError:
        pass


class _PieceWriter:
    """A table written in pieces: as a context manager, :meth:`close` publishes it when the
    block completes and :meth:`abort` drops it on an exception (nothing is left behind)."""

    def close(self) -> None:  # pragma: no cover - every writer defines it
        raise NotImplementedError

    def abort(self) -> None:  # pragma: no cover - every writer defines it
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self.close()  # the last bytes reach the disk here: it can fail (a full disk)
            except BaseException:
                self.abort()
                raise
        else:
            self.abort()
        return False


def _atomic_write(path, fill, *, durable: bool = False) -> None:
    """Write through ``fill(binary_file)`` to ``path`` whole or not at all; ``-`` is stdout.

    Errors name ``path`` (the file the user asked for), never the temporary file.
    """
    if str(path) == STDIO:
        out = sys.stdout.buffer
        fill(out)
        out.flush()
        return
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(21, "is a folder, not a file", str(path))
    fd, tmp = _temporary_beside(path)
    try:
        with os.fdopen(fd, "wb") as raw:
            if path.suffix == ".gz":
                with gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=6, mtime=0) as gz:
                    fill(gz)
            else:
                fill(raw)
            if durable:
                raw.flush()
                os.fsync(raw.fileno())
        _publish(tmp, path)
        if durable:
            _sync_folder(path.parent)
    except BaseException as exc:
        _discard(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, InputError):
            raise _cannot_write(exc, path) from None
        raise


def _format_rows(data: np.ndarray, decimals: Sequence[int]) -> bytes:
    """CSV rows of ``data`` (n, k); NaN as an empty cell.  C when built, else printf."""
    if _fastio is not None:
        block = np.ascontiguousarray(data, dtype=np.float64)
        if block.shape[1] == 0:
            return b"\n" * block.shape[0]
        dec = tuple(int(d) for d in decimals)
        out = bytearray(block.shape[0] * _fastio.row_bound(dec))
        m = _fastio.format_columns((block,), (block.shape[1],), (0,), dec, 0, block.shape[0], out)
        del out[m:]
        return bytes(out)
    # repr is Python's shortest text that reads back to the same double.
    cell = [repr if d == EXACT else f"%.{d}f".__mod__ for d in decimals]
    text = "\n".join([",".join([f(x) for f, x in zip(cell, r)]) for r in data.tolist()])
    block = (text + "\n").encode("ascii") if len(data) else b""
    return re.sub(rb"(?<![0-9a-z])nan(?![a-z])", b"", block) if b"nan" in block else block


def write_csv(path: str | os.PathLike, columns: Sequence[str], data: np.ndarray, decimals: Sequence[int] | int = EXACT,
              *, chunk_rows: int = 200_000, progress=None, comments: Sequence[str] = ()) -> None:
    """Write a numeric table atomically; NaN is written as an empty cell.

    Parameters
    ----------
    path : path, ``.gz`` compresses
    columns : sequence of str, length k
    data : ndarray, shape (n, k)
    decimals : int per column (or one for all)
        Fixed decimals (0: integer), rounded as printf rounds; ``EXACT`` (-1): the shortest
        text that reads back to the same double.
    progress : callable(done_rows, total_rows), optional
    """
    data = np.asarray(data, dtype=float)
    if isinstance(decimals, int):
        decimals = [decimals] * len(columns)
    if len(decimals) != len(columns) or data.ndim != 2 or data.shape[1] != len(columns):
        raise ValueError("columns, decimals and data do not match")
    header = _header(columns, comments)

    def fill(f):
        f.write(header)
        n = len(data)
        for start in range(0, n, chunk_rows):
            f.write(_format_rows(data[start : start + chunk_rows], decimals))
            if progress is not None:
                progress(min(start + chunk_rows, n), n)

    _atomic_write(path, fill)


def _header(columns: Sequence[str], comments: Sequence[str] = ()) -> bytes:
    """The header line, then ``comments`` as ``# text`` lines: after the header, so that it
    stays the file's first line (``np.loadtxt(skiprows=1)`` skips the ``#`` lines)."""
    return (",".join(columns) + "\n").encode("ascii") + "".join(f"# {c}\n" for c in comments).encode("utf-8")


def leading_comments(path) -> list[str]:
    """Text of the ``#`` comment lines before the first data row of a CSV file (without ``#``);
    how the file was made (``write_csv(comments=...)``).  Reads at most the first 64 KB, of a
    regular file only: a pipe can be read once, by the parser (its comments are not seen)."""
    if not Path(path).is_file():
        return []
    try:
        f = _open_stream(Path(path))
    except InputError:
        return []
    with f:
        head = f.read(65536)
    return _comment_lines(head)


def _comment_lines(head: bytes) -> list[str]:
    """The ``#`` lines before the first data row of the start ``head`` of a CSV file."""
    out, seen_header = [], False
    for line in head.replace(b"\r", b"\n").split(b"\n")[:-1]:
        s = line.strip()
        if not s:
            continue
        if s.startswith(b"#"):
            out.append(s[1:].strip().decode("utf-8", "replace"))
        elif seen_header:
            break
        else:
            seen_header = True
    return out


#: Rows formatted at a time by :meth:`CsvTableWriter.write_parts` (a buffer of a few MB,
#: reused: fresh memory for every block would cost page faults).
_BLOCK_ROWS = 16384


def _part(p: np.ndarray) -> np.ndarray:
    """A column block as the C formatter reads it: 2-D, C-contiguous, float64 or int64."""
    p = np.asarray(p)
    if p.ndim == 1:
        p = p[:, None]
    if p.ndim != 2:
        raise ValueError(f"a part must be (n,) or (n, k), got shape {p.shape}")
    if p.dtype.kind in "iub" and p.dtype != np.float64:
        return np.ascontiguousarray(p, dtype=np.int64)
    return np.ascontiguousarray(p, dtype=np.float64)


class CsvTableWriter(_PieceWriter):
    """Write a numeric CSV table in pieces, atomically (the file appears only when complete).

    Parameters
    ----------
    path : path, ``.gz`` compresses
    columns : sequence of str, length k
    decimals : int per column, as :func:`write_csv`

    Use as a context manager: on an exception nothing is left behind.
    """

    def __init__(self, path, columns: Sequence[str], decimals: Sequence[int], comments: Sequence[str] = ()):
        self.stdout = str(path) == STDIO  # "-": standard output, written as it comes
        self.path = Path(path)
        if not self.stdout and self.path.is_dir():
            raise IsADirectoryError(21, "is a folder, not a file", str(self.path))
        if len(decimals) != len(columns):
            raise ValueError("columns and decimals do not match")
        self.decimals = list(decimals)
        self.k = len(columns)
        if self.stdout:
            self.tmp, self.raw = None, sys.stdout.buffer
        else:
            fd, self.tmp = _temporary_beside(self.path)
            self.raw = os.fdopen(fd, "wb")
        self.f = (gzip.GzipFile(fileobj=self.raw, mode="wb", compresslevel=6, mtime=0)
                  if self.path.suffix == ".gz" else self.raw)
        self.f.write(_header(columns, comments))
        self.rows = 0
        self._buf = None  # the C formatter's output buffer, reused for every block

    def write(self, data: np.ndarray, chunk_rows: int = 200_000) -> None:
        """Append rows ``data`` (n, k); NaN is written as an empty cell."""
        data = np.asarray(data, dtype=float)
        if data.ndim != 2 or data.shape[1] != self.k:
            raise ValueError(f"data has shape {data.shape} for {self.k} columns")
        if _fastio is not None:
            self.write_parts([data])
            return
        for start in range(0, len(data), chunk_rows):
            self.f.write(_format_rows(data[start:start + chunk_rows], self.decimals))
        self.rows += len(data)

    def write_parts(self, parts: Sequence[np.ndarray]) -> None:
        """Append rows given as column blocks side by side: each part (n,) or (n, k_b), float
        (NaN: an empty cell) or integer, the k_b adding up to the table's columns.  The C
        formatter reads the parts as they are (no table is assembled) and fills a buffer that
        is written as it is, a block of rows at a time."""
        parts = [_part(p) for p in parts]
        n = len(parts[0]) if parts else 0
        widths = [p.shape[1] for p in parts]
        if sum(widths) != self.k or any(len(p) != n for p in parts):
            raise ValueError(f"parts of widths {widths} and lengths {[len(p) for p in parts]} for {self.k} columns")
        if _fastio is None:
            self.write(np.hstack(parts).astype(float))
            return
        kinds = [0 if p.dtype == np.float64 else 1 for p in parts]
        block = _BLOCK_ROWS
        if self._buf is None:
            self._bound = _fastio.row_bound(tuple(self.decimals))
            self._buf = bytearray(block * self._bound)
        view = memoryview(self._buf)
        dec = tuple(self.decimals)
        for start in range(0, n, block):
            m = _fastio.format_columns(parts, widths, kinds, dec, start, min(n, start + block), self._buf)
            self.f.write(view[:m])
        self.rows += n

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self.stdout:
            self.raw.flush()
            return
        if self.f is not self.raw:
            self.f.close()
        self.raw.close()
        _publish(self.tmp, self.path)

    def abort(self) -> None:
        """Drop everything written (the destination is untouched)."""
        if self.stdout:
            return  # what reached standard output stays there
        try:
            self.raw.close()
        finally:
            _discard(self.tmp)


# ---------------------------------------------------------------------- reading


def _read_bytes(path: Path) -> bytes:
    """The file's bytes (``-``: all of standard input), gunzipped, without a byte-order mark."""
    try:
        raw = sys.stdin.buffer.read() if str(path) == STDIO else path.read_bytes()
    except FileNotFoundError:
        raise InputError("no such file", path=path) from None
    except IsADirectoryError:
        raise InputError("is a directory, not a CSV file", path=path) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", path=path) from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise InputError(f"damaged gzip data ({exc}); the file was probably cut short", path=path) from None
    elif path.suffix == ".gz":
        raise InputError("named .gz but not gzip-compressed", path=path)
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    return raw


@dataclass
class _Table:
    columns: list[str]
    data: np.ndarray  # (n, len(usecols)) float
    line_of_row: callable  # data row index -> 1-based line number in the file
    comments: list = field(default_factory=list)  # the # lines before the first data row (without #)


def _read_table(path: Path, wanted, required: Sequence[str]) -> _Table:
    """Parse a numeric CSV with a header; empty cells and ``nan`` become NaN.

    ``wanted``: the columns to return, or a callable that picks them from the header's
    names (so the file is read once: it may be a pipe), or None for all.
    """
    raw = _read_bytes(path)
    if b"\x00" in raw[:65536]:
        raise InputError("contains NUL bytes; it is not a text CSV file", path=path)
    if b"\n" not in raw and b"\r" in raw:
        raw = raw.replace(b"\r", b"\n")  # CR-only line ends (some serial terminals)
    columns, header_line, end = _parse_header(path, raw, required)
    body = _drop_partial_last_line(path, raw[end + 1 :] if end >= 0 else b"", len(columns), header_line)
    names, usecols = _pick_columns(columns, wanted)

    def line_of_row(k: int) -> int:
        return _line_of_row(body, header_line, k)

    data = _parse_body(path, body, header_line, columns, usecols)
    if data.shape[0] == 0:
        raise InputError("has a header but no data rows", path=path)
    return _Table(names, data, line_of_row, _comment_lines(raw[:65536]))


def _line_of_row(body: bytes, header_line: int, k: int) -> int:
    # Only used for messages: count lines the same way the parser skips them.
    n = -1
    for ln, text in enumerate(body.split(b"\n"), start=header_line + 1):
        s = text.strip()
        if s and not s.startswith(b"#"):
            n += 1
            if n == k:
                return ln
    return header_line + 1 + k


def _parse_header(path, raw: bytes, required: Sequence[str]) -> tuple[list[str], int, int]:
    """The header of a CSV whose start is ``raw``: (column names, its 1-based line, offset of
    its line end in ``raw``, -1 if none)."""
    # Header: the first line that is neither blank nor a comment.
    pos = 0
    header_line = 0
    while True:
        end = raw.find(b"\n", pos)
        line = raw[pos:] if end < 0 else raw[pos:end]
        header_line += 1
        if line.strip() and not line.lstrip().startswith(b"#"):
            break
        if end < 0:
            raise InputError("no header row; the file is empty", path=path)
        pos = end + 1
    try:
        header_text = line.decode("ascii").strip()
    except UnicodeDecodeError:
        raise InputError("the header is not plain ASCII", path=path, row=header_line) from None
    columns = [c.strip().strip('"').strip() for c in header_text.split(",")]
    if len(columns) == 1:
        for sep, name in ((";", "semicolons"), ("\t", "tabs"), (" ", "spaces")):
            if sep in header_text:
                decimal = re.search(rb"\d,\d", raw[:65536]) is not None
                hint = (" and its numbers have decimal commas; write numbers with a decimal point ('0.5', not "
                        "'0,5') and separate the columns with commas" if decimal else "")
                raise InputError(f"the header is separated by {name}{hint}; a table here is comma-separated CSV "
                                 "(docs/conventions.md §3)", path=path, row=header_line)
    if all(_NUMBER_RE.match(c) for c in columns if c):
        raise InputError("the first line is numbers, not a header: the file needs a header row naming its columns "
                         "(for a log: t,<sensor>_dx,<sensor>_dy,...; docs/conventions.md §3)", path=path, row=header_line)
    seen: dict[str, int] = {}
    for j, c in enumerate(columns):
        if c == "" and j == len(columns) - 1 and j > 0:
            continue  # a trailing comma on every line (a printf loop): an unnamed, ignored column
        if c == "":
            raise InputError(f"header column {j + 1} has no name", path=path, row=header_line)
        if c in seen:
            raise InputError(f"column {c!r} appears twice in the header (columns {seen[c] + 1} and {j + 1})", path=path, row=header_line)
        seen[c] = j
    missing = [c for c in required if c not in seen]
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        exc = InputError(f"missing column(s) {shown}", path=path, row=header_line)
        exc.columns = [c for c in columns if c]  # for a reader that can say more (read_log)
        raise exc
    return columns, header_line, end


def _pick_columns(columns: list[str], wanted) -> tuple[list[str], list[int]]:
    if callable(wanted):
        wanted = wanted([c for c in columns if c])
    names = list(wanted) if wanted is not None else [c for c in columns if c]
    index = {c: j for j, c in enumerate(columns) if c}
    return names, [index[c] for c in names]


def _parse_body(path, body: bytes, header_line: int, columns: list[str], usecols: list[int]) -> np.ndarray:
    """The rows of ``body`` (whole lines; its first line is line ``header_line + 1``)."""
    if _fastio is not None:
        max_rows = body.count(b"\n") + 1
        out = np.empty((max_rows, len(usecols)))
        try:
            rows = _fastio.parse_table(body, len(columns), tuple(usecols), out, max_rows)
        except ValueError:
            _locate_bad_cell(path, body, header_line, columns, usecols)
        return out[:rows]
    fast = body
    # Empty cells -> nan, so that the fast C parser of numpy takes the file.
    for pat, rep in ((b",,", b",nan,"), (b",\r", b",nan\r"), (b",\n", b",nan\n"), (b"\n,", b"\nnan,")):
        while pat in fast:
            fast = fast.replace(pat, rep)
    if fast.startswith(b","):
        fast = b"nan" + fast
    if fast.endswith(b","):
        fast += b"nan"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "empty input file" is handled by the caller
            data = np.loadtxt(io.BytesIO(fast), delimiter=",", comments="#", usecols=usecols, ndmin=2,
                              dtype=float, encoding="latin-1")
    except ValueError:
        _locate_bad_cell(path, body, header_line, columns, usecols)
    # With usecols the parser ignores surplus or missing cells beyond them; one count of
    # the commas tells whether every row has the header's width (comments may differ).
    if fast.count(b",") != (len(columns) - 1) * len(data):
        _locate_bad_cell(path, body, header_line, columns, usecols, raise_if_clean=False)
    return data.reshape(-1, len(usecols))


#: Bytes of CSV text parsed at a time by :func:`_iter_table` (whole lines).
CHUNK_BYTES = 32 << 20


def _open_stream(path: Path):
    """A binary stream of the file's text, gunzipped when it is gzip data (``-``: standard input)."""
    try:
        f = sys.stdin.buffer if str(path) == STDIO else open(path, "rb")
    except FileNotFoundError:
        raise InputError("no such file", path=path) from None
    except IsADirectoryError:
        raise InputError("is a directory, not a CSV file", path=path) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", path=path) from None
    magic = f.peek(2)[:2] if hasattr(f, "peek") else b""
    if magic == b"\x1f\x8b":
        return gzip.GzipFile(fileobj=f, mode="rb")
    if path.suffix == ".gz":
        f.close()
        raise InputError("named .gz but not gzip-compressed", path=path)
    return f


def _iter_table(path: Path, wanted, required: Sequence[str], chunk_bytes: int | None = None):
    """As :func:`_read_table`, in pieces of about ``chunk_bytes`` of text, for files larger
    than memory: returns ``(names, iterator of (data (m, k), line_of_row))``.

    The header is checked before the first piece is asked for.  Errors name the file's own
    line numbers."""
    chunk_bytes = chunk_bytes or CHUNK_BYTES
    f = _open_stream(path)
    try:
        first = f.read(chunk_bytes)
    except (OSError, EOFError) as exc:
        f.close()
        raise InputError(f"damaged gzip data ({exc}); the file was probably cut short", path=path) from None
    if first.startswith(b"\xef\xbb\xbf"):
        first = first[3:]
    if b"\x00" in first[:65536]:
        f.close()
        raise InputError("contains NUL bytes; it is not a text CSV file", path=path)
    if b"\n" not in first and b"\r" in first:
        # CR-only line ends (some serial terminals): rare and small, read whole.
        f.close()
        table = _read_table(path, wanted, required)
        return table.columns, iter([(table.data, table.line_of_row)])
    try:
        columns, header_line, end = _parse_header(path, first, required)
    except BaseException:
        f.close()
        raise
    names, usecols = _pick_columns(columns, wanted)

    def gen():
        with f:
            pending = first[end + 1:] if end >= 0 else b""
            line0 = header_line  # the line before the pending text
            eof = end < 0
            total = 0
            while True:
                if not eof:
                    try:
                        more = f.read(chunk_bytes)
                    except (OSError, EOFError) as exc:
                        raise InputError(f"damaged gzip data ({exc}); the file was probably cut short",
                                         path=path) from None
                    eof = not more
                    pending += more
                if eof:
                    body, pending = _drop_partial_last_line(path, pending, len(columns), line0), b""
                else:
                    cut = pending.rfind(b"\n")
                    if cut < 0:
                        continue
                    body, pending = pending[:cut + 1], pending[cut + 1:]
                if body:
                    data = _parse_body(path, body, line0, columns, usecols)
                    if len(data):
                        start = line0
                        total += len(data)
                        yield data, (lambda k, b=body, s=start: _line_of_row(b, s, k))
                    line0 += body.count(b"\n")
                if eof:
                    break
            if total == 0:
                raise InputError("has a header but no data rows", path=path)

    return names, gen()


def _drop_partial_last_line(path, body: bytes, n_columns: int, header_line: int) -> bytes:
    """A last line without its newline and with fewer fields than the header was cut short
    (a recorder killed, power lost): skip it, with a warning.  A whole last line without a
    newline (a hand-edited file) is kept."""
    if not body or body.endswith(b"\n"):
        return body
    cut = body.rfind(b"\n") + 1
    last = body[cut:]
    if not last.strip() or last.lstrip().startswith(b"#") or last.count(b",") >= n_columns - 1:
        return body
    line = header_line + 1 + body.count(b"\n")
    warnings.warn(f"{path}: line {line} was cut short (no newline, {last.count(b',') + 1} of {n_columns} fields): "
                  "skipped, as the end of a recording that was interrupted", stacklevel=4)
    return body[:cut]


_NUMBER_RE = re.compile(r"^\s*[+-]?((\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?|nan|NaN|NAN|inf|Inf|INF)\s*$")


def _locate_bad_cell(path, body: bytes, header_line: int, columns: list[str], usecols: list[int],
                     raise_if_clean: bool = True) -> None:
    """Slow exact scan, only after the fast parser refused: say where and what is wrong."""
    wanted = set(usecols)
    lines = body.split(b"\n")
    last = len(lines) - 1
    while last >= 0 and not lines[last].strip():
        last -= 1
    for k, raw_line in enumerate(lines):
        ln = header_line + 1 + k
        text = raw_line.decode("latin-1").rstrip("\r")
        s = text.strip()
        if not s or s.startswith("#"):
            continue
        cells = text.split(",")
        if [c.strip().strip('"') for c in cells] == columns:
            raise InputError("the header appears again (was the logger restarted? split the file there)", path=path, row=ln)
        if len(cells) != len(columns):
            hint = " (the last line was cut short: remove it)" if k == last and len(cells) < len(columns) else ""
            if len(cells) > len(columns) and re.search(r"\d,\d", text):
                hint = " (decimal commas? numbers need a decimal point: '0.5', not '0,5')"
            raise InputError(f"{len(cells)} fields, the header has {len(columns)}{hint}", path=path, row=ln)
        for j in wanted:
            c = cells[j].strip()
            if c == "":
                continue
            if len(c) > 400:
                raise InputError(f"a cell of {len(c)} characters is not a count", path=path, row=ln, field=columns[j])
            if not _NUMBER_RE.match(c):
                raise InputError(f"{c[:40]!r} is not a number", path=path, row=ln, field=columns[j])
    if raise_if_clean:
        raise InputError("cannot be parsed as a numeric CSV", path=path)


def _check_finite_time(path, t: np.ndarray, line_of_row) -> None:
    bad = ~np.isfinite(t)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError("t is empty or not finite", path=path, row=line_of_row(k), field="t")
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.argmax(d <= 0)) + 1
        what = "repeats" if d[k - 1] == 0 else "goes back"
        raise InputError(f"t {what} ({t[k]:.9g} after {t[k - 1]:.9g}); time must increase strictly", path=path,
                         row=line_of_row(k), field="t")
