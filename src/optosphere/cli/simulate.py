"""``optosphere simulate``: a simulated instrument's layout, log and true attitude."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._common import (EXIT_OK, Progress, add_out, add_verbosity, check_outputs_in, floats, load_layout, positive,
                      seed)


#: Longest simulation the command line makes (samples): 100 M rows, ~13 GB of counts.
MAX_SIM_SAMPLES = 100_000_000


def add_parser(sub):
    s = sub.add_parser("simulate", help="simulate an instrument: layout, log and true attitude",
                       description="Write DIR/layout.toml (designed), DIR/log.csv, DIR/truth.csv (true attitude) "
                                   "and DIR/truth-layout.toml (with the true installation errors). "
                                   "Defaults: the paper's Section 4.1 set-up.")
    add_out(s, "DIR", "output folder (created); layout.toml, log.csv, truth.csv, truth-layout.toml go there")
    s.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    s.add_argument("--duration", type=positive, default=100.0, metavar="S", help="length of the run, s (default 100)")
    s.add_argument("--dt", type=positive, default=0.02, metavar="S", help="sample interval, s (default 0.02)")
    s.add_argument("--radius", type=positive, default=100.0, metavar="MM",
                   help="radius of the octant layout, mm (default 100; ignored with --layout)")
    s.add_argument("--noise-mm", type=float, default=None, metavar="SIGMA",
                   help="1-sigma noise per axis per sample, mm (default 0.0009, or the layout's); 0 for none")
    s.add_argument("--misalignment-deg", default=None, metavar="A1,..,AN",
                   help="true misalignment of each sensor about its optical axis, degrees")
    s.add_argument("--scale", default=None, metavar="KX1,KY1,..",
                   help="true per-axis scale factors of each sensor (2 per sensor)")
    s.add_argument("--layout", default=None, metavar="L.toml", help="design your own instrument (default: octant)")
    s.add_argument("--motion", default="paper", choices=["paper", "smooth", "spin"],
                   help="paper: random steps of up to --max-step-deg; smooth: band-limited rates; spin: constant rate")
    s.add_argument("--max-step-deg", type=positive, default=0.573, help="paper motion: largest step, deg (default 0.573)")
    s.add_argument("--rate-dps", type=positive, default=10.0, help="smooth/spin motion: rate, deg/s (default 10)")
    s.add_argument("--rounding", action="store_true",
                   help="report whole counts (the sensor keeps its sub-count remainder)")
    s.add_argument("--gzip", action="store_true", help="write log.csv.gz instead of log.csv")
    s.add_argument("--parquet", action="store_true",
                   help="write log.parquet and truth.parquet (Apache Parquet, the same columns; needs pyarrow)")
    add_verbosity(s)

    s.add_argument(
        "--fault", action="append", default=[], metavar="KIND:SENSOR:START:DURATION[:PARAM]",
        help="inject a sensor fault (repeatable): KIND one of zero, nan, stuck, spike (PARAM counts, 50), "
             "scale (factor, 1.5), saturate (max. speed inch/s, 250), wrap (register bits, 16); SENSOR a name "
             "or names joined by commas; START and DURATION in s. Example: stuck:s3:20:5")
    return s


def run(a) -> int:
    from ..geometry.layout import Layout
    from ..io.attitude import write_attitude
    from ..simulation import simulate

    prog = Progress.from_args(a, stdout_taken=False)
    n_samples = round(a.duration / a.dt)
    if n_samples < 1:
        raise InputError(f"--duration {a.duration:g} s is shorter than one interval --dt {a.dt:g} s")
    if n_samples > MAX_SIM_SAMPLES:
        raise InputError(f"--duration / --dt gives {n_samples:.3g} samples; at most {MAX_SIM_SAMPLES:.0e} "
                         "(simulate in pieces with other seeds)")
    out = Path(a.out)
    log_name = "log.parquet" if a.parquet else ("log.csv.gz" if a.gzip else "log.csv")
    truth_name = "truth.parquet" if a.parquet else "truth.csv"
    check_outputs_in(out, [("layout.toml", "layout"), ("truth-layout.toml", "layout"), (log_name, "log"),
                           (truth_name, "attitude")], inputs=(a.layout,), force=a.force)
    design = load_layout(a.layout) if a.layout else Layout.octant(radius_mm=a.radius)
    n = design.n_sensors
    if a.noise_mm is not None:
        if a.noise_mm < 0 or not np.isfinite(a.noise_mm):
            raise InputError(f"--noise-mm must be >= 0, got {a.noise_mm}")
        if a.noise_mm > 0:
            design = design.with_errors(noise_mm=np.full(n, a.noise_mm))
    mis = scale = None
    if a.misalignment_deg is not None:
        mis = floats(a.misalignment_deg, "--misalignment-deg")
        if len(mis) != n:
            raise InputError(f"--misalignment-deg has {len(mis)} values; the layout has {n} sensors")
    if a.scale is not None:
        sc = floats(a.scale, "--scale")
        if len(sc) != 2 * n:
            raise InputError(f"--scale has {len(sc)} values; give 2 per sensor ({2 * n})")
        scale = np.reshape(sc, (n, 2))
    truth = design.with_errors(misalignment_deg=mis, scale=scale)
    with prog.stage("simulating"):
        sim = simulate(design, truth_layout=truth, duration_s=a.duration, dt_s=a.dt, seed=a.seed,
                       motion_kind=a.motion, max_step_deg=a.max_step_deg, rate_dps=a.rate_dps,
                       noise=a.noise_mm != 0, rounding=True if a.rounding else None, faults=_faults_from_args(a, design))
    with prog.stage(f"writing {out}"):
        # All four files are written into a temporary folder first and moved only when all
        # are whole: a failure leaves DIR as it was, not a log without its truth.
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=".simulate-", dir=out) as tmp:
            t = Path(tmp)
            # sim.layout carries the noise the readings have (with --rounding, rounding's too);
            # the as-built layout is told the same, so either file weighs the readings right.
            sim.layout.to_toml(t / "layout.toml")
            truth.with_errors(noise_mm=sim.layout.noise_mm, rounding=sim.layout.rounding).to_toml(t / "truth-layout.toml")
            sim.log.write_csv(t / log_name)
            write_attitude(t / truth_name, sim.t, sim.quat, sim.euler_deg)
            for name in ("layout.toml", "truth-layout.toml", log_name, truth_name):
                os.replace(t / name, out / name)
    prog.say(f"{len(sim.t)} samples of {n} sensors -> {out}/")
    return EXIT_OK


def _faults_from_args(a, layout) -> tuple:
    from ..simulation.faults import parse_fault

    faults = tuple(parse_fault(text) for text in getattr(a, "fault", []) or [])
    for f in faults:
        f.sensor_indices(layout.names)  # unknown sensor names: a clear error before simulating
    return faults
