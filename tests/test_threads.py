"""Both cores (issue 13): the blocked, threaded batch against the sequential loop.

Every output is the sequential loop's bit for bit: the blocks compute the increments, the
monitor's decisions and the coning correction in parallel (each block's monitor and coning
history recomputed from the rows before it, checked in order and the block run again where
that speculation failed), the chain and covariance run in order with the step's own
arithmetic, and the Euler angles and 1-sigma in parallel again.  Small blocks (the binding's
test hook) put many blocks, failed speculations (a sensor excluded across a block boundary,
a gap, an unresolved row or a restart of the coning history just before one) and rounds
into a small log.
"""

from __future__ import annotations

import numpy as np
import pytest

import optosphere as osp
from optosphere import _native
from optosphere.estimation._engine_c import Estimator
from optosphere.estimation.stream import estimate_pieces
from optosphere.simulation.faults import Fault

pytestmark = pytest.mark.skipif(_native.core is None, reason="the C core is not built")

EXACT_FIELDS = ("phi_c", "n_used", "flags", "chi2", "chi2_dof", "excluded")
ALL_FIELDS = ("t", "quat", "euler_deg", "phi_c", "cov_c", "sigma_euler_deg", "n_used", "flags", "chi2", "chi2_dof",
              "excluded")


def assert_same(a, b, what=""):
    """Two tracks equal bit for bit (NaN where the other has NaN)."""
    for f in ALL_FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=f"{f} {what}")


@pytest.fixture
def small_blocks():
    old = _native.core._set_blocking(64, 4)  # 64-row blocks, 4 per round (window 50 <= 64)
    yield
    _native.core._set_blocking(*old)


@pytest.fixture(scope="module")
def sim():
    # Faults that keep a sensor excluded across block boundaries (the monitor's speculation
    # fails and the block runs again in order), spikes, lost readings and an unsolved gap.
    faults = [Fault("stuck", ("s3",), 2.0, 1.5), Fault("spike", ("s6",), 5.0, 0.05),
              Fault("nan", ("s5",), 6.0, 0.7), Fault("nan", ("s1", "s2", "s4", "s6", "s7", "s8"), 7.3, 0.02),
              Fault("zero", ("s2",), 8.0, 1.0)]
    return osp.simulate(osp.Layout.octant(), duration_s=10.0, dt_s=0.002, rounding=True, seed=11, faults=faults)


def run(sim, threads, monitor=True, uncertainty=True, euler=True, **motion):
    est = Estimator(sim.layout, uncertainty=uncertainty, monitor=monitor, threads=threads, **motion)
    track = est.batch(sim.log.counts, sim.log.t, squal=sim.log.squal, euler=euler)
    return track, est


@pytest.mark.parametrize("monitor,uncertainty", [(True, True), (False, True), (True, False)])
def test_threads_equal_the_sequential_loop(sim, small_blocks, monitor, uncertainty):
    seq, est1 = run(sim, 1, monitor, uncertainty)
    par, est2 = run(sim, 2, monitor, uncertainty)
    if monitor:
        assert seq.excluded.any() and (seq.flags & osp.estimation.FLAG_UNSOLVED).any()
    for f in EXACT_FIELDS:
        a, b = getattr(seq, f), getattr(par, f)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b, err_msg=f)
    assert_same(par, seq)  # the attitude, Euler angles, covariance and 1-sigma too
    # The state after the batch, and the properties of its last row, as the loop leaves them.
    assert est1.n_samples == est2.n_samples and est1.flags == est2.flags
    assert est2.quat == est1.quat and est2.cov_c == est1.cov_c
    if monitor:
        assert (est1.chi2, est1.excluded) == (est2.chi2, est2.excluded)
    # ... so the next rows continue alike: the monitor's state came through the blocks.
    more = np.ascontiguousarray(sim.log.counts[:700])
    assert_same(est1.batch(more), est2.batch(more))


def test_threads_are_deterministic(sim, small_blocks):
    # Fixed block boundaries: the same bits run to run and for any number of threads > 1.
    ref = run(sim, 2)[0]
    for threads in (2, 3, 7):
        t = run(sim, threads)[0]
        for f in ("quat", "euler_deg", "cov_c", "sigma_euler_deg", "flags", "chi2"):
            np.testing.assert_array_equal(getattr(t, f), getattr(ref, f), err_msg=f"{f}, {threads} threads")


@pytest.mark.parametrize("piece", [448, 192])
def test_threads_in_pieces_of_whole_blocks(sim, small_blocks, monkeypatch, piece):
    # Pieces of whole blocks (here 64 rows, in rounds of 4; the CLI's 262144 rows by default)
    # give the one-piece result bit for bit with threads too (whole counts): the speculative
    # monitor at a block start is the true one, and a short last piece joins the one before.
    from optosphere.estimation import stream

    monkeypatch.setattr(stream, "SHORT_ROWS", 128)
    log = sim.log
    assert len(log) % piece and len(log) % piece < 128  # a short last piece
    whole = osp.estimate(log, sim.layout, threads=2)
    tracks = []
    estimate_pieces(lambda: (log.slice(i, i + piece) for i in range(0, len(log), piece)), sim.layout,
                    tracks.extend, threads=2)
    for f in ("quat", "cov_c", "sigma_euler_deg", "flags", "excluded", "chi2"):
        np.testing.assert_array_equal(np.concatenate([getattr(t, f) for t in tracks]), getattr(whole, f), err_msg=f)


def test_threads_option():
    layout = osp.Layout.octant()
    assert Estimator(layout).threads == 1  # the firmware's loop unless asked
    assert Estimator(layout, threads=None).threads >= 1
    for bad in (0, 65, 1.5, True):
        with pytest.raises(ValueError):
            Estimator(layout, threads=bad)


def test_threads_with_the_monitor_suspended(small_blocks):
    # A layout that does not fit its sensors: the monitor's suspension score and state cross
    # block boundaries (the speculation "score 0, not suspended" fails there and the block
    # runs again in order); decisions stay those of the sequential loop.
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=np.linspace(3.1, 3.8, 8))
    sim = osp.simulate(design, truth_layout=truth, noise=False, duration_s=20.0, seed=2)
    seq = Estimator(design, monitor=True, threads=1).batch(sim.log.counts)
    par = Estimator(design, monitor=True, threads=2).batch(sim.log.counts)
    assert (seq.flags & osp.estimation.FLAG_UNRESOLVED).mean() > 0.3
    assert_same(par, seq)


@pytest.mark.parametrize("monitor", [True, False])
@pytest.mark.parametrize("motion_model,decimate", [("continuous", 1), ("fixed-axis", 1), ("continuous", 3),
                                                   ("fixed-axis", 4)])
def test_threads_under_both_motion_models_and_decimation(sim, small_blocks, monitor, motion_model, decimate):
    # The coning history of a block's first rows is recomputed from the rows before it, and
    # with decimation the blocks start at output interval boundaries: the sequential bits.
    kw = dict(motion_model=motion_model, decimate=decimate)
    seq, est1 = run(sim, 1, monitor, **kw)
    par, est2 = run(sim, 2, monitor, **kw)
    assert len(seq.t) == len(sim.log.t) // decimate
    assert_same(par, seq, f"{motion_model}, decimate {decimate}")
    assert (est1.n_samples, est1.pending, est1.quat, est1.cov_c) == (est2.n_samples, est2.pending, est2.quat,
                                                                     est2.cov_c)
    # Batches that start and end inside an output interval (the pending samples carried in
    # and out of the blocked batch) continue alike.
    more = np.ascontiguousarray(sim.log.counts[:777])
    assert_same(est1.batch(more), est2.batch(more))
    assert_same(est1.batch(more), est2.batch(more))


def boundary_log(layout, rows=64, n=2000, seed=5):
    """Counts of a coning motion with, just before block boundaries (every `rows` rows) and
    at their first rows: unsolved rows (every reading lost), rows whose residual test cannot
    be resolved (three sensors off at once, max_excluded = 2) and restarts of the coning
    history (a changed sampling interval)."""
    sim = osp.simulate(layout, duration_s=n * 0.002, dt_s=0.002, motion_kind="coning", rounding=True, seed=seed)
    c = sim.log.counts.copy()
    restart = np.zeros(len(c), bool)
    for k, b in enumerate(range(rows, n - rows, rows)):
        off = k % 4  # 0: the boundary's first row; 1..3 the last rows before it
        r = b - off
        kind = (k // 4) % 3
        if kind == 0:
            c[r] = np.nan  # unsolved: the history restarts after it
        elif kind == 1:
            c[r, :3] += 400.0  # unresolved: three faulty sensors
        else:
            restart[r] = True
    return sim.layout, c, restart


@pytest.mark.parametrize("decimate", [1, 2])
@pytest.mark.parametrize("monitor", [True, False])
def test_threads_with_gaps_unresolved_rows_and_restarts_at_block_boundaries(small_blocks, monitor, decimate):
    layout, counts, restart = boundary_log(osp.Layout.octant())
    out = []
    for threads in (1, 2):
        est = Estimator(layout, monitor=monitor, threads=threads, decimate=decimate)
        out.append(est.batch(counts, restart=restart))
        # The core's count of unresolved rows (for estimate()'s warning) is the flags'.
        assert est._unresolved == np.count_nonzero(out[-1].flags & osp.estimation.FLAG_UNRESOLVED)
    seq, par = out
    assert (seq.flags & osp.estimation.FLAG_UNSOLVED).any()
    if monitor:
        assert (seq.flags & osp.estimation.FLAG_UNRESOLVED).any()
    assert_same(par, seq, f"decimate {decimate}")


def test_estimate_with_threads_equals_one_thread_under_the_default_motion_model(small_blocks):
    # osp.estimate's default (a log without a motion-model comment: continuous), monitor and
    # 1-sigma on, threads=None (all cores), with a changed sampling interval in the log.
    layout, counts, _ = boundary_log(osp.Layout.octant())
    t = 0.002 * np.arange(1, len(counts) + 1)
    t[700:] += 0.0003 * np.arange(len(t) - 700)  # the interval changes at row 700 (a restart)
    log = osp.Log(t, counts)
    a = osp.estimate(log, layout, threads=1)
    b = osp.estimate(log, layout)
    assert a.motion_model == "continuous"
    assert_same(b, a)


@pytest.mark.parametrize("threads", [1, 2])
def test_estimate_warns_of_unresolved_rows_by_the_cores_count(small_blocks, threads):
    # estimate() warns of too many unresolved rows from the count the core makes in its
    # outputs pass (no pass over the flags): the flags' own count, at the caller's line.
    from optosphere.estimation.monitor import RedundancyWarning

    layout, counts, _ = boundary_log(osp.Layout.octant())
    log = osp.Log(0.002 * np.arange(1, len(counts) + 1), counts)
    with pytest.warns(RedundancyWarning, match="even after excluding") as rec:
        track = osp.estimate(log, layout, threads=threads)
    n = np.count_nonzero(track.flags & osp.estimation.FLAG_UNRESOLVED)
    msg = [w for w in rec if "even after excluding" in str(w.message)]
    assert len(msg) == 1 and f"failed in {n} of {len(track.flags)} rows" in str(msg[0].message)
    assert msg[0].filename == __file__
