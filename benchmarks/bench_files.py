"""Files at scale: a 1-hour, 1 kHz, 8-sensor log (3.6 M rows) through read -> estimate -> write.

    python benchmarks/bench_files.py [--hours H] [--keep DIR]

Simulates the log (whole counts, as a real sensor writes them), writes it as CSV, then times
what a user's `optosphere estimate` does with it: read, estimate (with uncertainty), write.
Prints rows/s for each stage.  Not a test: timings depend on the machine.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import optosphere as osp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--keep", default=None, help="folder to keep the files in")
    a = ap.parse_args()
    layout = osp.Layout.octant()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(a.keep or tmp)
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        sim = osp.simulate(layout, duration_s=3600 * a.hours, dt_s=1 / a.rate_hz, motion_kind="smooth",
                           rounding=True, seed=1)
        n = len(sim.t)
        t1 = time.perf_counter()
        sim.log.write_csv(d / "log.csv")
        t2 = time.perf_counter()
        size_mb = (d / "log.csv").stat().st_size / 1e6
        print(f"prepared {n} rows x {layout.n_sensors} sensors: simulate {t1 - t0:.2f} s, "
              f"write log {t2 - t1:.2f} s ({size_mb:.0f} MB)")
        stages = []
        t = time.perf_counter()
        layout = sim.layout  # whole counts: the designed layout with their rounding noise
        log = osp.read_log(d / "log.csv", layout)
        stages.append(("read", time.perf_counter() - t))
        t = time.perf_counter()
        track = osp.estimate(log, layout)
        stages.append(("estimate", time.perf_counter() - t))
        t = time.perf_counter()
        track.write_csv(d / "attitude.csv")
        stages.append(("write", time.perf_counter() - t))
        total = sum(s for _, s in stages)
        for name, s in stages:
            print(f"  {name:<9} {s:7.2f} s  {n / s / 1e6:6.2f} M rows/s")
        print(f"  {'total':<9} {total:7.2f} s  {n / total / 1e6:6.2f} M rows/s  (read + estimate + write)")


if __name__ == "__main__":
    main()
