"""``optosphere faults``: fault-free vs faulted vs faulted with monitoring, side by side."""

from __future__ import annotations

from ._common import EXIT_OK, add_out, add_verbosity, check_outputs_in, count, seed



def add_parser(sub):
    f = sub.add_parser("faults", help="fault-free vs faulted vs faulted with monitoring, side by side",
                       description="Simulate every fault kind (one sensor, and two at once) on the paper's set-up, "
                                   "estimate with and without monitoring, write DIR/faults.md, DIR/faults.csv and "
                                   "figures.")
    add_out(f, "DIR", "output folder (default ./faults-out)", required=False, default="faults-out")
    f.add_argument("--seed", type=seed, default=0, help="seed of the runs shown in the figures (default 0)")
    f.add_argument("--seeds", type=count, default=10, metavar="K", help="seeds per scenario for the statistics (default 10)")
    add_verbosity(f)
    return f



def run(a) -> int:
    from ..reports.faults import fault_report

    check_outputs_in(a.out, [("faults.md", "text"), ("faults.csv", "csv"), ("faults_error.png", "png"),
                             ("faults_ratio.png", "png")], force=a.force)
    fault_report(a.out, seed=a.seed, seeds=a.seeds)
    return EXIT_OK
