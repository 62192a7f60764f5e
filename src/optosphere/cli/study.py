"""``optosphere study``: Monte Carlo design study from a study file, on Dask or in this process."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import InputError
from ._common import EXIT_OK, Progress, add_out, add_verbosity, check_outputs_in


def add_parser(sub):
    s = sub.add_parser(
        "study", help="Monte Carlo design study over design points (Dask; resumable)",
        description="Run the design points of STUDY.toml (a grid or list over any simulate parameter) for their "
                    "seeds, and write DIR/results.csv and DIR/results.parquet (a row per design point and "
                    "statistic: error median/95 %/max over time, 1-sigma beside the prediction, random walk, "
                    "calibration and fault-monitor figures), DIR/error-growth.png and DIR/tradeoff.png. Finished "
                    "chunks are kept in DIR/chunks: run again to resume. Example: examples/studies/.")
    s.add_argument("study", metavar="STUDY.toml", help="the study: design points (grid or list), seeds, times")
    add_out(s, "DIR", "output folder (created; resumed if it holds chunks)")
    s.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="run on this Dask cluster (default: a local cluster of processes, one per core)")
    s.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes of the local cluster (default: the cores); 0 runs in this process without Dask")
    s.add_argument("--no-figures", action="store_true", help="write the table only")
    add_verbosity(s)
    return s


def run(a) -> int:
    from ..reports.study import load_study, run_study

    prog = Progress.from_args(a, stdout_taken=False)
    if a.workers is not None and a.workers < 0:
        raise InputError(f"--workers must be >= 0, got {a.workers}")
    if a.scheduler and a.workers is not None:
        raise InputError("give --scheduler or --workers, not both")
    out = Path(a.out)
    check_outputs_in(out, [("results.csv", "csv")], inputs=(a.study,), force=a.force)
    st = load_study(a.study)
    res = run_study(st, out, scheduler=a.scheduler, workers=a.workers, quiet=a.quiet, figures=not a.no_figures)
    rate = res.rows / res.seconds if res.seconds > 0 else float("nan")
    _summary(res, sys.stdout)
    prog.say(f"{len(st.points)} design points, {res.chunks} chunks ({res.computed} computed now), "
             f"{res.rows:.3g} rows of all sensors in {res.seconds:.1f} s ({rate:.3g} rows/s) -> {out}/")
    return EXIT_OK


def _summary(res, stream) -> None:
    """One line per point on stdout: the accuracy at the end of the run and the random walk."""
    tab = res.table
    last: dict = {}
    for i, stat in enumerate(tab["statistic"]):
        last.setdefault(tab["point"][i], {})[stat] = (tab["value"][i], tab["predicted"][i])
    print(f"{'point':<40} {'p95_deg':>10} {'sigma_deg':>10} {'predicted':>10} {'arw':>9}", file=stream)
    for p, label in enumerate(res.study.labels):
        d = last[p]
        print(f"{label[:40]:<40} {d['error_p95_deg'][0]:>10.4g} {d['sigma_axis_deg'][0]:>10.4g} "
              f"{d['sigma_axis_deg'][1]:>10.4g} {d['arw_deg_per_sqrt_h'][0]:>9.4g}", file=stream)
