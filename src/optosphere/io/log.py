"""Sensor logs (SPEC §3): the :class:`Log` type and :func:`read_log`."""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._csv import EXACT, MAX_COUNT, _check_finite_time, _read_table, write_csv

__all__ = ["Log", "read_log", "GAP_FACTOR", "TIME_UNITS", "MAX_PLAUSIBLE_DT_S"]

#: An interval longer than this many times the log's median interval is a gap: rows were
#: lost (or the logger stalled while the sensors' registers overflowed), so the rotation in
#: it is not all in the next row's counts.  A late poll with the motion still accumulated
#: in the sensor's register is indistinguishable, so the factor leaves room for jitter.
GAP_FACTOR = 5.0
#: Time units a log's ``t`` may be converted from on request (units per second: dividing
#: by it rounds once, so 1234 ms reads as the double nearest 1.234 s).
TIME_UNITS = {"s": 1.0, "ms": 1e3, "us": 1e6}
#: A median interval at or above this is not a displacement sensor's sampling interval in
#: seconds (they are read at 100 Hz to 10 kHz), but ``t`` in ms or us.
MAX_PLAUSIBLE_DT_S = 0.5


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

    @property
    def median_dt(self) -> float:
        """The log's sampling interval: the median of ``diff(t)``, s (NaN for one row)."""
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else float("nan")

    def time_gaps(self, factor: float = GAP_FACTOR) -> np.ndarray:
        """(n,) bool: the interval ending at this row is more than ``factor`` times the
        median interval (:data:`GAP_FACTOR`): a jump in ``t``, the rotation during it is
        not known.  Row 0 is never a gap (its interval is taken equal to the second)."""
        gap = np.zeros(len(self.t), bool)
        if len(self.t) > 2:
            gap[1:] = np.diff(self.t) > factor * self.median_dt
        return gap

    def slice(self, start: int | None = None, stop: int | None = None) -> "Log":
        """Rows ``start:stop`` as a new log."""
        s = slice(start, stop)
        return Log(self.t[s], self.counts[s], None if self.squal is None else self.squal[s], self.names, self.source)

    def write_csv(self, path: str | os.PathLike) -> None:
        """Write the log in the format of SPEC §3 (``.gz`` compresses)."""
        names = self.names or tuple(f"s{i + 1}" for i in range(self.n_sensors))
        cols = ["t"]
        data = [self.t[:, None]]
        decimals = [EXACT]  # t reads back to the same double (epoch stamps included)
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


def read_log(path: str | os.PathLike, layout, *, time_unit: str = "s") -> Log:
    """Read a sensor log (SPEC §3) for ``layout``'s sensors.

    Parameters
    ----------
    path : path to ``.csv`` or ``.csv.gz``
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
    if time_unit not in TIME_UNITS:
        raise ValueError(f"time_unit must be one of {', '.join(TIME_UNITS)}, got {time_unit!r}")
    if time_unit != "s":
        t = t / TIME_UNITS[time_unit]
        if len(t) > 1 and np.any(np.diff(t) <= 0):  # distinct integers of us can collide only beyond 2^53
            raise InputError(f"t in {time_unit} does not increase strictly once converted to seconds", path=path, field="t")
    elif len(t) > 1:
        dt = float(np.median(np.diff(t)))
        if dt >= MAX_PLAUSIBLE_DT_S:
            guess = "us" if dt >= 50.0 else "ms"
            raise InputError(
                f"t advances by a median {dt:.6g} per row: t must be in seconds, and a sensor read every "
                f"{dt:.6g} s is implausible; if t is in {guess}, convert it (--time-unit {guess}; "
                f"read_log(..., time_unit={guess!r}))", path=path, row=table.line_of_row(1), field="t")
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
