"""A design study at scale: >= 10^8 samples (rows of all sensors) on a local Dask cluster vs one process.

    python benchmarks/bench_study.py [--rows 1e8] [--workers N] [--baseline-rows R] [--keep DIR]

The study: the octant at 1 kHz, 1-hour runs of the paper's random motion, as many seeds as
make ``--rows`` rows (28 seeds x 3.6 M rows = 1.008e8 by default), each run simulated and
estimated in streaming chunks (65 536 rows, ~20 MB per task).  It is run from empty output
folders in this process (``workers=0``: no Dask, one core) on ``--baseline-rows`` of it
(default all), then whole on a local cluster of ``--workers`` processes (default: the
cores), then in this process again (the one-process figure is the better of the two, so a
busy spell during one of them does not make the cluster look better than it is).  Prints
rows/s of each, the speed-up, the throughput per core (so a user can size a cluster: rows/s
per core x cores = what a study of that many rows takes), and the load average around each
phase: above the number of cores, something else was running and the figures are not valid.

Not a test: timings depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from pathlib import Path

from optosphere.reports.study import load_study, make_client, run_study

STUDY = """
[study]
name = "bench"
seeds = {seeds}
seed = 1
seeds_per_chunk = 1
chunk_rows = 65536
times_s = [1, 10, 100, 1000, 3600]

[base]
rate_hz = 1000
duration_s = {duration}
"""


def _run(text: str, out: Path, **kw) -> tuple[float, int]:
    f = out.with_suffix(".toml")
    f.write_text(text)
    st = load_study(f)
    t0 = time.perf_counter()
    res = run_study(st, out, quiet=False, figures=False, **kw)
    return time.perf_counter() - t0, res.rows


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} (1 min), {five:.1f} (5 min) on {os.cpu_count()} cores"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=float, default=1e8, help="rows of the cluster study (default 1e8)")
    ap.add_argument("--duration", type=float, default=3600.0, help="length of each run, s (default 3600)")
    ap.add_argument("--workers", type=int, default=None, help="processes of the local cluster (default: cores)")
    ap.add_argument("--baseline-rows", type=float, default=None,
                    help="rows of the one-process run (default: the whole study)")
    ap.add_argument("--keep", default=None, help="folder to keep the outputs in")
    a = ap.parse_args()
    rows_per_seed = int(round(a.duration * 1000))
    seeds = math.ceil(a.rows / rows_per_seed)
    base_seeds = seeds if a.baseline_rows is None else max(1, math.ceil(a.baseline_rows / rows_per_seed))
    workers = a.workers or os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(a.keep or tmp)
        d.mkdir(parents=True, exist_ok=True)
        print(f"study: {seeds} seeds x {rows_per_seed} rows x 8 sensors = {seeds * rows_per_seed:.4g} rows")
        base = STUDY.format(seeds=base_seeds, duration=a.duration)
        s1, r1 = _run(base, d / "one-process", workers=0)
        print(f"one process: {r1:.4g} rows in {s1:.1f} s = {r1 / s1 / 1e6:.3f} M rows/s; {_load()}")
        t0 = time.perf_counter()
        client, cluster = make_client(None, workers)
        try:
            client.wait_for_workers(workers)
            print(f"local cluster of {workers} processes up in {time.perf_counter() - t0:.1f} s")
            s2, r2 = _run(STUDY.format(seeds=seeds, duration=a.duration), d / "cluster", client=client)
        finally:
            client.close()
            cluster.close()
        print(f"local cluster ({workers} workers): {r2:.4g} rows in {s2:.1f} s = {r2 / s2 / 1e6:.3f} M rows/s; "
              f"{_load()}")
        s3, r3 = _run(base, d / "one-process-again", workers=0)
        print(f"one process again: {r3:.4g} rows in {s3:.1f} s = {r3 / s3 / 1e6:.3f} M rows/s; {_load()}")
        rate1, rate2 = max(r1 / s1, r3 / s3), r2 / s2
        print(f"speed-up {rate2 / rate1:.2f}x over one process; {rate2 / workers / 1e6:.3f} M rows/s per core "
              f"({rate2 / workers * 3600 / 1e9:.2f} G rows per core-hour)")


if __name__ == "__main__":
    main()
