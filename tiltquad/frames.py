"""Frames and rigid-body kinematics of the paper's model (Sect. 2).

Implements eq. (1) R_E2B, eq. (2) R1 and its inverse, the inertia matrix J(eta) = R1^T I_v R1
of eq. (3) and its Coriolis matrix C(eta, eta_dot) in Christoffel form (Open point 1 of
docs/equations.md: the paper's Appendix A matrix gives the right vector C eta_dot but breaks
Property 1; the Christoffel form used here makes J_dot - 2C skew-symmetric). Also the
quaternion <-> ZYX Euler conversions at the MuJoCo boundary (quaternions w, x, y, z).

Euler angles eta = [phi, theta, psi] are ZYX: the body-to-world rotation is
Rz(psi) Ry(theta) Rx(phi) = R_E2B^T. J and C do not depend on psi (the dynamics are yaw
invariant). Everything here is plain numpy on shape-(3,) vectors; no MuJoCo code.
"""

from __future__ import annotations

import math

import numpy as np


def rot_e2b(eta: np.ndarray) -> np.ndarray:
    """World-to-body rotation R_E2B(eta), eq. (1). eta: (3,) rad -> (3, 3); v_b = R_E2B v_w."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    sp, cp = math.sin(eta[2]), math.cos(eta[2])
    return np.array(
        [
            [ct * cp, ct * sp, -st],
            [-cf * sp + sf * st * cp, cf * cp + sf * st * sp, sf * ct],
            [sf * sp + cf * st * cp, -sf * cp + cf * st * sp, cf * ct],
        ]
    )


def r1(eta: np.ndarray) -> np.ndarray:
    """Euler-rate to body-rate map R1(eta), eq. (2): omega_b = R1 eta_dot. (3,) rad -> (3, 3)."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def r1_inv(eta: np.ndarray) -> np.ndarray:
    """Inverse of R1(eta), eq. (2): eta_dot = R1^-1 omega_b. Singular at |theta| = pi/2."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    tt, ct = math.tan(eta[1]), math.cos(eta[1])
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def _r1_partials(eta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R1 and its partial derivatives with respect to phi and theta (R1 is independent of psi)."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    r = np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])
    d_phi = np.array([[0.0, 0.0, 0.0], [0.0, -sf, cf * ct], [0.0, -cf, -sf * ct]])
    d_theta = np.array([[0.0, 0.0, -ct], [0.0, 0.0, -sf * st], [0.0, 0.0, -cf * st]])
    return r, d_phi, d_theta


def inertia_matrix(eta: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """J(eta) = R1^T diag(inertia) R1 of eq. (3). inertia: (3,) kg m^2 -> (3, 3) kg m^2."""
    r = r1(eta)
    return r.T @ (inertia[:, None] * r)


def inertia_and_coriolis(
    eta: np.ndarray, eta_dot: np.ndarray, inertia: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """J(eta) and the Christoffel Coriolis matrix C(eta, eta_dot), each (3, 3).

    C_ij = sum_k Gamma_ijk eta_dot_k with Gamma_ijk = (dJ_ij/d eta_k + dJ_ik/d eta_j
    - dJ_jk/d eta_i) / 2, so that C eta_dot is the Coriolis/centrifugal vector of eq. (3) and
    J_dot - 2C is skew-symmetric (Property 1). The inertia is frozen (Open point 9): J_dot is
    the derivative through eta only.
    """
    r, r_phi, r_theta = _r1_partials(eta)
    ir = inertia[:, None] * r
    jm = r.T @ ir
    a_phi = r_phi.T @ ir
    a_theta = r_theta.T @ ir
    dj = (a_phi + a_phi.T, a_theta + a_theta.T)  # dJ/dphi, dJ/dtheta; dJ/dpsi = 0
    # J_dot = sum_k dJ/d eta_k eta_dot_k
    jdot = dj[0] * eta_dot[0] + dj[1] * eta_dot[1]
    # Second term: sum_k dJ_ik/d eta_j eta_dot_k = (dJ/d eta_j @ eta_dot)_i -> column j.
    # Third term: sum_k dJ_jk/d eta_i eta_dot_k = (dJ/d eta_i @ eta_dot)_j -> row i.
    g0 = dj[0] @ eta_dot
    g1 = dj[1] @ eta_dot
    second = np.zeros((3, 3))
    second[:, 0] = g0
    second[:, 1] = g1
    third = np.zeros((3, 3))
    third[0, :] = g0
    third[1, :] = g1
    return jm, 0.5 * (jdot + second - third)


def inertia_and_coriolis_batch(
    eta: np.ndarray, eta_dot: np.ndarray, inertia: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """`inertia_and_coriolis` for N states at once: eta, eta_dot, inertia of shape (N, 3) ->
    J, C of shape (N, 3, 3). Used to evaluate whole flights after the fact."""
    n = eta.shape[0]
    sf, cf = np.sin(eta[:, 0]), np.cos(eta[:, 0])
    st, ct = np.sin(eta[:, 1]), np.cos(eta[:, 1])
    r = np.zeros((n, 3, 3))
    r[:, 0, 0] = 1.0
    r[:, 0, 2] = -st
    r[:, 1, 1], r[:, 1, 2] = cf, sf * ct
    r[:, 2, 1], r[:, 2, 2] = -sf, cf * ct
    r_phi = np.zeros((n, 3, 3))
    r_phi[:, 1, 1], r_phi[:, 1, 2] = -sf, cf * ct
    r_phi[:, 2, 1], r_phi[:, 2, 2] = -cf, -sf * ct
    r_theta = np.zeros((n, 3, 3))
    r_theta[:, 0, 2], r_theta[:, 1, 2], r_theta[:, 2, 2] = -ct, -sf * st, -cf * st
    ir = inertia[:, :, None] * r
    jm = np.einsum("nki,nkj->nij", r, ir)
    a_phi = np.einsum("nki,nkj->nij", r_phi, ir)
    a_theta = np.einsum("nki,nkj->nij", r_theta, ir)
    dj_phi = a_phi + a_phi.transpose(0, 2, 1)
    dj_theta = a_theta + a_theta.transpose(0, 2, 1)
    jdot = dj_phi * eta_dot[:, 0, None, None] + dj_theta * eta_dot[:, 1, None, None]
    g0 = np.einsum("nij,nj->ni", dj_phi, eta_dot)
    g1 = np.einsum("nij,nj->ni", dj_theta, eta_dot)
    second = np.zeros((n, 3, 3))
    second[:, :, 0], second[:, :, 1] = g0, g1
    third = np.zeros((n, 3, 3))
    third[:, 0, :], third[:, 1, :] = g0, g1
    return jm, 0.5 * (jdot + second - third)


def coriolis(eta: np.ndarray, eta_dot: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """The Christoffel Coriolis matrix C(eta, eta_dot), shape (3, 3); see `inertia_and_coriolis`."""
    return inertia_and_coriolis(eta, eta_dot, inertia)[1]


def inertia_matrix_dot(eta: np.ndarray, eta_dot: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """dJ/dt through eta (frozen inertia, Open point 9), shape (3, 3)."""
    c = inertia_and_coriolis(eta, eta_dot, inertia)[1]
    # Property 1 in Christoffel form: J_dot - 2C skew-symmetric <=> J_dot = C + C^T.
    return c + c.T


def quat_to_euler(quat: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion [w, x, y, z] (body to world) -> ZYX Euler angles [phi, theta, psi], rad.

    The quaternion need not be normalised. theta is in [-pi/2, pi/2]; at |theta| = pi/2 roll and
    yaw are not separable (the Euler singularity of eq. 2).
    """
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([phi, theta, psi])


def euler_to_quat(eta: np.ndarray) -> np.ndarray:
    """ZYX Euler angles [phi, theta, psi] (rad) -> unit quaternion [w, x, y, z] of
    Rz(psi) Ry(theta) Rx(phi) (body to world), w >= 0."""
    cf, sf = math.cos(eta[0] / 2), math.sin(eta[0] / 2)
    ct, st = math.cos(eta[1] / 2), math.sin(eta[1] / 2)
    cp, sp = math.cos(eta[2] / 2), math.sin(eta[2] / 2)
    q = np.array(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )
    return q if q[0] >= 0 else -q


def quat_to_rot(quat: np.ndarray) -> np.ndarray:
    """Quaternion [w, x, y, z] -> body-to-world rotation matrix (3, 3)."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
