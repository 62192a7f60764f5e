"""A log larger than memory: ``optosphere estimate`` on a 10-hour 8 kHz 8-sensor log in bounded memory.

    python benchmarks/bench_bigfile.py --dir BIG [--hours 10] [--rate-hz 8000] [--format parquet] [--check]

Writes the log piece by piece (simulated pieces of whole counts, one after the other in
time; never the whole log in memory), runs ``optosphere estimate`` on it in a child process
and reports the child's peak resident memory (the goal: <= 1 GB) and its time beside the
plain C loop's rate of this machine.  ``--check`` runs it again with pieces four times as
large and compares the two attitude files row by row: equal bit for bit, as the one-piece
result is (tests/test_stream_parquet.py and bench_files.py compare with one piece in memory,
which a log of this size does not fit).

A 10-hour 8 kHz log is 288 M rows: ~20 GB as Parquet, ~45 GB for the attitude with every
column, plus ~2x for --check; ``--no-uncertainty`` (fewer columns) and ``--hours`` make it
smaller.  Not a test.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import optosphere as osp
from optosphere.io._tables import CHUNK_ROWS, iter_table, table_writer
from optosphere.io.log import log_columns


def write_log(path: Path, layout: osp.Layout, rows: int, rate_hz: float, piece: int = 1 << 20) -> osp.Layout:
    """The log in pieces: each simulated with its own seed, times continuing; returns the
    layout to estimate it with (the design with the whole counts' rounding noise)."""
    cols, decimals = log_columns(layout.names, squal=False)
    dt = 1.0 / rate_hz
    done = 0
    with table_writer(path, cols, decimals) as w:
        k = 0
        while done < rows:
            m = min(piece, rows - done)
            sim = osp.simulate(layout, duration_s=m * dt, dt_s=dt, motion_kind="smooth", rounding=True, seed=100 + k)
            m = min(m, len(sim.t))
            t = (done + 1 + np.arange(m)) * dt
            w.write(np.hstack([t[:, None], sim.log.counts[:m].reshape(m, -1)]))
            done += m
            k += 1
            print(f"\r  writing the log: {100 * done / rows:5.1f} %", end="", flush=True)
    print()
    return sim.layout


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
    ap.add_argument("--hours", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=8000.0)
    ap.add_argument("--format", choices=("parquet", "csv"), default="parquet")
    ap.add_argument("--no-uncertainty", action="store_true")
    ap.add_argument("--check", action="store_true", help="estimate again with 4x pieces and compare")
    ap.add_argument("--keep", action="store_true", help="keep the log for another run")
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    layout = osp.Layout.octant()
    rows = int(round(a.hours * 3600 * a.rate_hz))
    log = d / f"big-{a.hours:g}h-{a.rate_hz:g}hz.{a.format}"
    lay = d / "layout.toml"
    print(f"{rows:,} rows ({a.hours:g} h at {a.rate_hz:g} Hz) x {layout.n_sensors} sensors; {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}")
    if not log.exists():
        t0 = time.perf_counter()
        write_log(log, layout, rows, a.rate_hz).to_toml(lay)
        print(f"  log written in {time.perf_counter() - t0:.0f} s: {log.stat().st_size / 1e9:.1f} GB")
    extra = ["--no-uncertainty"] if a.no_uncertainty else []
    out = d / f"attitude.{a.format}"
    t, peak = run_estimate(log, lay, out, extra)
    print(f"  estimate file to file: {t:.0f} s ({rows / t / 1e6:.2f} M rows/s), peak memory {peak:.0f} MB "
          f"(goal <= 1024 MB: {'met' if peak <= 1024 else 'NOT met'}); attitude {out.stat().st_size / 1e9:.1f} GB")
    if a.check:
        out2 = d / f"attitude-4x.{a.format}"
        t2, peak2 = run_estimate(log, lay, out2, extra + ["--chunk-rows", str(4 * CHUNK_ROWS)])
        _, p1 = iter_table(out, None, [])
        _, p2 = iter_table(out2, None, [])
        same, n = True, 0
        buf = np.empty((0, 0))
        for x in p1:
            x = x[0]
            while len(buf) < len(x):
                y = next(p2)[0]
                buf = y if buf.size == 0 else np.vstack([buf, y])
            same &= np.array_equal(x, buf[:len(x)], equal_nan=True)
            buf = buf[len(x):]
            n += len(x)
        print(f"  again with 4x pieces: {t2:.0f} s, peak {peak2:.0f} MB; the {n:,} rows are "
              f"{'identical' if same else 'DIFFERENT'}")
        out2.unlink()
    out.unlink()
    if not a.keep:
        log.unlink()


if __name__ == "__main__":
    main()
