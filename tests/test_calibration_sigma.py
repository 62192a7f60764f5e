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
