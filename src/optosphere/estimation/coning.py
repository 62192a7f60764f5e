"""Increments from integrated rates: the coning correction and decimation (docs/motion.md).

The sensors measure over interval n the integral ``d_n`` of the shell's angular velocity in C
(docs/conventions.md §2); the attitude needs the interval's rotation vector ``phi_n`` (docs/conventions.md §1).  They are
equal when the rotation axis is fixed within the interval (the paper's model,
``"fixed-axis"``).  For physical motion (``"continuous"``) Bortz's equation in the C-frame
form ``dphi/dt = omega - 1/2 phi x omega + ...`` gives, with the previous-sample algorithm of
order m (strapdown inertial navigation's coning compensation, the sign of a left-multiplied
increment)::

    phi_n = d_n + d_n x (c_1 d_(n-1) + ... + c_m d_(n-m))

The coefficients match the drift of a pure cone ``1/2 (x - sin x)`` per interval (``x`` the
cone frequency times the interval) by ``2 (1 - cos x) sum_k c_k sin(k x)`` to order
``x^(2m+1)``; m = 3 (:data:`CONING_COEFFICIENTS`) was chosen by measurement
(``benchmarks/bench_coning.py``): it cuts the drift of a cone by 10^3 at x = 0.6 rad and
costs one cross product per sample.  A pure cone is stationary, so a central (non-causal)
scheme using later samples has the same drift response as this causal one: the batch and
the streaming estimate use the same algorithm and agree bit for bit.

Decimation (the strapdown "fast loop / slow loop") folds ``k`` samples into one output
interval: per sample the correction above (the fast loop, with the history at the fast
rate), the product of their quaternions ``Q = q(phi_k) ... q(phi_1)`` (exact composition:
the second-order sum ``alpha + 1/2 sum alpha_(j-1) x d_j`` of the classical slow loop
measured 3e-4 deg off the full-rate chain after 5 s of a 40 Hz cone at k = 20), then one
attitude update per output (``q_n = Q q_(n-1)``, ``phi = Log Q``).  The output's covariance
is the sum of its samples' (their rotation within one output interval is neglected: exact
for an isotropic layout such as the octant, first order in the interval's angle otherwise).

A sample that could not be solved, one whose residual test failed without resolution
(``FLAG_UNRESOLVED``), and a change of the sampling interval (a dropped row, a time gap)
restart the history, so that no wrong neighbour enters the correction.  The same arithmetic
is in ``csrc/optosphere.c`` (``fold``), operation for operation.
"""

from __future__ import annotations

import numpy as np

from ..geometry.rotation import quat_as_rotvec, quat_from_rotvec, quat_multiply

__all__ = ["MOTION_MODELS", "CONING_COEFFICIENTS", "INTERVAL_TOLERANCE", "motion_code", "restarts", "fold"]

#: Motion models of the increments: ``continuous`` (physical motion, the default) and
#: ``fixed-axis`` (the paper's: the axis is fixed within each interval, phi = dtheta).
MOTION_MODELS = ("continuous", "fixed-axis")

#: Coefficients ``c_1..c_m`` of the previous-sample correction by the samples available
#: (row m); the C core's ``coning_coef``.
CONING_COEFFICIENTS = np.array([
    [0.0, 0.0, 0.0],
    [1.0 / 12.0, 0.0, 0.0],
    [7.0 / 60.0, -1.0 / 60.0, 0.0],
    [113.0 / 840.0, -13.0 / 420.0, 1.0 / 280.0],
])
ORDER = CONING_COEFFICIENTS.shape[1]

#: Relative change of the sampling interval beyond which the previous samples are not used
#: as neighbours (the coefficients assume equal intervals; within 5 % the correction is
#: within about 5 % of the coning term).
INTERVAL_TOLERANCE = 0.05


def motion_code(motion_model: str) -> int:
    """The C core's code of a motion model (OSP_MOTION_FIXED_AXIS = 0, _CONTINUOUS = 1)."""
    if motion_model not in MOTION_MODELS:
        raise ValueError(f"motion_model must be one of {', '.join(MOTION_MODELS)}, got {motion_model!r}")
    return 1 if motion_model == "continuous" else 0


def restarts(t: np.ndarray) -> np.ndarray:
    """Rows before which the coning history restarts because the interval changed, (n,) bool.

    Row n (n >= 2) restarts when ``|dt_n / dt_(n-1) - 1| > INTERVAL_TOLERANCE``.
    """
    t = np.asarray(t, float)
    out = np.zeros(len(t), bool)
    # In slices of rows (each overlapping the previous by the two rows its first ratio
    # needs): a whole long log's temporaries are fresh pages to fault in, a slice's stay in cache.
    step = 1 << 16
    for a in range(0, len(t) - 2, step):
        b = min(len(t), a + step + 2)
        dt = np.diff(t[a:b])
        r = dt[1:] / dt[:-1]
        r -= 1.0
        np.abs(r, out=r)
        np.greater(r, INTERVAL_TOLERANCE, out=out[a + 2:b])
    return out


def fold(dtheta: np.ndarray, solved: np.ndarray, restart: np.ndarray, motion_model: str, decimate: int,
         cov: np.ndarray | None = None):
    """Output increments from integrated rates.

    Parameters
    ----------
    dtheta : (n, 3) rad in C, integrated rate of each sample (any value where not solved)
    solved : (n,) bool
    restart : (n,) bool, forget the previous samples before this one
    motion_model : ``"continuous"`` or ``"fixed-axis"``
    decimate : samples per output interval, k >= 1; the last ``n mod k`` samples are not output
    cov : (n, 3, 3) rad^2 or None, covariance of each sample's ``dtheta``

    Returns
    -------
    phi : (m, 3) rad, increment of each output interval (m = n // k); the solved part of an
        interval with an unsolved sample (then also ``unsolved``)
    q_inc : (m, 4) its quaternion (the product of the samples' when decimating)
    applied : (m,) bool, some sample of the interval was solved (q_inc enters the chain)
    unsolved : (m,) bool, some sample of the interval was not solved
    cov_out : (m, 3, 3) or None, sum of the solved samples' covariances
    """
    solved = np.asarray(solved, bool)
    d = np.where(solved[:, None], np.asarray(dtheta, float), 0.0)
    n = len(d)
    k = int(decimate)
    if k < 1:
        raise ValueError("decimate must be >= 1")
    code = motion_code(motion_model)
    m = n // k
    brk = np.asarray(restart, bool).copy()
    if n:
        brk[0] = True
        brk[1:] |= ~solved[:-1]
    idx = np.arange(n)
    last_brk = np.maximum.accumulate(np.where(brk, idx, 0)) if n else idx
    avail = np.minimum(idx - last_brk, ORDER) if code else np.zeros(n, int)
    c = CONING_COEFFICIENTS[avail]  # (n, ORDER)
    v = np.zeros((n, 3))
    for j in range(ORDER):
        h = np.concatenate([np.zeros((j + 1, 3)), d[: max(n - j - 1, 0)]])[:n]  # d_(n-1-j)
        v = v + c[:, j : j + 1] * h
    phi = d + np.cross(d, v)  # phi_n = d_n + d_n x (c . history), the C core's order of operations
    ok = solved[: m * k].reshape(m, k)
    cov_out = None
    if cov is not None:
        P = np.where(solved[: m * k, None, None], np.asarray(cov, float)[: m * k], 0.0).reshape(m, k, 3, 3)
        cov_out = np.cumsum(P, axis=1)[:, -1]
    if k == 1:
        phi = phi[:m]
        return phi, quat_from_rotvec(phi), ok[:, 0], ~ok[:, 0], cov_out
    dq = quat_from_rotvec(phi[: m * k]).reshape(m, k, 4)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (m, 1))
    for j in range(k):  # Q = q(phi_k) ... q(phi_1); an unsolved sample is the identity
        q = np.where(ok[:, j : j + 1], quat_multiply(dq[:, j], q), q)
    return quat_as_rotvec(q), q, ok.any(axis=1), ~ok.all(axis=1), cov_out
