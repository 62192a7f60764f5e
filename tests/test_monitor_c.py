"""The C integrity monitor (csrc/osp_monitor.c) against the NumPy reference (the oracle).

Decisions must be identical: the same ``excluded`` masks, ``flags``, ``chi2_dof`` and
sensors used in every row, on every fault scenario of tests/test_faults_*.py (each fault
kind, two and three faults at once, re-admission, squal gating, the window test, 16-bit
wrap, layouts that cannot isolate). ``chi2`` agrees to 1e-9 relative (the two differ in
rounding only: ~1e-13, 1e-11 with the 40000-count readings of the wrap run) and the
attitude then to 1e-12. Batch and streaming give bit-identical output.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats

import optosphere as osp
from optosphere.estimation import _engine_c as core
from optosphere.simulation.faults import Fault
from optosphere.estimation.monitor import FLAG_ALARM, FLAG_UNRESOLVED, MonitorConfig, RedundancyWarning, redundancy

pytestmark = pytest.mark.skipif(not core.available(), reason="optosphere._core not built (see test_extension_is_built)")

OCTANT = osp.Layout.octant()

SCENARIOS = {
    "zero": dict(seed=7, duration_s=30, faults=[Fault("zero", "s3", 5, 10)]),
    "stuck": dict(seed=7, duration_s=30, faults=[Fault("stuck", "s3", 5, 10)]),
    "spike": dict(seed=7, duration_s=30, faults=[Fault("spike", "s3", 5 + k, 0.02, 20.0) for k in range(10)]),
    "scale": dict(seed=7, duration_s=30, faults=[Fault("scale", "s3", 5, 10, 1.1)]),
    "saturate": dict(seed=7, duration_s=30, faults=[Fault("saturate", "s3", 5, 10, 1.0)]),
    "wrap8": dict(seed=7, duration_s=30, faults=[Fault("wrap", "s3", 5, 10, 8)]),
    "nan": dict(seed=7, duration_s=30, faults=[Fault("nan", "s3", 5, 10)]),
    "two": dict(seed=8, duration_s=40, faults=[Fault("stuck", "s2", 5, 20), Fault("scale", "s6", 5, 20, 1.2)]),
    "three": dict(seed=8, duration_s=40, faults=[Fault("stuck", "s2", 5, 20), Fault("scale", "s6", 5, 20, 1.2),
                                                 Fault("spike", "s4", 10, 5, 30.0)]),
    "slow": dict(seed=1, motion_kind="spin", rate_dps=0.1, faults=[Fault("zero", "s3", 20, 60)]),
    "wrap16": dict(seed=0, dt_s=1.0, duration_s=60.0, motion_kind="spin", rate_dps=70.0,
                   faults=[Fault("wrap", "s1", 10, 30)]),
    "squal": dict(seed=2, duration_s=20, faults=[Fault("zero", "s5", 5, 5), Fault("spike", "s1", 12, 0.1, 40.0)]),
}
CONFIGS = {
    "default": MonitorConfig(),
    "no-window": MonitorConfig(window=0),
    "squal-gate": MonitorConfig(min_squal=20),
    "quick-readmit": MonitorConfig(max_excluded=1, hold_off=5, readmit_after=3, window=7),
}


def assert_same(a, b):
    """a: NumPy oracle, b: C."""
    for name in ("excluded", "flags", "chi2_dof", "n_used"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    np.testing.assert_array_equal(np.isnan(b.chi2), np.isnan(a.chi2))
    np.testing.assert_allclose(b.chi2, a.chi2, rtol=1e-9, atol=1e-12)  # atol: rows of exactly consistent whole counts
    np.testing.assert_allclose(b.quat, a.quat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.euler_deg, a.euler_deg, rtol=0, atol=1e-12 * 180 / np.pi * 10)
    if a.cov_c is not None:
        np.testing.assert_allclose(b.cov_c, a.cov_c, rtol=1e-12, atol=1e-12 * np.abs(a.cov_c).max())


def both(log, layout, cfg, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RedundancyWarning)
        return (osp.estimate(log, layout, monitor=cfg, backend="numpy", **kw),
                osp.estimate(log, layout, monitor=cfg, backend="c", **kw))


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_c_monitor_decides_as_the_numpy_reference(scenario, config):
    sim = osp.simulate(OCTANT, **SCENARIOS[scenario])
    a, b = both(sim.log, OCTANT, CONFIGS[config], uncertainty=config == "default")
    assert_same(a, b)
    if scenario not in ("nan",) and config != "squal-gate":
        assert np.any(a.excluded) and np.any(a.flags & FLAG_ALARM)  # the scenario exercises the monitor


def test_default_backend_monitors_in_c_with_the_same_result():
    sim = osp.simulate(OCTANT, **SCENARIOS["two"])
    assert_same(osp.estimate(sim.log, OCTANT, backend="numpy"), osp.estimate(sim.log, OCTANT))


@pytest.mark.parametrize("seed", [0, 3])
def test_fault_free_runs_and_their_false_alarms(seed):
    # Whole 100 s runs: the rare false alarms (and their exclusions) must match too.
    sim = osp.simulate(OCTANT, seed=seed)
    a, b = both(sim.log, OCTANT, MonitorConfig(p_false_alarm=1e-3), uncertainty=False)
    assert_same(a, b)


def _irregular(n=6, seed=7):
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((n, 3))
    r *= 70.0 / np.linalg.norm(r, axis=1, keepdims=True)
    lay = osp.Layout.from_positions(r, cpi=8000.0, noise_mm=rng.uniform(0.0005, 0.002, n))
    return lay.with_errors(misalignment_deg=rng.uniform(-5, 5, n), scale=rng.uniform(0.95, 1.05, (n, 2)))


@pytest.mark.parametrize("which", ["irregular6", "irregular12", "tetra4", "three"])
def test_other_layouts_missing_readings_and_no_isolation(which):
    if which == "three":
        lay = osp.Layout.from_positions([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 100.0]])
    elif which == "tetra4":
        lay = osp.Layout.from_positions([[1.0, 1, 1], [-1.0, -1, 1], [-1.0, 1, -1], [1.0, -1, -1]])
    else:
        lay = _irregular(int(which[9:]))
    N = lay.n_sensors
    faults = [Fault("spike", 0, 2, 0.1, 60.0), Fault("stuck", N - 1, 6, 3), Fault("scale", 1, 10, 4, 1.3)]
    sim = osp.simulate(lay, seed=4, duration_s=20, faults=faults)
    c = sim.log.counts.copy()
    rng = np.random.default_rng(1)
    c[rng.random(c.shape[:2]) < 0.05] = np.nan  # scattered missing readings, unsolvable rows for small N
    c[300:330, 2 % N] = np.nan
    log = osp.Log(sim.log.t, c)
    a, b = both(log, lay, MonitorConfig(window=20))
    assert_same(a, b)
    red = redundancy(lay)
    est = core.Estimator(lay, monitor=MonitorConfig(strict=False)) if red.can_isolate else None
    if est is not None:
        assert est.can_isolate and est.exclusion
    else:
        with pytest.warns(RedundancyWarning):
            est = core.Estimator(lay, monitor=True)
        assert not est.can_isolate and not est.exclusion
        assert np.any(b.flags & FLAG_UNRESOLVED) and not np.any(b.excluded)


def test_c_redundancy_matches_the_reference():
    lays = [OCTANT, _irregular(6), _irregular(5, seed=3),
            osp.Layout.from_positions([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 100.0], [0, 0, -100.0]])]
    for lay in lays:
        red = redundancy(lay)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RedundancyWarning)
            est = core.Estimator(lay, monitor=True)
        assert est.can_isolate == red.can_isolate
        assert est.undetectable == sum(1 << lay.index(n) for n in red.undetectable)


def test_batch_and_streaming_are_identical():
    sim = osp.simulate(OCTANT, **SCENARIOS["squal"])
    cfg = MonitorConfig(min_squal=20, window=10)
    track = core.Estimator(OCTANT, monitor=cfg).batch(sim.log.counts, squal=sim.log.squal)
    est = core.Estimator(OCTANT, monitor=cfg)
    rows = []
    for c, q in zip(sim.log.counts, sim.log.squal):
        quat = est.update(c, q)
        rows.append((quat, est.flags, est.chi2, est.chi2_dof, est.excluded, est.n_used, est.cov_c))
    quat, flags, chi2, dof, excl, used, cov = (np.array(v) for v in zip(*rows))
    assert np.array_equal(quat, track.quat)  # bit for bit
    assert np.array_equal(flags, track.flags) and np.array_equal(excl, track.excluded)
    assert np.array_equal(chi2, track.chi2, equal_nan=True) and np.array_equal(dof, track.chi2_dof)
    assert np.array_equal(used, track.n_used) and np.array_equal(cov.reshape(-1, 3, 3), track.cov_c)
    assert np.any(track.excluded) and not np.any(track.excluded & (1 << 4))  # s5 gated, not excluded
    # Batches continue the state: two halves equal one batch.
    est2 = core.Estimator(OCTANT, monitor=cfg)
    h = len(sim.log.counts) // 2 + 3
    t1 = est2.batch(sim.log.counts[:h], squal=sim.log.squal[:h])
    t2 = est2.batch(sim.log.counts[h:], squal=sim.log.squal[h:])
    assert np.array_equal(np.r_[t1.excluded, t2.excluded], track.excluded)
    assert np.array_equal(np.r_[t1.quat, t2.quat], track.quat)
    # reset() restarts the monitor as well as the attitude.
    est2.reset()
    t3 = est2.batch(sim.log.counts, squal=sim.log.squal)
    assert np.array_equal(t3.quat, track.quat) and np.array_equal(t3.excluded, track.excluded)


def test_streaming_without_monitor_is_unchanged():
    est = core.Estimator(OCTANT)
    est.update(np.zeros((8, 2)))
    assert not est.monitoring and est.chi2 is None and est.excluded is None and est.flags == 0


def test_window_longer_than_the_c_ring():
    long = MonitorConfig(window=core.MONITOR_MAX_WINDOW + 1)
    sim = osp.simulate(OCTANT, **SCENARIOS["stuck"])
    with pytest.raises(ValueError, match="window"):
        osp.estimate(sim.log, OCTANT, monitor=long, backend="c")
    # "auto" falls back to the NumPy monitor (and the C estimator).
    assert_same(osp.estimate(sim.log, OCTANT, monitor=long, backend="numpy"), osp.estimate(sim.log, OCTANT, monitor=long))


def test_c_chi_square_quantiles_match_scipy():
    for p in (1e-9, 1e-4, 1e-3, 0.05, 0.5, 0.99):
        for dof in range(1, 2 * core.MAX_SENSORS):
            ref = stats.chi2.isf(p, dof)
            assert core._core.chi2_isf(p, dof) == pytest.approx(ref, rel=1e-12), (p, dof)
    assert np.isnan(core._core.chi2_isf(0.0, 3)) and np.isnan(core._core.chi2_isf(0.5, 0))


def test_a_corrupted_count_is_no_reading_and_does_not_spoil_the_monitor():
    # Review: one 1e20 (or 1e308) count in firmware used to poison the window's running sums
    # and keep healthy sensors excluded for the rest of the run.
    sim = osp.simulate(OCTANT, duration_s=40.0, seed=4)
    counts = sim.log.counts.copy()
    counts[100, 0, 0] = 1e20
    counts[200, 0, 0] = 1e308
    est = osp.Estimator(OCTANT, monitor=True)
    track = est.batch(counts, sim.t)
    assert track.n_used[100] == 7 and track.n_used[200] == 7  # s1 gave no reading there
    clean = osp.Estimator(OCTANT, monitor=True).batch(sim.log.counts, sim.t)
    # Apart from the two rows, the monitor decides as on the clean log.
    assert np.count_nonzero(track.excluded != clean.excluded) <= 2
    assert np.all(np.isfinite(track.quat[-1]))


def test_reset_takes_lists_and_refuses_what_is_not_an_attitude():
    est = osp.Estimator(OCTANT)
    est.update(np.zeros((8, 2)))
    est.reset(quat=list(est.quat))
    est.reset(quat=[0, 0, 0, 1e-200])
    assert est.quat == (0.0, 0.0, 0.0, 1.0)
    for bad in (dict(quat=[np.inf, 0, 0, 0]), dict(quat=[0, 0, 0, 0]), dict(cov_c=np.full((3, 3), np.nan)),
                dict(cov_c=-np.eye(3))):
        with pytest.raises(ValueError, match="reset"):
            est.reset(**bad)
    est.reset(cov_c=np.eye(3) * 1e-6)
    est.update(np.zeros((8, 2)))
    assert np.all(np.isfinite(est.sigma_euler_deg))


def test_a_failed_reinit_leaves_no_half_built_estimator():
    est = osp.Estimator(OCTANT, monitor=True)
    with pytest.raises(ValueError):
        core._core.Estimator.__init__(est, np.zeros((8, 3)), OCTANT.x_axis, OCTANT.y_axis, OCTANT.counts_per_mm,
                                      OCTANT.noise_mm, OCTANT.misalignment_deg, OCTANT.scale, True)
    with pytest.raises(RuntimeError):
        est.update(np.zeros((8, 2)))
