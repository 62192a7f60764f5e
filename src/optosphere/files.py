"""Sensor logs and attitude files (SPEC §3): reading with exact error locations, atomic writing.

Real logs come from microcontrollers: CRLF line ends, a byte-order mark, comment lines,
empty cells where a sensor gave no reading, a last line cut short by a power loss, a header
repeated after a logger restart.  Everything that is not a valid log is refused with the
line and column at fault; nothing is written unless it is written whole.
"""

from __future__ import annotations

import gzip
import io
import math
import os
import re
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import InputError

__all__ = ["Log", "read_log", "read_attitude", "write_attitude", "write_csv", "atomic_write_text", "ATTITUDE_COLUMNS"]

ATTITUDE_COLUMNS = ("t", "qw", "qx", "qy", "qz", "psi_z_deg", "psi_y_deg", "psi_x_deg")
# Decimals per column: quaternions to 1e-15 and angles to 1e-12 deg, as exact as the arithmetic.
ATTITUDE_DECIMALS = (9,) + (15,) * 4 + (12,) * 3
#: Largest plausible |count| of one reading: 2^31, the range of a 32-bit delta register
#: (the C core's OSP_MAX_COUNT).  Anything larger is a corrupted value, refused before it
#: can overflow the arithmetic or spoil the monitor's running window sums.
MAX_COUNT = 2.0**31
#: ``decimals`` value of :func:`write_csv` for 17 significant digits (exact round trip).
EXACT = -1

try:  # the C file path (built by pip install); the NumPy path below is the reference
    from . import _fastio
except ImportError:  # pragma: no cover - a source checkout without a build
    _fastio = None


@dataclass(frozen=True, eq=False)
class Log:
    """Raw sensor counts, one row per sample interval.

    Parameters
    ----------
    t : array_like, shape (n,)
        End of each interval, seconds, strictly increasing.
    counts : array_like, shape (n, N, 2)
        ``[dx, dy]`` counts each sensor reported over the interval; NaN where a
        sensor gave no valid reading.
    squal : array_like, shape (n, N), optional
        Surface quality (0-255) where the log has it, NaN elsewhere.
    names : sequence of str, optional
        Sensor names in the order of ``counts``' second axis.
    source : str, optional
        File the log came from (for messages).
    """

    t: np.ndarray
    counts: np.ndarray
    squal: np.ndarray | None = None
    names: tuple[str, ...] | None = None
    source: str | None = None

    def __post_init__(self):
        t = np.ascontiguousarray(self.t, dtype=float).reshape(-1)
        # A view: flags set below must not change the caller's array.
        c = np.asarray(self.counts, dtype=float).view()
        if c.ndim != 3 or c.shape[2] != 2 or c.shape[0] != len(t):
            raise InputError(f"counts must have shape (n, N, 2) with n = len(t) = {len(t)}, got {c.shape}", path=self.source)
        if not np.all(np.isfinite(t)):
            raise InputError(f"t is not finite at row {int(np.argmin(np.isfinite(t)))}", path=self.source, field="t")
        dt = np.diff(t)
        if np.any(dt <= 0):
            k = int(np.argmax(dt <= 0)) + 1
            raise InputError(
                f"t must increase strictly: row {k} has t = {t[k]:.9g} after {t[k - 1]:.9g}", path=self.source, field="t"
            )
        huge = np.abs(c) > MAX_COUNT  # False for NaN
        if huge.any():
            k = int(np.argwhere(huge)[0][0])
            raise InputError(f"counts beyond any sensor's 32-bit register (|c| > 2^31) or infinite at row {k}",
                             path=self.source)
        # A reading is a pair: one axis missing means the sensor gave no valid reading.
        nan = np.isnan(c)
        half = nan[:, :, 0] != nan[:, :, 1]
        if half.any():
            c = c.copy()
            c[half] = np.nan
        c.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "counts", c)
        if self.squal is not None:
            q = np.asarray(self.squal, dtype=float)
            if q.shape != c.shape[:2]:
                raise InputError(f"squal must have shape {c.shape[:2]}, got {q.shape}", path=self.source)
            object.__setattr__(self, "squal", q)
        if self.names is not None:
            names = tuple(self.names)
            if len(names) != c.shape[1]:
                raise InputError(f"{len(names)} names for {c.shape[1]} sensors", path=self.source)
            object.__setattr__(self, "names", names)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def n_sensors(self) -> int:
        return self.counts.shape[1]

    @property
    def valid(self) -> np.ndarray:
        """(n, N) bool: the sensor gave a reading in that row."""
        return ~np.isnan(self.counts[:, :, 0])

    @property
    def dt(self) -> np.ndarray:
        """Length of each interval, s (the first interval is taken equal to the second)."""
        if len(self.t) < 2:
            return np.ones_like(self.t)
        d = np.diff(self.t)
        return np.concatenate([d[:1], d])

    def slice(self, start: int | None = None, stop: int | None = None) -> "Log":
        """Rows ``start:stop`` as a new log."""
        s = slice(start, stop)
        return Log(self.t[s], self.counts[s], None if self.squal is None else self.squal[s], self.names, self.source)

    def write_csv(self, path: str | os.PathLike) -> None:
        """Write the log in the format of SPEC §3 (``.gz`` compresses)."""
        names = self.names or tuple(f"s{i + 1}" for i in range(self.n_sensors))
        cols = ["t"]
        data = [self.t[:, None]]
        decimals = [9]
        for i, s in enumerate(names):
            cols += [f"{s}_dx", f"{s}_dy"]
            data.append(self.counts[:, i, :])
            integral = np.all(np.isnan(self.counts[:, i]) | (self.counts[:, i] == np.round(self.counts[:, i])))
            decimals += [0 if integral else EXACT] * 2  # exact round trip of simulated counts
        if self.squal is not None:
            for i, s in enumerate(names):
                cols.append(f"{s}_squal")
                data.append(self.squal[:, i : i + 1])
                decimals.append(0)
        write_csv(path, cols, np.hstack(data), decimals)


# ---------------------------------------------------------------------- writing


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (temporary file, then rename)."""
    _atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def _atomic_write(path, fill) -> None:
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(21, "is a folder, not a file", str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as raw:
            if path.suffix == ".gz":
                with gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=6, mtime=0) as gz:
                    fill(gz)
            else:
                fill(raw)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; the result is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _format_rows(data: np.ndarray, decimals: Sequence[int]) -> bytes:
    """CSV rows of ``data`` (n, k); NaN as an empty cell.  C when built, else printf."""
    if _fastio is not None:
        block = np.ascontiguousarray(data, dtype=np.float64)
        return _fastio.format_table(block, block.shape[0], block.shape[1], tuple(int(d) for d in decimals))
    row_fmt = ",".join("%.17g" if d == EXACT else f"%.{d}f" for d in decimals)
    text = "\n".join([row_fmt % tuple(r) for r in data.tolist()])
    block = (text + "\n").encode("ascii") if len(data) else b""
    return re.sub(rb"(?<![0-9a-z])nan(?![a-z])", b"", block) if b"nan" in block else block


def write_csv(path: str | os.PathLike, columns: Sequence[str], data: np.ndarray, decimals: Sequence[int] | int = EXACT,
              *, chunk_rows: int = 200_000, progress=None) -> None:
    """Write a numeric table atomically; NaN is written as an empty cell.

    Parameters
    ----------
    path : path, ``.gz`` compresses
    columns : sequence of str, length k
    data : ndarray, shape (n, k)
    decimals : int per column (or one for all)
        Fixed decimals (0: integer); ``EXACT`` (-1): 17 significant digits.
    progress : callable(done_rows, total_rows), optional
    """
    data = np.asarray(data, dtype=float)
    if isinstance(decimals, int):
        decimals = [decimals] * len(columns)
    if len(decimals) != len(columns) or data.ndim != 2 or data.shape[1] != len(columns):
        raise ValueError("columns, decimals and data do not match")
    header = (",".join(columns) + "\n").encode("ascii")

    def fill(f):
        f.write(header)
        n = len(data)
        for start in range(0, n, chunk_rows):
            f.write(_format_rows(data[start : start + chunk_rows], decimals))
            if progress is not None:
                progress(min(start + chunk_rows, n), n)

    _atomic_write(path, fill)


def write_attitude(path, t, quat, euler_deg, extra_columns=(), extra_data=None, extra_decimals=(), progress=None) -> None:
    """Write an attitude file (SPEC §3): ``t,qw,qx,qy,qz,psi_z_deg,psi_y_deg,psi_x_deg`` + extras."""
    parts = [np.asarray(t, float)[:, None], quat, euler_deg]
    if extra_data is not None:
        parts.append(np.asarray(extra_data, float).reshape(len(parts[0]), -1))
    write_csv(path, list(ATTITUDE_COLUMNS) + list(extra_columns), np.hstack(parts),
              list(ATTITUDE_DECIMALS) + list(extra_decimals), progress=progress)


# ---------------------------------------------------------------------- reading


def _read_bytes(path: Path) -> bytes:
    try:
        raw = path.read_bytes()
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
                raise InputError(f"the header is separated by {name}; SPEC §3 logs are comma-separated CSV",
                                 path=path, row=header_line)
    body = raw[end + 1 :] if end >= 0 else b""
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
        raise InputError(f"missing column(s) {shown}", path=path, row=header_line)
    if callable(wanted):
        wanted = wanted([c for c in columns if c])
    names = list(wanted) if wanted is not None else [c for c in columns if c]
    usecols = [seen[c] for c in names]

    def line_of_row(k: int) -> int:
        # Only used for messages: count lines the same way the parser skips them.
        n = -1
        for ln, text in enumerate(body.split(b"\n"), start=header_line + 1):
            s = text.strip()
            if s and not s.startswith(b"#"):
                n += 1
                if n == k:
                    return ln
        return header_line + 1 + k

    if _fastio is not None:
        max_rows = body.count(b"\n") + 1
        out = np.empty((max_rows, len(usecols)))
        try:
            rows = _fastio.parse_table(body, len(columns), tuple(usecols), out, max_rows)
        except ValueError:
            _locate_bad_cell(path, body, header_line, columns, usecols)
        if rows == 0:
            raise InputError("has a header but no data rows", path=path)
        return _Table(names, out[:rows], line_of_row)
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
            warnings.simplefilter("ignore")  # "empty input file" is handled below
            data = np.loadtxt(io.BytesIO(fast), delimiter=",", comments="#", usecols=usecols, ndmin=2,
                              dtype=float, encoding="latin-1")
    except ValueError:
        _locate_bad_cell(path, body, header_line, columns, usecols)
    # With usecols the parser ignores surplus or missing cells beyond them; one count of
    # the commas tells whether every row has the header's width (comments may differ).
    if fast.count(b",") != (len(columns) - 1) * len(data):
        _locate_bad_cell(path, body, header_line, columns, usecols, raise_if_clean=False)
    if data.shape[0] == 0:
        raise InputError("has a header but no data rows", path=path)
    return _Table(names, data, line_of_row)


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


def read_log(path: str | os.PathLike, layout) -> Log:
    """Read a sensor log (SPEC §3) for ``layout``'s sensors.

    Parameters
    ----------
    path : path to ``.csv`` or ``.csv.gz``
    layout : Layout
        Its sensor names select the columns ``<name>_dx``, ``<name>_dy`` (and
        ``<name>_squal`` where present); the log's counts follow the layout's order.

    Returns
    -------
    Log

    Raises
    ------
    InputError
        With the line and column at fault, for anything that is not a valid log.
    """
    path = Path(path)
    names = list(layout.names)
    need = ["t"] + [f"{s}_{a}" for s in names for a in ("dx", "dy")]
    squal_cols: list[str] = []

    def pick(head: list[str]) -> list[str]:
        squal_cols.extend(f"{s}_squal" for s in names if f"{s}_squal" in head)
        known = set(need) | {f"{s}_squal" for s in names}
        stray = sorted({c.rsplit("_", 1)[0] for c in head if re.fullmatch(r".+_(dx|dy)", c) and c not in known})
        if stray:
            warnings.warn(f"{path}: columns of sensor(s) {', '.join(stray)} are not in the layout and are ignored",
                          stacklevel=3)
        return need + squal_cols

    table = _read_table(path, pick, need)
    d = table.data
    t = d[:, 0]
    _check_finite_time(path, t, table.line_of_row)
    counts = d[:, 1 : 1 + 2 * len(names)].reshape(len(d), len(names), 2)
    huge = np.abs(counts) > MAX_COUNT
    if huge.any():
        k, i, a = np.argwhere(huge)[0]
        v = counts[k, i, a]
        what = "infinite count" if np.isinf(v) else f"count {v:.6g} is beyond any sensor's 32-bit register (|c| > 2^31)"
        raise InputError(what, path=path, row=table.line_of_row(int(k)), field=f"{names[i]}_{'dxdy'[2*a:2*a+2]}")
    squal = None
    if squal_cols:
        squal = np.full((len(d), len(names)), np.nan)
        for j, c in enumerate(squal_cols):
            squal[:, names.index(c[: -len("_squal")])] = d[:, 1 + 2 * len(names) + j]
    return Log(t, counts, squal, tuple(names), str(path))


def read_attitude(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read an attitude file (SPEC §3): returns ``t`` (n,) and ``quat`` (n, 4), w first.

    Only ``t,qw,qx,qy,qz`` are required.  Quaternions must be unit length within 1e-6
    (they are renormalised); the sign is made ``w >= 0``.
    """
    path = Path(path)
    need = ["t", "qw", "qx", "qy", "qz"]
    table = _read_table(path, need, need)
    t, q = table.data[:, 0], table.data[:, 1:5]
    _check_finite_time(path, t, table.line_of_row)
    norm = np.linalg.norm(q, axis=1)
    bad = ~(np.abs(norm - 1.0) <= 1e-6)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"quaternion is not unit length (|q| = {norm[k]:.9g})", path=path,
                         row=table.line_of_row(k), field="qw")
    q = q / norm[:, None]
    q = np.where(q[:, :1] < 0, -q, q)
    return t, q
