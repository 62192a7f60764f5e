"""Each sensor's noise from the data: residuals of the readings, outliers left out (issue 14 item 2).

The weights (paper eq. 7), the monitor's thresholds and the 1-sigma all rest on
``noise_mm``.  A hand-typed value 20-50 % too small makes the monitor exclude healthy
sensors in most rows; so the noise is measured from the log itself.

A reading's residual ``r_ni = y_ni - B_i phi_n`` (mm, 2 axes) has, if the noise model is
right, ``E[w_ni |r_ni|^2] = 2 - h_ni`` with ``w_ni`` its weight (``1/noise_mm^2`` times the
surface-quality factor) and ``h_ni = w_ni tr(B_i F_n^-1 B_i^T)`` its leverage in the row's
weighted least-squares increment (``F_n = sum_i w_ni B_i^T B_i``; the leverages of a row
sum to 3, the increment's three unknowns).  So per sensor

    s_i^2 = sum_n w_ni |r_ni|^2 / sum_n (2 - h_ni)

is the ratio of the true to the assumed noise variance, and ``noise_mm_i * s_i`` the noise
(``1 / sqrt(2 dof_i)`` relative 1-sigma for Gaussian noise).  Outliers (a sensor reporting
zeros, a glitch) are left out first with a robust scale: a reading whose ``w r^2`` exceeds
the chi-square(2) quantile ``1 - p`` times the median-based scale of its sensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["white_noise", "NoiseEstimate", "leverages", "measure_noise", "noise_from_residuals", "robust_outliers", "MEDIAN_CHI2_2",
           "P_OUTLIER"]

#: Median of a chi-square variable with 2 degrees of freedom, ``2 ln 2``.
MEDIAN_CHI2_2 = 2.0 * np.log(2.0)
#: Probability of a healthy reading beyond the outlier threshold (chi-square(2) tail).
P_OUTLIER = 1e-4


@dataclass(frozen=True)
class NoiseEstimate:
    """Noise of each sensor measured from residuals.

    Attributes
    ----------
    noise_mm : (N,) mm
        1-sigma per axis per sample of the reported reading (NaN where too few readings).
    sigma_mm : (N,) mm
        1-sigma of ``noise_mm`` (Gaussian noise: ``noise_mm / sqrt(2 dof)``).
    ratio : (N,)
        ``noise_mm`` over the layout's value.
    dof : (N,)
        Degrees of freedom of each sensor's residuals.
    outliers : (n, N) bool
        Readings left out of the estimate.
    """

    noise_mm: np.ndarray
    sigma_mm: np.ndarray
    ratio: np.ndarray
    dof: np.ndarray
    outliers: np.ndarray


def leverages(B: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Leverage of every reading in its row's weighted least-squares increment.

    Parameters
    ----------
    B : ndarray, shape (N, 2, 3)
        Reading matrices ``E_i H_i``, mm/rad.
    w : ndarray, shape (n, N)
        Weights, mm^-2 (0: not used).

    Returns
    -------
    ndarray, shape (n, N)
        ``h_ni`` (0 where ``w = 0``; NaN in rows whose readings do not determine the increment).
    """
    BtB = np.einsum("iak,ial->ikl", B, B)  # (N, 3, 3)
    F = np.einsum("ni,ikl->nkl", w, BtB)
    ok = np.linalg.matrix_rank(F, tol=1e-12 * max(1.0, float(np.abs(F).max(initial=0.0)))) == 3
    Finv = np.full_like(F, np.nan)
    Finv[ok] = np.linalg.inv(F[ok])
    return w * np.einsum("ikl,nlk->ni", BtB, Finv)


def robust_outliers(chi2: np.ndarray, use: np.ndarray, p: float = P_OUTLIER) -> np.ndarray:
    """Readings far beyond their sensor's typical residual.

    Parameters
    ----------
    chi2 : ndarray, shape (n, N)
        ``w |r|^2`` of each reading (2 degrees of freedom if the model fits).
    use : ndarray, shape (n, N) bool
        Readings that take part.
    p : float
        Tail probability of the threshold for a healthy reading.

    Returns
    -------
    ndarray, shape (n, N) bool
    """
    out = np.zeros(chi2.shape, bool)
    threshold = -2.0 * np.log(p)  # chi-square(2) upper quantile: its survival is exp(-x/2)
    for i in range(chi2.shape[1]):
        c = chi2[use[:, i], i]
        if len(c) < 20:
            continue
        scale = np.median(c) / MEDIAN_CHI2_2  # the median ignores up to half the readings being faulty
        if scale > 0:
            out[:, i] = use[:, i] & (chi2[:, i] > threshold * scale)
    return out


def noise_from_residuals(r: np.ndarray, w: np.ndarray, noise_mm: np.ndarray, h: np.ndarray | None = None,
                         *, params_per_sensor: int = 0, p: float | None = P_OUTLIER,
                         min_dof: float = 20.0) -> NoiseEstimate:
    """Each sensor's noise from the residuals of its readings.

    Parameters
    ----------
    r : ndarray, shape (n, N, 2)
        Residuals, mm (anything where ``w = 0``).
    w : ndarray, shape (n, N)
        Weights the fit used, mm^-2: ``factor / noise_mm^2`` (0 = not used).
    noise_mm : ndarray, shape (N,)
        The noise those weights assumed.
    h : ndarray, shape (n, N), optional
        Leverages (:func:`leverages`) when the residuals are of a fit per row; None for
        residuals against a reference (no per-row fit).
    params_per_sensor : int
        Parameters fitted per sensor over the whole log (their degrees of freedom are lost).
    p : float or None
        Tail probability of the outlier threshold (:func:`robust_outliers`); None: every
        reading counts (the caller has left the outliers out already).
    min_dof : float
        Fewer degrees of freedom than this give NaN.

    Returns
    -------
    NoiseEstimate
    """
    use = w > 0
    if h is not None:
        use &= np.isfinite(h)
    chi2 = np.where(use, w * np.einsum("nia,nia->ni", np.where(use[..., None], r, 0.0), np.where(use[..., None], r, 0.0)), 0.0)
    outliers = robust_outliers(chi2, use, p) if p is not None else np.zeros(use.shape, bool)
    keep = use & ~outliers
    # The threshold t = -2 ln p cuts the chi-square(2) tail: the kept mean is short by a
    # fraction (t/2 + 1) p / (1 - p) of it, 1e-3 at p = 1e-4: not corrected.
    dof_each = np.where(keep, 2.0 - (np.nan_to_num(h) if h is not None else 0.0), 0.0)
    dof = dof_each.sum(axis=0) - params_per_sensor
    ss = np.where(keep, chi2, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(dof >= min_dof, np.sqrt(ss / dof), np.nan)
        noise = noise_mm * ratio
        sigma = noise / np.sqrt(2.0 * np.maximum(dof, 1.0))
    return NoiseEstimate(noise, sigma, ratio, dof, outliers)


def measure_noise(log, layout, *, p: float = P_OUTLIER, passes: int = 2) -> NoiseEstimate:
    """Each sensor's noise in a log, from the residuals of the per-row increments (paper eq. 7).

    The increments are solved with every sensor that has a reading (no monitor: its
    thresholds are what is being measured); readings beyond the robust outlier threshold
    (:func:`robust_outliers`) are left out and the increments solved again (``passes``
    times in all).  Needs redundancy: with only three unknowns per row, a layout of two
    sensors has one degree of freedom per row.

    Parameters
    ----------
    log : Log
    layout : Layout
        Geometry and calibration; its ``noise_mm`` sets the relative weights.

    Returns
    -------
    NoiseEstimate
        Of the whole reading noise (white and, for whole-count sensors, rounding: the
        layout's ``reading_sigma_mm``); :func:`white_noise` gives the layout's ``noise_mm``.
    """
    from .solver import IncrementSolver

    y = log.counts / layout.counts_per_mm[None, :, None]
    B = layout.reading_matrix_mm()
    w_all = np.where(log.valid, 1.0 / layout.reading_sigma_mm[None, :] ** 2, 0.0)
    out = np.zeros(w_all.shape, bool)
    solver = IncrementSolver(layout)
    for k in range(passes):
        counts = np.where(out[..., None], np.nan, log.counts)
        phi, pattern, _, _ = solver.solve(counts)
        ok = pattern >= 0
        pred = np.einsum("iak,nk->nia", B, np.where(ok[:, None], phi, 0.0))
        use = log.valid & ok[:, None]
        r = np.where(use[..., None], np.where(use[..., None], y, 0.0) - pred, 0.0)
        w = np.where(use & ~out, w_all, 0.0)
        h = leverages(B, w)
        if k + 1 < passes:
            chi2 = np.where(use, w_all * np.einsum("nia,nia->ni", r, r), 0.0)
            out = robust_outliers(chi2, use, p)
    est = noise_from_residuals(r, w, layout.reading_sigma_mm, h, p=None)
    return NoiseEstimate(est.noise_mm, est.sigma_mm, est.ratio, est.dof, out)


def white_noise(layout, reading_mm: np.ndarray, sigma_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The layout's ``noise_mm`` (white part) from a measured whole reading noise and its 1-sigma.

    The layout's rounding part (``reading_sigma_mm^2 - noise_mm^2``, whole-count sensors)
    is taken as known; what the readings show beyond it is white.  Where the measurement
    is NaN the layout's values are kept (sigma NaN).
    """
    q2 = np.maximum(layout.reading_sigma_mm**2 - layout.noise_mm**2, 0.0)
    known = np.isfinite(reading_mm)
    white2 = np.where(known, np.maximum(np.nan_to_num(reading_mm) ** 2 - q2, 0.0), layout.noise_mm**2)
    white = np.sqrt(white2)
    with np.errstate(invalid="ignore", divide="ignore"):
        sig = np.where(known & (white > 0), np.nan_to_num(reading_mm) * np.nan_to_num(sigma_mm) / np.where(white > 0, white, 1.0),
                       np.nan)
    return white, sig
