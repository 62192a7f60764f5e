"""Building blocks of the calibration: the RLS recursion, the installation model, the reference."""

import numpy as np
import pytest

import optosphere as osp
from optosphere.calibration.calibrate import reference_regression, settle_time
from optosphere.calibration.reference import reference_increments, slerp
from optosphere.calibration.rls import batch_wls, rls_run, rls_step
from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_from_rotvec, quat_multiply
from optosphere.calibration.weights import reading_weights
from optosphere.geometry.sensor_model import (
    decompose_installation,
    full_regressor,
    installation_jacobian,
    installation_matrix,
    paper_regressor,
)

from _calib_helpers import PAPER_THETA_DEG


def _random_problem(rng, n, B, p):
    x_true = rng.standard_normal((B, p))
    A = rng.standard_normal((n, B, 2, p))
    w = rng.uniform(0.5, 2.0, (n, B)) * 1e4
    y = np.einsum("nbap,bp->nba", A, x_true) + rng.standard_normal((n, B, 2)) / np.sqrt(w)[..., None]
    skip = rng.random((n, B)) < 0.1
    w[skip] = 0.0
    y[rng.random((n, B)) < 0.02] = np.nan  # a NaN measurement is skipped as well
    x0 = rng.standard_normal((B, p)) * 0.1
    P0 = np.broadcast_to(np.eye(p), (B, p, p)).copy()
    return A, y, w, x0, P0


def test_rls_step_is_the_literal_equations():
    rng = np.random.default_rng(1)
    for p in (2, 4):
        B = 6
        L = rng.standard_normal((B, p, p))
        P = L @ np.swapaxes(L, 1, 2) + np.eye(p)
        x = rng.standard_normal((B, p))
        A = rng.standard_normal((B, 2, p))
        y = rng.standard_normal((B, 2))
        w = rng.uniform(0.1, 10.0, B)
        lam = 0.97
        xs, Ps = rls_step(x, P, A, y, w, lam)
        for b in range(B):
            S = A[b] @ P[b] @ A[b].T + (lam / w[b]) * np.eye(2)
            K = P[b] @ A[b].T @ np.linalg.inv(S)
            xe = x[b] + K @ (y[b] - A[b] @ x[b])
            Pe = (P[b] - K @ A[b] @ P[b]) / lam
            Pe = (Pe + Pe.T) / 2
            np.testing.assert_allclose(xs[b], xe, rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(Ps[b], Pe, rtol=1e-12, atol=1e-13)
            assert np.array_equal(Ps[b], Ps[b].T)


@pytest.mark.parametrize("p", [2, 4])
@pytest.mark.parametrize("lam", [1.0, 0.995])
def test_recursive_equals_batch(p, lam):
    rng = np.random.default_rng(10 * p + int(lam * 1000))
    A, y, w, x0, P0 = _random_problem(rng, 3000, 5, p)
    x, P, hist = rls_run(A, y, w, x0, P0, lam, history_stride=7)
    xb, Pb = batch_wls(A, y, w, x0, P0, lam)
    np.testing.assert_allclose(x, xb, rtol=0, atol=1e-10 * np.abs(xb).max())
    np.testing.assert_allclose(P, Pb, rtol=1e-7, atol=1e-12 * np.abs(Pb).max())
    # the history ends with the final state, and its rows are the states after those samples
    np.testing.assert_array_equal(hist.x[-1], x)
    assert hist.index[-1] == len(A) - 1 and np.all(np.diff(hist.index) > 0)
    k = hist.index[3]
    xk, _, _ = rls_run(A[: k + 1], y[: k + 1], w[: k + 1], x0, P0, lam, history_stride=None)
    np.testing.assert_array_equal(hist.x[3], xk)


def test_calibration_rls_equals_batch_on_a_simulated_log():
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    sim = osp.simulate(design, truth_layout=truth, duration_s=20.0, seed=3)
    # the layout's weights as given (no noise measured, nothing left out): the plain recursion
    res = osp.calibrate_report(sim.log, design, (sim.t, sim.quat), robust=False, estimate_noise=False)
    w = reading_weights(sim.log, design)
    A, y, w, x0, P0 = reference_regression(sim.log, design, sim.t, sim.quat, w)
    xb, Pb = batch_wls(A, y, w, x0, P0)
    np.testing.assert_allclose(res.misalignment_deg, np.degrees(np.arctan2(xb[:, 0], xb[:, 1])), rtol=0, atol=1e-10)


def test_installation_model_and_its_derivatives():
    rng = np.random.default_rng(2)
    th = rng.uniform(-0.2, 0.2, 7)
    k = rng.uniform(0.9, 1.1, (7, 2))
    lay = osp.Layout.from_positions(rng.standard_normal((7, 3)) * 80, misalignment_deg=np.degrees(th), scale=k)
    E = installation_matrix(th, k)
    np.testing.assert_allclose(E, lay.installation_matrix(), atol=1e-15)
    # derivatives vs central differences
    J = installation_jacobian(th, k)
    h = 1e-6
    for j in range(3):
        d = np.zeros((7, 3))
        d[:, j] = h
        fd = (installation_matrix(th + d[:, 0], k + d[:, 1:]) - installation_matrix(th - d[:, 0], k - d[:, 1:])) / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, atol=1e-9)
    # eq. 20: M'(theta) m = A(m) [sin, cos]; the full regressor reproduces E m
    m = rng.standard_normal((7, 2))
    Mm = np.einsum("iab,ib->ia", installation_matrix(th, np.ones((7, 2))), m)
    np.testing.assert_allclose(np.einsum("iab,ib->ia", paper_regressor(m), np.stack([np.sin(th), np.cos(th)], -1)),
                               Mm, atol=1e-14)
    np.testing.assert_allclose(np.einsum("iap,ip->ia", full_regressor(m), E.reshape(7, 4)),
                               np.einsum("iab,ib->ia", E, m), atol=1e-14)
    # decomposition: exact for the model, delta = 0; its Jacobian vs differences on a general E
    vals, _ = decompose_installation(E.reshape(7, 4))
    np.testing.assert_allclose(vals[:, 0], th, atol=1e-14)
    np.testing.assert_allclose(vals[:, 1:3], k, atol=1e-14)
    np.testing.assert_allclose(vals[:, 3], 0.0, atol=1e-14)
    e = E.reshape(7, 4) + 0.01 * rng.standard_normal((7, 4))
    _, jac = decompose_installation(e)
    for j in range(4):
        d = np.zeros(4)
        d[j] = h
        fd = (decompose_installation(e + d)[0] - decompose_installation(e - d)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-8)


def test_reference_increments_exact_offset_free_and_interpolated():
    design = osp.Layout.octant()
    sim = osp.simulate(design, duration_s=4.0, seed=4, motion_kind="smooth")
    phi, ok = reference_increments(sim.log, sim.t, sim.quat)
    assert not ok[0] and ok[1:].all()  # the start of the first interval is not in the reference
    np.testing.assert_allclose(phi[1:], sim.phi_c[1:], atol=1e-12)
    # with the identity at t = 0 in the reference the first row is known too
    t0 = np.r_[0.0, sim.t]
    q0 = np.vstack([[1, 0, 0, 0], sim.quat])
    phi, ok = reference_increments(sim.log, t0, q0)
    assert ok.all()
    np.testing.assert_allclose(phi, sim.phi_c, atol=1e-12)
    # a constant offset of the reference's shell frame cancels
    q_off = quat_from_rotvec(np.array([0.3, -1.0, 0.5]))
    phi_off, _ = reference_increments(sim.log, t0, quat_multiply(q0, q_off))
    np.testing.assert_allclose(phi_off, sim.phi_c, atol=1e-12)
    # a reference at every other log time: two interpolated increments compose to its step exactly
    tr, qr = t0[::2], q0[::2]
    phi_i, ok = reference_increments(sim.log.slice(0, 2 * ((len(sim.t) - 1) // 2)), tr, qr)
    for k in range(1, len(tr) - 1):
        two = quat_multiply(quat_from_rotvec(phi_i[2 * k - 1]), quat_from_rotvec(phi_i[2 * k - 2]))
        ref_step = quat_multiply(qr[k], quat_conjugate(qr[k - 1]))
        np.testing.assert_allclose(quat_as_rotvec(quat_multiply(two, quat_conjugate(ref_step))), 0.0, atol=1e-12)
    np.testing.assert_allclose(slerp(tr, qr, tr), osp.geometry.rotation.quat_canonical(qr), atol=1e-14)


def test_reference_must_cover_the_log():
    sim = osp.simulate(osp.Layout.octant(), duration_s=2.0, seed=5)
    with pytest.raises(osp.InputError, match=r"ref\.csv: field t: the reference covers"):
        reference_increments(sim.log, sim.t[:-10], sim.quat[:-10], source="ref.csv")
    with pytest.raises(osp.InputError, match="covers"):
        osp.calibrate(sim.log, osp.Layout.octant(), reference=(sim.t[5:], sim.quat[5:]))


def test_settle_time_definition():
    t = np.arange(1, 11) * 1.0
    v = np.array([[5, 3, 1.2, 0.92, 1.08, 1.0, 1.05, 1.0, 1.0, 1.0],
                  [1, 1, 1, 1, 1, 1, 1, 1, 1, 1.3]], float).T
    out = settle_time(t, v, final=np.array([1.0, 1.3]), band=np.array([0.1, 0.1]), t_start=0.0)
    # sensor 0: last sample outside +-0.1 is index 2 (1.2); it stays inside from index 3 (t = 4)
    # sensor 1: only the last value is within the band of the final value
    np.testing.assert_array_equal(out, [4.0, 10.0])


def test_surface_quality_weights():
    lay = osp.Layout.octant()
    sim = osp.simulate(lay, duration_s=0.2, seed=6)
    n = len(sim.t)
    squal = np.full((n, 8), np.nan)
    squal[:, 1] = 64.0  # at or above SQUAL_FULL: full weight
    squal[:, 2] = 8.0  # a quarter of SQUAL_FULL: a quarter of the weight
    squal[:, 3] = 2.0  # below SQUAL_MIN: not used
    log = osp.Log(sim.t, sim.log.counts, squal, lay.names)
    w = reading_weights(log, lay)
    w0 = 1.0 / 0.0009**2
    np.testing.assert_allclose(w[:, [0, 1]], w0)
    np.testing.assert_allclose(w[:, 2], w0 / 4)
    np.testing.assert_array_equal(w[:, 3], 0.0)


@pytest.mark.parametrize("lam", [1.0, 0.99])
def test_c_rls_equals_numpy_rls(lam):
    # The calibration's recursion runs on the C core (the firmware's osp_rls_run) by default;
    # the NumPy loop is the reference.  Same skipped samples, same forgetting, same history.
    from optosphere.estimation import _engine_c as core

    if not core.available():
        pytest.fail("the C extension optosphere._core is not built")
    rng = np.random.default_rng(int(lam * 100))
    A, y, w, x0, P0 = _random_problem(rng, 2000, 4, 2)
    ref = rls_run(A, y, w, x0, P0, lam, history_stride=9, backend="numpy")
    got = rls_run(A, y, w, x0, P0, lam, history_stride=9, backend="c")
    assert (w == 0).any() or np.isnan(A).any()  # the problem has samples to skip
    for r, g in [(ref[0], got[0]), (ref[2].x, got[2].x)]:
        np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-12 * np.abs(r).max())
    # P shrinks from P0 = I by subtraction: its rounding is relative to P0, not to P.
    for r, g in [(ref[1], got[1]), (ref[2].P, got[2].P)]:
        np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-15 * np.abs(P0).max())
    np.testing.assert_array_equal(ref[2].index, got[2].index)
