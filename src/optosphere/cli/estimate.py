"""``optosphere estimate``: the shell's attitude for every row of a log."""

from __future__ import annotations

import numpy as np

from ._common import EXIT_OK, Progress, add_out, add_verbosity, check_output, check_stdin, load_layout


def add_parser(sub):
    e = sub.add_parser("estimate", help="attitude of the shell for every log row",
                       description="Read LOG (CSV or CSV.gz, docs/conventions.md §3.2) with the layout, write the "
                                   "attitude CSV (§3.3): t, quaternion, Euler Z-Y-X, their 1-sigma, sensors used, "
                                   "flags and the fault monitor's columns.")
    e.add_argument("log", metavar="LOG", help="the sensor log (CSV or CSV.gz; '-' reads standard input)")
    e.add_argument("--layout", required=True, metavar="L.toml",
                   help="the instrument: sensor positions, axes, resolution, noise, calibration (§3.1)")
    add_out(e, "ATT.csv", "attitude CSV to write ('.gz' compresses; '-' writes standard output)")
    e.add_argument("--plot", default=None, metavar="FIG.png",
                   help="also draw the attitude, its 1-sigma, the sensors used and the monitor's exclusions")
    e.add_argument("--no-uncertainty", action="store_true", help="skip the 1-sigma columns (faster)")
    e.add_argument("--no-monitor", action="store_true",
                   help="use every sensor with a reading (no fault detection or exclusion)")
    e.add_argument("--min-squal", type=float, default=None, metavar="Q",
                   help="readings with surface quality below Q count as no reading")
    e.add_argument("--p-false-alarm", type=float, default=None, metavar="P",
                   help="false-alarm probability per sample of the residual test (default 1e-4)")
    add_verbosity(e)
    return e


def run(a) -> int:
    from ..estimation import estimate
    from ..io.log import read_log

    prog = Progress.from_args(a)
    check_stdin(a.log, a.layout)
    inputs = (a.log, a.layout)
    check_output(a.out, inputs=inputs, kind="attitude", force=a.force)
    check_output(a.plot, "--plot", inputs=inputs, kind="png", force=a.force)
    layout = load_layout(a.layout)
    prog.detail(f"layout {a.layout}: {layout.n_sensors} sensors ({', '.join(layout.names)})")
    with prog.stage(f"reading {a.log}"):
        log = read_log(a.log, layout)
    silent = [s for s, v in zip(layout.names, log.valid.any(axis=0)) if not v]
    if silent:
        prog.warn(f"{a.log}: sensor(s) {', '.join(silent)} gave no reading in any row; "
                  "the attitude comes from the others")
    with prog.stage(f"estimating {len(log)} rows"):
        track = estimate(log, layout, uncertainty=not a.no_uncertainty, monitor=_monitor_from_args(a))
    with prog.stage(f"writing {a.out}"):
        track.write_csv(a.out, progress=prog.rows(f"writing {a.out}"))
    if a.plot:
        from ..reports.figures import plot_track, save_png

        with prog.stage(f"drawing {a.plot}"):
            save_png(plot_track(track, layout.names, valid=log.valid, title=f"{_name(a.log)} with {_name(a.layout)}"), a.plot)
    unsolved = int(track.gaps[-1])
    msg = f"{len(track)} rows -> {a.out}"
    if track.sigma_deg is not None:
        msg += f"; final 1-sigma {track.sigma_deg[-1]:.4g} deg"
    prog.say(msg)
    if unsolved:
        prog.warn(f"{unsolved} row(s) could not be solved (too few sensors with a reading; flags & 1): "
                  "their attitude is empty and later rows lack that rotation (flags & 32)")
    for line in monitor_summary(track, layout.names):
        (prog.warn if line.startswith("!") else prog.say)(line.lstrip("!"))
    return EXIT_OK


def _name(path) -> str:
    from pathlib import Path

    return "standard input" if str(path) == "-" else Path(path).name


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


def intervals(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float, int]]:
    """Runs of ``mask`` (n,) bool as (first t, last t, rows) each."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(float(t[a]), float(t[b - 1]), int(b - a)) for a, b in zip(starts, stops)]


def describe_intervals(runs, most: int = 3) -> str:
    """``3.002-3.498 s (250 rows), ...`` for the first ``most`` runs, then how many more."""
    parts = [f"{a:.6g}-{b:.6g} s ({n} row{'s' if n > 1 else ''})" if n > 1 else f"{a:.6g} s (1 row)"
             for a, b, n in runs[:most]]
    if len(runs) > most:
        parts.append(f"and {len(runs) - most} more interval(s)")
    return ", ".join(parts)


def monitor_summary(track, names) -> list[str]:
    """Lines that say what the fault monitor did; a line starting with ``!`` is a warning."""
    from ..estimation.track import FLAG_ALARM, FLAG_UNRESOLVED

    if track.excluded is None:
        return []
    alarms = int(np.count_nonzero(track.flags & FLAG_ALARM))
    if not alarms and not track.excluded.any():
        return ["no sensor fault detected"]
    lines = [f"{alarms} alarm(s) of the fault monitor"]
    for i, name in enumerate(names):
        out = ((track.excluded >> i) & 1).astype(bool)
        if out.any():
            lines.append(f"{name} excluded at {describe_intervals(intervals(track.t, out))} "
                         f"(column excluded, bit {1 << i})")
    unresolved = track.flags & FLAG_UNRESOLVED != 0
    if unresolved.any():
        lines.append(f"!{int(unresolved.sum())} row(s) still inconsistent after exclusion, their attitude is "
                     f"suspect (flags & 4): {describe_intervals(intervals(track.t, unresolved))}")
    return lines
