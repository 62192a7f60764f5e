"""Files at scale: a 1-hour, 1 kHz, 8-sensor log (3.6 M rows), file to file, CSV and Parquet.

    python benchmarks/bench_files.py [--hours H] [--rate-hz R] [--keep DIR] [--repeats K] [--profile]

Simulates the log (whole counts, as a real sensor writes them), writes it as CSV and as
Parquet, then times what a user's ``optosphere estimate LOG --layout L --out ATT`` does with
it (in this process: read, estimate with monitor and 1-sigma, write, in pieces), beside the
plain single-core C loop (LS + chain + Euler, no 1-sigma, no monitor) on the same rows in
the same run, and the stages of the in-memory path (read_log, estimate, write).  It checks
that the file-to-file result, estimated in pieces, is the one-piece ``osp.estimate`` result.

Goals (issue 13): CSV <= 4 s, Parquet <= 1 s for the 1-hour log.  Not a test: timings
depend on the machine (and on how many others share it: the load is printed).  Beside each
wall time the CPU time of the process (all its threads; less sensitive to others sharing the
machine than the wall time).  File to file is timed twice: writing a new attitude file, and
replacing the one the run before wrote (on ext4, renaming a new file over an existing one
first writes the new file's data out to disk, auto_da_alloc: ~0.1-0.3 s for a 1-hour
attitude file, CSV or Parquet).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_core  # noqa: E402

import optosphere as osp  # noqa: E402
from optosphere.cli import main as cli  # noqa: E402
from optosphere.io import parquet  # noqa: E402
from optosphere.io._tables import table_writer  # noqa: E402
from optosphere.io.log import log_columns  # noqa: E402


def best(fn, repeats):
    return bench_core.best_time(fn, repeats)


def best_both(fn, repeats, before=None) -> tuple[float, float, object]:
    """Best wall time and best process CPU time (all threads) of ``repeats`` runs of ``fn``,
    and its last result; ``before()`` runs untimed before each."""
    wall = cpu = float("inf")
    out = None
    for _ in range(repeats):
        if before is not None:
            before()
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        wall, cpu = min(wall, time.perf_counter() - w), min(cpu, time.process_time() - c)
    return wall, cpu, out


def best_command(cmd, repeats, before) -> tuple[float, float]:
    """Best wall time and best CPU time (user + system) of ``repeats`` runs of the command
    ``cmd`` in a new process; ``before()`` runs untimed before each."""
    wall = cpu = float("inf")
    for _ in range(repeats):
        before()
        r0, w = os.times(), time.perf_counter()
        subprocess.run(cmd, check=True, stderr=subprocess.DEVNULL)
        w, r1 = time.perf_counter() - w, os.times()
        wall = min(wall, w)
        cpu = min(cpu, (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system))
    return wall, cpu


def _remove(path: Path) -> None:
    try:
        path.unlink()
    except FileNotFoundError:
        pass


def prepare(d: Path, hours: float, rate_hz: float, piece: int = 1 << 17) -> tuple[osp.Layout, float, float]:
    """The 1-hour log as CSV and Parquet in ``d`` (kept there and reused by a later run with
    ``--keep`` and the same size): simulated in pieces of ``piece`` rows, one after the other
    in time, each with its own seed (the simulator's continuous motion needs ~8 KB a row while
    it integrates, so a whole hour at once would need ~30 GB).  Returns the layout to estimate
    it with and the seconds spent simulating and writing the CSV."""
    stamp = d / "prepared.txt"
    key = f"{hours!r} {rate_hz!r} {piece}"
    if stamp.exists() and stamp.read_text() == key and (d / "layout.toml").exists():
        return osp.Layout.from_toml(d / "layout.toml"), float("nan"), float("nan")
    cols, decimals = log_columns(osp.Layout.octant().names, squal=False)
    rows = int(round(hours * 3600 * rate_hz))
    dt = 1.0 / rate_hz
    t_sim = t_csv = 0.0
    done, k, layout = 0, 0, None
    writers = [table_writer(d / "log.csv", cols, decimals)]
    if parquet.available():
        writers.append(table_writer(d / "log.parquet", cols, decimals))
    while done < rows:
        m = min(piece, rows - done)
        t0 = time.perf_counter()
        sim = osp.simulate(osp.Layout.octant(), duration_s=m * dt, dt_s=dt, motion_kind="smooth", rounding=True,
                           seed=1 + k)
        m = min(m, len(sim.t))
        block = np.hstack([((done + 1 + np.arange(m)) / rate_hz)[:, None], sim.log.counts[:m].reshape(m, -1)])
        t1 = time.perf_counter()
        writers[0].write(block)
        t_csv += time.perf_counter() - t1
        for w in writers[1:]:
            w.write(block)
        t_sim += t1 - t0
        layout = sim.layout
        done += m
        k += 1
    for w in writers:
        w.close()
    layout.to_toml(d / "layout.toml")
    stamp.write_text(key)
    return layout, t_sim, t_csv


def stage_profile(argv) -> list[tuple[str, float]]:
    """Seconds of ``optosphere estimate`` spent in its stages (cProfile's cumulative times of
    the functions that read, estimate, format and write; work in other threads is not seen)."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    cli(argv)
    prof.disable()
    st = pstats.Stats(prof)
    want = {"parse_table": "read: CSV parse (C)", "_to_log": "read: checks -> Log", "batch": "estimate (C batch)",
            "format_columns": "write: CSV format (C)", "rows": "write: Track.rows", "write_batch": "write: Parquet batch",
            "_fill": "read: Parquet -> NumPy", "_column": "write: Parquet columns"}
    out = {}
    for (file, _, fn), (_, _, _, ct, _) in st.stats.items():
        # C functions show as "<built-in method optosphere.io._fastio.parse_table>" and the like.
        name = fn.rsplit(".", 1)[-1].split(" ")[0].strip("<>'") if fn.startswith("<") else fn
        if name in want and (file != "~" or "optosphere" in fn or "pyarrow" in fn or "Writer" in fn):
            out[want[name]] = out.get(want[name], 0.0) + ct
    return sorted(out.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--keep", default=None, help="folder to keep the files in (and reuse the log from)")
    ap.add_argument("--repeats", type=int, default=2, help="best of this many runs (default 2)")
    ap.add_argument("--profile", action="store_true", help="also the stages of file to file (one more run each)")
    a = ap.parse_args()
    print(f"{os.cpu_count()} CPUs; load average {' '.join(f'{v:.1f}' for v in os.getloadavg())}; "
          f"best of {a.repeats}")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(a.keep or tmp)
        d.mkdir(parents=True, exist_ok=True)
        layout, t_sim, t_csv = prepare(d, a.hours, a.rate_hz)
        have_pq = parquet.available()
        size = lambda p: (d / p).stat().st_size / 1e6  # noqa: E731
        log = osp.read_log(d / "log.csv", layout)
        n = len(log)
        print(f"prepared {n:,} rows x {layout.n_sensors} sensors: simulate {t_sim:.2f} s, write CSV {t_csv:.2f} s "
              f"({size('log.csv'):.0f} MB" + (f"; Parquet {size('log.parquet'):.0f} MB)" if have_pq else ")")
              + (" (reused)" if t_sim != t_sim else ""))

        # The plain C loop on these rows, this run.
        L = layout
        sens = np.hstack([L.position_mm, L.x_axis, L.y_axis, L.counts_per_mm[:, None], L.noise_mm[:, None],
                          L.misalignment_deg[:, None], L.scale, np.zeros((L.n_sensors, 1))])
        exe, _ = bench_core.build_c(Path(tmp))
        data = np.concatenate([[n, L.n_sensors, 0.0], sens.ravel(), log.counts.ravel()])
        r_c, _ = bench_core.run_c(exe, "estimate", data, Path(tmp), a.repeats)
        del data
        t_c = n / r_c
        print(f"\nplain C loop (LS + chain + Euler, 1 core, in memory): {t_c:.3f} s ({r_c / 1e6:.2f} M rows/s)\n")

        print("file to file (optosphere estimate LOG --layout L --out ATT: monitor + 1-sigma, in pieces):")
        results = {}
        for fmt in ("csv",) + (("parquet",) if have_pq else ()):
            log_p, out_p = d / f"log.{fmt}", d / f"attitude.{fmt}"
            argv = ["estimate", str(log_p), "--layout", str(d / "layout.toml"), "--out", str(out_p), "--quiet"]
            goal = {"csv": 4.0, "parquet": 1.0}[fmt] * a.hours * a.rate_hz / 1000.0
            cli(argv)  # once untimed: the log in the page cache
            for how, before in (("new file", lambda p=out_p: _remove(p)), ("replacing", None)):
                t, cpu, _ = best_both(lambda: cli(argv), a.repeats, before)
                results[fmt, how] = t
                print(f"  {fmt:<8} {how:<10} {t:7.2f} s  (CPU {cpu:5.2f} s)  {n / t / 1e6:6.2f} M rows/s  "
                      f"{t / t_c:5.1f} x the C loop's time   (goal <= {goal:.1f} s: {'met' if t <= goal else 'NOT met'})")
            # As a user runs it: a new process (Python, NumPy, optosphere and, for Parquet,
            # pyarrow imported), to a new file.
            cmd = [sys.executable, "-m", "optosphere"] + argv
            t, cpu = best_command(cmd, a.repeats, lambda p=out_p: _remove(p))
            print(f"  {fmt:<8} {'command':<10} {t:7.2f} s  (CPU {cpu:5.2f} s)  python -m optosphere estimate ..., "
                  f"a new process (imports included), new file")
            if a.profile:
                for name, sec in stage_profile(argv):
                    print(f"      {name:<26} {sec:6.2f} s (cProfile, cumulative)")
        if not have_pq:
            print('  parquet: pyarrow is not installed (pip install "optosphere[parquet]")')

        # The stages of the in-memory path (each the best of --repeats), and the one-piece result.
        stages = []
        w, c, log = best_both(lambda: osp.read_log(d / "log.csv", layout), a.repeats)
        stages.append(("read CSV", w, c))
        w, c, track = best_both(lambda: osp.estimate(log, layout), a.repeats)
        stages.append(("estimate", w, c))
        w, c, _ = best_both(lambda: track.write(d / "attitude-whole.csv"), a.repeats,
                            lambda: _remove(d / "attitude-whole.csv"))
        stages.append(("write CSV", w, c))
        if have_pq:
            del log, track
            # The Parquet log's t is exact (the CSV's has 9 decimals).
            w, c, log_pq = best_both(lambda: osp.read_log(d / "log.parquet", layout), a.repeats)
            stages.append(("read Parquet", w, c))
            track = osp.estimate(log_pq, layout)
            w, c, _ = best_both(lambda: track.write(d / "attitude-whole.parquet"), a.repeats,
                                lambda: _remove(d / "attitude-whole.parquet"))
            stages.append(("write Parquet", w, c))
        print("\nin memory, one piece (read_log, estimate, Track.write to a new file; best of --repeats):")
        for name, s, c in stages:
            print(f"  {name:<14} {s:7.2f} s  (CPU {c:5.2f} s)  {n / s / 1e6:6.2f} M rows/s  "
                  f"{s / t_c:5.1f} x the C loop's time")
        import filecmp

        same_csv = filecmp.cmp(d / "attitude.csv", d / "attitude-whole.csv", shallow=False)
        print(f"\nCSV file to file in pieces = Track.write of one piece in memory: "
              f"{'identical bytes' if same_csv else 'DIFFERENT'}")
        if have_pq:
            import pyarrow.parquet as pq

            a_file = pq.read_table(d / "attitude.parquet")
            a_whole = pq.read_table(d / "attitude-whole.parquet")
            same = a_file.equals(a_whole)
            print(f"Parquet file to file in pieces = one piece in memory: {'identical' if same else 'DIFFERENT'} "
                  f"({a_file.num_rows:,} rows x {a_file.num_columns} columns)")
        print(f"load average at the end: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
        if os.getloadavg()[0] > 1.5 * (os.cpu_count() or 1):
            print(f"note: load average {os.getloadavg()[0]:.1f}: the machine is shared, figures are not representative")


if __name__ == "__main__":
    main()
