"""``optosphere estimate``: the shell's attitude for every row of a log."""

from __future__ import annotations

import warnings

import numpy as np

from ..io._tables import CHUNK_ROWS
from ._common import EXIT_OK, Progress, add_time_unit, check_output, count, load_layout



def add_parser(sub):
    e = sub.add_parser("estimate", help="attitude of the shell for every log row",
                       description="Read LOG (CSV, CSV.gz or Parquet, SPEC §3) with the layout, write the attitude file "
                                   "(CSV, or Parquet for a .parquet name): "
                                   "t, quaternion, Euler Z-Y-X, their 1-sigma, sensors used and flags.")
    e.add_argument("log", metavar="LOG", nargs="+",
                   help="log file(s); several, or a quoted glob ('runs/*.csv'), estimate many at once: then --out "
                        "is a folder that gets one attitude file per log and summary.csv")
    e.add_argument("--layout", required=True, metavar="L.toml")
    e.add_argument("--out", required=True, metavar="ATT.csv",
                   help="attitude file: .csv, .csv.gz or .parquet (a folder for several logs)")
    e.add_argument("--format", choices=["csv", "csv.gz", "parquet"], default="csv",
                   help="several logs: the attitude files' format (default csv)")
    e.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="several logs: run on this Dask cluster (the logs' paths must be readable there)")
    e.add_argument("--workers", type=int, default=None, metavar="N",
                   help="several logs: processes of a local Dask cluster (default: the cores); 0: one after "
                        "another in this process")
    e.add_argument("--no-uncertainty", action="store_true", help="skip the 1-sigma columns (faster)")
    e.add_argument("--quiet", action="store_true", help="no progress messages")
    e.add_argument("--threads", type=count, default=None, metavar="T",
                   help="threads of the C core (default: all cores; 1: the single-thread path)")
    e.add_argument("--chunk-rows", type=count, default=CHUNK_ROWS, metavar="R",
                   help=f"rows read, estimated and written at a time (default {CHUNK_ROWS}): memory stays bounded "
                        "for logs of any length; any multiple of 8192 gives the result of the whole log at once, "
                        "bit for bit")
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
    return e


def run(a) -> int:
    logs = _expand(a.log)
    if len(logs) == 1 and len(a.log) == 1 and not any(ch in a.log[0] for ch in "*?["):
        return _run_one(a, logs[0], a.out)   # one log named: --out is the attitude file
    return _run_many(a, logs)


def _expand(patterns) -> list[str]:
    """Paths and globs (for shells that pass them quoted) -> the log files, in order, once each."""
    import glob

    out: list[str] = []
    for p in patterns:
        hits = sorted(glob.glob(p)) if any(ch in p for ch in "*?[") else [p]
        if not hits:
            from ..errors import InputError
            raise InputError(f"no log matches {p!r}")
        out += [h for h in hits if h not in out]
    return out


def _run_one(a, log_path, out_path) -> int:
    prog = Progress(a.quiet)
    check_output(out_path)
    layout = load_layout(a.layout)
    if getattr(a, "noise_from_data", False):
        from ..io.log import iter_log

        first = next(iter(iter_log(log_path, layout, chunk_rows=a.chunk_rows, time_unit=a.time_unit)))
        layout = _noise_from_data(first, layout, prog)
    with prog.stage(f"estimating {log_path} -> {out_path}"):
        res = estimate_file(log_path, layout, out_path, _options(a))
    for w in res["warnings"]:
        warnings.warn(w)
    prog.say(res["message"])
    return EXIT_OK


def _options(a) -> dict:
    return {"uncertainty": not a.no_uncertainty, "monitor": _monitor_from_args(a), "threads": a.threads,
            "chunk_rows": a.chunk_rows, "time_unit": getattr(a, "time_unit", "s")}


def estimate_file(log_path, layout, out_path, options: dict) -> dict:
    """Estimate one log file into one attitude file (a task of ``estimate`` over many logs).

    Returns a dict: ``log``, ``out``, ``rows``, ``final_sigma_deg`` (NaN without uncertainty),
    ``unsolved``, ``alarms``, ``excluded`` (names), ``seconds``, ``message``, ``warnings``.
    """
    import time

    from ..estimation.stream import estimate_pieces
    from ..io.attitude import attitude_writer
    from ..io.log import iter_log

    t0 = time.perf_counter()
    seen = np.zeros(layout.n_sensors, dtype=bool)

    # The log is read, estimated and written in pieces (bounded memory for logs of any
    # length), with the estimator's state carried from piece to piece: the result is that of
    # one estimate() of the whole log.
    def pieces():
        seen[:] = False
        for log in iter_log(log_path, layout, chunk_rows=options["chunk_rows"], time_unit=options.get("time_unit", "s")):
            seen[:] |= log.valid.any(axis=0)
            yield log

    def write(tracks):
        writer = None
        try:
            for track in tracks:
                cols, rows, decimals = track.rows()
                if writer is None:
                    writer = attitude_writer(out_path, cols, decimals)
                writer.write(rows)
            if writer is not None:
                writer.close()
                writer = None
        finally:
            if writer is not None:
                writer.abort()

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = estimate_pieces(pieces, layout, write, uncertainty=options["uncertainty"],
                                  monitor=options["monitor"], threads=options["threads"])
    notes = [str(w.message) for w in caught]
    silent = [s for s, v in zip(layout.names, seen) if not v]
    if silent:
        notes.append(f"{log_path}: sensor(s) {', '.join(silent)} gave no reading in any row; "
                     "the attitude comes from the others")
    msg = f"{summary.rows} rows -> {out_path}"
    if summary.last_sigma_deg is not None:
        msg += f"; final 1-sigma {summary.last_sigma_deg:.4g} deg"
    if summary.unsolved:
        msg += f"; {summary.unsolved} row(s) could not be solved (too few sensors with a reading; flags = 1)"
    msg += _monitor_summary(summary, layout)
    monitored = getattr(summary, "monitored", False)
    excluded = ([n for i, n in enumerate(layout.names) if (summary.excluded_any >> i) & 1] if monitored else [])
    return {"log": str(log_path), "out": str(out_path), "rows": int(summary.rows),
            "final_sigma_deg": float("nan") if summary.last_sigma_deg is None else float(summary.last_sigma_deg),
            "unsolved": int(summary.unsolved), "alarms": int(summary.alarms) if monitored else 0,
            "excluded": excluded, "seconds": time.perf_counter() - t0, "message": msg, "warnings": notes}


def _task(log_path, layout_toml, out_path, options):
    """A worker's part: the layout travels as its TOML text."""
    import tomllib

    from ..geometry.layout import Layout

    return estimate_file(log_path, Layout.from_dict(tomllib.loads(layout_toml)), out_path, options)


def _run_many(a, logs) -> int:
    import os
    import sys
    from pathlib import Path

    from ..errors import InputError
    from ..io._csv import atomic_write_text

    prog = Progress(a.quiet)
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
        targets.append(target)
    opts = _options(a)
    results = []
    if a.workers == 0 and not a.scheduler:
        for i, (log, target) in enumerate(zip(logs, targets), 1):
            results.append(estimate_file(log, layout, target, opts))
            prog.say(f"[{i}/{len(logs)}] {results[-1]['message']}")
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
        for w in r["warnings"]:
            warnings.warn(w)
    lines = ["log,attitude,rows,final_sigma_deg,unsolved,alarms,excluded,seconds"]
    for log, r, target in zip(logs, results, targets):
        sig = "" if r["final_sigma_deg"] != r["final_sigma_deg"] else repr(r["final_sigma_deg"])
        lines.append(",".join([_csv_cell(log), _csv_cell(target.name), str(r["rows"]), sig, str(r["unsolved"]),
                               str(r["alarms"]), _csv_cell(" ".join(r["excluded"])), f"{r['seconds']:.3f}"]))
    text = "\n".join(lines) + "\n"
    atomic_write_text(out / "summary.csv", text)
    sys.stdout.write(text)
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


def _monitor_summary(summary, layout) -> str:
    """The monitor's part of the closing message, from a Track or a StreamSummary."""
    from ..estimation.track import FLAG_ALARM, FLAG_UNRESOLVED

    if hasattr(summary, "flags"):  # a Track
        if summary.excluded is None:
            return ""
        alarms = int(np.count_nonzero(summary.flags & FLAG_ALARM))
        excluded_any = int(np.bitwise_or.reduce(summary.excluded)) if len(summary) else 0
        unresolved = int(np.count_nonzero(summary.flags & FLAG_UNRESOLVED))
    else:
        if not summary.monitored:
            return ""
        alarms, excluded_any, unresolved = summary.alarms, summary.excluded_any, summary.unresolved
    if not alarms and not excluded_any:
        return "; no sensor fault detected"
    hit = [name for i, name in enumerate(layout.names) if (excluded_any >> i) & 1]
    msg = f"; {alarms} alarm(s), excluded at times: {', '.join(hit) or 'none'}"
    if unresolved:
        msg += f"; {unresolved} row(s) still inconsistent after exclusion (flags & 4)"
    return msg
