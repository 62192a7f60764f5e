"""Monte Carlo: the reported 1σ (Cramér-Rao, from the Fisher information) is the actual spread.

For each method the errors of M runs, each divided by its predicted 1σ, must have an RMS
within 20 % of 1.  The RMS of K z-values whose correlation matrix is R has a relative
sampling error of about sqrt(tr(R^2) / 2) / K per run block; M is chosen so that this error
is at most 5 % (the 20 % band is then 4 sampling sigmas wide), and the test checks that too,
with R from the predicted covariance.
"""

import numpy as np
import pytest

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
