"""Fast by default (issue 13): osp.estimate's throughput beside the plain single-core C loop, in one run.

    python benchmarks/bench_fast.py                    # 2 M samples, 8 sensors (the issue's figures)
    python benchmarks/bench_fast.py --samples 500000 --repeats 1     # quick look

The baseline is the plain scalar C loop of the firmware library (``benchmarks/bench_core.c``,
compiled here with the extension's flags): least squares + quaternion chain + Euler angles,
one core, no 1-sigma, no monitor, into output buffers it allocated and touched before timing.
Every figure below is a ratio to that loop's rate measured in the same run.  The motion model
is ``continuous`` throughout -- the default a user gets for a sensor log (the benchmark's log
carries no motion-model comment) and the default of the C library's estimator, so the plain
loop runs the coning correction too; with threads the batch runs both cores under it.  The API pays
for what the loop does not: fresh output arrays (page faults), the 1-sigma (covariance and
Euler Jacobian per row) and the fault monitor (row and 50-row window tests).

Goals (issue 13, done when): default ``osp.estimate`` (monitor and 1-sigma on, all cores)
>= 1.0 x the loop; monitoring costs <= 25 % of the throughput without it; ``threads > 1``
equal to ``threads=1`` within 1e-12 (checked here too).  On a shared machine the threaded
figures are noisy: the run goes in ``--repeats`` rounds, each timing the plain loop and every
configuration once, in turn; each figure is the best of its rounds, and the goals' ratios are
also printed per round (their spread shows the machine's noise); ``load`` is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_core  # noqa: E402  (the plain C loop's build and the benchmark log)

import optosphere as osp  # noqa: E402
from optosphere.estimation import _engine_c as core  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=2_000_000)
    ap.add_argument("--repeats", type=int, default=5, help="rounds; each figure is the best of them (default 5)")
    ap.add_argument("--missing", type=float, default=0.01, help="fraction of readings missing (default 0.01)")
    a = ap.parse_args(argv)
    if not core.available():
        sys.exit("optosphere._core is not built: pip install . first")
    n, rep = a.samples, a.repeats
    layout = osp.Layout.octant()
    cores = core.resolve_threads(None)
    print(f"optosphere {osp.__version__}; {os.cpu_count()} CPUs, {cores} usable; load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())}; best of {rep}")
    log = bench_core.make_log(layout, n, seed=1, missing=a.missing)
    L = layout
    sens = np.hstack([L.position_mm, L.x_axis, L.y_axis, L.counts_per_mm[:, None], L.noise_mm[:, None],
                      L.misalignment_deg[:, None], L.scale, np.zeros((L.n_sensors, 1))])
    thread_counts = tuple(dict.fromkeys((cores, 1)))  # one entry on a one-core machine
    configs = [(mon, unc, threads) for mon in (True, False) for unc in (True, False) for threads in thread_counts]
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        exe, flags = bench_core.build_c(tmp)
        print(f"plain C loop built with: {' '.join(flags)}")
        # The input files written once (256 MB each for 2 M rows), not before every round's timing.
        f_plain = bench_core.write_input(np.concatenate([[n, L.n_sensors, 0.0], sens.ravel(), log.counts.ravel()]),
                                         tmp / "plain.bin")
        f_cov = bench_core.write_input(np.concatenate([[n, L.n_sensors, 1.0], sens.ravel(), log.counts.ravel()]),
                                       tmp / "cov.bin")
        plain = osp.estimate(log, layout, uncertainty=False, monitor=False, threads=1)
        _, check = bench_core.run_c_file(exe, "estimate", f_plain, 1)
        assert abs(check - (plain.quat[-1, 0] + plain.euler_deg[-1, 0])) < 1e-9, "C loop and API disagree"
        del plain
        # Untimed first: the monitor's first call imports scipy.stats for its thresholds (~0.3-3 s)
        # and the first large outputs are fresh pages; the first timed figure (the default's) paid
        # both, which made threads=2 look slower than threads=1.
        osp.estimate(log.slice(0, 50_000), layout)

        # Rounds: in each, the plain loop once and every configuration once, in turn; each figure
        # is the best over the rounds. On a shared machine a slow spell then hits every figure of
        # a round alike instead of whichever configuration happened to run in it; the goals'
        # ratios are also given per round (figures measured seconds apart).
        r_c, r_c_cov, r_c_mon, rates, per_round, same = 0.0, 0.0, 0.0, {}, [], {}
        for r in range(rep):
            rc, _ = bench_core.run_c_file(exe, "estimate", f_plain, 1)
            r_c = max(r_c, rc)
            r_c_cov = max(r_c_cov, bench_core.run_c_file(exe, "estimate", f_cov, 1)[0])
            r_c_mon = max(r_c_mon, bench_core.run_c_file(exe, "monitored", f_cov, 1)[0])
            # Untimed: the first large allocation after the C loops' processes exit pays for the
            # memory they gave back (the kernel zeroes and compacts it into huge pages again);
            # timed, it made whichever configuration came first in a round ~2x slower.
            osp.estimate(log, layout)
            got = {}
            for mon in (True, False):
                for unc in (True, False):
                    pair = {}
                    for threads in thread_counts:
                        t0 = time.perf_counter()
                        track = osp.estimate(log, layout, uncertainty=unc, monitor=mon, threads=threads)
                        got[(mon, unc, threads)] = n / (time.perf_counter() - t0)
                        if r == rep - 1 and cores > 1:
                            pair[threads] = track  # the last round's tracks: threads=N vs 1
                        del track
                    if pair:
                        a1, a2 = pair[1], pair[cores]
                        fields = ("flags", "n_used", "phi_c") + (("chi2", "excluded") if mon else ())
                        same[(mon, unc)] = (all(np.array_equal(getattr(a1, f), getattr(a2, f), equal_nan=True)
                                                for f in fields), float(np.nanmax(np.abs(a1.quat - a2.quat))))
                        del pair, a1, a2
            for k, v in got.items():
                rates[k] = max(rates.get(k, 0.0), v)
            per_round.append((got[(True, True, cores)] / rc,
                              1 - got[(True, True, cores)] / got[(False, True, cores)]))

    print(f"\n{n:,} samples of {L.n_sensors} sensors ({a.missing:.0%} readings missing), motion model "
          f"{osp.estimate(log.slice(0, 10), layout, monitor=False).motion_model} (the default of a sensor log); "
          f"rates in M samples/s (best of {rep} rounds), ratio to the plain C loop\n")
    print(f"  {'plain C loop: LS + chain + Euler, 1 core (osp_run, no sigma)':<66}{r_c / 1e6:8.3f}   1.00 x")
    print(f"  {'plain C loop with covariance + Euler 1-sigma (osp_run)':<66}{r_c_cov / 1e6:8.3f}   "
          f"{r_c_cov / r_c:4.2f} x")
    print(f"  {'plain C loop with monitor + 1-sigma (osp_run_monitored)':<66}{r_c_mon / 1e6:8.3f}   "
          f"{r_c_mon / r_c:4.2f} x")
    for mon, unc, threads in configs:
        what = (f"osp.estimate(monitor={mon!s:<5}, uncertainty={unc!s:<5}, threads={threads})"
                + ("  <- default" if mon and unc and threads == cores else ""))
        v = rates[(mon, unc, threads)]
        print(f"  {what:<66}{v / 1e6:8.3f}   {v / r_c:4.2f} x")
        if threads == 1 and (mon, unc) in same:
            ok, dq = same[(mon, unc)]
            print(f"      threads={cores} vs 1: flags, increments{', monitor' if mon else ''} "
                  f"{'identical' if ok else 'DIFFER'}; quaternions within {dq:.1e}")
    default = rates[(True, True, cores)]
    mon_cost = 1 - default / rates[(False, True, cores)]
    cost_verdict = ("met" if 0 <= mon_cost <= 0.25 else "NOT met" if mon_cost > 0.25
                    else "negative: noise, measure again on a quiet machine")
    print(f"\ngoals: default >= 1.0 x the plain loop: {default / r_c:.2f} x "
          f"({'met' if default >= r_c else 'NOT met'}); monitoring costs {100 * mon_cost:.0f} % of the "
          f"throughput without it, <= 25 % ({cost_verdict})")
    ratios, costs = [p[0] for p in per_round], [p[1] for p in per_round]
    print(f"per round ({rep}): default / plain loop {min(ratios):.2f} .. {max(ratios):.2f} x; "
          f"monitoring cost {100 * min(costs):.0f} .. {100 * max(costs):.0f} %")
    differ = [k for k, (ok, _) in same.items() if not ok]
    if differ:
        print(f"ERROR: threads={cores} and threads=1 differ for (monitor, uncertainty) = {differ}")
    if os.getloadavg()[0] > 1.5 * cores:
        print(f"note: load average {os.getloadavg()[0]:.1f} on {cores} cores: the machine is shared, "
              "threaded figures are not representative")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
