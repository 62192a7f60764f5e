"""``optosphere faults``: fault-free vs faulted vs faulted with monitoring, side by side."""

from __future__ import annotations

from ._common import EXIT_OK, count, seed



def add_parser(sub):
    f = sub.add_parser("faults", help="fault-free vs faulted vs faulted with monitoring, side by side",
                       description="Simulate every fault kind (one sensor, and two at once) on the paper's set-up, "
                                   "estimate with and without monitoring, write DIR/faults.md, DIR/faults.csv and "
                                   "figures.")
    f.add_argument("--out", default="faults-out", metavar="DIR", help="output folder (default ./faults-out)")
    f.add_argument("--seed", type=seed, default=0, help="seed of the runs shown in the figures (default 0)")
    f.add_argument("--seeds", type=count, default=10, metavar="K", help="seeds per scenario for the statistics (default 10)")
    return f



def run(a) -> int:
    from ..reports.faults import fault_report

    fault_report(a.out, seed=a.seed, seeds=a.seeds)
    return EXIT_OK
