"""The C pass over a log's times (``_engine_c.scan_times``) against the NumPy rules it stands in for.

``estimate()`` takes the coning restarts, the track's times and "may t jump?" from one
parallel C pass instead of :func:`coning.restarts`, a copy and :func:`io.log.time_gaps` on
one core.  Its restarts must be those of :func:`coning.restarts` bit for bit, its times
``t[k-1::k]``, and it may say a jump is possible where there is none (time_gaps then runs and
decides) but never miss one.  The pass works in per-thread chunks and sub-blocks of 2048 rows
with a division-free screen: rows at those edges and intervals right at the restart
tolerance are where it could differ.
"""

from __future__ import annotations

import numpy as np
import pytest

import optosphere as osp
from optosphere import _native
from optosphere.estimation import coning
from optosphere.estimation._engine_c import Estimator, scan_times
from optosphere.io.log import time_gaps

pytestmark = pytest.mark.skipif(_native.core is None, reason="the C core is not built")

TOL = coning.INTERVAL_TOLERANCE


def check(t, decimate=1, threads=2):
    got = scan_times(t, decimate, threads)
    want = coning.restarts(t)
    if want.any():
        assert got.restart is not None and np.array_equal(got.restart, want)
    else:
        assert got.restart is None
    np.testing.assert_array_equal(got.t_out, t[decimate - 1::decimate])
    if time_gaps(t).any():
        assert got.gap_possible
    return got


@pytest.mark.parametrize("n", [0, 1, 2, 3, 4, 5, 6, 7, 30])
def test_short_logs(n):
    t = 0.001 * np.arange(1, n + 1) ** 1.2  # growing intervals: restarts where they grow > 5 %
    got = check(t)
    assert not got.gap_possible or n >= 6


def test_restarts_at_chunk_and_sub_block_edges_and_at_the_tolerance():
    # Interval changes at the rows where the pass's pieces meet (sub-blocks of 2048, the two
    # threads' halves) and next to them; ratios just beyond, at and within the tolerance.
    # An interval growing by just beyond the tolerance, alone in its sub-block, is the tightest
    # case of the screen (its spread of intervals is then the tolerance itself).
    n = 2 * 70_001
    dt = np.full(n - 1, 1e-3)  # dt[j]: the interval ending at row j + 1
    up, down = 1.0 + TOL * (1 + 1e-9), 1.0 - TOL * (1 + 1e-9)
    steps = [(2, down), (3, up), (2047, down), (2048, up), (2049, down), (4095, up), (4096, down), (10_000, up),
             (n // 2 - 1, up), (n // 2, down), (n // 2 + 1, up), (n // 3, up), (2 * n // 3, up), (n - 2, down),
             (n - 1, up)]
    rows = [r for r, _ in steps]
    for r, f in steps:
        dt[r - 1:] *= f
    # At the threshold itself (the ratio's rounding decides) and 1e-12 either side of it.
    for r, f in ((30_000, 1.0 + TOL), (40_000, 1.0 + TOL + 1e-12), (50_000, 1.0 + TOL - 1e-12),
                 (60_000, 1.0 - TOL), (61_000, 1.0 - TOL * 0.99)):
        dt[r - 1:] *= f
    t = 2.0 + np.concatenate([[0.0], np.cumsum(dt)])
    for threads in (1, 2, 3):
        got = check(t, threads=threads)
        assert got.restart[rows].all()
    assert not got.restart[61_000]  # 0.99 tol: within (at the screen's own edge)


@pytest.mark.parametrize("seed", range(6))
def test_random_logs(seed):
    # Jittered intervals (the screen passes some sub-blocks and sends others to the exact
    # rule), steps of the interval, lost rows (jumps) and decimation with every phase.
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5_000, 80_000))
    jitter = [0.0, 0.002, 0.02, 0.08][seed % 4]
    dt = 1e-3 * (1 + jitter * rng.standard_normal(n - 1)).clip(0.5, None)
    for r in rng.integers(1, n - 1, size=int(rng.integers(0, 6))):
        dt[r] *= rng.choice([0.9, 1.049, 1.051, 3.0, 6.0, 50.0])
    t = 100.0 + np.concatenate([[0.0], np.cumsum(dt)])
    for decimate in (1, 2, 7):
        check(t, decimate, threads=int(rng.integers(1, 4)))


def test_a_jump_is_always_possible_and_a_steady_log_is_not():
    t = 0.001 * np.arange(1, 200_001, dtype=float)
    assert not scan_times(t, 1, 2).gap_possible
    for row in (5, 2048, 100_000, 199_999):
        u = t.copy()
        u[row:] += 0.01  # one interval of 11 ms: a jump in t
        assert time_gaps(u)[row] and check(u).gap_possible


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning", "ignore:divide by zero:RuntimeWarning")
def test_times_that_are_not_increasing_go_to_the_exact_rules():
    # (Estimator.batch refuses such t; the scan must still not call them steady.)
    t = 0.001 * np.arange(1, 10_001, dtype=float)
    for bad in (np.nan, np.inf):
        u = t.copy()
        u[5000] = bad
        got = scan_times(u, 1, 2)
        assert got.gap_possible
        np.testing.assert_array_equal(got.restart if got.restart is not None else np.zeros(len(u), bool),
                                      coning.restarts(u))
    u = t.copy()
    u[3000] = u[2999]  # a zero interval
    assert check(u).gap_possible


def test_estimate_with_the_scan_equals_the_numpy_rules():
    # estimate() (the scan's restarts, times and gap decision) against the estimator fed
    # coning.restarts and flagged by time_gaps, with restarts at the threaded batch's block
    # edges (8192 rows), a jump in t and decimation.
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=20.0, dt_s=0.001, seed=5)
    t = sim.log.t.copy()
    for r in (8191, 8192, 16_384):
        t[r:] += 0.0003 * (r % 3 + 1)  # a longer interval ending at row r: restarts at r and r + 1
    t[12_000:] += 0.05  # a jump
    log = osp.Log(t, sim.log.counts, sim.log.squal)
    for decimate in (1, 3):
        with pytest.warns(UserWarning, match="jumps"):
            got = osp.estimate(log, layout, threads=2, decimate=decimate, motion_model="continuous")
        est = Estimator(layout, monitor=osp.MonitorConfig(), threads=2, decimate=decimate)
        want = est.batch(log.counts, log.t, squal=log.squal, restart=coning.restarts(log.t), _time_rule=False)
        first = int(np.flatnonzero(time_gaps(log.t))[0])
        flags = want.flags.copy()
        flags[(np.arange(len(flags)) + 1) * decimate - 1 >= first] |= osp.estimation.FLAG_AFTER_GAP
        for f in ("t", "quat", "euler_deg", "phi_c", "cov_c", "sigma_euler_deg", "n_used", "chi2", "excluded"):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
        np.testing.assert_array_equal(got.flags, flags)
