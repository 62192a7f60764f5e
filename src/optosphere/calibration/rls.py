"""Weighted recursive least squares with forgetting, and the batch solution it must equal.

The recursion is fixed to the letter, because the C core implements the same and the two
must agree to 1e-12.  For parameters ``x`` (p), a two-row regressor ``A`` (2, p), a
measurement ``y`` (2), a scalar weight ``w > 0`` (the inverse noise variance of each of
the two rows) and a forgetting factor ``0 < lam <= 1``, one update is::

    S = A P A^T + (lam / w) I2          (2, 2)
    K = P A^T S^-1                      (p, 2)
    x = x + K (y - A x)
    P = (P - K A P) / lam
    P = (P + P^T) / 2

``S^-1`` is the closed-form inverse of the 2x2 matrix (adjugate over determinant).  A
sample without a valid measurement (no reading, no reference, weight 0) is skipped
entirely: neither ``x`` nor ``P`` change, and it does not count for the forgetting.

After all updates, ``x`` minimises
``sum_k lam^(m_k) w_k |y_k - A_k x|^2 + lam^M (x - x0)^T P0^-1 (x - x0)``, where ``m_k``
is the number of valid updates after ``k`` and ``M`` their total: :func:`batch_wls`.
With ``w = 1/sigma^2`` and ``lam = 1``, ``P`` is the covariance of ``x`` (the inverse
Fisher information plus the prior's).  With forgetting (``lam < 1``) it is not: ``P`` is the
inverse of the *discounted* information ``sum lam^m w A^T A``, while the estimate's covariance
is the sandwich ``P (sum lam^(2m) w A^T A) P`` (:func:`forgetting_covariance`), smaller by up to
``(1 + lam)`` in variance (``P`` overstates the 1-sigma by ``sqrt(1 + lam)`` in steady state).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .. import _native

__all__ = ["rls_step", "rls_run", "batch_wls", "rls_update_batch", "RLSHistory", "forgetting_covariance"]


def rls_step(x, P, A, y, w, lam: float = 1.0):
    """One weighted RLS update (module docstring), vectorised over a leading batch axis.

    Parameters
    ----------
    x : ndarray, shape (B, p)
    P : ndarray, shape (B, p, p)
    A : ndarray, shape (B, 2, p)
    y : ndarray, shape (B, 2)
    w : ndarray, shape (B,), > 0
    lam : float, forgetting factor in (0, 1]

    Returns
    -------
    x, P : the updated parameters and covariance (new arrays)
    """
    At = np.swapaxes(A, -1, -2)
    PAt = P @ At  # (B, p, 2)
    S = A @ PAt
    d = lam / w
    s00, s01, s10, s11 = S[:, 0, 0] + d, S[:, 0, 1], S[:, 1, 0], S[:, 1, 1] + d
    det = s00 * s11 - s01 * s10
    Sinv = np.stack([np.stack([s11, -s01], -1), np.stack([-s10, s00], -1)], -2) / det[:, None, None]
    K = PAt @ Sinv  # (B, p, 2)
    e = y - np.einsum("bap,bp->ba", A, x)
    x = x + np.einsum("bpa,ba->bp", K, e)
    P = (P - K @ (A @ P)) / lam
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    return x, P


class RLSHistory:
    """Estimates and covariances after selected updates.

    Attributes
    ----------
    index : ndarray, shape (h,)
        Sample index each row of the history belongs to (state after that sample).
    x : ndarray, shape (h, B, p)
    P : ndarray, shape (h, B, p, p)
    """

    def __init__(self, index, x, P):
        self.index, self.x, self.P = index, x, P


def rls_run(A, y, w, x0, P0, lam: float = 1.0, *, history_stride: int | None = 1, backend: str = "auto"):
    """Run :func:`rls_step` over all samples, for B independent problems at once.

    Parameters
    ----------
    A : ndarray, shape (n, B, 2, p)
    y : ndarray, shape (n, B, 2)
    w : ndarray, shape (n, B); 0 (or NaN in ``A``/``y``) marks a sample to skip
    x0 : ndarray, shape (B, p)
    P0 : ndarray, shape (B, p, p)
    lam : float, forgetting factor in (0, 1]
    history_stride : int or None
        Keep the state after every ``history_stride``-th sample (and after the last);
        None keeps none.
    backend : {"auto", "c", "numpy"}
        ``"c"``: the C core's ``osp_rls_run`` (the firmware's code), one call per problem
        and history segment; ``"numpy"``: the loop below, vectorised over problems, the
        reference.  ``"auto"``: C when it is built.  Both agree to rounding.

    Returns
    -------
    x : ndarray, shape (B, p)
    P : ndarray, shape (B, p, p)
    history : RLSHistory or None
    """
    if not 0.0 < lam <= 1.0:
        raise ValueError(f"forgetting factor must be in (0, 1], got {lam}")
    A = np.asarray(A, float)
    y = np.asarray(y, float)
    w = np.asarray(w, float)
    n = A.shape[0]
    valid = (w > 0) & np.isfinite(A).all(axis=(2, 3)) & np.isfinite(y).all(axis=2)
    x = np.array(x0, float)
    P = np.array(P0, float)
    keep = None
    if history_stride is not None:
        keep = np.unique(np.r_[np.arange(history_stride - 1, n, history_stride), n - 1]) if n else np.zeros(0, int)
    if backend not in ("auto", "c", "numpy"):
        raise ValueError(f"backend must be 'auto', 'c' or 'numpy', got {backend!r}")
    if backend != "numpy":
        if backend == "c" or _native.available():
            return _rls_run_c(A, y, w, valid, x, P, lam, keep)
    if keep is not None:
        hx = np.empty((len(keep),) + x.shape)
        hP = np.empty((len(keep),) + P.shape)
        is_kept = np.zeros(n, bool)
        is_kept[keep] = True
        slot = 0
    ws = np.where(valid, w, 1.0)
    for k in range(n):
        v = valid[k]
        if v.all():
            x, P = rls_step(x, P, A[k], y[k], ws[k], lam)
        elif v.any():
            xn, Pn = rls_step(x[v], P[v], A[k, v], y[k, v], ws[k, v], lam)
            x = x.copy()
            P = P.copy()
            x[v], P[v] = xn, Pn
        if keep is not None and is_kept[k]:
            hx[slot], hP[slot] = x, P
            slot += 1
    history = RLSHistory(keep, hx, hP) if keep is not None else None
    return x, P, history


def _rls_run_c(A, y, w, valid, x, P, lam, keep):
    """:func:`rls_run` on the C core: per problem, its valid rows in history segments."""

    n, B = A.shape[:2]
    ends = (keep + 1) if keep is not None else np.array([n])
    hx = np.empty((len(ends),) + x.shape)
    hP = np.empty((len(ends),) + P.shape)
    for b in range(B):
        rows = np.flatnonzero(valid[:, b])  # skipped samples do not count for forgetting
        Ab, yb, wb = A[rows, b], y[rows, b], w[rows, b]
        cut = np.searchsorted(rows, ends)  # valid rows before each history point
        xb, Pb, start = x[b], P[b], 0
        for slot, stop in enumerate(cut):
            if stop > start:
                xb, Pb = rls_update_batch(xb, Pb, Ab[start:stop], yb[start:stop], wb[start:stop], lam)
            hx[slot, b], hP[slot, b] = xb, Pb
            start = stop
        x[b], P[b] = xb, Pb
    return x, P, (RLSHistory(keep, hx, hP) if keep is not None else None)


def forgetting_covariance(A, w, P, lam: float, index=None, P_history=None):
    """Covariance of the RLS estimate with forgetting: ``P D P``, ``D = sum_k lam^(2 m_k) w_k
    A_k^T A_k`` (``m_k``: valid updates after ``k``), the estimate being a weighted sum of the
    measurements with weights ``lam^m_k`` (the prior's pull, ``lam^M``, is a bias, not noise,
    and left out).  For ``lam = 1`` this is ``P`` itself (to the prior's share).

    Parameters
    ----------
    A : (n, B, 2, p); w : (n, B), 0 or NaN in ``A`` marks a skipped sample (as :func:`rls_run`)
    P : (B, p, p), the final RLS ``P``
    lam : forgetting factor
    index : (h,) int, optional
        Sample indices of a history (:class:`RLSHistory`), with ``P_history`` (h, B, p, p).

    Returns
    -------
    cov : (B, p, p), and with ``index`` also ``cov_history`` (h, B, p, p)
    """
    A = np.asarray(A, float)
    w = np.asarray(w, float)
    n, B = A.shape[:2]
    valid = (w > 0) & np.isfinite(A).all(axis=(2, 3))
    A0 = np.where(valid[:, :, None, None], A, 0.0)
    w0 = np.where(valid, w, 0.0)
    ends = np.r_[np.asarray(index, int) + 1, n] if index is not None else np.array([n])
    D = np.zeros((B,) + P.shape[1:])
    Ds = []
    start = 0
    lam2 = float(lam) ** 2
    for stop in ends:
        v = valid[start:stop]
        # valid updates from each row of the segment to its end (the row itself excluded)
        after = np.cumsum(v[::-1], axis=0)[::-1] - v
        D = D * lam2 ** v.sum(axis=0)[:, None, None] + np.einsum(
            "nb,nbap,nbaq->bpq", w0[start:stop] * lam2 ** after, A0[start:stop], A0[start:stop])
        Ds.append(D)
        start = stop
    cov = P @ Ds[-1] @ P
    if index is None:
        return cov
    Dh = np.array(Ds[:-1])
    return cov, P_history @ Dh @ P_history


def batch_wls(A, y, w, x0, P0, lam: float = 1.0):
    """The weighted least-squares solution that :func:`rls_run` reaches recursively.

    Same arguments as :func:`rls_run`.  Returns ``x`` (B, p) and ``P`` (B, p, p), with
    ``P^-1 = lam^M P0^-1 + sum_k lam^(m_k) w_k A_k^T A_k`` (module docstring).
    """
    A = np.asarray(A, float)
    y = np.asarray(y, float)
    w = np.asarray(w, float)
    valid = (w > 0) & np.isfinite(A).all(axis=(2, 3)) & np.isfinite(y).all(axis=2)
    # m_k: valid updates after k, per problem.
    after = np.cumsum(valid[::-1], axis=0)[::-1] - valid
    total = valid.sum(axis=0)
    wk = np.where(valid, np.where(valid, w, 0.0) * float(lam) ** after, 0.0)
    A0 = np.where(valid[:, :, None, None], A, 0.0)
    y0 = np.where(valid[:, :, None], y, 0.0)
    P0inv = np.linalg.inv(P0)
    prior = float(lam) ** total
    info = prior[:, None, None] * P0inv + np.einsum("nb,nbap,nbaq->bpq", wk, A0, A0)
    rhs = prior[:, None] * np.einsum("bpq,bq->bp", P0inv, x0) + np.einsum("nb,nbap,nba->bp", wk, A0, y0)
    P = np.linalg.inv(info)
    x = np.linalg.solve(info, rhs[..., None])[..., 0]
    return x, 0.5 * (P + np.swapaxes(P, -1, -2))


def rls_update_batch(
    x: ArrayLike, P: ArrayLike, A: ArrayLike, y: ArrayLike, w: ArrayLike, lam: float = 1.0, *, history: bool = False
) -> tuple[np.ndarray, ...]:
    """Weighted recursive least squares with forgetting over many 2-row measurements.

    For every row k, with ``y_k = A_k x + e``, ``var(e) = 1/w_k`` per component::

        S = A P A^T + (lam / w) I_2
        K = P A^T S^-1
        x <- x + K (y - A x)
        P <- (P - K A P) / lam,  then P <- (P + P^T) / 2

    A row with ``w = 0`` carries no information (only ``P <- P / lam``).

    Parameters
    ----------
    x : array_like, shape (p,)
        Initial parameters, 1 <= p <= 8.
    P : array_like, shape (p, p)
        Initial covariance (symmetric positive semi-definite).
    A : array_like, shape (n, 2, p)
        Regressors.
    y : array_like, shape (n, 2)
        Measurements.
    w : array_like, shape (n,) or scalar
        Weights, >= 0 (inverse noise variance).
    lam : float
        Forgetting factor in (0, 1]; 1 = ordinary (weighted) recursive least squares.
    history : bool
        Also return x after every row.

    Returns
    -------
    x : ndarray, shape (p,)
    P : ndarray, shape (p, p)
    x_history : ndarray, shape (n, p)
        Only if ``history``.

    Raises
    ------
    ValueError
        On bad shapes, ``lam`` outside (0, 1], negative or non-finite weights,
        non-finite A or y, or a non-positive-definite ``S`` -- naming the row.
        The inputs are not modified.
    """
    _native.require()
    _core = _native.core
    x = np.array(x, dtype=np.float64).reshape(-1)  # copies: the inputs stay as they were
    p = len(x)
    if not 1 <= p <= _core.RLS_MAX_PARAMS:
        raise ValueError(f"x must have 1 to {_core.RLS_MAX_PARAMS} parameters, got {p}")
    P = np.array(P, dtype=np.float64)
    if P.shape != (p, p):
        raise ValueError(f"P must have shape ({p}, {p}), got {P.shape}")
    A = np.ascontiguousarray(A, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (2, p):
        raise ValueError(f"A must have shape (n, 2, {p}), got {A.shape}")
    n = len(A)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if y.shape != (n, 2):
        raise ValueError(f"y must have shape ({n}, 2), got {y.shape}")
    w = np.ascontiguousarray(np.broadcast_to(np.asarray(w, dtype=np.float64), (n,)))
    hist = np.empty((n, p)) if history else None
    _core.rls_run(x, P, A, y, w, float(lam), hist)
    return (x, P, hist) if history else (x, P)
