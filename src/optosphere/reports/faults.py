"""Sensor faults side by side: fault-free, faulted, faulted with monitoring (``optosphere faults``).

Every fault kind of :mod:`optosphere.simulation.faults` on the paper's set-up (octant layout, r = 100 mm,
σ = 0.0009 mm, 20 ms for 100 s, the paper's random motion), with one faulty sensor and with
two at once, estimated with and without :mod:`optosphere.estimation.monitor`.

**Metric.**  For a run, the largest |error| of the three Euler angles over the 100 s, in
degrees (the paper's Fig. 5 quantity); a scenario's *ratio* is that of the faulted run over
the fault-free run with the same seed (the same motion and noise), so a ratio of 1 means
the fault cost nothing.  The goal is a ratio of at most 2 with monitoring.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import beta

from ..estimation import FLAG_ALARM, MonitorConfig, estimate
from ..geometry.layout import Layout
from ..io._csv import atomic_write_text
from ..simulation import Fault, simulate
from .figures import _pyplot, save_png
from .reproduce import Section, euler_error_deg

__all__ = ["Scenario", "SCENARIOS", "fault_section", "fault_report", "run_scenario", "false_alarm_rate"]


@dataclass(frozen=True)
class Scenario:
    """A named set of faults, optionally on a motion other than the paper's."""

    name: str
    faults: tuple
    motion_kind: str = "paper"
    rate_dps: float = 10.0
    note: str = ""
    dt_s: float = 0.02
    duration_s: float = 100.0


def _spikes(sensor: str, amplitude: float) -> tuple:
    # Ten single-sample spikes, one every 10 s.
    return tuple(Fault("spike", sensor, 10.0 * k + 5.0, 0.02, amplitude) for k in range(10))


SCENARIOS = (
    Scenario("zero", (Fault("zero", "s3", 20, 60),), note="lost tracking, reports 0"),
    Scenario("nan", (Fault("nan", "s3", 20, 60),), note="no reading (needs no detection)"),
    Scenario("stuck", (Fault("stuck", "s3", 20, 60),), note="repeats its last value"),
    Scenario("spike", _spikes("s3", 50.0), note="10 one-sample spikes of 50 counts"),
    Scenario("scale", (Fault("scale", "s3", 20, 60, 1.2),), note="scale jumps to 1.2"),
    Scenario("saturate", (Fault("saturate", "s3", 20, 60, 1.0),),
             note="clips at 1 inch/s (the PMW3360's 250 never clips here)"),
    Scenario("wrap", (Fault("wrap", "s3", 20, 60, 8),),
             note="8-bit register (16 bits never wrap here)"),
    Scenario("stuck+scale", (Fault("stuck", "s2", 20, 60), Fault("scale", "s6", 20, 60, 1.2)),
             note="two at once"),
    Scenario("zero+wrap", (Fault("zero", "s1", 20, 60), Fault("wrap", "s5", 20, 60, 8)), note="two at once"),
    Scenario("spike+stuck", _spikes("s4", 50.0) + (Fault("stuck", "s7", 20, 60),), note="two at once"),
    Scenario("zero, slow spin", (Fault("zero", "s3", 20, 60),), motion_kind="spin", rate_dps=0.1,
             note="0.1 deg/s spin: readings of 1.4 counts at most, for the window test"),
    # The real limits, where they are reached: a register read too rarely, a motor spinning fast.
    Scenario("wrap16, 1 s reads", (Fault("wrap", "s3", 20, 30, 16),), motion_kind="spin", rate_dps=70.0,
             dt_s=1.0, duration_s=60.0, note="16-bit register read once a second during a 70 deg/s turn"),
    Scenario("saturate 250 ips", (Fault("saturate", "s3", 2, 3, 250.0),), motion_kind="spin", rate_dps=6000.0,
             dt_s=0.001, duration_s=6.0, note="PMW3360's 250 inch/s during a 6000 deg/s spin at 1 kHz"),
)


def _max_err(track, sim) -> tuple[float, np.ndarray]:
    e = np.abs(euler_error_deg(track.euler_deg, sim.euler_deg)).max(axis=1)
    return float(np.nanmax(e)), e


def _delays(sim, track) -> list[int | None]:
    """Samples from each fault's first effect to the exclusion of its sensor (None: never)."""
    out = []
    for f in sim.faults:
        if f.kind == "nan":
            continue
        rows = f.rows(sim.t)
        for j in f.sensor_indices(sim.layout.names):
            hit = np.flatnonzero(rows & sim.fault_hit[:, j])
            if not len(hit):
                continue
            r0 = hit[0]
            stop = np.flatnonzero(rows)[-1] + 1
            ex = (track.excluded[r0:stop] >> j) & 1
            out.append(int(np.argmax(ex)) if ex.any() else None)
    return out


def run_scenario(sc: Scenario, seed: int, layout: Layout | None = None, config=None) -> dict:
    """One scenario and seed: max |Euler error| (deg) fault-free, faulted without and with monitoring.

    Returns a dict with ``free``, ``off``, ``on`` (deg), their error series (n,), ``delays``
    (samples, None = missed), ``t`` and the faulted simulation ``sim`` and monitored ``track``.
    ``config`` (a :class:`~optosphere.estimation.monitor.MonitorConfig`) replaces the default monitor.
    """
    layout = Layout.octant() if layout is None else layout
    kw = dict(seed=seed, motion_kind=sc.motion_kind, rate_dps=sc.rate_dps, dt_s=sc.dt_s, duration_s=sc.duration_s)
    sim0 = simulate(layout, **kw)
    sim = simulate(layout, faults=sc.faults, **kw)
    free, e_free = _max_err(estimate(sim0.log, layout, uncertainty=False), sim0)
    off, e_off = _max_err(estimate(sim.log, layout, uncertainty=False, monitor=False), sim)
    track = estimate(sim.log, layout, uncertainty=False, monitor=True if config is None else config)
    on, e_on = _max_err(track, sim)
    return dict(free=free, off=off, on=on, e_free=e_free, e_off=e_off, e_on=e_on, t=sim.t,
                delays=_delays(sim, track), sim=sim, track=track)


def false_alarm_rate(seeds: int = 100, first_seed: int = 100_000, layout: Layout | None = None) -> dict:
    """Alarms in fault-free runs of the paper's set-up: count, rows, rate, 95 % upper bound."""
    layout = Layout.octant() if layout is None else layout
    alarms = rows = 0
    for k in range(seeds):
        sim = simulate(layout, seed=first_seed + k)
        tr = estimate(sim.log, layout, uncertainty=False)
        alarms += int(np.count_nonzero(tr.flags & FLAG_ALARM))
        rows += len(tr)
    upper = float(beta.ppf(0.95, alarms + 1, rows - alarms))  # Clopper-Pearson, one-sided
    return dict(alarms=alarms, rows=rows, rate=alarms / rows, upper95=upper)


def _fmt_delay(d: list) -> str:
    if not d:
        return "—"
    caught = [x for x in d if x is not None]
    s = f"{int(np.median(caught))} / {max(caught)}" if caught else "never"
    missed = len(d) - len(caught)
    return s + (f" ({missed} of {len(d)} missed)" if missed else "")


def _plot_errors(results: list[tuple[Scenario, dict]], seed: int):
    plt = _pyplot()
    k = len(results)
    cols = 2
    rws = (k + 1) // 2
    fig, axes = plt.subplots(rws, cols, figsize=(11, 2.1 * rws), sharex=True)
    axes = np.atleast_1d(axes).ravel()
    for ax, (sc, r) in zip(axes, results):
        floor = 1e-4
        ax.semilogy(r["t"], np.maximum(r["e_off"], floor), color="C3", lw=0.9, label="faulted, no monitoring")
        ax.semilogy(r["t"], np.maximum(r["e_on"], floor), color="C0", lw=0.9, label="faulted, monitoring")
        ax.semilogy(r["t"], np.maximum(r["e_free"], floor), color="0.3", lw=0.8, ls="--", label="fault-free")
        for f in sc.faults:
            ax.axvspan(f.start_s, f.end_s, color="C1", alpha=0.12 if f.duration_s > 0.1 else 0.5, lw=0)
        ax.set_title(f"{sc.name}: {sc.note}", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.set_ylim(floor, None)
    for ax in axes[k:]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7, loc="upper left")
    for ax in axes[::cols]:
        ax.set_ylabel("max |Euler err| [deg]", fontsize=8)
    for ax in axes[max(0, k - cols):k]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"Attitude error with sensor faults (octant, paper's set-up, seed {seed}; shaded: fault active)",
                 fontsize=10)
    fig.tight_layout()
    return fig


def _plot_ratios(names, off, on):
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 4))
    x = np.arange(len(names))
    for dx, data, color, label in ((-0.2, off, "C3", "no monitoring"), (0.2, on, "C0", "monitoring")):
        med = np.array([np.median(d) for d in data])
        lo = np.array([np.min(d) for d in data])
        hi = np.array([np.max(d) for d in data])
        ax.bar(x + dx, med, width=0.38, color=color, alpha=0.8, label=f"{label} (median; bar: min-max over seeds)")
        ax.errorbar(x + dx, med, yerr=[med - lo, hi - med], fmt="none", ecolor="k", lw=0.8, capsize=2)
    ax.axhline(2.0, color="k", ls="--", lw=0.8, label="goal: 2x the fault-free error")
    ax.axhline(1.0, color="0.5", lw=0.6)
    ax.set_yscale("log")
    ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("max |Euler error| / fault-free")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, axis="y", which="both")
    fig.tight_layout()
    return fig


def fault_section(out: Path, seed: int = 0, *, seeds: int = 10, fa_seeds: int = 100) -> Section:
    """Run every scenario of :data:`SCENARIOS` on ``seeds`` seeds; table, figures, metrics.

    Parameters
    ----------
    out : folder for ``faults_error.png``, ``faults_ratio.png`` and ``faults.csv``
    seed : the seed shown in the error figure (and the first of the statistics' seeds)
    seeds : seeds per scenario for the ratios and delays
    fa_seeds : fault-free 100 s runs for the false-alarm rate
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    layout = Layout.octant()
    shown, rows, ratios_on, ratios_off = [], [], [], []
    for sc in SCENARIOS:
        on, off, delays, free = [], [], [], []
        for k in range(seeds):
            r = run_scenario(sc, seed + k, layout)
            if k == 0:
                shown.append((sc, r))
            on.append(r["on"] / r["free"])
            off.append(r["off"] / r["free"])
            free.append(r["free"])
            delays += r["delays"]
        ratios_on.append(on)
        ratios_off.append(off)
        rows.append(dict(scenario=sc.name, note=sc.note, free=float(np.median(free)),
                         off_med=float(np.median(off)), off_max=float(np.max(off)),
                         on_med=float(np.median(on)), on_max=float(np.max(on)), delays=delays))
    fa = false_alarm_rate(fa_seeds, layout=layout)
    # What the window test buys: the slow-spin scenario with per-sample tests only.
    slow = next(sc for sc in SCENARIOS if sc.name == "zero, slow spin")  # the window test's case
    no_window = [run_scenario(slow, seed + k, layout, MonitorConfig(window=0)) for k in range(seeds)]
    nw = [r["on"] / r["free"] for r in no_window]

    save_png(_plot_errors(shown, seed), out / "faults_error.png")
    save_png(_plot_ratios([r["scenario"] for r in rows], ratios_off, ratios_on), out / "faults_ratio.png")
    caught = [[d for d in r["delays"] if d is not None] for r in rows]
    header = ("scenario,fault_free_max_deg_median,ratio_no_monitor_median,ratio_no_monitor_max,"
              "ratio_monitor_median,ratio_monitor_max,delay_median_samples,delay_max_samples,missed")
    body = [
        f"{r['scenario']},{r['free']:.6f},{r['off_med']:.4g},{r['off_max']:.4g},{r['on_med']:.4g},{r['on_max']:.4g},"
        + (f"{np.median(c):.0f},{max(c):.0f}" if c else ",") + f",{len(r['delays']) - len(c)}"
        for r, c in zip(rows, caught)
    ]
    atomic_write_text(out / "faults.csv", "\n".join([header] + body) + "\n")

    worst_on = max(r["on_max"] for r in rows)
    head = ("scenario", "fault", "ratio, no monitoring (median / max)", "ratio, monitoring (median / max)",
            "delay, samples (median / max)")
    table = [(r["scenario"], r["note"], f"{r['off_med']:.3g} / {r['off_max']:.3g}",
              f"{r['on_med']:.2f} / {r['on_max']:.2f}", _fmt_delay(r["delays"])) for r in rows]
    fa_line = (f"false alarms in {fa['rows']} fault-free samples ({fa_seeds} runs of 100 s): {fa['alarms']}, "
               f"rate {fa['rate']:.2e} per sample (95 % upper bound {fa['upper95']:.2e}; goal <= 1e-3)")
    widths = [max(len(h), *(len(t[i]) for t in table)) for i, h in enumerate(head)]
    console = "\n".join(
        [f"Sensor faults (octant, paper's set-up, seeds {seed}..{seed + seeds - 1}); ratio = max |Euler error| "
         "over 100 s / fault-free run of the same seed",
         "  " + "  ".join(h.ljust(w) for h, w in zip(head, widths))]
        + ["  " + "  ".join(c.ljust(w) for c, w in zip(t, widths)) for t in table]
        + [f"  worst ratio with monitoring: {worst_on:.2f} (goal <= 2)", "  " + fa_line,
           f"  '{slow.name}' without the window test: ratio {np.median(nw):.3g} / {np.max(nw):.3g}"]
    )
    md = "\n".join(
        ["## Sensor faults: detection, exclusion, re-admission", "",
         "Octant layout, r = 100 mm, 10000 CPI, σ = 0.0009 mm, 20 ms for 100 s, the paper's random motion "
         "(unless noted). Faults last from 20 s to 80 s (spikes: one sample every 10 s). *Ratio*: the largest "
         "|error| of the three Euler angles over the run, divided by that of the fault-free run with the same "
         f"seed; median and maximum over {seeds} seeds. *Delay*: samples from a fault's first effect on a "
         "reading to the exclusion of that sensor (0 = the same sample).", "",
         "| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
        + ["| " + " | ".join(t) + " |" for t in table]
        + ["", f"Worst ratio with monitoring: **{worst_on:.2f}** (goal ≤ 2). {fa_line[0].upper() + fa_line[1:]}.", "",
           "Monitoring (module `optosphere.estimation.monitor`): a chi-square test of every sample's weighted residuals "
           "(2k − 3 degrees of freedom for k sensors, threshold at a false-alarm probability of 1e-4), the same "
           "test on the sums of the last 50 samples (persistent errors too small for one sample), leave-one-out "
           "isolation, exclusion for at least 50 samples after the last evidence and re-admission after 25 "
           "consecutive consistent ones. Without the window test (`MonitorConfig(window=0)`) the "
           f"'{slow.name}' scenario's ratio is {np.median(nw):.3g} (median) / {np.max(nw):.3g} (max): a sensor that "
           "reads zero while the true reading is about one count passes every single-sample test, but over a "
           "slow steady turn its missing counts add up.", "",
           "![errors](faults_error.png)", "", "![ratios](faults_ratio.png)", ""]
    )
    metrics = dict(rows=rows, false_alarms=fa, worst_ratio_monitor=worst_on, slow_no_window=nw,
                   ratios_monitor=ratios_on, ratios_no_monitor=ratios_off)
    return Section("faults", console, md, ["faults_error.png", "faults_ratio.png"], metrics)


def fault_report(out_dir: str | Path = "faults-out", *, seed: int = 0, seeds: int = 10, echo=print) -> Section:
    """Run :func:`fault_section`, write ``faults.md`` beside its figures, print its table."""
    out = Path(out_dir)
    t0 = time.perf_counter()
    sec = fault_section(out, seed, seeds=seeds)
    sec.metrics["seconds"] = time.perf_counter() - t0
    atomic_write_text(out / "faults.md", "# optosphere: sensor faults\n\n"
                      f"Produced by `optosphere faults --seed {seed} --seeds {seeds}`; every number is computed on "
                      "this machine.\n\n" + sec.markdown)
    if echo:
        echo(sec.console)
        echo(f"wrote {out / 'faults.md'}, {out / 'faults.csv'} and "
             + ", ".join(str(out / f) for f in sec.figures) + f" ({sec.metrics['seconds']:.0f} s)")
    return sec
