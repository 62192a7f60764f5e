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

__all__ = ["IncrementSolver", "attitude_covariance", "euler_sigma_deg", "MAX_INCREMENT_RAD"]

# A pattern of sensors observes all three axes when the smallest eigenvalue of its
# information exceeds this fraction of the full layout's largest.
_SINGULAR = 1e-10
#: Largest plausible increment per sample (csrc: OSP_MAX_INCREMENT_RAD).
MAX_INCREMENT_RAD = np.pi


class IncrementSolver:
    """Weighted least-squares increments of a layout (paper eq. 5-7).

    ``phi_c = (B^T W B)^-1 B^T W m``, with ``B_i = E_i H_i`` the reading matrix that
    includes the calibration (misalignment and scale, docs/conventions.md §2), ``m_i = c_i /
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
