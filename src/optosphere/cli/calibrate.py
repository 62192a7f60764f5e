"""``optosphere calibrate``: the sensors' installation errors, with or without a reference attitude."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ._common import (EXIT_OK, Progress, add_out, add_verbosity, check_output, check_outputs_in, check_stdin,
                      load_layout, positive)
from ._common import add_time_unit



def add_parser(sub):
    c = sub.add_parser("calibrate", help="identify the sensors' installation errors",
                       description="Identify each sensor's misalignment about its optical axis (and, with "
                                   "--model full, its per-axis scale) from LOG, with a reference attitude "
                                   "(the paper's weighted RLS) or from the sensors' redundancy alone; write "
                                   "the layout with them filled in.")
    c.add_argument("log", metavar="LOG", help="the sensor log (CSV or CSV.gz; '-' reads standard input)")
    c.add_argument("--layout", required=True, metavar="L.toml", help="the designed layout (starting values)")
    c.add_argument("--reference", default=None, metavar="REF.csv",
                   help="reference attitude (t,qw,qx,qy,qz; docs/conventions.md §3); without it: self-calibration")
    add_out(c, "CAL.toml", "calibrated layout to write ('-' writes standard output)")
    c.add_argument("--report", default=None, metavar="DIR",
                   help="write DIR/history.csv, DIR/summary.csv and a Fig.-6-like DIR/fig6-<sensor>.png per sensor")
    c.add_argument("--model", default="misalignment", choices=["misalignment", "full"],
                   help="misalignment: theta only (the paper's); full: theta, kx, ky (default misalignment)")
    c.add_argument("--forgetting", type=positive, default=1.0, metavar="LAMBDA",
                   help="RLS forgetting factor in (0, 1] for a drifting mount (with --reference; default 1)")
    c.add_argument("--motion-model", choices=["continuous", "fixed-axis"], default=None,
                   help="with --reference: how the reference's rotations relate to the sensors' integrated rates "
                        "(continuous: coning removed; default: the log's own, else continuous; docs/motion.md)")
    add_verbosity(c)
    add_time_unit(c)
    return c


def run(a) -> int:
    from ..calibration import calibrate_report
    from ..io.log import read_log
    from ..reports.figures import plot_identification, save_png

    prog = Progress.from_args(a)
    if not a.forgetting <= 1.0:
        raise InputError(f"--forgetting must be in (0, 1], got {a.forgetting:g}")
    if a.forgetting != 1.0 and a.reference is None:
        raise InputError("--forgetting needs --reference (it applies to the recursive method)")
    check_stdin(a.log, a.layout, a.reference)
    inputs = (a.log, a.layout, a.reference)
    check_output(a.out, inputs=inputs, kind="layout", force=a.force)
    if a.report:
        check_outputs_in(a.report, [("history.csv", "csv"), ("summary.csv", "csv")], "--report",
                         inputs=inputs, force=a.force)
    layout = load_layout(a.layout)
    with prog.stage(f"reading {a.log}"):
        log = read_log(a.log, layout, time_unit=a.time_unit)
    how = "with the reference" if a.reference else "from the sensors' redundancy"
    with prog.stage(f"calibrating {len(log)} rows {how} ({a.model} model)"):
        res = calibrate_report(log, layout, a.reference, model=a.model, forgetting=a.forgetting,
                               motion_model=a.motion_model,
                               self_history=200 if a.report else 0)
    if not res.identified.any():
        raise InputError(f"{a.log}: the log determines none of the installation errors (1σ of the angles "
                         f"{res.sigma_misalignment_deg.min():.2g} deg or worse): it needs turns of the shell "
                         "about several axes; nothing was written")
    res.layout.to_toml(a.out)
    if a.report:
        out = Path(a.report)
        with prog.stage(f"writing the report to {out}"):
            res.write_history_csv(out / "history.csv")
            res.write_summary_csv(out / "summary.csv")
            h = res.history
            for i, s in enumerate(res.names):
                fig = plot_identification(
                    h.t, h.misalignment_deg[:, i], h.sigma_misalignment_deg[:, i], name=s,
                    final_deg=float(res.misalignment_deg[i]), start_deg=float(layout.misalignment_deg[i]),
                    settle_s=None if res.settle_time_s is None else float(res.settle_time_s[i]),
                    band_deg=None if res.settle_band_deg is None else float(res.settle_band_deg[i]),
                    title=f"Misalignment of sensor {s} ({how}, {a.model} model)")
                save_png(fig, out / f"fig6-{s}.png")
    prog.result(res.table())
    for msg in res.left_out_notes:  # what the fit did not use (a few are the test's false alarms)
        prog.say(f"left out: {msg}")
    if res.noise_mm is not None:
        prog.say("noise measured from the residuals (written as noise_mm, noise_mm_sigma): " + ", ".join(
            f"{n} {v:.4g} ± {e:.2g} mm" for n, v, e in zip(res.names, res.noise_mm, res.sigma_noise_mm) if np.isfinite(e)))
    for msg in res.unobservable:  # changes what the table means: printed even with --quiet
        prog.warn(f"not identifiable: {msg}")
    for msg in res.warnings:
        prog.warn(msg)
    k, n = int(res.identified.sum()), res.layout.n_sensors
    prog.say(f"{n} sensors calibrated -> {a.out}" if k == n else
             f"{k} of {n} sensors calibrated, the others kept at the layout's values -> {a.out}")
    return EXIT_OK
