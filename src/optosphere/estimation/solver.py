"""The NumPy reference arithmetic of estimation (paper Section 2, docs/conventions.md §1-2), vectorised over rows.

1. Per sample, the weighted least-squares increment ``phi_c`` (paper eq. 7) from the sensors
   that gave a reading; the gain matrix depends only on which sensors did, so it is computed
   once per pattern of valid sensors (:class:`IncrementSolver`).
2. The covariance of the attitude error (:func:`attitude_covariance`) and the 1-sigma of the
   Euler angles Z-Y-X (:func:`euler_sigma_deg`).
"""

from __future__ import annotations

import numpy as np

from ..geometry.layout import Layout
from ..geometry.rotation import euler_zyx_jacobian_inv, quat_as_matrix

__all__ = ["IncrementSolver", "attitude_covariance", "calibration_covariance", "calibration_jacobian",
           "euler_sigma_deg", "MAX_INCREMENT_RAD"]

# A pattern of sensors observes all three axes when the smallest eigenvalue of its
# information exceeds this fraction of the full layout's largest.
_SINGULAR = 1e-10
#: Largest plausible increment per sample (csrc: OSP_MAX_INCREMENT_RAD).
MAX_INCREMENT_RAD = np.pi


class IncrementSolver:
    """Weighted least-squares increments of a layout (paper eq. 5-7).

    ``phi_c = (B^T W B)^-1 B^T W m``, with ``B_i = E_i H_i`` the reading matrix that
    includes the calibration (misalignment and scale, docs/conventions.md §2), ``m_i = c_i /
    counts_per_mm_i`` and ``W_i = 1/reading_sigma_mm_i^2`` (white noise + rounding, the
    layout's noise model).  Gains are cached per pattern of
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
        self._w_counts = 1.0 / layout.reading_var_count2  # 1/count^2
        # Rounding errors e (a reading carries e_n - e_(n-1)), 1/12 count^2 each, shared by the
        # readings of a class (Layout.rounding_classes): cov(e) = S S^T, S (2N, K).
        self.rounding = bool(layout.rounding.any())
        cls, sign = layout.rounding_classes()
        classes = np.unique(cls[cls >= 0])
        self._S = np.zeros((2 * n, len(classes)))
        for k, c in enumerate(classes):
            members = np.flatnonzero(cls == c)
            self._S[members, k] = sign[members] * np.sqrt(1.0 / 12.0)
        self._multi = [np.flatnonzero(cls == c) for c in classes if np.count_nonzero(cls == c) > 1]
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
            covs.append(self.increment_cov(L, P))
        # More than half a turn per sample cannot come from motion the sensors follow: it
        # comes from corrupted counts, and is unsolved rather than let into the attitude
        # (the C core's OSP_MAX_INCREMENT_RAD).
        absurd = ~(np.einsum("ni,ni->n", phi, phi) <= MAX_INCREMENT_RAD**2) & (pattern >= 0)
        if absurd.any():
            phi[absurd] = np.nan
            pattern[absurd] = -1
        covariances = np.array(covs) if covs else np.zeros((0, 3, 3))
        self.last_keys = np.where(pattern >= 0, keys, -1)  # for rounding_cross, row_gains
        return phi, pattern, covariances, n_used

    def row_gains(self, keys: np.ndarray) -> np.ndarray:
        """Each row's gain ``L`` (n, 3, 2N), zero where unsolved (``keys`` -1, as ``last_keys``)."""
        N = self.layout.n_sensors
        out = np.zeros((len(keys), 3, 2 * N))
        for key in np.unique(keys[keys >= 0]):
            out[keys == key] = self.gain(((int(key) >> np.arange(N)) & 1).astype(bool))[0]
        return out

    def increment_cov(self, L: np.ndarray, P: np.ndarray) -> np.ndarray:
        """Covariance of one increment, rad^2 (3, 3): ``L V L^T`` with ``V`` the readings'
        covariance.  ``P = (B^T W B)^-1`` when the readings' errors are independent; readings
        that share their rounding errors (a class of :meth:`Layout.rounding_classes`) add
        ``2 (G_c G_c^T - sum_a L_a L_a^T / 12)`` per class, ``G_c = sum_a sign_a L_a / sqrt(12)``."""
        if not self._multi:
            return P
        extra = np.zeros((3, 3))
        for members in self._multi:
            La = L[:, members] * self._S[members].sum(axis=1)  # sign / sqrt(12) per column
            g = La.sum(axis=1)
            extra += np.outer(g, g) - La @ La.T
        return P + 2.0 * extra

    def rounding_cross(self, keys: np.ndarray) -> np.ndarray | None:
        """Covariance of consecutive increments' rounding errors, ``X_n = cov(dphi_(n-1),
        dphi_n) = -L_(n-1) S_e L_n^T`` with the sign left out: returns ``L_(n-1) S_e L_n^T``,
        rad^2, (n, 3, 3) (zero next to unsolved rows), or None without rounding.  Row 0:
        ``L_0 S_e L_0^T / 2``, which stands for the sensors' zero remainder at the start (the
        first reading carries ``e_1`` only), as the C estimator after init or reset.

        ``keys`` (n,): the bit mask of the sensors each row was solved from, -1 if unsolved
        (``last_keys`` after :meth:`solve`).  ``S_e`` = cov of the rounding errors, 1/12 count^2
        each, shared within a class of :meth:`Layout.rounding_classes`.
        """
        if not self.rounding:
            return None
        n = len(keys)
        N = self.layout.n_sensors
        X = np.zeros((n, 3, 3))
        if n and keys[0] >= 0:
            L0, _ = self.gain(((int(keys[0]) >> np.arange(N)) & 1).astype(bool))
            F0 = L0 @ self._S
            X[0] = 0.5 * (F0 @ F0.T)
        if n < 2:
            return X
        pairs = np.stack([keys[:-1], keys[1:]], axis=1)
        ok = (pairs >= 0).all(axis=1)
        uniq, inverse = np.unique(pairs[ok], axis=0, return_inverse=True)
        rows = np.flatnonzero(ok) + 1
        inverse = np.asarray(inverse).reshape(-1)

        def factor(key):
            L, _ = self.gain(((int(key) >> np.arange(N)) & 1).astype(bool))
            return L @ self._S  # (3, K)

        for k, (a, b) in enumerate(uniq):
            X[rows[inverse == k]] = factor(a) @ factor(b).T
        return X


def attitude_covariance(quat: np.ndarray, pattern: np.ndarray, covariances: np.ndarray,
                        rounding_cross: np.ndarray | None = None) -> np.ndarray:
    """Covariance of the attitude error in C, rad^2, shape (n, 3, 3).

    With the estimate written ``R̂_n = R_n Exp(eps_n)``, ``eps_n = eps_(n-1) + R_n^T dphi_n``
    (first order), so the shell-frame covariance is a cumulative sum that needs no loop:
    ``P_S,n = sum_k R_k^T Q_k R_k - (R_(k-1)^T X_k R_k + its transpose)`` and ``P_C,n =
    R_n P_S,n R_n^T``.  ``Q_k`` is the increment covariance (white + rounding), ``X_k``
    (``rounding_cross``, :meth:`IncrementSolver.rounding_cross`) the rounding errors'
    share between rows ``k-1`` and ``k``: a reading carries ``e_k - e_(k-1)``, so
    consecutive increments are correlated, and the rounding errors telescope (bounded in
    the attitude; only the turn between rows lets a small part accumulate).  Unsolved rows
    add nothing (their unknown rotation is flagged instead).  ``quat`` must be finite
    (the chain before unsolved rows are blanked).  With ``pattern`` None,
    ``covariances`` is (n, 3, 3), one per row.
    """
    R = quat_as_matrix(quat)
    if pattern is None:  # one covariance per row (the fold of coning.fold), zero where none
        Q = np.asarray(covariances, float)
    else:
        Q = np.zeros((len(quat), 3, 3))
        ok = pattern >= 0
        Q[ok] = covariances[pattern[ok]]
    Rt = np.swapaxes(R, 1, 2)
    term = Rt @ Q @ R
    if rounding_cross is not None and len(quat):
        # Row 0's "previous" rotation is its own (the start's zero remainder, see rounding_cross).
        Rp = np.concatenate([R[:1], R[:-1]])
        C = np.swapaxes(Rp, 1, 2) @ rounding_cross @ R
        term -= C + np.swapaxes(C, 1, 2)
    PS = np.cumsum(term, axis=0)
    return R @ PS @ Rt


def calibration_jacobian(layout: Layout, phi_c: np.ndarray) -> np.ndarray:
    """Counts per unit of each sensor's ``(misalignment_deg, kx, ky)`` for increments ``phi_c``
    (n, 3) rad: ``J`` (n, N, 2, 3), ``d(c_i)/d(p_i) = counts_per_mm_i (dE_i/dp) H_i phi``
    (paper eq. 16-18: ``E = diag(kx, ky) M'(theta)``)."""
    th = np.radians(layout.misalignment_deg)
    c, s = np.cos(th), np.sin(th)
    kx, ky = layout.scale[:, 0], layout.scale[:, 1]
    z = np.zeros_like(c)
    dE = np.stack([  # (N, 3, 2, 2): d/dtheta per degree, d/dkx, d/dky
        np.radians(1.0) * np.stack([np.stack([-kx * s, kx * c], -1), np.stack([-ky * c, -ky * s], -1)], -2),
        np.stack([np.stack([c, s], -1), np.stack([z, z], -1)], -2),
        np.stack([np.stack([z, z], -1), np.stack([-s, c], -1)], -2),
    ], 1) * layout.counts_per_mm[:, None, None, None]
    h = np.einsum("iak,nk->nia", layout.sensitivity_mm(), np.where(np.isfinite(phi_c), phi_c, 0.0))  # (n, N, 2) mm
    return np.einsum("ipab,nib->niap", dE, h)


def calibration_covariance(layout: Layout, quat: np.ndarray, phi_c: np.ndarray, gains: np.ndarray,
                           solved: np.ndarray) -> np.ndarray:
    """What the calibration's uncertainty (``layout.calibration_cov``) adds to the attitude
    covariance in C, rad^2 (n, 3, 3).

    An installation error ``dp`` the layout does not know turns each increment by ``L_n J_n
    dp`` (:func:`calibration_jacobian`), the same ``dp`` in every row: the errors add up
    coherently (a spin makes them grow linearly), ``eps_n = R_n sum_k R_k^T L_k J_k dp``, and
    the covariance is ``F_n S F_n^T`` with ``F_n`` that sum and ``S`` the parameters'
    covariance: all of it (``layout.calibration_cov_full``, a self-calibration's parameters
    being correlated between sensors) or its per-sensor blocks.
    ``gains`` (n, 3, 2N): each row's gain (zero where unsolved, ``solved`` False).
    """
    n, N = len(quat), layout.n_sensors
    J = calibration_jacobian(layout, phi_c)  # (n, N, 2, 3)
    G = np.einsum("nkia,niap->nkip", gains.reshape(n, 3, N, 2), J)  # (n, 3, N, 3)
    G[~solved] = 0.0
    R = quat_as_matrix(quat)
    Rt = np.swapaxes(R, 1, 2)
    F = np.cumsum(np.einsum("nkl,nlip->nkip", Rt, G), axis=0)
    F = np.einsum("nkl,nlip->nkip", R, F)
    if layout.calibration_cov_full is not None:
        Ff = F.reshape(n, 3, 3 * N)  # columns 3 i + p: sensor i's parameter p, as the full matrix
        return Ff @ layout.calibration_cov_full @ np.swapaxes(Ff, 1, 2)
    return np.einsum("nkip,ipq,nliq->nkl", F, layout.calibration_cov, F)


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
