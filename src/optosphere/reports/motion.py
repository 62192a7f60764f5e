"""Accuracy under continuous motion: residual drift against cone frequency (docs/motion.md).

:func:`cone_error` measures one case (a cone of given frequency and half-angle, sampled at a
given interval, for a given time) for both motion models, noise-free (all of the error is the
method's) and with the sensors' noise; :func:`drift_table` runs many; :func:`drift_figure`
draws them.  ``benchmarks/bench_coning.py`` regenerates the table and figure of the docs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimation import estimate
from ..geometry.layout import Layout
from ..geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply
from ..simulation.motion import Coning, Motion
from ..simulation.simulator import simulate

__all__ = ["ConeCase", "cone_error", "drift_table", "drift_figure", "ISSUE_CASES"]

#: The cases of issue 9's table: (interval s, cone Hz, half-angle deg).
ISSUE_CASES = ((0.02, 1.0, 1.0), (0.02, 5.0, 1.0), (0.001, 20.0, 0.5), (0.001, 50.0, 0.2))


@dataclass(frozen=True)
class ConeCase:
    """Errors of one case after ``duration_s``, degrees (angle of the attitude error)."""

    dt_s: float
    freq_hz: float
    half_angle_deg: float
    duration_s: float
    fixed_axis_deg: float      # noise-free, increments taken as the integrated rates
    continuous_deg: float      # noise-free, coning-corrected (this project's default)
    noise_floor_deg: float     # predicted 1-sigma of the noise alone (the estimator's)
    noisy_continuous_deg: float  # with noise, coning-corrected (one seed)
    noisy_static_deg: float    # the same noise on a shell at rest: the realised noise floor

    @property
    def x_rad(self) -> float:
        """Cone frequency times interval, rad (the parameter of the residual)."""
        return 2 * np.pi * self.freq_hz * self.dt_s


def _angle_deg(q_est, q_true) -> float:
    return float(np.degrees(np.linalg.norm(quat_as_rotvec(quat_multiply(q_est, quat_conjugate(q_true))))))


def cone_error(dt_s: float, freq_hz: float, half_angle_deg: float, *, duration_s: float = 60.0,
               layout: Layout | None = None, seed: int = 0, motion: Motion | None = None,
               noise: bool = True, decimate: int = 1) -> ConeCase:
    """Attitude error after ``duration_s`` of a cone (or ``motion``), both motion models.

    The noisy runs use the same noise draws on the cone and on a shell at rest, so their
    difference is what the motion adds to the noise.
    """
    layout = Layout.octant() if layout is None else layout
    mot = Coning(freq_hz, half_angle_deg, axis=(0.3, -0.5, 0.8), phase_rad=0.4) if motion is None else motion
    kw = dict(duration_s=duration_s, dt_s=dt_s, seed=seed, motion_kind=mot)
    clean = simulate(layout, noise=False, **kw)
    est = dict(monitor=False, decimate=decimate)
    fixed = estimate(clean.log, layout, motion_model="fixed-axis", uncertainty=False, **est)
    cont = estimate(clean.log, layout, motion_model="continuous", uncertainty=False, **est)
    truth = clean.quat[decimate - 1:: decimate][: len(cont.t)]
    out = dict(fixed_axis_deg=_angle_deg(fixed.quat[-1], truth[-1]), continuous_deg=_angle_deg(cont.quat[-1], truth[-1]))
    if noise:
        noisy = simulate(layout, noise=True, **kw)
        nc = estimate(noisy.log, layout, motion_model="continuous", **est)
        rest = simulate(layout, noise=True, **{**kw, "motion_kind": Coning(1.0, 0.0)})  # at rest, the same draws
        ns = estimate(rest.log, layout, motion_model="continuous", **est)
        out.update(noise_floor_deg=float(nc.sigma_deg[-1]), noisy_continuous_deg=_angle_deg(nc.quat[-1], truth[-1]),
                   noisy_static_deg=_angle_deg(ns.quat[-1], rest.quat[decimate - 1:: decimate][len(ns.t) - 1]))
    else:
        out.update(noise_floor_deg=np.nan, noisy_continuous_deg=np.nan, noisy_static_deg=np.nan)
    return ConeCase(dt_s, freq_hz, half_angle_deg, duration_s, **out)


def drift_table(dts_s=(0.02, 0.001), x_rad=None, half_angle_deg: float = 1.0, duration_s: float = 60.0,
                noise: bool = True) -> list[ConeCase]:
    """Cases over cone frequency from 0.1 Hz to near the Nyquist frequency, per interval."""
    out = []
    for dt in dts_s:
        nyq = 0.5 / dt
        freqs = np.geomspace(0.1, 0.9 * nyq, 12) if x_rad is None else np.asarray(x_rad) / (2 * np.pi * dt)
        for f in freqs:
            out.append(cone_error(dt, float(f), half_angle_deg, duration_s=duration_s, noise=noise))
    return out


def drift_figure(cases: list[ConeCase], path) -> None:
    """Residual error after the run against cone frequency, one panel per interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dts = sorted({c.dt_s for c in cases}, reverse=True)
    fig, axes = plt.subplots(1, len(dts), figsize=(5.2 * len(dts), 4.0), squeeze=False)
    for ax, dt in zip(axes[0], dts):
        cs = [c for c in cases if c.dt_s == dt]
        f = np.array([c.freq_hz for c in cs])
        ax.loglog(f, [c.fixed_axis_deg for c in cs], "o-", label="uncompensated (fixed-axis model)")
        ax.loglog(f, [max(c.continuous_deg, 1e-12) for c in cs], "s-", label="coning-corrected (continuous)")
        ax.loglog(f, [c.noise_floor_deg for c in cs], "k--", label="noise floor (1-sigma)")
        ax.axvline(0.1 / (2 * np.pi * dt), color="0.6", lw=0.8)
        ax.axvline(0.5 / dt, color="0.3", lw=0.8)
        ax.text(0.1 / (2 * np.pi * dt), ax.get_ylim()[1], " x = 0.1 rad", va="top", fontsize=8, color="0.4")
        ax.text(0.5 / dt, ax.get_ylim()[1], " Nyquist", va="top", fontsize=8, color="0.3")
        ax.set_title(f"{1e3 * dt:g} ms interval, {cs[0].half_angle_deg:g}° cone, {cs[0].duration_s:g} s")
        ax.set_xlabel("cone frequency, Hz")
        ax.set_ylabel("attitude error after the run, deg")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
