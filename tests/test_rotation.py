"""Conventions of docs/conventions.md §1 against scipy.spatial.transform, at tight tolerance."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optosphere.geometry.rotation import (
    euler_zyx_jacobian_inv,
    quat_as_euler_zyx_deg,
    quat_as_matrix,
    quat_as_rotvec,
    quat_canonical,
    quat_chain,
    quat_conjugate,
    quat_from_euler_zyx_deg,
    quat_from_matrix,
    quat_from_rotvec,
    quat_multiply,
)

rng = np.random.default_rng(42)


def to_scipy(q):
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def from_scipy(r):
    return quat_canonical(r.as_quat()[..., [3, 0, 1, 2]])


def random_quats(n):
    return from_scipy(Rotation.random(n, random_state=7))


def test_multiply_is_scipy_composition():
    p, q = random_quats(500), random_quats(500)[::-1]
    # Hamilton p ⊗ q applies q first, then p: scipy's r_p * r_q.
    np.testing.assert_allclose(quat_canonical(quat_multiply(p, q)), from_scipy(to_scipy(p) * to_scipy(q)), atol=1e-14)


def test_matrix_maps_shell_coordinates_to_sphere_coordinates():
    q = random_quats(200)
    v_s = rng.standard_normal((200, 3))
    # v_C = q ⊗ v_S ⊗ q*  ==  R v_S
    vq = np.concatenate([np.zeros((200, 1)), v_s], axis=1)
    v_c = quat_multiply(quat_multiply(q, vq), quat_conjugate(q))[:, 1:]
    np.testing.assert_allclose(np.einsum("nij,nj->ni", quat_as_matrix(q), v_s), v_c, atol=1e-14)
    np.testing.assert_allclose(quat_as_matrix(q), to_scipy(q).as_matrix(), atol=1e-14)


def test_matrix_round_trip():
    q = random_quats(1000)
    np.testing.assert_allclose(quat_from_matrix(quat_as_matrix(q)), q, atol=1e-14)


@pytest.mark.parametrize("scale", [1e-12, 1e-6, 1e-3, 1.0, 3.0])
def test_rotvec_matches_scipy_at_all_angles(scale):
    phi = rng.standard_normal((300, 3))
    phi *= scale / np.linalg.norm(phi, axis=1, keepdims=True)
    np.testing.assert_allclose(quat_from_rotvec(phi), from_scipy(Rotation.from_rotvec(phi)), atol=1e-15)
    np.testing.assert_allclose(quat_as_rotvec(quat_from_rotvec(phi)), phi, atol=1e-14 * max(scale, 1e-3))


def test_euler_zyx_matches_scipy_and_ranges():
    q = random_quats(5000)
    e = quat_as_euler_zyx_deg(q)
    ref = to_scipy(q).as_euler("ZYX", degrees=True)
    np.testing.assert_allclose(e, ref, atol=1e-9)
    assert np.all((e[:, [0, 2]] > -180) & (e[:, [0, 2]] <= 180))
    assert np.all(np.abs(e[:, 1]) <= 90)
    np.testing.assert_allclose(quat_from_euler_zyx_deg(e), q, atol=1e-13)
    # R = Rz(psi_z) Ry(psi_y) Rx(psi_x), built from elementary rotations.
    z, y, x = np.radians(e[0])
    Rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    np.testing.assert_allclose(Rz @ Ry @ Rx, quat_as_matrix(q[0]), atol=1e-14)


def test_euler_boundaries():
    # psi_z of exactly 180 is reported as +180 (interval (-180, 180]).
    e = quat_as_euler_zyx_deg(quat_from_euler_zyx_deg([[180.0, 0.0, 0.0], [0.0, 0.0, -180.0]]))
    np.testing.assert_allclose(e, [[180.0, 0.0, 0.0], [0.0, 0.0, 180.0]], atol=1e-12)
    # Gimbal lock: the whole turn about z goes into psi_z, psi_x = 0, like scipy.
    q = quat_from_euler_zyx_deg([[30.0, 90.0, 0.0], [-50.0, -90.0, 0.0]])
    e = quat_as_euler_zyx_deg(q)
    np.testing.assert_allclose(e[:, 1], [90.0, -90.0], atol=1e-6)
    np.testing.assert_allclose(e[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(quat_from_euler_zyx_deg(e), q, atol=1e-7)


def test_chain_equals_sequential_product():
    for n in (1, 2, 63, 64, 65, 1000, 4097):
        p = quat_from_rotvec(rng.standard_normal((n, 3)) * 0.3)
        acc = np.array([1.0, 0, 0, 0])
        seq = np.empty((n, 4))
        for k in range(n):
            acc = quat_multiply(p[k], acc)  # docs/conventions.md §1: q_n = q(phi_n) ⊗ q_(n-1)
            seq[k] = acc
        np.testing.assert_allclose(quat_chain(p), quat_canonical(seq), atol=1e-12)


def test_chain_left_multiplication_is_papers_right_multiplication_in_shell_frame():
    # Paper eq. 13-15: q_n = q_(n-1) ⊗ q(eta_s), eta_s = q_(n-1)* ⊗ eta_c ⊗ q_(n-1).
    phi_c = rng.standard_normal((50, 3)) * 0.2
    q = np.array([1.0, 0, 0, 0])
    for k in range(50):
        v = np.concatenate([[0.0], phi_c[k]])
        phi_s = quat_multiply(quat_multiply(quat_conjugate(q), v), q)[1:]
        q = quat_multiply(q, quat_from_rotvec(phi_s))
    np.testing.assert_allclose(quat_chain(quat_from_rotvec(phi_c))[-1], quat_canonical(q), atol=1e-13)


def test_euler_jacobian_inverse_by_finite_differences():
    e0 = np.array([[20.0, 35.0, -70.0], [-150.0, -60.0, 10.0]])
    q0 = quat_from_euler_zyx_deg(e0)
    Jinv = euler_zyx_jacobian_inv(e0)
    h = 1e-7
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        e1 = quat_as_euler_zyx_deg(quat_multiply(quat_from_rotvec(d), q0))
        np.testing.assert_allclose(np.radians(e1 - e0) / h, Jinv[:, :, k], atol=1e-6)
    assert np.all(np.isinf(euler_zyx_jacobian_inv([[0.0, 90.0, 0.0]])[0, [0, 2], 0]))
