"""The NumPy reference engine: the readable oracle the C engine is checked against (to 1e-12).

Monitor (:mod:`.monitor`) over the whole log, then the increments of the sensors it kept
(:mod:`.solver`), the quaternion chain (eq. 8-15 as in docs/conventions.md §1), Euler angles and 1-sigma.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from ..geometry.layout import Layout
from ..geometry.rotation import quat_as_euler_zyx_deg, quat_chain, quat_from_rotvec
from ..io.log import Log
from . import coning
from .monitor import MonitorConfig, redundancy, run_monitor
from .solver import IncrementSolver, attitude_covariance, calibration_covariance, euler_sigma_deg
from .track import FLAG_AFTER_GAP, FLAG_UNRESOLVED, FLAG_UNSOLVED, Track

__all__ = ["run", "estimate_unmonitored"]


def run(log: Log, layout: Layout, config: MonitorConfig | None, uncertainty: bool, *,
        solve: Callable[..., Track] | None = None, motion_model: str = "continuous",
        decimate: int = 1) -> tuple[Track, bool]:
    """Estimate ``log`` with the NumPy monitor; returns the track and whether the monitor
    could exclude.  ``solve`` replaces :func:`estimate_unmonitored` for the increments (the
    front passes the C engine's when only the monitor must run here).  ``motion_model`` and
    ``decimate``: :mod:`.coning`."""
    solve = solve or estimate_unmonitored
    restart = coning.restarts(log.t)
    if config is None:
        return solve(log.t, log.counts, layout, uncertainty, motion_model=motion_model, decimate=decimate,
                     restart=restart), False
    mon = run_monitor(log.counts, layout, config, squal=log.squal)
    counts = log.counts
    if not np.array_equal(mon.used, ~np.isnan(log.counts[:, :, 0])):
        counts = np.where(mon.used[..., None], log.counts, np.nan)  # excluded = no reading
    # A row whose test still fails is no neighbour for the coning correction (as the C core).
    restart[1:] |= (mon.flags[:-1] & FLAG_UNRESOLVED) != 0
    track = solve(log.t, counts, layout, uncertainty, motion_model=motion_model, decimate=decimate, restart=restart)
    k = int(decimate)
    m = len(log.t) // k
    flags = np.bitwise_or.reduce(mon.flags[: m * k].reshape(m, k), axis=1)  # an output row: all its samples
    last = slice(k - 1, m * k, k)  # chi2, dof, excluded: of the interval's last sample
    track = replace(track, flags=track.flags | flags, chi2=mon.chi2[last], chi2_dof=mon.dof[last],
                    excluded=mon.excluded[last])
    return track, redundancy(layout).can_isolate and config.max_excluded > 0


def estimate_unmonitored(t: np.ndarray, counts: np.ndarray, layout: Layout, uncertainty: bool, *,
                         motion_model: str = "continuous", decimate: int = 1,
                         restart: np.ndarray | None = None) -> Track:
    """The vectorised reference: paper eq. 7 per row, the increments of the motion model
    (:mod:`.coning`), the chain, Euler angles, 1-sigma.  With ``decimate`` k, one output row
    per k rows (at the time of the last), the last ``n mod k`` rows not output."""
    solver = IncrementSolver(layout)
    dtheta, pattern, covs, n_used = solver.solve(counts)
    t = np.asarray(t, float)
    k = int(decimate)
    if motion_model == "fixed-axis" and k == 1:
        phi = dtheta  # the paper's model: no fold, bit for bit the chain of the paper
        unsolved = applied_not = pattern < 0
        q_inc = quat_from_rotvec(np.where(unsolved[:, None], 0.0, phi))
        Q = None
    else:
        solved = pattern >= 0
        row_cov = covs[np.maximum(pattern, 0)] if (uncertainty and len(covs)) else np.zeros((len(t), 3, 3))
        restart = np.zeros(len(t), bool) if restart is None else restart
        phi, q_inc, applied, unsolved, Q = coning.fold(dtheta, solved, restart, motion_model, k,
                                                       row_cov if uncertainty else None)
        if k == 1:
            Q = None  # the per-sample covariance below, as the fixed-axis model's
        m = len(phi)
        t = t[k - 1: m * k: k]
        n_used = n_used[: m * k].reshape(m, k).min(axis=1)
        phi = phi.copy()
        q_inc = np.where(applied[:, None], q_inc, [1.0, 0.0, 0.0, 0.0])
        phi[unsolved] = np.nan
    quat = quat_chain(q_inc)
    euler = quat_as_euler_zyx_deg(quat)
    cov = sig = None
    if uncertainty:
        if Q is None:
            # One attitude update per sample (no decimation): each increment's own covariance,
            # the rounding errors shared by consecutive samples and the calibration's share, with
            # the increment of the motion model (the C core's step, operation for operation).
            cov = attitude_covariance(quat, pattern, covs, solver.rounding_cross(solver.last_keys))
            if layout.calibration_cov is not None:
                cov = cov + calibration_covariance(layout, quat, phi, solver.row_gains(solver.last_keys),
                                                   solver.last_keys >= 0)
        else:
            # Decimated: an output interval's covariance is the sum of its samples' (coning.fold);
            # the rounding cross term and the calibration share are not propagated (as the C core).
            cov = attitude_covariance(quat, None, Q)
        sig = euler_sigma_deg(euler, cov)
    flags = np.where(unsolved, FLAG_UNSOLVED, 0).astype(np.int64)
    flags |= np.where(np.cumsum(unsolved) - unsolved > 0, FLAG_AFTER_GAP, 0)
    if unsolved.any():
        quat = quat.copy()
        quat[unsolved] = np.nan
        euler[unsolved] = np.nan
    return Track(t, quat, euler, phi, cov, sig, n_used.astype(np.int64), flags)
