"""Compiled per-step work of the plants: the flight loop (`tiltquad.sim.loop`) and the plants'
own ``step`` methods run these same functions.

Each plant hands the loop one typed state (a NamedTuple of its arrays): `MujocoKernel` for
`tiltquad.plants.MujocoPlant`, `PaperKernel` for `tiltquad.plants.PaperPlant`. The generic
functions `read_state`, `apply_wrench`, `apply_actuators`, `advance` and `log_row` dispatch on
its type at compile time (`numba.extending.overload`), so the loop is one function for both.

MuJoCo plant, one control step (`advance` of a `MujocoKernel`): ``n_sub`` physics steps, each

* `before_substep`: the applied forces held over the physics step, evaluated at its middle
  (docs/model.md): the damping of Tables 1 and 2 (tau_f on the body rates, F_f on the velocity),
  the ideal wrench in wrench mode, an external gust, and the core body's time-varying inertia
  (written to ``body_inertia``); and whether a collision geom may reach a floor plane within
  the step (`contact_needed`);
* MuJoCo's ``mj_step``, with contact detection switched off while no contact is possible
  (``opt.disableflags`` through `tiltquad._native.disableflags_view`); it is called through its
  C address while contacts are off and through the bindings (a `tiltquad._native.Callback`)
  while they are on, so an error inside MuJoCo's collision code surfaces as a Python exception;
* `after_substep`: the divergence checks (MuJoCo's bad-qpos/qvel/qacc warnings, a non-finite
  velocity; any new warning in strict mode), the acceleration estimate of the mid-step
  prediction, and the state vector.

The state vector (15,) everywhere: xi (m), xi_dot (m/s, world), eta (rad, ZYX), eta_dot
(rad/s), omega_b (rad/s, body).

Paper plant: eq. (3) in Newton-Euler form, I omega_dot + omega x I omega = tau_b + tau_f^b and
m_v xi_ddot = R_E2B^T u + F_g + F_f, integrated by classical RK4 with the wrench held over the
control step and the time-varying inertia and damping of Tables 1-2 at the stage times
(`paper_rhs`, `paper_rk4`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import overload

from .. import frames
from .._native import call_hook, call_mj_step

# ---------------------------------------------------------------------------------------------
# Layouts

#: Scalars and small vectors of a MuJoCo plant (a structured array of one record).
MUJOCO_PARAMS = np.dtype([
    ("h", "f8"),             # physics step, s
    ("substeps", "i8"),      # physics steps since reset
    ("steps", "i8"),         # control steps since reset
    ("acc", "f8", (6,)),     # qvel change per second over the previous physics step
    ("vel0", "f8", (6,)),    # the free joint's qvel at the start of the current physics step
    ("wrench", "f8", (6,)),  # ideal body wrench u (N), tau_b (N m); 0 in actuator mode
    ("gust", "f8", (3,)),    # external force, world frame, N
    ("gdamp", "f8", (3, 4)),   # rotational damping g(t) per axis: mean, amplitude, omega, phase
    ("ddamp", "f8", (3, 4)),   # translational damping d(t) per axis likewise
    ("inertia", "f8", (3, 5)),  # core inertia per axis: I_core(0), mean, amplitude, omega, phase
    ("vary", "i8"),          # 1: write the time-varying inertia to body_inertia
    ("diverged", "i8"),      # BADQPOS + BADQVEL + BADQACC warning count at the last check
    ("warnings", "i8"),      # total warning count at reset (strict mode)
    ("strict", "i8"),        # 1: any new warning fails the step
    ("badq", "i8", (3,)),    # indices of the three divergence warnings in data.warning
    ("gate", "i8"),          # 1: contact detection is switched by `contact_needed`
    ("collide", "i8"),       # contact detection on in the last physics step
    ("clearance", "f8"),     # bounding radius of the collision geoms + margins + slack, m
    ("mode", "i8"),          # ACTUATORS or WRENCH: the kind of the last command
    ("compiled_step", "i8"),  # 1: mj_step through its C address while contacts are off
    ("failed", "i8"),        # 1 after a failed physics step (the plant must be reset)
    ("has_spin", "i8"),      # 1: the propellers spin on hinges driven by motors (realistic)
    ("spinning", "i8"),      # 1: the thrusts follow the spin speeds (has_spin, actuator mode)
])

#: Per rotor: thrust limit, alive (1.0 / 0.0 after a failure: its motor is stopped), stuck
#: servo and push angles (NaN: not stuck), the ctrl indices of its thrust, servo and push
#: actuators; with a spinning propeller the ctrl index and activation address of its motor, the
#: qvel and qpos addresses of its spin hinge (-1: none) and the thrust of its current spin
#: speed w (N); the fraction of its thrust the rotor still produces (1.0 healthy, 0.0 a lost
#: propeller: the thrust is fraction * k_f w^2, the motor and the speed as commanded).
ROTOR = np.dtype([
    ("thrust_max", "f8"), ("alive", "f8"), ("stuck_servo", "f8"), ("stuck_push", "f8"),
    ("thrust_ctrl", "i8"), ("servo_ctrl", "i8"), ("push_ctrl", "i8"), ("motor_ctrl", "i8"),
    ("motor_act", "i8"), ("spin_dof", "i8"), ("spin_qpos", "i8"), ("thrust", "f8"),
    ("fraction", "f8"),
])

#: Command modes of a MuJoCo plant.
ACTUATORS, WRENCH = 0, 1

#: Status codes of a physics step (`advance`).
OK, DIVERGED, NEW_WARNING, BINDING_FAILED = 0, 1, 2, 3


class MujocoLog(NamedTuple):
    """The MuJoCo plant's columns of a flight log, one row per control step: core quaternion
    (N, 4) w, x, y, z; measured servo and push angles (N, n), rad; actual (lagged) thrusts
    (N, n), N; commanded rotor speeds (N, n), rad/s; commanded servo and push angles (N, n),
    rad (a stuck hinge's held angle)."""

    quat: np.ndarray
    servo: np.ndarray
    push: np.ndarray
    thrust: np.ndarray
    rotor_speed: np.ndarray
    servo_command: np.ndarray
    push_command: np.ndarray


class MujocoKernel(NamedTuple):
    """A `tiltquad.plants.MujocoPlant` as compiled code reads and writes it. Views into the
    plant's ``MjData`` / ``MjModel`` are live: writing them writes the simulation."""

    params: np.ndarray        # (1,) MUJOCO_PARAMS
    rotors: np.ndarray        # (n,) ROTOR
    planes: np.ndarray        # (P, 4): floor planes, unit normal (world) and offset n . p
    qpos: np.ndarray          # data.qpos
    qvel: np.ndarray          # data.qvel
    act: np.ndarray           # data.act
    ctrl: np.ndarray          # data.ctrl
    free_qpos: np.ndarray     # (7,) the free joint's qpos: position, quaternion w, x, y, z
    free_qvel: np.ndarray     # (6,) its qvel: world linear velocity, body angular velocity
    xfrc: np.ndarray          # (6,) data.xfrc_applied of the core body
    inertia: np.ndarray       # (3,) model.body_inertia of the core body
    warnings: np.ndarray      # data.warning.number
    servo_adr: np.ndarray     # (n,) qpos addresses of the servo hinges
    push_adr: np.ndarray      # (n,) qpos addresses of the push hinges
    thrust_adr: np.ndarray    # (n,) act addresses of the thrust actuators
    kf: float                 # thrust coefficient, N / (rad/s)^2
    n_sub: int                # physics steps per control step
    mj_step: int              # address of mj_step (0: none)
    model: int                # address of the mjModel
    data: int                 # address of the mjData
    flags: np.ndarray         # (1,) int32 view of model.opt.disableflags
    contact_bit: int          # mjDSBL_CONTACT
    binding_step: int         # Callback: one mj_step through the bindings
    floor_check: int          # Callback: 1 if a vehicle geom touches the floor
    state: np.ndarray         # (15,) state vector after the last physics step
    speed: np.ndarray         # (n,) commanded rotor speeds, rad/s
    work: np.ndarray          # (8,) scratch of `before_substep`: mid-step quaternion, turn
    rot: np.ndarray           # (3, 3) scratch of `before_substep`: mid-step rotation


#: Parameters of the paper plant (a structured array of one record).
PAPER_PARAMS = np.dtype([
    ("dt", "f8"),            # control period, s
    ("h", "f8"),             # RK4 step, s
    ("substeps", "i8"),      # RK4 steps per control period
    ("steps", "i8"),         # control steps since reset
    ("mass", "f8"),          # m_v, kg
    ("gravity", "f8", (3,)),
    ("i0", "f8", (3,)),      # nominal principal inertia, kg m^2
    ("inertia", "f8", (3, 4)),  # inertia variation per axis: mean, amplitude, omega, phase
    ("gdamp", "f8", (3, 4)),
    ("ddamp", "f8", (3, 4)),
])


class PaperKernel(NamedTuple):
    """A `tiltquad.plants.PaperPlant` as compiled code reads and writes it."""

    params: np.ndarray   # (1,) PAPER_PARAMS
    x: np.ndarray        # (12,) [xi, xi_dot, eta, eta_dot]
    wrench: np.ndarray   # (6,) the body wrench held over the coming step [u; tau_b]


# ---------------------------------------------------------------------------------------------
# MuJoCo plant


@njit(cache=True, _nrt=False)
def _sinusoid(row, t):
    return row[0] + row[1] * math.sin(row[2] * t + row[3])


@njit(cache=True, _nrt=False)
def contact_needed(pk, dynamic):
    """True if a collision geom of the vehicle may come within its margin of a floor plane
    during the coming physics step (``dynamic``) or at the current state.

    Every collision geom stays inside a sphere of radius R about the core origin whatever the
    joint angles (R in ``clearance`` with the margins and a slack). Within a step each RK4
    stage evaluates collisions at q + c h k (c <= 1, stage velocities k = v + O(h a)), so the
    core origin moves at most h (|v_n| + h |a_n|) towards a plane: contacts are impossible
    while n . x - offset - clearance > 2 h (|v_n| + h |a_n|)."""
    p = pk.params[0]
    if p.gate == 0:
        return True
    q, v = pk.free_qpos, pk.free_qvel
    h = p.h
    for k in range(pk.planes.shape[0]):
        nx, ny, nz, off = pk.planes[k, 0], pk.planes[k, 1], pk.planes[k, 2], pk.planes[k, 3]
        dist = nx * q[0] + ny * q[1] + nz * q[2] - off - p.clearance
        reach = 0.0
        if dynamic:
            vn = abs(nx * v[0] + ny * v[1] + nz * v[2])
            an = abs(nx * p.acc[0] + ny * p.acc[1] + nz * p.acc[2])
            reach = 2.0 * h * (vn + h * an)
        if not dist > reach:  # also when dist is NaN
            return True
    return False


@njit(cache=True, _nrt=False)
def set_contact(pk, on):
    """Switch MuJoCo's contact detection (``mjDSBL_CONTACT``) for the coming physics steps."""
    p = pk.params[0]
    if p.gate == 0:
        return
    if on:
        pk.flags[0] = pk.flags[0] & ~pk.contact_bit
    else:
        pk.flags[0] = pk.flags[0] | pk.contact_bit
    p.collide = 1 if on else 0


@njit(cache=True, _nrt=False)
def rotor_thrusts(pk, to_ctrl):
    """With spinning propellers: each rotor's thrust T = c k_f w^2 of its spin speed w
    (k_f w^2 clipped to T_max; c the rotor's thrust fraction, 0 for a failed rotor), into the
    rotor table and, with ``to_ctrl``, into the thrust actuator's ctrl, which holds it over
    the coming physics step (MuJoCo cannot make a force quadratic in a joint speed;
    docs/model.md). The thrust so follows the motor's speed loop, which carries the rotor
    lag."""
    p = pk.params[0]
    if p.spinning == 0:
        return
    for i in range(pk.rotors.shape[0]):
        rot = pk.rotors[i]
        w = pk.qvel[rot.spin_dof]
        thrust = (rot.fraction * min(pk.kf * w * w, rot.thrust_max) if rot.alive != 0.0
                  else 0.0)
        rot.thrust = thrust
        if to_ctrl:
            pk.ctrl[rot.thrust_ctrl] = thrust


@njit(cache=True, _nrt=False)
def before_substep(pk):
    """The applied forces and inertia held over the coming physics step [t, t + h], at its
    middle t + h/2 with the state predicted there (docs/model.md): omega_m = omega_b + (h/2)
    a_omega, v_m = xi_dot + (h/2) a_v (a: the accelerations of the previous physics step, 0
    after a reset) and the attitude turned by omega_b h/2 + a_omega h^2/8 (body frame). Then,
    with the ideal wrench (u, tau_b) (zero in actuator mode):

        xfrc_applied[core] = [R_m u + F_f(v_m, d(t + h/2)) + F_gust,
                              R_m (tau_b + tau_f^b(omega_m, g(t + h/2)))]
        body_inertia[core] = I_core(0) + variation(t + h/2)

    With spinning propellers, the thrusts of the current spin speeds (`rotor_thrusts`). Saves
    qvel in ``vel0``; returns `contact_needed` for the step."""
    rotor_thrusts(pk, True)
    p = pk.params[0]
    q, v = pk.free_qpos, pk.free_qvel
    h = p.h
    half = 0.5 * h
    t = (p.substeps + 0.5) * h
    for i in range(6):
        p.vel0[i] = v[i]
    # Mid-step attitude: q (x) exp(theta / 2), theta = omega h/2 + omega_dot h^2/8 (body).
    c2 = 0.125 * h * h
    tx, ty, tz = half * v[3] + c2 * p.acc[3], half * v[4] + c2 * p.acc[4], \
        half * v[5] + c2 * p.acc[5]
    angle = math.sqrt(tx * tx + ty * ty + tz * tz)
    quat, turn, r = pk.work[0:4], pk.work[4:8], pk.rot
    if angle > 1e-300:
        k = math.sin(0.5 * angle) / angle
        turn[0], turn[1], turn[2], turn[3] = math.cos(0.5 * angle), k * tx, k * ty, k * tz
        frames.quat_mul_into(q[3:7], turn, quat)
    else:
        for i in range(4):
            quat[i] = q[3 + i]
    frames.quat_to_rot_into(quat, r)
    # Body-frame torque: ideal torque + tau_f^b = -g |omega| omega (Table 1); world-frame
    # force: R u + F_f (F_f = -d |xi_dot| xi_dot, Table 2) + the gust.
    w = p.wrench
    wm0 = v[3] + half * p.acc[3]
    wm1 = v[4] + half * p.acc[4]
    wm2 = v[5] + half * p.acc[5]
    tq0 = w[3] - _sinusoid(p.gdamp[0], t) * abs(wm0) * wm0
    tq1 = w[4] - _sinusoid(p.gdamp[1], t) * abs(wm1) * wm1
    tq2 = w[5] - _sinusoid(p.gdamp[2], t) * abs(wm2) * wm2
    for i in range(3):
        vm = v[i] + half * p.acc[i]
        pk.xfrc[i] = (r[i, 0] * w[0] + r[i, 1] * w[1] + r[i, 2] * w[2]
                      - _sinusoid(p.ddamp[i], t) * abs(vm) * vm + p.gust[i])
    for i in range(3):
        pk.xfrc[3 + i] = r[i, 0] * tq0 + r[i, 1] * tq1 + r[i, 2] * tq2
    if p.vary != 0:
        for i in range(3):
            row = p.inertia[i]
            pk.inertia[i] = row[0] + row[1] + row[2] * math.sin(row[3] * t + row[4])
    return contact_needed(pk, True)


@njit(cache=True, _nrt=False)
def state_vector(free_qpos, free_qvel, out):
    """The state vector (15,) of the free joint's qpos (7,) and qvel (6,) into out: xi,
    xi_dot, eta (ZYX Euler angles of the quaternion; psi in [-pi, pi]), eta_dot = R1(eta)^-1
    omega_b (eq. 2), omega_b."""
    for i in range(3):
        out[i] = free_qpos[i]
        out[3 + i] = free_qvel[i]
        out[12 + i] = free_qvel[3 + i]
    frames.quat_to_euler_into(free_qpos[3:7], out[6:9])
    frames.euler_rates_into(out[6:9], out[12:15], out[9:12])


@njit(cache=True, _nrt=False)
def after_substep(pk):
    """Check the physics step that just ran and record it: DIVERGED if MuJoCo reported a bad
    qpos/qvel/qacc (it then resets the data) or qvel is not finite, NEW_WARNING in strict mode
    after any new warning, else OK; then (OK only) counts the step, stores the acceleration
    (qvel - vel0) / h and the state vector."""
    p = pk.params[0]
    v = pk.free_qvel
    w = pk.warnings
    total = v[0] + v[1] + v[2] + v[3] + v[4] + v[5]
    diverged = w[p.badq[0]] + w[p.badq[1]] + w[p.badq[2]]
    if diverged != p.diverged or not math.isfinite(total):
        return DIVERGED
    if p.strict != 0:
        count = 0
        for i in range(w.shape[0]):
            count += w[i]
        if count != p.warnings:
            return NEW_WARNING
    p.substeps += 1
    inv_h = 1.0 / p.h
    for i in range(6):
        p.acc[i] = (v[i] - p.vel0[i]) * inv_h
    state_vector(pk.free_qpos, pk.free_qvel, pk.state)
    rotor_thrusts(pk, False)
    return OK


@njit(cache=True, _nrt=False)
def physics_substep(pk):
    """One physics step: `before_substep`, contact detection switched as it says, ``mj_step``
    (through its address while contacts are off, else through the bindings), `after_substep`.
    Returns the status (OK, DIVERGED, NEW_WARNING, BINDING_FAILED: the bindings raised)."""
    need = before_substep(pk)
    p = pk.params[0]
    if need != (p.collide != 0):
        set_contact(pk, need)
    if p.compiled_step != 0 and p.collide == 0:
        call_mj_step(pk.mj_step, pk.model, pk.data)
    elif call_hook(pk.binding_step, 0) != 0:
        return BINDING_FAILED
    return after_substep(pk)


@njit(cache=True, _nrt=False)
def mujoco_advance(pk):
    """One control period: ``n_sub`` physics steps. Returns (status, physics step index of a
    failure or n_sub)."""
    p = pk.params[0]
    for s in range(pk.n_sub):
        status = physics_substep(pk)
        if status != OK:
            p.failed = 1
            return status, s
    p.steps += 1
    return OK, pk.n_sub


@njit(cache=True, _nrt=False)
def mujoco_actuators(pk, servo, push, speed):
    """Write an actuator command (servo and push angles, rad; rotor speeds, rad/s; each (n,))
    to ``ctrl``: the speeds to the rotor motors (spinning propellers; 0 for a failed rotor),
    or the thrust c k_f omega^2 (k_f omega^2 clipped to T_max, c the rotor's thrust fraction)
    to the lagged thrust actuators (0 for a failed rotor); a stuck hinge's held angle instead
    of its command. Returns 2 (writing nothing) if a length is not n, 1 if a value is not
    finite or a speed negative, else 0."""
    n = pk.rotors.shape[0]
    if servo.shape[0] != n or push.shape[0] != n or speed.shape[0] != n:
        return 2
    for i in range(n):
        if not (math.isfinite(servo[i]) and math.isfinite(push[i]) and math.isfinite(speed[i])
                and speed[i] >= 0.0):
            return 1
    p = pk.params[0]
    if p.mode != ACTUATORS:
        for i in range(6):
            p.wrench[i] = 0.0
        p.mode = ACTUATORS
        p.spinning = p.has_spin
    for i in range(n):
        rot = pk.rotors[i]
        w = speed[i] if rot.alive != 0.0 else 0.0
        if rot.motor_ctrl >= 0:
            pk.ctrl[rot.motor_ctrl] = w
        else:
            pk.ctrl[rot.thrust_ctrl] = rot.fraction * min(pk.kf * w * w, rot.thrust_max)
        pk.ctrl[rot.servo_ctrl] = servo[i] if math.isnan(rot.stuck_servo) else rot.stuck_servo
        pk.ctrl[rot.push_ctrl] = push[i] if math.isnan(rot.stuck_push) else rot.stuck_push
        pk.speed[i] = w
    return 0


@njit(cache=True, _nrt=False)
def mujoco_wrench(pk, wrench):
    """Command an ideal body wrench [u (N); tau_b (N m)] (6,): every thrust (command and lag)
    zero, the propellers stopped (their motors off: the setpoint at the spin angle), the
    gimbals held at zero tilt. Returns 1 (writing nothing) if not finite, else 0."""
    for i in range(6):
        if not math.isfinite(wrench[i]):
            return 1
    p = pk.params[0]
    if p.mode != WRENCH:
        for i in range(pk.rotors.shape[0]):
            rot = pk.rotors[i]
            pk.ctrl[rot.thrust_ctrl] = 0.0
            pk.ctrl[rot.servo_ctrl] = 0.0
            pk.ctrl[rot.push_ctrl] = 0.0
            if rot.motor_ctrl >= 0:
                pk.ctrl[rot.motor_ctrl] = 0.0
                pk.qvel[rot.spin_dof] = 0.0
                pk.act[rot.motor_act] = pk.qpos[rot.spin_qpos]
                rot.thrust = 0.0
            else:
                pk.act[pk.thrust_adr[i]] = 0.0
            pk.speed[i] = 0.0
        p.mode = WRENCH
        p.spinning = 0
    for i in range(6):
        p.wrench[i] = wrench[i]
    return 0


@njit(cache=True, _nrt=False)
def mujoco_log_row(pk, lg, j):
    """Row j of the MuJoCo columns ``lg`` (a `MujocoLog`): the current pose and gimbal angles,
    the lagged thrusts and the rotor speeds commanded so far (`log_command` overwrites them
    with this step's command)."""
    for i in range(4):
        lg.quat[j, i] = pk.free_qpos[3 + i]
    has_spin = pk.params[0].has_spin != 0
    for i in range(pk.rotors.shape[0]):
        lg.servo[j, i] = pk.qpos[pk.servo_adr[i]]
        lg.push[j, i] = pk.qpos[pk.push_adr[i]]
        lg.thrust[j, i] = pk.rotors[i].thrust if has_spin else pk.act[pk.thrust_adr[i]]
        lg.rotor_speed[j, i] = pk.speed[i]


# ---------------------------------------------------------------------------------------------
# Paper plant


@njit(cache=True)
def paper_rhs(t, x, u, tau, pp, out):
    """dx/dt of the paper plant (module docstring) into out (12,). x (12,) = [xi, xi_dot, eta,
    eta_dot]; u, tau (3,) body force and torque; pp a PAPER_PARAMS record."""
    eta, eta_dot = x[6:9], x[9:12]
    iv = np.empty(3)
    omega = np.empty(3)
    frames.body_rates_into(eta, eta_dot, omega)
    for i in range(3):
        iv[i] = pp.i0[i] + _sinusoid(pp.inertia[i], t)
    # Newton-Euler: I omega_dot = tau_b + tau_f^b - omega x I omega.
    wdot = np.empty(3)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        g = _sinusoid(pp.gdamp[i], t)
        wdot[i] = (tau[i] - g * abs(omega[i]) * omega[i] - (iv[k] - iv[j]) * omega[j]
                   * omega[k]) / iv[i]
    # eta_ddot = R1^-1 (omega_dot - R1_dot eta_dot).
    rdot = np.empty(3)
    frames.r1_dot_times_into(eta, eta_dot, rdot)
    for i in range(3):
        wdot[i] -= rdot[i]
    frames.euler_rates_into(eta, wdot, out[9:12])
    r = np.empty((3, 3))
    frames.rot_e2b_into(eta, r)
    for i in range(3):
        d = _sinusoid(pp.ddamp[i], t)
        f = r[0, i] * u[0] + r[1, i] * u[1] + r[2, i] * u[2]  # R_E2B^T u
        out[i] = x[3 + i]
        out[3 + i] = (f - d * abs(x[3 + i]) * x[3 + i]) / pp.mass + pp.gravity[i]
        out[6 + i] = eta_dot[i]


@njit(cache=True, _nrt=True)  # allocates (called from code without reference counting)
def paper_rk4(pk):
    """One control period of the paper plant: ``substeps`` classical RK4 steps of `paper_rhs`
    with the wrench of ``pk.wrench`` held, in place on ``pk.x``."""
    pp = pk.params[0]
    x = pk.x
    u, tau = pk.wrench[0:3], pk.wrench[3:6]
    h = pp.h
    t = pp.steps * pp.dt
    k1, k2, k3, k4, y = np.empty(12), np.empty(12), np.empty(12), np.empty(12), np.empty(12)
    for _ in range(pp.substeps):
        paper_rhs(t, x, u, tau, pp, k1)
        for i in range(12):
            y[i] = x[i] + 0.5 * h * k1[i]
        paper_rhs(t + 0.5 * h, y, u, tau, pp, k2)
        for i in range(12):
            y[i] = x[i] + 0.5 * h * k2[i]
        paper_rhs(t + 0.5 * h, y, u, tau, pp, k3)
        for i in range(12):
            y[i] = x[i] + h * k3[i]
        paper_rhs(t + h, y, u, tau, pp, k4)
        for i in range(12):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        t += h
    pp.steps += 1


@njit(cache=True, _nrt=False)
def paper_state(pk, out):
    """The paper plant's state vector (15,) into out (omega_b = R1 eta_dot, eq. 2)."""
    for i in range(12):
        out[i] = pk.x[i]
    frames.body_rates_into(pk.x[6:9], pk.x[9:12], out[12:15])


# ---------------------------------------------------------------------------------------------
# The generic interface the flight loop calls (dispatch on the kernel's type)


def read_state(pk, out):
    """The plant's current state vector (15,) into out."""


def apply_wrench(pk, wrench):
    """Hold the body wrench [u; tau_b] (6,) over the coming control step; returns 0, or 1 if
    it is not finite (nothing written)."""


def apply_actuators(pk, servo, push, speed):
    """Command the actuators for the coming control step (`mujoco_actuators`); returns its
    code. The paper plant has no actuators (returns 3)."""


def advance(pk):
    """One control period; returns (status, physics step of a failure or the substep count)."""


def log_command(pk, lg, j):
    """The commands of step j (rotor speeds, servo and push angles) into the plant's log
    columns (after the act stage)."""


def touching_floor(pk):
    """Whether a vehicle geom touches the floor after the last physics step (MuJoCo's own
    contacts, through the plant's callback; only asked while contact detection is on)."""


def log_row(pk, lg, j):
    """The plant's own log columns ``lg`` of row j (a `MujocoLog`; None for the paper
    plant, which has none)."""


def _is(pk, cls):
    return getattr(pk, "instance_class", None) is cls


#: The per-step functions that take a kernel state are compiled without numba's reference
#: counting (``_nrt=False``; they allocate nothing): a compiled function otherwise increments
#: and decrements the count of every array of a state passed to it, at each call
#: (docs/flight-loop.md, "Speed").
_NO_NRT = {"_nrt": False}


@overload(read_state, jit_options=_NO_NRT)
def _read_state(pk, out):
    if _is(pk, MujocoKernel):
        def impl(pk, out):
            for i in range(15):
                out[i] = pk.state[i]
        return impl
    if _is(pk, PaperKernel):
        return lambda pk, out: paper_state(pk, out)


@overload(apply_wrench, jit_options=_NO_NRT)
def _apply_wrench(pk, wrench):
    if _is(pk, MujocoKernel):
        return lambda pk, wrench: mujoco_wrench(pk, wrench)
    if _is(pk, PaperKernel):
        def impl(pk, wrench):
            for i in range(6):
                if not math.isfinite(wrench[i]):
                    return 1
            for i in range(6):
                pk.wrench[i] = wrench[i]
            return 0
        return impl


@overload(apply_actuators, jit_options=_NO_NRT)
def _apply_actuators(pk, servo, push, speed):
    if _is(pk, MujocoKernel):
        return lambda pk, servo, push, speed: mujoco_actuators(pk, servo, push, speed)
    if _is(pk, PaperKernel):
        return lambda pk, servo, push, speed: 3


@overload(advance, jit_options=_NO_NRT)
def _advance(pk):
    if _is(pk, MujocoKernel):
        return lambda pk: mujoco_advance(pk)
    if _is(pk, PaperKernel):
        def impl(pk):
            paper_rk4(pk)
            return OK, pk.params[0].substeps
        return impl


@overload(log_command, jit_options=_NO_NRT)
def _log_command(pk, lg, j):
    if _is(pk, MujocoKernel) and _is(lg, MujocoLog):
        def impl(pk, lg, j):
            for i in range(pk.speed.shape[0]):
                rot = pk.rotors[i]
                lg.rotor_speed[j, i] = pk.speed[i]
                lg.servo_command[j, i] = pk.ctrl[rot.servo_ctrl]
                lg.push_command[j, i] = pk.ctrl[rot.push_ctrl]
        return impl
    if _is(pk, PaperKernel):
        return lambda pk, lg, j: None


@overload(touching_floor, jit_options=_NO_NRT)
def _touching_floor(pk):
    if _is(pk, MujocoKernel):
        def impl(pk):
            if pk.params[0].collide == 0 and pk.params[0].gate != 0:
                return False
            return call_hook(pk.floor_check, 0) != 0
        return impl
    if _is(pk, PaperKernel):
        return lambda pk: False


@overload(log_row, jit_options=_NO_NRT)
def _log_row(pk, lg, j):
    if _is(pk, MujocoKernel) and _is(lg, MujocoLog):
        return lambda pk, lg, j: mujoco_log_row(pk, lg, j)
    if _is(pk, PaperKernel):
        return lambda pk, lg, j: None


# Python entry points of the plants' own step methods (the same functions as the loop's).


@njit(cache=True)
def step_actuators(pk, servo, push, speed):
    """`apply_actuators`, then `advance` (a plant's ``step`` with an actuator command);
    returns (command code, status, physics step)."""
    code = apply_actuators(pk, servo, push, speed)
    if code != 0:
        return code, OK, 0
    status, sub = advance(pk)
    return 0, status, sub


@njit(cache=True)
def step_wrench(pk, wrench):
    """`apply_wrench`, then `advance`; returns (command code, status, physics step)."""
    code = apply_wrench(pk, wrench)
    if code != 0:
        return code, OK, 0
    status, sub = advance(pk)
    return 0, status, sub


@njit(cache=True)
def update_forces(pk):
    """`before_substep` alone (the applied forces for the coming physics step); returns
    whether contacts are possible in it."""
    return before_substep(pk)


@njit(cache=True)
def mujoco_state(pk):
    """Recompute the state vector and the spinning rotors' thrusts from qpos, qvel (after a
    direct write of the state); returns whether contacts are possible now."""
    state_vector(pk.free_qpos, pk.free_qvel, pk.state)
    rotor_thrusts(pk, True)
    return contact_needed(pk, False)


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
