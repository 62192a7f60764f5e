"""Figures a person would rather look at than read (Matplotlib, written atomically as PNG)."""

from __future__ import annotations

import io
import os

import numpy as np

from ..io._csv import _atomic_write

__all__ = ["plot_attitude", "plot_attitude_error", "plot_identification", "plot_identification_grid", "save_png"]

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
