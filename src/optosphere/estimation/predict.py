"""What a layout will achieve, in closed form: attitude 1-sigma over time and identification 1-sigma.

No Monte Carlo: everything follows from the Fisher information of the readings (paper eq. 5-7
for the increments, eq. 16-20 for the installation errors).

Attitude
    Each sample's increment has the covariance ``Q = (sum_i B_i^T W_i B_i)^-1`` (rad^2, C),
    ``B_i = E_i H_i``.  The attitude error is the sum of the increment errors turned into S
    (:func:`~optosphere.estimation.solver.attitude_covariance`), so after ``k`` samples its
    covariance is ``P_k = sum_j R_j^T Q R_j``.  Its trace, ``k tr(Q)``, does not depend on the
    motion: the rms of the total error angle is ``sqrt(k tr Q)`` exactly.  Per axis, at rest,
    the 1-sigma is ``sqrt(k Q_aa)``; the random-walk coefficient quoted is the axis-average,
    ``sqrt(tr(Q) / (3 dt))``, in deg/sqrt(h).  Percentiles of the error angle use the
    isotropic approximation ``|eps| ~ sqrt(k tr Q / 3) chi_3`` (exact when ``Q`` is a multiple
    of the identity, as for the octant).

Identification (misalignment ``theta_i`` about each optical axis)
    With a reference the increments are known: the information on ``theta_i`` from one
    sample is ``w_i |dE_i/dtheta H_i phi|^2``, so over ``n`` samples of motion with second
    moment ``S = E[phi phi^T]`` it is ``n w_i tr(K_i^T K_i S)``, ``K_i = dE_i/dtheta H_i``.
    Without one the increment of every sample is estimated too; eliminating it (Schur
    complement) gives ``n (D - C)`` with ``D = diag(w_i tr(K_i^T K_i S))`` and
    ``C_ij = w_i w_j tr(K_i^T B_i F^-1 B_j^T K_j S)``, ``F = Q^-1``.  Directions it does not
    determine (a common turn of all sensors, on some layouts) are a gauge: reported, and the
    1-sigma is that of the determined part (as the self-calibration reports it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.layout import Layout
from ..geometry.sensor_model import installation_jacobian

__all__ = ["Prediction", "predict", "increment_covariance", "identification_information", "SECONDS_PER_HOUR"]

SECONDS_PER_HOUR = 3600.0
# Relative eigenvalue below which a direction of the self-calibration information is a gauge.
_GAUGE_REL = 1e-9


@dataclass(frozen=True, eq=False)
class Prediction:
    """What :func:`predict` found.

    Attributes
    ----------
    t_s : (m,) s
        Times of the attitude figures.
    sigma_angle_deg : (m,)
        rms of the total attitude error angle, ``sqrt(k tr Q)``, deg (motion-independent).
    sigma_axis_deg : (m,)
        Axis-averaged 1-sigma, ``sigma_angle / sqrt(3)``, deg.
    sigma_axes_at_rest_deg : (m, 3)
        1-sigma about C's x, y, z for an instrument at rest, deg.
    median_angle_deg, p95_angle_deg : (m,)
        Median and 95th percentile of the error angle (isotropic approximation).
    arw_deg_per_sqrt_h : float
        Random-walk coefficient (axis average), deg/sqrt(h).
    increment_cov : (3, 3) rad^2
        ``Q``, the covariance of one sample's increment.
    dt_s : float
    sigma_misalignment_ref_deg, sigma_misalignment_self_deg : (N,) or None
        1-sigma of each sensor's misalignment after ``n_calibration`` samples with and without a
        reference attitude (None without ``motion_cov``).
    gauge : list of str
        Directions the self-calibration cannot determine.
    """

    t_s: np.ndarray
    sigma_angle_deg: np.ndarray
    sigma_axis_deg: np.ndarray
    sigma_axes_at_rest_deg: np.ndarray
    median_angle_deg: np.ndarray
    p95_angle_deg: np.ndarray
    arw_deg_per_sqrt_h: float
    increment_cov: np.ndarray
    dt_s: float
    sigma_misalignment_ref_deg: np.ndarray | None = None
    sigma_misalignment_self_deg: np.ndarray | None = None
    gauge: tuple = ()


def increment_covariance(layout: Layout, mask: ArrayLike | None = None) -> np.ndarray:
    """``Q = F^-1``, the covariance of one sample's increment in C, rad^2, (3, 3) (paper eq. 7)."""
    return np.linalg.inv(layout.information(mask))


def identification_information(layout: Layout, motion_cov: ArrayLike, n_samples: int,
                               reference: bool = True) -> np.ndarray:
    """Fisher information on the misalignments ``theta_i`` (rad^-2), (N, N).

    Parameters
    ----------
    layout : Layout
        The instrument (its installation errors are the point the information is taken at).
    motion_cov : (3, 3) rad^2
        Second moment ``E[phi phi^T]`` of one sample's increment.
    n_samples : int
        Samples of calibration data.
    reference : bool
        True: the increments are known (a reference attitude); False: they are estimated
        from the same readings (self-calibration).
    """
    S = np.asarray(motion_cov, float)
    H = layout.sensitivity_mm()                                        # (N, 2, 3)
    dE = installation_jacobian(np.radians(layout.misalignment_deg), layout.scale)[:, 0]  # (N, 2, 2)
    K = dE @ H                                                         # (N, 2, 3)
    B = layout.reading_matrix_mm()                                     # (N, 2, 3)
    w = 1.0 / layout.reading_sigma_mm**2  # one reading: white + rounding
    D = w * np.einsum("iak,kl,ial->i", K, S, K)
    info = np.diag(D)
    if not reference:
        Finv = np.linalg.inv(layout.information())
        # M_i = K_i^T B_i (3, 3); C_ij = w_i w_j tr(M_i Finv M_j^T S)
        M = np.einsum("iak,ial->ikl", K, B)
        C = np.einsum("i,j,ikl,lm,jnm,nk->ij", w, w, M, Finv, M, S)
        info = info - C
    return n_samples * 0.5 * (info + info.T)


def predict(layout: Layout, *, duration_s: float = 100.0, dt_s: float = 0.02, t_s: ArrayLike | None = None,
            motion_cov: ArrayLike | None = None, calibration_samples: int | None = None) -> Prediction:
    """Attitude 1-sigma over time and identification 1-sigma of ``layout``, without Monte Carlo.

    Parameters
    ----------
    layout : Layout
        The instrument as the estimator is told it (noise_mm sets the weights and the noise).
    duration_s, dt_s : float
        Length of the run and sample interval, s.
    t_s : (m,) s, optional
        Times of the attitude figures; default 50 times log-spaced from ``dt_s`` to
        ``duration_s``.
    motion_cov : (3, 3) rad^2, optional
        Second moment of one sample's increment, for the identification figures
        (:func:`optosphere.simulation.motion_moment` gives it for the simulator's motions).
    calibration_samples : int, optional
        Samples of calibration data; default the whole run.

    Returns
    -------
    Prediction

    Examples
    --------
    >>> import optosphere as osp
    >>> p = osp.predict(osp.Layout.octant(), duration_s=100.0, dt_s=0.02, t_s=[100.0])
    >>> round(float(p.sigma_axis_deg[0]), 5)      # per axis after 100 s on the paper's set-up
    0.01579
    """
    if not (dt_s > 0 and duration_s >= dt_s):
        raise ValueError("need dt_s > 0 and duration_s >= dt_s")
    if t_s is None:
        t = np.geomspace(dt_s, duration_s, 50)
    else:
        t = np.atleast_1d(np.asarray(t_s, float))
    Q = increment_covariance(layout)
    k = np.floor(t / dt_s + 1e-9)
    trQ = float(np.trace(Q))
    var = k * trQ
    sigma_angle = np.degrees(np.sqrt(var))
    sigma_axis = sigma_angle / np.sqrt(3.0)
    at_rest = np.degrees(np.sqrt(k[:, None] * np.diag(Q)[None, :]))
    from scipy.stats import chi2  # here, not at import (slow to import)

    median = sigma_axis * np.sqrt(chi2.ppf(0.5, 3))
    p95 = sigma_axis * np.sqrt(chi2.ppf(0.95, 3))
    arw = float(np.degrees(np.sqrt(trQ / 3.0 / dt_s)) * np.sqrt(SECONDS_PER_HOUR))
    ref = slf = None
    gauge: list[str] = []
    if motion_cov is not None:
        n_cal = int(round(duration_s / dt_s)) if calibration_samples is None else int(calibration_samples)
        I_ref = identification_information(layout, motion_cov, n_cal, reference=True)
        ref = np.degrees(1.0 / np.sqrt(np.diag(I_ref)))
        I_self = identification_information(layout, motion_cov, n_cal, reference=False)
        lam, V = np.linalg.eigh(I_self)
        keep = lam > _GAUGE_REL * lam[-1]
        for v in V[:, ~keep].T:
            if abs(abs(v.sum()) / np.sqrt(len(v)) - 1.0) < 1e-3:
                gauge.append("a common turn of all sensors about their optical axes")
            else:
                gauge.append("a combination of misalignments: " + " ".join(f"{e:+.2f}" for e in v))
        cov = (V[:, keep] / lam[keep]) @ V[:, keep].T
        slf = np.degrees(np.sqrt(np.clip(np.diag(cov), 0.0, None)))
    return Prediction(t, sigma_angle, sigma_axis, at_rest, median, p95, arw, Q, float(dt_s), ref, slf, tuple(gauge))
