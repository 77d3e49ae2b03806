"""Compiled (numba) kernels of `tiltquad.mujoco_plant.MujocoPlant`'s per-step Python work.

Around each ``mujoco.mj_step`` the plant evaluates the mid-step damping, ideal wrench and
inertia (module docstring of `tiltquad.mujoco_plant`), writes the actuator commands, checks the
step and converts the state (ZYX Euler angles, eq. 2). In Python that is about a hundred scalar
operations and a dozen small numpy calls, which in Python cost more than MuJoCo's RK4 step
(docs/model.md, "Cost"). Each kernel does one of these jobs in one call, reading and writing the
MuJoCo arrays (``qpos``, ``qvel``, ``ctrl``, ``xfrc_applied``, ``body_inertia`` views) in place.

Same arithmetic, same bits: every expression is written in the order of the Python code it
replaces (no ``fastmath``: no reassociation, no fused multiply-add), so the plant's trajectory
is bit-identical to the pure-Python implementation (tests/test_mujoco_plant.py replays a
recorded reference).

Parameters and per-step scratch live in one float64 vector ``work`` (layout below), so that a
kernel call passes few arrays (numba's dispatch has a cost per array argument).
Compiled on first use and cached next to this file (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Layout of the ``work`` vector (float64).
H = 0  # physics step h, s
STEPS = 1  # physics steps since reset (an integer, exact in float64)
ACC = 2  # (6) qvel change per second over the previous physics step (0 after reset)
VEL0 = 8  # (6) the free joint's qvel at the start of the current physics step
WRENCH = 14  # (6) ideal body wrench u (N), tau_b (N m), body frame; 0 in actuator mode
GUST = 20  # (3) external force, world frame, N
GDAMP = 23  # (12) rotational damping g(t), per axis: mean, amplitude, omega, phase
DDAMP = 35  # (12) translational damping d(t), per axis likewise
INERTIA = 47  # (15) core inertia, per axis: I_core(0), mean, amplitude, omega, phase
VARY = 62  # 1.0: write the time-varying inertia to body_inertia
DIVERGED = 63  # BADQPOS + BADQVEL + BADQACC warning count at the last check
WARNINGS = 64  # total warning count at reset (strict mode)
STRICT = 65  # 1.0: any new warning fails the step
BADQPOS = 66  # (3) indices of the divergence warnings in data.warning
NPLANE = 69  # contact gating: number of floor planes; -1: contacts always on
CLEARANCE = 70  # bounding radius of the vehicle's collision geoms + margins + slack, m
KF = 71  # thrust coefficient k_f, N / (rad/s)^2
NSPIN = 72  # rotors whose thrust follows their spin joint's speed (0 without spin joints)
ROTORS = 73  # offset in work of the rotor table (`set_controls`' rotor, a view of work)
PLANES = 74  # 4 per plane: unit normal (3, world), offset (n . x of a point on the plane)
SIZE = PLANES  # + 4 * planes, then the rotor table (ROTOR_COLS per rotor)

# The rotor table (n, ROTOR_COLS): T_max, alive, stuck servo / push angle, ctrl indices of
# thrust{i}, servo{i}, push{i}, motor{i} (-1: none), the spin joint's qvel index relative to
# the free joint's first dof (-1: none), and the thrust from the spin speed (N). It is a view
# of work, so that after_step (which gets work) refreshes the thrust that set_controls (which
# gets the table) writes: the compiled flight loop (tiltquad._flight) calls both.
ROTOR_COLS = 10
MOTOR_COL, SPIN_COL, THRUST_COL = 7, 8, 9

# after_step status codes
OK = 0
DIVERGED_STATUS = 1
NEW_WARNING = 2


@njit(cache=True)
def contact_needed(qpos, qvel, work, dynamic):
    """1 if a collision geom of the vehicle may come within its margin of a floor plane during
    the coming physics step (``dynamic``) or at the current state, else 0.

    Every collision geom stays inside a sphere of radius R about the core origin whatever the
    joint angles (R from the model, in CLEARANCE with the margins and a slack s). Within a
    step each RK4 stage evaluates collisions at q + c h k (c <= 1, stage velocities k = v +
    O(h a)), so the core origin moves at most h (|v_n| + h |a_n|) towards a plane. Contacts
    are impossible while n . x - offset - CLEARANCE > 2 h (|v_n| + h |a_n|): twice the
    first-order motion, and the slack (2 cm) on top.
    """
    nplane = int(work[NPLANE])
    if nplane < 0:
        return 1
    h = work[H]
    for k in range(nplane):
        j = PLANES + 4 * k
        nx, ny, nz = work[j], work[j + 1], work[j + 2]
        dist = nx * qpos[0] + ny * qpos[1] + nz * qpos[2] - work[j + 3] - work[CLEARANCE]
        if dynamic:
            vn = abs(nx * qvel[0] + ny * qvel[1] + nz * qvel[2])
            an = abs(nx * work[ACC] + ny * work[ACC + 1] + nz * work[ACC + 2])
            reach = 2.0 * h * (vn + h * an)
        else:
            reach = 0.0
        if not dist > reach:  # also when dist is NaN
            return 1
    return 0


@njit(cache=True)
def pack_command(servo, push, speed):
    """[servo; push; speed] as one new float array, or an empty array if the three lengths
    differ, a value is not finite or a speed is negative (`ActuatorCommand`'s checks; the
    caller then finds the field to name)."""
    n = servo.shape[0]
    if push.shape[0] != n or speed.shape[0] != n:
        return np.empty(0)
    out = np.empty(3 * n)
    for i in range(n):
        a, b, w = float(servo[i]), float(push[i]), float(speed[i])
        if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(w)) or w < 0.0:
            return np.empty(0)
        out[i] = a
        out[n + i] = b
        out[2 * n + i] = w
    return out


@njit(cache=True)
def set_controls(ctrl, servo, push, speed, rotor, kf):
    """Write one actuator command to ``ctrl``; returns (and writes nothing) 2 if a length is
    not the number of rotors n, 1 if any servo, push or speed value is not finite, else 0.

    rotor (n, ROTOR_COLS): the rotor table (see ROTOR_COLS; alive is 1.0, 0.0 after
    fail_rotor; a stuck angle NaN: not stuck). A stuck hinge gets its held angle. Without a
    motor (the ideal variant) the thrust k_f w^2 clipped to T_max (0 for a failed rotor) goes to
    the lagged thrust actuator. With a motor (realistic) the speed w goes to the motor (0 for
    a failed rotor) and the thrust actuator gets the thrust of the spin speed the last physics
    step ended with (THRUST_COL, kept by `rotor_thrusts`).
    """
    n = rotor.shape[0]
    if servo.shape[0] != n or push.shape[0] != n or speed.shape[0] != n:
        return 2
    for i in range(n):
        if not (math.isfinite(servo[i]) and math.isfinite(push[i])
                and math.isfinite(speed[i])):
            return 1
    for i in range(n):
        w = speed[i]
        motor = int(rotor[i, MOTOR_COL])
        if motor >= 0:
            ctrl[motor] = w if rotor[i, 1] != 0.0 else 0.0
            thrust = rotor[i, THRUST_COL]
        else:
            thrust = min(kf * w * w, rotor[i, 0])
            if rotor[i, 1] == 0.0:
                thrust = 0.0
        a = servo[i] if math.isnan(rotor[i, 2]) else rotor[i, 2]
        b = push[i] if math.isnan(rotor[i, 3]) else rotor[i, 3]
        ctrl[int(rotor[i, 4])] = thrust
        ctrl[int(rotor[i, 5])] = a
        ctrl[int(rotor[i, 6])] = b
    return 0


@njit(cache=True)
def rotor_thrusts(qvel, work):
    """The thrust of each spinning rotor from its spin joint's speed, T = k_f w^2 clipped to
    [0, T_max] (0 for a failed rotor), into the rotor table's THRUST_COL (work[NSPIN] rotors;
    none without spin joints). qvel: from the free joint's first dof to the end."""
    kf = work[KF]
    base = int(work[ROTORS])
    for i in range(int(work[NSPIN])):
        j = base + ROTOR_COLS * i
        w = qvel[int(work[j + SPIN_COL])]
        thrust = min(kf * w * w, work[j])
        if work[j + 1] == 0.0:
            thrust = 0.0
        work[j + THRUST_COL] = thrust


@njit(cache=True)
def before_step(qpos, qvel, xfrc, inertia, work):
    """`MujocoPlant.update_applied_forces` for the coming physics step [t, t + h]: writes
    ``xfrc`` (the core's xfrc_applied row) and, if the inertia varies, ``inertia`` (the core's
    body_inertia row), saves qvel in VEL0; returns `contact_needed` for the step.

    qpos (7,): the free joint's; qvel: from its first dof on (the first 6 are read). The formulas:
    `MujocoPlant.update_applied_forces`.
    """
    h = work[H]
    half = 0.5 * h
    t = (work[STEPS] + 0.5) * h
    qw, qx, qy, qz = qpos[3], qpos[4], qpos[5], qpos[6]
    vx, vy, vz, p, q, r = qvel[0], qvel[1], qvel[2], qvel[3], qvel[4], qvel[5]
    for i in range(6):
        work[VEL0 + i] = qvel[i]
    avx, avy, avz = work[ACC], work[ACC + 1], work[ACC + 2]
    ap, aq, ar = work[ACC + 3], work[ACC + 4], work[ACC + 5]
    # Mid-step velocities.
    vx, vy, vz = vx + half * avx, vy + half * avy, vz + half * avz
    pm, qm, rm = p + half * ap, q + half * aq, r + half * ar
    # Mid-step attitude: q (x) exp(theta / 2), theta = omega h/2 + omega_dot h^2/8 (body).
    c2 = 0.125 * h * h
    tx, ty, tz = half * p + c2 * ap, half * q + c2 * aq, half * r + c2 * ar
    angle = math.sqrt(tx * tx + ty * ty + tz * tz)
    if angle > 1e-300:
        k = math.sin(0.5 * angle) / angle
        dw, dx, dy, dz = math.cos(0.5 * angle), k * tx, k * ty, k * tz
        qw, qx, qy, qz = (
            qw * dw - qx * dx - qy * dy - qz * dz,
            qw * dx + qx * dw + qy * dz - qz * dy,
            qw * dy - qx * dz + qy * dw + qz * dx,
            qw * dz + qx * dy - qy * dx + qz * dw,
        )
    s = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
    xx, yy, zz = s * qx * qx, s * qy * qy, s * qz * qz
    xy, xz, yz = s * qx * qy, s * qx * qz, s * qy * qz
    wx, wy, wz = s * qw * qx, s * qw * qy, s * qw * qz
    r00, r01, r02 = 1.0 - yy - zz, xy - wz, xz + wy
    r10, r11, r12 = xy + wz, 1.0 - xx - zz, yz - wx
    r20, r21, r22 = xz - wy, yz + wx, 1.0 - xx - yy
    # Body-frame torque: ideal torque + tau_f^b = -g |omega| omega (Table 1).
    ux, uy, uz = work[WRENCH], work[WRENCH + 1], work[WRENCH + 2]
    cx, cy, cz = work[WRENCH + 3], work[WRENCH + 4], work[WRENCH + 5]
    g = GDAMP
    cx -= (work[g] + work[g + 1] * math.sin(work[g + 2] * t + work[g + 3])) * abs(pm) * pm
    g += 4
    cy -= (work[g] + work[g + 1] * math.sin(work[g + 2] * t + work[g + 3])) * abs(qm) * qm
    g += 4
    cz -= (work[g] + work[g + 1] * math.sin(work[g + 2] * t + work[g + 3])) * abs(rm) * rm
    # World-frame force: R u + F_f (F_f = -d |xi_dot| xi_dot, Table 2) + the gust.
    e = DDAMP
    fx = (r00 * ux + r01 * uy + r02 * uz
          - (work[e] + work[e + 1] * math.sin(work[e + 2] * t + work[e + 3])) * abs(vx) * vx
          + work[GUST])
    e += 4
    fy = (r10 * ux + r11 * uy + r12 * uz
          - (work[e] + work[e + 1] * math.sin(work[e + 2] * t + work[e + 3])) * abs(vy) * vy
          + work[GUST + 1])
    e += 4
    fz = (r20 * ux + r21 * uy + r22 * uz
          - (work[e] + work[e + 1] * math.sin(work[e + 2] * t + work[e + 3])) * abs(vz) * vz
          + work[GUST + 2])
    xfrc[0] = fx
    xfrc[1] = fy
    xfrc[2] = fz
    xfrc[3] = r00 * cx + r01 * cy + r02 * cz
    xfrc[4] = r10 * cx + r11 * cy + r12 * cz
    xfrc[5] = r20 * cx + r21 * cy + r22 * cz
    if work[VARY] != 0.0:
        for i in range(3):
            j = INERTIA + 5 * i
            inertia[i] = work[j] + work[j + 1] + work[j + 2] * math.sin(work[j + 3] * t
                                                                        + work[j + 4])
    return contact_needed(qpos, qvel, work, True)


@njit(cache=True)
def state_values(qpos, qvel, out):
    """The plant's `State` vectors from the free joint's qpos (7,) and qvel (6,) into out
    (15,): xi, xi_dot, eta (ZYX Euler angles of the quaternion, as frames.quat_to_euler),
    eta_dot = R1(eta)^-1 omega_b (eq. 2), omega_b."""
    qw, qx, qy, qz = qpos[3], qpos[4], qpos[5], qpos[6]
    p, q, r = qvel[3], qvel[4], qvel[5]
    s = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw * s, qx * s, qy * s, qz * s
    phi = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx))))
    psi = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    sf, cf, ct = math.sin(phi), math.cos(phi), math.cos(theta)
    a = (sf * q + cf * r) / ct  # R1^-1 omega_b, eq. (2)
    for i in range(3):
        out[i] = qpos[i]
        out[3 + i] = qvel[i]
        out[12 + i] = qvel[3 + i]
    out[6], out[7], out[8] = phi, theta, psi
    out[9], out[10], out[11] = p + a * math.sin(theta), cf * q - sf * r, a
    return out


@njit(cache=True)
def after_step(qpos, qvel, warnings, work, out):
    """Check a physics step that just ran and record it: returns DIVERGED_STATUS if MuJoCo
    reported a bad qpos/qvel/qacc (it then resets the data) or qvel is not finite,
    NEW_WARNING in strict mode after any new warning, else OK; then (OK only) counts the step,
    stores the acceleration (qvel - VEL0) / h and the state vectors in ``out`` (15,) and the
    spinning rotors' thrusts (`rotor_thrusts`).

    qvel: from the free joint's first dof to the end (the spin joints' speeds included).
    warnings: ``data.warning.number``.
    """
    b0, b1, b2, b3, b4, b5 = qvel[0], qvel[1], qvel[2], qvel[3], qvel[4], qvel[5]
    j = int(work[BADQPOS])
    diverged = warnings[j] + warnings[int(work[BADQPOS + 1])] + warnings[int(work[BADQPOS + 2])]
    if diverged != work[DIVERGED] or not math.isfinite(b0 + b1 + b2 + b3 + b4 + b5):
        return DIVERGED_STATUS
    if work[STRICT] != 0.0:
        total = 0
        for i in range(warnings.shape[0]):
            total += warnings[i]
        if total != work[WARNINGS]:
            return NEW_WARNING
    work[STEPS] += 1.0
    inv_h = 1.0 / work[H]
    work[ACC] = (b0 - work[VEL0]) * inv_h
    work[ACC + 1] = (b1 - work[VEL0 + 1]) * inv_h
    work[ACC + 2] = (b2 - work[VEL0 + 2]) * inv_h
    work[ACC + 3] = (b3 - work[VEL0 + 3]) * inv_h
    work[ACC + 4] = (b4 - work[VEL0 + 4]) * inv_h
    work[ACC + 5] = (b5 - work[VEL0 + 5]) * inv_h
    state_values(qpos, qvel, out)
    rotor_thrusts(qvel, work)
    return OK
