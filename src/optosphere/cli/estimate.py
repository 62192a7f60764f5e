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
    e.add_argument("log", metavar="LOG")
    e.add_argument("--layout", required=True, metavar="L.toml")
    e.add_argument("--out", required=True, metavar="ATT.csv", help="attitude file: .csv, .csv.gz or .parquet")
    e.add_argument("--no-uncertainty", action="store_true", help="skip the 1-sigma columns (faster)")
    e.add_argument("--quiet", action="store_true", help="no progress messages")
    e.add_argument("--threads", type=count, default=None, metavar="T",
                   help="threads of the C core (default: all cores; 1: the single-thread path)")
    e.add_argument("--chunk-rows", type=count, default=CHUNK_ROWS, metavar="R",
                   help=f"rows read, estimated and written at a time (default {CHUNK_ROWS}: bounded memory "
                        "for logs of any length; the result does not depend on it)")
    add_time_unit(e)

    e.add_argument("--noise-from-data", action="store_true",
                   help="measure each sensor's noise from the log's residuals and use it instead of the "
                        "layout's noise_mm (weights, monitor thresholds, 1-sigma)")
    e.add_argument("--no-monitor", action="store_true",
                   help="use every sensor with a reading (no fault detection or exclusion)")
    e.add_argument("--min-squal", type=float, default=None, metavar="Q",
                   help="readings with surface quality below Q count as no reading")
    e.add_argument("--p-false-alarm", type=float, default=None, metavar="P",
                   help="false-alarm probability per sample of the residual test (default 1e-4)")
    return e


def run(a) -> int:
    from ..estimation.stream import estimate_pieces
    from ..io.attitude import attitude_writer
    from ..io.log import iter_log

    prog = Progress(a.quiet)
    check_output(a.out)
    layout = load_layout(a.layout)
    if a.noise_from_data:  # measured on the first piece (up to --chunk-rows rows)
        first = next(iter(iter_log(a.log, layout, chunk_rows=a.chunk_rows, time_unit=a.time_unit)))
        layout = _noise_from_data(first, layout, prog)
    # The log is read, estimated and written in pieces (bounded memory for logs of any
    # length), with the estimator's state carried from piece to piece: the result is that of
    # one estimate() of the whole log.
    seen = np.zeros(layout.n_sensors, dtype=bool)
    last = {}

    def pieces():
        seen[:] = False
        for log in iter_log(a.log, layout, chunk_rows=a.chunk_rows, time_unit=a.time_unit):
            seen[:] |= log.valid.any(axis=0)
            yield log

    def write(tracks):
        writer = None
        try:
            for track in tracks:
                cols, rows, decimals = track.rows()
                if writer is None:
                    writer = attitude_writer(a.out, cols, decimals)
                writer.write(rows)
                last["track"] = track
            if writer is not None:
                writer.close()
                writer = None
        finally:
            if writer is not None:
                writer.abort()

    with prog.stage(f"estimating {a.log} -> {a.out}"):
        summary = estimate_pieces(pieces, layout, write, uncertainty=not a.no_uncertainty,
                                  monitor=_monitor_from_args(a), threads=a.threads)
    silent = [s for s, v in zip(layout.names, seen) if not v]
    if silent:
        warnings.warn(f"{a.log}: sensor(s) {', '.join(silent)} gave no reading in any row; "
                      "the attitude comes from the others")
    msg = f"{summary.rows} rows -> {a.out}"
    if summary.last_sigma_deg is not None:
        msg += f"; final 1-sigma {summary.last_sigma_deg:.4g} deg"
    if summary.unsolved:
        msg += f"; {summary.unsolved} row(s) could not be solved (too few sensors with a reading; flags = 1)"
    msg += _monitor_summary(summary, layout)
    prog.say(msg)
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
                     f"({est.ratio[i]:.3g} times the layout's {layout.noise_mm[i]:.4g} mm)")
        else:
            prog.say(f"  {s}: too few redundant readings to measure its noise; kept the layout's")
    return layout.with_errors(noise_mm=np.where(known, est.noise_mm, layout.noise_mm),
                              noise_mm_sigma=np.where(known, est.sigma_mm, np.nan))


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
