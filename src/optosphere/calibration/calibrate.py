"""Installation errors of the sensors: with a reference attitude (paper Section 3) or without.

``calibrate(log, layout, reference)`` returns the layout with each sensor's misalignment
``theta_i`` (and, with ``model="full"``, its scale factors ``kx_i, ky_i``) filled in;
``calibrate_report`` returns a :class:`CalibrationResult` with 1-sigma values, the
convergence history and the settling times as well.

With a reference (paper eq. 16-23)
    The reference attitude gives the true increments, hence the ideal readings
    ``m_ni = H_i phi_n``.  Per sensor, weighted RLS (:mod:`optosphere.calibration.rls`) fits

    * ``model="misalignment"``: the paper's eq. 20-21, ``y = diag(k) A(m) [a, b]`` with
      ``a = sin theta``, ``b = cos theta`` and the layout's scale ``k`` taken as known;
      ``theta = atan2(a, b)`` (eq. 23; ``atan2`` equals ``atan(a/b)`` for ``b > 0`` and
      keeps the quadrant otherwise).  ``hypot(a, b)`` is reported as the sensor's *gain*:
      1 if the layout's scale is right, a hint to use the full model if not.
    * ``model="full"``: all four entries of ``E_i`` (``y = E m``), decomposed into
      ``theta, kx, ky`` and the non-orthogonality of the two axes
      (:func:`~optosphere.geometry.sensor_model.decompose_installation`).

    Initial state: ``x0`` = the layout's installation (``[sin theta, cos theta]`` or the
    entries of ``E``), ``P0 = I``: one unit of prior standard deviation on each entry, far
    wider than any plausible error, and ~1e-9 of the information 100 s of data bring, so
    the prior's pull on the result is negligible (it is included exactly in the batch
    check).  Weights ``w = 1/sigma^2`` from ``noise_mm`` and the surface quality
    (:func:`~optosphere.calibration.weights.reading_weights`); with them ``P`` is the covariance.

Without a reference
    Joint maximum likelihood of the increments and the installation errors from the
    sensors' redundancy (:mod:`optosphere.calibration.selfcal`), with the Fisher information deciding
    what the layout and the motion can tell and a gauge fixing the rest.

Uncertainty: every parameter's 1-sigma is the Cramér-Rao bound, the inverse Fisher
information (with a reference, the final RLS covariance), mapped through the parameter
transformations to first order.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..geometry.layout import Layout
from ..io._csv import EXACT, write_csv
from ..io.attitude import read_attitude
from ..io.log import Log
from ..estimation import coning
from .reference import reference_increments
from .rls import forgetting_covariance, rls_run
from .selfcal import MODELS, PARAM_KINDS, prefix_history, self_calibrate
from ..geometry.sensor_model import decompose_installation, full_regressor, installation_matrix, paper_regressor
from .mounting import detect_mounting_errors
from .weights import SQUAL_FULL, SQUAL_MIN, reading_weights
from ..estimation.noise_fit import leverages, noise_from_residuals, robust_outliers, white_noise

__all__ = ["calibrate", "calibrate_report", "CalibrationResult", "CalibrationHistory", "settle_time",
           "reference_regression", "MODELS"]

#: Most history rows kept (longer logs are decimated; the final state is always kept).
MAX_HISTORY = 20_000
#: Prior standard deviation of every RLS parameter (``P0 = P0_SIGMA^2 I``).
P0_SIGMA = 1.0


@dataclass
class CalibrationHistory:
    """How the estimates evolved.

    With a reference: one row per (possibly decimated) log sample, the RLS state after it.
    Without one: one row per Gauss-Newton iteration (``t`` is None).

    Attributes
    ----------
    t : (h,) s, or None
    iteration : (h,) int
    misalignment_deg : (h, N)
    sigma_misalignment_deg : (h, N) or None
    scale : (h, N, 2) or None
    sigma_scale : (h, N, 2) or None
    """

    t: np.ndarray | None
    iteration: np.ndarray
    misalignment_deg: np.ndarray
    sigma_misalignment_deg: np.ndarray | None = None
    scale: np.ndarray | None = None
    sigma_scale: np.ndarray | None = None


@dataclass
class CalibrationResult:
    """Everything :func:`calibrate_report` found.

    Attributes
    ----------
    layout : Layout
        The input layout with the identified installation errors filled in.
    design : Layout
        The layout that was given (its errors were the starting values).
    model : {"misalignment", "full"}
    method : {"reference", "self"}
    names : tuple of str
    misalignment_deg, sigma_misalignment_deg : (N,)
    scale, sigma_scale : (N, 2)
        ``sigma_scale`` is 0 where the scale was taken as known (misalignment model).
    gain, sigma_gain : (N,) or None
        Reference + misalignment model: ``hypot(a, b)``, the sensor's reading relative to
        what the layout's scale predicts.
    nonorthogonality_deg, sigma_nonorthogonality_deg : (N,) or None
        Reference + full model: how far the sensor's x axis is turned beyond its y axis.
    cov : (P, P)
        Covariance of the parameters ``param_names`` (rad, unitless scale).
    param_names : list of str
    history : CalibrationHistory
    settle_time_s : (N,) or None
        Time from the start of the log after which the misalignment estimate stays within
        ``settle_band_deg`` of its final value (see :func:`settle_time`).
    settle_band_deg : (N,) or None
    unobservable : list of str
        What could not be identified and how it was fixed.
    warnings : list of str
    iterations : int
    converged : bool
    chi2_dof : float
        Residual sum of squares per degree of freedom, weighted: ~1 if ``noise_mm`` is right.
    forgetting : float
    phi : (n, 3) or None
        Without a reference: the increments estimated with the calibration, rad.
    identified : (N,) bool
        The sensor's parameters are determined by the log (every 1σ within ``max_sigma``);
        the others were kept at the layout's values.
    noise_mm, sigma_noise_mm : (N,) mm, or None
        Each sensor's noise measured from the residuals of the final fit, and its 1-sigma
        (:mod:`optosphere.estimation.noise_fit`); the calibrated layout carries them
        (``noise_mm``, ``noise_mm_sigma``) where the log determines them.
    left_out : (n, N) bool, or None
        Readings the robust fit left out: the fault test on the calibration's own
        residuals (a sensor reporting zeros, a glitch in the reference), and with a
        reference the rows after a jump in ``t``.
    left_out_notes : list of str
        What was left out, per sensor and for whole rows, with rows and times.
    """

    layout: Layout
    design: Layout
    model: str
    method: str
    names: tuple
    misalignment_deg: np.ndarray
    sigma_misalignment_deg: np.ndarray
    scale: np.ndarray
    sigma_scale: np.ndarray
    cov: np.ndarray
    param_names: list
    history: CalibrationHistory
    settle_time_s: np.ndarray | None = None
    settle_band_deg: np.ndarray | None = None
    gain: np.ndarray | None = None
    sigma_gain: np.ndarray | None = None
    nonorthogonality_deg: np.ndarray | None = None
    sigma_nonorthogonality_deg: np.ndarray | None = None
    unobservable: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    iterations: int = 0
    converged: bool = True
    chi2_dof: float = float("nan")
    forgetting: float = 1.0
    phi: np.ndarray | None = None
    identified: np.ndarray | None = None
    noise_mm: np.ndarray | None = None
    sigma_noise_mm: np.ndarray | None = None
    left_out: np.ndarray | None = None
    left_out_notes: list = field(default_factory=list)

    def table(self) -> str:
        """Plain-text table of the identified parameters with their 1-sigma."""
        head = f"{'sensor':<8} {'theta_deg':>12} {'1sigma_deg':>11}"
        if self.model == "full":
            head += f" {'kx':>10} {'1sigma':>9} {'ky':>10} {'1sigma':>9}"
        if self.gain is not None:
            head += f" {'gain':>10} {'1sigma':>9}"
        if self.nonorthogonality_deg is not None:
            head += f" {'nonorth_deg':>11} {'1sigma':>9}"
        if self.settle_time_s is not None:
            head += f" {'settle_s':>9}"
        lines = [head]
        for i, s in enumerate(self.names):
            row = f"{s:<8} {self.misalignment_deg[i]:>12.5f} {self.sigma_misalignment_deg[i]:>11.5f}"
            if self.model == "full":
                row += (f" {self.scale[i, 0]:>10.6f} {self.sigma_scale[i, 0]:>9.2e}"
                        f" {self.scale[i, 1]:>10.6f} {self.sigma_scale[i, 1]:>9.2e}")
            if self.gain is not None:
                row += f" {self.gain[i]:>10.6f} {self.sigma_gain[i]:>9.2e}"
            if self.nonorthogonality_deg is not None:
                row += f" {self.nonorthogonality_deg[i]:>11.5f} {self.sigma_nonorthogonality_deg[i]:>9.5f}"
            if self.settle_time_s is not None:
                row += f" {self.settle_time_s[i]:>9.2f}"
            lines.append(row)
        return "\n".join(lines)

    def write_history_csv(self, path: str | os.PathLike) -> None:
        """Convergence history: ``t`` (or ``iteration``), per sensor ``<name>_theta_deg``,
        ``<name>_theta_sigma_deg`` and, for the full model, ``<name>_kx``, ``<name>_ky``
        (with their ``_sigma``)."""
        h = self.history
        cols, parts, fmts = [], [], []
        if h.t is not None:
            cols.append("t")
            parts.append(h.t[:, None])
            fmts.append(9)
        else:
            cols.append("iteration")
            parts.append(h.iteration[:, None].astype(float))
            fmts.append(0)
        for i, s in enumerate(self.names):
            cols.append(f"{s}_theta_deg")
            parts.append(h.misalignment_deg[:, i:i + 1])
            if h.sigma_misalignment_deg is not None:
                cols.append(f"{s}_theta_sigma_deg")
                parts.append(h.sigma_misalignment_deg[:, i:i + 1])
            if self.model == "full" and h.scale is not None:
                for a, ax in enumerate("xy"):
                    cols.append(f"{s}_k{ax}")
                    parts.append(h.scale[:, i, a:a + 1])
                    if h.sigma_scale is not None:
                        cols.append(f"{s}_k{ax}_sigma")
                        parts.append(h.sigma_scale[:, i, a:a + 1])
        fmts += [EXACT] * (len(cols) - len(fmts))
        write_csv(path, cols, np.hstack(parts), fmts)

    def write_summary_csv(self, path: str | os.PathLike) -> None:
        """One row per sensor: identified values, 1-sigma, settling time."""
        cols = ["sensor_index", "theta_deg", "theta_sigma_deg", "kx", "kx_sigma", "ky", "ky_sigma", "settle_s"]
        settle = self.settle_time_s if self.settle_time_s is not None else np.full(len(self.names), np.nan)
        data = np.column_stack([np.arange(1, len(self.names) + 1), self.misalignment_deg, self.sigma_misalignment_deg,
                                self.scale[:, 0], self.sigma_scale[:, 0], self.scale[:, 1], self.sigma_scale[:, 1],
                                settle])
        write_csv(path, cols, data, [0] + [EXACT] * (len(cols) - 1))


def settle_time(t: np.ndarray, values: np.ndarray, final: np.ndarray, band: np.ndarray,
                t_start: float) -> np.ndarray:
    """When each estimate enters ``final ± band`` for good.

    The settling time of sensor ``i`` is ``t[k] - t_start`` for the smallest ``k`` with
    ``|values[j, i] - final[i]| <= band[i]`` for every ``j >= k``.

    Parameters
    ----------
    t : (h,) s
    values : (h, N)
    final, band : (N,)
    t_start : float, s
        Start of the log (the beginning of its first interval).

    Returns
    -------
    (N,) s
    """
    outside = np.abs(values - final[None, :]) > band[None, :]
    h = len(t)
    # Index of the last sample outside the band (-1 if none), per sensor.
    last_out = np.where(outside.any(axis=0), h - 1 - np.argmax(outside[::-1], axis=0), -1)
    k = np.minimum(last_out + 1, h - 1)
    return t[k] - t_start


def _reference_arrays(reference, log: Log):
    """``(t, quat, source)`` from a path, a ``(t, quat)`` pair or an object with ``.t``/``.quat``."""
    if reference is None:
        return None
    if isinstance(reference, (str, os.PathLike)):
        t, q = read_attitude(reference)
        return t, q, os.fspath(reference)
    if hasattr(reference, "t") and hasattr(reference, "quat"):
        return np.asarray(reference.t, float), np.asarray(reference.quat, float), None
    try:
        t, q = reference
    except (TypeError, ValueError):
        raise TypeError("reference must be a path, a (t, quat) pair or an object with .t and .quat") from None
    return np.asarray(t, float), np.asarray(q, float), None


def _check_inputs(log: Log, layout: Layout):
    if log.n_sensors != layout.n_sensors:
        raise InputError(f"the log has {log.n_sensors} sensors, the layout {layout.n_sensors}", path=log.source)
    if log.names is not None and tuple(log.names) != tuple(layout.names):
        raise InputError("the log and the layout name the sensors differently; read the log with this layout",
                         path=log.source)
    if len(log) < 2:
        raise InputError("the log needs at least two rows to calibrate", path=log.source)


def reference_regression(log: Log, layout: Layout, t_ref, q_ref, w, *, model: str = "misalignment",
                         source: str | None = None, motion_model: str = "fixed-axis"):
    """The per-sensor linear regression the recursive method solves (module docstring).

    Parameters
    ----------
    log : Log
    layout : Layout
    t_ref, q_ref : (m,), (m, 4) reference attitude
    w : (n, N) weights of the readings, mm^-2 (:func:`~optosphere.calibration.weights.reading_weights`)
    model : {"misalignment", "full"}

    Returns
    -------
    A : (n, N, 2, p) regressors; y : (n, N, 2) reported readings, mm; w : (n, N) weights
    (0 where there is no reading or no reference increment); x0 : (N, p); P0 : (N, p, p).
    ``p = 2`` (``a, b``) or 4 (row-major ``E``).
    """
    phi, phi_ok = reference_increments(log, t_ref, q_ref, source=source, motion_model=motion_model)
    N = layout.n_sensors
    H = layout.sensitivity_mm()
    m = np.einsum("iak,nk->nia", H, np.where(phi_ok[:, None], phi, 0.0))  # ideal readings, mm
    y = log.counts / layout.counts_per_mm[None, :, None]  # reported readings, mm
    w = np.where(phi_ok[:, None], w, 0.0)
    theta0 = np.radians(layout.misalignment_deg)
    if model == "misalignment":
        # eq. 20 with the layout's (known) per-axis scale on the left: y = diag(k) A [a, b].
        A = layout.scale[None, :, :, None] * paper_regressor(m)
        x0 = np.stack([np.sin(theta0), np.cos(theta0)], -1)
    else:
        A = full_regressor(m)
        x0 = installation_matrix(theta0, layout.scale).reshape(N, 4)
    p = x0.shape[1]
    P0 = np.broadcast_to(P0_SIGMA**2 * np.eye(p), (N, p, p)).copy()
    return A, y, w, x0, P0


def _with_reference(log, layout, ref, model, forgetting, w, settle_band_deg, resid_w=None):
    # ref: (t_ref, q_ref, source, motion_model) -- the model says how the reference's rotations
    # relate to the sensors' integrated rates (docs/motion.md).
    t_ref, q_ref, src, mm = ref
    if resid_w is None:
        A, y, w, x0, P0 = reference_regression(log, layout, t_ref, q_ref, w, model=model, source=src, motion_model=mm)
    else:  # residuals also of the readings the fit leaves out (to re-admit them)
        A, y, resid_w, x0, P0 = reference_regression(log, layout, t_ref, q_ref, np.maximum(resid_w, w), model=model,
                                                     source=src, motion_model=mm)
        w = np.where(resid_w > 0, w, 0.0)
    N = layout.n_sensors
    p = x0.shape[1]
    stride = max(1, -(-len(log) // MAX_HISTORY))
    x, P, hist = rls_run(A, y, w, x0, P0, forgetting, history_stride=stride)

    out = {}
    hx, hP = hist.x, hist.P
    if forgetting < 1.0:
        # With forgetting P is the inverse of the discounted information, not the estimate's
        # covariance (that is the sandwich P D P, up to 1 + lambda smaller in variance): the
        # 1-sigma and the settling bands use the covariance.
        P, hP = forgetting_covariance(A, w, P, forgetting, hist.index, hP)
    if model == "misalignment":
        def theta_sigma(xs, Ps):
            a, b = xs[..., 0], xs[..., 1]
            r2 = a * a + b * b
            g = np.stack([b / r2, -a / r2], -1)  # d atan2(a, b)
            gr = np.stack([a, b], -1) / np.sqrt(r2)[..., None]  # d hypot(a, b)
            s_th = np.sqrt(np.einsum("...p,...pq,...q->...", g, Ps, g))
            s_gain = np.sqrt(np.einsum("...p,...pq,...q->...", gr, Ps, gr))
            return np.arctan2(a, b), s_th, np.sqrt(r2), s_gain

        th, s_th, gain, s_gain = theta_sigma(x, P)
        h_th, h_s, _, _ = theta_sigma(hx, hP)
        scale, s_scale = layout.scale.copy(), np.zeros((N, 2))
        # covariance of theta alone: d atan2(a, b) / d(a, b), (N, 1, 2)
        J = np.stack([np.stack([x[:, 1], -x[:, 0]], -1) / (x[:, 0] ** 2 + x[:, 1] ** 2)[:, None]], 1)
        cov_p = J @ P @ np.swapaxes(J, 1, 2)
        out.update(gain=gain, sigma_gain=s_gain)
        h_scale = h_sscale = None
    else:
        vals, jac = decompose_installation(x)
        C = jac @ P @ np.swapaxes(jac, 1, 2)  # (N, 4, 4) of (theta, kx, ky, delta)
        th, scale = vals[:, 0], vals[:, 1:3]
        s_all = np.sqrt(np.clip(np.diagonal(C, axis1=1, axis2=2), 0.0, None))
        s_th, s_scale = s_all[:, 0], s_all[:, 1:3]
        hv, hj = decompose_installation(hx)
        hC = np.einsum("...ij,...jk,...lk->...il", hj, hP, hj)
        hs = np.sqrt(np.clip(np.diagonal(hC, axis1=-2, axis2=-1), 0.0, None))
        h_th, h_s = hv[..., 0], hs[..., 0]
        h_scale, h_sscale = hv[..., 1:3], hs[..., 1:3]
        cov_p = C[:, :3, :3]
        out.update(nonorthogonality_deg=np.degrees(vals[:, 3]), sigma_nonorthogonality_deg=np.degrees(s_all[:, 3]))

    # Residuals with the final estimate: a check of the noise model (not with forgetting,
    # where the final estimate is meant to describe only the latest data).
    valid = (w > 0)
    seen = valid if resid_w is None else valid | (resid_w > 0)
    pred = np.einsum("niap,ip->nia", np.where(seen[:, :, None, None], A, 0.0), x)
    r = np.where(seen[:, :, None], np.where(seen[:, :, None], y, 0.0) - pred, 0.0)
    chi2 = float(np.einsum("ni,nia,nia->", w, r, r))
    dof = 2 * int(valid.sum()) - N * p if forgetting == 1.0 else 0
    q = cov_p.shape[1]
    cov_full = np.zeros((N * q, N * q))
    for i in range(N):
        cov_full[i * q:(i + 1) * q, i * q:(i + 1) * q] = cov_p[i]

    t_hist = log.t[hist.index]
    t_start = log.t[0] - log.dt[0]
    band = 3.0 * np.degrees(s_th) if settle_band_deg is None else np.full(N, float(settle_band_deg))
    settle = settle_time(t_hist, np.degrees(h_th), np.degrees(th), band, t_start)
    history = CalibrationHistory(t_hist, hist.index, np.degrees(h_th), np.degrees(h_s), h_scale, h_sscale)
    return dict(theta=th, sigma_theta=s_th, scale=scale, sigma_scale=s_scale, cov=cov_full, history=history,
                settle=settle, band=band, chi2_dof=chi2 / dof if dof > 0 else float("nan"), residual=r, params=p,
                **out)


def _self_residuals(y, w_all, layout, theta, scale, phi, w_fit):
    """Residuals of every reading with data, and the leverages of the fitted ones (self-calibration)."""
    B = installation_matrix(theta, scale) @ layout.sensitivity_mm()
    ok = np.isfinite(phi[:, 0])
    pred = np.einsum("iak,nk->nia", B, np.where(ok[:, None], phi, 0.0))
    seen = (w_all > 0) & ok[:, None]
    r = np.where(seen[:, :, None], np.where(seen[:, :, None], y, 0.0) - pred, 0.0)
    h = leverages(B, np.where(ok[:, None], w_fit, 0.0))
    return r, np.where(seen, w_all, 0.0), h


def _fit(log, layout, ref, model, forgetting, w_fit, w_all, settle_band_deg, max_iter, max_sigma):
    """One weighted fit; returns the fit's dict and the residuals of every reading with data
    (r (n, N, 2) mm, the weights they are judged with, the leverages or None)."""
    if ref is not None:
        r = _with_reference(log, layout, ref, model, forgetting, w_fit, settle_band_deg, resid_w=w_all)
        seen = np.any(r["residual"] != 0.0, axis=2) & (w_all > 0)
        return r, r["residual"], np.where(seen, w_all, 0.0), None
    y = log.counts / layout.counts_per_mm[None, :, None]
    sc = self_calibrate(y, w_fit, layout.sensitivity_mm(), np.radians(layout.misalignment_deg), layout.scale,
                        model=model, max_iter=max_iter, max_sigma=max_sigma, names=layout.names)
    res, wj, h = _self_residuals(y, w_all, layout, sc.theta_rad, sc.scale, sc.phi, w_fit)
    return sc, res, wj, h


#: Tail probability of the calibration's fault test on its own residuals, per reading and
#: per row (chi-square): healthy data lose this fraction, ~1e-4, to it.
P_FAULT = 1e-4


def _monitor_excluded(log, layout) -> np.ndarray:
    """(n, N) bool: readings the fault monitor excludes with ``layout`` (estimation's monitor)."""
    import warnings as _w

    from ..estimation import estimate

    with _w.catch_warnings():
        _w.simplefilter("ignore")
        track = estimate(log, layout, uncertainty=False, monitor=True)
    if track.excluded is None:
        return np.zeros(log.valid.shape, bool)
    bits = np.asarray(track.excluded, np.int64)
    return ((bits[:, None] >> np.arange(layout.n_sensors)[None, :]) & 1).astype(bool) & log.valid


#: Fraction of the readings whose verdict may still change when the robust fit stops.
SETTLE_READINGS = 5e-3
#: Largest fraction of a sensor's readings (or of the rows) the residual test may leave out
#: as outliers; beyond it the model does not fit (see :func:`_robust`).
MAX_OUTLIER_FRACTION = 0.05


def _robust(log, layout, ref, model, forgetting, w0, settle_band_deg, max_iter, max_sigma, estimate_noise,
            rounds: int = 4, misfit: list | None = None):
    """Readings to leave out and each sensor's noise, by refitting until they settle.

    Each round runs the fault monitor (:func:`optosphere.estimate`'s, with its window test
    for small persistent faults such as a sensor reporting zeros while the shell turns
    slowly) with the layout as calibrated so far and the noise measured so far, leaves out
    what it excludes, and adds the monitor's test on the calibration's own residuals: a
    reading beyond the chi-square(2) quantile ``1 - P_FAULT`` of its sensor's robust
    (median) scale, and with a reference a row whose readings together fail chi-square(2k)
    (the reference jumped: every sensor disagrees with it a little).  Then it refits.  Every
    reading is tested again in each round, so one left out by a poor first fit comes back.

    Returns ``(w_fit, noise_mm, left (n, N) bool, row_out (n,) bool, fit)``: the weights
    and the noise they assume, what was left out, and the fit with exactly those weights (or
    None if the rounds ran out before it settled).
    """
    from scipy.stats import chi2 as chi2_dist

    misfit = [] if misfit is None else misfit
    n, N = w0.shape
    noise = layout.reading_sigma_mm.copy()  # the whole reading noise (white and rounding)
    left = np.zeros((n, N), bool)
    row_out = np.zeros(n, bool)
    gaps = log.time_gaps() if ref is not None else np.zeros(n, bool)
    current = None  # no fit yet: the first round fits everything the weights admit
    for _ in range(rounds):
        mon = (_monitor_excluded(log, current.with_errors(noise_mm=white_noise(layout, noise, noise)[0]))
               if current is not None else np.zeros_like(left))
        w_scaled = w0 * (layout.reading_sigma_mm / noise)[None, :] ** 2
        w_fit = np.where(left | mon | row_out[:, None] | gaps[:, None], 0.0, w_scaled)
        fit, r, wj, h = _fit(log, layout, ref, model, forgetting, w_fit, w_scaled, settle_band_deg, max_iter, max_sigma)
        chi2 = wj * np.einsum("nia,nia->ni", r, r)
        use = wj > 0
        ne = noise_from_residuals(r, np.where(w_fit > 0, wj, 0.0), noise, h, p=P_FAULT)
        # With forgetting the final estimate describes only the latest data: the residuals of
        # older rows are no test of them (the monitor and the gaps still count).
        new_left = (robust_outliers(chi2, use & ~mon, P_FAULT) if forgetting == 1.0 else np.zeros_like(mon)) | mon
        new_rows = gaps.copy()
        if ref is not None and forgetting == 1.0:
            ratio2 = np.where(np.isfinite(ne.ratio), ne.ratio, 1.0) ** 2
            z = np.where(use & ~new_left, chi2 / ratio2[None, :], 0.0)
            k = (use & ~new_left).sum(axis=1)
            lim = np.where(k > 0, chi2_dist.isf(P_FAULT, np.maximum(2 * k, 1)), np.inf)
            new_rows |= z.sum(axis=1) > lim
        # Outliers are rare by definition.  When the test fails in many rows the residuals
        # are not noise with a few faults but a model that does not fit the whole log (a
        # mount that drifts during it, scale errors the model ignores): leaving those rows
        # out would only hide it, so nothing is left out for the residual test.
        res_left = new_left & ~mon
        frac = max(float(np.max(res_left.sum(axis=0) / np.maximum(use.sum(axis=0), 1))),
                   float(np.mean(new_rows & ~gaps)))
        if frac > MAX_OUTLIER_FRACTION:
            # Then the monitor's exclusions cannot be trusted either (its window test fails
            # on the same misfit): nothing is left out but the rows after jumps in t.
            misfit.append(frac)
            left, row_out = np.zeros_like(left), gaps.copy()
            noise = np.where(np.isfinite(ne.noise_mm), ne.noise_mm, noise) if estimate_noise else noise
            break
        new_noise = np.where(np.isfinite(ne.noise_mm), ne.noise_mm, noise) if estimate_noise else noise
        if isinstance(fit, dict):
            # The misalignment model's gain is the sensor's scale as the data show it: the
            # monitor must judge the readings with it, or it excludes the sensor whose scale
            # error the calibration is to report.
            theta, scale = fit["theta"], fit["scale"] * fit.get("gain", np.ones(N))[:, None]
        else:
            theta, scale = fit.theta_rad, fit.scale
        ok = np.isfinite(theta) & np.all(np.isfinite(scale) & (scale > 0.1) & (scale < 10.0), axis=1)
        current = layout.with_errors(misalignment_deg=np.where(ok, np.degrees(theta), layout.misalignment_deg),
                                     scale=np.where(ok[:, None], scale, layout.scale))
        # Settled when another fit would change nothing that matters: at most a few readings
        # (a false alarm's hold-off) and the noise by under 1 %.  The fit of this round, with
        # its weights, is then the result, and what it left out is what is reported.
        changed = int(np.count_nonzero(new_left != left)) + N * int(np.count_nonzero(new_rows != row_out))
        settled = changed <= SETTLE_READINGS * left.size and np.allclose(new_noise, noise, rtol=0.01, atol=0)
        if settled:
            # This round's fit used these very weights: it is the result (no refit).
            return w_fit, noise, *_split_rows(ref, w0, left, row_out), fit
        left, row_out, noise = new_left, new_rows, new_noise
    w_scaled = w0 * (layout.reading_sigma_mm / noise)[None, :] ** 2
    w_fit = np.where(left | row_out[:, None], 0.0, w_scaled)
    return w_fit, noise, *_split_rows(ref, w0, left, row_out), None


def _split_rows(ref, w0, left, row_out):
    """Readings left out per sensor, and whole rows (with a reference: every reading of the
    row out means the reference is at fault there, not the sensors)."""
    row_out = row_out.copy()
    if ref is not None:
        has = w0 > 0
        row_out |= has.any(axis=1) & (left | ~has).all(axis=1)
    return left & ~row_out[:, None], row_out


def _runs(rows: np.ndarray, limit: int = 3) -> tuple[str, int]:
    """``"rows 1500-1749, 2001"`` for sorted row indices (first ``limit`` runs), and the run count."""
    if len(rows) == 0:
        return "", 0
    breaks = np.flatnonzero(np.diff(rows) > 1)
    starts = np.r_[rows[0], rows[breaks + 1]]
    ends = np.r_[rows[breaks], rows[-1]]
    parts = [f"{a}" if a == b else f"{a}-{b}" for a, b in zip(starts[:limit], ends[:limit])]
    more = f" and {len(starts) - limit} more stretch(es)" if len(starts) > limit else ""
    return ", ".join(parts) + more, len(starts)


def _left_out_notes(log, names, left, row_out, gaps, ref=False) -> list[str]:
    notes = []
    t = log.t
    for i, s in enumerate(names):
        rows = np.flatnonzero(left[:, i])
        if len(rows):
            text, _ = _runs(rows)
            notes.append(f"sensor {s}: {len(rows)} reading(s) left out as faulty (rows {text}; t = {t[rows[0]]:.6g}"
                         f" .. {t[rows[-1]]:.6g} s): the fault monitor or the test of the fit's residuals found them "
                         "inconsistent with the other sensors" + (" and the reference" if ref else ""))
    g = np.flatnonzero(gaps)
    if len(g):
        notes.append(f"{len(g)} row(s) after a jump in t left out (rows {_runs(g)[0]}): the sensors missed part of "
                     "the rotation the reference shows there")
    rows = np.flatnonzero(row_out & ~gaps)
    if len(rows):
        notes.append(f"{len(rows)} row(s) left out where every sensor disagrees with the reference (rows "
                     f"{_runs(rows)[0]}): the reference attitude jumps there (a glitch of the reference)")
    return notes


def _ideal_from_reference(log, layout, ref) -> np.ndarray:
    """Ideal readings (n, N, 2) mm from the reference's increments (0 where unknown)."""
    t_ref, q_ref, src, mm = ref
    phi, ok = reference_increments(log, t_ref, q_ref, source=src, motion_model=mm)
    return np.einsum("iak,nk->nia", layout.sensitivity_mm(), np.where(ok[:, None], phi, 0.0))


#: Spread of a sensor's motion (smaller over larger eigenvalue of the scatter of its ideal
#: readings) below which it moved along one line only.
ONE_LINE = 1e-3


def _excitation_reasons(log, layout, m: np.ndarray, w: np.ndarray) -> list[str]:
    """Why each sensor's parameters may be undetermined, from the motion under it.

    ``m`` (n, N, 2): ideal readings, mm; ``w`` (n, N): weights.  The scatter ``sum w m m^T``
    is the information of the sensor's 2x2 reading matrix per row of it: small in every
    direction = its surface hardly moved; small in one = it moved along one line only, so
    its turn and its two scales cannot be told apart (only their effect along that line).
    """
    out = []
    for i in range(layout.n_sensors):
        S = np.einsum("n,na,nb->ab", w[:, i], m[:, i], m[:, i])
        ev = np.linalg.eigvalsh(S)
        travel_mm = float(np.sum(np.linalg.norm(m[:, i], axis=1)[w[:, i] > 0]))
        if ev[-1] < 1e4:  # less than ~1e-2 relative precision of anything: hardly any motion
            out.append(f"its surface hardly moved ({travel_mm:.3g} mm of travel in the log)")
        elif ev[0] < ONE_LINE * ev[-1]:
            out.append("its surface moved along one line only (the shell turned about one axis): the log shows its "
                       "reading along that line, not its turn and both scales; turn the shell about other axes too")
        else:
            out.append("the motion does not excite it enough; turn the shell about several axes, faster or longer")
    return out


def _self_history(y, w, layout, model, max_sigma, points, final, log) -> CalibrationHistory:
    """History of the self-calibration over time: the estimate from the first k rows."""
    n = len(log)
    N = layout.n_sensors
    q = len(PARAM_KINDS[model])
    ends = np.unique(np.clip(np.round(np.linspace(0, n, points + 1)[1:]).astype(int), 1, n))
    th, sg, sc = prefix_history(y, w, layout.sensitivity_mm(), final, ends, model=model, max_sigma=max_sigma)
    sg = sg.reshape(len(ends), N, q)
    full = q == 3
    return CalibrationHistory(log.t[ends - 1], ends - 1, np.degrees(th), np.degrees(sg[:, :, 0]),
                              sc if full else None, sg[:, :, 1:3] if full else None)


def calibrate_report(log: Log, layout: Layout, reference=None, *, model: str = "misalignment",
                     forgetting: float = 1.0, squal_full: float = SQUAL_FULL, squal_min: float = SQUAL_MIN,
                     max_sigma: float = 0.01, settle_band_deg: float | None = None,
                     max_iter: int = 25, self_history: int = 0, robust: bool = True,
                     estimate_noise: bool = True, check_mounting: bool = True,
                     motion_model: str | None = None) -> CalibrationResult:
    """Identify the sensors' installation errors; everything that was found.

    Parameters
    ----------
    log : Log
        Counts, shape (n, N, 2), in ``layout``'s sensor order.
    layout : Layout
        The designed instrument; its misalignment and scale are the starting values (and,
        without a reference, the gauge's reference for what cannot be identified).
    reference : path, (t, quat) or object with ``.t`` and ``.quat``, optional
        Reference attitude (docs/conventions.md §3); None: from the sensors' redundancy alone.
    model : {"misalignment", "full"}
        ``misalignment``: ``theta_i`` only, the scale taken from the layout (the paper's).
        ``full``: ``theta_i, kx_i, ky_i`` (docs/conventions.md §2).
    forgetting : float in (0, 1]
        RLS forgetting factor (reference method only): the estimate follows a slowly
        drifting mount with a memory of about ``1 / (1 - forgetting)`` samples.
    squal_full, squal_min : float
        Surface-quality weighting, see :func:`~optosphere.calibration.weights.reading_weights`.
    max_sigma : float
        A parameter (direction) whose 1-sigma would exceed this (rad; relative for scale)
        is reported as unobservable and kept at the layout's value.
    settle_band_deg : float, optional
        Band of the settling time; default ``3 sigma`` of each sensor's final estimate.
    max_iter : int
        Gauss-Newton iterations without a reference.
    self_history : int
        Without a reference: also give the estimate from the first ``k / self_history`` of
        the log for ``k = 1..self_history`` (one Gauss-Newton step from the final solution
        with those rows, :func:`~optosphere.calibration.selfcal.prefix_history`; about one more
        iteration's cost), hence a history over time and settling times like the
        recursive method's.  0 (the default) records the Gauss-Newton iterations only.
    robust : bool
        Leave out faulty readings (the monitor's chi-square test on the calibration's own
        residuals: a sensor reporting zeros, a glitch of the reference) and, with a
        reference, the rows after a jump in ``t``; refit until that settles.  The result's
        ``left_out`` and ``left_out_notes`` say what was left out.
    estimate_noise : bool
        Measure each sensor's noise from the residuals, weight the fit with it, and write
        it (with its 1-sigma) into the calibrated layout.
    check_mounting : bool
        First look for gross mounting mistakes (swapped or sign-flipped axes, 90/180 deg
        turns, mirrored sensors, a wrong counts_per_mm;
        :func:`~optosphere.calibration.mounting.detect_mounting_errors`) and refuse with
        what to change in the layout: the fine calibration cannot represent them.
        With a reference: how the reference's rotation vectors relate to what the sensors
        measure (their integrated rates, docs/motion.md); ``"continuous"`` removes the coning
        term, so that continuous motion does not bias the identification.  Default: the
        log's own model (``"fixed-axis"`` for a simulation of the paper's steps), else
        ``"continuous"``.  Without a reference every sensor sees the same integrated rate
        and the model does not matter.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    InputError
        A gross mounting mistake (``check_mounting``), or input that does not fit.
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    _check_inputs(log, layout)
    ref = _reference_arrays(reference, log)
    if ref is not None:
        mm = motion_model or getattr(log, "motion_model", None) or "continuous"
        coning.motion_code(mm)  # a clear error for an unknown model
        ref = (*ref, mm)
    if ref is None and forgetting != 1.0:
        raise ValueError("the forgetting factor applies to the recursive method with a reference")
    w = reading_weights(log, layout, squal_full=squal_full, squal_min=squal_min)
    N = layout.n_sensors
    if check_mounting:
        mistakes = detect_mounting_errors(log, layout, ref, w)
        if mistakes:
            raise InputError("gross mounting mistake(s) found from the data, before any fine calibration: "
                             + "; ".join(m.message for m in mistakes) + "; correct the layout (or the wiring) and "
                             "calibrate again", path=layout.source)
    left = np.zeros(w.shape, bool)
    row_out = np.zeros(len(log), bool)
    noise = layout.reading_sigma_mm
    w_data = w
    if robust or estimate_noise:
        misfit: list = []
        w, noise, left, row_out, done = _robust(log, layout, ref, model, forgetting, w, settle_band_deg, max_iter,
                                                max_sigma, estimate_noise and forgetting == 1.0,
                                                rounds=4 if robust else 1, misfit=misfit)
        if misfit and robust:
            left_misfit = (f"the residuals fail the fault test in {100 * misfit[0]:.0f} % of the rows: not a few "
                           "faults but a model that does not fit the whole log (a mount drifting during it: "
                           "--forgetting; scale errors: --model full); nothing was left out for it")
        else:
            left_misfit = None
        if not robust:
            w = w_data * (layout.reading_sigma_mm / noise)[None, :] ** 2
            left[:] = False
            row_out[:] = False
            done = None
    else:
        done = None
        left_misfit = None
    gaps = log.time_gaps() if ref is not None and robust else np.zeros(len(log), bool)
    left_notes = _left_out_notes(log, layout.names, left, row_out, gaps, ref is not None)
    warnings: list[str] = [left_misfit] if left_misfit else []
    unobservable: list[str] = []
    extra = {}
    if ref is not None:
        r = done if done is not None else _with_reference(log, layout, ref, model, forgetting, w, settle_band_deg)
        if done is not None:  # its residuals cover the readings left out too: judge the fitted ones
            r = dict(r, residual=np.where((w > 0)[:, :, None], r["residual"], 0.0))
        if estimate_noise:
            ne = noise_from_residuals(r["residual"], w, noise, None, params_per_sensor=r["params"], p=None)
        th, s_th, scale, s_scale = r["theta"], r["sigma_theta"], r["scale"], r["sigma_scale"]
        # Parameters the log cannot tell: keep the layout's, and say why (the excitation).
        why = _excitation_reasons(log, layout, _ideal_from_reference(log, layout, ref), w)
        bad_t = ~(s_th <= max_sigma)
        bad_k = ~(s_scale <= max_sigma) if model == "full" else np.zeros((N, 2), bool)
        for i in np.flatnonzero(bad_t | bad_k.any(axis=1)):
            unobservable.append(
                f"sensor {layout.names[i]}: the log does not determine its "
                f"{'misalignment' if bad_t[i] else 'scale'} (1σ = {np.degrees(s_th[i]):.3g} deg, "
                f"scale 1σ = {s_scale[i].max():.3g}): {why[i]}; kept the layout's values")
        th = np.where(bad_t, np.radians(layout.misalignment_deg), th)
        scale = np.where(bad_k, layout.scale, scale)
        history, settle, band, chi2 = r["history"], r["settle"], r["band"], r["chi2_dof"]
        cov = r["cov"]
        if "gain" in r:
            extra.update(gain=r["gain"], sigma_gain=r["sigma_gain"])
            off = np.abs(r["gain"] - 1.0)
            for i in np.flatnonzero((off > 5 * r["sigma_gain"]) & (off > 1e-3) & ~bad_t):
                warnings.append(f"sensor {layout.names[i]}: reads {100 * (r['gain'][i] - 1):+.3f} % "
                                f"(±{100 * r['sigma_gain'][i]:.3f} %) more than its scale predicts; "
                                "consider the full model (--model full)")
        if "nonorthogonality_deg" in r:
            extra.update(nonorthogonality_deg=r["nonorthogonality_deg"],
                         sigma_nonorthogonality_deg=r["sigma_nonorthogonality_deg"])
            d, sd = r["nonorthogonality_deg"], r["sigma_nonorthogonality_deg"]
            for i in np.flatnonzero((np.abs(d) > 5 * sd) & (np.abs(d) > 0.01)):
                warnings.append(f"sensor {layout.names[i]}: its axes are {d[i]:+.4f} deg (±{sd[i]:.4f}) from "
                                "perpendicular, which the model of docs/conventions.md §2 cannot represent; theta is their mean turn")
        method, iterations, converged, phi = "reference", 0, True, None
    else:
        y = log.counts / layout.counts_per_mm[None, :, None]
        sc = done if done is not None else self_calibrate(
            y, w, layout.sensitivity_mm(), np.radians(layout.misalignment_deg), layout.scale, model=model,
            max_iter=max_iter, max_sigma=max_sigma, names=layout.names)
        q = len(PARAM_KINDS[model])
        s = np.sqrt(np.clip(np.diag(sc.cov), 0.0, None)).reshape(N, q)
        th, s_th = sc.theta_rad, s[:, 0]
        scale = sc.scale
        s_scale = s[:, 1:3] if q == 3 else np.zeros((N, 2))
        cov, chi2, phi = sc.cov, sc.chi2_dof, sc.phi
        if estimate_noise:
            res, wj, h = _self_residuals(y, w, layout, sc.theta_rad, sc.scale, sc.phi, w)
            ne = noise_from_residuals(res, wj, noise, h, params_per_sensor=q, p=None)
        unobservable = list(sc.unobservable)
        weak = (s > max_sigma).any(axis=1)
        if weak.any():
            ok = np.isfinite(sc.phi[:, 0])
            m = np.einsum("iak,nk->nia", layout.sensitivity_mm(), np.where(ok[:, None], sc.phi, 0.0))
            why = _excitation_reasons(log, layout, m, np.where(ok[:, None], w, 0.0))
        for i in np.flatnonzero(weak):
            what = ", ".join(f"{k} (1σ {np.degrees(v):.3g} deg)" if k == "theta" else f"{k} (1σ {v:.3g})"
                             for k, v in zip(PARAM_KINDS[model], s[i]) if v > max_sigma)
            # The gauge holds only the undetermined *combinations* at the layout's values; the
            # values written are the data's along the rest, so say that, not "kept".
            unobservable.append(f"sensor {layout.names[i]}: {what} only weakly determined: {why[i]}; written as "
                                f"estimated (theta {np.degrees(th[i]):.3g} deg, layout {layout.misalignment_deg[i]:.3g})"
                                " with that 1σ, the undetermined combinations held at the layout's values")
        iterations, converged = sc.iterations, sc.converged
        if not converged:
            warnings.append(f"Gauss-Newton did not converge in {max_iter} iterations; the result is the last iterate")
        settle = band = None
        if self_history > 0:
            history = _self_history(y, w, layout, model, max_sigma, self_history, sc, log)
            band = 3.0 * np.degrees(s_th) if settle_band_deg is None else np.full(N, float(settle_band_deg))
            settle = settle_time(history.t, history.misalignment_deg, np.degrees(th), band, log.t[0] - log.dt[0])
        else:
            it = np.arange(len(sc.history_theta_rad))
            history = CalibrationHistory(None, it, np.degrees(sc.history_theta_rad), None,
                                         sc.history_scale if q == 3 else None, None)
        method = "self"
    hint = " or scale errors the misalignment model ignores (try the full model)" if model == "misalignment" else ""
    noise_out = sigma_noise = None
    if estimate_noise and forgetting == 1.0:  # with forgetting the final fit describes only the latest data
        known = np.isfinite(ne.noise_mm)
        reading = np.where(known, ne.noise_mm, layout.reading_sigma_mm)
        ratio = reading / layout.reading_sigma_mm
        # The layout's noise_mm is the white part; its rounding part stays as the layout has it.
        noise_out, sigma_noise = white_noise(layout, np.where(known, ne.noise_mm, np.nan), ne.sigma_mm)
        for i in np.flatnonzero(known & ((ratio > 1.2) | (ratio < 1 / 1.2))):
            why = " (a wrong noise_mm" + (hint + ")" if ratio[i] > 1 else ")")
            warnings.append(f"sensor {layout.names[i]}: its reading noise is {ratio[i]:.3g} times the layout's "
                            f"({reading[i]:.3g} ± {ne.sigma_mm[i]:.2g} mm measured, {layout.reading_sigma_mm[i]:.3g} from "
                            f"the layout's noise_mm){why}; the calibrated layout carries the measured noise_mm "
                            f"({noise_out[i]:.3g} mm white)")
    elif np.isfinite(chi2) and not 0.67 < chi2 < 1.5:
        warnings.append(f"the residuals are {np.sqrt(chi2):.3g} times what noise_mm predicts: a wrong noise_mm in the "
                        f"layout{hint}; the 1σ values assume the noise and sensor models are right")
    names = layout.names
    kinds = ("theta",) if model == "misalignment" else ("theta", "kx", "ky")
    cal = layout.with_errors(misalignment_deg=np.degrees(th), scale=scale,
                             name=(layout.name + "-calibrated") if layout.name else "calibrated",
                             noise_mm=noise_out, noise_mm_sigma=sigma_noise,
                             calibration_cov=_calibration_cov(cov, N, len(kinds), np.degrees(s_th), s_scale, max_sigma,
                                                              layout))
    return CalibrationResult(
        layout=cal, design=layout, model=model, method=method, names=names,
        misalignment_deg=np.degrees(th), sigma_misalignment_deg=np.degrees(s_th), scale=np.array(scale),
        sigma_scale=np.array(s_scale), cov=cov, param_names=[f"{s}.{k}" for s in names for k in kinds],
        history=history, settle_time_s=settle, settle_band_deg=band, unobservable=unobservable,
        warnings=warnings, iterations=iterations, converged=converged, chi2_dof=chi2, forgetting=forgetting,
        phi=phi, identified=_identified(s_th, s_scale, model, max_sigma), noise_mm=noise_out,
        sigma_noise_mm=sigma_noise, left_out=left | row_out[:, None], left_out_notes=left_notes, **extra,
    )


def _calibration_cov(cov: np.ndarray, N: int, q: int, sigma_theta_deg, sigma_scale, max_sigma: float,
                     before: Layout) -> np.ndarray:
    """The calibrated layout's ``calibration_cov`` of ``(misalignment_deg, kx, ky)`` from the
    calibration's covariance ``cov`` (N q, N q) of ``(theta rad[, kx, ky])`` per sensor (the
    Cramér-Rao bound): (3N, 3N) with the terms between sensors when it has them (a
    self-calibration: the sensors' parameters are correlated through the increments they
    share, and leaving that out makes the attitude's 1-sigma wrong, too small along some
    combinations, too large along others), else its (N, 3, 3) blocks (with a reference each
    sensor is fitted on its own).  A parameter the log did not determine keeps the layout's
    value and the layout's covariance of it (0 if it had none), uncorrelated with the
    identified ones; with the misalignment model the scale is the layout's, and so is its
    covariance."""
    out = np.zeros((3 * N, 3 * N))
    if before.calibration_cov_full is not None:
        out[:] = before.calibration_cov_full
    elif before.calibration_cov is not None:
        for i in range(N):
            out[3 * i:3 * i + 3, 3 * i:3 * i + 3] = before.calibration_cov[i]
    to_deg = np.tile(np.array([np.degrees(1.0), 1.0, 1.0])[:q], N)
    c = cov * np.outer(to_deg, to_deg)
    keep = [(i, p) for i in range(N) for p in range(q)
            if (sigma_theta_deg[i] <= np.degrees(max_sigma) if p == 0 else np.asarray(sigma_scale[i])[p - 1] <= max_sigma)]
    g = np.array([3 * i + p for i, p in keep], dtype=int)  # rows of the output
    k = np.array([q * i + p for i, p in keep], dtype=int)  # rows of cov
    # The identified parameters' covariance replaces the layout's (and their correlation with
    # the rest, which calibration did not estimate, is dropped).
    out[g, :] = 0.0
    out[:, g] = 0.0
    out[np.ix_(g, g)] = c[np.ix_(k, k)]
    out = 0.5 * (out + out.T)
    blocks = np.kron(np.eye(N), np.ones((3, 3))) > 0
    if not np.any(out[~blocks]):
        return np.array([out[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(N)])
    return out


def _identified(sigma_theta_rad, sigma_scale, model: str, max_sigma: float) -> np.ndarray:
    ok = np.asarray(sigma_theta_rad) <= max_sigma
    if model == "full":
        ok &= (np.asarray(sigma_scale) <= max_sigma).all(axis=1)
    return ok


def calibrate(log: Log, layout: Layout, reference=None, *, model: str = "misalignment",
              full_output: bool = False, **kwargs):
    """The layout with the identified installation errors filled in (docs/conventions.md §5).

    Same parameters as :func:`calibrate_report`; with ``full_output=True`` returns its
    :class:`CalibrationResult` instead of just the layout.

    >>> import optosphere as osp
    >>> design = osp.Layout.octant()
    >>> built = design.with_errors(misalignment_deg=[3.1, 3.2, 3.3, 3.4, 3.5, 3.6, 3.7, 3.8])
    >>> sim = osp.simulate(design, truth_layout=built, duration_s=20.0, seed=1)
    >>> cal = osp.calibrate(sim.log, design, reference=(sim.t, sim.quat))
    >>> bool(abs(cal.misalignment_deg - built.misalignment_deg).max() < 0.02)
    True
    """
    res = calibrate_report(log, layout, reference, model=model, **kwargs)
    return res if full_output else res.layout
