"""Kinematics identities of Sect. 2: Property 1 of J and C, eq. (2), quaternion <-> Euler."""

import numpy as np
import pytest

from tiltquad import frames

INERTIA = np.array([0.04463, 0.04463, 0.08844])
rng = np.random.default_rng(7)
STATES = [
    (rng.uniform([-1.2, -1.2, -3], [1.2, 1.2, 3]), rng.normal(0, 1.5, 3)) for _ in range(50)
]


@pytest.mark.parametrize("eta, eta_dot", STATES[:20])
def test_inertia_matrix_symmetric_positive_definite(eta, eta_dot):
    jm = frames.inertia_matrix(eta, INERTIA)
    np.testing.assert_allclose(jm, jm.T, atol=1e-15)
    assert np.linalg.eigvalsh(jm).min() > 0


@pytest.mark.parametrize("eta, eta_dot", STATES)
def test_jdot_minus_2c_is_skew_symmetric(eta, eta_dot):
    # J_dot by central finite differences along eta(t) = eta + t eta_dot (Property 1).
    h = 1e-6
    jdot = (frames.inertia_matrix(eta + h * eta_dot, INERTIA)
            - frames.inertia_matrix(eta - h * eta_dot, INERTIA)) / (2 * h)
    n = jdot - 2 * frames.coriolis(eta, eta_dot, INERTIA)
    np.testing.assert_allclose(n + n.T, 0, atol=1e-8)
    np.testing.assert_allclose(frames.inertia_matrix_dot(eta, eta_dot, INERTIA), jdot, atol=1e-8)


@pytest.mark.parametrize("eta, eta_dot", STATES[:20])
def test_coriolis_vector_matches_lagrangian(eta, eta_dot):
    # C eta_dot = J_dot eta_dot - 1/2 d/d eta (eta_dot^T J eta_dot) (Euler-Lagrange).
    h = 1e-6
    jdot = (frames.inertia_matrix(eta + h * eta_dot, INERTIA)
            - frames.inertia_matrix(eta - h * eta_dot, INERTIA)) / (2 * h)
    grad = np.array([
        (eta_dot @ frames.inertia_matrix(eta + h * e, INERTIA) @ eta_dot
         - eta_dot @ frames.inertia_matrix(eta - h * e, INERTIA) @ eta_dot) / (2 * h)
        for e in np.eye(3)
    ])
    expected = jdot @ eta_dot - 0.5 * grad
    np.testing.assert_allclose(frames.coriolis(eta, eta_dot, INERTIA) @ eta_dot, expected,
                               atol=1e-8)


def test_batch_matches_single():
    eta = np.array([s[0] for s in STATES])
    eta_dot = np.array([s[1] for s in STATES])
    inertia = INERTIA + rng.uniform(-0.01, 0.01, (len(STATES), 3))
    jb, cb = frames.inertia_and_coriolis_batch(eta, eta_dot, inertia)
    for k in range(len(STATES)):
        j, c = frames.inertia_and_coriolis(eta[k], eta_dot[k], inertia[k])
        np.testing.assert_allclose(jb[k], j, rtol=1e-14, atol=1e-16)
        np.testing.assert_allclose(cb[k], c, rtol=1e-14, atol=1e-16)


@pytest.mark.parametrize("eta, eta_dot", STATES[:20])
def test_body_rates_match_rotation_derivative(eta, eta_dot):
    # omega_b = R1 eta_dot against the skew matrix R^T R_dot of R = R_E2B^T (body to world).
    h = 1e-6
    r = frames.rot_e2b(eta).T
    r_dot = (frames.rot_e2b(eta + h * eta_dot).T - frames.rot_e2b(eta - h * eta_dot).T) / (2 * h)
    w = r.T @ r_dot
    omega = np.array([w[2, 1], w[0, 2], w[1, 0]])
    np.testing.assert_allclose(frames.r1(eta) @ eta_dot, omega, atol=1e-8)
    np.testing.assert_allclose(frames.r1_inv(eta) @ frames.r1(eta), np.eye(3), atol=1e-12)


@pytest.mark.parametrize("eta, eta_dot", STATES[:20])
def test_quaternion_euler_round_trip(eta, eta_dot):
    q = frames.euler_to_quat(eta)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-15)
    np.testing.assert_allclose(frames.quat_to_euler(q), eta, atol=1e-12)
    # R_E2B is the transpose of the quaternion's body-to-world matrix.
    np.testing.assert_allclose(frames.quat_to_rot(q), frames.rot_e2b(eta).T, atol=1e-14)


def test_rotation_orthonormal_and_zyx_order():
    eta = np.array([0.3, -0.4, 1.1])
    r = frames.rot_e2b(eta)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-15)

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    np.testing.assert_allclose(r.T, rz(eta[2]) @ ry(eta[1]) @ rx(eta[0]), atol=1e-15)
