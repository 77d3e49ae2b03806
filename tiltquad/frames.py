"""Frames and rigid-body kinematics of the paper's model (Sect. 2).

Implements eq. (1) R_E2B, eq. (2) R1 and its inverse, the inertia matrix J(eta) = R1^T I_v R1
of eq. (3) and its Coriolis matrix C(eta, eta_dot) in Christoffel form (docs/paper.md, open
point 1: the paper's Appendix A matrix gives the right vector C eta_dot but breaks Property 1;
the Christoffel form used here makes J_dot - 2C skew-symmetric). Also the quaternion <-> ZYX
Euler conversions at the MuJoCo boundary (quaternions w, x, y, z) and the quaternion product.

Euler angles eta = [phi, theta, psi] are ZYX: the body-to-world rotation is
Rz(psi) Ry(theta) Rx(phi) = R_E2B^T. J and C do not depend on psi (the dynamics are yaw
invariant).

Each equation is written once, as a compiled scalar kernel (the ``*_into`` functions and the
vector maps `body_rates_into`, `euler_rates_into`, `body_torque_into`,
`generalised_torque_into`): the controllers, the plants and the flight loop call them from
compiled code, and the numpy functions of this module (`rot_e2b`, `r1`, `quat_to_euler`, ...,
and the ``*_batch`` forms over N states) call the same kernels.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------------------------------------
# Compiled kernels (the only implementation of each equation)


@njit(cache=True)
def rot_e2b_into(eta, r):
    """World-to-body rotation R_E2B(eta) of eq. (1) into r (3, 3); v_b = R_E2B v_w."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    sp, cp = math.sin(eta[2]), math.cos(eta[2])
    r[0, 0], r[0, 1], r[0, 2] = ct * cp, ct * sp, -st
    r[1, 0], r[1, 1], r[1, 2] = -cf * sp + sf * st * cp, cf * cp + sf * st * sp, sf * ct
    r[2, 0], r[2, 1], r[2, 2] = sf * sp + cf * st * cp, -sf * cp + cf * st * sp, cf * ct


@njit(cache=True)
def _r1(eta):
    """The entries of R1(eta) of eq. (2), row-major (9 floats)."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    return 1.0, 0.0, -st, 0.0, cf, sf * ct, 0.0, -sf, cf * ct


@njit(cache=True)
def _r1_inv(eta):
    """The entries of R1(eta)^-1, row-major (9 floats); singular at |theta| = pi/2."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    tt, ct = math.tan(eta[1]), math.cos(eta[1])
    return 1.0, sf * tt, cf * tt, 0.0, cf, -sf, 0.0, sf / ct, cf / ct


@njit(cache=True)
def _matrix_into(e, r):
    r[0, 0], r[0, 1], r[0, 2] = e[0], e[1], e[2]
    r[1, 0], r[1, 1], r[1, 2] = e[3], e[4], e[5]
    r[2, 0], r[2, 1], r[2, 2] = e[6], e[7], e[8]


@njit(cache=True)
def _times_into(e, v, out):
    """out = R v for R's row-major entries e (a tuple of 9) and v (3,)."""
    x, y, z = v[0], v[1], v[2]
    out[0] = e[0] * x + e[1] * y + e[2] * z
    out[1] = e[3] * x + e[4] * y + e[5] * z
    out[2] = e[6] * x + e[7] * y + e[8] * z


@njit(cache=True)
def _transpose_times_into(e, v, out):
    """out = R^T v for R's row-major entries e (a tuple of 9) and v (3,)."""
    x, y, z = v[0], v[1], v[2]
    out[0] = e[0] * x + e[3] * y + e[6] * z
    out[1] = e[1] * x + e[4] * y + e[7] * z
    out[2] = e[2] * x + e[5] * y + e[8] * z


@njit(cache=True)
def r1_into(eta, r):
    """Euler-rate to body-rate map R1(eta) of eq. (2) into r (3, 3): omega_b = R1 eta_dot."""
    _matrix_into(_r1(eta), r)


@njit(cache=True)
def r1_inv_into(eta, r):
    """R1(eta)^-1 of eq. (2) into r (3, 3): eta_dot = R1^-1 omega_b; singular at
    |theta| = pi/2."""
    _matrix_into(_r1_inv(eta), r)


@njit(cache=True)
def body_rates_into(eta, eta_dot, out):
    """omega_b = R1(eta) eta_dot, eq. (2), into out (3,), rad/s (allocates nothing)."""
    _times_into(_r1(eta), eta_dot, out)


@njit(cache=True)
def euler_rates_into(eta, omega_b, out):
    """eta_dot = R1(eta)^-1 omega_b, eq. (2), into out (3,), rad/s (allocates nothing)."""
    _times_into(_r1_inv(eta), omega_b, out)


@njit(cache=True)
def r1_dot_times_into(eta, eta_dot, out):
    """(dR1/dt) eta_dot into out (3,): the time derivative of R1 of eq. (2) along the motion
    eta_dot, applied to eta_dot (the term omega_b_dot = R1 eta_ddot + R1_dot eta_dot needs)."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    dphi, dtheta, dpsi = eta_dot[0], eta_dot[1], eta_dot[2]
    out[0] = -ct * dtheta * dpsi
    out[1] = -sf * dphi * dtheta + (cf * ct * dphi - sf * st * dtheta) * dpsi
    out[2] = -cf * dphi * dtheta - (sf * ct * dphi + cf * st * dtheta) * dpsi


@njit(cache=True)
def body_torque_into(eta, tau, out):
    """The body torque tau_b = R1(eta)^-T tau of a generalised torque tau (docs/paper.md,
    open point 3), into out (3,), N m; singular at |theta| = pi/2 (allocates nothing)."""
    _transpose_times_into(_r1_inv(eta), tau, out)


@njit(cache=True)
def generalised_torque_into(eta, tau_b, out):
    """The generalised torque tau = R1(eta)^T tau_b of a body torque (open point 3), into
    out (3,), N m (allocates nothing)."""
    _transpose_times_into(_r1(eta), tau_b, out)


@njit(cache=True)
def quat_to_euler_into(q, out):
    """ZYX Euler angles [phi, theta, psi] (rad) of the MuJoCo quaternion q = [w, x, y, z]
    (body to world, any nonzero norm) into out (3,); theta in [-pi/2, pi/2], phi and psi in
    [-pi, pi]."""
    s = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] * s, q[1] * s, q[2] * s, q[3] * s
    out[0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[1] = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    out[2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@njit(cache=True)
def euler_to_quat_into(eta, out):
    """The unit quaternion [w, x, y, z] of Rz(psi) Ry(theta) Rx(phi) (body to world, w >= 0)
    into out (4,)."""
    cf, sf = math.cos(0.5 * eta[0]), math.sin(0.5 * eta[0])
    ct, st = math.cos(0.5 * eta[1]), math.sin(0.5 * eta[1])
    cp, sp = math.cos(0.5 * eta[2]), math.sin(0.5 * eta[2])
    w = cf * ct * cp + sf * st * sp
    x = sf * ct * cp - cf * st * sp
    y = cf * st * cp + sf * ct * sp
    z = cf * ct * sp - sf * st * cp
    sign = 1.0 if w >= 0.0 else -1.0
    out[0], out[1], out[2], out[3] = sign * w, sign * x, sign * y, sign * z


@njit(cache=True)
def quat_to_rot_into(q, r):
    """The rotation matrix (3, 3) of the quaternion q = [w, x, y, z] (any nonzero norm) into
    r: body to world for a MuJoCo body quaternion."""
    s = 2.0 / (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0], q[1], q[2], q[3]
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    r[0, 0], r[0, 1], r[0, 2] = 1.0 - yy - zz, xy - wz, xz + wy
    r[1, 0], r[1, 1], r[1, 2] = xy + wz, 1.0 - xx - zz, yz - wx
    r[2, 0], r[2, 1], r[2, 2] = xz - wy, yz + wx, 1.0 - xx - yy


@njit(cache=True)
def quat_mul_into(a, b, out):
    """The Hamilton product a b of two quaternions [w, x, y, z] into out (4,) (out may not
    be a or b): the rotation b, then a."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    out[0] = aw * bw - ax * bx - ay * by - az * bz
    out[1] = aw * bx + ax * bw + ay * bz - az * by
    out[2] = aw * by - ax * bz + ay * bw + az * bx
    out[3] = aw * bz + ax * by - ay * bx + az * bw


@njit(cache=True)
def rot_to_quat_into(r, out):
    """The unit quaternion [w, x, y, z] (w >= 0) of a rotation matrix r (3, 3) into out (4,)
    (Shepperd's method: the largest of the four candidates, numerically stable)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr >= r[0, 0] and tr >= r[1, 1] and tr >= r[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, \
            (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 0.0))
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, \
            (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 0.0))
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, \
            (r[1, 2] + r[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 0.0))
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, \
            (r[1, 2] + r[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    sign = 1.0 / n if w >= 0.0 else -1.0 / n
    out[0], out[1], out[2], out[3] = sign * w, sign * x, sign * y, sign * z


@njit(cache=True)
def unwrap_angle(previous, angle):
    """The angle equal to ``angle`` modulo 2 pi that is nearest ``previous`` (rad): a yaw
    read from a quaternion (in [-pi, pi]) made continuous along a flight."""
    d = angle - previous
    d -= 2.0 * math.pi * math.floor((d + math.pi) / (2.0 * math.pi))
    return previous + d


@njit(cache=True)
def _rows_into(kernel_id, x, out):
    for k in range(x.shape[0]):
        if kernel_id == 0:
            rot_e2b_into(x[k], out[k])
        elif kernel_id == 1:
            r1_into(x[k], out[k])
        elif kernel_id == 2:
            r1_inv_into(x[k], out[k])
        else:
            quat_to_rot_into(x[k], out[k])


@njit(cache=True)
def _vectors_into(kernel_id, a, b, out):
    for k in range(a.shape[0]):
        if kernel_id == 0:
            body_rates_into(a[k], b[k], out[k])
        elif kernel_id == 1:
            euler_rates_into(a[k], b[k], out[k])
        elif kernel_id == 2:
            body_torque_into(a[k], b[k], out[k])
        elif kernel_id == 3:
            generalised_torque_into(a[k], b[k], out[k])
        else:
            r1_dot_times_into(a[k], b[k], out[k])


@njit(cache=True)
def _quats_into(kernel_id, x, out):
    for k in range(x.shape[0]):
        if kernel_id == 0:
            quat_to_euler_into(x[k], out[k])
        else:
            euler_to_quat_into(x[k], out[k])


# ---------------------------------------------------------------------------------------------
# numpy API: one state (shape (3,) / (4,)) or N states (a leading axis of N)


def _as_rows(x: np.ndarray, width: int) -> tuple[np.ndarray, bool]:
    a = np.ascontiguousarray(x, dtype=float)
    if a.shape == (width,):
        return a.reshape(1, width), True
    if a.ndim == 2 and a.shape[1] == width:
        return a, False
    raise ValueError(f"expected shape ({width},) or (N, {width}), got {a.shape}")


def _matrices(kernel_id: int, x: np.ndarray, width: int) -> np.ndarray:
    rows, single = _as_rows(x, width)
    out = np.empty((rows.shape[0], 3, 3))
    _rows_into(kernel_id, rows, out)
    return out[0] if single else out


def _vectors(kernel_id: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ra, single = _as_rows(a, 3)
    rb, _ = _as_rows(np.broadcast_to(b, ra.shape) if np.ndim(b) == 1 and not single else b, 3)
    out = np.empty(ra.shape)
    _vectors_into(kernel_id, ra, rb, out)
    return out[0] if single else out


def rot_e2b(eta: np.ndarray) -> np.ndarray:
    """World-to-body rotation R_E2B(eta), eq. (1): eta (3,) rad -> (3, 3), or (N, 3) ->
    (N, 3, 3); v_b = R_E2B v_w."""
    return _matrices(0, eta, 3)


def r1(eta: np.ndarray) -> np.ndarray:
    """Euler-rate to body-rate map R1(eta), eq. (2): omega_b = R1 eta_dot. (3,) rad ->
    (3, 3), or (N, 3) -> (N, 3, 3)."""
    return _matrices(1, eta, 3)


def r1_inv(eta: np.ndarray) -> np.ndarray:
    """Inverse of R1(eta), eq. (2): eta_dot = R1^-1 omega_b. Singular at |theta| = pi/2.
    (3,) -> (3, 3), or (N, 3) -> (N, 3, 3)."""
    return _matrices(2, eta, 3)


def body_rates(eta: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    """omega_b = R1(eta) eta_dot, eq. (2): (3,) or (N, 3), rad/s."""
    return _vectors(0, eta, eta_dot)


def r1_dot_times(eta: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    """(dR1/dt) eta_dot along the motion eta_dot (the derivative of eq. (2)): (3,) or
    (N, 3), rad/s^2."""
    return _vectors(4, eta, eta_dot)


def euler_rates(eta: np.ndarray, omega_b: np.ndarray) -> np.ndarray:
    """eta_dot = R1(eta)^-1 omega_b, eq. (2): (3,) or (N, 3), rad/s."""
    return _vectors(1, eta, omega_b)


def body_torque(eta: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """tau_b = R1(eta)^-T tau (open point 3): (3,) or (N, 3), N m."""
    return _vectors(2, eta, tau)


def generalised_torque(eta: np.ndarray, tau_b: np.ndarray) -> np.ndarray:
    """tau = R1(eta)^T tau_b (open point 3): (3,) or (N, 3), N m."""
    return _vectors(3, eta, tau_b)


def quat_to_euler(quat: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion [w, x, y, z] (body to world, any nonzero norm) -> ZYX Euler angles
    [phi, theta, psi], rad: (4,) -> (3,), or (N, 4) -> (N, 3). theta is in [-pi/2, pi/2]; at
    |theta| = pi/2 roll and yaw are not separable (the Euler singularity of eq. 2)."""
    rows, single = _as_rows(quat, 4)
    out = np.empty((rows.shape[0], 3))
    _quats_into(0, rows, out)
    return out[0] if single else out


def euler_to_quat(eta: np.ndarray) -> np.ndarray:
    """ZYX Euler angles [phi, theta, psi] (rad) -> unit quaternion [w, x, y, z] of
    Rz(psi) Ry(theta) Rx(phi) (body to world), w >= 0: (3,) -> (4,), or (N, 3) -> (N, 4)."""
    rows, single = _as_rows(eta, 3)
    out = np.empty((rows.shape[0], 4))
    _quats_into(1, rows, out)
    return out[0] if single else out


def quat_to_rot(quat: np.ndarray) -> np.ndarray:
    """Quaternion [w, x, y, z] -> rotation matrix: (4,) -> (3, 3), or (N, 4) -> (N, 3, 3)."""
    return _matrices(3, quat, 4)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a b of quaternions [w, x, y, z]: (4,) each, or (N, 4) with (N, 4) or
    (4,) -> (N, 4)."""
    ra, single = _as_rows(a, 4)
    rb, single_b = _as_rows(b, 4)
    n = max(ra.shape[0], rb.shape[0])
    ra, rb = np.broadcast_to(ra, (n, 4)), np.broadcast_to(rb, (n, 4))
    out = np.empty((n, 4))
    for k in range(n):
        quat_mul_into(ra[k], rb[k], out[k])
    return out[0] if single and single_b else out


def rot_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) or (N, 3, 3) -> unit quaternion [w, x, y, z], w >= 0."""
    r = np.ascontiguousarray(rot, dtype=float)
    single = r.shape == (3, 3)
    r = r.reshape(-1, 3, 3)
    out = np.empty((r.shape[0], 4))
    for k in range(r.shape[0]):
        rot_to_quat_into(r[k], out[k])
    return out[0] if single else out


def inertia_matrix(eta: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """J(eta) = R1^T diag(inertia) R1 of eq. (3). inertia: (3,) kg m^2 -> (3, 3) kg m^2."""
    r = r1(eta)
    return r.T @ (np.asarray(inertia, dtype=float)[:, None] * r)


def _r1_partials(r: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The partial derivatives of R1 (N, 3, 3) of eq. (2) with respect to phi and theta (R1
    is independent of psi). d/dphi maps rows 1, 2 of R1, [0, c, s ct] and [0, -s, c ct] with
    (c, s) = (cos phi, sin phi), to row 2 and minus row 1."""
    sf, cf = np.sin(eta[:, 0]), np.cos(eta[:, 0])
    st, ct = np.sin(eta[:, 1]), np.cos(eta[:, 1])
    d_phi = np.zeros_like(r)
    d_phi[:, 1, 1:], d_phi[:, 2, 1:] = r[:, 2, 1:], -r[:, 1, 1:]
    d_theta = np.zeros_like(r)
    d_theta[:, 0, 2], d_theta[:, 1, 2], d_theta[:, 2, 2] = -ct, -sf * st, -cf * st
    return d_phi, d_theta


def inertia_and_coriolis_batch(
    eta: np.ndarray, eta_dot: np.ndarray, inertia: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """J(eta) and the Christoffel Coriolis matrix C(eta, eta_dot) for N states: eta, eta_dot,
    inertia of shape (N, 3) -> J, C of shape (N, 3, 3).

    C_ij = sum_k Gamma_ijk eta_dot_k with Gamma_ijk = (dJ_ij/d eta_k + dJ_ik/d eta_j
    - dJ_jk/d eta_i) / 2, so that C eta_dot is the Coriolis/centrifugal vector of eq. (3) and
    J_dot - 2C is skew-symmetric (Property 1). The inertia is frozen (open point 9): J_dot is
    the derivative through eta only.
    """
    eta = np.asarray(eta, dtype=float)
    eta_dot = np.asarray(eta_dot, dtype=float)
    r = r1(eta).reshape(-1, 3, 3)
    if eta.ndim == 1:
        eta, eta_dot = eta[None], eta_dot[None]
    r_phi, r_theta = _r1_partials(r, eta)
    ir = np.asarray(inertia, dtype=float).reshape(-1, 3)[:, :, None] * r
    jm = np.einsum("nki,nkj->nij", r, ir)
    a_phi = np.einsum("nki,nkj->nij", r_phi, ir)
    a_theta = np.einsum("nki,nkj->nij", r_theta, ir)
    dj_phi = a_phi + a_phi.transpose(0, 2, 1)
    dj_theta = a_theta + a_theta.transpose(0, 2, 1)
    jdot = dj_phi * eta_dot[:, 0, None, None] + dj_theta * eta_dot[:, 1, None, None]
    # Second term: sum_k dJ_ik/d eta_j eta_dot_k = (dJ/d eta_j @ eta_dot)_i -> column j.
    # Third term: sum_k dJ_jk/d eta_i eta_dot_k = (dJ/d eta_i @ eta_dot)_j -> row i.
    g0 = np.einsum("nij,nj->ni", dj_phi, eta_dot)
    g1 = np.einsum("nij,nj->ni", dj_theta, eta_dot)
    second = np.zeros_like(jm)
    second[:, :, 0], second[:, :, 1] = g0, g1
    third = np.zeros_like(jm)
    third[:, 0, :], third[:, 1, :] = g0, g1
    return jm, 0.5 * (jdot + second - third)


def inertia_and_coriolis(
    eta: np.ndarray, eta_dot: np.ndarray, inertia: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """J(eta) and the Christoffel C(eta, eta_dot) of one state, each (3, 3); see
    `inertia_and_coriolis_batch`."""
    jm, c = inertia_and_coriolis_batch(np.asarray(eta, dtype=float)[None],
                                       np.asarray(eta_dot, dtype=float)[None],
                                       np.asarray(inertia, dtype=float)[None])
    return jm[0], c[0]


def coriolis(eta: np.ndarray, eta_dot: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """The Christoffel Coriolis matrix C(eta, eta_dot), shape (3, 3); see `inertia_and_coriolis`."""
    return inertia_and_coriolis(eta, eta_dot, inertia)[1]


def inertia_matrix_dot(eta: np.ndarray, eta_dot: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """dJ/dt through eta (frozen inertia, open point 9), shape (3, 3)."""
    c = inertia_and_coriolis(eta, eta_dot, inertia)[1]
    # Property 1 in Christoffel form: J_dot - 2C skew-symmetric <=> J_dot = C + C^T.
    return c + c.T
