"""``optosphere reproduce``: the paper's Section 4, re-run with no input files."""

from __future__ import annotations

from ._common import EXIT_OK, add_out, add_verbosity, check_outputs_in, seed



def add_parser(sub):
    r = sub.add_parser("reproduce", help="re-run the paper's Section 4 and compare",
                       description="Re-run the paper's Section 4 with no input files: print its numbers beside "
                                   "ours, write figures and report.md to DIR.")
    add_out(r, "DIR", "output folder (default ./reproduce-out)", required=False, default="reproduce-out")
    r.add_argument("--seed", type=seed, default=0, help="seed of the run shown in the figures (default 0)")
    add_verbosity(r)
    return r


def run(a) -> int:
    from ..reports.reproduce import reproduce

    check_outputs_in(a.out, [("table2.csv", "csv"), ("report.md", "text")]
                     + [(f"fig{k}.png", "png") for k in (4, 5, 6)], force=a.force)
    reproduce(a.out, seed=a.seed)
    return EXIT_OK
