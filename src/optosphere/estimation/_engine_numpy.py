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
from .monitor import MonitorConfig, redundancy, run_monitor
from .solver import IncrementSolver, attitude_covariance, calibration_covariance, euler_sigma_deg
from .track import FLAG_AFTER_GAP, FLAG_UNSOLVED, Track

__all__ = ["run", "estimate_unmonitored"]


def run(log: Log, layout: Layout, config: MonitorConfig | None, uncertainty: bool, *,
        solve: Callable[[np.ndarray, np.ndarray, Layout, bool], Track] | None = None) -> tuple[Track, bool]:
    """Estimate ``log`` with the NumPy monitor; returns the track and whether the monitor
    could exclude.  ``solve`` replaces :func:`estimate_unmonitored` for the increments (the
    front passes the C engine's when only the monitor must run here)."""
    solve = solve or estimate_unmonitored
    if config is None:
        return solve(log.t, log.counts, layout, uncertainty), False
    mon = run_monitor(log.counts, layout, config, squal=log.squal)
    counts = log.counts
    if not np.array_equal(mon.used, ~np.isnan(log.counts[:, :, 0])):
        counts = np.where(mon.used[..., None], log.counts, np.nan)  # excluded = no reading
    track = solve(log.t, counts, layout, uncertainty)
    track = replace(track, flags=track.flags | mon.flags, chi2=mon.chi2, chi2_dof=mon.dof, excluded=mon.excluded)
    return track, redundancy(layout).can_isolate and config.max_excluded > 0


def estimate_unmonitored(t: np.ndarray, counts: np.ndarray, layout: Layout, uncertainty: bool) -> Track:
    """The vectorised reference: paper eq. 7 per row, the chain, Euler angles, 1-sigma."""
    solver = IncrementSolver(layout)
    phi, pattern, covs, n_used = solver.solve(counts)
    unsolved = pattern < 0
    q_inc = quat_from_rotvec(np.where(unsolved[:, None], 0.0, phi))
    quat = quat_chain(q_inc)
    euler = quat_as_euler_zyx_deg(quat)
    cov = sig = None
    if uncertainty:
        cov = attitude_covariance(quat, pattern, covs, solver.rounding_cross(solver.last_keys))
        if layout.calibration_cov is not None:
            cov = cov + calibration_covariance(layout, quat, phi, solver.row_gains(solver.last_keys),
                                               solver.last_keys >= 0)
        sig = euler_sigma_deg(euler, cov)
    flags = np.where(unsolved, FLAG_UNSOLVED, 0).astype(np.int64)
    flags |= np.where(np.cumsum(unsolved) - unsolved > 0, FLAG_AFTER_GAP, 0)
    if unsolved.any():
        quat = quat.copy()
        quat[unsolved] = np.nan
        euler[unsolved] = np.nan
    return Track(t, quat, euler, phi, cov, sig, n_used.astype(np.int64), flags)
