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
        est = osp.Estimator(lay, uncertainty=False)
        while s.remaining:
            _, _, _, _, q_numpy, clean = s.next(4096)
            q_c = est.batch(clean, None, euler=False).quat
            assert _error_angle_deg(q_c, q_numpy).max() < 1e-9, kind
