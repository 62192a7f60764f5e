"""Monte Carlo: the reported 1σ (Cramér-Rao, from the Fisher information) is the actual spread.

For each method the errors of M runs, each divided by its predicted 1σ, must have an RMS
within 20 % of 1.  The RMS of K z-values whose correlation matrix is R has a relative
sampling error of about sqrt(tr(R^2) / 2) / K per run block; M is chosen so that this error
is at most 5 % (the 20 % band is then 4 sampling sigmas wide), and the test checks that too,
with R from the predicted covariance.
"""

import numpy as np
import pytest
from scipy import stats

import optosphere as osp

from _calib_helpers import PAPER_THETA_DEG

TOLERANCE = 0.20


def _spread_ratio(z: np.ndarray, corr: np.ndarray) -> tuple[float, float]:
    """RMS of z (M, n) and the relative sampling error of that RMS for correlation ``corr`` (n, n)."""
    M, n = z.shape
    rms = float(np.sqrt(np.mean(z**2)))
    # var(mean of z^2) = 2 tr(R^2) / (M n^2); the RMS's relative error is half the mean's
    se = 0.5 * np.sqrt(2.0 * np.trace(corr @ corr) / (M * n * n))
    return rms, float(se)


def _corr(cov: np.ndarray) -> np.ndarray:
    s = np.sqrt(np.diag(cov))
    return cov / np.outer(s, s)


@pytest.mark.parametrize("method,model,runs,duration", [
    ("reference", "misalignment", 30, 20.0),
    ("reference", "full", 30, 20.0),
    ("self", "misalignment", 40, 10.0),
    ("self", "full", 40, 10.0),
])
def test_reported_sigma_is_the_actual_spread(method, model, runs, duration):
    design = osp.Layout.octant()
    rng = np.random.default_rng(300)
    scale = 1.0 + 0.01 * rng.standard_normal((8, 2)) if model == "full" else None
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG, scale=scale)
    true_scale = truth.scale * (design.scale.mean() / truth.scale.mean()) if method == "self" else truth.scale
    z_theta, z_scale = [], []
    cov = None
    for k in range(runs):
        sim = osp.simulate(design, truth_layout=truth, duration_s=duration, seed=5000 + k)
        ref = (sim.t, sim.quat) if method == "reference" else None
        res = osp.calibrate_report(sim.log, design, ref, model=model)
        z_theta.append((res.misalignment_deg - truth.misalignment_deg) / res.sigma_misalignment_deg)
        if model == "full":
            z_scale.append(((res.scale - true_scale) / res.sigma_scale).ravel())
        cov = res.cov
    q = 1 if model == "misalignment" else 3
    groups = [("theta", np.array(z_theta), cov[0::q, 0::q])]
    if model == "full":
        idx = np.sort(np.r_[np.arange(8) * 3 + 1, np.arange(8) * 3 + 2])
        groups.append(("scale", np.array(z_scale), cov[np.ix_(idx, idx)]))
    for name, z, c in groups:
        rms, se = _spread_ratio(z, _corr(c))
        assert se <= TOLERANCE / 4, f"{name}: too few runs for a meaningful check (sampling error {se:.3f})"
        assert abs(rms - 1.0) < TOLERANCE, f"{name}: actual spread / predicted 1σ = {rms:.3f} (± {se:.3f})"
        assert abs(np.mean(z)) < 4 * np.sqrt(np.mean(_corr(c))) / np.sqrt(len(z)) + 1e-9, f"{name}: biased"


def test_forgetting_reports_the_estimate_covariance_not_p():
    # Issue 14 item 7: with a forgetting factor the RLS P is the inverse of the discounted
    # information; the estimate's covariance is P D P (D with lambda^2), up to 1 + lambda
    # smaller in variance (Monte Carlo spread / reported sigma was 0.68 at lambda = 0.999).
    # 400 independent problems with the same regressors and fresh noise: the standardised
    # errors' sum of squares is chi-square with 2 * 400 dof.
    from optosphere.calibration.rls import forgetting_covariance, rls_run

    rng = np.random.default_rng(3)
    n, B, p, lam, sigma = 3000, 400, 2, 0.995, 0.5
    A1 = rng.standard_normal((n, 2, p))
    A = np.broadcast_to(A1[:, None], (n, B, 2, p)).copy()
    x_true = np.array([0.3, -1.2])
    y = A @ x_true + sigma * rng.standard_normal((n, B, 2))
    w = np.full((n, B), 1 / sigma**2)
    w[rng.random(n) < 0.1] = 0.0  # skipped samples do not count for the forgetting
    x, P, hist = rls_run(A, y, w, np.zeros((B, p)), np.tile(np.eye(p) * 1e6, (B, 1, 1)), lam,
                         history_stride=1000)
    cov, cov_h = forgetting_covariance(A, w, P, lam, hist.index, hist.P)
    e = x - x_true
    x2 = np.einsum("bi,bij,bj->", e, np.linalg.inv(cov), e)
    assert stats.chi2.ppf(1e-4, 2 * B) <= x2 <= stats.chi2.isf(1e-4, 2 * B)
    # ... where P would have overstated the variance by about 1 + lambda.
    assert np.einsum("bi,bij,bj->", e, np.linalg.inv(P), e) < stats.chi2.ppf(1e-4, 2 * B)
    # The history's covariances are those of its states.
    eh = hist.x[-2] - x_true
    x2h = np.einsum("bi,bij,bj->", eh, np.linalg.inv(cov_h[-2]), eh)
    assert stats.chi2.ppf(1e-4, 2 * B) <= x2h <= stats.chi2.isf(1e-4, 2 * B)
    # Without forgetting it is P (to the prior's share).
    x1, P1, _ = rls_run(A[:, :3], y[:, :3], w[:, :3], np.zeros((3, p)), np.tile(np.eye(p) * 1e6, (3, 1, 1)), 1.0,
                        history_stride=None)
    np.testing.assert_allclose(forgetting_covariance(A[:, :3], w[:, :3], P1, 1.0), P1, rtol=1e-6)


def test_calibration_with_forgetting_states_its_one_sigma():
    # The calibration's 1-sigma (and with it the settling band, 3 sigma) with lambda = 0.99 is
    # the estimate's: over 24 short runs x 8 sensors the standardised errors are chi-square.
    design = osp.Layout.octant()
    truth_deg = np.linspace(3.1, 3.8, 8)
    built = design.with_errors(misalignment_deg=truth_deg)
    z2 = []
    for seed in range(24):
        sim = osp.simulate(design, truth_layout=built, duration_s=10.0, seed=seed)
        r = osp.calibrate_report(sim.log, design, reference=(sim.t, sim.quat), forgetting=0.99)
        z2.append(((r.misalignment_deg - truth_deg) / r.sigma_misalignment_deg) ** 2)
        np.testing.assert_allclose(r.settle_band_deg, 3 * r.sigma_misalignment_deg)
    total, dof = float(np.sum(z2)), 8 * 24
    assert stats.chi2.ppf(1e-4, dof) <= total <= stats.chi2.isf(1e-4, dof), total
