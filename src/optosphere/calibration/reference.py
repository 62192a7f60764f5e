"""A reference attitude turned into the true increments of a log's intervals (paper Section 4.2).

The paper identifies the misalignment from "the measurement ignoring the installation
errors", i.e. the ideal readings ``H_i phi_n``, which need the true increments ``phi_n``.
Those come from an external reference attitude (turntable, motion capture, or the truth of
a simulation): ``phi_n = rotvec(q_n ⊗ q_(n-1)*)`` (docs/conventions.md §1), with the reference
interpolated (slerp) to the ends of the log's intervals.  A constant offset of the
reference's shell frame (``q_ref = q ⊗ q_off``) cancels in that product, so the reference
need not share the log's zero attitude.

The sensors measure the integral of the angular velocity over each interval, not its
rotation vector (docs/conventions.md §1-2): under continuous motion they differ by the coning term, which
would bias the identification (docs/motion.md).  With ``motion_model="continuous"`` the
reference's rotation vectors are turned into integrated rates by the inverse of the
estimator's correction, ``d_n = phi_n - phi_n x (c . phi_history)`` (the same coefficients,
:mod:`optosphere.estimation.coning`; the difference from the exact inverse is of third order).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..geometry.rotation import quat_as_rotvec, quat_canonical, quat_conjugate, quat_from_rotvec, quat_multiply
from ..estimation import coning
from ..io.log import Log

__all__ = ["slerp", "reference_increments", "integrated_rates"]


def integrated_rates(phi: np.ndarray, valid: np.ndarray, restart: np.ndarray | None = None) -> np.ndarray:
    """The integrated rates ``d`` (n, 3) whose coning-corrected increments are ``phi`` (n, 3):
    ``d_n = phi_n - phi_n x (c_1 phi_(n-1) + ... )``, the history restarting after an invalid
    row or at ``restart`` (as :func:`optosphere.estimation.coning.fold`); NaN where not valid."""
    valid = np.asarray(valid, bool)
    p = np.where(valid[:, None], np.asarray(phi, float), 0.0)
    n = len(p)
    brk = np.zeros(n, bool) if restart is None else np.asarray(restart, bool).copy()
    if n:
        brk[0] = True
        brk[1:] |= ~valid[:-1]
    idx = np.arange(n)
    last = np.maximum.accumulate(np.where(brk, idx, 0)) if n else idx
    c = coning.CONING_COEFFICIENTS[np.minimum(idx - last, coning.ORDER)]
    v = np.zeros((n, 3))
    for j in range(coning.ORDER):
        v = v + c[:, j:j + 1] * np.concatenate([np.zeros((j + 1, 3)), p[: max(n - j - 1, 0)]])[:n]
    return np.where(valid[:, None], p - np.cross(p, v), np.nan)


def slerp(t_ref: np.ndarray, q_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Attitude at times ``t`` by spherical interpolation of a reference.

    Parameters
    ----------
    t_ref : ndarray, shape (m,), strictly increasing
    q_ref : ndarray, shape (m, 4), unit quaternions, w first
    t : ndarray, shape (n,), within ``[t_ref[0], t_ref[-1]]``

    Returns
    -------
    ndarray, shape (n, 4)
    """
    t_ref = np.asarray(t_ref, float)
    q_ref = quat_canonical(q_ref)
    t = np.asarray(t, float)
    if len(t_ref) == 1:
        return np.repeat(q_ref, len(t), axis=0)
    j = np.clip(np.searchsorted(t_ref, t, side="right") - 1, 0, len(t_ref) - 2)
    u = (t - t_ref[j]) / (t_ref[j + 1] - t_ref[j])
    qa, qb = q_ref[j], q_ref[j + 1]
    # The step from a to b as a C-frame rotation vector (shortest way, angle <= pi).
    step = quat_as_rotvec(quat_multiply(qb, quat_conjugate(qa)))
    return quat_canonical(quat_multiply(quat_from_rotvec(u[:, None] * step), qa))


def reference_increments(log: Log, t_ref, q_ref, *, source: str | None = None,
                         time_tol: float = 1e-9, motion_model: str = "fixed-axis") -> tuple[np.ndarray, np.ndarray]:
    """True increment of every log interval from a reference attitude.

    Parameters
    ----------
    log : Log
        Row ``n`` covers the interval ``(t_(n-1), t_n]``; the first row's interval starts
        at ``t_0 - dt`` with ``dt`` the log's second interval (as :attr:`Log.dt`).
    t_ref : array_like, shape (m,)
        Reference times, s, strictly increasing.
    q_ref : array_like, shape (m, 4)
        Reference attitude (C axes -> S axes, docs/conventions.md §1), w first.
    source : str, optional
        The reference's file name, for messages.
    time_tol : float
        Relative tolerance (of the log's interval) on the reference's coverage.
    motion_model : {"fixed-axis", "continuous"}
        ``"continuous"``: return what the sensors measure, the integrated rates of the
        intervals (:func:`integrated_rates`); ``"fixed-axis"``: the rotation vectors.

    Returns
    -------
    phi : ndarray, shape (n, 3)
        Increments, rad, in C.  NaN for the first row when the reference does not reach
        back to the start of the first interval: the attitude there is unknown, and
        assuming the identity would break the offset invariance above.  NaN too where an
        end of the interval falls next to an unsolved (NaN) row of the reference.
    valid : ndarray, shape (n,) bool

    Raises
    ------
    InputError
        If the reference does not cover the log's times.
    """
    t_ref = np.asarray(t_ref, float).reshape(-1)
    q_ref = np.asarray(q_ref, float).reshape(-1, 4)
    if len(t_ref) != len(q_ref) or len(t_ref) == 0:
        raise InputError("the reference needs one quaternion per time and at least one row", path=source)
    if np.any(np.diff(t_ref) <= 0):
        raise InputError("reference times must increase strictly", path=source, field="t")
    t = log.t
    dt = log.dt
    tol = time_tol * float(np.min(dt)) if len(t) > 1 else time_tol
    if t_ref[0] > t[0] + tol or t_ref[-1] < t[-1] - tol:
        raise InputError(
            f"the reference covers t = {t_ref[0]:.9g} .. {t_ref[-1]:.9g} s, the log needs "
            f"t = {t[0]:.9g} .. {t[-1]:.9g} s (interpolation only, no extrapolation)",
            path=source, field="t")
    t_start = t[0] - dt[0]
    have_start = t_ref[0] <= t_start + tol
    ends = np.concatenate([[t_start], t]) if have_start else t
    q = slerp(t_ref, q_ref, np.clip(ends, t_ref[0], t_ref[-1]))
    phi_inner = quat_as_rotvec(quat_multiply(q[1:], quat_conjugate(q[:-1])))
    if have_start:
        phi, valid = phi_inner, np.ones(len(t), bool)
    else:
        phi = np.vstack([np.full((1, 3), np.nan), phi_inner])
        valid = np.ones(len(t), bool)
        valid[0] = False
    # An interval next to an unsolved row of the reference (NaN quaternion, as an attitude
    # file writes it) has no reference increment.
    valid &= np.isfinite(phi).all(axis=1)
    if coning.motion_code(motion_model):
        phi = integrated_rates(phi, valid, coning.restarts(t))
    return phi, valid
