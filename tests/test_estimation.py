"""The estimator: exact without noise, statistically consistent with it (pyins style)."""

import numpy as np
import pytest
from scipy import stats

import optosphere as osp
from optosphere.estimation.track import FLAG_AFTER_GAP, FLAG_UNSOLVED
from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply

from test_layout import irregular_layout


def attitude_error_c(q_est, q_true):
    """Rotation vector (rad, C frame) of q_est ⊗ q_true*: the left error of docs/conventions.md §1."""
    return quat_as_rotvec(quat_multiply(q_est, quat_conjugate(q_true)))


def angle_deg(q_est, q_true):
    return np.degrees(np.linalg.norm(attitude_error_c(q_est, q_true), axis=-1))


@pytest.mark.parametrize("layout", [osp.Layout.octant(), irregular_layout(11), irregular_layout(12, n=3)],
                         ids=["octant", "irregular6", "irregular3"])
@pytest.mark.parametrize("motion", ["paper", "smooth"])
def test_noise_free_is_exact_after_5000_samples(layout, motion):
    # The layout carries installation errors (irregular ones do): truth and estimator share them.
    sim = osp.simulate(layout, duration_s=100.0, seed=1, noise=False, motion_kind=motion, rate_dps=40.0)
    # Three sensors cannot isolate a fault (the monitor says so); this test is about the solution.
    track = osp.estimate(sim.log, layout, monitor=layout.n_sensors >= 4)
    assert len(track) == 5000
    assert angle_deg(track.quat, sim.quat).max() <= 1e-9
    np.testing.assert_allclose(track.phi_c, sim.phi_c, atol=1e-15)
    d = (track.euler_deg - sim.euler_deg + 180) % 360 - 180
    assert np.abs(d).max() <= 1e-9
    assert np.all(track.quat[:, 0] >= 0)


def test_uncalibrated_estimator_is_biased_by_misalignment():
    # The paper's reason for Section 3: without noise, the misalignments of Table 1 alone
    # cost more than the paper's whole noise budget (0.04 deg); the calibrated layout is exact.
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=np.linspace(3.1, 3.8, 8))
    sim = osp.simulate(design, truth_layout=truth, noise=False, seed=2)
    with pytest.warns(osp.estimation.monitor.RedundancyWarning, match="calibration does not fit the sensors"):
        # ... and the monitor notices that the sensors disagree with the layout ...
        uncalibrated = osp.estimate(sim.log, design)
    plain = float(angle_deg(osp.estimate(sim.log, design, monitor=False).quat, sim.quat).max())
    assert plain > 0.06
    assert (uncalibrated.flags != 0).mean() > 0.5
    # ... but does not make it worse by excluding healthy sensors: exclusion that does not
    # restore consistency is not applied (it broke the octant's symmetry: 0.44 deg).
    assert float(angle_deg(uncalibrated.quat, sim.quat).max()) < 1.1 * plain
    assert float(angle_deg(osp.estimate(sim.log, truth).quat, sim.quat).max()) < 1e-9


def test_paper_accuracy_holds_typically():
    # Paper Fig. 5: within 0.04 degrees over 100 s.  The maximum error of a random walk is
    # random; with the predicted 1-sigma of 0.016 deg at 100 s, most runs stay within it.
    layout = osp.Layout.octant()
    worst = []
    for seed in range(40):
        sim = osp.simulate(layout, seed=seed)
        tr = osp.estimate(sim.log, layout, uncertainty=False)
        d = (tr.euler_deg - sim.euler_deg + 180) % 360 - 180
        worst.append(np.abs(d).max())
    worst = np.array(worst)
    assert np.median(worst) < 0.04
    assert np.mean(worst <= 0.04) >= 0.75


@pytest.mark.parametrize("layout", [osp.Layout.octant(), irregular_layout(21, n=5)], ids=["octant", "irregular5"])
def test_predicted_covariance_matches_monte_carlo(layout):
    # Normalised squared error at the end of each run is chi-square with 3 dof if the
    # propagated covariance is right; 300 runs give its mean to within ±0.16 (1 sigma = sqrt(6/300)).
    runs = 300
    nees = np.empty(runs)
    z_euler = np.empty((runs, 3))
    for k in range(runs):
        sim = osp.simulate(layout, duration_s=4.0, seed=1000 + k, motion_kind="smooth", rate_dps=100.0)
        tr = osp.estimate(sim.log, layout)
        e = attitude_error_c(tr.quat[-1], sim.quat[-1])
        nees[k] = e @ np.linalg.solve(tr.cov_c[-1], e)
        d = (tr.euler_deg[-1] - sim.euler_deg[-1] + 180) % 360 - 180
        z_euler[k] = d / tr.sigma_euler_deg[-1]
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 3 * runs) / runs
    assert lo < nees.mean() < hi
    # Each Euler angle's error / reported sigma has unit variance.
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], runs) / runs
    assert np.all((lo < (z_euler**2).mean(axis=0)) & ((z_euler**2).mean(axis=0) < hi))


def test_missing_readings_leave_the_sensor_out_and_stay_exact():
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=20.0, seed=5, noise=False)
    counts = sim.log.counts.copy()
    rng = np.random.default_rng(0)
    drop = rng.random(counts.shape[:2]) < 0.3  # 30 % of readings lost at random
    counts[drop] = np.nan
    track = osp.estimate(osp.Log(sim.t, counts), layout)
    solved = (track.flags & FLAG_UNSOLVED) == 0
    np.testing.assert_array_equal(track.n_used, (~drop).sum(axis=1))
    np.testing.assert_allclose(track.phi_c[solved], sim.phi_c[solved], atol=1e-15)
    if solved.all():
        assert angle_deg(track.quat, sim.quat).max() < 1e-9
    # Fewer sensors, larger uncertainty of that row's increment.
    full = osp.estimate(sim.log, layout)
    assert track.sigma_deg[-1] > full.sigma_deg[-1]


def test_unsolvable_rows_are_flagged_not_guessed():
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=1.0, seed=6, noise=False)
    counts = sim.log.counts.copy()
    counts[10] = np.nan           # nobody read
    counts[20, 1:] = np.nan       # one sensor cannot see three axes
    track = osp.estimate(osp.Log(sim.t, counts), layout)
    assert track.flags[10] == FLAG_UNSOLVED and track.flags[20] & FLAG_UNSOLVED
    assert ((track.flags & FLAG_UNSOLVED) != 0).sum() == 2
    # Every row after the first gap says that its attitude lacks the lost rotation.
    np.testing.assert_array_equal((track.flags & FLAG_AFTER_GAP) != 0, np.arange(len(track)) > 10)
    assert np.isnan(track.quat[[10, 20]]).all() and np.isnan(track.phi_c[[10, 20]]).all()
    np.testing.assert_array_equal(track.gaps[[9, 10, 19, 20, -1]], [0, 1, 1, 2, 2])
    # Until the gap the attitude is exact; after it, the lost increments are missing.
    assert angle_deg(track.quat[:10], sim.quat[:10]).max() < 1e-9
    lost = osp.geometry.rotation.quat_chain(osp.geometry.rotation.quat_from_rotvec(sim.phi_c[[10, 20]]))[-1]
    assert angle_deg(track.quat[-1], sim.quat[-1]) == pytest.approx(angle_deg(lost, np.array([1.0, 0, 0, 0])), rel=0.05)


def test_estimate_refuses_a_log_of_other_sensors():
    sim = osp.simulate(osp.Layout.octant(), duration_s=0.1)
    with pytest.raises(ValueError, match="sensors"):
        osp.estimate(sim.log, osp.Layout.from_positions([[50.0, 0, 0], [0, 50.0, 0]]))
