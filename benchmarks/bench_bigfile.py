"""A log larger than memory: ``optosphere estimate`` on a 10-hour 8 kHz 8-sensor log in bounded memory.

    python benchmarks/bench_bigfile.py --dir BIG [--hours 10] [--rate-hz 8000] [--format parquet] [--check]
    python benchmarks/bench_bigfile.py --dir BIG --hours 0.25,0.5,1 --rate-hz 8000    # peak vs length

Writes the log piece by piece (never the whole log in memory), runs ``optosphere estimate``
on it in a child process and reports the child's peak resident memory (the goal: <= 1 GB)
and its time; several ``--hours`` give the peak for each length (it must not grow with
the log).  ``--check`` runs it again with pieces four times as large and compares the two
attitude files: their bytes (the Parquet writer's row groups do not depend on the pieces),
hashed one after the other, so that only one attitude file is on disk at a time; as the
one-piece result in memory is (tests/test_stream_parquet.py and bench_files.py compare
with that, which a log of this size does not fit).

The log: pieces of 2^16 rows of the simulator's whole counts (smooth continuous motion,
rounding) from a pool of 8 seeds, one after the other, times continuing: the simulator's
continuous motion needs ~8 KB a row while it integrates, so 288 M rows of it would take
hours; the estimator's work per row is the same.  A 10-hour 8 kHz log is 288 M rows: ~6 GB
as Parquet, ~30 GB for the attitude with every column (``--no-uncertainty``: fewer
columns); ``--hours`` makes it smaller.  Not a test.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import optosphere as osp
from optosphere.io._tables import CHUNK_ROWS, table_writer
from optosphere.io.log import log_columns


def write_log(path: Path, layout: osp.Layout, rows: int, rate_hz: float, piece: int = 1 << 16,
              pool: int = 8) -> osp.Layout:
    """The log in pieces from a pool of simulated pieces, times continuing; returns the
    layout to estimate it with (the design with the whole counts' rounding noise)."""
    cols, decimals = log_columns(layout.names, squal=False)
    dt = 1.0 / rate_hz
    cache = path.parent / f"pool-{rate_hz:g}hz-{piece}x{pool}.npy"  # simulated once per folder
    if cache.exists():
        blocks = list(np.load(cache))
    else:
        blocks = []
        for k in range(pool):
            sim = osp.simulate(layout, duration_s=piece * dt, dt_s=dt, motion_kind="smooth", rounding=True,
                               seed=100 + k)
            blocks.append(sim.log.counts.reshape(len(sim.t), -1)[:piece])
        np.save(cache, np.stack(blocks))
    sim = osp.simulate(layout, duration_s=16 * dt, dt_s=dt, rounding=True, seed=1)  # its layout
    done, k = 0, 0
    with table_writer(path, cols, decimals) as w:
        while done < rows:
            c = blocks[k % pool]
            m = min(len(c), rows - done)
            t = (done + 1 + np.arange(m)) / rate_hz
            w.write(np.hstack([t[:, None], c[:m]]))
            done += m
            k += 1
            if k % 64 == 0 or done == rows:
                print(f"\r  writing the log: {100 * done / rows:5.1f} %", end="", flush=True)
    print()
    return sim.layout


def file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(16 << 20)
            if not b:
                return h.hexdigest()
            h.update(b)


def run_estimate(log: Path, layout: Path, out: Path, extra: list[str]) -> tuple[float, float]:
    """Time and peak RSS (MB) of ``optosphere estimate`` in a child process.

    The peak is GNU time's (``/usr/bin/time -f %M``) where it exists: the rusage of a child
    counts the pages it shared with this process between fork and exec, which would add
    this process's own size."""
    cmd = [sys.executable, "-m", "optosphere.cli", "estimate", str(log), "--layout", str(layout), "--out", str(out),
           "--quiet"] + extra
    gnu_time = shutil.which("time") or ("/usr/bin/time" if os.path.exists("/usr/bin/time") else None)
    t0 = time.perf_counter()
    if gnu_time:
        rep = out.with_name(out.name + ".rss")
        subprocess.run([gnu_time, "-f", "%M", "-o", str(rep)] + cmd, check=True)
        dt = time.perf_counter() - t0
        peak_kb = float(rep.read_text().split()[-1])
        rep.unlink()
        return dt, peak_kb / 1024
    subprocess.run(cmd, check=True)
    dt = time.perf_counter() - t0
    return dt, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", required=True, help="folder for the log and attitude files (needs the disk space)")
    ap.add_argument("--hours", default="10", help="log length, h; several comma-separated: one run each")
    ap.add_argument("--rate-hz", type=float, default=8000.0)
    ap.add_argument("--format", choices=("parquet", "csv"), default="parquet")
    ap.add_argument("--no-uncertainty", action="store_true")
    ap.add_argument("--check", action="store_true", help="estimate again with 4x pieces and compare")
    ap.add_argument("--keep", action="store_true", help="keep the log for another run")
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    layout = osp.Layout.octant()
    print(f"{layout.n_sensors} sensors at {a.rate_hz:g} Hz; {os.cpu_count()} CPUs, load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())}; pieces of {CHUNK_ROWS} rows")
    extra = ["--no-uncertainty"] if a.no_uncertainty else []
    for hours in [float(h) for h in a.hours.split(",")]:
        rows = int(round(hours * 3600 * a.rate_hz))
        log = d / f"big-{hours:g}h-{a.rate_hz:g}hz.{a.format}"
        lay = d / "layout.toml"
        print(f"{rows:,} rows ({hours:g} h)")
        if not log.exists() or not lay.exists():
            t0 = time.perf_counter()
            write_log(log, layout, rows, a.rate_hz).to_toml(lay)
            print(f"  log written in {time.perf_counter() - t0:.0f} s: {log.stat().st_size / 1e9:.2f} GB")
        out = d / f"attitude.{a.format}"
        t, peak = run_estimate(log, lay, out, extra)
        print(f"  estimate file to file: {t:.1f} s ({rows / t / 1e6:.2f} M rows/s), peak memory {peak:.0f} MB "
              f"(goal <= 1024 MB: {'met' if peak <= 1024 else 'NOT met'}); attitude {out.stat().st_size / 1e9:.2f} GB; "
              f"load {os.getloadavg()[0]:.1f}", flush=True)
        if a.check:
            h1 = file_hash(out)
            out.unlink()
            t2, peak2 = run_estimate(log, lay, out, extra + ["--chunk-rows", str(4 * CHUNK_ROWS)])
            same = file_hash(out) == h1
            print(f"  again with 4x pieces: {t2:.1f} s, peak {peak2:.0f} MB; the attitude files are "
                  f"{'identical (the same bytes)' if same else 'DIFFERENT'}")
        out.unlink()
        if not a.keep:
            log.unlink()


if __name__ == "__main__":
    main()
