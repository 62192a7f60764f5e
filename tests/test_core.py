"""The compiled C core against the NumPy reference (the oracle), and its Python API.

Tolerance: 1e-12 (quaternion components, rad for increments and Euler angles, relative for
covariances). The two implementations differ only in rounding (summation order, an LDL^T
versus an LU inverse, per-step versus final renormalisation), which over the 4000-sample
runs here accumulates to ~1e-14; any modelling difference (a sign, the order of the
quaternion product, a missed calibration term) shows up at >= 1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import optosphere as osp
from optosphere.estimation import _engine_c as core
from optosphere.estimation.track import FLAG_UNSOLVED
from optosphere.simulation.simulator import readings_counts, rounded_noise_mm

TOL = 1e-12


# Without the build these skip, and tests/test_c_core.py::test_extension_is_built fails.
pytestmark = pytest.mark.skipif(not core.available(), reason="optosphere._core not built (see test_extension_is_built)")


# ---------------------------------------------------------------------- shared test vectors


def _calibrated() -> osp.Layout:
    return osp.Layout.octant().with_errors(
        misalignment_deg=np.linspace(3.1, 3.8, 8),
        scale=np.c_[np.linspace(0.97, 1.03, 8), np.linspace(1.02, 0.98, 8)],
    )


def _irregular() -> osp.Layout:
    """Six sensors at random places on a 70 mm sphere, unequal resolution and noise."""
    rng = np.random.default_rng(7)
    r = rng.standard_normal((6, 3))
    r *= 70.0 / np.linalg.norm(r, axis=1, keepdims=True)
    lay = osp.Layout.from_positions(r, cpi=8000.0, noise_mm=rng.uniform(0.0005, 0.002, 6))
    return lay.with_errors(misalignment_deg=rng.uniform(-5, 5, 6), scale=rng.uniform(0.95, 1.05, (6, 2)))


LAYOUTS = {"octant": osp.Layout.octant, "calibrated": _calibrated, "irregular": _irregular}


def _log(layout: osp.Layout, seed: int, n: int = 4000, drop: float = 0.25, rounding: bool = False) -> osp.Log:
    """A simulated run with missing readings, unsolvable rows and a dead-sensor stretch."""
    sim = osp.simulate(layout, duration_s=n * 0.02, seed=seed, rounding=rounding)
    c = sim.log.counts.copy()
    rng = np.random.default_rng(seed + 100)
    c[rng.random(c.shape[:2]) < drop] = np.nan  # scattered missing readings
    c[0, 1:] = np.nan  # first row: one sensor only -> unsolved
    c[10] = np.nan  # no sensor at all
    c[200:400, 2] = np.nan  # one sensor dead for a while (the gain memo's case)
    rows = rng.choice(np.arange(11, n), 60, replace=False)
    c[rows[:30], :-2] = np.nan  # two sensors only: solvable on the octant and irregular layouts
    c[rows[30:], 1:] = np.nan  # one sensor only: never solvable
    return osp.Log(sim.log.t, c, names=layout.names)


def _compare(a: osp.Track, b: osp.Track) -> None:
    np.testing.assert_array_equal(a.flags, b.flags)
    np.testing.assert_array_equal(a.n_used, b.n_used)
    np.testing.assert_array_equal(a.t, b.t)
    for name in ("quat", "phi_c", "euler_deg", "cov_c", "sigma_euler_deg"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is None:
            continue
        assert x.shape == y.shape and x.dtype == y.dtype == np.float64, name
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
        np.testing.assert_array_equal(np.isinf(x), np.isinf(y), err_msg=name)
        ok = np.isfinite(x)
        d = np.abs(x[ok] - y[ok])
        if name == "euler_deg":  # compare as angles: 180 and -180 + 1e-13 are neighbours
            d = np.abs((x[ok] - y[ok] + 180.0) % 360.0 - 180.0)
            limit = math.degrees(TOL)
        elif name == "cov_c":
            limit = TOL * np.abs(x).max()
        elif name == "sigma_euler_deg":
            limit = TOL * np.abs(x[ok]).max()
        else:
            limit = TOL
        assert d.max(initial=0.0) <= limit, f"{name}: max difference {d.max():.3g} > {limit:.3g}"


@pytest.mark.parametrize("name", sorted(LAYOUTS))
@pytest.mark.parametrize("uncertainty", [True, False])
def test_c_matches_numpy_reference(name, uncertainty):
    layout = LAYOUTS[name]()
    log = _log(layout, seed=len(name))
    ref = osp.estimate(log, layout, uncertainty=uncertainty, backend="numpy")
    got = osp.estimate(log, layout, uncertainty=uncertainty, backend="c")
    # The vectors must exercise what they claim to.
    unsolved = (ref.flags & FLAG_UNSOLVED) != 0
    assert unsolved[0] and unsolved[10] and 32 <= unsolved.sum() < 300
    assert (ref.n_used < layout.n_sensors).mean() > 0.5
    _compare(ref, got)


def test_c_matches_numpy_on_whole_counts_and_big_rotations():
    """Rounded counts, and a spin that wraps psi_z/psi_x through +-180 deg many times."""
    built = _calibrated()
    log = _log(built, seed=3, n=3000, drop=0.1, rounding=True)
    # Whole counts carry rounding noise too: tell the estimator (and its monitor) so.
    layout = built.with_errors(noise_mm=rounded_noise_mm(built.noise_mm, built.counts_per_mm))
    _compare(osp.estimate(log, layout, backend="numpy"), osp.estimate(log, layout, backend="c"))
    sim = osp.simulate(layout, duration_s=60.0, seed=4, motion_kind="spin", rate_dps=200.0)
    ref, got = osp.estimate(sim.log, layout, backend="numpy"), osp.estimate(sim.log, layout, backend="c")
    assert np.ptp(ref.euler_deg[:, 0]) > 300 or np.ptp(ref.euler_deg[:, 2]) > 300
    _compare(ref, got)


def test_c_matches_numpy_at_gimbal_lock():
    """psi_y = 90 deg exactly: the lock branch of the Euler angles and infinite 1-sigma."""
    layout = osp.Layout.octant()
    phi = np.zeros((90, 3))
    phi[:, 1] = math.radians(1.0)  # 1 deg per sample about y, 90 samples
    counts = readings_counts(layout, phi)
    log = osp.Log(np.arange(1, 91) * 0.02, counts)
    ref, got = osp.estimate(log, layout, backend="numpy"), osp.estimate(log, layout, backend="c")
    assert ref.euler_deg[-1, 1] == pytest.approx(90.0, abs=1e-5)
    _compare(ref, got)


def test_default_backend_is_c(monkeypatch):
    layout = osp.Layout.octant()
    log = osp.simulate(layout, duration_s=1.0, seed=1).log
    calls = []
    real = core.Estimator.batch
    monkeypatch.setattr(core.Estimator, "batch", lambda *a, **k: calls.append(1) or real(*a, **k))
    osp.estimate(log, layout)
    assert calls == [1]
    with pytest.raises(ValueError, match="backend"):
        osp.estimate(log, layout, backend="fortran")


def test_layouts_beyond_the_c_limit_fall_back_to_numpy():
    rng = np.random.default_rng(2)
    r = rng.standard_normal((40, 3))
    layout = osp.Layout.from_positions(100 * r / np.linalg.norm(r, axis=1, keepdims=True))
    log = osp.simulate(layout, duration_s=0.4, seed=2).log
    assert not core.supports(layout)
    _compare(osp.estimate(log, layout, backend="numpy"), osp.estimate(log, layout))
    with pytest.raises(ValueError, match="at most 32"):
        osp.estimate(log, layout, backend="c")


# ---------------------------------------------------------------------- streaming API


def _stream(est: osp.Estimator, counts: np.ndarray):
    q, e, p, cov, sig, used, flags = [], [], [], [], [], [], []
    for row in counts:
        q.append(est.update(row))
        assert est.quat == q[-1] or np.isnan(q[-1][0])
        e.append(est.euler_deg)
        p.append(est.phi_c)
        cov.append(est.cov_c)
        sig.append(est.sigma_euler_deg)
        used.append(est.n_used)
        flags.append(est.flags)
    return (np.array(q), np.array(e), np.array(p), np.array(cov).reshape(-1, 3, 3), np.array(sig),
            np.array(used), np.array(flags))


def test_batch_and_streaming_are_identical():
    layout = _calibrated()
    counts = _log(layout, seed=11, n=1500).counts
    tr = osp.Estimator(layout).batch(counts)
    streamed = _stream(osp.Estimator(layout), counts)
    for name, s in zip(("quat", "euler_deg", "phi_c", "cov_c", "sigma_euler_deg", "n_used", "flags"), streamed):
        x = getattr(tr, name)
        # Bit for bit: both run the same C function per sample (NaN == NaN here).
        np.testing.assert_array_equal(x, s, err_msg=name)
    # Batches continue the state: two halves are one whole; t defaults to sample numbers.
    est = osp.Estimator(layout)
    a, b = est.batch(counts[:700]), est.batch(counts[700:])
    np.testing.assert_array_equal(np.concatenate([a.quat, b.quat]), tr.quat)
    np.testing.assert_array_equal(np.concatenate([a.cov_c, b.cov_c]), tr.cov_c)
    np.testing.assert_array_equal(b.t, np.arange(701, 1501))
    assert est.n_samples == 1500
    assert est.quat == tuple(tr.quat[-1]) or np.isnan(tr.quat[-1, 0])


def test_update_accepts_any_array_like_and_missing_readings():
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=0.2, seed=5, rounding=True)
    rows = sim.log.counts
    e1, e2, e3 = osp.Estimator(layout), osp.Estimator(layout), osp.Estimator(layout)
    for row in rows:
        a = e1.update(row)
        b = e2.update(row.astype(np.int32))  # integer counts, as sensors give them
        c = e3.update(row.tolist())
        assert a == b == c
    assert a == pytest.approx(tuple(sim.quat[-1]), abs=1e-4)
    row = np.zeros((8, 2))
    row[1:] = np.nan  # a single reading cannot be solved: flagged, NaN, not an exception
    q = e1.update(row)
    assert all(math.isnan(v) for v in q) and e1.flags == FLAG_UNSOLVED and e1.n_used == 1
    assert e1.update(np.zeros((8, 2))) == a  # and the chain carries on unturned
    view = np.zeros((8, 4))[:, ::2]  # non-contiguous views are converted, not misread
    view[0, 0] = 100.0
    assert e2.update(view) == e3.update(np.ascontiguousarray(view))
    for bad in (np.zeros((7, 2)), np.zeros(16), np.zeros((8, 3)), "counts"):
        with pytest.raises((ValueError, TypeError)):
            e1.update(bad)


def test_estimator_reset_and_properties():
    layout = osp.Layout.octant(noise_mm=0.001)
    est = osp.Estimator(layout)
    assert est.n_sensors == 8 and est.uncertainty and est.layout is layout
    q0 = osp.geometry.rotation.quat_from_euler_zyx_deg([10.0, 20.0, 30.0])
    est.reset(q0)
    assert est.quat == pytest.approx(tuple(q0), abs=1e-15)
    est.update(np.zeros((8, 2)))
    assert est.euler_deg == pytest.approx((10.0, 20.0, 30.0), abs=1e-12)
    P = layout.information()
    cov = np.array(est.cov_c).reshape(3, 3)
    np.testing.assert_allclose(cov @ P, np.eye(3), atol=1e-12)  # one sample: P = I^-1
    est.reset()
    assert est.quat == (1.0, 0.0, 0.0, 0.0) and est.n_samples == 0 and est.cov_c == (0.0,) * 9
    assert osp.Estimator(layout, uncertainty=False).cov_c is None
    tr = osp.Estimator(layout, uncertainty=False).batch(np.zeros((3, 8, 2)), euler=False)
    assert tr.cov_c is None and tr.sigma_euler_deg is None and np.isnan(tr.euler_deg).all()
    with pytest.raises(ValueError, match=r"shape \(n, 8, 2\)"):
        est.batch(np.zeros((3, 8)))


# ---------------------------------------------------------------------- recursive least squares


def _rls_numpy(x, P, A, y, w, lam):
    """The header's equations, literally (the calibration's reference)."""
    x, P, hist = x.copy(), P.copy(), []
    for a, yy, ww in zip(A, y, w):
        if ww > 0:
            S = a @ P @ a.T + lam / ww * np.eye(2)
            K = P @ a.T @ np.linalg.inv(S)
            x = x + K @ (yy - a @ x)
            P = (P - K @ a @ P) / lam
        else:
            P = P / lam
        P = 0.5 * (P + P.T)
        hist.append(x)
    return x, P, np.array(hist)


@pytest.mark.parametrize("p,lam", [(1, 1.0), (2, 0.999), (5, 1.0), (8, 0.98)])
def test_rls_matches_numpy_equations(p, lam):
    rng = np.random.default_rng(p)
    n = 500
    A = rng.standard_normal((n, 2, p))
    x_true = rng.standard_normal(p)
    y = A @ x_true + 0.01 * rng.standard_normal((n, 2))
    w = rng.uniform(0.5, 2.0, n)
    w[::13] = 0.0  # rows without information
    x0, P0 = np.zeros(p), 100.0 * np.eye(p)
    A_in, y_in = A.copy(), y.copy()
    x, P, hist = osp.rls_update_batch(x0, P0, A, y, w, lam, history=True)
    xr, Pr, hr = _rls_numpy(x0, P0, A, y, w, lam)
    np.testing.assert_allclose(x, xr, rtol=0, atol=TOL)
    np.testing.assert_allclose(hist, hr, rtol=0, atol=TOL)
    np.testing.assert_allclose(P, Pr, rtol=0, atol=TOL * np.abs(Pr).max())
    np.testing.assert_allclose(x, x_true, atol=0.01)  # and it does identify the parameters
    assert np.array_equal(x0, np.zeros(p)) and np.array_equal(P0, 100 * np.eye(p))  # inputs untouched
    assert np.array_equal(A, A_in) and np.array_equal(y, y_in)
    x2, P2 = osp.rls_update_batch(x0, P0, A, y, w, lam)
    np.testing.assert_array_equal(x2, x)


def test_rls_errors_name_the_row():
    A = np.tile(np.eye(2), (3, 1, 1))
    y = np.ones((3, 2))
    y[2, 1] = np.nan
    with pytest.raises(ValueError, match="row 2"):
        osp.rls_update_batch(np.zeros(2), np.eye(2), A, y, 1.0)
    with pytest.raises(ValueError, match="row 0"):
        osp.rls_update_batch(np.zeros(2), np.eye(2), A, np.ones((3, 2)), 1.0, lam=0.0)
    with pytest.raises(ValueError, match="row 0"):
        osp.rls_update_batch(np.zeros(2), -np.eye(2) * 5, A, np.ones((3, 2)), 1.0)
    with pytest.raises(ValueError, match="1 to 8"):
        osp.rls_update_batch(np.zeros(9), np.eye(9), np.zeros((1, 2, 9)), np.zeros((1, 2)), 1.0)
    with pytest.raises(ValueError, match="shape"):
        osp.rls_update_batch(np.zeros(2), np.eye(2), np.zeros((3, 2, 3)), np.zeros((3, 2)), 1.0)
    x, P = osp.rls_update_batch(np.zeros(2), np.eye(2), np.zeros((0, 2, 2)), np.zeros((0, 2)), 1.0)
    assert np.array_equal(x, [0, 0]) and np.array_equal(P, np.eye(2))
