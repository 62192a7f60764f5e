"""Continuous motion (simulation/motion.py): the rate is the attitude's derivative, its integral exact to 1e-13."""

import numpy as np
import pytest

from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply
from optosphere.simulation import motion as M
from optosphere.simulation.motion import Coning, Compose, Turn, Vibration, vibration_spectrum


def _motions():
    rng = np.random.default_rng(3)
    f, a, p = vibration_spectrum(rng, f_lo_hz=2.0, f_hi_hz=450.0, rms_deg=0.5)
    return {
        "cone": Coning(5.0, 3.0, axis=(1, 2, 3), phase_rad=0.3),
        "vibration": Vibration(f, a, p),
        "turns+cone": Compose(Turn((0, 0, 1), 120, 0.0, 0.7), Turn((1, 0, 0), -60, 0.2, 0.6), Coning(30.0, 0.5)),
    }


@pytest.mark.parametrize("name", ["cone", "vibration", "turns+cone"])
def test_rate_is_the_derivative_of_the_attitude(name):
    # dR/dt = [omega_C x] R: the rotation vector of q(t+h) q(t-h)* over 2h is omega_C to h^2;
    # Richardson's extrapolation of two steps makes it h^4 (lines up to 450 Hz).
    m = _motions()[name]
    t = np.linspace(0.013, 0.9, 23)

    def fd(h):
        return quat_as_rotvec(quat_multiply(m.quat(t + h), quat_conjugate(m.quat(t - h)))) / (2 * h)

    fd = (4 * fd(1e-5) - fd(2e-5)) / 3
    w = m.rate_c(t)
    assert np.abs(fd - w).max() <= 1e-6 * np.abs(w).max()
    np.testing.assert_allclose(m.quat(np.zeros(1))[0], [1, 0, 0, 0], atol=1e-15)  # S = C at the start


@pytest.mark.parametrize("name", ["cone", "vibration", "turns+cone"])
def test_increments_are_integrated_to_1e_12(name, monkeypatch):
    # 1 ms intervals with lines up to 450 Hz (0.9 of Nyquist): 16 Gauss points against 40,
    # and for the cone the closed form against quadrature.
    m = _motions()[name]
    t0 = np.arange(0.0, 1.0, 1e-3)
    t1 = t0 + 1e-3
    d16 = m.dtheta_c(t0, t1)
    if name == "cone":
        np.testing.assert_allclose(M.Motion.dtheta_c(m, t0, t1), d16, rtol=0, atol=1e-15)
    x, w = np.polynomial.legendre.leggauss(40)
    monkeypatch.setattr(M, "_GL_X", x)
    monkeypatch.setattr(M, "_GL_W", w)
    monkeypatch.setattr(M, "GAUSS_NODES", 40)
    assert np.abs(M.Motion.dtheta_c(m, t0, t1) - d16).max() <= 1e-13
