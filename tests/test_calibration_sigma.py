"""The attitude's 1-sigma after calibration includes the calibration's own uncertainty (issue
14, item 6): the calibrated layout carries each sensor's covariance of (misalignment_deg, kx,
ky) from the calibration's Cramér-Rao bound (``calibration_cov``), and the estimate propagates
it. Before, a 100 deg/s spin after a full-model calibration had NEES 116-1108."""

import tomllib

import numpy as np
import pytest
from scipy import stats

import optosphere as osp
from optosphere.estimation import _engine_c as core
from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply

DESIGN = osp.Layout.octant()
_rng = np.random.default_rng(0)
BUILT = DESIGN.with_errors(misalignment_deg=_rng.uniform(-4, 4, 8), scale=1 + _rng.uniform(-0.02, 0.02, (8, 2)))


def _calibrated(seed, model="full"):
    sim = osp.simulate(DESIGN, truth_layout=BUILT, duration_s=60.0, seed=100 + seed)
    return osp.calibrate(sim.log, DESIGN, reference=(sim.t, sim.quat), model=model)


def test_nees_of_a_fast_spin_after_a_full_model_calibration():
    # The calibration error is the same in every row, so its effect grows with the turned
    # angle: after 200 s at 100 deg/s it dominates the noise's. Sum over M runs of the final
    # NEES: chi-square with 3 M dof.
    x2, M = 0.0, 10
    for seed in range(M):
        cal = _calibrated(seed)
        run = osp.simulate(DESIGN, truth_layout=BUILT, duration_s=200.0, seed=seed, motion_kind="spin", rate_dps=100.0)
        tr = osp.estimate(run.log, cal, monitor=False)
        d = quat_as_rotvec(quat_multiply(tr.quat[-1:], quat_conjugate(run.quat[-1:])))[0]
        x2 += d @ np.linalg.solve(tr.cov_c[-1], d)
    assert stats.chi2.ppf(1e-4, 3 * M) <= x2 <= stats.chi2.isf(1e-4, 3 * M), x2


def test_the_calibrated_layout_carries_and_writes_its_covariance(tmp_path):
    res = osp.calibrate_report(*(lambda s: (s.log, DESIGN, (s.t, s.quat)))(
        osp.simulate(DESIGN, truth_layout=BUILT, duration_s=30.0, seed=3)), model="full")
    C = res.layout.calibration_cov
    np.testing.assert_allclose(np.sqrt(C[:, 0, 0]), res.sigma_misalignment_deg, rtol=1e-9)
    np.testing.assert_allclose(np.sqrt(C[:, [1, 2], [1, 2]]), res.sigma_scale, rtol=1e-9)
    res.layout.to_toml(tmp_path / "cal.toml")
    back = osp.Layout.from_toml(tmp_path / "cal.toml")
    assert back.equals(res.layout) and np.array_equal(back.calibration_cov, C)
    # A layout without the key is exact, as before; changing the installation drops it.
    assert DESIGN.calibration_cov is None and res.layout.with_errors(misalignment_deg=0.0).calibration_cov is None
    doc = tomllib.loads(res.layout.to_toml())
    doc["sensor"][0]["calibration_cov"] = [[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]
    with pytest.raises(osp.InputError, match="positive semi-definite"):
        osp.Layout.from_dict(doc)
    del doc["sensor"][1]["calibration_cov"]
    with pytest.raises(osp.InputError, match="all or none"):
        osp.Layout.from_dict(doc)


@pytest.mark.skipif(not core.available(), reason="optosphere._core not built")
def test_c_and_numpy_propagate_the_calibration_covariance_alike():
    from test_monitor_c import assert_same, both

    cal = _calibrated(1, model="misalignment")
    assert cal.calibration_cov[:, 0, 0].all() and not cal.calibration_cov[:, 1:, 1:].any()
    run = osp.simulate(DESIGN, truth_layout=BUILT, duration_s=20.0, seed=2, motion_kind="spin", rate_dps=100.0)
    c = np.array(run.log.counts)
    c[np.random.default_rng(1).random(c.shape[:2]) < 0.1] = np.nan
    log = osp.Log(run.t, c, None, DESIGN.names)
    a, b = both(log, cal, osp.MonitorConfig())
    assert_same(a, b)
    plain = osp.estimate(log, cal.with_errors(calibration_cov=np.zeros((8, 3, 3))), monitor=False)
    assert a.sigma_deg[-1] > 1.01 * plain.sigma_deg[-1]  # it shows after 20 s at 100 deg/s
    # Streaming reports the same covariance.
    est = osp.Estimator(cal)
    for row in log.counts[:50]:
        est.update(row)
    np.testing.assert_allclose(np.reshape(est.cov_c, (3, 3)), osp.estimate(log, cal, monitor=False).cov_c[49],
                               rtol=1e-12, atol=0)


def test_nees_after_a_self_calibration_counts_the_terms_between_sensors():
    # Without a reference the sensors' parameters are identified from the same increments, so
    # their errors are correlated between sensors.  Before, the calibrated layout kept only each
    # sensor's block: after a full-model self-calibration the calibration's share of a spin's
    # 1-sigma was wrong (mean NEES 4.20 over these 100 calibrations, outside the band).  The
    # truth's mean scale factor is the layout's: the self-calibration cannot identify a common
    # scale and holds it there (it says so), which is not part of any 1-sigma.
    rng = np.random.default_rng(7)
    scale = 1 + rng.uniform(-0.02, 0.02, (8, 2))
    built = DESIGN.with_errors(misalignment_deg=rng.uniform(-4, 4, 8), scale=scale / scale.mean())
    x2, M = 0.0, 100
    for seed in range(M):
        sim = osp.simulate(DESIGN, truth_layout=built, duration_s=10.0, seed=200 + seed)
        cal = osp.calibrate(sim.log, DESIGN, model="full", robust=False, check_mounting=False, estimate_noise=False)
        assert cal.calibration_cov_full.shape == (24, 24)
        # The error a calibration makes is the same in every row and is one draw per
        # calibration: a noise-free spin with a layout of negligible noise isolates it (its
        # effect is exactly linear in the parameters' errors, so the spin's length does not
        # matter), and NEES is evaluated over independent calibrations, not over rows.
        run = osp.simulate(DESIGN, truth_layout=built, duration_s=2.0, seed=seed, motion_kind="spin", rate_dps=100.0,
                           noise=False)
        tr = osp.estimate(run.log, cal.with_errors(noise_mm=1e-7), monitor=False)
        d = quat_as_rotvec(quat_multiply(tr.quat[-1:], quat_conjugate(run.quat[-1:])))[0]
        x2 += d @ np.linalg.solve(tr.cov_c[-1], d)
    assert stats.chi2.ppf(1e-3, 3 * M) <= x2 <= stats.chi2.isf(1e-3, 3 * M), x2 / M
    if core.available():  # the C core propagates all of S as NumPy does
        slow = osp.estimate(run.log, cal, monitor=False, backend="numpy")
        fast = osp.estimate(run.log, cal, monitor=False, backend="c")
        np.testing.assert_allclose(fast.cov_c, slow.cov_c, rtol=1e-10, atol=1e-30)


def test_the_terms_between_sensors_round_trip_and_are_checked(tmp_path):
    sim = osp.simulate(DESIGN, truth_layout=BUILT, duration_s=10.0, seed=4)
    cal = osp.calibrate(sim.log, DESIGN, model="misalignment", robust=False, check_mounting=False)
    S = cal.calibration_cov_full
    np.testing.assert_array_equal(S[::3, ::3][np.arange(8), np.arange(8)], cal.calibration_cov[:, 0, 0])
    assert np.any(S[0, 3::3])  # theta of s1 is correlated with the others'
    cal.to_toml(tmp_path / "cal.toml")
    back = osp.Layout.from_toml(tmp_path / "cal.toml")
    assert back.equals(cal) and np.array_equal(back.calibration_cov_full, S)
    sub = back.subset(["s3", "s1"])
    np.testing.assert_array_equal(sub.calibration_cov_full[0:3, 3:6], S[6:9, 0:3])
    # A reference calibration fits each sensor alone: the blocks are all, and stay per sensor.
    ref = osp.calibrate(sim.log, DESIGN, reference=(sim.t, sim.quat), model="full", robust=False, check_mounting=False)
    assert ref.calibration_cov_full is None and ref.calibration_cov.shape == (8, 3, 3)
    doc = tomllib.loads(cal.to_toml())
    doc["sensor"][2]["calibration_cov"] = [[1.0, 0, 0], [0, 0, 0], [0, 0, 0]]
    with pytest.raises(osp.InputError, match=r"sensor\[3\].*differs from its block"):
        osp.Layout.from_dict(doc)
    doc = tomllib.loads(cal.to_toml())
    doc["calibration_cov"] = doc["calibration_cov"][:3]
    with pytest.raises(osp.InputError, match="24 lists of 24 numbers"):
        osp.Layout.from_dict(doc)
