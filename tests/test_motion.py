"""Continuous motion in the simulator: rates, their exact integrals, the truth at any instant."""

import numpy as np
import pytest

import optosphere as osp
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


def test_simulation_of_continuous_motion():
    sim = osp.simulate(duration_s=2.0, dt_s=0.01, motion_kind=Coning(4.0, 2.0), noise=False)
    # The sensors read the integrated rate; the truth is the attitude at each sample time ...
    np.testing.assert_array_equal(sim.log.counts, osp.simulation.readings_counts(sim.truth_layout, sim.dtheta_c))
    np.testing.assert_allclose(sim.truth_quat(sim.t), sim.quat, atol=1e-15)
    # ... and the rotation vector of each interval differs from the integrated rate (coning).
    chained = osp.geometry.rotation.quat_chain(osp.geometry.rotation.quat_from_rotvec(sim.phi_c))
    assert np.abs(np.abs(np.sum(chained * sim.quat, axis=1)) - 1).max() < 1e-13
    assert 1e-7 < np.abs(sim.phi_c - sim.dtheta_c).max() < 1e-5
    assert sim.log.motion_model is None  # physical motion: the estimator's default model applies
    # The truth between samples: at mid-interval.
    mid = sim.truth_quat(sim.t[:3] - 0.005)
    assert mid.shape == (3, 4) and np.all(np.abs(np.linalg.norm(mid, axis=1) - 1) < 1e-15)
    # The paper's steps stay as they were, and their log says how they were made.
    paper = osp.simulate(duration_s=1.0, seed=1)
    assert paper.log.motion_model == "fixed-axis" and paper.motion is None
    np.testing.assert_array_equal(paper.dtheta_c, paper.phi_c)


@pytest.mark.parametrize("kind", ["smooth", "coning", "vibration", "manoeuvre"])
def test_named_continuous_motions(kind):
    sim = osp.simulate(duration_s=3.0, dt_s=0.005, motion_kind=kind, cone_hz=2.0, cone_deg=1.0, noise=False, seed=2)
    assert sim.motion is not None and len(sim.t) == 600
    rate = np.degrees(np.linalg.norm(sim.dtheta_c, axis=1)) / 0.005
    assert 0.5 < rate.max() < 1000.0  # deg/s: something moves, nothing absurd
    again = osp.simulate(duration_s=3.0, dt_s=0.005, motion_kind=kind, cone_hz=2.0, cone_deg=1.0, noise=False, seed=2)
    np.testing.assert_array_equal(sim.log.counts, again.log.counts)


@pytest.mark.parametrize("kind", ["smooth", "vibration", "manoeuvre"])
def test_long_runs_are_evaluated_in_chunks_with_the_same_values(kind, monkeypatch):
    # A continuous motion's truth is evaluated a chunk of rows at a time (a 1-hour 1 kHz run
    # in one go needed ~28 GB of temporaries); chunks of 7 rows give the one-chunk values.
    from optosphere.simulation import simulator
    args = dict(duration_s=1.0, dt_s=0.005, motion_kind=kind, cone_hz=2.0, cone_deg=1.0, seed=4)
    whole = osp.simulate(**args)
    monkeypatch.setattr(simulator, "_TRUTH_ROWS", 7)
    chunked = osp.simulate(**args)
    for name in ("dtheta_c", "phi_c", "quat"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name))
    np.testing.assert_array_equal(chunked.log.counts, whole.log.counts)
