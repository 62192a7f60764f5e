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
from .reference import reference_increments
from .rls import forgetting_covariance, rls_run
from .selfcal import MODELS, PARAM_KINDS, prefix_history, self_calibrate
from ..geometry.sensor_model import decompose_installation, full_regressor, installation_matrix, paper_regressor
from .weights import SQUAL_FULL, SQUAL_MIN, reading_weights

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
                         source: str | None = None):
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
    phi, phi_ok = reference_increments(log, t_ref, q_ref, source=source)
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


def _with_reference(log, layout, ref, model, forgetting, w, settle_band_deg):
    t_ref, q_ref, src = ref
    A, y, w, x0, P0 = reference_regression(log, layout, t_ref, q_ref, w, model=model, source=src)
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
    pred = np.einsum("niap,ip->nia", np.where(valid[:, :, None, None], A, 0.0), x)
    r = np.where(valid[:, :, None], y - pred, 0.0)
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
                settle=settle, band=band, chi2_dof=chi2 / dof if dof > 0 else float("nan"), **out)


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
                     max_iter: int = 25, self_history: int = 0) -> CalibrationResult:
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

    Returns
    -------
    CalibrationResult
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    _check_inputs(log, layout)
    ref = _reference_arrays(reference, log)
    if ref is None and forgetting != 1.0:
        raise ValueError("the forgetting factor applies to the recursive method with a reference")
    w = reading_weights(log, layout, squal_full=squal_full, squal_min=squal_min)
    N = layout.n_sensors
    warnings: list[str] = []
    unobservable: list[str] = []
    extra = {}
    if ref is not None:
        r = _with_reference(log, layout, ref, model, forgetting, w, settle_band_deg)
        th, s_th, scale, s_scale = r["theta"], r["sigma_theta"], r["scale"], r["sigma_scale"]
        # Parameters the log cannot tell (a sensor whose surface hardly moved): keep the layout's.
        bad_t = ~(s_th <= max_sigma)
        bad_k = ~(s_scale <= max_sigma) if model == "full" else np.zeros((N, 2), bool)
        for i in np.flatnonzero(bad_t | bad_k.any(axis=1)):
            unobservable.append(
                f"sensor {layout.names[i]}: the log does not determine its "
                f"{'misalignment' if bad_t[i] else 'scale'} (1σ = {np.degrees(s_th[i]):.3g} deg, "
                f"scale 1σ = {s_scale[i].max():.3g}); its surface hardly moved: kept the layout's values")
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
        sc = self_calibrate(y, w, layout.sensitivity_mm(), np.radians(layout.misalignment_deg), layout.scale,
                            model=model, max_iter=max_iter, max_sigma=max_sigma, names=layout.names)
        q = len(PARAM_KINDS[model])
        s = np.sqrt(np.clip(np.diag(sc.cov), 0.0, None)).reshape(N, q)
        th, s_th = sc.theta_rad, s[:, 0]
        scale = sc.scale
        s_scale = s[:, 1:3] if q == 3 else np.zeros((N, 2))
        cov, chi2, phi = sc.cov, sc.chi2_dof, sc.phi
        unobservable = list(sc.unobservable)
        for i in np.flatnonzero((s > max_sigma).any(axis=1)):
            what = ", ".join(f"{k} (1σ {np.degrees(v):.3g} deg)" if k == "theta" else f"{k} (1σ {v:.3g})"
                             for k, v in zip(PARAM_KINDS[model], s[i]) if v > max_sigma)
            unobservable.append(f"sensor {layout.names[i]}: {what} not determined by this log and layout: "
                                "kept near the layout's value")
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
    if np.isfinite(chi2) and not 0.67 < chi2 < 1.5:
        hint = " or scale errors the misalignment model ignores (try the full model)" if model == "misalignment" else ""
        warnings.append(f"the residuals are {np.sqrt(chi2):.3g} times what noise_mm predicts: a wrong noise_mm in the "
                        f"layout{hint}; the 1σ values assume the noise and sensor models are right")
    names = layout.names
    kinds = ("theta",) if model == "misalignment" else ("theta", "kx", "ky")
    cal = layout.with_errors(misalignment_deg=np.degrees(th), scale=scale,
                             name=(layout.name + "-calibrated") if layout.name else "calibrated",
                             calibration_cov=_per_sensor_cov(cov, N, len(kinds), np.degrees(s_th), s_scale, max_sigma,
                                                             layout.calibration_cov))
    return CalibrationResult(
        layout=cal, design=layout, model=model, method=method, names=names,
        misalignment_deg=np.degrees(th), sigma_misalignment_deg=np.degrees(s_th), scale=np.array(scale),
        sigma_scale=np.array(s_scale), cov=cov, param_names=[f"{s}.{k}" for s in names for k in kinds],
        history=history, settle_time_s=settle, settle_band_deg=band, unobservable=unobservable,
        warnings=warnings, iterations=iterations, converged=converged, chi2_dof=chi2, forgetting=forgetting,
        phi=phi, identified=_identified(s_th, s_scale, model, max_sigma), **extra,
    )


def _per_sensor_cov(cov: np.ndarray, N: int, q: int, sigma_theta_deg, sigma_scale, max_sigma: float,
                    before: np.ndarray | None) -> np.ndarray:
    """The calibrated layout's ``calibration_cov`` (N, 3, 3) of ``(misalignment_deg, kx, ky)``
    from the calibration's covariance ``cov`` (N q, N q) of ``(theta rad[, kx, ky])`` per
    sensor: its diagonal blocks (Cramér-Rao bound).  A parameter the log did not determine
    keeps the layout's value and the layout's covariance of it (0 if it had none); with the
    misalignment model the scale is the layout's, and so is its covariance."""
    out = np.zeros((N, 3, 3)) if before is None else np.array(before, float)
    to_deg = np.array([np.degrees(1.0), 1.0, 1.0])[:q]
    for i in range(N):
        b = cov[i * q:(i + 1) * q, i * q:(i + 1) * q] * np.outer(to_deg, to_deg)
        keep = np.r_[sigma_theta_deg[i] <= np.degrees(max_sigma), (np.asarray(sigma_scale[i]) <= max_sigma)][:q]
        idx = np.flatnonzero(keep)
        # The identified parameters' block replaces the layout's (and their correlation with
        # the rest, which calibration did not estimate, is dropped).
        out[i, idx, :] = 0.0
        out[i, :, idx] = 0.0
        out[i][np.ix_(idx, idx)] = b[np.ix_(idx, idx)]
    return 0.5 * (out + np.swapaxes(out, 1, 2))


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
