"""Residual drift under coning against cone frequency: the table and figure of docs/motion.md.

    python benchmarks/bench_coning.py [--out docs] [--duration 60] [--quick]

For each sample interval (20 ms, the paper's, and 1 ms) and cone frequencies from 0.1 Hz to
0.9 of the Nyquist frequency (1 deg half-angle, octant layout, the paper's noise), the
attitude error after the run: noise-free with the paper's fixed-axis model (uncompensated)
and with the coning-corrected continuous model, and the noise floor (the estimator's
1-sigma; and the realised error of the same noise on a shell at rest).  Prints Markdown
tables (also issue 9's cases) and writes ``motion.png``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from optosphere.reports.motion import ISSUE_CASES, cone_error, drift_figure, drift_table


def _row(c) -> str:
    ratio = c.fixed_axis_deg / c.continuous_deg if c.continuous_deg > 0 else np.inf
    return (f"| {1e3 * c.dt_s:g} ms | {c.freq_hz:.3g} Hz | {c.half_angle_deg:g}° | {c.x_rad:.3g} | "
            f"{c.fixed_axis_deg:.3g}° | {c.continuous_deg:.2g}° | {ratio:,.0f}× | {c.noise_floor_deg:.3g}° | "
            f"{c.noisy_continuous_deg:.3g}° / {c.noisy_static_deg:.3g}° |")


HEAD = ("| interval | cone | half-angle | x = 2πf·dt (rad) | uncompensated (fixed-axis) | coning-corrected | "
        "gain | noise floor (1σ) | with noise: cone / at rest |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="docs", help="folder for motion.png (default docs)")
    p.add_argument("--duration", type=float, default=60.0, help="length of each run, s (default 60)")
    p.add_argument("--quick", action="store_true", help="6 frequencies per interval instead of 12")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    print(f"Issue 9's cases ({a.duration:g} s, noise-free columns are the method's error alone):\n")
    print(HEAD)
    for dt, f, ang in ISSUE_CASES:
        print(_row(cone_error(dt, f, ang, duration_s=a.duration)))
    cases = []
    for dt in (0.02, 0.001):
        nyq = 0.5 / dt
        freqs = np.geomspace(0.1, 0.9 * nyq, 6 if a.quick else 12)
        cases += drift_table(dts_s=(dt,), x_rad=2 * np.pi * freqs * dt, half_angle_deg=1.0, duration_s=a.duration)
    print(f"\nAgainst cone frequency, 1° half-angle, {a.duration:g} s:\n")
    print(HEAD)
    for c in cases:
        print(_row(c))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    drift_figure(cases, out / "motion.png")
    print(f"\nwrote {out / 'motion.png'} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
