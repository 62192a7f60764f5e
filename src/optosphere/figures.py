"""Figures a person would rather look at than read (Matplotlib, written atomically as PNG)."""

from __future__ import annotations

import io
import os

import numpy as np

from .files import _atomic_write

__all__ = ["plot_attitude", "plot_attitude_error", "save_png"]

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
