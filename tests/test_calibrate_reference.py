"""Calibration with a reference attitude (the paper's method and the full model)."""

import numpy as np
import pytest

import optosphere as osp
from optosphere.simulation.simulator import readings_counts

from _calib_helpers import PAPER_THETA_DEG, built, random_layout, z_limit

GOAL_DEG = 0.005  # issue 3: with a reference every angle within 0.005 deg in the paper's set-up


def _log_from(layout_truth, phi, t, rng, names):
    counts = readings_counts(layout_truth, phi)
    counts += rng.standard_normal(counts.shape) * (layout_truth.noise_mm * layout_truth.counts_per_mm)[None, :, None]
    return osp.Log(t, counts, None, names)


def test_paper_setup_over_seeds():
    design = osp.Layout.octant(radius_mm=100.0)
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    errs, sig = [], []
    for seed in (11, 12, 13):
        sim = osp.simulate(design, truth_layout=truth, seed=seed)
        res = osp.calibrate_report(sim.log, design, reference=(sim.t, sim.quat))
        errs.append(res.misalignment_deg - PAPER_THETA_DEG)
        sig.append(res.sigma_misalignment_deg)
        assert res.unobservable == [] and res.warnings == []
        assert np.all(res.settle_time_s <= 100.0)
        assert res.layout.equals(design.with_errors(misalignment_deg=res.misalignment_deg, name=res.layout.name,
                                                    noise_mm=res.layout.noise_mm,
                                                    calibration_cov=res.layout.calibration_cov))
        # the noise measured from the residuals is the simulated one, to its 1 sigma
        assert np.all(np.abs(res.noise_mm - design.noise_mm) <= z_limit(8) * res.sigma_noise_mm)
    errs, sig = np.array(errs), np.array(sig)
    assert np.all(np.abs(errs) <= z_limit(errs.size) * sig)
    # The goal is reachable at all only because the Cramér-Rao 1σ is a third of it ...
    assert sig.max() < GOAL_DEG / 3
    # ... and met on these seeds, as it is in `optosphere reproduce`.
    assert np.abs(errs).max() < GOAL_DEG
    assert (100 * np.abs(errs) / PAPER_THETA_DEG).max() < 0.15


@pytest.mark.parametrize("seed,n_sensors", [(101, 5), (102, 7), (103, 10)])
def test_full_model_on_random_layouts(seed, n_sensors):
    rng = np.random.default_rng(seed)
    design = random_layout(rng, n_sensors)
    truth = built(design, rng, theta_max_deg=6.0, scale_sigma=0.03)
    sim = osp.simulate(design, truth_layout=truth, duration_s=30.0, seed=seed, motion_kind="smooth", rate_dps=30.0)
    res = osp.calibrate_report(sim.log, design, reference=(sim.t, sim.quat), model="full")
    z = z_limit(4 * n_sensors)
    assert np.all(np.abs(res.misalignment_deg - truth.misalignment_deg) <= z * res.sigma_misalignment_deg)
    assert np.all(np.abs(res.scale - truth.scale) <= z * res.sigma_scale)
    assert np.all(np.abs(res.nonorthogonality_deg) <= z * res.sigma_nonorthogonality_deg)
    np.testing.assert_allclose(res.layout.scale, res.scale)
    # the paper's model on the same instrument without scale errors
    truth_m = truth.with_errors(scale=np.ones((n_sensors, 2)))
    sim = osp.simulate(design, truth_layout=truth_m, duration_s=30.0, seed=seed + 1)
    res = osp.calibrate_report(sim.log, design, reference=(sim.t, sim.quat))
    assert np.all(np.abs(res.misalignment_deg - truth_m.misalignment_deg) <= z_limit(n_sensors) * res.sigma_misalignment_deg)
    assert np.all(np.abs(res.gain - 1.0) <= z_limit(n_sensors) * res.sigma_gain)


def test_scale_error_with_the_paper_model_is_reported():
    design = osp.Layout.octant()
    k = np.ones((8, 2))
    k[1] = 1.02
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG, scale=k)
    sim = osp.simulate(design, truth_layout=truth, duration_s=20.0, seed=7)
    res = osp.calibrate_report(sim.log, design, reference=(sim.t, sim.quat))
    assert abs(res.gain[1] - 1.02) <= z_limit(1) * res.sigma_gain[1]
    assert any("sensor s2" in w and "full model" in w for w in res.warnings)
    assert not any("sensor s1" in w for w in res.warnings)


def test_forgetting_factor_tracks_a_drifting_mount():
    design = osp.Layout.octant()
    rng = np.random.default_rng(8)
    dt, n = 0.02, 5000
    sim = osp.simulate(design, duration_s=n * dt, seed=8, noise=False)
    rate = 1.0 / 100.0  # deg/s: the mount turns by 1 deg over the run
    theta_t = 3.0 + rate * sim.t
    # the true installation at every sample
    E_t = osp.geometry.sensor_model.installation_matrix(np.radians(theta_t)[:, None] * np.ones(8), np.ones((n, 8, 2)))
    B = np.einsum("niab,ibk->niak", E_t, design.sensitivity_mm()) * design.counts_per_mm[None, :, None, None]
    counts = np.einsum("niak,nk->nia", B, sim.phi_c)
    counts += rng.standard_normal(counts.shape) * (design.noise_mm * design.counts_per_mm)[None, :, None]
    log = osp.Log(sim.t, counts, None, design.names)
    lam = 0.995
    res = osp.calibrate_report(log, design, reference=(sim.t, sim.quat), forgetting=lam)
    # Exponential memory lags a linear drift by lam / (1 - lam) samples.
    lag_s = lam / (1 - lam) * dt
    expected = 3.0 + rate * (sim.t[-1] - lag_s)
    z = z_limit(8)
    assert np.all(np.abs(res.misalignment_deg - expected) <= z * res.sigma_misalignment_deg)
    # the whole second half of the history follows the drift the same way
    h = res.history
    late = h.t > 50.0
    exp_h = 3.0 + rate * (h.t[late] - lag_s)
    err_h = np.abs(h.misalignment_deg[late] - exp_h[:, None])
    assert np.all(err_h <= z_limit(err_h.size) * h.sigma_misalignment_deg[late])
    # without forgetting the estimate sits at the drift's average instead (+0.01 deg: the
    # information-weighted mean time differs from the midpoint by ~0.4 s, i.e. ~0.004 deg)
    res1 = osp.calibrate_report(log, design, reference=(sim.t, sim.quat))
    assert np.all(np.abs(res1.misalignment_deg - (3.0 + rate * sim.t[-1] / 2)) <= z * res1.sigma_misalignment_deg + 0.01)
    assert np.all(np.abs(res1.misalignment_deg - theta_t[-1]) > 0.4)


def test_surface_quality_and_missing_readings():
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    sim = osp.simulate(design, truth_layout=truth, duration_s=20.0, seed=9)
    n = len(sim.t)
    rng = np.random.default_rng(9)
    counts = np.array(sim.log.counts)
    gone = rng.random((n, 8)) < 0.1
    gone[:, 0] = False
    counts[gone] = np.nan
    squal = np.full((n, 8), np.nan)
    squal[:, 0] = 8.0  # a quarter of the full weight
    # (the layout's noise as given: this is about the weighting; with the noise measured the
    # two runs would measure slightly different noise)
    kw = dict(estimate_noise=False)
    plain = osp.calibrate_report(osp.Log(sim.t, sim.log.counts, None, design.names), design, (sim.t, sim.quat), **kw)
    res = osp.calibrate_report(osp.Log(sim.t, counts, squal, design.names), design, (sim.t, sim.quat), **kw)
    # the same readings at a quarter of the weight: twice the 1σ (the prior's share is ~1e-9)
    assert res.sigma_misalignment_deg[0] == pytest.approx(2.0 * plain.sigma_misalignment_deg[0], rel=1e-6)
    # 10 % fewer readings: 1σ grows by about 1/sqrt(0.9)
    ratio = res.sigma_misalignment_deg[1:] / plain.sigma_misalignment_deg[1:]
    assert np.all((ratio > 1.0) & (ratio < 1.12))
    assert np.all(np.abs(res.misalignment_deg - PAPER_THETA_DEG) <= z_limit(8) * res.sigma_misalignment_deg)


def test_sensor_that_sees_no_motion_is_reported_not_guessed():
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    rng = np.random.default_rng(10)
    n, dt = 1000, 0.02
    axis = design.position_mm[0] / np.linalg.norm(design.position_mm[0])
    # turns about sensor 1's line of sight only: sensors 1 and 7 (opposite) see no motion
    phi = axis[None, :] * rng.uniform(-0.01, 0.01, (n, 1))
    t = dt * np.arange(1, n + 1)
    log = _log_from(truth, phi, t, rng, design.names)
    quat = osp.geometry.rotation.quat_chain(osp.geometry.rotation.quat_from_rotvec(phi))
    res = osp.calibrate_report(log, design, reference=(t, quat))
    blind = [0, 6]
    assert sum("s1" in u for u in res.unobservable) == 1 and sum("s7" in u for u in res.unobservable) == 1
    np.testing.assert_array_equal(res.misalignment_deg[blind], design.misalignment_deg[blind])
    assert np.all(res.sigma_misalignment_deg[blind] > 10.0)  # the prior's, not a made-up precision
    seen = [1, 2, 3, 4, 5, 7]
    err = res.misalignment_deg[seen] - PAPER_THETA_DEG[seen]
    assert np.all(np.abs(err) <= z_limit(6) * res.sigma_misalignment_deg[seen])
