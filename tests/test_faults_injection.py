"""Fault injection in the simulator: every kind does what the table in faults.py says."""

import numpy as np
import pytest

import optosphere as osp
from optosphere.simulation.faults import LOST_SQUAL, NOMINAL_SQUAL, Fault, apply_faults, parse_fault

LAYOUT = osp.Layout.octant()


def run(*faults, **kw):
    kw = {"duration_s": 4.0, "seed": 5, **kw}
    return osp.simulate(LAYOUT, **kw), osp.simulate(LAYOUT, faults=faults, **kw)


def test_window_is_start_exclusive_end_inclusive_and_truth_unchanged():
    clean, sim = run(Fault("zero", "s2", 1.0, 0.5))
    rows = np.flatnonzero(sim.fault_hit[:, 1])
    # t = 0.02 k: the fault covers t = 1.02 .. 1.50, i.e. 25 samples, whatever the float sums do.
    assert rows[0] == 50 and rows[-1] == 74 and len(rows) == 25
    np.testing.assert_array_equal(sim.quat, clean.quat)
    np.testing.assert_array_equal(sim.log.counts[:, [0, 2, 3, 4, 5, 6, 7]], clean.log.counts[:, [0, 2, 3, 4, 5, 6, 7]])
    assert not sim.fault_hit[:, [0, 2, 3, 4, 5, 6, 7]].any()
    one = osp.simulate(LAYOUT, duration_s=4.0, seed=5, faults=[Fault("spike", "s1", 2.0, 0.02)])
    assert np.flatnonzero(one.fault_hit[:, 0]).tolist() == [100]


def test_zero_and_nan_and_surface_quality():
    _, sim = run(Fault("zero", "s3", 1, 1), Fault("nan", ["s4", "s5"], 2, 1))
    z, nn = sim.fault_hit[:, 2], sim.fault_hit[:, 3]
    assert np.all(sim.log.counts[z, 2] == 0)
    assert np.all(np.isnan(sim.log.counts[nn][:, [3, 4]]))
    assert np.all(sim.log.squal[z, 2] == LOST_SQUAL)
    assert np.all(np.isnan(sim.log.squal[nn][:, [3, 4]]))
    assert np.all(sim.log.squal[~z, 2] == NOMINAL_SQUAL)
    assert osp.simulate(LAYOUT, duration_s=1.0).log.squal is None  # fault-free logs keep their columns


def test_stuck_repeats_the_value_before_each_run():
    clean, sim = run(Fault("stuck", "s1", 1, 0.5), Fault("stuck", "s1", 3, 0.2))
    c, c0 = sim.log.counts[:, 0], clean.log.counts[:, 0]
    np.testing.assert_array_equal(c[50:75], np.broadcast_to(c0[49], (25, 2)))
    np.testing.assert_array_equal(c[150:160], np.broadcast_to(c0[149], (10, 2)))
    np.testing.assert_array_equal(c[75:150], c0[75:150])
    # From the first sample on, there is no earlier value: it reports zeros.
    _, s2 = run(Fault("stuck", "s1", 0, 0.1))
    assert np.all(s2.log.counts[:5, 0] == 0)


def test_spike_and_scale():
    clean, sim = run(Fault("spike", "s6", 1, 0.02, 75.0), Fault("scale", "s7", 0, 4, 1.3))
    np.testing.assert_allclose(sim.log.counts[50, 5] - clean.log.counts[50, 5], [75.0, 75.0])
    np.testing.assert_allclose(sim.log.counts[:, 6], 1.3 * clean.log.counts[:, 6])
    _, default = run(Fault("spike", "s6", 1, 0.02))
    np.testing.assert_allclose(default.log.counts[50, 5] - clean.log.counts[50, 5], [50.0, 50.0])


def test_saturation_clips_at_max_speed_times_interval():
    clean, sim = run(Fault("saturate", "s2", 0, 4, 1.0))
    lim = 1.0 * 25.4 * 0.02 * LAYOUT.counts_per_mm[1]  # 1 inch/s for 20 ms: 200 counts
    assert lim == pytest.approx(200.0)
    c, c0 = sim.log.counts[:, 1], clean.log.counts[:, 1]
    np.testing.assert_allclose(c, np.clip(c0, -lim, lim))
    assert sim.fault_hit[:, 1].sum() == np.count_nonzero(np.any(np.abs(c0) > lim, axis=1)) > 0
    # The PMW3360's 250 inch/s never clips the paper's motion.
    _, fast = run(Fault("saturate", "s2", 0, 4))
    assert not fast.fault_hit.any()


@pytest.mark.parametrize("bits", [8, 16])
def test_wrap_is_modular_into_the_signed_register(bits):
    # 8 bits wrap the paper's motion; 16 bits wrap when the register is read once a second
    # during a 70 deg/s turn (about 41000 counts per read on s1).
    kw = {} if bits == 8 else {"dt_s": 1.0, "duration_s": 20.0, "motion_kind": "spin", "rate_dps": 70.0, "seed": 0}
    clean, sim = run(Fault("wrap", "s1", 0, 100, bits), **kw)
    c, c0 = sim.log.counts[:, 0], clean.log.counts[:, 0]
    half = 2.0 ** (bits - 1)
    assert np.all((c >= -half) & (c < half))
    k = (c0 - c) / 2.0**bits
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    assert sim.fault_hit[:, 0].any()
    np.testing.assert_array_equal(c[~sim.fault_hit[:, 0]], c0[~sim.fault_hit[:, 0]])


def test_parse_and_str_round_trip():
    f = parse_fault("scale:s1,s3:2.5:10:1.1")
    assert f == Fault("scale", ("s1", "s3"), 2.5, 10.0, 1.1)
    assert parse_fault(str(f)) == f
    assert parse_fault("NaN:s2:0:1").kind == "nan"


@pytest.mark.parametrize("text, words", [
    ("melt:s1:0:1", ["unknown fault kind", "zero"]),
    ("zero:s1:0", ["KIND:SENSOR:START:DURATION"]),
    ("zero:s1:a:1", ["must be numbers"]),
    ("zero:s1:0:0", ["duration must be > 0"]),
    ("zero:s1:-1:1", ["start must be >= 0"]),
    ("stuck:s1:0:1:3", ["takes no parameter"]),
    ("wrap:s1:0:1:7.5", ["whole number of bits"]),
    ("saturate:s1:0:1:0", ["maximum speed must be > 0"]),
    ("zero::0:1", ["no sensor"]),
])
def test_bad_faults_are_input_errors(text, words):
    with pytest.raises(osp.InputError) as exc:
        parse_fault(text)
    for w in words:
        assert w in str(exc.value)


def test_unknown_sensor_is_named():
    with pytest.raises(osp.InputError, match="no sensor named 'q9'.*s1, s2"):
        osp.simulate(LAYOUT, duration_s=1.0, faults=[Fault("zero", "q9", 0, 1)])
    with pytest.raises(osp.InputError, match="index 8"):
        apply_faults(np.arange(1, 3) * 0.02, np.zeros((2, 8, 2)), [Fault("zero", 8, 0, 1)], LAYOUT.counts_per_mm,
                     LAYOUT.names)
