"""A run simulated in chunks (simulation/stream.py), as the design studies use it."""

import numpy as np

import optosphere as osp
from optosphere.reports.study import _error_angle_deg
from optosphere.simulation import Fault
from optosphere.simulation.faults import apply_faults
from optosphere.simulation.stream import SimStream


def _stream(lay, n, faults=(), seed=5, kind="paper"):
    return SimStream(lay, n, 0.02, np.random.default_rng(seed), np.random.default_rng(seed + 1),
                     motion_kind=kind, faults=faults)


def test_faults_across_chunk_boundaries_are_those_of_the_whole_run():
    lay = osp.Layout.octant()
    faults = (Fault("stuck", "s3", 1.0, 2.0), Fault("saturate", "s1", 0.5, 3.0, 0.5),
              Fault("zero", ("s5", "s6"), 2.5, 0.6), Fault("spike", "s2", 1.3, 0.02, 40.0))
    n, k = 250, 37                       # faults start and end inside chunks and across them
    clean, faulty = _stream(lay, n), _stream(lay, n, faults)
    t, c_clean, c_faulty, hits = [], [], [], []
    while clean.remaining:
        a, b = clean.next(k), faulty.next(k)
        assert np.array_equal(a[5], b[5])       # faults do not change the motion or noise drawn
        t.append(a[0]), c_clean.append(a[1]), c_faulty.append(b[1]), hits.append(b[3])
    whole, _, hit = apply_faults(np.concatenate(t), np.concatenate(c_clean), faults, lay.counts_per_mm, lay.names)
    assert np.array_equal(np.concatenate(c_faulty), whole, equal_nan=True)
    assert np.array_equal(np.concatenate(hits), hit)


def test_truth_chained_on_the_c_core_equals_the_numpy_chain():
    """The study chains the truth from the noise-free counts on the C core; the NumPy chain of
    the same increments agrees to rounding (1e-9 deg after 20 000 rows of each motion)."""
    lay = osp.Layout.octant().with_errors(misalignment_deg=np.linspace(-1, 1, 8))
    for kind in ("paper", "smooth", "spin"):
        s = _stream(lay, 20_000, kind=kind)
        est = osp.Estimator(lay, uncertainty=False, motion_model="fixed-axis")  # the stream's steps
        while s.remaining:
            _, _, _, _, q_numpy, clean = s.next(4096)
            q_c = est.batch(clean, None, euler=False).quat
            assert _error_angle_deg(q_c, q_numpy).max() < 1e-9, kind


def test_continuous_motions_in_chunks_are_simulate_bit_for_bit():
    """Given one generator for motion and noise, a stream of a continuous motion gives the
    counts and the true attitude of ``simulate`` with that generator, whatever the chunks
    (a manoeuvre's finished turns folded into one factor, those to come left out)."""
    lay = osp.Layout.octant().with_errors(misalignment_deg=np.linspace(-1, 1, 8))
    for kind in ("coning", "vibration", "manoeuvre"):
        kw = dict(cone_hz=4.0, cone_deg=2.0)
        sim = osp.simulate(lay, truth_layout=lay, duration_s=7.0, dt_s=0.002, seed=np.random.default_rng(3),
                           motion_kind=kind, **kw)
        for k in (777, 3500):                  # manoeuvre turns start every 1.5 s: 0.3 s/7 s chunks
            r = np.random.default_rng(3)
            s = SimStream(lay, len(sim.t), 0.002, r, r, motion_kind=kind, duration_s=7.0, **kw)
            assert s.motion_model == "continuous"
            parts = []
            while s.remaining:
                parts.append(s.next(k))
            assert np.array_equal(np.concatenate([p[0] for p in parts]), sim.t), kind
            assert np.array_equal(np.concatenate([p[1] for p in parts]), sim.log.counts), kind
            assert np.array_equal(np.concatenate([p[4] for p in parts]), sim.quat), kind


def test_a_run_does_not_depend_on_its_chunks():
    """Every generator of a stream draws in sequence: the counts and truth of a run are the
    same whatever the chunk lengths (so a study's chunk_rows changes its speed only)."""
    lay = osp.Layout.octant()
    for kind in ("paper", "smooth", "spin"):
        runs = []
        for k in (1000, 333, 4096):
            s = _stream(lay, 3000, kind=kind)
            parts = []
            while s.remaining:
                parts.append(s.next(k))
            runs.append([np.concatenate([p[i] for p in parts]) for i in (1, 5)])
        for other in runs[1:]:
            assert np.array_equal(other[0], runs[0][0]) and np.array_equal(other[1], runs[0][1]), kind
