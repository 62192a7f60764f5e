"""Both cores (issue 13): the blocked, threaded batch against the sequential loop.

The increments, monitor decisions, flags and chi2 are the sequential loop's bit for bit; the
attitude differs by the rounding of a differently bracketed product of unit quaternions
(1e-16 per row, a random walk: ~1e-13 after 1e5 rows), so 1e-12 holds with a margin. Small
blocks (the binding's test hook) put many blocks, failed speculations (a sensor excluded
across a block boundary) and rounds into a small log.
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


def run(sim, threads, monitor=True, uncertainty=True, euler=True):
    est = Estimator(sim.layout, uncertainty=uncertainty, monitor=monitor, threads=threads)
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
    np.testing.assert_array_equal(np.isnan(seq.quat), np.isnan(par.quat))
    np.testing.assert_allclose(par.quat, seq.quat, rtol=0, atol=1e-12)
    # Euler angles: the same attitude within 1e-12 rad, away from gimbal lock's 1/cos(psi_y).
    ok = np.abs(np.nan_to_num(seq.euler_deg[:, 1])) < 80
    np.testing.assert_allclose(np.radians(par.euler_deg[ok]), np.radians(seq.euler_deg[ok]), rtol=0, atol=1e-11)
    if uncertainty:
        np.testing.assert_allclose(par.cov_c, seq.cov_c, rtol=1e-9, atol=1e-22)
        np.testing.assert_allclose(par.sigma_euler_deg[ok], seq.sigma_euler_deg[ok], rtol=1e-9)
    # The state after the batch, and the properties of its last row, as the loop leaves them.
    assert est1.n_samples == est2.n_samples and est1.flags == est2.flags
    np.testing.assert_allclose(est2.quat, est1.quat, rtol=0, atol=1e-12)
    if monitor:
        assert (est1.chi2, est1.excluded) == (est2.chi2, est2.excluded)
    # ... so the next rows continue alike: the monitor's state came through the blocks.
    more = np.ascontiguousarray(sim.log.counts[:700])
    a, b = est1.batch(more), est2.batch(more)
    np.testing.assert_array_equal(a.flags, b.flags)
    np.testing.assert_allclose(b.quat, a.quat, rtol=0, atol=1e-12)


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
    for f in EXACT_FIELDS:
        np.testing.assert_array_equal(getattr(par, f), getattr(seq, f), err_msg=f)
    np.testing.assert_allclose(par.quat, seq.quat, rtol=0, atol=1e-12)
