"""Time stamps as loggers get them wrong: lost rows (a jump in t) and t in ms or us (issue 14 item 10)."""

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.estimation.track import FLAG_AFTER_GAP
from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply

LAYOUT = osp.Layout.octant()


def _sim():
    return osp.simulate(LAYOUT, duration_s=3.0, dt_s=0.002, seed=21)


@pytest.mark.parametrize("backend", ["c", "numpy"])
def test_lost_rows_flag_the_rest_of_the_log(backend):
    # 101 rows deleted: 0.2 s of rotation is in no row's counts.  Before, nothing said so and
    # the final attitude was off by many sigma; now every row from the jump on is after-gap.
    sim = _sim()
    keep = np.r_[0:600, 701:len(sim.t)]
    log = osp.Log(sim.t[keep], sim.log.counts[keep], names=LAYOUT.names)
    with pytest.warns(UserWarning, match=r"t jumps by 0\.204 s at row 600, .*after-gap"):
        track = osp.estimate(log, LAYOUT, backend=backend)
    after = (track.flags & FLAG_AFTER_GAP) != 0
    np.testing.assert_array_equal(after, np.arange(len(log)) >= 600)
    # What the flag warns of: the attitude lacks the lost rotation, far beyond its 1-sigma.
    err = np.linalg.norm(quat_as_rotvec(quat_multiply(track.quat[-1], quat_conjugate(sim.quat[-1]))))
    assert err > 10 * np.radians(track.sigma_deg[-1])
    # The intact log, with a jittery clock (+-30 % of the interval), has no gap.
    rng = np.random.default_rng(2)
    t = sim.t + rng.uniform(-0.3, 0.3, len(sim.t)) * 0.002
    track = osp.estimate(osp.Log(t, sim.log.counts, names=LAYOUT.names), LAYOUT, backend=backend)
    assert not np.any(track.flags & FLAG_AFTER_GAP)


def test_time_in_ms_is_refused_or_converted(tmp_path, capsys):
    sim = _sim()
    ms = osp.Log(np.round(sim.t * 1000.0), sim.log.counts, names=LAYOUT.names)
    ms.write_csv(tmp_path / "ms.csv")
    with pytest.raises(osp.InputError, match=r"ms.csv.*t.*median 2 per row.*in seconds.*--time-unit ms"):
        osp.read_log(tmp_path / "ms.csv", LAYOUT)
    log = osp.read_log(tmp_path / "ms.csv", LAYOUT, time_unit="ms")
    np.testing.assert_allclose(log.t, sim.t, rtol=0, atol=1e-12)
    us = osp.Log(np.round(sim.t * 1e6), sim.log.counts, names=LAYOUT.names)
    us.write_csv(tmp_path / "us.csv")
    with pytest.raises(osp.InputError, match=r"--time-unit us"):
        osp.read_log(tmp_path / "us.csv", LAYOUT)
    LAYOUT.to_toml(tmp_path / "l.toml")
    args = ["estimate", tmp_path / "ms.csv", "--layout", tmp_path / "l.toml", "--out", tmp_path / "a.csv", "--quiet"]
    assert main([str(a) for a in args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--time-unit ms" in err[0]
    assert main([str(a) for a in args + ["--time-unit", "ms"]]) == 0
    t, _ = osp.read_attitude(tmp_path / "a.csv")
    np.testing.assert_array_equal(t, log.t)


def test_gap_rule_is_the_same_in_pieces():
    # The rule looks only backwards: a log given in pieces (estimate_pieces, the CLI) gets the
    # flags of the whole log, wherever the pieces are cut.
    from optosphere.estimation.stream import estimate_pieces

    sim = _sim()
    keep = np.r_[0:600, 701:len(sim.t)]
    log = osp.Log(sim.t[keep], sim.log.counts[keep], names=LAYOUT.names)
    with pytest.warns(UserWarning, match="after-gap"):
        whole = osp.estimate(log, LAYOUT)
    for cut in (64, 599, 600, 601):
        tracks = []
        with pytest.warns(UserWarning, match="after-gap"):
            estimate_pieces(lambda: (log.slice(i, i + cut) for i in range(0, len(log), cut)), LAYOUT, tracks.extend)
        np.testing.assert_array_equal(np.concatenate([t.flags for t in tracks]), whole.flags)


def test_c_time_gap_rule_is_time_gaps():
    # The rule in the C core (osp_estimator_time) decides as io.log.time_gaps on clocks with
    # jitter, lost rows and changed rates, whatever the pieces the times come in.
    from optosphere.estimation import Estimator
    from optosphere.io.log import time_gaps

    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(2, 60))
        dt = rng.uniform(0.7, 1.3, n) * np.where(rng.random(n) < 0.1, rng.choice([3.0, 5.0, 7.0, 30.0], n), 1.0)
        t = 100.0 + np.cumsum(dt)
        est = Estimator(LAYOUT, uncertainty=False)
        cut = int(rng.integers(0, n + 1))
        gaps = []
        for v in t[:cut]:  # sample by sample, then the rest in one batch
            gaps.append(est.time(v))
            est.update(np.zeros((LAYOUT.n_sensors, 2)))
        tail = est.batch(np.zeros((n - cut, LAYOUT.n_sensors, 2)), t[cut:])
        whole = time_gaps(t)
        np.testing.assert_array_equal(gaps, whole[:cut])
        first = np.flatnonzero(whole)
        assert est.gap_sample == (first[0] + 1 if len(first) else 0)
        np.testing.assert_array_equal((tail.flags & FLAG_AFTER_GAP) != 0, np.arange(cut, n) >= (first[0] if len(first) else n))
    with pytest.raises(ValueError, match="not after"):
        est.time(t[-1])


@pytest.mark.parametrize("threads", [1, 2])
def test_streaming_estimator_flags_a_time_jump_as_the_batch(threads):
    # Before, the streaming Estimator (and so LiveAttitude, a recording's live attitude) took
    # no notice of t: the rows after lost ones were not after-gap there, only in osp.estimate.
    from optosphere.estimation import Estimator
    from optosphere.estimation.live import LiveAttitude
    from optosphere.io.assembly import Rows

    sim = _sim()
    keep = np.r_[0:600, 701:len(sim.t)]
    log = osp.Log(sim.t[keep], sim.log.counts[keep], names=LAYOUT.names)
    with pytest.warns(UserWarning, match="after-gap"):
        whole = osp.estimate(log, LAYOUT, motion_model="fixed-axis", threads=threads)
    est = Estimator(LAYOUT, monitor=True, motion_model="fixed-axis", threads=threads)
    parts = [est.batch(log.counts[a:a + 250], log.t[a:a + 250]) for a in range(0, len(log), 250)]
    np.testing.assert_array_equal(np.concatenate([p.flags for p in parts]), whole.flags)
    one = Estimator(LAYOUT, monitor=True, motion_model="fixed-axis")
    flags = []
    for k in range(len(log)):
        one.time(log.t[k])
        one.update(log.counts[k])
        flags.append(one.flags)
    np.testing.assert_array_equal(flags, whole.flags)
    assert one.gap_sample == 601
    live = LiveAttitude(LAYOUT)  # a recording's live attitude: the same rows after the jump
    rows = np.vstack([live.rows(Rows(log.t[a:a + 333], log.counts[a:a + 333], None)) for a in range(0, len(log), 333)])
    np.testing.assert_array_equal(rows[:, live.columns.index("flags")].astype(np.int64) & FLAG_AFTER_GAP,
                                  whole.flags & FLAG_AFTER_GAP)
    one.reset()
    assert one.gap_sample == 0


def test_gap_and_restart_rules_across_the_slices_of_a_long_log():
    """time_gaps and coning.restarts work through a long log in slices of 65536 rows: a jump
    or an interval change at a slice's edge is found as anywhere else, and nothing else is."""
    from optosphere.estimation.coning import restarts
    from optosphere.io.log import time_gaps

    n = 140_000
    dt = np.full(n - 1, 1e-3)  # dt[j]: the interval ending at row j + 1
    jumps = np.array([65534, 65535, 65536, 100, 131071, 131072])  # rows ending a jump
    dt[jumps - 1] = 0.02  # 20 intervals: beyond the gap factor, and a restart there
    t = 5.0 + np.concatenate([[0.0], np.cumsum(dt)])
    gap = time_gaps(t)
    # A jump right after another (65535 after 65534) has a window median of 1 ms still.
    assert np.array_equal(np.flatnonzero(gap), np.sort(jumps))
    # The coning history restarts where the interval changes: into a jump and back to 1 ms.
    long = np.zeros(n, bool)
    long[jumps] = True
    want = 1 + np.flatnonzero(long[1:] != long[:-1])
    assert np.array_equal(np.flatnonzero(restarts(t)), want)
    # In pieces (the times before a piece given), the same rows.
    k = 65530
    assert np.array_equal(np.flatnonzero(time_gaps(t[k:], before=t[:k])) + k, np.sort(jumps[jumps >= k]))
