"""``optosphere reproduce``: the paper's Section 4, re-run with no input files."""

from __future__ import annotations

from ._common import EXIT_OK, seed



def add_parser(sub):
    r = sub.add_parser("reproduce", help="re-run the paper's Section 4 and compare",
                       description="Re-run the paper's Section 4 with no input files: print its numbers beside "
                                   "ours, write figures and report.md to DIR.")
    r.add_argument("--out", default="reproduce-out", metavar="DIR", help="output folder (default ./reproduce-out)")
    r.add_argument("--seed", type=seed, default=0, help="seed of the run shown in the figures (default 0)")
    return r


def run(a) -> int:
    from ..reports.reproduce import reproduce

    reproduce(a.out, seed=a.seed)
    return EXIT_OK
