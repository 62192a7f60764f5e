"""Calibration without a reference: the sensors' redundancy, its gauge and its limits."""

import time

import numpy as np
import pytest

import optosphere as osp
from optosphere.calibration.selfcal import self_calibrate

from _calib_helpers import PAPER_THETA_DEG, built, random_layout, z_limit

GOAL_DEG = 0.008  # issue 3: without a reference every angle within 0.008 deg in the paper's set-up


def _in_gauge(truth: osp.Layout, design: osp.Layout) -> np.ndarray:
    """The true scales expressed in the gauge the calibration uses: mean of all = the design's mean."""
    return truth.scale * (design.scale.mean() / truth.scale.mean())


@pytest.mark.parametrize("model", ["misalignment", "full"])
def test_paper_setup_over_seeds(model):
    design = osp.Layout.octant(radius_mm=100.0)
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    errs, sig = [], []
    for seed in (21, 22, 23):
        sim = osp.simulate(design, truth_layout=truth, seed=seed)
        res = osp.calibrate_report(sim.log, design, model=model)
        assert res.method == "self" and res.converged and res.iterations <= 6
        errs.append(res.misalignment_deg - PAPER_THETA_DEG)
        sig.append(res.sigma_misalignment_deg)
        if model == "full":
            assert len(res.unobservable) == 1 and "common scale" in res.unobservable[0]
            assert res.scale.mean() == pytest.approx(1.0, abs=1e-12)
            assert np.all(np.abs(res.scale - 1.0) <= z_limit(16) * res.sigma_scale)
        else:
            assert res.unobservable == []  # on the octant even a common turn of all sensors is observable
        assert 0.9 < res.chi2_dof < 1.1
    errs, sig = np.array(errs), np.array(sig)
    assert np.all(np.abs(errs) <= z_limit(errs.size) * sig)
    assert sig.max() < GOAL_DEG / 4
    assert np.abs(errs).max() < GOAL_DEG


def test_fisher_null_space_is_the_common_scale():
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    sim = osp.simulate(design, truth_layout=truth, duration_s=20.0, seed=24)
    y = sim.log.counts / design.counts_per_mm[None, :, None]
    w = np.full((len(y), 8), 1 / 0.0009**2)
    r = self_calibrate(y, w, design.sensitivity_mm(), np.zeros(8), np.ones((8, 2)), model="full")
    lam, V = np.linalg.eigh(r.fisher)
    assert lam[0] < 1e-9 * lam[-1] < lam[1]  # exactly one null direction
    scale_dir = np.zeros(24)
    scale_dir[1::3], scale_dir[2::3] = r.scale[:, 0], r.scale[:, 1]
    assert abs(V[:, 0] @ scale_dir) / np.linalg.norm(scale_dir) > 1 - 1e-6
    # the gauge fixes the mean of all scale factors: the covariance gives that mean no variance
    mean_scale = np.zeros(24)
    mean_scale[1::3] = mean_scale[2::3] = 1 / 16
    assert abs(mean_scale @ r.cov @ mean_scale) < 1e-12 * np.trace(r.cov) / 24


@pytest.mark.parametrize("seed,n_sensors", [(201, 5), (202, 6), (203, 8), (204, 10)])
def test_random_layouts_full_model(seed, n_sensors):
    rng = np.random.default_rng(seed)
    design = random_layout(rng, n_sensors)
    truth = built(design, rng, theta_max_deg=5.0, scale_sigma=0.02)
    sim = osp.simulate(design, truth_layout=truth, duration_s=60.0, seed=seed)
    res = osp.calibrate_report(sim.log, design, model="full")
    assert res.converged
    z = z_limit(3 * n_sensors)
    determined = res.sigma_misalignment_deg < np.degrees(0.01)
    assert np.all(np.abs(res.misalignment_deg - truth.misalignment_deg) <= z * res.sigma_misalignment_deg)
    assert np.all(np.abs(res.scale - _in_gauge(truth, design)) <= z * res.sigma_scale)
    assert determined.all(), res.unobservable


def test_speed_100_s_at_50_hz():
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG, scale=np.full((8, 2), 1.01))
    sim = osp.simulate(design, truth_layout=truth, seed=25)
    t0 = time.perf_counter()
    # The plain fit (the robust one refits 2-3 times with the monitor: benchmarks, not here).
    osp.calibrate(sim.log, design, model="full", robust=False, estimate_noise=False, check_mounting=False)
    assert time.perf_counter() - t0 < 1.0


def test_poor_motion_is_reported_with_honest_sigma():
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG, scale=1 + 0.01 * np.random.default_rng(3).standard_normal((8, 2)))
    sim = osp.simulate(design, truth_layout=truth, duration_s=20.0, seed=26, motion_kind="spin")
    res = osp.calibrate_report(sim.log, design, model="full")
    # A constant spin excites few combinations of the 24 parameters: it says so ...
    assert any("combinations" in u and "motion" in u for u in res.unobservable)
    assert sum(u.startswith("sensor ") for u in res.unobservable) >= 1
    # ... and the 1σ it gives covers the actual errors (no false precision)
    err = np.abs(res.misalignment_deg - truth.misalignment_deg)
    assert np.all(err <= z_limit(8) * res.sigma_misalignment_deg)
    assert np.all(np.abs(res.scale - _in_gauge(truth, design)) <= z_limit(16) * res.sigma_scale)


def test_self_history_over_time():
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    sim = osp.simulate(design, truth_layout=truth, duration_s=40.0, seed=27)
    res = osp.calibrate_report(sim.log, design, self_history=20)
    h = res.history
    assert len(h.t) == 20 and h.t[-1] == sim.t[-1]
    np.testing.assert_allclose(h.misalignment_deg[-1], res.misalignment_deg, atol=1e-9)
    # 1σ shrinks as data accumulate, about as 1/sqrt(time)
    s = h.sigma_misalignment_deg
    assert np.all(np.diff(s, axis=0) < 0)
    np.testing.assert_allclose(s[4] / s[-1], np.sqrt(h.t[-1] / h.t[4]), rtol=0.1)
    # a prefix's estimate is consistent with the truth within its own 1σ
    assert np.all(np.abs(h.misalignment_deg - PAPER_THETA_DEG) <= z_limit(s.size) * s)
    assert np.all(res.settle_time_s <= 40.0)
