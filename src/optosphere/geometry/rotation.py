"""Quaternions, rotation vectors and Z-Y-X Euler angles (docs/conventions.md §1).

One convention everywhere: Hamilton product, scalar first ``q = (w, x, y, z)``,
``v_C = q ⊗ v_S ⊗ q*``; outputs have ``w >= 0``.  All functions are vectorised
over leading axes, like :mod:`scipy.spatial.transform`, and are tested against it.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "quat_multiply",
    "quat_conjugate",
    "quat_from_rotvec",
    "quat_as_rotvec",
    "quat_as_matrix",
    "quat_from_matrix",
    "quat_as_euler_zyx_deg",
    "quat_from_euler_zyx_deg",
    "quat_canonical",
    "quat_chain",
    "euler_zyx_jacobian_inv",
]


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q``.

    Parameters
    ----------
    p, q : array_like, shape (..., 4)
        Quaternions, scalar first; broadcast against each other.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate ``q*`` (the inverse of a unit quaternion), shape (..., 4)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_canonical(q: np.ndarray) -> np.ndarray:
    """Normalise to unit length and flip the sign so that ``w >= 0`` (docs/conventions.md §1)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_from_rotvec(phi_rad: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector ``phi`` (paper eq. 8).

    Parameters
    ----------
    phi_rad : array_like, shape (..., 3)
        Rotation vectors in radians: direction is the axis, length the angle.

    Returns
    -------
    ndarray, shape (..., 4)
        ``[cos(|phi|/2), phi/|phi| sin(|phi|/2)]``; exact (series) for tiny angles.
    """
    phi = np.asarray(phi_rad, dtype=float)
    angle = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * angle
    small = angle < 1e-4
    # sin(a/2)/a, with its Taylor series where the division would lose digits.
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * phi], axis=-1)


def quat_as_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector (radians, shape (..., 3)) of quaternions, angle in [0, pi]."""
    q = quat_canonical(q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    small = s < 1e-8
    k = np.where(small, 2.0 / np.where(small, q[..., :1], 1.0), angle / np.where(small, 1.0, s))
    return k * v


def quat_as_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``R`` with ``v_C = R v_S``, shape (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Quaternion (w >= 0) of rotation matrices, shape (..., 3, 3) -> (..., 4)."""
    R = np.asarray(R, dtype=float)
    # Shepperd's method: pick the largest of the four squared components for stability.
    tr = np.trace(R, axis1=-2, axis2=-1)
    d = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], -1)
    i = np.argmax(d, axis=-1)
    out = np.empty(R.shape[:-2] + (4,))
    r = R
    cand = [
        np.stack([1 + tr, r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1),
        np.stack([r[..., 2, 1] - r[..., 1, 2], 1 + 2 * r[..., 0, 0] - tr, r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0]], -1),
        np.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0], 1 + 2 * r[..., 1, 1] - tr, r[..., 1, 2] + r[..., 2, 1]], -1),
        np.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1], 1 + 2 * r[..., 2, 2] - tr], -1),
    ]
    for k in range(4):
        sel = i == k
        out[sel] = cand[k][sel]
    return quat_canonical(out)


def quat_as_euler_zyx_deg(q: np.ndarray) -> np.ndarray:
    """Euler angles ``[psi_z, psi_y, psi_x]`` in degrees, ``R = Rz Ry Rx`` (docs/conventions.md §1).

    ``psi_z`` and ``psi_x`` lie in (-180, 180], ``psi_y`` in [-90, 90]. At gimbal lock
    (``|psi_y| = 90``) ``psi_x`` is set to 0 and the whole rotation about z goes to
    ``psi_z``, as scipy does.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    R = quat_as_matrix(q)
    s = -R[..., 2, 0]
    psi_y = np.arcsin(np.clip(s, -1.0, 1.0))
    lock = np.abs(s) > 1.0 - 1e-12
    psi_x = np.where(lock, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    psi_z = np.where(
        lock,
        np.arctan2(-R[..., 0, 1], R[..., 1, 1]),
        np.arctan2(R[..., 1, 0], R[..., 0, 0]),
    )
    e = np.degrees(np.stack([psi_z, psi_y, psi_x], axis=-1))
    # atan2 returns -180 for a negative zero; the contract's interval is (-180, 180].
    e[..., [0, 2]] = np.where(e[..., [0, 2]] <= -180.0, e[..., [0, 2]] + 360.0, e[..., [0, 2]])
    return e


def quat_from_euler_zyx_deg(euler_deg: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_as_euler_zyx_deg`: ``[psi_z, psi_y, psi_x]`` (deg) -> (..., 4)."""
    e = np.radians(np.asarray(euler_deg, dtype=float))
    z, y, x = e[..., 0], e[..., 1], e[..., 2]
    zeros = np.zeros_like(z)
    qz = np.stack([np.cos(z / 2), zeros, zeros, np.sin(z / 2)], -1)
    qy = np.stack([np.cos(y / 2), zeros, np.sin(y / 2), zeros], -1)
    qx = np.stack([np.cos(x / 2), np.sin(x / 2), zeros, zeros], -1)
    return quat_canonical(quat_multiply(quat_multiply(qz, qy), qx))


def euler_zyx_jacobian_inv(euler_deg: np.ndarray) -> np.ndarray:
    """Map from a small C-frame rotation to Z-Y-X Euler-angle changes, shape (..., 3, 3).

    A small left perturbation ``Exp(e) R`` of ``R = Rz Ry Rx`` changes
    ``[psi_z, psi_y, psi_x]`` by ``J^-1 e`` (radians), where ``J = [e_z, Rz e_y, Rz Ry e_x]``
    and, written out, ``J^-1 = [[sy cz/cy, sy sz/cy, 1], [-sz, cz, 0], [cz/cy, sz/cy, 0]]``.
    Used to turn the attitude covariance into 1-sigma Euler angles; infinite at
    ``|psi_y| = 90`` (gimbal lock), where the angles are not defined by the attitude.
    """
    e = np.radians(np.asarray(euler_deg, dtype=float))
    z, y = e[..., 0], e[..., 1]
    cz, sz, sy = np.cos(z), np.sin(z), np.sin(y)
    cy = np.cos(y)
    zero, one = np.zeros_like(z), np.ones_like(z)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_cy = np.where(np.abs(cy) > 1e-9, 1.0 / cy, np.inf)  # the C core's OSP_SIGMA_LOCK
        J = np.stack(
            [
                np.stack([sy * cz * inv_cy, sy * sz * inv_cy, one], -1),
                np.stack([-sz, cz, zero], -1),
                np.stack([cz * inv_cy, sz * inv_cy, zero], -1),
            ],
            axis=-2,
        )
    return np.where(np.isnan(J), np.inf, J)  # inf * 0 at the lock: still undefined


def _scan_left(p: np.ndarray) -> np.ndarray:
    """Cumulative ``Q_n = p_n ⊗ ... ⊗ p_1`` of shape (n, 4), in O(n) vectorised work.

    A two-level blocked scan: products inside blocks of length ``b`` run in ``b``
    vectorised steps across all blocks at once, the block totals are scanned the same
    way (recursively), and one more product applies each block's prefix.
    """
    n = len(p)
    if n <= 64:
        out = np.empty_like(p)
        acc = np.array([1.0, 0.0, 0.0, 0.0])
        for k in range(n):
            acc = quat_multiply(p[k], acc)
            out[k] = acc
        return out
    b = int(np.ceil(np.sqrt(n)))
    m = -(-n // b)
    padded = np.empty((m * b, 4))
    padded[:n] = p
    padded[n:] = (1.0, 0.0, 0.0, 0.0)
    blocks = padded.reshape(m, b, 4)
    inner = np.empty_like(blocks)
    inner[:, 0] = blocks[:, 0]
    for k in range(1, b):
        inner[:, k] = quat_multiply(blocks[:, k], inner[:, k - 1])
    totals = _scan_left(inner[:, -1])
    prefix = np.empty((m, 4))
    prefix[0] = (1.0, 0.0, 0.0, 0.0)
    prefix[1:] = totals[:-1]
    out = quat_multiply(inner, prefix[:, None, :]).reshape(m * b, 4)[:n]
    return out


def quat_chain(q_increment: np.ndarray, q0: np.ndarray | None = None) -> np.ndarray:
    """Attitude after every increment: ``q_n = q_inc_n ⊗ q_(n-1)`` (docs/conventions.md §1, eq. 13-15).

    Parameters
    ----------
    q_increment : array_like, shape (n, 4)
        Increment quaternions, the C-frame rotation of every interval.
    q0 : array_like, shape (4,), optional
        Attitude before the first increment; identity by default.

    Returns
    -------
    ndarray, shape (n, 4)
        Unit quaternions with ``w >= 0``.
    """
    p = np.asarray(q_increment, dtype=float).reshape(-1, 4)
    out = _scan_left(p) if len(p) else p.copy()
    if q0 is not None:
        out = quat_multiply(out, np.asarray(q0, dtype=float))
    return quat_canonical(out) if len(out) else out
