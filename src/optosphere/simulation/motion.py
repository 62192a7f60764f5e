"""Continuous motion of the shell: attitude and angular velocity as smooth functions of time.

A physical shell does not turn about a fixed axis within each sample interval (the paper's
simulation does).  Here the attitude ``R(t)`` (C axes -> S axes, docs/conventions.md §1) is a smooth function
of time with ``dR/dt = [omega_C x] R``; the sensors, fixed in C, measure over each interval the
integral of ``omega_C`` (``dtheta_c``), which differs from the interval's rotation vector
``phi_c = Log(R_n R_(n-1)^T)`` by the non-commutativity ("coning") of the motion.

Every motion gives, at any instant, its attitude (:meth:`Motion.quat`) and angular velocity in
C (:meth:`Motion.rate_c`), and over any interval the exact integral of the rate
(:meth:`Motion.dtheta_c`: closed form for a cone, else 16-point Gauss-Legendre quadrature on
each piece between the motion's break points, error below 1e-13 rad per interval up to the
Nyquist frequency of the sampling, checked in ``tests/test_motion.py``).

>>> import numpy as np
>>> cone = Coning(freq_hz=1.0, half_angle_deg=1.0)
>>> d = cone.dtheta_c(np.array([0.0]), np.array([1.0]))   # one full period
>>> bool(np.allclose(d[0, :2], 0.0, atol=1e-15)), round(float(d[0, 2]), 9)   # the rectified rate, along the axis
(True, 0.00095696)
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..geometry.rotation import quat_as_matrix, quat_as_rotvec, quat_conjugate, quat_from_rotvec, quat_multiply

__all__ = ["Motion", "Coning", "Vibration", "Turn", "Compose", "vibration_spectrum", "left_jacobian_apply",
           "GAUSS_NODES"]

#: Gauss-Legendre nodes per piece of an interval (exact for polynomials of degree 31).
GAUSS_NODES = 16
_GL_X, _GL_W = np.polynomial.legendre.leggauss(GAUSS_NODES)


def left_jacobian_apply(phi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``J_l(phi) v`` with the left Jacobian of SO(3), shapes (..., 3).

    ``d/dt Exp(phi) = [ (J_l(phi) dphi/dt) x ] Exp(phi)``: the angular velocity in C of an
    attitude written as a rotation vector.  ``J_l = I + (1 - cos a)/a^2 [phi x] +
    (a - sin a)/a^3 [phi x]^2``, a = |phi|, with series below 1e-3 rad.
    """
    phi = np.asarray(phi, float)
    v = np.asarray(v, float)
    a2 = np.einsum("...i,...i->...", phi, phi)
    a = np.sqrt(a2)
    small = a < 1e-3
    with np.errstate(invalid="ignore", divide="ignore"):
        c1 = np.where(small, 0.5 - a2 / 24.0 + a2 * a2 / 720.0, (1.0 - np.cos(a)) / np.where(small, 1.0, a2))
        c2 = np.where(small, 1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0,
                      (a - np.sin(a)) / np.where(small, 1.0, a2 * a))
    pv = np.cross(phi, v)
    return v + c1[..., None] * pv + c2[..., None] * np.cross(phi, pv)


class Motion:
    """Attitude as a smooth function of time; ``R(0) = I`` (S coincides with C at the start).

    Subclasses give :meth:`quat` and :meth:`rate_c`; :meth:`dtheta_c` integrates the rate.
    """

    #: Times where a derivative of the rate jumps (quadrature splits intervals there), s.
    breaks: tuple = ()

    def quat(self, t_s: np.ndarray) -> np.ndarray:
        """Attitude at ``t_s`` (n,), quaternion (n, 4), w first, C axes -> S axes."""
        raise NotImplementedError

    def rate_c(self, t_s: np.ndarray) -> np.ndarray:
        """Angular velocity ``omega_C`` at ``t_s`` (n,), rad/s in C, (n, 3)."""
        raise NotImplementedError

    def dtheta_c(self, t0_s: np.ndarray, t1_s: np.ndarray) -> np.ndarray:
        """Integral of ``omega_C`` over each interval ``[t0, t1]``, rad, (n, 3): what the
        sensors measure (docs/conventions.md §2).  Gauss-Legendre on each piece between break points."""
        t0 = np.atleast_1d(np.asarray(t0_s, float))
        t1 = np.atleast_1d(np.asarray(t1_s, float))
        out = self._gauss(t0, t1)
        for b in self.breaks:
            hit = np.flatnonzero((t0 < b) & (b < t1))
            if hit.size:
                out[hit] = self._gauss(t0[hit], np.full(hit.size, b)) + self._gauss(np.full(hit.size, b), t1[hit])
        return out

    def _gauss(self, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        half = 0.5 * (t1 - t0)
        mid = 0.5 * (t1 + t0)
        tt = (mid[:, None] + half[:, None] * _GL_X[None, :]).ravel()
        w = self.rate_c(tt).reshape(len(t0), GAUSS_NODES, 3)
        return half[:, None] * np.einsum("k,nkj->nj", _GL_W, w)

    def phi_c(self, t0_s: np.ndarray, t1_s: np.ndarray) -> np.ndarray:
        """The true rotation vector of each interval, ``Log(R(t1) R(t0)^T)``, rad in C (n, 3)."""
        q = quat_multiply(self.quat(t1_s), quat_conjugate(self.quat(t0_s)))
        return quat_as_rotvec(q)


class Coning(Motion):
    """Classical coning: the rotation vector of half-angle ``alpha`` sweeps a cone.

    ``R(t) = Q Exp(alpha u(t)) Exp(alpha u(0))^T Q^T`` with ``u(t) = (cos, sin, 0)(2 pi f t +
    phase)``; ``Q`` turns the cone's axis from z to ``axis``.  The rate is
    ``omega_C = Q Omega [sin(alpha) v(t) + (1 - cos alpha) e_z]`` (``v = du/dt / Omega``):
    an oscillation of amplitude ``Omega sin(alpha)`` about two axes in quadrature, and the
    rectified rate ``Omega (1 - cos alpha)`` about the cone axis that a chain taking
    ``phi = dtheta`` misses in part.  Its integral is closed form.

    Parameters
    ----------
    freq_hz : cone frequency, Hz
    half_angle_deg : half-angle, degrees
    axis : (3,) cone axis in C (default z)
    phase_rad : phase of the sweep at t = 0
    """

    def __init__(self, freq_hz: float, half_angle_deg: float, axis: Sequence[float] = (0.0, 0.0, 1.0),
                 phase_rad: float = 0.0):
        self.freq_hz = float(freq_hz)
        self.half_angle_rad = np.radians(float(half_angle_deg))
        self.phase_rad = float(phase_rad)
        z = np.asarray(axis, float)
        z = z / np.linalg.norm(z)
        # Q: a rotation that carries e_z onto the axis (columns: an orthonormal frame).
        x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
        x /= np.linalg.norm(x)
        self._Q = np.column_stack([x, np.cross(z, x), z])
        self._q0 = quat_conjugate(self._q_cone(np.zeros(1)))[0]

    def _q_cone(self, t: np.ndarray) -> np.ndarray:
        ang = 2 * np.pi * self.freq_hz * np.asarray(t, float) + self.phase_rad
        u = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=-1) @ self._Q.T
        return quat_from_rotvec(self.half_angle_rad * u)

    def quat(self, t_s):
        return quat_multiply(self._q_cone(t_s), self._q0)

    def rate_c(self, t_s):
        om = 2 * np.pi * self.freq_hz
        ang = om * np.asarray(t_s, float) + self.phase_rad
        a = self.half_angle_rad
        w = np.stack([-np.sin(a) * np.sin(ang), np.sin(a) * np.cos(ang), np.full_like(ang, 1 - np.cos(a))], axis=-1)
        return om * w @ self._Q.T

    def dtheta_c(self, t0_s, t1_s):
        om = 2 * np.pi * self.freq_hz
        a0 = om * np.atleast_1d(np.asarray(t0_s, float)) + self.phase_rad
        a1 = om * np.atleast_1d(np.asarray(t1_s, float)) + self.phase_rad
        a = self.half_angle_rad
        # cos(a1) - cos(a0) and sin(a1) - sin(a0) as products: no cancellation for short intervals.
        s = np.sin(0.5 * (a1 - a0))
        d = np.stack([-2 * np.sin(a) * np.sin(0.5 * (a1 + a0)) * s, 2 * np.sin(a) * np.cos(0.5 * (a1 + a0)) * s,
                      2 * np.sin(0.5 * a) ** 2 * (a1 - a0)], axis=-1)
        return d @ self._Q.T


def vibration_spectrum(rng: np.random.Generator, *, f_lo_hz: float, f_hi_hz: float, rms_deg: float,
                       n_lines: int = 24) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lines of a flat (band-limited white) angular-vibration spectrum, per axis.

    Returns ``(freq_hz (k,), amplitude_rad (k, 3), phase_rad (k, 3))`` for
    :class:`Vibration`: ``k = n_lines`` frequencies log-spaced in ``[f_lo, f_hi]`` with random
    jitter, equal power per unit bandwidth, independent random phases on each axis (which
    puts pairs of axes in quadrature: coning at every line), total RMS ``rms_deg`` per axis.
    """
    edges = np.geomspace(f_lo_hz, f_hi_hz, n_lines + 1)
    f = edges[:-1] + rng.uniform(0.2, 0.8, n_lines) * np.diff(edges)
    power = np.diff(edges)[:, None] * np.ones((1, 3))  # flat PSD: power per line ~ its bandwidth
    amp = np.sqrt(2 * power / power.sum(axis=0)) * np.radians(rms_deg)
    return f, amp, rng.uniform(0, 2 * np.pi, (n_lines, 3))


class Vibration(Motion):
    """Multi-axis angular vibration: the rotation vector is a sum of sinusoids.

    ``R(t) = Exp(phi(t))``, ``phi_j(t) = sum_k A_kj (sin(2 pi f_k t + p_kj) - sin p_kj)``;
    ``omega_C = J_l(phi) dphi/dt`` (:func:`left_jacobian_apply`).

    Parameters
    ----------
    freq_hz : (k,) line frequencies, Hz
    amplitude_rad : (k, 3) amplitude of each line on each axis of C, rad
    phase_rad : (k, 3) phases, rad
    """

    def __init__(self, freq_hz, amplitude_rad, phase_rad):
        self.w = 2 * np.pi * np.atleast_1d(np.asarray(freq_hz, float))
        self.amp = np.atleast_2d(np.asarray(amplitude_rad, float))
        self.phase = np.atleast_2d(np.asarray(phase_rad, float))
        if self.amp.shape != (len(self.w), 3) or self.phase.shape != self.amp.shape:
            raise ValueError("amplitude_rad and phase_rad must have shape (k, 3) for k frequencies")

    def _phi(self, t):
        arg = self.w[None, :, None] * np.asarray(t, float)[:, None, None] + self.phase[None]
        phi = np.einsum("kj,nkj->nj", self.amp, np.sin(arg)) - np.einsum("kj,kj->j", self.amp, np.sin(self.phase))
        dphi = np.einsum("kj,nkj->nj", self.amp * self.w[:, None], np.cos(arg))
        return phi, dphi

    def quat(self, t_s):
        return quat_from_rotvec(self._phi(np.atleast_1d(t_s))[0])

    def rate_c(self, t_s):
        phi, dphi = self._phi(np.atleast_1d(t_s))
        return left_jacobian_apply(phi, dphi)


class Turn(Motion):
    """A smooth manoeuvre: a turn by ``angle_deg`` about a fixed ``axis`` (in C) between
    ``start_s`` and ``start_s + duration_s``, with a minimum-jerk profile (rate and
    acceleration continuous, zero at both ends).  Alone it is a fixed-axis motion; composed
    with others (:class:`Compose`) it is not."""

    def __init__(self, axis: Sequence[float], angle_deg: float, start_s: float, duration_s: float):
        ax = np.asarray(axis, float)
        self.axis = ax / np.linalg.norm(ax)
        self.angle_rad = np.radians(float(angle_deg))
        self.start_s = float(start_s)
        self.duration_s = float(duration_s)
        self.breaks = (self.start_s, self.start_s + self.duration_s)

    def _tau(self, t):
        return np.clip((np.asarray(t, float) - self.start_s) / self.duration_s, 0.0, 1.0)

    def quat(self, t_s):
        tau = self._tau(np.atleast_1d(t_s))
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        return quat_from_rotvec(self.angle_rad * s[:, None] * self.axis)

    def rate_c(self, t_s):
        tau = self._tau(np.atleast_1d(t_s))
        ds = 30 * tau**2 * (1 - tau) ** 2 / self.duration_s
        return self.angle_rad * ds[:, None] * self.axis


class Compose(Motion):
    """The product of motions: ``R(t) = R_1(t) R_2(t) ... R_m(t)``, so that
    ``omega_C = omega_1 + R_1 omega_2 + R_1 R_2 omega_3 + ...`` (each factor's rate is
    expressed in the frame the factors to its left have turned)."""

    def __init__(self, *motions: Motion):
        if not motions:
            raise ValueError("Compose needs at least one motion")
        self.motions = motions
        self.breaks = tuple(sorted({b for m in motions for b in m.breaks}))

    def quat(self, t_s):
        q = self.motions[0].quat(t_s)
        for m in self.motions[1:]:
            q = quat_multiply(q, m.quat(t_s))
        return q

    def rate_c(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))
        w = self.motions[0].rate_c(t)
        q = self.motions[0].quat(t)
        for m in self.motions[1:]:
            w = w + np.einsum("nij,nj->ni", quat_as_matrix(q), m.rate_c(t))
            q = quat_multiply(q, m.quat(t))
        return w
