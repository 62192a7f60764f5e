"""``optosphere estimate``: the shell's attitude for every row of a log (or of many logs)."""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import InputError
from ..io._tables import CHUNK_ROWS
from ._common import (STDIO, EXIT_OK, Progress, add_out, add_verbosity, check_output, check_stdin, count,
                      load_layout)
from ._common import add_time_unit


def add_parser(sub):
    e = sub.add_parser("estimate", help="attitude of the shell for every log row",
                       description="Read LOG (CSV, CSV.gz or Parquet, docs/conventions.md §3.2) with the layout, write "
                                   "the attitude file (§3.3; CSV, or Parquet for a .parquet name): t, quaternion, "
                                   "Euler Z-Y-X, their 1-sigma, sensors used, flags and the fault monitor's columns.")
    e.add_argument("log", metavar="LOG", nargs="+",
                   help="the sensor log: .csv, .csv.gz or .parquet ('-' reads standard input); several, or a quoted "
                        "glob ('runs/*.csv'), estimate many at once: then --out is a folder that gets one attitude "
                        "file per log and summary.csv")
    e.add_argument("--layout", required=True, metavar="L.toml",
                   help="the instrument: sensor positions, axes, resolution, noise, calibration (§3.1)")
    add_out(e, "ATT.csv", "attitude file to write: .csv, .csv.gz or .parquet ('-' writes CSV to standard output; "
                          "a folder for several logs)")
    e.add_argument("--plot", default=None, metavar="FIG.png",
                   help="also draw the attitude, its 1-sigma, the sensors used and the monitor's exclusions "
                        "(one log; keeps those columns in memory)")
    e.add_argument("--format", choices=["csv", "csv.gz", "parquet"], default="csv",
                   help="several logs: the attitude files' format (default csv)")
    e.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="several logs: run on this Dask cluster (the logs' paths must be readable there)")
    e.add_argument("--workers", type=int, default=None, metavar="N",
                   help="several logs: processes of a local Dask cluster (default: the cores); 0: one after "
                        "another in this process")
    e.add_argument("--no-uncertainty", action="store_true", help="skip the 1-sigma columns (faster)")
    e.add_argument("--threads", type=count, default=None, metavar="T",
                   help="threads of the C core (default: all cores; 1: the single-thread path)")
    e.add_argument("--chunk-rows", type=count, default=CHUNK_ROWS, metavar="R",
                   help=f"rows read, estimated and written at a time (default {CHUNK_ROWS}): memory stays bounded "
                        "for logs of any length; any multiple of 8192 gives the result of the whole log at once, "
                        "bit for bit")
    e.add_argument("--motion-model", choices=["continuous", "fixed-axis"], default=None,
                   help="how each interval's rotation follows from the integrated rates the sensors measure: "
                        "continuous (physical motion, corrected for coning; the default for a sensor log) or "
                        "fixed-axis (the paper's model; the default for a log that says so in a "
                        "'# motion_model: fixed-axis' comment, as `simulate --motion paper` writes). docs/motion.md")
    e.add_argument("--decimate", type=count, default=1, metavar="K",
                   help="fold K log rows into one output row (read fast, output slower), with the coning terms; "
                        "the last rows that do not fill K are not output")
    add_time_unit(e)
    e.add_argument("--noise-from-data", action="store_true",
                   help="measure each sensor's noise from the log's residuals (its first --chunk-rows rows) and "
                        "use it instead of the layout's noise_mm (weights, monitor thresholds, 1-sigma)")

    e.add_argument("--no-monitor", action="store_true",
                   help="use every sensor with a reading (no fault detection or exclusion)")
    e.add_argument("--min-squal", type=float, default=None, metavar="Q",
                   help="readings with surface quality below Q count as no reading")
    e.add_argument("--p-false-alarm", type=float, default=None, metavar="P",
                   help="false-alarm probability per sample of the residual test (default 1e-4)")
    add_verbosity(e)
    return e


def run(a) -> int:
    logs = _expand(a.log)
    if len(logs) == 1 and len(a.log) == 1 and not any(ch in a.log[0] for ch in "*?["):
        return _run_one(a, logs[0], a.out)   # one log named: --out is the attitude file
    if a.plot:
        raise InputError("--plot draws one log; give one LOG (or draw each with its own estimate)")
    return _run_many(a, logs)


def _expand(patterns) -> list[str]:
    """Paths and globs (for shells that pass them quoted) -> the log files, in order, once each."""
    import glob

    out: list[str] = []
    for p in patterns:
        hits = sorted(glob.glob(p)) if any(ch in p for ch in "*?[") else [p]
        if not hits:
            raise InputError(f"no log matches {p!r}")
        out += [h for h in hits if h not in out]
    return out


def _run_one(a, log_path, out_path) -> int:
    from pathlib import Path

    prog = Progress.from_args(a)
    check_stdin(log_path, a.layout)
    inputs = (log_path, a.layout)
    check_output(out_path, inputs=inputs, kind="attitude", force=a.force)
    check_output(a.plot, "--plot", inputs=inputs, kind="png", force=a.force)
    layout = load_layout(a.layout)
    prog.detail(f"layout {a.layout}: {layout.n_sensors} sensors ({', '.join(layout.names)})")
    if getattr(a, "noise_from_data", False):
        from ..io.log import iter_log

        first = next(iter(iter_log(log_path, layout, chunk_rows=a.chunk_rows, time_unit=a.time_unit)))
        layout = _noise_from_data(first, layout, prog)
    with prog.stage(f"estimating {log_path} -> {out_path}"):
        res = estimate_file(log_path, layout, out_path, _options(a), keep_all=bool(a.plot))
    for w in res["warnings"]:
        prog.warn(w)
    if a.plot:
        from ..reports.figures import plot_track, save_png

        digest = res["digest"]
        name = "standard input" if str(log_path) == STDIO else Path(log_path).name
        with prog.stage(f"drawing {a.plot}"):
            save_png(plot_track(digest.track(), layout.names, valid=digest.all_valid(),
                                title=f"{name} with {Path(a.layout).name}"), a.plot)
    prog.say(res["message"])
    for line in res["lines"]:
        (prog.warn if line.startswith("!") else prog.say)(line.lstrip("!"))
    return EXIT_OK


def _options(a) -> dict:
    return {"uncertainty": not a.no_uncertainty, "monitor": _monitor_from_args(a), "threads": a.threads,
            "chunk_rows": a.chunk_rows, "time_unit": getattr(a, "time_unit", "s"), "motion_model": a.motion_model,
            "decimate": a.decimate}


def estimate_file(log_path, layout, out_path, options: dict, *, keep_all: bool = False) -> dict:
    """Estimate one log file into one attitude file (``-``: stdin / stdout; a task of
    ``estimate`` over many logs).

    Returns a dict: ``log``, ``out``, ``rows``, ``final_sigma_deg`` (NaN without uncertainty),
    ``unsolved``, ``alarms``, ``excluded`` (names), ``seconds``, ``message`` (one line),
    ``lines`` (what the monitor did, with times; a line starting with ``!`` is a warning),
    ``warnings``; with ``keep_all`` also ``digest`` (:class:`Digest`, the figure's columns).
    """
    import time

    from ..estimation.stream import TrackBuffers, estimate_pieces
    from ..io._overlap import WriteBehind, read_ahead
    from ..io.attitude import attitude_writer
    from ..io.log import iter_log, read_log

    t0 = time.perf_counter()
    seen = np.zeros(layout.n_sensors, dtype=bool)
    digest = Digest(layout.n_sensors, keep_all=keep_all)
    to_stdout = str(out_path) == STDIO
    held: list = []
    # The arrays of a track written to the file are written again for a later piece (no fresh
    # memory for every piece); not when the tracks are kept (standard output, the figure's
    # columns).
    buffers = None if to_stdout or keep_all else TrackBuffers()
    # The log is read, estimated and written in pieces (bounded memory for logs of any
    # length), with the estimator's state carried from piece to piece: the result is that of
    # one estimate() of the whole log.  Standard input cannot be read twice (the log-level
    # rule may need a second pass), so it is held in memory.
    if str(log_path) == STDIO:
        whole = read_log(STDIO, layout, time_unit=options.get("time_unit", "s"))
        open_log = lambda: iter([whole])  # noqa: E731
    else:
        open_log = lambda: iter_log(log_path, layout, chunk_rows=options["chunk_rows"],  # noqa: E731
                                    time_unit=options.get("time_unit", "s"))

    def pieces():
        seen[:] = False
        digest.restart_reading()
        for log in open_log():
            if digest.keep_all:
                digest.valid(log.valid)
            if not seen.all():  # (after the first piece, nearly always: no pass over the counts)
                seen[:] |= log.valid.any(axis=0)
            yield log

    def write(tracks):
        digest.reset()  # a second pass replaces the first
        if to_stdout:  # nothing reaches stdout before the last pass is whole
            held.clear()
            for track in tracks:
                digest.add(track)
                held.append(track.rows() + (track.header_comments(),))
            return
        # The C formatter writes the piece before while the C core estimates this one (and the
        # next piece is read meanwhile: read_ahead in open_pieces), each in its own thread.
        writer = None

        def write_one(track):
            digest.add(track)  # (without keep_all, copies of the few rows it keeps)
            writer.write_parts(track.column_parts()[1])  # (Arrow and CSV keep nothing of the arrays)
            if buffers is not None:
                buffers.release(track)

        behind = None
        try:
            for track in tracks:
                if writer is None:
                    cols, _, decimals = track.column_parts()
                    writer = attitude_writer(out_path, cols, decimals, comments=track.header_comments())
                    behind = WriteBehind(write_one)
                behind.put(track)
            if behind is not None:
                behind.finish()
                behind = None
            if writer is not None:
                writer.close()
                writer = None
        finally:
            if behind is not None:
                behind.cancel()
            if writer is not None:
                writer.abort()

    def open_pieces():
        return read_ahead(pieces())

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = estimate_pieces(open_pieces, layout, write, uncertainty=options["uncertainty"],
                                  monitor=options["monitor"], threads=options["threads"],
                                  motion_model=options.get("motion_model"), decimate=options.get("decimate", 1),
                                  buffers=buffers)
    if to_stdout and held:
        from ..io._csv import write_csv
        from ..io.attitude import ATTITUDE_COLUMNS, ATTITUDE_DECIMALS

        cols, _, decimals, comments = held[0]
        write_csv(STDIO, list(ATTITUDE_COLUMNS) + cols, np.vstack([h[1] for h in held]),
                  list(ATTITUDE_DECIMALS) + decimals, comments=comments)
    notes = list(dict.fromkeys(str(w.message) for w in caught))
    silent = [s for s, v in zip(layout.names, seen) if not v]
    if silent:
        notes.append(f"{log_path}: sensor(s) {', '.join(silent)} gave no reading in any row; "
                     "the attitude comes from the others")
    if summary.unsolved:
        notes.append(f"{summary.unsolved} row(s) could not be solved (too few sensors with a reading; flags & 1): "
                     "their attitude is empty and later rows lack that rotation (flags & 32)")
    msg = f"{summary.rows} rows -> {out_path}"
    if summary.last_sigma_deg is not None:
        msg += f"; final 1-sigma {summary.last_sigma_deg:.4g} deg"
    monitored = getattr(summary, "monitored", False)
    lines = digest.monitor_summary(layout.names, summary.alarms) if monitored else []
    excluded = ([n for i, n in enumerate(layout.names) if (summary.excluded_any >> i) & 1] if monitored else [])
    res = {"log": str(log_path), "out": str(out_path), "rows": int(summary.rows),
           "final_sigma_deg": float("nan") if summary.last_sigma_deg is None else float(summary.last_sigma_deg),
           "unsolved": int(summary.unsolved), "alarms": int(summary.alarms) if monitored else 0,
           "excluded": excluded, "seconds": time.perf_counter() - t0, "message": msg, "lines": lines,
           "warnings": notes}
    if keep_all:
        res["digest"] = digest
    return res


def _task(log_path, layout_toml, out_path, options):
    """A worker's part: the layout travels as its TOML text."""
    import tomllib

    from ..geometry.layout import Layout

    return estimate_file(log_path, Layout.from_dict(tomllib.loads(layout_toml)), out_path, options)


def _run_many(a, logs) -> int:
    import os
    from pathlib import Path

    from ..io._csv import atomic_write_text

    prog = Progress.from_args(a, stdout_taken=False)
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise InputError("--out must be a folder when several logs are given; this is a file", path=out)
    out.mkdir(parents=True, exist_ok=True)
    if a.workers is not None and a.workers < 0:
        raise InputError(f"--workers must be >= 0, got {a.workers}")
    layout = load_layout(a.layout)
    targets = []
    for log in logs:
        name = os.path.basename(log)
        for suffix in (".csv.gz", ".csv", ".parquet", ".pq"):
            if name.lower().endswith(suffix):
                name = name[: -len(suffix)]
                break
        target = out / f"{name}-attitude.{a.format}"
        if target in targets:
            raise InputError(f"two logs are named {name!r}: their attitude files would collide in {out}")
        if os.path.abspath(target) == os.path.abspath(log):
            raise InputError("the attitude file would replace the log itself", path=log)
        check_output(target, f"--out {target}", inputs=[*logs, a.layout], kind="attitude"
                     if a.format != "parquet" else None, force=a.force)
        targets.append(target)
    opts = _options(a)
    results = []
    if a.workers == 0 and not a.scheduler:
        for i, (log, target) in enumerate(zip(logs, targets), 1):
            results.append(estimate_file(log, layout, target, opts))
            prog.say(f"[{i}/{len(logs)}] {results[-1]['message']}")
            for line in results[-1]["lines"]:
                prog.detail(f"  {line.lstrip('!')}")
    else:
        from dask.distributed import as_completed

        from ..reports.study import make_client

        if opts["threads"] is None:
            opts["threads"] = 1  # one process per core already: no threads on top
        client, cluster = make_client(a.scheduler, a.workers)
        try:
            text = layout.to_toml()
            futures = {client.submit(_task, os.path.abspath(log), text, str(target.resolve()), opts, pure=False): i
                       for i, (log, target) in enumerate(zip(logs, targets))}
            got = {}
            for k, f in enumerate(as_completed(futures), 1):
                got[futures[f]] = f.result()
                prog.say(f"[{k}/{len(logs)}] {got[futures[f]]['message']}")
            results = [got[i] for i in range(len(logs))]
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    for r in results:
        for w in r["warnings"]:  # which log each is about
            prog.warn(w if w.startswith(r["log"]) else f"{r['log']}: {w}")
        for line in r["lines"]:
            if line.startswith("!"):
                prog.warn(f"{r['log']}: {line[1:]}")
    lines = ["log,attitude,rows,final_sigma_deg,unsolved,alarms,excluded,seconds"]
    for log, r, target in zip(logs, results, targets):
        sig = "" if r["final_sigma_deg"] != r["final_sigma_deg"] else repr(r["final_sigma_deg"])
        lines.append(",".join([_csv_cell(log), _csv_cell(target.name), str(r["rows"]), sig, str(r["unsolved"]),
                               str(r["alarms"]), _csv_cell(" ".join(r["excluded"])), f"{r['seconds']:.3f}"]))
    text = "\n".join(lines) + "\n"
    atomic_write_text(out / "summary.csv", text)
    prog.result(text.rstrip("\n"))  # the table of results: stdout
    prog.say(f"{len(logs)} logs, {sum(r['rows'] for r in results)} rows -> {out}/ (summary.csv)")
    return EXIT_OK


def _noise_from_data(log, layout, prog):
    """The layout with the noise measured from the log (where the log determines it)."""
    from ..estimation.noise_fit import measure_noise

    with prog.stage("measuring the sensors' noise from the residuals"):
        est = measure_noise(log, layout)
    known = np.isfinite(est.noise_mm)
    for i, s in enumerate(layout.names):
        if known[i]:
            prog.say(f"  {s}: noise {est.noise_mm[i]:.4g} ± {est.sigma_mm[i]:.2g} mm "
                     f"({est.ratio[i]:.3g} times the layout's {layout.reading_sigma_mm[i]:.4g} mm)")
        else:
            prog.say(f"  {s}: too few redundant readings to measure its noise; kept the layout's")
    from ..estimation.noise_fit import white_noise

    white, sigma = white_noise(layout, est.noise_mm, est.sigma_mm)
    return layout.with_errors(noise_mm=white, noise_mm_sigma=sigma)


def _csv_cell(s: str) -> str:
    return '"' + s.replace('"', '""') + '"' if any(ch in s for ch in ',"\n') else s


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
