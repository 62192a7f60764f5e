"""Re-run the paper's Section 4 with no input files (``optosphere reproduce``).

Each section is a function that runs its experiment, writes its figures into the output
folder and returns a :class:`Section` (console text and Markdown), so ``report.md`` is
the sections in order.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..estimation import estimate
from ..geometry.layout import Layout
from ..io._csv import atomic_write_text
from ..simulation import simulate
from .figures import plot_attitude, plot_attitude_error, save_png

__all__ = ["Section", "section_41", "section_42", "reproduce", "euler_error_deg", "PAPER_ATTITUDE_BOUND_DEG"]

#: Paper, Section 4.1 / Fig. 5: "the errors of the roll angle, yaw angle and pitch angle are
#: not more than 0.04°".
PAPER_ATTITUDE_BOUND_DEG = 0.04
#: The paper's model of the increments (fixed axis within each step), used throughout.
MOTION_MODEL = "fixed-axis"


@dataclass
class Section:
    title: str
    console: str
    markdown: str
    figures: list[str] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)


def euler_error_deg(estimate_deg: np.ndarray, truth_deg: np.ndarray) -> np.ndarray:
    """Difference of Euler angles wrapped into (-180, 180], degrees."""
    return (np.asarray(estimate_deg) - truth_deg + 180.0) % 360.0 - 180.0


def section_41(out: Path, *, seed: int = 0, monte_carlo: int = 100) -> Section:
    """Section 4.1: attitude from the octant layout, Fig. 4 and Fig. 5, and their statistics."""
    layout = Layout.octant(radius_mm=100.0)
    sim = simulate(layout, seed=seed)
    # The paper's motion turns about a fixed axis within each step: its model of the
    # increments (docs/motion.md), not the coning-corrected default for physical motion.
    track = estimate(sim.log, layout, motion_model=MOTION_MODEL)
    err = euler_error_deg(track.euler_deg, sim.euler_deg)
    max_err = np.abs(err).max(axis=0)
    save_png(plot_attitude(sim.t, sim.euler_deg, track.euler_deg,
                           title=f"Fig. 4: designed and calculated attitude (octant, r = 100 mm, seed {seed})"), out / "fig4.png")
    save_png(plot_attitude_error(sim.t, err, track.sigma_euler_deg, bound_deg=PAPER_ATTITUDE_BOUND_DEG,
                                 title="Fig. 5: error of the Euler angles (σ = 0.0009 mm per axis and sample)"), out / "fig5.png")

    # The paper shows one run; how typical is it?  The same set-up over many seeds.
    worst = np.empty(monte_carlo)
    z_final = np.empty((monte_carlo, 3))
    for k in range(monte_carlo):
        s = simulate(layout, seed=10_000 + k)
        tr = estimate(s.log, layout, motion_model=MOTION_MODEL)
        e = euler_error_deg(tr.euler_deg, s.euler_deg)
        worst[k] = np.abs(e).max()
        z_final[k] = e[-1] / tr.sigma_euler_deg[-1]
    within = float(np.mean(worst <= PAPER_ATTITUDE_BOUND_DEG))
    sigma_end = track.sigma_euler_deg[-1]
    chi = float(np.sqrt(np.mean(z_final**2)))

    rows = [
        ("max |error| of psi_z (pitch)", f"≤ {PAPER_ATTITUDE_BOUND_DEG}°", f"{max_err[0]:.4f}°"),
        ("max |error| of psi_y (yaw)", f"≤ {PAPER_ATTITUDE_BOUND_DEG}°", f"{max_err[1]:.4f}°"),
        ("max |error| of psi_x (roll)", f"≤ {PAPER_ATTITUDE_BOUND_DEG}°", f"{max_err[2]:.4f}°"),
        (f"runs within {PAPER_ATTITUDE_BOUND_DEG}° ({monte_carlo} seeds)", "(one run shown)", f"{100 * within:.0f} %"),
        (f"median / 95th pct of max |error| ({monte_carlo} seeds)", "—",
         f"{np.median(worst):.4f}° / {np.percentile(worst, 95):.4f}°"),
        ("predicted 1σ at 100 s (z, y, x)", "—", ", ".join(f"{v:.4f}°" for v in sigma_end)),
        ("RMS of final error / predicted σ", "—", f"{chi:.2f} (1 = consistent)"),
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    console = "\n".join(
        [f"Section 4.1, attitude (octant layout, r = 100 mm, 20 ms, 100 s, seed {seed}; "
         f"motion model {MOTION_MODEL}, as the paper's simulation)",
         f"  {'':<{w0}}  {'paper':<{w1}}  optosphere"]
        + [f"  {a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
    )
    md = "\n".join(
        [
            "## Section 4.1: attitude",
            "",
            "Octant layout of 8 sensors at r = 100 mm, 10000 CPI, 20 ms steps for 100 s, each step a turn "
            "about a random axis by an angle uniform in ±0.573°, Gaussian noise σ = 0.0009 mm per axis per sample. "
            "Increments with the paper's motion model, `fixed-axis` (the axis is fixed within each step, so the "
            "rotation of a step is the sensors' integrated rate; physical motion needs the coning-corrected "
            "`continuous` model, the default of `estimate`: docs/motion.md).",
            "",
            "| quantity | paper | optosphere |",
            "| --- | --- | --- |",
        ]
        + [f"| {a} | {b} | {c} |" for a, b, c in rows]
        + [
            "",
            "The attitude error is a random walk: its 1σ grows as √n, so the largest error over a run is a "
            "random number. The paper's single run stayed within 0.04°; the table shows how often ours do.",
            "",
            "![Fig. 4](fig4.png)",
            "",
            "![Fig. 5](fig5.png)",
            "",
        ]
    )
    return Section("4.1", console, md, ["fig4.png", "fig5.png"],
                   {"max_error_deg": max_err, "within_bound": within, "worst": worst, "chi": chi})


#: Paper, Table 1: designed misalignment angles of sensors 1..8, degrees.
PAPER_DESIGNED_DEG = np.array([3.1, 3.2, 3.3, 3.4, 3.5, 3.6, 3.7, 3.8])
#: Paper, Table 2: "Result of identification", degrees.
PAPER_IDENTIFIED_DEG = np.array([3.117, 3.202, 3.311, 3.398, 3.492, 3.604, 3.706, 3.781])
#: Accuracy goals of issue 3 for the paper's set-up (worst sensor, degrees; relative, %).
GOAL_REF_DEG, GOAL_REF_REL_PCT, GOAL_SELF_DEG = 0.005, 0.15, 0.008
TABLE2_COLUMNS = ("sensor", "designed_deg", "paper_identified_deg", "identified_deg", "error_deg", "relative_error_pct")


def section_42(out: Path, *, seed: int = 0, seeds: int = 10) -> Section:
    """Section 4.2: misalignment identification, Table 2, Fig. 6, settling times, many seeds."""
    from ..calibration import calibrate_report
    from .figures import plot_identification, plot_identification_grid
    from ..io._csv import write_csv

    design = Layout.octant(radius_mm=100.0)
    built = design.with_errors(misalignment_deg=PAPER_DESIGNED_DEG)
    sim = simulate(design, truth_layout=built, seed=seed)
    res = calibrate_report(sim.log, design, reference=(sim.t, sim.quat))
    ident = res.misalignment_deg
    err = np.abs(ident - PAPER_DESIGNED_DEG)
    rel = 100.0 * err / PAPER_DESIGNED_DEG
    paper_err = np.abs(PAPER_IDENTIFIED_DEG - PAPER_DESIGNED_DEG)
    write_csv(out / "table2.csv", list(TABLE2_COLUMNS),
              np.column_stack([np.arange(1, 9), PAPER_DESIGNED_DEG, PAPER_IDENTIFIED_DEG, ident, err, rel]),
              [0, 3, 3, 6, 6, 5])

    h = res.history
    save_png(plot_identification(
        h.t, h.misalignment_deg[:, 0], h.sigma_misalignment_deg[:, 0], name="s1", final_deg=float(ident[0]),
        true_deg=float(PAPER_DESIGNED_DEG[0]), start_deg=0.0, settle_s=float(res.settle_time_s[0]),
        band_deg=float(res.settle_band_deg[0]),
        title=f"Fig. 6: identification of the misalignment of sensor 1 (weighted RLS, seed {seed})"), out / "fig6.png")
    save_png(plot_identification_grid(
        h.t, h.misalignment_deg, h.sigma_misalignment_deg, design.names, final_deg=ident,
        true_deg=PAPER_DESIGNED_DEG, settle_s=res.settle_time_s, band_deg=res.settle_band_deg,
        title="All sensors: RLS estimate (blue), ±3σ, designed (dashed), settling band (dotted)"), out / "fig6-all.png")

    # The paper shows one run.  The same set-up over several seeds, with and without a reference.
    stats = {"reference": [], "self": [], "self_full": []}
    z = {"reference": [], "self": [], "self_full": []}
    settle_all = []
    for k in range(seeds):
        s_k = simulate(design, truth_layout=built, seed=20_000 + k)
        for key, kw in (("reference", dict(reference=(s_k.t, s_k.quat))), ("self", {}),
                        ("self_full", dict(model="full"))):
            r = calibrate_report(s_k.log, design, **kw)
            e = r.misalignment_deg - PAPER_DESIGNED_DEG
            stats[key].append(e)
            z[key].append(e / r.sigma_misalignment_deg)
            if key == "reference":
                settle_all.append(r.settle_time_s)
    rows_seeds = []
    metrics = {}
    for key, label, goal in (("reference", "with reference (paper's RLS)", GOAL_REF_DEG),
                             ("self", "without reference, θ only", GOAL_SELF_DEG),
                             ("self_full", "without reference, θ + kx, ky", GOAL_SELF_DEG)):
        e = np.array(stats[key])
        zz = np.array(z[key])
        worst = float(np.abs(e).max())
        worst_rel = float((100 * np.abs(e) / PAPER_DESIGNED_DEG).max())
        rms = float(np.sqrt(np.mean(e**2)))
        chi = float(np.sqrt(np.mean(zz**2)))
        rows_seeds.append((label, f"{worst:.4f}°", f"{worst_rel:.3f} %", f"{rms:.4f}°", f"{chi:.2f}", f"≤ {goal}°",
                           "yes" if worst <= goal else "NO"))
        metrics[key] = {"worst_deg": worst, "worst_rel_pct": worst_rel, "rms_deg": rms, "rms_z": chi}
    settle_all = np.array(settle_all)

    names = [f"θ{i + 1}" for i in range(8)]
    w_hdr = "  {:<4} {:>9} {:>10} {:>10} {:>9} {:>9} {:>9} {:>9} {:>9}"
    lines = [f"Section 4.2, misalignment identification (octant, r = 100 mm, 20 ms, 100 s, σ 0.0009 mm, seed {seed})",
             "  Table 2: paper beside optosphere (weighted RLS with the reference attitude)",
             w_hdr.format("", "designed", "paper", "paper err", "ours", "ours err", "1σ", "rel. err", "settle")]
    for i in range(8):
        lines.append(f"  {names[i]:<4} {PAPER_DESIGNED_DEG[i]:>8.3f}° {PAPER_IDENTIFIED_DEG[i]:>9.3f}° "
                     f"{paper_err[i]:>9.3f}° {ident[i]:>8.4f}° {err[i]:>8.4f}° {res.sigma_misalignment_deg[i]:>8.4f}° "
                     f"{rel[i]:>7.3f} % {res.settle_time_s[i]:>7.1f} s")
    lines.append(f"  worst: paper {paper_err.max():.3f}° ({100 * (paper_err / PAPER_DESIGNED_DEG).max():.2f} %), "
                 f"ours {err.max():.4f}° ({rel.max():.3f} %)")
    lines.append(f"  over {seeds} seeds:  {'method':<30} {'worst':>8} {'worst rel':>9} {'RMS':>8} {'RMS z':>6} {'goal':>9}")
    for r in rows_seeds:
        lines.append(f"                  {r[0]:<30} {r[1]:>8} {r[2]:>9} {r[3]:>8} {r[4]:>6} {r[5]:>9} {r[6]}")
    lines.append(f"  settling (within ±3σ_final of the final value for good), {seeds} seeds: median "
                 f"{np.median(settle_all):.1f} s, worst {settle_all.max():.1f} s (paper: 'within 100 s')")
    console = "\n".join(lines)

    md = [
        "## Section 4.2: misalignment identification",
        "",
        "The paper's set-up: octant layout, r = 100 mm, 20 ms steps for 100 s of the Section 4.1 motion, "
        "σ = 0.0009 mm, sensors installed turned by θ = 3.1° … 3.8° about their optical axes (Table 1). "
        "Weighted RLS of a = sin θ, b = cos θ (eq. 20-23) per sensor, with the true attitude as the reference; "
        "weights 1/σ², P0 = I, no forgetting.",
        "",
        f"### Table 2 (seed {seed})",
        "",
        "| sensor | designed | paper identified | paper error | ours identified | ours error | 1σ (Fisher) | relative error | settling time |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for i in range(8):
        md.append(f"| {i + 1} | {PAPER_DESIGNED_DEG[i]:.1f}° | {PAPER_IDENTIFIED_DEG[i]:.3f}° | {paper_err[i]:.3f}° | "
                  f"{ident[i]:.4f}° | {err[i]:.4f}° | {res.sigma_misalignment_deg[i]:.4f}° | {rel[i]:.3f} % | "
                  f"{res.settle_time_s[i]:.1f} s |")
    md += [
        "",
        f"Worst sensor: paper {paper_err.max():.3f}° ({100 * (paper_err / PAPER_DESIGNED_DEG).max():.2f} %), ours "
        f"{err.max():.4f}° ({rel.max():.3f} %). Errors are absolute values, as in the paper; `table2.csv` has the same "
        "numbers. "
        f"The paper's errors reach {paper_err.max() / res.sigma_misalignment_deg.mean():.0f} times the Cramér-Rao 1σ "
        f"of this set-up ({res.sigma_misalignment_deg.mean():.4f}°, i.e. "
        f"{100 * (res.sigma_misalignment_deg / PAPER_DESIGNED_DEG).mean():.3f} % of the angle), so its estimator was "
        "not efficient or its set-up differed in a way it does not state. No unbiased estimator can do better than "
        "that 1σ with these data: a worst angle over many runs lies near 3σ.",
        "",
        "**Settling time**: the time from the start after which the estimate stays within ±3σ of its final value "
        "(σ = the final 1σ from the Fisher information) for the rest of the run.",
        "",
        f"### Over {seeds} seeds, with and without a reference",
        "",
        "| method | worst error | worst relative error | RMS error | RMS of error/σ | goal | met |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    md += [f"| {' | '.join(r)} |" for r in rows_seeds]
    md += [
        "",
        "*Without reference*: joint maximum likelihood of all increments and the misalignments from the 16 readings "
        "per sample (3 unknowns), Gauss-Newton with the increments eliminated. With the full model a common scale "
        "of all sensors cannot be identified (it trades against the size of the rotations); it is fixed at the "
        "designed mean of 1. RMS of error/σ near 1 means the reported 1σ is honest.",
        "",
        f"Settling over {seeds} seeds (with reference): median {np.median(settle_all):.1f} s, worst "
        f"{settle_all.max():.1f} s; the paper: 'quickly identified within 100 s'.",
        "",
        "![Fig. 6](fig6.png)",
        "",
        "![Fig. 6, all sensors](fig6-all.png)",
        "",
    ]
    metrics.update({"table_error_deg": err, "table_rel_pct": rel, "settle_s": res.settle_time_s})
    return Section("4.2", console, "\n".join(md), ["table2.csv", "fig6.png", "fig6-all.png"], metrics)


#: Sections in the order they appear in the report; later issues append to it.
SECTIONS = [section_41, section_42]


def reproduce(out_dir: str | Path = "reproduce-out", *, seed: int = 0, echo=print) -> list[Section]:
    """Run every section of the paper's Section 4, write figures and ``report.md`` to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sections = []
    for fn in SECTIONS:
        t0 = time.perf_counter()
        sec = fn(out, seed=seed)
        sec.metrics["seconds"] = time.perf_counter() - t0
        if echo:
            echo(sec.console)
            echo("")
        sections.append(sec)
    md = "\n".join(
        ["# optosphere: the paper's Section 4, reproduced", "",
         f"Produced by `optosphere reproduce --seed {seed}`; every number below is computed on this machine.", ""]
        + [s.markdown for s in sections]
    )
    atomic_write_text(out / "report.md", md)
    if echo:
        echo(f"wrote {out / 'report.md'} and " + ", ".join(str(out / f) for s in sections for f in s.figures))
    return sections
