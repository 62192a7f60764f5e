"""The ``optosphere`` command (SPEC §4).

Exit status 0 on success, 2 for bad input or usage (one line on stderr naming the file and
the row or field at fault), 1 for an internal error.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from . import __version__
from .errors import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse prints usage + exits 2; we want one line, same status
        raise _UsageError(f"{self.prog}: {message} (see --help)")


class Progress:
    """Stage messages on stderr for long runs: what is being done, how far, how long it took."""

    def __init__(self, quiet: bool = False, stream=None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def say(self, msg: str) -> None:
        if not self.quiet:
            print(msg, file=self.stream, flush=True)

    @contextmanager
    def stage(self, what: str):
        t0 = time.perf_counter()
        if not self.quiet and self.tty:
            print(f"{what} ...", end="\r", file=self.stream, flush=True)
        yield
        self.say(f"{what}: {time.perf_counter() - t0:.2f} s")

    def rows(self, what: str):
        """A callback(done, total) that shows percentages on a terminal."""
        def cb(done, total):
            if not self.quiet and self.tty and total:
                print(f"{what} ... {100 * done / total:5.1f} %", end="\r", file=self.stream, flush=True)
        return cb


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise InputError(f"{what} must be comma-separated numbers, got {text!r}") from None


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text}")
    return v


def _count(text: str) -> int:
    v = _seed(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return v


def _check_output(path, what: str = "--out") -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what} {p} is a folder; give a file name", path=p)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the folder for {what}: {exc.strerror}", path=parent) from None
    if not os.access(parent, os.W_OK):
        raise InputError(f"cannot write into the folder of {what}", path=parent)


#: Longest simulation the command line makes (samples): 100 M rows, ~13 GB of counts.
MAX_SIM_SAMPLES = 100_000_000


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="optosphere", description=(
        "Attitude of a sphere's shell from optical displacement sensors, and the sensors' calibration. "
        "Conventions and file formats: SPEC.md."))
    p.add_argument("--version", action="version", version=f"optosphere {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("simulate", help="simulate an instrument: layout, log and true attitude",
                       description="Write DIR/layout.toml (designed), DIR/log.csv, DIR/truth.csv (true attitude) "
                                   "and DIR/truth-layout.toml (with the true installation errors). "
                                   "Defaults: the paper's Section 4.1 set-up.")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    s.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    s.add_argument("--duration", type=_positive, default=100.0, metavar="S", help="length of the run, s (default 100)")
    s.add_argument("--dt", type=_positive, default=0.02, metavar="S", help="sample interval, s (default 0.02)")
    s.add_argument("--radius", type=_positive, default=100.0, metavar="MM",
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
    s.add_argument("--max-step-deg", type=_positive, default=0.573, help="paper motion: largest step, deg (default 0.573)")
    s.add_argument("--rate-dps", type=_positive, default=10.0, help="smooth/spin motion: rate, deg/s (default 10)")
    s.add_argument("--rounding", action="store_true",
                   help="report whole counts (the sensor keeps its sub-count remainder)")
    s.add_argument("--gzip", action="store_true", help="write log.csv.gz instead of log.csv")
    s.add_argument("--quiet", action="store_true", help="no progress messages")
    s.set_defaults(func=cmd_simulate)

    e = sub.add_parser("estimate", help="attitude of the shell for every log row",
                       description="Read LOG (CSV or CSV.gz, SPEC §3) with the layout, write the attitude CSV: "
                                   "t, quaternion, Euler Z-Y-X, their 1-sigma, sensors used and flags.")
    e.add_argument("log", metavar="LOG")
    e.add_argument("--layout", required=True, metavar="L.toml")
    e.add_argument("--out", required=True, metavar="ATT.csv", help="attitude CSV (.gz compresses)")
    e.add_argument("--no-uncertainty", action="store_true", help="skip the 1-sigma columns (faster)")
    e.add_argument("--quiet", action="store_true", help="no progress messages")
    e.set_defaults(func=cmd_estimate)

    _add_calibrate_parser(sub)

    r = sub.add_parser("reproduce", help="re-run the paper's Section 4 and compare",
                       description="Re-run the paper's Section 4 with no input files: print its numbers beside "
                                   "ours, write figures and report.md to DIR.")
    r.add_argument("--out", default="reproduce-out", metavar="DIR", help="output folder (default ./reproduce-out)")
    r.add_argument("--seed", type=_seed, default=0, help="seed of the run shown in the figures (default 0)")
    r.set_defaults(func=cmd_reproduce)
    _add_fault_commands(sub, s, e)
    return p


# ---------------------------------------------------------------------- commands


def _load_layout(path):
    from .layout import Layout

    return Layout.from_toml(path)


def cmd_simulate(a) -> int:
    from .files import write_attitude
    from .layout import Layout
    from .simulation import simulate

    prog = Progress(a.quiet)
    n_samples = round(a.duration / a.dt)
    if n_samples < 1:
        raise InputError(f"--duration {a.duration:g} s is shorter than one interval --dt {a.dt:g} s")
    if n_samples > MAX_SIM_SAMPLES:
        raise InputError(f"--duration / --dt gives {n_samples:.3g} samples; at most {MAX_SIM_SAMPLES:.0e} "
                         "(simulate in pieces with other seeds)")
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise InputError("--out must be a folder; this is a file", path=out)
    design = _load_layout(a.layout) if a.layout else Layout.octant(radius_mm=a.radius)
    n = design.n_sensors
    if a.noise_mm is not None:
        if a.noise_mm < 0 or not np.isfinite(a.noise_mm):
            raise InputError(f"--noise-mm must be >= 0, got {a.noise_mm}")
        if a.noise_mm > 0:
            design = design.with_errors(noise_mm=np.full(n, a.noise_mm))
    mis = scale = None
    if a.misalignment_deg is not None:
        mis = _floats(a.misalignment_deg, "--misalignment-deg")
        if len(mis) != n:
            raise InputError(f"--misalignment-deg has {len(mis)} values; the layout has {n} sensors")
    if a.scale is not None:
        sc = _floats(a.scale, "--scale")
        if len(sc) != 2 * n:
            raise InputError(f"--scale has {len(sc)} values; give 2 per sensor ({2 * n})")
        scale = np.reshape(sc, (n, 2))
    truth = design.with_errors(misalignment_deg=mis, scale=scale)
    with prog.stage("simulating"):
        sim = simulate(design, truth_layout=truth, duration_s=a.duration, dt_s=a.dt, seed=a.seed,
                       motion_kind=a.motion, max_step_deg=a.max_step_deg, rate_dps=a.rate_dps,
                       noise=a.noise_mm != 0, rounding=a.rounding, faults=_faults_from_args(a, design))
    with prog.stage(f"writing {out}"):
        # All four files are written into a temporary folder first and moved only when all
        # are whole: a failure leaves DIR as it was, not a log without its truth.
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=".simulate-", dir=out) as tmp:
            t = Path(tmp)
            log_name = "log.csv.gz" if a.gzip else "log.csv"
            # sim.layout carries the noise the readings have (with --rounding, rounding's too);
            # the as-built layout is told the same, so either file weighs the readings right.
            sim.layout.to_toml(t / "layout.toml")
            truth.with_errors(noise_mm=sim.layout.noise_mm).to_toml(t / "truth-layout.toml")
            sim.log.write_csv(t / log_name)
            write_attitude(t / "truth.csv", sim.t, sim.quat, sim.euler_deg)
            for name in ("layout.toml", "truth-layout.toml", log_name, "truth.csv"):
                os.replace(t / name, out / name)
    prog.say(f"{len(sim.t)} samples of {n} sensors -> {out}/")
    return EXIT_OK


def cmd_estimate(a) -> int:
    from .estimation import estimate
    from .files import read_log

    prog = Progress(a.quiet)
    _check_output(a.out)
    layout = _load_layout(a.layout)
    with prog.stage(f"reading {a.log}"):
        log = read_log(a.log, layout)
    silent = [s for s, v in zip(layout.names, log.valid.any(axis=0)) if not v]
    if silent:
        warnings.warn(f"{a.log}: sensor(s) {', '.join(silent)} gave no reading in any row; "
                      "the attitude comes from the others")
    with prog.stage(f"estimating {len(log)} rows"):
        track = estimate(log, layout, uncertainty=not a.no_uncertainty, monitor=_monitor_from_args(a))
    with prog.stage(f"writing {a.out}"):
        track.write_csv(a.out, progress=prog.rows(f"writing {a.out}"))
    unsolved = int(track.gaps[-1])
    msg = f"{len(track)} rows -> {a.out}"
    if track.sigma_deg is not None:
        msg += f"; final 1-sigma {track.sigma_deg[-1]:.4g} deg"
    if unsolved:
        msg += f"; {unsolved} row(s) could not be solved (too few sensors with a reading; flags = 1)"
    msg += _monitor_summary(track, layout)
    prog.say(msg)
    return EXIT_OK


# ---------------------------------------------------------------------- calibrate (issue 3)


def _add_calibrate_parser(sub) -> None:
    c = sub.add_parser("calibrate", help="identify the sensors' installation errors",
                       description="Identify each sensor's misalignment about its optical axis (and, with "
                                   "--model full, its per-axis scale) from LOG, with a reference attitude "
                                   "(the paper's weighted RLS) or from the sensors' redundancy alone; write "
                                   "the layout with them filled in.")
    c.add_argument("log", metavar="LOG")
    c.add_argument("--layout", required=True, metavar="L.toml", help="the designed layout (starting values)")
    c.add_argument("--reference", default=None, metavar="REF.csv",
                   help="reference attitude (t,qw,qx,qy,qz; SPEC §3); without it: self-calibration")
    c.add_argument("--out", required=True, metavar="CAL.toml", help="calibrated layout")
    c.add_argument("--report", default=None, metavar="DIR",
                   help="write DIR/history.csv, DIR/summary.csv and a Fig.-6-like DIR/fig6-<sensor>.png per sensor")
    c.add_argument("--model", default="misalignment", choices=["misalignment", "full"],
                   help="misalignment: theta only (the paper's); full: theta, kx, ky (default misalignment)")
    c.add_argument("--forgetting", type=_positive, default=1.0, metavar="LAMBDA",
                   help="RLS forgetting factor in (0, 1] for a drifting mount (with --reference; default 1)")
    c.add_argument("--quiet", action="store_true", help="no progress messages")
    c.set_defaults(func=cmd_calibrate)


def cmd_calibrate(a) -> int:
    from .calibration import calibrate_report
    from .figures import plot_identification, save_png
    from .files import read_log

    prog = Progress(a.quiet)
    if not a.forgetting <= 1.0:
        raise InputError(f"--forgetting must be in (0, 1], got {a.forgetting:g}")
    if a.forgetting != 1.0 and a.reference is None:
        raise InputError("--forgetting needs --reference (it applies to the recursive method)")
    _check_output(a.out)
    layout = _load_layout(a.layout)
    with prog.stage(f"reading {a.log}"):
        log = read_log(a.log, layout)
    how = "with the reference" if a.reference else "from the sensors' redundancy"
    with prog.stage(f"calibrating {len(log)} rows {how} ({a.model} model)"):
        res = calibrate_report(log, layout, a.reference, model=a.model, forgetting=a.forgetting,
                               self_history=200 if a.report else 0)
    if not res.identified.any():
        raise InputError(f"{a.log}: the log determines none of the installation errors (1σ of the angles "
                         f"{res.sigma_misalignment_deg.min():.2g} deg or worse): it needs turns of the shell "
                         "about several axes; nothing was written")
    res.layout.to_toml(a.out)
    if a.report:
        out = Path(a.report)
        with prog.stage(f"writing the report to {out}"):
            res.write_history_csv(out / "history.csv")
            res.write_summary_csv(out / "summary.csv")
            h = res.history
            for i, s in enumerate(res.names):
                fig = plot_identification(
                    h.t, h.misalignment_deg[:, i], h.sigma_misalignment_deg[:, i], name=s,
                    final_deg=float(res.misalignment_deg[i]), start_deg=float(layout.misalignment_deg[i]),
                    settle_s=None if res.settle_time_s is None else float(res.settle_time_s[i]),
                    band_deg=None if res.settle_band_deg is None else float(res.settle_band_deg[i]),
                    title=f"Misalignment of sensor {s} ({how}, {a.model} model)")
                save_png(fig, out / f"fig6-{s}.png")
    prog.say(res.table())
    for msg in res.unobservable:
        prog.say(f"not identifiable: {msg}")
    for msg in res.warnings:
        prog.say(f"warning: {msg}")
    k, n = int(res.identified.sum()), res.layout.n_sensors
    prog.say(f"{n} sensors calibrated -> {a.out}" if k == n else
             f"{k} of {n} sensors calibrated, the others kept at the layout's values -> {a.out}")
    return EXIT_OK


def cmd_reproduce(a) -> int:
    from .reproduce import reproduce

    reproduce(a.out, seed=a.seed)
    return EXIT_OK


# ---------------------------------------------------------------------- faults and monitoring (issue 5)
# Self-contained: the options of `simulate --fault`, `estimate --no-monitor/--min-squal`
# and the `faults` command.


def _add_fault_commands(sub, simulate_parser, estimate_parser) -> None:
    simulate_parser.add_argument(
        "--fault", action="append", default=[], metavar="KIND:SENSOR:START:DURATION[:PARAM]",
        help="inject a sensor fault (repeatable): KIND one of zero, nan, stuck, spike (PARAM counts, 50), "
             "scale (factor, 1.5), saturate (max. speed inch/s, 250), wrap (register bits, 16); SENSOR a name "
             "or names joined by commas; START and DURATION in s. Example: stuck:s3:20:5")
    estimate_parser.add_argument("--no-monitor", action="store_true",
                                 help="use every sensor with a reading (no fault detection or exclusion)")
    estimate_parser.add_argument("--min-squal", type=float, default=None, metavar="Q",
                                 help="readings with surface quality below Q count as no reading")
    estimate_parser.add_argument("--p-false-alarm", type=float, default=None, metavar="P",
                                 help="false-alarm probability per sample of the residual test (default 1e-4)")
    f = sub.add_parser("faults", help="fault-free vs faulted vs faulted with monitoring, side by side",
                       description="Simulate every fault kind (one sensor, and two at once) on the paper's set-up, "
                                   "estimate with and without monitoring, write DIR/faults.md, DIR/faults.csv and "
                                   "figures.")
    f.add_argument("--out", default="faults-out", metavar="DIR", help="output folder (default ./faults-out)")
    f.add_argument("--seed", type=_seed, default=0, help="seed of the runs shown in the figures (default 0)")
    f.add_argument("--seeds", type=_count, default=10, metavar="K", help="seeds per scenario for the statistics (default 10)")
    f.set_defaults(func=cmd_faults)


def _faults_from_args(a, layout) -> tuple:
    from .faults import parse_fault

    faults = tuple(parse_fault(text) for text in getattr(a, "fault", []) or [])
    for f in faults:
        f.sensor_indices(layout.names)  # unknown sensor names: a clear error before simulating
    return faults


def _monitor_from_args(a):
    from .monitor import MonitorConfig

    if getattr(a, "no_monitor", False):
        return False
    kw = {}
    if getattr(a, "min_squal", None) is not None:
        kw["min_squal"] = a.min_squal
    if getattr(a, "p_false_alarm", None) is not None:
        kw["p_false_alarm"] = a.p_false_alarm
    return MonitorConfig(**kw) if kw else True


def _monitor_summary(track, layout) -> str:
    from .monitor import FLAG_ALARM, FLAG_UNRESOLVED

    if track.excluded is None:
        return ""
    alarms = int(np.count_nonzero(track.flags & FLAG_ALARM))
    if not alarms and not track.excluded.any():
        return "; no sensor fault detected"
    hit = [name for i, name in enumerate(layout.names) if np.any((track.excluded >> i) & 1)]
    msg = f"; {alarms} alarm(s), excluded at times: {', '.join(hit) or 'none'}"
    unresolved = int(np.count_nonzero(track.flags & FLAG_UNRESOLVED))
    if unresolved:
        msg += f"; {unresolved} row(s) still inconsistent after exclusion (flags & 4)"
    return msg


def cmd_faults(a) -> int:
    from .fault_report import fault_report

    fault_report(a.out, seed=a.seed, seeds=a.seeds)
    return EXIT_OK


# ---------------------------------------------------------------------- entry point


def main(argv=None) -> int:
    parser = build_parser()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            try:
                a = parser.parse_args(argv)
            except _UsageError as exc:
                print(str(exc), file=sys.stderr)
                return EXIT_INPUT
            if a.command is None:
                parser.print_help(sys.stderr)
                return EXIT_INPUT
            status = a.func(a)
        except InputError as exc:
            status = EXIT_INPUT
            print(f"optosphere {a.command}: error: {exc}", file=sys.stderr)
        except OSError as exc:  # cannot create or write an output: the user's to fix
            status = EXIT_INPUT
            where = f"{exc.filename}: " if exc.filename else ""
            print(f"optosphere {a.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        except KeyboardInterrupt:
            print("optosphere: interrupted; nothing was half-written", file=sys.stderr)
            status = 130
        except SystemExit:
            raise
        except Exception as exc:  # noqa: BLE001 -- the contract says exit 1, with a hint
            if os.environ.get("OPTOSPHERE_DEBUG"):
                raise
            print(f"optosphere: internal error: {type(exc).__name__}: {exc} "
                  "(please report it; set OPTOSPHERE_DEBUG=1 for the traceback)", file=sys.stderr)
            status = EXIT_INTERNAL
        finally:
            for w in caught:
                print(f"optosphere: warning: {w.message}", file=sys.stderr)
    return status


def entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entry()
