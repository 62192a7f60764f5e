"""``optosphere compare``: an attitude against a reference, aligned by time."""

from __future__ import annotations

from ._common import EXIT_OK, Progress, add_out, add_verbosity, check_output, check_stdin


def add_parser(sub):
    c = sub.add_parser("compare", help="an attitude against a reference: errors, their size, is the σ honest",
                       description="Align ATT.csv with REF.csv by time (slerp where the times differ) and print "
                                   "the error angle and the Euler errors (max, RMS), and the NEES against the "
                                   "attitude's reported 1-sigma (docs/conventions.md §1, §3.5).")
    c.add_argument("attitude", metavar="ATT.csv", help="the attitude to check ('optosphere estimate' output; '-' reads "
                                                      "standard input)")
    c.add_argument("reference", metavar="REF.csv", help="the reference attitude: t,qw,qx,qy,qz (e.g. a "
                                                       "simulation's truth.csv)")
    add_out(c, "ERR.csv", "also write the errors per row (docs/conventions.md §3.5; '-' writes standard output)",
            required=False)
    c.add_argument("--plot", default=None, metavar="FIG.png", help="draw the errors over time with the ±3σ band")
    add_verbosity(c)
    return c


def run(a) -> int:
    from ..reports.compare import compare

    prog = Progress.from_args(a)
    check_stdin(a.attitude, a.reference)
    inputs = (a.attitude, a.reference)
    check_output(a.out, inputs=inputs, kind="csv", force=a.force)
    check_output(a.plot, "--plot", inputs=inputs, kind="png", force=a.force)
    with prog.stage(f"comparing {a.attitude} with {a.reference}"):
        cmp = compare(a.attitude, a.reference)
    prog.result(cmp.table())
    if cmp.sigma_euler_deg is None:
        prog.say(f"{a.attitude} has no 1-sigma columns: no NEES (estimate without --no-uncertainty)")
    if cmp.dropped:
        prog.warn(f"{cmp.dropped} row(s) of {a.attitude} lie outside the reference's time span and are not compared")
    if a.out:
        cmp.write_csv(a.out)
        prog.say(f"{len(cmp)} rows -> {a.out}")
    if a.plot:
        from ..reports.figures import plot_comparison, save_png

        from pathlib import Path

        save_png(plot_comparison(cmp, title=f"{Path(a.attitude).name} against {Path(a.reference).name}"), a.plot)
        prog.say(f"figure -> {a.plot}")
    return EXIT_OK
