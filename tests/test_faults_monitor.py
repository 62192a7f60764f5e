"""Integrity monitoring: false-alarm rate from the chi-square law, every fault kind caught and
excluded, re-admission, two faults at once, slow faults, squal gating, redundancy limits."""

import warnings

import numpy as np
import pytest
from scipy import stats

import optosphere as osp
from optosphere.simulation.faults import Fault
from optosphere.estimation.monitor import (FLAG_ALARM, FLAG_SLOW, FLAG_UNRESOLVED, Monitor, MonitorConfig, RedundancyWarning,
                                redundancy)
from optosphere.reports.reproduce import euler_error_deg

LAYOUT = osp.Layout.octant()


def max_err(track, sim):
    return float(np.abs(euler_error_deg(track.euler_deg, sim.euler_deg)).max())


def test_false_alarm_rate_and_chi_square_law():
    # 20 fault-free runs of 100 s = 100000 samples.  The single-sample test alone alarms with
    # probability 1e-4 per sample by construction: Binomial(n, 1e-4), mean 10.  The window test
    # may add its own (correlated) alarms; the total must stay far below the goal of 1e-3.
    n = alarms_row = alarms_all = 0
    chi2 = []
    for seed in range(20):
        sim = osp.simulate(LAYOUT, seed=seed)
        tr = osp.estimate(sim.log, LAYOUT, uncertainty=False)
        n += len(tr)
        alarms_all += np.count_nonzero(tr.flags & FLAG_ALARM)
        alarms_row += np.count_nonzero((tr.flags & FLAG_ALARM) & ~(tr.flags & FLAG_SLOW))
        ok = tr.excluded == 0
        chi2.append(tr.chi2[ok])
        assert np.all(tr.chi2_dof[ok] == 13)
    lo, hi = stats.binom.ppf(1e-6, n, 1e-4), stats.binom.isf(1e-6, n, 1e-4)
    assert lo <= alarms_row <= hi, (alarms_row, lo, hi)
    assert alarms_all <= stats.binom.isf(1e-6, n, 3e-4) < 1e-3 * n
    # Without faults the statistic is chi-square with 2N - 3 = 13 dof, whatever the motion.
    x = np.concatenate(chi2)
    assert stats.kstest(x, stats.chi2(13).cdf).pvalue > 1e-4
    smooth = osp.simulate(LAYOUT, seed=99, motion_kind="smooth", rate_dps=40.0)
    x = osp.estimate(smooth.log, LAYOUT, uncertainty=False).chi2
    assert stats.kstest(x, stats.chi2(13).cdf).pvalue > 1e-4


def test_leave_one_out_identities_match_explicit_solutions():
    # chi2 - t_j is the statistic without sensor j, and t_j of an unused sensor is its
    # prediction error from the others: what lets isolation skip the re-solves.
    sim = osp.simulate(LAYOUT, duration_s=0.2, seed=3, faults=[Fault("spike", "s4", 0, 1, 3.0)])
    mon = Monitor(LAYOUT)
    c = sim.log.counts[5]
    full = (1 << 8) - 1
    _, x2, t = mon._test(c, full)
    B, w = mon.B, mon.w
    for j in range(8):
        keep = np.arange(8) != j
        Bk = B[keep].reshape(-1, 3)
        wk = np.repeat(w[keep], 2)
        phi = np.linalg.solve(Bk.T @ (wk[:, None] * Bk), Bk.T @ (wk * c[keep].ravel()))
        r = c[keep].ravel() - Bk @ phi
        assert x2 - t[j] == pytest.approx(np.sum(wk * r**2), rel=1e-9)
        _, x2j, tj = mon._test(c, full & ~(1 << j))
        assert x2j == pytest.approx(x2 - t[j], rel=1e-9)
        assert tj[j] == pytest.approx(t[j], rel=1e-9)  # the same number seen from the other side


CASES = {
    "zero": [Fault("zero", "s3", 5, 10)],
    "stuck": [Fault("stuck", "s3", 5, 10)],
    "spike": [Fault("spike", "s3", 5 + k, 0.02, 20.0) for k in range(10)],
    "scale": [Fault("scale", "s3", 5, 10, 1.1)],
    "saturate": [Fault("saturate", "s3", 5, 10, 1.0)],
    "wrap": [Fault("wrap", "s3", 5, 10, 8)],
}


@pytest.mark.parametrize("kind", CASES)
def test_every_fault_kind_is_caught_excluded_and_readmitted(kind):
    faults = CASES[kind]
    sim0 = osp.simulate(LAYOUT, seed=7, duration_s=30)
    sim = osp.simulate(LAYOUT, seed=7, duration_s=30, faults=faults)
    tr = osp.estimate(sim.log, LAYOUT, uncertainty=False)
    s3 = (tr.excluded >> 2) & 1
    hit = np.flatnonzero(sim.fault_hit[:, 2])
    assert len(hit) >= 10
    # Caught in the sample of its first effect (paper motion: readings of up to 394 counts).
    assert s3[hit[0]] == 1
    if kind == "spike":
        assert np.all(s3[hit] == 1)  # every spike, each in its own sample
    else:
        assert s3[hit[0]:hit[-1] + 1].all()  # and kept out for as long as it lasts
    # Re-admitted after the fault: within hold-off + window + re-admission samples.
    end = np.flatnonzero(sim.fault_hit[:, 2])[-1]
    assert s3[end + 200:].sum() == 0
    # Nobody else is blamed (beyond a stray false alarm).
    others = tr.excluded & ~4
    assert np.count_nonzero(others) <= 100
    assert not np.any(tr.flags & FLAG_UNRESOLVED)
    e0 = max_err(osp.estimate(sim0.log, LAYOUT, uncertainty=False), sim0)
    assert max_err(tr, sim) <= 2 * e0
    assert max_err(osp.estimate(sim.log, LAYOUT, uncertainty=False, monitor=False), sim) > 2 * e0


def test_no_reading_needs_no_exclusion():
    sim = osp.simulate(LAYOUT, seed=7, duration_s=30, faults=[Fault("nan", "s3", 5, 10)])
    tr = osp.estimate(sim.log, LAYOUT, uncertainty=False)
    rows = sim.fault_hit[:, 2]
    assert np.all(tr.n_used[rows] == 7) and np.all(tr.chi2_dof[rows] == 11)
    assert not np.any((tr.excluded >> 2) & 1)


def test_16_bit_wrap_when_read_too_rarely():
    kw = dict(seed=0, dt_s=1.0, duration_s=60.0, motion_kind="spin", rate_dps=70.0)
    sim = osp.simulate(LAYOUT, faults=[Fault("wrap", "s1", 10, 30)], **kw)
    sim0 = osp.simulate(LAYOUT, **kw)
    tr = osp.estimate(sim.log, LAYOUT, uncertainty=False)
    hit = sim.fault_hit[:, 0]
    assert hit.sum() == 30 and np.all(tr.excluded[hit] & 1)
    assert max_err(tr, sim) <= 2 * max_err(osp.estimate(sim0.log, LAYOUT, uncertainty=False), sim0)


def test_two_faults_at_once():
    faults = [Fault("stuck", "s2", 5, 20), Fault("scale", "s6", 5, 20, 1.2)]
    sim0 = osp.simulate(LAYOUT, seed=8, duration_s=40)
    sim = osp.simulate(LAYOUT, seed=8, duration_s=40, faults=faults)
    tr = osp.estimate(sim.log, LAYOUT, uncertainty=False)
    rows = faults[0].rows(sim.t)
    both = (1 << 1) | (1 << 5)
    assert np.all(tr.excluded[rows] & both == both)
    assert np.all(tr.n_used[rows] <= 6)
    e0 = max_err(osp.estimate(sim0.log, LAYOUT, uncertainty=False), sim0)
    assert max_err(tr, sim) <= 2 * e0 < max_err(osp.estimate(sim.log, LAYOUT, uncertainty=False, monitor=False), sim)


def test_slow_fault_needs_the_window_test():
    # A 0.1 deg/s spin: s3's true readings are at most 1.4 counts, so its zeros pass every
    # single-sample test, yet over 60 s the missing counts tilt the attitude.
    kw = dict(seed=1, motion_kind="spin", rate_dps=0.1)
    sim0 = osp.simulate(LAYOUT, **kw)
    sim = osp.simulate(LAYOUT, faults=[Fault("zero", "s3", 20, 60)], **kw)
    e0 = max_err(osp.estimate(sim0.log, LAYOUT, uncertainty=False), sim0)
    per_sample = osp.estimate(sim.log, LAYOUT, uncertainty=False, monitor=MonitorConfig(window=0))
    assert max_err(per_sample, sim) > 4 * e0
    tr = osp.estimate(sim.log, LAYOUT, uncertainty=False)
    assert max_err(tr, sim) <= 2 * e0
    rows = sim.fault_hit[:, 2]
    assert np.mean((tr.excluded[rows] >> 2) & 1) > 0.9
    assert np.any(tr.flags & FLAG_SLOW)


def test_squal_gate_removes_lost_tracking_before_the_test():
    sim = osp.simulate(LAYOUT, seed=2, duration_s=20, faults=[Fault("zero", "s5", 5, 5)])
    gated = osp.estimate(sim.log, LAYOUT, uncertainty=False, monitor=MonitorConfig(min_squal=20))
    rows = sim.fault_hit[:, 4]
    assert np.all(gated.n_used[rows] == 7)
    assert not np.any(gated.flags[rows] & FLAG_ALARM) and not np.any(gated.excluded)
    ungated = osp.estimate(sim.log, LAYOUT, uncertainty=False)
    assert np.any(ungated.flags[rows] & FLAG_ALARM) and np.all((ungated.excluded[rows] >> 4) & 1)


def test_attitude_file_has_the_monitor_columns(tmp_path):
    sim = osp.simulate(LAYOUT, seed=2, duration_s=2, faults=[Fault("stuck", "s8", 1, 0.5)])
    tr = osp.estimate(sim.log, LAYOUT)
    tr.write_csv(tmp_path / "a.csv")
    header = (tmp_path / "a.csv").read_text().splitlines()[0].split(",")
    assert header[-3:] == ["chi2", "chi2_dof", "excluded"]
    data = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(data[:, -1], tr.excluded)
    assert tr.excluded_names(LAYOUT.names)[60] == ("s8",)
    off = osp.estimate(sim.log, LAYOUT, monitor=False)
    assert off.chi2 is None and "chi2" not in off.extra_columns()[0]


def test_redundancy_limits_are_said_plainly():
    assert redundancy(LAYOUT).can_isolate and redundancy(LAYOUT).dof == 13
    three = osp.Layout.from_positions([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 100.0]])
    r3 = redundancy(three)
    assert r3.dof == 3 and r3.can_detect and not r3.can_isolate
    sim = osp.simulate(three, seed=1, duration_s=2, faults=[Fault("spike", "s1", 1, 0.02, 50)])
    with pytest.warns(RedundancyWarning, match="detected but not isolated"):
        tr = osp.estimate(sim.log, three, uncertainty=False)
    row = sim.fault_hit[:, 0]
    assert np.all(tr.flags[row] & FLAG_UNRESOLVED) and not tr.excluded.any()
    with pytest.raises(osp.InputError, match="not isolated"):
        osp.estimate(sim.log, three, monitor=MonitorConfig(strict=True))
    four = osp.Layout.from_positions([[1.0, 1, 1], [-1.0, -1, 1], [-1.0, 1, -1], [1.0, -1, -1]])
    assert redundancy(four).can_isolate
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        osp.estimate(osp.simulate(four, duration_s=1).log, four)


@pytest.mark.parametrize("kw, words", [
    ({"p_false_alarm": 0.0}, "p_false_alarm must be in (0, 1)"),
    ({"hold_off": -1}, "hold_off must be a whole number"),
    ({"window": 2.5}, "window must be a whole number"),
    ({"min_squal": float("nan")}, "min_squal must be a finite"),
])
def test_bad_monitor_settings(kw, words):
    with pytest.raises(osp.InputError) as exc:
        MonitorConfig(**kw)
    assert words in str(exc.value)
