"""Counts -> increments -> attitude, with uncertainty (paper Section 2, SPEC §1-2).

This is the NumPy reference implementation: every step is vectorised over samples.

1. Per sample, the weighted least-squares increment ``phi_c`` (paper eq. 7) from the
   sensors that gave a reading; the gain matrix depends only on which sensors did, so
   it is computed once per pattern of valid sensors.
2. The quaternion chain ``q_n = q(phi_n) ⊗ q_(n-1)`` (eq. 8-15 as in SPEC §1).
3. Euler angles Z-Y-X and their 1-sigma, from the increments' covariances.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, replace

import numpy as np

from .files import Log, write_attitude
from .layout import Layout
from .monitor import FLAG_ALARM, FLAG_UNRESOLVED, MonitorConfig, RedundancyWarning, redundancy, run_monitor, warn_unresolved
from .rotation import (
    euler_zyx_jacobian_inv,
    quat_as_euler_zyx_deg,
    quat_as_matrix,
    quat_chain,
    quat_from_rotvec,
)

__all__ = ["Track", "IncrementSolver", "estimate", "attitude_covariance"]

#: Flag bit: this row's increment could not be solved (too few sensors to see all axes);
#: its attitude is NaN and the chain carries on as if the shell had not turned.
FLAG_UNSOLVED = 1
#: Flag bit: an earlier row was unsolved, so this attitude lacks that interval's unknown
#: rotation and its 1-sigma covers only what was measured (set on every later row).
FLAG_AFTER_GAP = 32

_SINGULAR = 1e-10
MAX_INCREMENT_RAD = np.pi  # largest plausible increment per sample (csrc: OSP_MAX_INCREMENT_RAD)  # smallest/largest eigenvalue below which a row's increment is unobservable


class IncrementSolver:
    """Weighted least-squares increments of a layout (paper eq. 5-7).

    ``phi_c = (B^T W B)^-1 B^T W m``, with ``B_i = E_i H_i`` the reading matrix that
    includes the calibration (misalignment and scale, SPEC §2), ``m_i = c_i /
    counts_per_mm_i`` and ``W_i = 1/noise_mm_i^2``.  Gains are cached per pattern of
    sensors with a reading, so rows where some sensors are missing cost no more.

    Parameters
    ----------
    layout : Layout
    """

    def __init__(self, layout: Layout):
        self.layout = layout
        n = layout.n_sensors
        if n > 62:
            raise ValueError("at most 62 sensors")  # the pattern key is an int64 bit mask
        B = layout.reading_matrix_mm()  # (N, 2, 3) mm/rad
        self._B_counts = B * layout.counts_per_mm[:, None, None]  # counts/rad
        self._w_counts = 1.0 / (layout.noise_mm * layout.counts_per_mm) ** 2  # 1/count^2
        self._scale = np.linalg.eigvalsh(layout.information())[-1]
        self._cache: dict[int, tuple[np.ndarray, np.ndarray] | None] = {}

    def gain(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Gain and covariance for the sensors in ``mask`` (N,) bool.

        Returns
        -------
        (L, P) or None
            ``L`` (3, 2N), rad per count, zero columns for missing sensors, so that
            ``phi_c = L @ counts.ravel()``; ``P`` (3, 3), the increment covariance in
            rad^2.  None if those sensors cannot observe all three axes.
        """
        mask = np.asarray(mask, bool)
        key = int(np.dot(mask.astype(np.int64), 1 << np.arange(len(mask), dtype=np.int64)))
        if key not in self._cache:
            w = np.where(mask, self._w_counts, 0.0)
            Bw = self._B_counts * w[:, None, None]
            info = np.einsum("iak,ial->kl", Bw, self._B_counts)
            ev = np.linalg.eigvalsh(info)
            if ev[0] <= _SINGULAR * self._scale:
                self._cache[key] = None
            else:
                P = np.linalg.inv(info)
                L = P @ Bw.reshape(-1, 3).T
                self._cache[key] = (L, 0.5 * (P + P.T))
        return self._cache[key]

    def solve(self, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Increments of all rows.

        Parameters
        ----------
        counts : ndarray, shape (n, N, 2), NaN where a sensor gave no reading

        Returns
        -------
        phi_c : (n, 3) rad, NaN in unsolved rows
        pattern : (n,) int, index into ``covariances`` (-1 for unsolved rows)
        covariances : (k, 3, 3) rad^2, one per distinct pattern of valid sensors
        n_used : (n,) int, sensors used in each row
        """
        counts = np.asarray(counts, float)
        n, N, _ = counts.shape
        valid = ~np.isnan(counts[:, :, 0])
        n_used = valid.sum(axis=1)
        flat = np.where(np.isnan(counts), 0.0, counts).reshape(n, 2 * N)
        phi = np.full((n, 3), np.nan)
        pattern = np.full(n, -1, dtype=np.int64)
        keys = valid.astype(np.int64) @ (1 << np.arange(N, dtype=np.int64))
        uniq, inverse = np.unique(keys, return_inverse=True)
        covs = []
        for k, key in enumerate(uniq):
            mask = ((int(key) >> np.arange(N)) & 1).astype(bool)
            g = self.gain(mask)
            if g is None:
                continue
            rows = inverse == k if len(uniq) > 1 else slice(None)
            L, P = g
            phi[rows] = flat[rows] @ L.T
            pattern[rows] = len(covs)
            covs.append(P)
        # More than half a turn per sample cannot come from motion the sensors follow: it
        # comes from corrupted counts, and is unsolved rather than let into the attitude
        # (the C core's OSP_MAX_INCREMENT_RAD).
        absurd = ~(np.einsum("ni,ni->n", phi, phi) <= MAX_INCREMENT_RAD**2) & (pattern >= 0)
        if absurd.any():
            phi[absurd] = np.nan
            pattern[absurd] = -1
        covariances = np.array(covs) if covs else np.zeros((0, 3, 3))
        return phi, pattern, covariances, n_used


def attitude_covariance(quat: np.ndarray, pattern: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Covariance of the attitude error in C, rad^2, shape (n, 3, 3).

    With the estimate written ``R̂_n = R_n Exp(eps_n)``, ``eps_n = eps_(n-1) + R_n^T dphi_n``
    (first order), so the shell-frame covariance is a cumulative sum that needs no loop:
    ``P_S,n = sum_k R_k^T Q_k R_k`` and ``P_C,n = R_n P_S,n R_n^T``.  Unsolved rows add
    nothing (their unknown rotation is flagged instead).  ``quat`` must be finite (the
    chain before unsolved rows are blanked).
    """
    R = quat_as_matrix(quat)
    Q = np.zeros((len(quat), 3, 3))
    ok = pattern >= 0
    Q[ok] = covariances[pattern[ok]]
    Rt = np.swapaxes(R, 1, 2)
    PS = np.cumsum(Rt @ Q @ R, axis=0)
    return R @ PS @ Rt


@dataclass(frozen=True, eq=False)
class Track:
    """The shell's attitude for every log row.

    Attributes
    ----------
    t : (n,) s
    quat : (n, 4)
        Attitude ``q`` (C axes -> S axes, SPEC §1), w first, ``w >= 0``; NaN in unsolved rows.
    euler_deg : (n, 3)
        ``[psi_z, psi_y, psi_x]``, Z-Y-X, degrees.
    phi_c : (n, 3)
        Increment of each interval, rotation vector in C, rad (NaN where unsolved).
    cov_c : (n, 3, 3) or None
        Attitude error covariance, rotation vector in C, rad^2.
    sigma_euler_deg : (n, 3) or None
        1-sigma of ``euler_deg`` (inf at gimbal lock).
    n_used : (n,) int
        Sensors that contributed to the row.
    flags : (n,) int
        Bit 0 (``FLAG_UNSOLVED``): the increment could not be solved; 32
        (``FLAG_AFTER_GAP``): an earlier row was unsolved, the attitude lacks its rotation
        and ``cov_c`` does not cover it; the monitor's bits
        (:mod:`optosphere.monitor`): 2 ``FLAG_ALARM`` (residual test failed, a fault was
        detected), 4 ``FLAG_UNRESOLVED`` (still failing after exclusion: attitude suspect),
        8 ``FLAG_UNMONITORED`` (too few sensors for a test).
    chi2 : (n,) or None
        Weighted residual statistic of the sensors used (chi-square with ``chi2_dof``
        degrees of freedom without faults); None without monitoring.
    chi2_dof : (n,) int or None
        Its degrees of freedom, ``2 n_used - 3``.
    excluded : (n,) int or None
        Bit mask of the sensors the monitor excluded (bit i = the layout's sensor i, so
        ``s1`` = 1, ``s2`` = 2, ``s3`` = 4, ...); see :meth:`excluded_names`.
    """

    t: np.ndarray
    quat: np.ndarray
    euler_deg: np.ndarray
    phi_c: np.ndarray
    cov_c: np.ndarray | None
    sigma_euler_deg: np.ndarray | None
    n_used: np.ndarray
    flags: np.ndarray
    chi2: np.ndarray | None = None
    chi2_dof: np.ndarray | None = None
    excluded: np.ndarray | None = None

    def excluded_names(self, names) -> list[tuple[str, ...]]:
        """Per row, the names (from the layout's ``names``) of the excluded sensors."""
        if self.excluded is None:
            return [()] * len(self.t)
        bits = [(i, 1 << i) for i in range(len(names))]
        return [tuple(names[i] for i, b in bits if m & b) for m in self.excluded.tolist()]

    def __len__(self) -> int:
        return len(self.t)

    @property
    def sigma_deg(self) -> np.ndarray | None:
        """1-sigma of the total attitude error angle, ``sqrt(trace P_C)``, degrees (n,)."""
        if self.cov_c is None:
            return None
        return np.degrees(np.sqrt(np.trace(self.cov_c, axis1=1, axis2=2)))

    @property
    def gaps(self) -> np.ndarray:
        """(n,) int: unsolved rows up to and including this one."""
        return np.cumsum((self.flags & FLAG_UNSOLVED) != 0)

    def extra_columns(self) -> tuple[list[str], np.ndarray, list[int]]:
        """Columns after the SPEC's eight: names, data (n, k) and decimals of each.

        1-sigma in degrees (if computed), sensors used, flags, and with monitoring
        ``chi2``, ``chi2_dof`` and the ``excluded`` bit mask."""
        cols, parts, decimals = [], [], []
        if self.sigma_euler_deg is not None:
            cols += ["psi_z_sigma_deg", "psi_y_sigma_deg", "psi_x_sigma_deg", "sigma_deg"]
            parts += [self.sigma_euler_deg, self.sigma_deg[:, None]]
            decimals += [12] * 4
        cols += ["n_sensors", "flags"]
        parts += [self.n_used[:, None], self.flags[:, None]]
        decimals += [0, 0]
        if self.chi2 is not None:
            cols += ["chi2", "chi2_dof", "excluded"]
            parts += [self.chi2[:, None], self.chi2_dof[:, None], self.excluded[:, None]]
            decimals += [6, 0, 0]
        return cols, np.hstack(parts).astype(float), decimals

    def write_csv(self, path: str | os.PathLike, progress=None) -> None:
        """Write the attitude file of SPEC §3 (extra columns: 1-sigma, sensors used, flags)."""
        cols, data, decimals = self.extra_columns()
        write_attitude(path, self.t, self.quat, self.euler_deg, cols, data, decimals, progress=progress)


def estimate(log: Log, layout: Layout, *, uncertainty: bool = True,
             monitor: bool | MonitorConfig = True, backend: str = "auto") -> Track:
    """Attitude of the shell for every row of ``log``.

    Parameters
    ----------
    log : Log
        Counts with shape (n, N, 2) in ``layout``'s sensor order.
    layout : Layout
        Geometry, resolution, noise (weights) and calibration of the sensors.
    uncertainty : bool
        Propagate the per-sample covariance to 1-sigma attitude and Euler angles.
    monitor : bool or MonitorConfig
        Integrity monitoring (:mod:`optosphere.monitor`): a chi-square test of every row's
        residuals, exclusion of faulty sensors and their re-admission.  True: the default
        :class:`MonitorConfig`; False: every sensor with a reading is used, as in the paper.
        Warns (:class:`~optosphere.monitor.RedundancyWarning`) when the layout has too
        little redundancy to detect or isolate faults.
    backend : {"auto", "c", "numpy"}
        ``"c"``: the compiled C core (:mod:`optosphere.core`, the same code as the
        firmware library), monitor included (``csrc/osp_monitor.c``); ``"numpy"``: this
        module's vectorised reference and :mod:`optosphere.monitor` (the oracle);
        ``"auto"`` (default): C if it is built and takes the layout (at most 32
        sensors; the NumPy monitor if the window is longer than the C core's
        ``MONITOR_MAX_WINDOW``), else NumPy.  Both make the same monitor decisions and
        agree to 1e-12 in attitude.

    Returns
    -------
    Track
    """
    if log.n_sensors != layout.n_sensors:
        raise ValueError(f"log has {log.n_sensors} sensors, layout {layout.n_sensors}")
    if log.names is not None and tuple(log.names) != tuple(layout.names):
        raise ValueError("log and layout name the sensors differently; read the log with this layout")
    if backend not in ("auto", "c", "numpy"):
        raise ValueError(f"backend must be 'auto', 'c' or 'numpy', got {backend!r}")
    config = None if monitor is False else (monitor if isinstance(monitor, MonitorConfig) else MonitorConfig())
    with warnings.catch_warnings(record=True) as held:
        warnings.simplefilter("always")
        track, exclusion = _estimate_monitored(log, layout, config, uncertainty, backend)
    alarmed = 0.0 if config is None else float(np.mean((track.flags & FLAG_ALARM) != 0))
    unresolved = 0.0 if config is None else float(np.mean((track.flags & FLAG_UNRESOLVED) != 0))
    if exclusion and alarmed >= MISMATCH_ALARMED and unresolved >= MISMATCH_UNRESOLVED:
        # The test fails nearly everywhere and mostly stays failed after exclusion: the whole
        # layout does not fit the sensors (noise_mm or calibration), and no exclusion can be
        # trusted.  Excluding healthy sensors would only break the layout's symmetry (an
        # uncalibrated octant: 0.54 deg of error with exclusion, 0.09 deg without), so the
        # log is monitored again without exclusion: detect and flag only.
        warnings.warn(
            f"the residual test failed in {100 * unresolved:.0f} % of the rows even after excluding sensors: "
            "the layout's noise_mm or calibration does not fit the sensors (calibrate first); "
            "sensors were not excluded, every row uses all sensors and alarms are flagged",
            RedundancyWarning, stacklevel=2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RedundancyWarning)
            track, _ = _estimate_monitored(log, layout, replace(config, max_excluded=0), uncertainty, backend)
        return track
    for w in held:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return track


#: A log whose rows alarm at least this often, and at least MISMATCH_UNRESOLVED of them stay
#: inconsistent after exclusion, is taken to have a layout that does not fit its sensors
#: (measured: uncalibrated octants alarm in 79-100 % of rows, 54-97 % unresolved), and is
#: monitored without exclusion.  Faults beyond max_excluded over half a log alarm in ~50 %.
MISMATCH_ALARMED = 0.7
MISMATCH_UNRESOLVED = 0.5


def _estimate_monitored(log: Log, layout: Layout, config: MonitorConfig | None, uncertainty: bool,
                        backend: str) -> tuple[Track, bool]:
    """One pass of :func:`estimate`; also returns whether the monitor could exclude."""
    counts, mon, track = log.counts, None, None
    use_c = False
    if backend != "numpy":
        from . import core

        use_c = backend == "c" or core.supports(layout)
        if not use_c:
            core.warn_fallback()
        elif config is not None and (backend == "c" or core.supports_monitor(layout, config)):
            # The real-time path: monitor and estimator per sample in C.
            est = core.Estimator(layout, uncertainty=uncertainty, monitor=config, _stacklevel=4)
            track = est.batch(log.counts, log.t, squal=log.squal)
            warn_unresolved(track.flags, config, est.exclusion, stacklevel=4)
            return track, est.exclusion
    if config is not None:
        mon = run_monitor(log.counts, layout, config, squal=log.squal)
        if not np.array_equal(mon.used, ~np.isnan(log.counts[:, :, 0])):
            counts = np.where(mon.used[..., None], log.counts, np.nan)  # excluded = no reading
    if use_c:
        track = core.Estimator(layout, uncertainty=uncertainty).batch(counts, log.t)
    if track is None:
        track = _estimate_numpy(log.t, counts, layout, uncertainty)
    if mon is None:
        return track, False
    track = replace(track, flags=track.flags | mon.flags, chi2=mon.chi2, chi2_dof=mon.dof, excluded=mon.excluded)
    return track, redundancy(layout).can_isolate and config.max_excluded > 0


def _estimate_numpy(t: np.ndarray, counts: np.ndarray, layout: Layout, uncertainty: bool) -> Track:
    """The vectorised reference: paper eq. 7 per row, the chain, Euler angles, 1-sigma."""
    solver = IncrementSolver(layout)
    phi, pattern, covs, n_used = solver.solve(counts)
    unsolved = pattern < 0
    q_inc = quat_from_rotvec(np.where(unsolved[:, None], 0.0, phi))
    quat = quat_chain(q_inc)
    euler = quat_as_euler_zyx_deg(quat)
    cov = sig = None
    if uncertainty:
        cov = attitude_covariance(quat, pattern, covs)
        sig = euler_sigma_deg(euler, cov)
    flags = np.where(unsolved, FLAG_UNSOLVED, 0).astype(np.int64)
    flags |= np.where(np.cumsum(unsolved) - unsolved > 0, FLAG_AFTER_GAP, 0)
    if unsolved.any():
        quat = quat.copy()
        quat[unsolved] = np.nan
        euler[unsolved] = np.nan
    return Track(t, quat, euler, phi, cov, sig, n_used.astype(np.int64), flags)


def euler_sigma_deg(euler_deg: np.ndarray, cov_c: np.ndarray) -> np.ndarray:
    """1-sigma of Z-Y-X Euler angles from the C-frame attitude covariance, degrees (n, 3).

    ``var(psi_k) = j_k^T P_C j_k`` with ``j_k`` the rows of :func:`euler_zyx_jacobian_inv`;
    infinite at gimbal lock.
    """
    Jinv = euler_zyx_jacobian_inv(euler_deg)
    with np.errstate(invalid="ignore"):
        var = np.sum((Jinv @ cov_c) * Jinv, axis=-1)
    var = np.where(np.isnan(var), np.inf, var)
    return np.degrees(np.sqrt(np.clip(var, 0.0, None)))
