"""The monitor on logs as real instruments write them: dropouts, a layout that does not fit.

Defects of issue 14 (items 3-5): a dropout used to reset a re-admission (a false alarm kept a
healthy sensor out for thousands of rows), a window test that kept failing never set
UNRESOLVED (healthy sensors excluded for a whole log, silently), and ``estimate`` had a
whole-log fallback the streaming Estimator (and firmware) did not.
"""

import warnings

import numpy as np
import pytest
from scipy import stats

import optosphere as osp
from optosphere.estimation import _engine_c as core
from optosphere.estimation.monitor import FLAG_ALARM, FLAG_UNRESOLVED, MonitorConfig, RedundancyWarning
from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply
from optosphere.simulation.faults import Fault

OCTANT = osp.Layout.octant()
needs_c = pytest.mark.skipif(not core.available(), reason="optosphere._core not built")


def exclusion_runs(excluded: np.ndarray, n_sensors: int) -> np.ndarray:
    """Lengths (rows) of every run during which one sensor stays excluded."""
    out = []
    for j in range(n_sensors):
        b = np.r_[0, (excluded >> j) & 1, 0].astype(np.int8)
        d = np.diff(b)
        out += list(np.flatnonzero(d == -1) - np.flatnonzero(d == 1))
    return np.array(out)


def final_error_deg(track, sim) -> float:
    d = quat_as_rotvec(quat_multiply(track.quat[-1:], quat_conjugate(sim.quat[-1:])))
    return float(np.degrees(np.linalg.norm(d)))


def with_dropouts(log, p, seed):
    c = np.array(log.counts)
    c[np.random.default_rng(seed).random(c.shape[:2]) < p] = np.nan
    return osp.Log(log.t, c, None, log.names)


@needs_c
def test_false_alarm_exclusions_are_as_short_with_dropouts_as_without():
    # A false-alarm rate of 1e-3 gives ~40 false exclusions of healthy sensors in 20000 rows.
    # Each must end after hold_off rows (+1: re-admitted from the next row), whether or not
    # 5 % of the readings are missing: the window's verdict needs `window` unbroken readings
    # (0.95^50 = 8 % of the rows have it), and used to be required for every consistent row.
    cfg = MonitorConfig(p_false_alarm=1e-3)
    sim = osp.simulate(OCTANT, duration_s=400.0, seed=8)
    clean = osp.estimate(sim.log, OCTANT, monitor=cfg, uncertainty=False)
    holed = osp.estimate(with_dropouts(sim.log, 0.05, 9), OCTANT, monitor=cfg, uncertainty=False)
    L0, L5 = exclusion_runs(clean.excluded, 8), exclusion_runs(holed.excluded, 8)
    assert len(L0) >= 10 and len(L5) >= 10
    assert np.median(L0) == cfg.hold_off + 1
    assert np.median(L5) == cfg.hold_off + 1
    # The longest: hold-off plus the rows whose statistic was inconsistent by chance
    # (p_consistent = 1e-3 each) or missing; nowhere near the log's length.
    assert L5.max() <= cfg.hold_off + cfg.readmit_after + cfg.window
    out0, out5 = np.mean(clean.excluded != 0), np.mean(holed.excluded != 0)
    assert out5 <= 2 * out0 + 0.005


@needs_c
def test_a_later_real_fault_still_finds_a_free_exclusion_slot_under_dropouts():
    sim = osp.simulate(OCTANT, duration_s=200.0, seed=8, faults=[Fault("scale", "s2", 150.0, 20.0, 1.3)])
    log = with_dropouts(sim.log, 0.05, 9)
    tr = osp.estimate(log, OCTANT, monitor=MonitorConfig(p_false_alarm=1e-3), uncertainty=False)
    hit = sim.fault_hit[:, 1] & ~np.isnan(log.counts[:, 1, 0])
    assert np.mean((tr.excluded[hit] >> 1) & 1) > 0.99
    assert not np.any(tr.flags[hit] & FLAG_UNRESOLVED)


def _uncalibrated_spin():
    built = OCTANT.with_errors(misalignment_deg=np.linspace(3.1, 3.8, 8) / 3.45 * 0.1)
    return osp.simulate(OCTANT, truth_layout=built, duration_s=100.0, seed=0, motion_kind="spin", rate_dps=10.0)


@needs_c
def test_a_window_test_that_exclusion_cannot_fix_is_unresolved_and_suspends_exclusion():
    # 0.1 deg of misalignment the layout does not know: the window test fails in ~99 % of the
    # rows, for every set of sensors. It used to exclude two healthy sensors for the whole
    # log with no UNRESOLVED row and no warning, tripling the error.
    sim = _uncalibrated_spin()
    with pytest.warns(RedundancyWarning, match="noise model or calibration"):
        on = osp.estimate(sim.log, OCTANT)
    off = osp.estimate(sim.log, OCTANT, monitor=False)
    alarmed = (on.flags & FLAG_ALARM) != 0
    assert alarmed.mean() > 0.9
    assert np.all(on.flags[alarmed] & FLAG_UNRESOLVED)  # every failure that stayed is said so
    # Exclusion lasted only until the score reached mismatch_rows.
    cfg = MonitorConfig()
    assert np.count_nonzero(on.excluded) <= cfg.mismatch_rows + cfg.window
    assert not on.excluded[-1000:].any()
    # The attitude is then the unmonitored one but for the first rows' exclusions; those
    # add the noise of a 6-sensor solution over ~100 rows, far below the bias at stake.
    assert final_error_deg(on, sim) < 1.5 * final_error_deg(off, sim)


@needs_c
@pytest.mark.parametrize("faults", [
    [Fault("zero", ("s1", "s2", "s3"), 10.0, 30.0)],
    [Fault("scale", ("s1", "s4", "s6"), 10.0, 30.0, 1.5)],
])
def test_estimate_and_the_streaming_estimator_apply_the_same_rule(faults):
    # More faulty sensors than max_excluded: estimate() used to switch exclusion off for the
    # whole log (a rule of the batch call only), the Estimator kept excluding. Now the
    # monitor suspends exclusion itself, row by row, in both engines and in streaming.
    sim = osp.simulate(OCTANT, duration_s=50.0, seed=4, faults=faults)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RedundancyWarning)
        batch = osp.estimate(sim.log, OCTANT)
        ref = osp.estimate(sim.log, OCTANT, backend="numpy")
    est = osp.Estimator(OCTANT, monitor=True)
    rows = []
    for c in sim.log.counts:
        est.update(c)
        rows.append((est.flags, est.excluded))
    flags, excluded = map(np.array, zip(*rows))
    for tr in (batch, ref):
        np.testing.assert_array_equal(tr.excluded, excluded)
        np.testing.assert_array_equal(tr.flags, flags)
    np.testing.assert_allclose(batch.quat, ref.quat, rtol=0, atol=1e-12)
    rows = faults[0].rows(sim.t)
    unresolved = (flags[rows] & FLAG_UNRESOLVED) != 0
    assert unresolved.mean() > 0.9
    late = np.flatnonzero(rows)[200:]  # well after the suspension began
    assert not excluded[late].any() and np.all(batch.n_used[late] == 8)
    # After the faults the score falls back and exclusion works again: a later single fault
    # is excluded.
    end = np.flatnonzero(rows)[-1]
    assert not (flags[end + 2 * MonitorConfig().mismatch_rows:] & FLAG_UNRESOLVED).any()


def test_suspension_never_happens_under_the_model():
    # Under the model an unresolved row needs a false alarm that exclusion does not resolve:
    # probability far below p_false_alarm, so the score stays near zero.
    sim = osp.simulate(OCTANT, duration_s=100.0, seed=5)
    tr = osp.estimate(sim.log, OCTANT, monitor=MonitorConfig(p_false_alarm=1e-3), backend="numpy", uncertainty=False)
    n = len(tr)
    assert np.count_nonzero(tr.flags & FLAG_UNRESOLVED) <= stats.binom.isf(1e-6, n, 1e-4)


@needs_c
def test_c_and_numpy_agree_on_dropouts_and_mismatch():
    from test_monitor_c import assert_same, both

    sim = osp.simulate(OCTANT, duration_s=60.0, seed=8, faults=[Fault("scale", "s2", 40.0, 5.0, 1.3)])
    a, b = both(with_dropouts(sim.log, 0.05, 3), OCTANT, MonitorConfig(p_false_alarm=1e-3))
    assert_same(a, b)
    assert np.any(a.excluded)
    sim = _uncalibrated_spin()
    a, b = both(sim.log, OCTANT, MonitorConfig(mismatch_rows=40, window=20))
    assert_same(a, b)
    assert np.any(a.flags & FLAG_UNRESOLVED)
