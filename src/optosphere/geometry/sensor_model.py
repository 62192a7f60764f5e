"""The installation model of one sensor and the regressors the calibrators use (paper Section 3).

A sensor's reported reading is ``m' = E m`` with ``m = H phi`` the ideal reading (mm) and
``E = diag(kx, ky) M'(theta)`` (docs/conventions.md §2, paper eq. 16-18).  This module holds ``E`` as a
function of ``(theta, kx, ky)`` with its derivatives, the linear regressors of the paper's
eq. 20 and of the full 2x2 model, the decomposition of a general 2x2 ``E`` back into
``(theta, kx, ky)`` plus the non-orthogonality of its two axes.  Everything is vectorised over
leading axes.  (The weights of the readings, which need a log, are in
:mod:`optosphere.calibration.weights`.)
"""

from __future__ import annotations

import numpy as np

from .layout import misalignment_matrix

__all__ = [
    "installation_matrix",
    "installation_jacobian",
    "paper_regressor",
    "full_regressor",
    "decompose_installation",
]


def installation_matrix(theta_rad, scale) -> np.ndarray:
    """``E = diag(kx, ky) M'(theta)`` (docs/conventions.md §2, paper eq. 17-18).

    Parameters
    ----------
    theta_rad : array_like, shape (...)
        Misalignment about the optical axis, rad.
    scale : array_like, shape (..., 2)
        ``(kx, ky)``.

    Returns
    -------
    ndarray, shape (..., 2, 2)
    """
    return np.asarray(scale, float)[..., :, None] * misalignment_matrix(np.asarray(theta_rad, float))


def installation_jacobian(theta_rad, scale) -> np.ndarray:
    """Derivatives of ``E`` with respect to ``(theta, kx, ky)``, shape (..., 3, 2, 2)."""
    th = np.asarray(theta_rad, float)
    k = np.asarray(scale, float)
    c, s = np.cos(th), np.sin(th)
    z = np.zeros_like(c)
    kx, ky = k[..., 0], k[..., 1]
    d_theta = np.stack([np.stack([-kx * s, kx * c], -1), np.stack([-ky * c, -ky * s], -1)], -2)
    d_kx = np.stack([np.stack([c, s], -1), np.stack([z, z], -1)], -2)
    d_ky = np.stack([np.stack([z, z], -1), np.stack([-s, c], -1)], -2)
    return np.stack([d_theta, d_kx, d_ky], -3)


def paper_regressor(m) -> np.ndarray:
    """Paper eq. 20-21: ``A = [[m_y, m_x], [-m_x, m_y]]`` so that ``M'(theta) m = A [a, b]``.

    With ``a = sin theta``, ``b = cos theta``.

    Parameters
    ----------
    m : array_like, shape (..., 2)
        Ideal readings ``[m_x, m_y]``, mm.

    Returns
    -------
    ndarray, shape (..., 2, 2)
    """
    m = np.asarray(m, float)
    mx, my = m[..., 0], m[..., 1]
    return np.stack([np.stack([my, mx], -1), np.stack([-mx, my], -1)], -2)


def full_regressor(m) -> np.ndarray:
    """``A`` with ``E m = A [e11, e12, e21, e22]`` (row-major ``E``), shape (..., 2, 4)."""
    m = np.asarray(m, float)
    z = np.zeros_like(m)
    return np.stack([np.concatenate([m, z], -1), np.concatenate([z, m], -1)], -2)


def decompose_installation(e) -> tuple[np.ndarray, np.ndarray]:
    """A general 2x2 ``E`` -> ``(theta, kx, ky, delta)`` and the Jacobian of that map.

    ``theta = atan2(e12 - e21, e11 + e22)`` is exact for ``E = diag(kx, ky) M'(theta)``
    whatever ``kx, ky`` (the rotation part of ``E``); ``kx, ky`` are the lengths of the
    rows (each row is one sensing axis); ``delta = atan2(e12, e11) - atan2(-e21, e22)``
    is the non-orthogonality: how far the x axis is turned beyond the y axis, zero for
    the model of docs/conventions.md §2.

    Parameters
    ----------
    e : array_like, shape (..., 4)
        ``[e11, e12, e21, e22]``.

    Returns
    -------
    values : ndarray, shape (..., 4)
        ``[theta (rad), kx, ky, delta (rad)]``.
    jacobian : ndarray, shape (..., 4, 4)
        ``d values / d e``.
    """
    e = np.asarray(e, float)
    e11, e12, e21, e22 = np.moveaxis(e, -1, 0)
    u, v = e12 - e21, e11 + e22
    r2 = u * u + v * v
    kx, ky = np.hypot(e11, e12), np.hypot(e21, e22)
    theta = np.arctan2(u, v)
    delta = np.arctan2(e12, e11) - np.arctan2(-e21, e22)
    delta = (delta + np.pi) % (2 * np.pi) - np.pi
    z = np.zeros_like(e11)
    d_theta = np.stack([-u / r2, v / r2, -v / r2, -u / r2], -1)
    d_kx = np.stack([e11 / kx, e12 / kx, z, z], -1)
    d_ky = np.stack([z, z, e21 / ky, e22 / ky], -1)
    # d atan2(e12, e11) and d atan2(-e21, e22)
    d_tx = np.stack([-e12 / kx**2, e11 / kx**2, z, z], -1)
    d_ty = np.stack([z, z, -e22 / ky**2, e21 / ky**2], -1)
    jac = np.stack([d_theta, d_kx, d_ky, d_tx - d_ty], -2)
    return np.stack([theta, kx, ky, delta], -1), jac
