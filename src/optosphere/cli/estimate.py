"""``optosphere estimate``: the shell's attitude for every row of a log."""

from __future__ import annotations

import numpy as np

from ..io._tables import CHUNK_ROWS
from ._common import (STDIO, EXIT_OK, Progress, add_out, add_verbosity, check_output, check_stdin, count,
                      load_layout)


def add_parser(sub):
    e = sub.add_parser("estimate", help="attitude of the shell for every log row",
                       description="Read LOG (CSV, CSV.gz or Parquet, docs/conventions.md §3.2) with the layout, write "
                                   "the attitude file (§3.3; CSV, or Parquet for a .parquet name): t, quaternion, "
                                   "Euler Z-Y-X, their 1-sigma, sensors used, flags and the fault monitor's columns.")
    e.add_argument("log", metavar="LOG", help="the sensor log: .csv, .csv.gz or .parquet ('-' reads standard input)")
    e.add_argument("--layout", required=True, metavar="L.toml",
                   help="the instrument: sensor positions, axes, resolution, noise, calibration (§3.1)")
    add_out(e, "ATT.csv", "attitude file to write: .csv, .csv.gz or .parquet ('-' writes CSV to standard output)")
    e.add_argument("--plot", default=None, metavar="FIG.png",
                   help="also draw the attitude, its 1-sigma, the sensors used and the monitor's exclusions "
                        "(keeps those columns in memory)")
    e.add_argument("--no-uncertainty", action="store_true", help="skip the 1-sigma columns (faster)")
    e.add_argument("--threads", type=count, default=None, metavar="T",
                   help="threads of the C core (default: all cores; 1: the single-thread path)")
    e.add_argument("--chunk-rows", type=count, default=CHUNK_ROWS, metavar="R",
                   help=f"rows read, estimated and written at a time (default {CHUNK_ROWS}: bounded memory "
                        "for logs of any length; the result does not depend on it)")
    e.add_argument("--no-monitor", action="store_true",
                   help="use every sensor with a reading (no fault detection or exclusion)")
    e.add_argument("--min-squal", type=float, default=None, metavar="Q",
                   help="readings with surface quality below Q count as no reading")
    e.add_argument("--p-false-alarm", type=float, default=None, metavar="P",
                   help="false-alarm probability per sample of the residual test (default 1e-4)")
    add_verbosity(e)
    return e


def run(a) -> int:
    from ..estimation.stream import estimate_pieces
    from ..io.attitude import attitude_writer
    from ..io.log import iter_log, read_log

    prog = Progress.from_args(a)
    check_stdin(a.log, a.layout)
    inputs = (a.log, a.layout)
    check_output(a.out, inputs=inputs, kind="attitude", force=a.force)
    check_output(a.plot, "--plot", inputs=inputs, kind="png", force=a.force)
    layout = load_layout(a.layout)
    prog.detail(f"layout {a.layout}: {layout.n_sensors} sensors ({', '.join(layout.names)})")
    # The log is read, estimated and written in pieces (bounded memory for logs of any
    # length), with the estimator's state carried from piece to piece: the result is that of
    # one estimate() of the whole log.  Standard input cannot be read twice (the log-level
    # rule may need a second pass), so it is held in memory.
    if str(a.log) == STDIO:
        whole = read_log(STDIO, layout)
        open_log = lambda: iter([whole])  # noqa: E731
    else:
        open_log = lambda: iter_log(a.log, layout, chunk_rows=a.chunk_rows)  # noqa: E731
    seen = np.zeros(layout.n_sensors, dtype=bool)
    digest = Digest(layout.n_sensors, keep_all=bool(a.plot))

    def pieces():
        seen[:] = False
        digest.restart_reading()
        for log in open_log():
            seen[:] |= log.valid.any(axis=0)
            digest.valid(log.valid)
            yield log

    def write(tracks):
        digest.reset()  # a second pass replaces the first
        if str(a.out) == STDIO:  # nothing reaches stdout before the last pass is whole
            held = []
            for track in tracks:
                digest.add(track)
                held.append(track)
            write.held = held
            return
        writer = None
        try:
            for track in tracks:
                cols, rows, decimals = track.rows()
                if writer is None:
                    writer = attitude_writer(a.out, cols, decimals)
                writer.write(rows)
                digest.add(track)
            if writer is not None:
                writer.close()
                writer = None
        finally:
            if writer is not None:
                writer.abort()

    with prog.stage(f"estimating {a.log} -> {a.out}"):
        summary = estimate_pieces(pieces, layout, write, uncertainty=not a.no_uncertainty,
                                  monitor=_monitor_from_args(a), threads=a.threads)
    if str(a.out) == STDIO:
        from ..io.attitude import ATTITUDE_COLUMNS, ATTITUDE_DECIMALS
        from ..io._csv import write_csv

        parts = [t.rows() for t in write.held]
        if parts:
            cols, _, decimals = parts[0]
            write_csv(STDIO, list(ATTITUDE_COLUMNS) + cols, np.vstack([p[1] for p in parts]),
                      list(ATTITUDE_DECIMALS) + decimals)
    silent = [s for s, v in zip(layout.names, seen) if not v]
    if silent:
        prog.warn(f"{a.log}: sensor(s) {', '.join(silent)} gave no reading in any row; "
                  "the attitude comes from the others")
    if a.plot:
        from pathlib import Path

        from ..reports.figures import plot_track, save_png

        name = "standard input" if str(a.log) == STDIO else Path(a.log).name
        with prog.stage(f"drawing {a.plot}"):
            save_png(plot_track(digest.track(), layout.names, valid=digest.all_valid(),
                                title=f"{name} with {Path(a.layout).name}"), a.plot)
    msg = f"{summary.rows} rows -> {a.out}"
    if summary.last_sigma_deg is not None:
        msg += f"; final 1-sigma {summary.last_sigma_deg:.4g} deg"
    prog.say(msg)
    if summary.unsolved:
        prog.warn(f"{summary.unsolved} row(s) could not be solved (too few sensors with a reading; flags & 1): "
                  "their attitude is empty and later rows lack that rotation (flags & 32)")
    if summary.monitored:
        for line in digest.monitor_summary(layout.names, summary.alarms):
            (prog.warn if line.startswith("!") else prog.say)(line.lstrip("!"))
    return EXIT_OK


def _monitor_from_args(a):
    from ..estimation.monitor import MonitorConfig

    if getattr(a, "no_monitor", False):
        return False
    kw = {}
    if getattr(a, "min_squal", None) is not None:
        kw["min_squal"] = a.min_squal
    if getattr(a, "p_false_alarm", None) is not None:
        kw["p_false_alarm"] = a.p_false_alarm
    return MonitorConfig(**kw) if kw else True


class Digest:
    """What the closing messages and the figure need from tracks that arrive in pieces.

    Always: the rows where the monitor excluded a sensor or the row stayed unresolved (for
    the times in the messages).  With ``keep_all`` (``--plot``): the figure's columns of every
    row (t, Euler angles and their 1-sigma, flags, exclusions, which sensors read).
    """

    _COLS = ("t", "euler_deg", "sigma_euler_deg", "sigma_deg", "flags", "excluded")

    def __init__(self, n_sensors: int, keep_all: bool = False):
        self.n_sensors, self.keep_all = n_sensors, keep_all
        self._valid: list[np.ndarray] = []
        self.reset()

    def reset(self) -> None:
        self.rows = 0
        self.marked: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # index, t, excluded, flags
        self.parts: dict[str, list] = {c: [] for c in self._COLS}

    def restart_reading(self) -> None:
        """The log is read again (a second pass): forget the readings seen."""
        self._valid = []

    def valid(self, valid: np.ndarray) -> None:
        if self.keep_all:
            self._valid.append(np.asarray(valid, bool))

    def add(self, track) -> None:
        from ..estimation.track import FLAG_UNRESOLVED

        n = len(track)
        if track.excluded is not None:
            hit = (track.excluded != 0) | ((track.flags & FLAG_UNRESOLVED) != 0)
            if hit.any():
                k = np.flatnonzero(hit)
                self.marked.append((self.rows + k, track.t[k], track.excluded[k], track.flags[k]))
        if self.keep_all:
            for c in self._COLS:
                v = getattr(track, c)
                self.parts[c].append(None if v is None else np.asarray(v))
        self.rows += n

    def all_valid(self) -> np.ndarray | None:
        if not self._valid:
            return None
        v = np.concatenate(self._valid)
        return v if len(v) == self.rows else None

    def track(self):
        """The kept columns as an object with the attributes :func:`plot_track` reads."""
        cols = {c: (None if not parts or parts[0] is None else np.concatenate(parts)) for c, parts in self.parts.items()}
        return _Columns(**cols)

    def monitor_summary(self, names, alarms: int) -> list[str]:
        """Lines that say what the fault monitor did; a line starting with ``!`` is a warning."""
        from ..estimation.track import FLAG_UNRESOLVED

        if not self.marked and not alarms:
            return ["no sensor fault detected"]
        lines = [f"{alarms} alarm(s) of the fault monitor"]
        if not self.marked:
            return lines
        idx = np.concatenate([m[0] for m in self.marked])
        t = np.concatenate([m[1] for m in self.marked])
        ex = np.concatenate([m[2] for m in self.marked]).astype(np.int64)
        fl = np.concatenate([m[3] for m in self.marked]).astype(np.int64)
        for i, name in enumerate(names):
            out = ((ex >> i) & 1).astype(bool)
            if out.any():
                lines.append(f"{name} excluded at {describe_intervals(intervals(idx[out], t[out]))} "
                             f"(column excluded, bit {1 << i})")
        unresolved = (fl & FLAG_UNRESOLVED) != 0
        if unresolved.any():
            lines.append(f"!{int(unresolved.sum())} row(s) still inconsistent after exclusion, their attitude is "
                         f"suspect (flags & 4): {describe_intervals(intervals(idx[unresolved], t[unresolved]))}")
        return lines


class _Columns:
    """A track's columns for :func:`~optosphere.reports.figures.plot_track` (no covariance)."""

    def __init__(self, t, euler_deg, sigma_euler_deg, sigma_deg, flags, excluded):
        self.t, self.euler_deg, self.sigma_euler_deg = t, euler_deg, sigma_euler_deg
        self.sigma_deg, self.flags, self.excluded = sigma_deg, flags, excluded

    def __len__(self) -> int:
        return len(self.t)


def intervals(index: np.ndarray, t: np.ndarray) -> list[tuple[float, float, int]]:
    """Runs of consecutive row numbers ``index`` (sorted) as (first t, last t, rows) each."""
    if len(index) == 0:
        return []
    breaks = np.flatnonzero(np.diff(index) != 1) + 1
    starts = np.concatenate([[0], breaks])
    stops = np.concatenate([breaks, [len(index)]])
    return [(float(t[a]), float(t[b - 1]), int(b - a)) for a, b in zip(starts, stops)]


def describe_intervals(runs, most: int = 3) -> str:
    """``3.002-3.498 s (250 rows), ...`` for the first ``most`` runs, then how many more."""
    parts = [f"{a:.6g}-{b:.6g} s ({n} rows)" if n > 1 else f"{a:.6g} s (1 row)" for a, b, n in runs[:most]]
    if len(runs) > most:
        parts.append(f"and {len(runs) - most} more interval(s)")
    return ", ".join(parts)
