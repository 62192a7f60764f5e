"""``optosphere estimate``: the shell's attitude for every row of a log."""

from __future__ import annotations

import warnings

import numpy as np

from ._common import EXIT_OK, Progress, add_time_unit, check_output, load_layout



def add_parser(sub):
    e = sub.add_parser("estimate", help="attitude of the shell for every log row",
                       description="Read LOG (CSV or CSV.gz, SPEC §3) with the layout, write the attitude CSV: "
                                   "t, quaternion, Euler Z-Y-X, their 1-sigma, sensors used and flags.")
    e.add_argument("log", metavar="LOG")
    e.add_argument("--layout", required=True, metavar="L.toml")
    e.add_argument("--out", required=True, metavar="ATT.csv", help="attitude CSV (.gz compresses)")
    e.add_argument("--no-uncertainty", action="store_true", help="skip the 1-sigma columns (faster)")
    e.add_argument("--quiet", action="store_true", help="no progress messages")
    add_time_unit(e)

    e.add_argument("--no-monitor", action="store_true",
                   help="use every sensor with a reading (no fault detection or exclusion)")
    e.add_argument("--min-squal", type=float, default=None, metavar="Q",
                   help="readings with surface quality below Q count as no reading")
    e.add_argument("--p-false-alarm", type=float, default=None, metavar="P",
                   help="false-alarm probability per sample of the residual test (default 1e-4)")
    return e


def run(a) -> int:
    from ..estimation import estimate
    from ..io.log import read_log

    prog = Progress(a.quiet)
    check_output(a.out)
    layout = load_layout(a.layout)
    with prog.stage(f"reading {a.log}"):
        log = read_log(a.log, layout, time_unit=a.time_unit)
    silent = [s for s, v in zip(layout.names, log.valid.any(axis=0)) if not v]
    if silent:
        warnings.warn(f"{a.log}: sensor(s) {', '.join(silent)} gave no reading in any row; "
                      "the attitude comes from the others")
    with prog.stage(f"estimating {len(log)} rows"):
        track = estimate(log, layout, uncertainty=not a.no_uncertainty, monitor=_monitor_from_args(a))
    with prog.stage(f"writing {a.out}"):
        track.write_csv(a.out, progress=prog.rows(f"writing {a.out}"))
    unsolved = int(track.gaps[-1])
    msg = f"{len(track)} rows -> {a.out}"
    if track.sigma_deg is not None:
        msg += f"; final 1-sigma {track.sigma_deg[-1]:.4g} deg"
    if unsolved:
        msg += f"; {unsolved} row(s) could not be solved (too few sensors with a reading; flags = 1)"
    msg += _monitor_summary(track, layout)
    prog.say(msg)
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


def _monitor_summary(track, layout) -> str:
    from ..estimation.track import FLAG_ALARM, FLAG_UNRESOLVED

    if track.excluded is None:
        return ""
    alarms = int(np.count_nonzero(track.flags & FLAG_ALARM))
    if not alarms and not track.excluded.any():
        return "; no sensor fault detected"
    hit = [name for i, name in enumerate(layout.names) if np.any((track.excluded >> i) & 1)]
    msg = f"; {alarms} alarm(s), excluded at times: {', '.join(hit) or 'none'}"
    unresolved = int(np.count_nonzero(track.flags & FLAG_UNRESOLVED))
    if unresolved:
        msg += f"; {unresolved} row(s) still inconsistent after exclusion (flags & 4)"
    return msg
