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

from .estimation import estimate
from .figures import plot_attitude, plot_attitude_error, save_png
from .files import atomic_write_text
from .layout import Layout
from .simulation import simulate

__all__ = ["Section", "section_41", "reproduce", "euler_error_deg", "PAPER_ATTITUDE_BOUND_DEG"]

#: Paper, Section 4.1 / Fig. 5: "the errors of the roll angle, yaw angle and pitch angle are
#: not more than 0.04°".
PAPER_ATTITUDE_BOUND_DEG = 0.04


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
    track = estimate(sim.log, layout)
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
        tr = estimate(s.log, layout)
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
        [f"Section 4.1, attitude (octant layout, r = 100 mm, 20 ms, 100 s, seed {seed})",
         f"  {'':<{w0}}  {'paper':<{w1}}  optosphere"]
        + [f"  {a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
    )
    md = "\n".join(
        [
            "## Section 4.1: attitude",
            "",
            "Octant layout of 8 sensors at r = 100 mm, 10000 CPI, 20 ms steps for 100 s, each step a turn "
            "about a random axis by an angle uniform in ±0.573°, Gaussian noise σ = 0.0009 mm per axis per sample.",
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


#: Sections in the order they appear in the report; later issues append to it.
SECTIONS = [section_41]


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
