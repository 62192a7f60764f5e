"""Figures a person would rather look at than read (Matplotlib, written atomically as PNG)."""

from __future__ import annotations

import io
import os

import numpy as np

from ..io._csv import _atomic_write

__all__ = ["plot_attitude", "plot_attitude_error", "plot_comparison", "plot_track", "plot_identification", "plot_identification_grid", "save_png"]

EULER_LABELS = ("$\\psi_z$ (paper: pitch)", "$\\psi_y$ (paper: yaw)", "$\\psi_x$ (paper: roll)")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str | os.PathLike) -> None:
    """Save a figure as PNG, whole or not at all, and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _pyplot().close(fig)
    _atomic_write(path, lambda f: f.write(buf.getvalue()))


def plot_attitude(t, truth_deg, estimate_deg, *, title: str):
    """Paper Fig. 4: designed and calculated Euler angles, one panel per angle."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(t, truth_deg[:, k], lw=2.2, color="0.7", label="designed (truth)")
        ax.plot(t, estimate_deg[:, k], lw=0.9, color="C0", label="calculated")
        ax.set_ylabel(f"{EULER_LABELS[k]}\n[deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_attitude_error(t, error_deg, sigma_deg=None, *, bound_deg: float | None = None, title: str):
    """Paper Fig. 5: error of each Euler angle, with the predicted ±3σ band."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(t, error_deg[:, k], lw=0.8, color="C3", label="error")
        if sigma_deg is not None:
            s = np.where(np.isfinite(sigma_deg[:, k]), sigma_deg[:, k], np.nan)
            ax.fill_between(t, -3 * s, 3 * s, color="C0", alpha=0.15, lw=0, label="±3σ predicted")
        if bound_deg is not None:
            for b in (-bound_deg, bound_deg):
                ax.axhline(b, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{EULER_LABELS[k]} error\n[deg]")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if bound_deg is not None:
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="k", ls="--", lw=0.8))
        labels.append(f"paper's bound ±{bound_deg:g}°")
    axes[0].legend(handles, labels, loc="upper left", fontsize=8, ncol=3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _identification_panel(ax, t, theta_deg, sigma_deg, *, final_deg, true_deg=None, start_deg=None,
                          settle_s=None, band_deg=None, zoom: bool = False):
    """One sensor's misalignment estimate over time (paper Fig. 6)."""
    ax.plot(t, theta_deg, lw=1.1, color="C0", label="identified")
    if sigma_deg is not None:
        ax.fill_between(t, theta_deg - 3 * sigma_deg, theta_deg + 3 * sigma_deg, color="C0", alpha=0.15, lw=0,
                        label="±3σ (Fisher)")
    if true_deg is not None:
        ax.axhline(true_deg, color="k", ls="--", lw=0.9, label=f"designed {true_deg:g}°")
    if start_deg is not None and not zoom:
        ax.axhline(start_deg, color="0.6", ls=":", lw=0.9, label=f"start {start_deg:g}°")
    if band_deg is not None and zoom:
        for b in (final_deg - band_deg, final_deg + band_deg):
            ax.axhline(b, color="C2", ls=":", lw=0.9)
    if settle_s is not None and np.isfinite(settle_s):
        ax.axvline(settle_s, color="C2", lw=0.9, label=f"settled {settle_s:.1f} s")
    if not zoom:
        # The band is as wide as the prior at the first samples: scale the axis to the values.
        vals = [np.nanmin(theta_deg), np.nanmax(theta_deg)] + [v for v in (true_deg, start_deg) if v is not None]
        lo, hi = min(vals), max(vals)
        pad = 0.1 * (hi - lo) if hi > lo else 0.01
        ax.set_ylim(lo - pad, hi + pad)
    if zoom and sigma_deg is not None:
        s_end = float(sigma_deg[-1])
        half = max(10 * s_end, 3 * abs((true_deg if true_deg is not None else final_deg) - final_deg), 1e-4)
        ax.set_ylim(final_deg - half, final_deg + half)
    ax.grid(alpha=0.3)


def plot_identification(t, theta_deg, sigma_deg=None, *, name: str, final_deg: float, true_deg: float | None = None,
                        start_deg: float | None = None, settle_s: float | None = None, band_deg: float | None = None,
                        title: str | None = None):
    """Paper Fig. 6: the identification of one sensor's misalignment angle.

    Parameters
    ----------
    t : (h,) s
    theta_deg, sigma_deg : (h,) estimate and its 1-sigma after each sample, degrees
    name : sensor name
    final_deg : final estimate
    true_deg : the designed (true) angle, if known (simulations)
    start_deg : the starting value (the layout's)
    settle_s, band_deg : settling time and the band that defines it

    Returns
    -------
    matplotlib Figure with two panels: the whole run, and a zoom on the final value.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    _identification_panel(axes[0], t, theta_deg, sigma_deg, final_deg=final_deg, true_deg=true_deg,
                          start_deg=start_deg, settle_s=settle_s)
    axes[0].set_ylabel(f"θ of {name} [deg]")
    axes[0].legend(loc="best", fontsize=8)
    _identification_panel(axes[1], t, theta_deg, sigma_deg, final_deg=final_deg, true_deg=true_deg,
                          settle_s=settle_s, band_deg=band_deg, zoom=True)
    axes[1].set_ylabel("zoom [deg]")
    axes[1].set_xlabel("t [s]")
    fig.suptitle(title or f"Identification of the misalignment of sensor {name}")
    fig.tight_layout()
    return fig


def plot_identification_grid(t, theta_deg, sigma_deg, names, *, final_deg, true_deg=None, settle_s=None,
                             band_deg=None, title: str):
    """All sensors' identification, zoomed on their final values, one small panel each.

    ``theta_deg``, ``sigma_deg``: (h, N); ``final_deg``, ``true_deg``, ``settle_s``, ``band_deg``: (N,).
    """
    plt = _pyplot()
    N = len(names)
    cols = 2 if N > 1 else 1
    rows = -(-N // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(9, 1.9 * rows + 0.8), sharex=True, squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= N:
            ax.set_visible(False)
            continue
        _identification_panel(ax, t, theta_deg[:, i], None if sigma_deg is None else sigma_deg[:, i],
                              final_deg=float(final_deg[i]),
                              true_deg=None if true_deg is None else float(true_deg[i]),
                              settle_s=None if settle_s is None else float(settle_s[i]),
                              band_deg=None if band_deg is None else float(band_deg[i]), zoom=True)
        ax.set_ylabel(f"θ {names[i]} [deg]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_comparison(cmp, *, title: str):
    """Errors of an attitude against a reference (:class:`~optosphere.reports.compare.Comparison`):
    the error angle and each Euler angle's error over time, with the reported ±3σ band."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(8, 8.5), sharex=True)
    t = cmp.t
    ax = axes[0]
    ax.plot(t, cmp.angle_deg, lw=0.9, color="C3", label=f"error angle (max {cmp.max_angle_deg:.3g}°, "
                                                        f"RMS {cmp.rms_angle_deg:.3g}°)")
    if cmp.sigma_deg is not None:
        s = np.where(np.isfinite(cmp.sigma_deg), cmp.sigma_deg, np.nan)
        ax.fill_between(t, 0, 3 * s, color="C0", alpha=0.15, lw=0, label="3σ reported")
    ax.set_ylabel("error angle\n[deg]")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper left", fontsize=8)
    for k, ax in enumerate(axes[1:]):
        ax.plot(t, cmp.euler_err_deg[:, k], lw=0.8, color="C3",
                label=f"error (max {cmp.max_euler_deg[k]:.3g}°, RMS {cmp.rms_euler_deg[k]:.3g}°)")
        if cmp.sigma_euler_deg is not None:
            s = np.where(np.isfinite(cmp.sigma_euler_deg[:, k]), cmp.sigma_euler_deg[:, k], np.nan)
            w3 = cmp.within_3sigma
            band = "±3σ reported" + (f" ({100 * w3[k]:.1f} % inside)" if w3 is not None else "")
            ax.fill_between(t, -3 * s, 3 * s, color="C0", alpha=0.15, lw=0, label=band)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"{EULER_LABELS[k]} error\n[deg]")
        ax.legend(loc="upper left", fontsize=8, ncol=2)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    m = cmp.nees_mean
    fig.suptitle(title + ("" if m is None else f"\nNEES mean {m:.3g} (3 if the σ is honest)"))
    fig.tight_layout()
    return fig


#: Most points a line of :func:`plot_track` draws (longer tracks are thinned, their sensor
#: states binned): a figure of a 1-hour 1 kHz log draws as fast as one of 10 s.
TRACK_POINTS = 4000


def _bins(n: int, most: int) -> np.ndarray:
    """Edges splitting ``n`` rows into at most ``most`` consecutive bins."""
    return np.unique(np.linspace(0, n, min(n, most) + 1).round().astype(int))


def _track_summary(track, names) -> str:
    """One line under the title: rows, time span, who was excluded."""
    from ..estimation.track import FLAG_UNSOLVED

    parts = [f"{len(track)} rows, {track.t[0]:.4g}-{track.t[-1]:.4g} s"]
    unsolved = int(np.count_nonzero(track.flags & FLAG_UNSOLVED))
    if unsolved:
        parts.append(f"{unsolved} unsolved")
    if track.excluded is not None:
        out = [nm for i, nm in enumerate(names) if np.any((track.excluded.astype(np.int64) >> i) & 1)]
        parts.append("excluded: " + ", ".join(out) if out else "no sensor excluded")
    else:
        parts.append("not monitored")
    return "; ".join(parts)


def plot_track(track, names, *, valid=None, title: str = "attitude"):
    """What ``optosphere estimate --plot`` draws: one figure to understand a run at a glance.

    Top: the Euler angles over time; middle: their 1σ (how sure the estimate is, growing as a
    random walk); bottom: each sensor's state over time -- used, no reading, excluded by the
    fault monitor -- with the monitor's alarms and unresolved rows marked above it.

    Parameters
    ----------
    track : Track
    names : sequence of str, the layout's sensor names (bit i of ``excluded``)
    valid : (n, N) bool, optional
        Which sensors gave a reading (``Log.valid``); without it only exclusions are shown.
    title : str
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from ..estimation.track import FLAG_ALARM, FLAG_UNRESOLVED, FLAG_UNSOLVED

    plt = _pyplot()
    n, N = len(track), len(names)
    t = track.t
    step = max(1, n // TRACK_POINTS)
    has_sigma = track.sigma_euler_deg is not None
    fig, axes = plt.subplots(3 if has_sigma else 2, 1, figsize=(9, 7.5 if has_sigma else 5.5), sharex=True,
                             gridspec_kw=dict(height_ratios=[3, 1.6, 0.5 + 0.28 * N] if has_sigma else [3, 0.5 + 0.28 * N]))
    ax = axes[0]
    labels = ("$\\psi_z$", "$\\psi_y$", "$\\psi_x$")
    for k in range(3):
        ax.plot(t[::step], track.euler_deg[::step, k], lw=1.0, color=f"C{k}", label=labels[k])
    ax.set_ylabel("Euler angle Z-Y-X\n[deg]")
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    ax.set_title(title + "\n" + _track_summary(track, names), fontsize=10)
    if has_sigma:
        ax = axes[1]
        for k in range(3):
            s = np.where(np.isfinite(track.sigma_euler_deg[:, k]), track.sigma_euler_deg[:, k], np.nan)
            ax.plot(t[::step], s[::step], lw=1.0, color=f"C{k}", label=f"1σ of {labels[k]}")
        ax.set_ylabel("1σ\n[deg]")
        ax.set_ylim(bottom=0)
        ax.legend(loc="upper left", fontsize=8, ncol=3)
        final = track.sigma_deg[-1] if np.isfinite(track.sigma_deg[-1]) else np.nan
        ax.text(0.99, 0.08, f"final 1σ of the error angle: {final:.3g}°", transform=ax.transAxes,
                ha="right", va="bottom", fontsize=8)
    # Sensor states: 0 used, 1 no reading, 2 excluded (the worst in each bin of rows).
    state = np.zeros((n, N), np.int8)
    if valid is not None:
        state[~np.asarray(valid, bool)] = 1
    if track.excluded is not None:
        ex = (track.excluded[:, None].astype(np.int64) >> np.arange(N)) & 1
        state[ex.astype(bool)] = 2
    edges = _bins(n, 2000)
    binned = np.maximum.reduceat(state, edges[:-1], axis=0) if n else state
    te = np.concatenate([t[edges[:-1]], [t[-1]]]) if n else np.array([0.0, 1.0])
    ax = axes[-1]
    cmap = ListedColormap(["#8fd18f", "#c8c8c8", "#d62728"])
    ax.pcolormesh(te, np.arange(N + 1) - 0.5, binned.T, cmap=cmap, vmin=0, vmax=2, shading="flat")
    ax.set_yticks([-1.07] + list(range(N)))
    ax.set_yticklabels(["monitor"] + list(names), fontsize=8)
    ax.axhline(-0.5, color="0.5", lw=0.6)
    ax.set_ylim(N - 0.5, -1.6)  # first sensor on top; a strip above for the monitor's marks
    for bit, y, color, what in ((FLAG_ALARM, -0.85, "#ff7f0e", "alarm"), (FLAG_UNRESOLVED, -1.3, "k", "unresolved"),
                                (FLAG_UNSOLVED, -1.3, "#9467bd", "unsolved")):
        hit = (track.flags & bit) != 0
        if hit.any():
            ax.plot(t[hit], np.full(hit.sum(), y), "|", color=color, ms=6, mew=1.0)
    ax.set_ylabel("sensors")
    handles = [Patch(color="#8fd18f", label="used"), Patch(color="#c8c8c8", label="no reading"),
               Patch(color="#d62728", label="excluded by the monitor")]
    from matplotlib.lines import Line2D

    handles += [Line2D([], [], ls="", marker="|", color="#ff7f0e", label="alarm"),
                Line2D([], [], ls="", marker="|", color="k", label="unresolved / unsolved")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.32 if N < 6 else -0.2), ncol=5,
              fontsize=8, frameon=False)
    axes[-1].set_xlabel("t [s]")
    for a in axes[:-1]:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig
