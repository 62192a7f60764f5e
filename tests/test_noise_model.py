"""The noise model of whole-count sensors (issue 14, item 1): white displacement noise plus
rounding with a carried remainder, in the layout file, the weights, the monitor's row and window
tests and the attitude's 1-sigma, the same in NumPy and C.

A sensor that carries its remainder reports ``round(S_n) - round(S_(n-1))`` of its running
displacement ``S``: the reading's error is ``e_n - e_(n-1)``, ``e`` uniform in +-1/2 count, so
1/6 count^2 per reading but telescoping in the attitude. The tests check the consequences with
the laws they imply: NEES chi-square bands, binomial bands of alarm counts.
"""

import warnings

import numpy as np
import pytest
from scipy import stats

import optosphere as osp
from optosphere.estimation import _engine_c as core
from optosphere.estimation.monitor import FLAG_ALARM, FLAG_SLOW, MonitorConfig, RedundancyWarning
from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply
from optosphere.simulation.faults import Fault

needs_c = pytest.mark.skipif(not core.available(), reason="optosphere._core not built")


def _toml(tmp_path, extra: str) -> osp.Layout:
    lines = []
    for s, r, x, y in zip(osp.Layout.octant().names, osp.Layout.octant().position_mm, osp.Layout.octant().x_axis,
                          osp.Layout.octant().y_axis):
        lines += ["[[sensor]]", f'name = "{s}"', f"position_mm = {r.tolist()}", f"x_axis = {x.tolist()}",
                  f"y_axis = {y.tolist()}", f"counts_per_mm = {10000 / 25.4!r}", extra]
    p = tmp_path / "l.toml"
    p.write_text("\n".join(lines))
    return osp.Layout.from_toml(p)


def test_layout_keys_hand_written_old_and_simulated_agree(tmp_path):
    # Omitted noise: a whole-count sensor, nothing else; what simulate(rounding) says of
    # noise-free readings.
    bare = _toml(tmp_path, "")
    sim = osp.simulate(osp.Layout.octant(), duration_s=0.1, noise=False, rounding=True)
    assert bare.rounding.all() and np.all(bare.noise_mm == 0)
    assert sim.layout.equals(bare, atol=1e-9)
    np.testing.assert_allclose(bare.reading_var_count2, 1 / 6)
    # Both keys: white noise and rounding, as simulate(rounding) with noise.
    both = _toml(tmp_path, "noise_mm = 0.0009\nrounding = true")
    assert osp.simulate(osp.Layout.octant(), duration_s=0.1, rounding=True).layout.equals(both, atol=1e-9)
    # An old file with noise_mm only keeps its meaning: all of the reading's noise, white.
    old = _toml(tmp_path, "noise_mm = 0.0009")
    assert not old.rounding.any() and old.equals(osp.Layout.octant(), atol=1e-9)
    # What is written reads back the same.
    for lay in (bare, both, old):
        assert osp.Layout.from_dict(__import__("tomllib").loads(lay.to_toml())).equals(lay)
    with pytest.raises(osp.InputError, match="rounding must be true or false"):
        _toml(tmp_path, 'rounding = "yes"')
    with pytest.raises(osp.InputError, match="noise_mm must be positive"):
        _toml(tmp_path, "noise_mm = 0.0\nrounding = false")


def _nees(layout, *, noise, seeds, drop=0.0, motion="paper"):
    """Sum over seeds of the final row's NEES, and the degrees of freedom of its chi-square."""
    total = 0.0
    for seed in seeds:
        sim = osp.simulate(layout, duration_s=100.0, seed=seed, noise=noise, rounding=True, motion_kind=motion)
        log = sim.log
        if drop:
            c = np.array(log.counts)
            c[np.random.default_rng(seed).random(c.shape[:2]) < drop] = np.nan
            log = osp.Log(log.t, c, None, log.names)
        tr = osp.estimate(log, sim.layout, monitor=False)
        d = quat_as_rotvec(quat_multiply(tr.quat[-1:], quat_conjugate(sim.quat[-1:])))[0]
        total += d @ np.linalg.solve(tr.cov_c[-1], d)
    return total, 3 * len(seeds)


def _irregular_rounding():
    rng = np.random.default_rng(7)
    r = rng.standard_normal((6, 3))
    r *= 70.0 / np.linalg.norm(r, axis=1, keepdims=True)
    lay = osp.Layout.from_positions(r, cpi=2000.0, noise_mm=rng.uniform(0.0005, 0.002, 6), rounding=True)
    return lay.with_errors(misalignment_deg=rng.uniform(-5, 5, 6))


@pytest.mark.parametrize("case", ["rounding only", "gaussian + rounding", "irregular, dropouts"])
def test_attitude_sigma_is_right_for_whole_count_sensors(case):
    # The error after 5000 rows against the reported covariance: the sum of M NEES values is
    # chi-square with 3 M dof. The rounding part is bounded (it was taken for a random walk:
    # rms error / sigma 0.018 with rounding alone, 0.64 with the paper's noise too); on the
    # octant the opposite sensors' readings are equal or opposite, and so are their rounding
    # errors (Layout.rounding_classes), which the covariance must know.
    octant = osp.Layout.octant()
    if case == "rounding only":
        x2, dof = _nees(octant, noise=False, seeds=range(24))
    elif case == "gaussian + rounding":
        x2, dof = _nees(octant, noise=True, seeds=range(24))
    else:
        x2, dof = _nees(_irregular_rounding(), noise=True, seeds=range(16), drop=0.05, motion="smooth")
    lo, hi = stats.chi2.ppf(1e-4, dof), stats.chi2.isf(1e-4, dof)
    assert lo <= x2 <= hi, (x2, lo, hi)


def test_rounding_classes_of_a_symmetric_layout():
    cls, sign = osp.Layout.octant(rounding=True).rounding_classes()
    assert np.all(cls >= 0) and len(np.unique(cls)) < 16  # the octant's readings come in classes
    assert not np.any(osp.Layout.octant().rounding_classes()[0] >= 0)  # no rounding, no class
    irr = _irregular_rounding().rounding_classes()[0]
    assert len(np.unique(irr)) == 12  # nothing shared


@pytest.mark.parametrize("noise", [False, True])
def test_alarm_rate_on_whole_count_logs_is_the_configured_one(noise):
    # A layout written without noise_mm (or with the sensors' white noise and rounding on):
    # the row test alarms at p_false_alarm per row (binomial band of a factor 2 either way),
    # where the old default (1/sqrt(12) count, no rounding model) alarmed in 1.6-1.8 % of the
    # rows and kept a healthy sensor out in 61-63 % of them.
    p = 1e-3
    lay = osp.Layout.octant(noise_mm=0.0009 if noise else None, rounding=True)
    n = alarms = slow = excluded = 0
    for seed in range(4):
        sim = osp.simulate(lay, duration_s=100.0, seed=seed, noise=noise)
        tr = osp.estimate(sim.log, lay, monitor=MonitorConfig(p_false_alarm=p), uncertainty=False)
        n += len(tr)
        alarms += np.count_nonzero((tr.flags & FLAG_ALARM) & ~(tr.flags & FLAG_SLOW))
        slow += np.count_nonzero(tr.flags & FLAG_SLOW)
        excluded += np.count_nonzero(tr.excluded)
    assert stats.binom.ppf(1e-6, n, p / 2) <= alarms <= stats.binom.isf(1e-6, n, 2 * p), alarms
    # The window test (its own, telescoped variance) adds at most as many.
    assert slow <= stats.binom.isf(1e-6, n, 2 * p)
    # Each false alarm excludes one healthy sensor for hold_off + 1 rows.
    assert excluded <= (alarms + slow) * (MonitorConfig().hold_off + MonitorConfig().readmit_after)


def test_the_window_test_still_finds_a_slow_fault_of_a_whole_count_sensor():
    # A 0.1 deg/s spin: s3 reads at most 1.4 counts a row, so a zero passes every row test;
    # the window's sum sees it, against its small telescoped rounding variance.
    lay = osp.Layout.octant(noise_mm=None, rounding=True)
    sim = osp.simulate(lay, seed=1, motion_kind="spin", rate_dps=0.1, noise=False,
                       faults=[Fault("zero", "s3", 20, 60)])
    tr = osp.estimate(sim.log, lay, uncertainty=False)
    rows = sim.fault_hit[:, 2]
    assert np.mean((tr.excluded[rows] >> 2) & 1) > 0.9


@needs_c
def test_c_and_numpy_agree_on_whole_count_layouts():
    from test_monitor_c import assert_same, both

    lay = osp.Layout.octant(rounding=True)
    sim = osp.simulate(lay, seed=8, duration_s=40,
                       faults=[Fault("stuck", "s2", 5, 20), Fault("scale", "s6", 5, 20, 1.2)])
    c = np.array(sim.log.counts)
    c[np.random.default_rng(1).random(c.shape[:2]) < 0.05] = np.nan
    log = osp.Log(sim.t, c, None, lay.names)
    for cfg in (MonitorConfig(), MonitorConfig(window=7, hold_off=5, readmit_after=3)):
        a, b = both(log, lay, cfg)
        assert_same(a, b)
        assert np.any(a.excluded)
    irr = _irregular_rounding()
    sim = osp.simulate(irr, seed=4, duration_s=20, faults=[Fault("scale", 1, 10, 4, 1.3)])
    a, b = both(sim.log, irr, MonitorConfig(window=20))
    assert_same(a, b)
    # Streaming continues the rounding state across batches, bit for bit.
    est = osp.Estimator(lay)
    h = 777
    t1, t2 = est.batch(log.counts[:h]), est.batch(log.counts[h:])
    whole = osp.Estimator(lay).batch(log.counts)
    assert np.array_equal(np.r_[t1.cov_c, t2.cov_c], whole.cov_c)
