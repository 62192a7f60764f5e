"""A design study at scale: >= 10^8 samples (rows of all sensors) on a local Dask cluster vs one process.

    python benchmarks/bench_study.py [--rows 1e8] [--workers N] [--baseline-rows R] [--chunk-rows K] [--keep DIR]

The study: the octant at 1 kHz, 1-hour runs of the paper's random motion, as many seeds as
make ``--rows`` rows (28 seeds x 3.6 M rows = 1.008e8 by default), each run simulated and
estimated in streaming chunks of ``--chunk-rows`` rows.  It is run from empty output folders
in this process (``workers=0``: no Dask, the same per-task code run serially) on
``--baseline-rows`` of it (default all), then whole on a local cluster of ``--workers``
processes of one thread (default: the cores), then in this process again (the one-process
figure is the better of the two, so a busy spell during one of them does not make the
cluster look better than it is).

One process means one core: this process runs with one BLAS thread (``OPENBLAS_NUM_THREADS=1``
and its kin, as Dask gives its workers) and the study's estimator with ``threads=1`` (the
study's own choice), so the per-core figure is one core's.  The workers import the task's
modules before the clock starts (this process has them imported already).

Prints rows/s of each, the speed-up, the throughput per core (so a user can size a cluster:
rows/s per core x cores = what a study of that many rows takes), and where the cluster's
core-seconds went, from CPU accounting (valid on a busy machine too):

* ``task CPU/row``: CPU time of the tasks' threads per row, in the cluster and in one
  process; a higher one in the cluster = the two workers slow each other down (shared cache
  and memory bandwidth);
* the cluster's core-seconds (cores x wall): in tasks, in the workers' other threads (Dask),
  in this process (scheduler, nannies, client), in other programs on the machine, stolen by
  the hypervisor, idle (start-up, the tail);

and the load average around each phase: above the number of cores, something else was
running and the wall-clock figures are not valid (the CPU accounting still is).

Not a test: timings depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"          # before NumPy loads: one process = one core (as Dask's workers)

import argparse  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from optosphere.reports.study import load_study, make_client, run_study  # noqa: E402

STUDY = """
[study]
name = "bench"
seeds = {seeds}
seed = 1
seeds_per_chunk = 1
chunk_rows = {chunk_rows}
times_s = [1, 10, 100, 1000, 3600]

[base]
rate_hz = 1000
duration_s = {duration}
"""


def _machine() -> tuple[float, float, float]:
    """Seconds of all cores since boot: (busy, idle, stolen by the hypervisor), /proc/stat."""
    try:
        with open("/proc/stat") as f:
            v = [float(x) for x in f.readline().split()[1:]]
    except OSError:
        return math.nan, math.nan, math.nan
    hz = os.sysconf("SC_CLK_TCK")
    idle = v[3] + (v[4] if len(v) > 4 else 0.0)
    steal = v[7] if len(v) > 7 else 0.0
    return (sum(v[:8]) - idle - steal) / hz, idle / hz, steal / hz


def _self_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _worker_cpu() -> float:
    import resource as _r

    r = _r.getrusage(_r.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _warm() -> None:
    """Import what a study task imports (run in each worker before the clock starts)."""
    import optosphere.calibration.calibrate  # noqa: F401
    import optosphere.estimation  # noqa: F401
    import optosphere.reports.study  # noqa: F401
    import optosphere.simulation.stream  # noqa: F401


def _run(text: str, out: Path, **kw):
    f = out.with_suffix(".toml")
    f.write_text(text)
    st = load_study(f)
    t0 = time.perf_counter()
    res = run_study(st, out, quiet=False, figures=False, **kw)
    return time.perf_counter() - t0, res


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} (1 min), {five:.1f} (5 min) on {os.cpu_count()} cores"


def _one(label: str, s: float, res, cpu: float) -> float:
    r = res.rows
    print(f"{label}: {r:.4g} rows in {s:.1f} s = {r / s / 1e6:.3f} M rows/s; task CPU {res.task_cpu_s:.1f} s "
          f"= {res.task_cpu_s / r * 1e9:.0f} ns/row, {res.task_cpu_s / s:.2f} of a core (process {cpu / s:.2f}); "
          f"{_load()}")
    return r / s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=float, default=1e8, help="rows of the cluster study (default 1e8)")
    ap.add_argument("--duration", type=float, default=3600.0, help="length of each run, s (default 3600)")
    ap.add_argument("--workers", type=int, default=None, help="processes of the local cluster (default: cores)")
    ap.add_argument("--baseline-rows", type=float, default=None,
                    help="rows of the one-process run (default: the whole study)")
    ap.add_argument("--chunk-rows", type=int, default=None,
                    help="rows simulated and estimated at a time (default: the study's own choice)")
    ap.add_argument("--keep", default=None, help="folder to keep the outputs in")
    a = ap.parse_args()
    rows_per_seed = int(round(a.duration * 1000))
    seeds = math.ceil(a.rows / rows_per_seed)
    base_seeds = seeds if a.baseline_rows is None else max(1, math.ceil(a.baseline_rows / rows_per_seed))
    workers = a.workers or os.cpu_count() or 1
    cr = "" if a.chunk_rows is None else str(a.chunk_rows)
    text = STUDY if cr else STUDY.replace("chunk_rows = {chunk_rows}\n", "")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(a.keep or tmp)
        d.mkdir(parents=True, exist_ok=True)
        print(f"study: {seeds} seeds x {rows_per_seed} rows x 8 sensors = {seeds * rows_per_seed:.4g} rows "
              f"(one process: {base_seeds} seeds)")
        base = text.format(seeds=base_seeds, duration=a.duration, chunk_rows=cr)
        c0 = _self_cpu()
        s1, res1 = _run(base, d / "one-process", workers=0)
        rate1 = _one("one process", s1, res1, _self_cpu() - c0)
        t0 = time.perf_counter()
        client, cluster = make_client(None, workers)
        try:
            client.wait_for_workers(workers)
            client.run(_warm)
            print(f"local cluster of {workers} processes up and warm in {time.perf_counter() - t0:.1f} s")
            w0 = sum(client.run(_worker_cpu).values())
            m0, p0 = _machine(), _self_cpu()
            s2, res2 = _run(text.format(seeds=seeds, duration=a.duration, chunk_rows=cr), d / "cluster",
                            client=client)
            m1, p1 = _machine(), _self_cpu()
            w1 = sum(client.run(_worker_cpu).values())
        finally:
            client.close()
            cluster.close()
        r2 = res2.rows
        rate2 = r2 / s2
        print(f"local cluster ({workers} workers): {r2:.4g} rows in {s2:.1f} s = {rate2 / 1e6:.3f} M rows/s; "
              f"task CPU {res2.task_cpu_s / r2 * 1e9:.0f} ns/row; {_load()}")
        c0 = _self_cpu()
        s3, res3 = _run(base, d / "one-process-again", workers=0)
        rate1 = max(rate1, _one("one process again", s3, res3, _self_cpu() - c0))
        cpu_row1 = min(res1.task_cpu_s / res1.rows, res3.task_cpu_s / res3.rows)
        cpu_row2 = res2.task_cpu_s / r2
        cores = os.cpu_count() or workers
        total = cores * s2
        tasks = res2.task_cpu_s
        dask_w = (w1 - w0) - tasks
        main_p = p1 - p0
        busy, idle, steal = (b - a_ for a_, b in zip(m0, m1))
        others = busy - (w1 - w0) - main_p
        print(f"task CPU per row: {cpu_row2 * 1e9:.0f} ns in the cluster, {cpu_row1 * 1e9:.0f} ns in one process "
              f"(x{cpu_row2 / cpu_row1:.3f}: the workers slowing each other down)")
        print(f"the cluster's {total:.1f} core-seconds ({cores} cores x {s2:.1f} s): "
              f"tasks {100 * tasks / total:.1f} %, Dask in the workers {100 * dask_w / total:.1f} %, "
              f"this process (scheduler, nannies, client) {100 * main_p / total:.1f} %, "
              f"other programs {100 * others / total:.1f} %, stolen {100 * steal / total:.1f} %, "
              f"idle {100 * idle / total:.1f} %")
        print(f"speed-up {rate2 / rate1:.2f}x over one process; {rate2 / workers / 1e6:.3f} M rows/s per core "
              f"({rate2 / workers * 3600 / 1e9:.2f} G rows per core-hour); at the tasks' CPU alone "
              f"{1e-6 / cpu_row2:.3f} M rows/s per core (one process {1e-6 / cpu_row1:.3f})")


if __name__ == "__main__":
    main()
