"""Coning compensation: accuracy under continuous motion, NumPy = C = streaming, 1-sigma (issue 9)."""

import numpy as np
import pytest
from scipy import stats

import optosphere as osp
from optosphere.estimation import coning
from optosphere.estimation.track import FLAG_AFTER_GAP, FLAG_UNRESOLVED, FLAG_UNSOLVED
from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply
from optosphere.reports.motion import ISSUE_CASES, cone_error
from optosphere.simulation.faults import Fault
from optosphere.simulation.motion import Compose, Coning, Turn, Vibration, vibration_spectrum

from test_layout import irregular_layout

needs_c = pytest.mark.skipif(not osp.estimation._engine_c.available(), reason="the C core is not built")


def err_c(q_est, q_true):
    return quat_as_rotvec(quat_multiply(q_est, quat_conjugate(q_true)))


@pytest.mark.parametrize("dt, f, a", ISSUE_CASES, ids=[f"{1e3 * c[0]:g}ms-{c[1]:g}Hz-{c[2]:g}deg" for c in ISSUE_CASES])
def test_issue_cases_are_10x_better_than_uncompensated(dt, f, a):
    # Noise-free, 60 s: all of the error is the method's.  Measured: 2990x, 1116x, 6e4x, 4e4x.
    r = cone_error(dt, f, a, noise=False)
    assert r.continuous_deg * 10 <= r.fixed_axis_deg
    # Beyond the factor: far below the noise of the paper's sensors (0.02 deg after 60 s at 20 ms).
    assert r.continuous_deg < 0.05 * 0.02


def _vibration(seed, f_hi):
    f, amp, ph = vibration_spectrum(np.random.default_rng(seed), f_lo_hz=1.0, f_hi_hz=f_hi, rms_deg=0.3)
    return Vibration(f, amp, ph)


@pytest.mark.parametrize("case", ["cone-10Hz-20ms-2deg", "cone-2Hz-20ms-5deg-irregular", "vibration-1-5Hz-20ms",
                                  "vibration-1-100Hz-1ms", "turns+cone-20ms", "cone-8Hz-5ms-decimate4"])
def test_more_cases_are_10x_better(case):
    lay = irregular_layout(11) if "irregular" in case else None
    kw = dict(duration_s=60.0, noise=False, layout=lay)
    if case.startswith("cone-10Hz"):
        r = cone_error(0.02, 10.0, 2.0, **kw)
    elif case.startswith("cone-2Hz"):
        r = cone_error(0.02, 2.0, 5.0, **kw)
    elif case == "vibration-1-5Hz-20ms":  # flat to x = 0.63 rad (near Nyquist nothing helps)
        r = cone_error(0.02, 0, 0, motion=_vibration(1, 5.0), **kw)
    elif case == "vibration-1-100Hz-1ms":
        r = cone_error(0.001, 0, 0, motion=_vibration(2, 100.0), **{**kw, "duration_s": 20.0})
    elif case == "turns+cone-20ms":
        mot = Compose(*[Turn(ax, ang, s, 2.0) for ax, ang, s in [((0, 0, 1), 90, 1), ((1, 1, 0), -60, 2),
                                                                  ((1, 0, 0), 120, 4), ((0, 1, 1), 45, 5)]],
                      Coning(3.0, 1.0, axis=(1, 0, 0)))
        r = cone_error(0.02, 0, 0, motion=mot, **{**kw, "duration_s": 10.0})
    else:  # read at 5 ms, output every 20 ms
        r = cone_error(0.005, 8.0, 1.0, decimate=4, **kw)
    assert r.continuous_deg * 10 <= r.fixed_axis_deg, r


@pytest.mark.parametrize("dt, f", [(0.02, 0.5), (0.001, 10.0), (0.02, 0.1)])
def test_at_the_noise_floor_where_cone_frequency_times_interval_is_below_0_1_rad(dt, f):
    # The same noise draws on the cone and on a shell at rest: what the motion and the
    # correction add to the noise.  Six seeds, RMS over them.
    assert 2 * np.pi * f * dt < 0.1
    runs = [cone_error(dt, f, 1.0, seed=s, duration_s=60.0 if dt > 0.005 else 20.0) for s in range(6)]
    moving = np.sqrt(np.mean([r.noisy_continuous_deg**2 for r in runs]))
    rest = np.sqrt(np.mean([r.noisy_static_deg**2 for r in runs]))
    assert moving <= 1.5 * rest
    assert rest <= 2.5 * runs[0].noise_floor_deg  # the realised floor is the predicted one


def test_no_error_added_without_coning():
    # A spin (fixed axis, physical): both models are exact without noise; with noise the
    # correction adds nothing measurable (the same draws, compared row by row).
    lay = osp.Layout.octant()
    sim = osp.simulate(lay, duration_s=20.0, motion_kind="spin", rate_dps=200.0, noise=False, seed=3)
    a = osp.estimate(sim.log, lay, monitor=False)
    assert np.degrees(np.linalg.norm(err_c(a.quat, sim.quat), axis=1)).max() < 1e-9
    noisy = osp.simulate(lay, duration_s=20.0, motion_kind="spin", rate_dps=200.0, seed=3)
    c = osp.estimate(noisy.log, lay, monitor=False)
    f = osp.estimate(noisy.log, lay, monitor=False, motion_model="fixed-axis")
    diff = np.degrees(np.linalg.norm(err_c(c.quat, f.quat), axis=1)).max()
    assert diff < 1e-3 * c.sigma_deg[-1]


def _coning_log(seed=4, dt=0.005, n_s=6.0):
    lay = osp.Layout.octant()
    mot = Compose(Coning(7.0, 2.0, axis=(1, 2, 2)), Turn((0, 1, 0), 80, 1.0, 3.0))
    faults = [Fault("spike", "s3", 1.5, 0.2, 300.0), Fault("spike", ("s3", "s5", "s7"), 3.0, 0.05, 400.0),
              Fault("nan", ("s1", "s2", "s3", "s4", "s5", "s6"), 4.0, 0.02)]
    sim = osp.simulate(lay, duration_s=n_s, dt_s=dt, motion_kind=mot, seed=seed, faults=faults)
    counts = sim.log.counts.copy()
    rng = np.random.default_rng(seed)
    counts[rng.random(counts.shape[:2]) < 0.1] = np.nan  # readings lost at random
    t = sim.t.copy()
    t[700:] += 0.05  # ten samples dropped: a time gap
    return lay, osp.Log(t, counts, sim.log.squal, lay.names), sim


@needs_c
@pytest.mark.parametrize("model", ["continuous", "fixed-axis"])
@pytest.mark.parametrize("decimate", [1, 4])
@pytest.mark.parametrize("monitor", [False, True])
def test_numpy_equals_c_equals_streaming_under_coning(model, decimate, monitor):
    lay, log, _ = _coning_log()
    kw = dict(motion_model=model, decimate=decimate, monitor=monitor)
    a = osp.estimate(log, lay, backend="numpy", **kw)
    b = osp.estimate(log, lay, backend="c", **kw)
    n_out = len(log.t) // decimate
    assert len(a.t) == len(b.t) == n_out
    np.testing.assert_array_equal(a.t, log.t[decimate - 1::decimate][:n_out])
    np.testing.assert_array_equal(a.flags, b.flags)
    np.testing.assert_array_equal(a.n_used, b.n_used)
    assert ((a.flags & FLAG_UNSOLVED) != 0).sum() >= 1 and (a.flags & FLAG_AFTER_GAP).any()
    if monitor:
        assert (a.flags & FLAG_UNRESOLVED).any()  # the triple spike: rows no neighbour may use
        np.testing.assert_array_equal(a.excluded, b.excluded)
        np.testing.assert_allclose(a.chi2, b.chi2, rtol=1e-9, atol=1e-9)
    for name in ("quat", "phi_c"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(a.euler_deg, b.euler_deg, rtol=0, atol=1e-10)  # 1e-12 rad
    np.testing.assert_allclose(a.cov_c, b.cov_c, rtol=0, atol=1e-12 * np.abs(a.cov_c).max())
    # Streaming, one row at a time, restarting the coning history where the interval changes
    # (the batch does that from t): the same numbers.
    est = osp.Estimator(lay, monitor=monitor, motion_model=model, decimate=decimate)
    restart = coning.restarts(log.t)
    q, phi = [], []
    for k in range(len(log.t)):
        if restart[k]:
            est.restart_coning()
        out = est.update(log.counts[k], log.squal[k])
        if out is not None:
            q.append(out)
            phi.append(est.phi_c)
    np.testing.assert_allclose(np.array(q), b.quat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array(phi), b.phi_c, rtol=0, atol=1e-12)


def test_unsolved_and_gap_rows_feed_no_neighbour():
    # The correction of a row uses only the solved rows since the last break; so changing the
    # counts of an unsolved row (NaN or not used) or before a time gap changes nothing after it.
    lay = osp.Layout.octant()
    sim = osp.simulate(lay, duration_s=1.0, dt_s=0.01, motion_kind=Coning(5.0, 2.0), noise=False)
    counts = sim.log.counts.copy()
    counts[50] = np.nan
    t = sim.t.copy()
    t[80:] += 0.01
    a = osp.estimate(osp.Log(t, counts), lay, monitor=False, backend="numpy")
    # After the gap, the next row is uncorrected (its phi is its integrated rate) ...
    np.testing.assert_allclose(a.phi_c[51], sim.dtheta_c[51], atol=1e-16)
    np.testing.assert_allclose(a.phi_c[80], sim.dtheta_c[80], atol=1e-16)
    # ... and a row with its full history is the true rotation vector to the method's residual.
    coning_term = np.linalg.norm(sim.dtheta_c[60] - sim.phi_c[60])  # 3e-6 rad
    assert np.linalg.norm(a.phi_c[60] - sim.phi_c[60]) < 0.01 * coning_term
    counts2 = counts.copy()
    counts2[78:80] *= 1.001  # the rows before the gap
    b = osp.estimate(osp.Log(t, counts2), lay, monitor=False, backend="numpy")
    np.testing.assert_array_equal(a.phi_c[80:], b.phi_c[80:])


@pytest.mark.parametrize("decimate", [1, 5])
def test_sigma_is_consistent_under_continuous_motion(decimate):
    # NEES at the end of 200 runs of coning + vibration with the paper's noise: chi-square with
    # 3 dof if the 1-sigma is right (decimated: the folded covariance).
    runs = 200
    lay = osp.Layout.octant()
    nees = np.empty(runs)
    for k in range(runs):
        rng = np.random.default_rng(500 + k)
        f, amp, ph = vibration_spectrum(rng, f_lo_hz=1.0, f_hi_hz=5.0, rms_deg=0.5, n_lines=6)
        mot = Compose(Coning(6.0, 2.0, axis=rng.standard_normal(3)), Vibration(f, amp, ph))
        sim = osp.simulate(lay, duration_s=0.5 if decimate > 1 else 1.0, dt_s=0.01 / decimate, motion_kind=mot, seed=k)
        tr = osp.estimate(sim.log, lay, monitor=False, decimate=decimate)
        e = err_c(tr.quat[-1], sim.quat[-1])
        nees[k] = e @ np.linalg.solve(tr.cov_c[-1], e)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 3 * runs) / runs
    assert lo < nees.mean() < hi


def test_decimated_output_is_the_full_rate_chain_at_every_kth_row():
    lay = osp.Layout.octant()
    sim = osp.simulate(lay, duration_s=5.0, dt_s=0.001, motion_kind=Coning(40.0, 0.5), seed=2)
    full = osp.estimate(sim.log, lay, monitor=False)
    dec = osp.estimate(sim.log, lay, monitor=False, decimate=10)
    assert len(dec.t) == 500 and dec.decimate == 10
    np.testing.assert_array_equal(dec.t, sim.t[9::10])
    # The fold composes the coning-corrected sub-increments exactly: the attitude of the
    # full-rate chain (to rounding) ...
    d = np.degrees(np.linalg.norm(err_c(dec.quat, full.quat[9::10]), axis=1))
    assert d.max() < 1e-10
    # ... and its 1-sigma (the octant's increment covariance is isotropic: exactly).
    np.testing.assert_allclose(dec.sigma_deg, full.sigma_deg[9::10], rtol=1e-9)


def test_motion_model_is_explicit_and_recorded(tmp_path):
    lay = osp.Layout.octant()
    paper = osp.simulate(lay, duration_s=1.0)
    assert osp.estimate(paper.log, lay).motion_model == "fixed-axis"  # the log says how it was made
    assert osp.estimate(paper.log, lay, motion_model="continuous").motion_model == "continuous"
    real = osp.Log(paper.t, paper.log.counts)
    assert osp.estimate(real, lay).motion_model == "continuous"  # a sensor log: physical motion
    with pytest.raises(ValueError, match="motion_model"):
        osp.estimate(real, lay, motion_model="coning")
    with pytest.raises(ValueError, match="decimate"):
        osp.estimate(real, lay, decimate=0)
    # The log file carries the model through a round trip, the attitude file says how it was computed.
    paper.log.write_csv(tmp_path / "log.csv")
    assert osp.read_log(tmp_path / "log.csv", lay).motion_model == "fixed-axis"
    tr = osp.estimate(real, lay, decimate=5)
    tr.write_csv(tmp_path / "att.csv")
    lines = (tmp_path / "att.csv").read_text().splitlines()
    assert lines[0].startswith("t,qw,qx,qy,qz")
    assert lines[1].startswith("# motion_model: continuous") and lines[2].startswith("# decimate: 5")
    t, q = osp.read_attitude(tmp_path / "att.csv")
    assert len(t) == 10


def test_calibration_with_a_reference_is_not_biased_by_coning():
    # The reference gives rotation vectors, the sensors integrated rates: under a 5 Hz, 3 deg
    # cone (on slow turns that excite every axis) the paper's model biases the misalignments;
    # the continuous model identifies them as well as under the paper's steps (errors in units
    # of their own 1-sigma).  Measured RMS z over 3 seeds x 8 sensors: paper steps 0.83,
    # cone 1.28.  With the fixed-axis model the noise measured from the residuals takes up the
    # coning term (its 1-sigma comes out 3.7x wider, z ~1), so the bias shows in degrees:
    # RMS error 6.3e-4 deg continuous, 2.1e-3 deg fixed-axis.
    design = osp.Layout.octant()
    mis = np.linspace(3.1, 3.8, 8)
    built = design.with_errors(misalignment_deg=mis)
    z = {"paper": [], "continuous": [], "fixed-axis": []}
    err = {"paper": [], "continuous": [], "fixed-axis": []}
    for seed in range(3):
        rng = np.random.default_rng(seed)
        cone = Compose(*[Turn(rng.standard_normal(3), 20, 3 * k, 3.0) for k in range(10)],
                       Coning(5.0, 3.0, axis=rng.standard_normal(3)))
        for name, kind in (("paper", "paper"), ("continuous", cone), ("fixed-axis", cone)):
            sim = osp.simulate(design, truth_layout=built, duration_s=30.0, seed=seed, motion_kind=kind)
            res = osp.calibrate(sim.log, design, reference=(sim.t, sim.quat), full_output=True,
                                motion_model=None if name == "paper" else name)
            err[name].append(res.layout.misalignment_deg - mis)
            z[name].append(err[name][-1] / res.sigma_misalignment_deg)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in z.items()}
    rms_deg = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    assert rms["paper"] < 1.6 and rms["continuous"] < 1.6, rms  # 24 values of a unit normal
    assert rms_deg["fixed-axis"] > 2 * rms_deg["continuous"], rms_deg


def test_command_line_motion_model_and_decimation(tmp_path, capsys):
    from optosphere.cli import main

    def run(args):
        status = main([str(a) for a in args])
        return status, capsys.readouterr()

    d = tmp_path / "sim"
    assert run(["simulate", "--out", d, "--motion", "coning", "--cone-hz", 5, "--cone-deg", 1, "--duration", 20,
                "--noise-mm", 0, "--quiet"])[0] == 0
    assert "motion_model" not in (d / "log.csv").read_text()[:2000]  # physical motion: nothing to say
    _, q0 = osp.read_attitude(d / "truth.csv")
    errs = {}
    for model in ("continuous", "fixed-axis"):
        assert run(["estimate", d / "log.csv", "--layout", d / "layout.toml", "--out", d / f"{model}.csv",
                    "--motion-model", model, "--quiet"])[0] == 0
        _, q = osp.read_attitude(d / f"{model}.csv")
        errs[model] = np.degrees(np.linalg.norm(err_c(q[-1], q0[-1])))
        assert (d / f"{model}.csv").read_text().splitlines()[1].startswith(f"# motion_model: {model}")
    assert errs["continuous"] * 100 < errs["fixed-axis"]
    assert run(["estimate", d / "log.csv", "--layout", d / "layout.toml", "--out", d / "dec.csv", "--decimate", 4,
                "--chunk-rows", 150, "--quiet"])[0] == 0  # pieces that do not divide by 4
    t, q = osp.read_attitude(d / "dec.csv")
    np.testing.assert_allclose(t, osp.read_attitude(d / "truth.csv")[0][3::4])
    _, qc = osp.read_attitude(d / "continuous.csv")
    assert np.degrees(np.linalg.norm(err_c(q, qc[3::4]), axis=1)).max() < 1e-9
    # The paper's simulation says how it was made, and estimate takes that model by default.
    p = tmp_path / "paper"
    assert run(["simulate", "--out", p, "--duration", 2, "--quiet"])[0] == 0
    assert run(["estimate", p / "log.csv", "--layout", p / "layout.toml", "--out", p / "a.csv", "--quiet"])[0] == 0
    assert (p / "a.csv").read_text().splitlines()[1].startswith("# motion_model: fixed-axis")
    status, (_, err) = run(["estimate", p / "log.csv", "--layout", p / "layout.toml", "--out", p / "b.csv",
                            "--motion-model", "coning"])
    assert status == 2 and "--motion-model" in err
