"""Throughput of the C core: through the Python API, as a plain C loop, and a naive Python loop.

    python benchmarks/bench_core.py                 # 2 million samples (the issue's figure)
    python benchmarks/bench_core.py --samples 200000 --repeats 1    # quick look

Run it with the Python that has optosphere installed (``pip install .``; it needs the
compiled ``optosphere._core``). Everything runs in this one process except the plain C loop,
which this script compiles from ``benchmarks/bench_core.c`` + ``csrc/optosphere.c`` with the
extension's optimisation flags and runs on the same data. Times are the best of
``--repeats`` runs (the machine is shared); the naive loops run on a subset and are
extrapolated linearly (they are per-sample loops, so their cost is linear in n).

Goals (issue 4): the Python API at least half the plain C loop's throughput, and at least
100 times the naive loop, for estimation and for the calibration's RLS.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import numpy as np

import optosphere as osp
from optosphere.estimation import _engine_c as core
from optosphere.estimation import IncrementSolver
from optosphere.geometry.rotation import euler_zyx_jacobian_inv
from optosphere.simulation.simulator import motion, readings_counts

ROOT = Path(__file__).resolve().parents[1]


def best_time(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


# ---------------------------------------------------------------------- data


def make_log(layout: osp.Layout, n: int, seed: int, missing: float) -> osp.Log:
    """The paper's Section 4.1 motion and noise, with a fraction of readings missing."""
    rng = np.random.default_rng(seed)
    phi = motion("paper", n, 0.02, rng)
    counts = readings_counts(layout, phi)
    counts += rng.standard_normal(counts.shape) * (layout.noise_mm * layout.counts_per_mm)[None, :, None]
    counts[rng.random(counts.shape[:2]) < missing] = np.nan
    return osp.Log(0.02 * np.arange(1, n + 1), counts)


# ---------------------------------------------------------------------- naive loops


def naive_estimate(counts: np.ndarray, layout: osp.Layout, uncertainty: bool = True):
    """The same pipeline one sample at a time with scipy.spatial.transform and NumPy."""
    from scipy.spatial.transform import Rotation

    solver = IncrementSolver(layout)
    r = Rotation.identity()
    cov = np.zeros((3, 3))
    n = len(counts)
    quat, euler, sigma = np.full((n, 4), np.nan), np.full((n, 3), np.nan), np.empty((n, 3))
    for k in range(n):
        row = counts[k]
        valid = ~np.isnan(row[:, 0])
        g = solver.gain(valid)
        if g is not None:
            L, P = g
            inc = Rotation.from_rotvec(L @ np.where(valid[:, None], row, 0.0).ravel())
            r = inc * r  # q_n = q(phi_n) (x) q_(n-1)
            if uncertainty:
                E = inc.as_matrix()
                cov = E @ cov @ E.T + P
        e = r.as_euler("ZYX", degrees=True)
        if uncertainty:
            Jinv = euler_zyx_jacobian_inv(e)
            sigma[k] = np.degrees(np.sqrt(np.diag(Jinv @ cov @ Jinv.T)))
        if g is not None:
            q = r.as_quat()  # x, y, z, w
            quat[k] = np.r_[q[3], q[:3]] * (1 if q[3] >= 0 else -1)
            euler[k] = e
    return quat, euler, sigma


def naive_rls(x, P, A, y, w, lam):
    """The RLS equations of optosphere.h, one row at a time in NumPy."""
    I2 = np.eye(2)
    for a, yy, ww in zip(A, y, w):
        S = a @ P @ a.T + (lam / ww) * I2
        K = P @ a.T @ np.linalg.inv(S)
        x = x + K @ (yy - a @ x)
        P = (P - K @ a @ P) / lam
        P = 0.5 * (P + P.T)
    return x, P


# ---------------------------------------------------------------------- plain C


def build_c(tmp: Path) -> tuple[Path, list[str]]:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        sys.exit("no C compiler: the plain C baseline needs one")
    # The flags the extension is compiled with (Python's CFLAGS: -O3 -fwrapv ... here),
    # and the same sensor limit as the extension, so both run the same code.
    py_flags = [f for f in (sysconfig.get_config_var("CFLAGS") or "").split() if f.startswith(("-O", "-f"))]
    flags = ["-std=c99"] + (py_flags or ["-O2"]) + ["-DOSP_MAX_SENSORS=32", "-DOSP_MONITOR_MAX_WINDOW=256",
                                                  "-DOSP_MONITOR_CACHE=128"]
    exe = tmp / "bench_core"
    cmd = cc.split() + flags + [f"-I{ROOT / 'csrc'}", str(ROOT / "benchmarks" / "bench_core.c"),
                                str(ROOT / "csrc" / "optosphere.c"), str(ROOT / "csrc" / "osp_monitor.c"), "-lm",
                                "-o", str(exe)]
    subprocess.run(cmd, check=True)
    return exe, [cc] + flags


def write_input(data: np.ndarray, path: Path) -> Path:
    """The plain loop's input file (see bench_core.c), for :func:`run_c_file` to run again and again."""
    np.ascontiguousarray(data, dtype="<f8").tofile(path)
    return path


def run_c_file(exe: Path, mode: str, path: Path, repeats: int, *, extra: bool = False):
    out = subprocess.run([str(exe), mode, str(path), str(repeats)], check=True, capture_output=True, text=True).stdout
    vals = dict(line.split() for line in out.strip().splitlines())
    if extra:
        return float(vals["samples_per_s"]), float(vals["checksum"]), vals
    return float(vals["samples_per_s"]), float(vals["checksum"])


def run_c(exe: Path, mode: str, data: np.ndarray, tmp: Path, repeats: int, *, extra: bool = False):
    path = write_input(data, tmp / f"{mode}.bin")
    try:
        return run_c_file(exe, mode, path, repeats, extra=extra)
    finally:
        path.unlink()


# ---------------------------------------------------------------------- monitoring


def faulty(log: osp.Log, seed: int) -> osp.Log:
    """The same log with s3 reporting zeros (lost tracking) for the middle half and a
    60-count spike on s6 every 1000 samples: the monitor's state machine runs in most rows."""
    c = log.counts.copy()
    n = len(c)
    c[n // 4: 3 * n // 4, 2] = 0.0
    c[::1000, 5] += 60.0
    return osp.Log(log.t, c)


def monitor_section(layout, log, small, exe, tmp, sens, rep):
    n, nn = len(log), len(small)
    L = layout
    print(f"\nestimation with integrity monitoring (default MonitorConfig: row + 50-row window test), "
          f"{n:,} samples, with covariance")
    for name, lg, sm in (("fault-free", log, small), ("faulty s3 (zeros, half the run) + s6 spikes", faulty(log, 0),
                                                      faulty(small, 0))):
        t_api = best_time(lambda: osp.estimate(lg, layout), rep)
        track = osp.estimate(lg, layout)
        r_api = n / t_api
        data = np.concatenate([[n, L.n_sensors, 1.0], sens.ravel(), lg.counts.ravel()])
        r_c, check, vals = run_c(exe, "monitored", data, tmp, rep, extra=True)
        del data
        n_excl = int(np.count_nonzero(track.excluded))
        assert abs(check - (track.quat[-1, 0] + track.euler_deg[-1, 0])) < 1e-9, "C loop and API disagree"
        assert int(vals["rows_excluded"]) == n_excl, "C loop and API exclude differently"
        t_np = best_time(lambda: osp.estimate(sm, layout, backend="numpy"), 1)
        r_np = nn / t_np
        print(f" {name}: {n_excl:,} rows with a sensor excluded")
        print(f"  plain C loop (osp_run_monitored)              {fmt(r_c)}")
        print(f"  osp.estimate (C monitor + core via Python)    {fmt(r_api)}   {r_api / r_c:5.2f} x the C loop")
        print(f"  osp.estimate(backend='numpy'), {nn:,} samples  {fmt(r_np)}   (NumPy monitor + estimator; "
              f"C is {r_api / r_np:.0f} x faster)")
        del track


# ---------------------------------------------------------------------- main


def fmt(rate: float) -> str:
    return f"{rate / 1e6:8.3f} M samples/s" if rate >= 1e5 else f"{rate / 1e3:8.1f} k samples/s"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=2_000_000, help="samples for the C paths (default 2e6)")
    ap.add_argument("--naive-samples", type=int, default=20_000, help="subset for the naive loops (default 2e4)")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs (default 3)")
    ap.add_argument("--missing", type=float, default=0.01, help="fraction of readings missing (default 0.01)")
    ap.add_argument("--rls-params", type=int, default=2, help="RLS parameters p (default 2: the paper's a_i, b_i)")
    ap.add_argument("--no-monitor", action="store_true", help="skip the monitoring section")
    a = ap.parse_args(argv)
    if not core.available():
        sys.exit("optosphere._core is not built: pip install . first")
    n, nn, rep = a.samples, min(a.naive_samples, a.samples), a.repeats
    layout = osp.Layout.octant()
    print(f"optosphere {osp.__version__}, core {core._core.__file__}")
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, {os.cpu_count()} CPUs, best of {rep}")

    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        exe, flags = build_c(tmp)
        print(f"plain C loop built with: {' '.join(flags)}\n")

        # ------------------------------------------------------------ estimation
        log = make_log(layout, n, seed=1, missing=a.missing)
        small = log.slice(0, nn)
        L = layout
        sens = np.hstack([L.position_mm, L.x_axis, L.y_axis, L.counts_per_mm[:, None], L.noise_mm[:, None],
                          L.misalignment_deg[:, None], L.scale, np.zeros((L.n_sensors, 1))])
        print(f"estimation: {n:,} samples of {L.n_sensors} sensors ({a.missing:.0%} readings missing), "
              "quaternion + Euler Z-Y-X angles")
        goal_est = True
        for unc in (True, False):
            t_api = best_time(lambda: osp.estimate(log, layout, uncertainty=unc, monitor=False), rep)
            track = osp.estimate(log, layout, uncertainty=unc, monitor=False)
            r_api = n / t_api
            data = np.concatenate([[n, L.n_sensors, float(unc)], sens.ravel(), log.counts.ravel()])
            r_c, check = run_c(exe, "estimate", data, tmp, rep)
            del data
            assert abs(check - (track.quat[-1, 0] + track.euler_deg[-1, 0])) < 1e-9, "C loop and API disagree"
            t_np = best_time(lambda: osp.estimate(small, layout, uncertainty=unc, backend="numpy", monitor=False), 1)
            t_naive = best_time(lambda: naive_estimate(small.counts, layout, unc), 1)
            r_np, r_naive = nn / t_np, nn / t_naive
            q_naive = naive_estimate(small.counts[:2000], layout, unc)[0]
            agree = np.nanmax(np.abs(q_naive - track.quat[:2000]))
            print(f" {'with' if unc else 'without'} covariance and Euler 1-sigma:")
            print(f"  plain C loop (osp_run)                        {fmt(r_c)}")
            print(f"  osp.estimate (C core through the Python API)  {fmt(r_api)}   {r_api / r_c:5.2f} x the C loop   "
                  f"{r_api / r_naive:7.0f} x the naive loop")
            print(f"  osp.estimate(backend='numpy'), {nn:,} samples  {fmt(r_np)}")
            print(f"  naive per-sample scipy loop, {nn:,} samples, extrapolated {fmt(r_naive)}"
                  f"   (agrees with the core to {agree:.1e})")
            goal_est = goal_est and r_api >= 0.5 * r_c and r_api >= 100 * r_naive
            del track

        row = np.ascontiguousarray(log.counts[0])
        k = 200_000
        t_empty = best_time(lambda: [None for _ in range(k)], rep) / k
        for mon in (False, True):
            upd = osp.Estimator(layout, monitor=mon).update
            t_call = best_time(lambda: [upd(row) for _ in range(k)], rep) / k
            print(f" Estimator(monitor={mon!s:5}).update(row) from Python, per call {t_call * 1e6:6.3f} us "
                  f"(of which {t_empty * 1e6:.3f} us the for loop itself)")
        if not a.no_monitor:
            monitor_section(layout, log, small, exe, tmp, sens, rep)
        del log, small

        # ------------------------------------------------------------ calibration RLS
        p = a.rls_params
        rng = np.random.default_rng(2)
        A = rng.standard_normal((n, 2, p))
        x_true = rng.standard_normal(p)
        y = A @ x_true + 1e-3 * rng.standard_normal((n, 2))
        w = np.full(n, 1e6)
        x0, P0 = np.zeros(p), 1e3 * np.eye(p)
        t_rls = best_time(lambda: osp.rls_update_batch(x0, P0, A, y, w, 1.0), rep)
        x_api, _ = osp.rls_update_batch(x0, P0, A, y, w, 1.0)
        r_rls = n / t_rls
        r_rls_c, check = run_c(exe, "rls", np.concatenate([[n, p, 1.0], x0, P0.ravel(), A.ravel(), y.ravel(), w]),
                               tmp, rep)
        assert abs(check - x_api[0]) < 1e-12, "C loop and API disagree"
        t_naive_rls = best_time(lambda: naive_rls(x0, P0, A[:nn], y[:nn], w[:nn], 1.0), 1)
        r_naive_rls = nn / t_naive_rls
        print(f"\ncalibration: recursive least squares, {n:,} rows of 2 measurements, p = {p}")
        print(f"  plain C loop (osp_rls_run)                    {fmt(r_rls_c)}")
        print(f"  osp.rls_update_batch (C through Python)       {fmt(r_rls)}   {r_rls / r_rls_c:5.2f} x the C loop   "
              f"{r_rls / r_naive_rls:7.0f} x the naive loop")
        print(f"  naive per-row NumPy loop ({nn:,} rows, extrapolated) {fmt(r_naive_rls)}")
        goal_rls = r_rls >= 0.5 * r_rls_c and r_rls >= 100 * r_naive_rls

    print(f"\ngoals (>= 0.5 x C loop and >= 100 x naive): estimation {'met' if goal_est else 'NOT met'}, "
          f"calibration {'met' if goal_rls else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
