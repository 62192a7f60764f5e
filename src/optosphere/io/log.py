"""Sensor logs (docs/conventions.md §3): the :class:`Log` type and :func:`read_log`."""

from __future__ import annotations

import os
import re
from contextlib import contextmanager
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import InputError
from ._csv import EXACT, MAX_COUNT, _check_finite_time
from ._tables import CHUNK_ROWS, file_comments, iter_table, read_table, write_table

__all__ = ["Log", "read_log", "iter_log", "log_columns", "time_gaps", "GAP_FACTOR", "GAP_WINDOW", "TIME_UNITS",
           "MAX_PLAUSIBLE_DT_S"]

#: An interval longer than this many times the median of the GAP_WINDOW intervals before it
#: is a gap: rows were lost (or the logger stalled while the sensors' registers overflowed),
#: so the rotation in it is not all in the next row's counts.  A late poll with the motion
#: still accumulated in the sensor's register looks the same, so the factor leaves room for
#: jitter.  The rule looks only backwards, so a log read in pieces, a stream and firmware
#: can apply it row by row with the same result.
GAP_FACTOR = 5.0
#: Intervals before a row whose median is its reference (at least 4 are needed).
GAP_WINDOW = 16
#: Time units a log's ``t`` may be converted from on request (units per second: dividing
#: by it rounds once, so 1234 ms reads as the double nearest 1.234 s).
TIME_UNITS = {"s": 1.0, "ms": 1e3, "us": 1e6}
#: A median interval at or above this is not a displacement sensor's sampling interval in
#: seconds (they are read at 100 Hz to 10 kHz), but ``t`` in ms or us.
MAX_PLAUSIBLE_DT_S = 0.5



def _paired(c: np.ndarray) -> np.ndarray:
    """Counts (n, N, 2) made read-only, a reading with one axis missing missing as a whole: a
    reading is a pair, one axis missing means the sensor gave no valid reading.  Copied only
    when a half reading is found; one NaN-propagating sum first spares the masks when none is
    missing."""
    if len(c) and np.isnan(np.add.reduce(c, axis=None)):
        nan = np.isnan(c)
        half = nan[:, :, 0] != nan[:, :, 1]
        if half.any():
            c = c.copy()
            c[half] = np.nan
    c.setflags(write=False)
    return c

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
    motion_model : str, optional
        How the log's increments were made, when it says so (a simulated log of the
        paper's fixed-axis steps: ``"fixed-axis"``; in a CSV log the comment line
        ``# motion_model: fixed-axis``); None for a sensor log (physical, continuous
        motion).  :func:`optosphere.estimate` takes it as its default.
    """

    t: np.ndarray
    counts: np.ndarray
    squal: np.ndarray | None = None
    names: tuple[str, ...] | None = None
    source: str | None = None
    motion_model: str | None = None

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
        c = _paired(c)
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

    @classmethod
    def _checked(cls, t: np.ndarray, counts: np.ndarray, squal, names, source, motion_model,
                 full: bool = False) -> "Log":
        """A log from a reader that has made the checks of ``__post_init__`` on ``t`` and the
        counts' magnitude already (with the file's line numbers): only the pairing of
        readings is done here (not when ``full``: the reader knows no count is missing), not
        the checks a second time (a 1-hour log is read ~10 % faster)."""
        log = object.__new__(cls)
        c = counts.view()
        if full:
            c.setflags(write=False)
        else:
            c = _paired(c)
        for k, v in (("t", np.ascontiguousarray(t, dtype=float)), ("counts", c), ("squal", squal),
                     ("names", tuple(names)), ("source", source), ("motion_model", motion_model)):
            object.__setattr__(log, k, v)
        return log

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

    @property
    def median_dt(self) -> float:
        """The log's sampling interval: the median of ``diff(t)``, s (NaN for one row)."""
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else float("nan")

    def time_gaps(self, factor: float = GAP_FACTOR) -> np.ndarray:
        """(n,) bool: a jump in ``t`` ends at this row (:func:`time_gaps`)."""
        return time_gaps(self.t, factor=factor)

    def slice(self, start: int | None = None, stop: int | None = None) -> "Log":
        """Rows ``start:stop`` as a new log."""
        s = slice(start, stop)
        return Log(self.t[s], self.counts[s], None if self.squal is None else self.squal[s], self.names, self.source,
                   self.motion_model)

    def write(self, path: str | os.PathLike) -> None:
        """Write the log in the format of docs/conventions.md §3: CSV (``.gz`` compresses) or, for a
        ``.parquet`` path, the same columns as Parquet (needs pyarrow)."""
        cols, data, decimals = self.table()
        # t has a value in every row (checked when the log was made): a required Parquet field.
        write_table(path, cols, data, decimals, comments=[f"motion_model: {self.motion_model}"] if self.motion_model else [],
                    required=[c == "t" for c in cols])

    write_csv = write  # the name the contract gives it (the suffix picks the format)

    def table(self) -> tuple[list[str], np.ndarray, list[int]]:
        """The log as a table: column names, data (n, k) and the CSV decimals of each column."""
        names = self.names or tuple(f"s{i + 1}" for i in range(self.n_sensors))
        integral = [bool(np.all(np.isnan(self.counts[:, i]) | (self.counts[:, i] == np.round(self.counts[:, i]))))
                    for i in range(self.n_sensors)]
        cols, decimals = log_columns(names, self.squal is not None, integral)
        data = [self.t[:, None], self.counts.reshape(len(self.t), -1)]
        if self.squal is not None:
            data.append(self.squal)
        return cols, np.hstack(data), decimals


def time_gaps(t: np.ndarray, before: np.ndarray | None = None, factor: float = GAP_FACTOR) -> np.ndarray:
    """Rows at which ``t`` jumps: the interval ending there exceeds ``factor`` times the median
    of the :data:`GAP_WINDOW` intervals before it (the rotation in the jump is unknown).

    Parameters
    ----------
    t : ndarray, shape (n,), s, increasing
    before : ndarray, optional
        The times just before ``t[0]`` (the end of the previous piece of the log), so that a
        log given in pieces gets the flags the whole log gets.
    factor : float

    Returns
    -------
    ndarray, shape (n,) bool
        False where fewer than 4 earlier intervals are known (the log's first rows).
    """
    t = np.asarray(t, float)
    head = np.asarray(before, float)[-(GAP_WINDOW + 1):] if before is not None else np.zeros(0)
    tt = np.concatenate([head, t]) if len(head) else t  # no copy of a whole log's times
    gap = np.zeros(len(t), bool)
    nd = len(tt) - 1  # intervals; d(j) = tt[j + 1] - tt[j], the interval ending at tt[j + 1]
    if nd < 5:
        return gap
    d = lambda j: tt[j + 1] - tt[j]  # noqa: E731  (np.diff's arithmetic, at the rows asked)
    # The median of the window is at least the smallest interval of all: only intervals
    # beyond factor times that can be gaps, and only they need their window's median.
    # In slices of intervals: a whole long log's temporaries are fresh pages to fault in.
    step = 1 << 16
    d_min = min(float(np.diff(tt[a:a + step + 1]).min()) for a in range(0, nd, step))
    cand = np.concatenate([a + np.flatnonzero(np.diff(tt[a:a + step + 1]) > factor * d_min)
                           for a in range(0, nd, step)])
    cand = cand[(cand + 1 >= len(head)) & (cand >= 4)]
    if len(cand):
        lo = np.maximum(cand - GAP_WINDOW, 0)
        idx = lo[:, None] + np.arange(GAP_WINDOW)[None, :]
        win = np.where(idx < cand[:, None], d(np.minimum(idx, nd - 1)), np.nan)
        ref = np.nanmedian(win, axis=1)
        hit = cand[d(cand) > factor * ref]
        gap[hit + 1 - len(head)] = True
    return gap


def log_columns(names, squal: bool = False, integral=None) -> tuple[list[str], list[int]]:
    """Columns of a log (docs/conventions.md §3) and their CSV decimals: ``t``, ``<name>_dx``, ``<name>_dy``
    per sensor, then ``<name>_squal`` if ``squal``.  ``integral[i]``: sensor i's counts are whole
    (0 decimals; else the exact round trip of simulated counts)."""
    cols = ["t"]
    decimals = [EXACT]  # t reads back to the same double (epoch stamps included)
    for i, s in enumerate(names):
        cols += [f"{s}_dx", f"{s}_dy"]
        decimals += [0 if integral is None or integral[i] else EXACT] * 2
    if squal:
        cols += [f"{s}_squal" for s in names]
        decimals += [0] * len(names)
    return cols, decimals


def read_log(path: str | os.PathLike, layout, *, time_unit: str = "s") -> Log:
    """Read a sensor log (docs/conventions.md §3) for ``layout``'s sensors.

    Parameters
    ----------
    path : path to ``.csv``, ``.csv.gz`` or ``.parquet`` (the same columns; needs pyarrow)
    layout : Layout
        Its sensor names select the columns ``<name>_dx``, ``<name>_dy`` (and
        ``<name>_squal`` where present); the log's counts follow the layout's order.
    time_unit : {"s", "ms", "us"}
        Unit of the file's ``t``; the log is converted to seconds.  With ``"s"`` (the
        format's unit) a median interval of :data:`MAX_PLAUSIBLE_DT_S` or more is refused
        as a time in ms or us written without conversion.

    Returns
    -------
    Log

    Raises
    ------
    InputError
        With the line and column at fault, for anything that is not a valid log.
    """
    path = Path(path)  # "-": standard input
    pick, need, squal_cols = _picker(path, layout)
    with _explained(path, layout):
        table = read_table(path, pick, need, split=_split(layout))
    return _to_log(path, layout, table.data, table.line_of_row, squal_cols, time_unit,
                   _motion_model(path, table.comments))


def iter_log(path: str | os.PathLike, layout, chunk_rows: int = CHUNK_ROWS, *, time_unit: str = "s") -> Iterator[Log]:
    """Read a sensor log in pieces of at most ``chunk_rows`` rows, for logs larger than memory.

    The same checks as :func:`read_log` (time strictly increasing across pieces too), with
    the file's own line numbers in errors; the pieces together are the log ``read_log``
    returns.  The header (or Parquet schema) is checked when this is called.

    Yields
    ------
    Log
        Consecutive rows of the log.
    """
    path = Path(path)
    pick, need, squal_cols = _picker(path, layout)
    with _explained(path, layout):
        _, pieces = iter_table(path, pick, need, chunk_rows, split=_split(layout))

    def gen():
        last_t = None
        model = _motion_model(path)
        for data, line_of_row, _ in pieces:
            log = _to_log(path, layout, data, line_of_row, squal_cols, time_unit, model)
            if last_t is not None and not log.t[0] > last_t:
                what = "repeats" if log.t[0] == last_t else "goes back"
                raise InputError(f"t {what} ({log.t[0]:.9g} after {last_t:.9g}); time must increase strictly",
                                 path=path, row=line_of_row(0), field="t")
            last_t = log.t[-1]
            yield log

    return gen()


@contextmanager
def _explained(path: Path, layout):
    """A log whose columns name other sensors than the layout's: say both sets of names."""
    try:
        yield
    except InputError as exc:
        head = getattr(exc, "columns", None)
        if head is None:
            raise
        names = list(layout.names)
        have = sorted({c[:-3] for c in head if c.endswith(("_dx", "_dy"))})
        lacking = [s for s in names if f"{s}_dx" not in head or f"{s}_dy" not in head]
        if not (lacking and set(have) - set(names)):
            raise
        raise InputError(f"the log's columns name the sensors {', '.join(have)}; the layout's sensors are "
                         f"{', '.join(names)} (no columns for {', '.join(lacking)}): is it the layout of this "
                         "log? Names must match (<name>_dx, <name>_dy)", path=exc.path, row=exc.row) from None


def _picker(path: Path, layout):
    names = list(layout.names)
    need = ["t"] + [f"{s}_{a}" for s in names for a in ("dx", "dy")]
    squal_cols: list[str] = []

    def pick(head: list[str]) -> list[str]:
        squal_cols.extend(f"{s}_squal" for s in names if f"{s}_squal" in head)
        known = set(need) | {f"{s}_squal" for s in names}
        stray = sorted({c.rsplit("_", 1)[0] for c in head if re.fullmatch(r".+_(dx|dy)", c) and c not in known})
        if stray:
            warnings.warn(f"{path}: columns of sensor(s) {', '.join(stray)} are not in the layout and are ignored",
                          stacklevel=4)
        return need + squal_cols

    return pick, need, squal_cols


def _motion_model(path: Path, comments=None) -> str | None:
    """The ``# motion_model: ...`` comment of a log file, if it has one (``comments``: the
    file's comment lines as its reader saw them, e.g. of standard input, read once)."""
    for c in (file_comments(path) if comments is None else comments):
        m = re.fullmatch(r"motion_model\s*[:=]\s*(\S+).*", c)
        if m:
            if m.group(1) not in ("continuous", "fixed-axis"):
                raise InputError(f"comment line says motion_model {m.group(1)!r}; it must be continuous or fixed-axis",
                                 path=path)
            return m.group(1)
    return None


def _split(layout) -> tuple:
    """The column groups of a log as read: ``t``, the counts ``<name>_dx, <name>_dy`` of every
    sensor (in the layout's order), the squal columns found (the rest)."""
    return (1, 2 * layout.n_sensors, None)


def _to_log(path: Path, layout, d, line_of_row, squal_cols: list[str], time_unit: str = "s",
            motion_model=None) -> Log:
    """The log of one table (or piece of one) read with :func:`_split`'s groups ``d``
    (:class:`~.parquet.Pieces`), checked with the file's line numbers."""
    names = list(layout.names)
    n = len(d)
    t_col, flat, sq = d.parts
    t = t_col[:, 0]
    t = _checked_time(path, t, line_of_row, time_unit)
    counts = flat.reshape(n, len(names), 2)  # a view (contiguous when read from Parquet)
    # Integer columns of 32 bits (Parquet) hold whole counts within range: nothing to check.
    # Otherwise two reductions that skip NaN (no temporaries as large as the counts), the
    # exact scan only when they find a count out of range.
    if n and not d.whole[1] and (np.fmax.reduce(counts, axis=None) > MAX_COUNT
                                 or np.fmin.reduce(counts, axis=None) < -MAX_COUNT):
        huge = np.abs(counts) > MAX_COUNT
        k, i, a = np.argwhere(huge)[0]
        v = counts[k, i, a]
        what = "infinite count" if np.isinf(v) else f"count {v:.6g} is beyond any sensor's 32-bit register (|c| > 2^31)"
        raise InputError(what, path=path, row=line_of_row(int(k)), field=f"{names[i]}_{'dxdy'[2*a:2*a+2]}")
    squal = None
    if squal_cols:
        squal = np.full((n, len(names)), np.nan)
        for j, c in enumerate(squal_cols):
            squal[:, names.index(c[: -len("_squal")])] = sq[:, j]
    # t is finite and strictly increasing and every count within range (checked above).
    return Log._checked(t, counts, squal, tuple(names), str(path), motion_model, full=d.full[1])


def _checked_time(path: Path, t: np.ndarray, line_of_row, time_unit: str) -> np.ndarray:
    """``t`` checked (finite, strictly increasing) and in seconds (:func:`_in_seconds`).

    The usual case in three passes over ``t``: its first value finite and every interval
    positive and below :data:`MAX_PLAUSIBLE_DT_S` mean every value finite, strictly increasing
    and a median interval below the limit; anything else takes the checks that name the row."""
    if time_unit == "s" and len(t) > 1 and np.isfinite(t[0]):
        d = np.diff(t)
        if d.min() > 0 and d.max() < MAX_PLAUSIBLE_DT_S:  # False for NaN
            return t
    _check_finite_time(path, t, line_of_row)
    return _in_seconds(path, t, line_of_row, time_unit)


def _in_seconds(path: Path, t: np.ndarray, line_of_row, time_unit: str) -> np.ndarray:
    """``t`` converted from ``time_unit`` to seconds; in seconds, an implausible interval refused."""
    if time_unit not in TIME_UNITS:
        raise ValueError(f"time_unit must be one of {', '.join(TIME_UNITS)}, got {time_unit!r}")
    if time_unit != "s":
        t = t / TIME_UNITS[time_unit]
        if len(t) > 1 and np.any(np.diff(t) <= 0):  # distinct integers of us can collide only beyond 2^53
            raise InputError(f"t in {time_unit} does not increase strictly once converted to seconds", path=path,
                             field="t")
    elif len(t) > 1:
        dt = float(np.median(np.diff(t)))
        if dt >= MAX_PLAUSIBLE_DT_S:
            guess = "us" if dt >= 50.0 else "ms"
            raise InputError(
                f"t advances by a median {dt:.6g} per row: t must be in seconds, and a sensor read every "
                f"{dt:.6g} s is implausible; if t is in {guess}, convert it (--time-unit {guess}; "
                f"read_log(..., time_unit={guess!r}))", path=path, row=line_of_row(1), field="t")
    return t
