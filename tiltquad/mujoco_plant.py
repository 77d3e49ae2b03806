"""The MuJoCo plant: ``models/tiltquad.xml`` behind the `tiltquad.plants.Plant` interface.

`MujocoPlant` simulates the tilting quadcopter of the paper's Sect. 2 in MuJoCo and reports the
state of eq. (3) (xi, xi_dot, eta, eta_dot, omega_b). The paper's "unknown" terms of Tables 1 and
2 are added the way `PaperPlant` adds them, so the two plants agree where they should (issue 3,
acceptance 4):

* aerodynamic damping, through ``data.xfrc_applied`` on the core body (world frame, at its centre
  of mass ``xipos``): the body-frame torque tau_f^b = -g(t) |omega_b| omega_b turned to the world
  frame, and the world-frame force F_f = -d(t) |xi_dot| xi_dot (EQUATIONS.md Open point 3);
* the time-varying inertia of Table 1, written to ``model.body_inertia`` of the core before every
  physics step (frozen inertia, Open point 9): core = I_v(t) - (I_v(0) - I_core(0)), so that the
  whole vehicle's inertia at zero tilt is I_v(t) with or without massive rotor groups.

Mid-step evaluation. MuJoCo holds ``xfrc_applied`` and ``body_inertia`` constant over a physics
step (all four RK4 stages), while `PaperPlant` evaluates damping and inertia at every RK4 stage
and holds the wrench constant in the *body* frame. A value taken at the start of the step would
act like a delay of half a step: a first-order error, measured 1.2e-3 m and 1.6e-4 rad over the
2 s cross-check. So every held quantity is evaluated at the middle of the step, t + h/2, with the
state predicted there: omega_b and xi_dot extrapolated with the acceleration of the previous
step, and the attitude turned by the half-step rotation (omega_b h/2 + omega_b_dot h^2/8, body
frame) for the body-to-world rotation of body-frame vectors. The held values are then the step
averages to O(h^2) and the plant matches `PaperPlant` to about 3e-6 rad and 1.5e-5 m over the
2 s cross-check (falling 4x when h is halved; docs/model.md). Damping and inertia are updated
before every physics substep, not only every control step.

Two command modes (`MujocoPlant.step`):

* `ActuatorCommand` (servo angles, push angles, rotor speeds): written to the position actuators
  ``servo{i}``, ``push{i}`` and, as thrust k_f omega^2 clipped to [0, T_max], to the lagged rotor
  actuators ``thrust{i}``. The real vehicle: servo dynamics, rotor lag, moving rotor groups.
* `tiltquad.state.Wrench` (body force u and body torque tau_b about the centre of mass): an ideal
  body wrench added to the damping in ``xfrc_applied``; all thrusts (commands and activations)
  are zero and the gimbals are held at zero tilt by their servos. For cross-checks against
  `PaperPlant` and for controller development without allocation.

Faults (`tiltquad.faults`, driven by `tiltquad.sim.simulate`): `MujocoPlant.fail_rotor` forces a
rotor's thrust command and lagged thrust to 0 from now on, `MujocoPlant.stick_joint` holds a
hinge's position command at the angle the joint has now, and `MujocoPlant.set_external_force`
adds a world-frame force at the core's centre of mass (a gust) to ``xfrc_applied`` at every
physics substep. `reset` clears them all. No command reaches ``data.ctrl`` unless it is finite
(`ValueError` naming the field otherwise).

Invalid physics raises `PhysicsError` (as dm_control does): MuJoCo resets the data when qpos,
qvel or qacc turn non-finite, which the plant detects after every physics step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from . import frames
from .model import (
    CORE_BODY,
    load_model,
    rotor_geometry,
    thrust_vectors_from_angles,
    vehicle_params,
    wrench_map,
)
from .state import State, VehicleParams, Wrench
from .uncertainty import Sinusoids, Uncertainty

__all__ = ["ActuatorCommand", "MujocoPlant", "NonFiniteCommandError", "PhysicsError"]

FLOOR_GEOM = "floor"
"""Name of the floor geom of ``models/scene.xml`` (used by `MujocoPlant.touching_floor`)."""

# Warnings after which MuJoCo resets the data (mj_checkPos / mj_checkVel / mj_checkAcc).
_DIVERGENCE = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


class PhysicsError(RuntimeError):
    """The MuJoCo simulation became invalid (non-finite or huge qpos, qvel or qacc).

    Attributes:
        t: simulation time of the failed physics step, s.
        cause: what MuJoCo reported, e.g. ``"BADQACC at dof 3 (root)"``.
    """

    def __init__(self, t: float, cause: str) -> None:
        super().__init__(f"MuJoCo physics became invalid at t = {t:.6f} s: {cause}")
        self.t = t
        self.cause = cause


class NonFiniteCommandError(ValueError):
    """A command that would write NaN or inf into ``data.ctrl`` was refused (nothing was
    written); the message names the field."""


@dataclass(frozen=True)
class ActuatorCommand:
    """Commands for the real actuators of the vehicle (n rotor groups, n = 4).

    Attributes:
        servo: servo hinge angles alpha_i, shape (n,), rad (clamped by MuJoCo to the actuator
            ctrlrange [-pi/2, pi/2]).
        push: push hinge angles beta_i, shape (n,), rad (clamped likewise).
        rotor_speed: rotor speeds omega_i >= 0, shape (n,), rad/s; the plant commands the
            thrust k_f omega_i^2, clipped to [0, T_max].

    The arrays are copied to read-only float arrays.

    Raises:
        ValueError: a field is not a finite 1-D array (the message names the field), the three
            lengths differ, or a rotor speed is negative.
    """

    servo: np.ndarray
    push: np.ndarray
    rotor_speed: np.ndarray

    def __post_init__(self) -> None:
        isfinite = math.isfinite
        for name in ("servo", "push", "rotor_speed"):
            raw = getattr(self, name)
            try:
                value = np.array(raw, dtype=float)
            except (TypeError, ValueError) as err:
                raise ValueError(f"ActuatorCommand.{name} is not numeric: {raw!r}") from err
            if value.ndim != 1:
                raise ValueError(
                    f"ActuatorCommand.{name} must be 1-D (one value per rotor), got shape "
                    f"{value.shape}"
                )
            listed = value.tolist()  # scalar checks: numpy reductions cost ~3 us each
            if not all(map(isfinite, listed)):
                raise ValueError(f"ActuatorCommand.{name} must be finite, got {value}")
            if name == "rotor_speed" and listed and min(listed) < 0:
                raise ValueError(f"ActuatorCommand.rotor_speed must be >= 0 (rad/s), got {value}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if not len(self.servo) == len(self.push) == len(self.rotor_speed):
            raise ValueError(
                "ActuatorCommand fields differ in length: servo "
                f"{len(self.servo)}, push {len(self.push)}, rotor_speed {len(self.rotor_speed)}"
            )


def _columns(s: Sinusoids) -> tuple[tuple[float, float, float, float], ...]:
    """Per axis (mean, amplitude, omega, phase) as Python floats, for scalar hot-path code."""
    return tuple(
        tuple(float(v) for v in axis) for axis in zip(s.mean, s.amplitude, s.omega, s.phase)
    )


def _slice_or_index(index: np.ndarray) -> slice | np.ndarray:
    """A slice when ``index`` is a run of consecutive ids (a view: cheaper to write), else the
    index array itself."""
    index = np.asarray(index)
    if len(index) and np.all(np.diff(index) == 1):
        return slice(int(index[0]), int(index[-1]) + 1)
    return index


class MujocoPlant:
    """The tiltquad MuJoCo model as a `tiltquad.plants.Plant` (see the module docstring).

    Args:
        model: a compiled tiltquad model; the plant owns it from now on (it writes
            ``body_inertia`` of the core). Default: ``load_model(massless_tilt=massless_tilt,
            scene=scene)``.
        massless_tilt: load the variant whose tilt assemblies carry no mass (for the cross-check
            against `PaperPlant`). Only with ``model=None``.
        uncertainty: the true time-varying damping and inertia; default Tables 1 and 2.
            ``Uncertainty.constant_inertia()`` keeps the inertia at its nominal value (no
            ``body_inertia`` writes), ``Uncertainty.none()`` also removes the damping.
        dt: control period, s; an integer multiple of the model's ``opt.timestep``.
        scene: load ``scene.xml`` (with the floor 1.5 m below the origin) rather than the
            vehicle alone. Only with ``model=None``.
        xi0: initial position of the centre of mass, world frame, shape (3,), m (default 0).
        eta0: initial ZYX Euler angles, shape (3,), rad (default 0). Velocities start at zero,
            the gimbals at zero tilt and the rotors at hover thrust (settled lag).
        strict: also raise `PhysicsError` on any other new MuJoCo warning (contact buffer full,
            bad inertia, bad ctrl ...) after each physics step, as dm_control does; costs about
            13 us per physics step. Divergence always raises.

    Attributes:
        dt: control period, s.
        timestep: physics step h = ``model.opt.timestep``, s.
        n_substeps: physics steps per control step, dt / h.
        params: nominal mass, zero-tilt inertia and gravity from the compiled model.
        uncertainty: the true time-varying parameters.
        model, data: the MuJoCo model and data (for viewers, renderers and loggers).
        geometry: the rotor geometry (`tiltquad.model.RotorGeometry`).
        core_id: id of the core body ``tiltquad``.

    Raises:
        ValueError: dt is not a positive integer multiple of the timestep (the message names
            both); ``model`` given together with ``massless_tilt=True`` (``scene`` is ignored
            then); the model has no free joint on the core; the inertia varies but the core
            body's inertia is not diagonal in its frame or the body is "simple" (runtime
            inertia writes ignored).
    """

    def __init__(
        self,
        model: mujoco.MjModel | None = None,
        *,
        massless_tilt: bool = False,
        uncertainty: Uncertainty | None = None,
        dt: float = 1e-3,
        scene: bool = True,
        xi0: np.ndarray | None = None,
        eta0: np.ndarray | None = None,
        strict: bool = False,
    ) -> None:
        if model is None:
            model = load_model(massless_tilt=massless_tilt, scene=scene)
        elif massless_tilt:
            raise ValueError(
                "massless_tilt applies only when the plant loads the model (model=None); "
                "pass load_model(massless_tilt=True) instead"
            )
        self.model = m = model
        self.data = d = mujoco.MjData(m)
        self.uncertainty = unc = uncertainty if uncertainty is not None else Uncertainty()
        self.strict = bool(strict)

        # Control period: an integer number of physics steps.
        h = float(m.opt.timestep)
        ratio = dt / h if dt > 0 else 0.0
        n_sub = round(ratio)
        if not (math.isfinite(ratio) and n_sub >= 1 and abs(ratio - n_sub) <= 1e-9 * n_sub):
            raise ValueError(
                f"control period dt = {dt!r} s must be a positive integer multiple of the "
                f"model timestep {h!r} s"
            )
        self.dt = float(dt)
        self.timestep = h
        self.n_substeps = int(n_sub)

        # Names resolved to indices once (dm_control style).
        self.geometry = geo = rotor_geometry(m)
        self.core_id = core = geo.body_id
        jnt = m.body_jntadr[core]
        if jnt < 0 or m.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"body {CORE_BODY!r} must have a free joint as its first joint")
        qadr, vadr = int(m.jnt_qposadr[jnt]), int(m.jnt_dofadr[jnt])
        self._root_qposadr, self._root_dofadr = qadr, vadr
        self.params: VehicleParams = vehicle_params(m)
        self._n = n = geo.n_rotors
        self._kf = geo.kf
        self._thrust_max = geo.thrust_max.copy()
        self._thrust_max_list = self._thrust_max.tolist()
        self._hover_thrust = min(
            float(self.params.mass * np.linalg.norm(self.params.gravity) / n),
            float(self._thrust_max.min()),
        )
        self._wrench_map = wrench_map(geo)
        self._thrust_act = _slice_or_index(geo.thrust_actuator_id)
        self._servo_act = _slice_or_index(geo.servo_actuator_id)
        self._push_act = _slice_or_index(geo.push_actuator_id)
        actadr = m.actuator_actadr[geo.thrust_actuator_id]
        if np.any(actadr < 0):
            raise ValueError("every thrust actuator must have an activation (the rotor lag)")
        self._thrust_actadr = _slice_or_index(actadr)
        order = np.concatenate(
            [geo.thrust_actuator_id, geo.servo_actuator_id, geo.push_actuator_id]
        )
        whole = _slice_or_index(order)
        self._ctrl_all = d.ctrl[whole] if isinstance(whole, slice) else None
        self._servo_qposadr = geo.servo_qposadr.copy()
        self._push_qposadr = geo.push_qposadr.copy()
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
        self._vehicle_geom = m.body_rootid[m.geom_bodyid] == core

        # Cached views into MjData / MjModel for the hot path.
        self._qpos_free = d.qpos[qadr : qadr + 7]
        self._qvel_free = d.qvel[vadr : vadr + 6]
        self._quat_view = d.qpos[qadr + 3 : qadr + 7]
        self._xfrc = d.xfrc_applied[core]
        self._core_inertia_view = m.body_inertia[core]

        # Time-varying inertia: core = I_core(0) + variation(t), i.e. the whole vehicle's
        # zero-tilt inertia is I_v(t) = I_v(0) + variation(t) (docs/model.md).
        self._core_inertia0 = m.body_inertia[core].copy()
        var = unc.inertia_variation
        self._vary_inertia = bool(np.any(np.asarray(var.mean) != 0)
                                  or np.any(np.asarray(var.amplitude) != 0))
        if self._vary_inertia:
            if np.abs(m.body_iquat[core] - [1, 0, 0, 0]).max() > 1e-12:
                raise ValueError(
                    f"the time-varying inertia needs the core body's principal axes to be its "
                    f"frame axes (iquat = 1 0 0 0), got iquat {m.body_iquat[core]}"
                )
            if m.body_simple[core]:
                raise ValueError(
                    f"body {CORE_BODY!r} is 'simple': MuJoCo would ignore runtime inertia writes"
                )
        self._inertia_cols = tuple(
            (i0, mu, a, w, ph)
            for i0, (mu, a, w, ph) in zip(self._core_inertia0.tolist(), _columns(var))
        )
        self._gdamp = _columns(unc.rot_damping)
        self._ddamp = _columns(unc.trans_damping)

        self._x0 = np.zeros(3) if xi0 is None else np.array(xi0, dtype=float).reshape(3)
        eta = np.zeros(3) if eta0 is None else np.array(eta0, dtype=float).reshape(3)
        self._quat0 = frames.euler_to_quat(eta)
        self.reset()

    # ----------------------------------------------------------------------------------------
    # Plant interface

    def reset(self) -> State:
        """Back to the initial state at t = 0: pose (xi0, eta0), zero velocities, gimbals at
        zero tilt (commanded 0), rotors at hover thrust m g / n with the lag settled (ctrl and
        activation), nominal inertia, no applied forces. Returns the state."""
        m, d = self.model, self.data
        self._core_inertia_view[:] = self._core_inertia0
        mujoco.mj_resetData(m, d)
        q = self._root_qposadr
        d.qpos[q : q + 3] = self._x0
        d.qpos[q + 3 : q + 7] = self._quat0
        d.ctrl[self._thrust_act] = self._hover_thrust
        d.act[self._thrust_actadr] = self._hover_thrust
        self._rotor_speed = np.full(self._n, math.sqrt(self._hover_thrust / self._kf))
        mujoco.mj_forward(m, d)
        self._steps = 0
        self._physics_steps = 0
        self._mode = "actuator"
        self._wrench = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._failed: PhysicsError | None = None
        self._warning_total = self._count_warnings() if self.strict else 0
        self._failed_rotors: tuple[int, ...] = ()
        self._stuck: dict[str, tuple[str, int, float]] = {}
        self._faulted = False
        self._gust = (0.0, 0.0, 0.0)
        return self.state

    # ----------------------------------------------------------------------------------------
    # Faults (tiltquad.faults)

    def fail_rotor(self, index: int) -> None:
        """Rotor ``index`` (0-based; MJCF ``thrust{index+1}``) produces no thrust from now on:
        its thrust command and its lagged thrust (the activation) are set to 0 at once and every
        later command's thrust for it is replaced by 0. Cleared by `reset`.

        Raises:
            ValueError: ``index`` is not a rotor index 0..n-1.
        """
        i = self._rotor_index(index)
        if i not in self._failed_rotors:
            self._failed_rotors = tuple(sorted(self._failed_rotors + (i,)))
        d = self.data
        d.ctrl[int(self.geometry.thrust_actuator_id[i])] = 0.0
        d.act[int(self.model.actuator_actadr[self.geometry.thrust_actuator_id[i]])] = 0.0
        speed = np.array(self._rotor_speed, dtype=float)
        speed[i] = 0.0
        self._rotor_speed = speed
        self._faulted = True

    def stick_joint(self, name: str) -> float:
        """Hinge ``name`` (``"servo{i}"`` or ``"push{i}"``, 1-based) holds the angle it has now:
        its position actuator's command is set to the measured joint angle and every later
        command for it is replaced by that angle. Cleared by `reset`. Returns the angle, rad.

        Raises:
            ValueError: no such hinge.
        """
        name = str(name)
        kind = "servo" if name.startswith("servo") else "push" if name.startswith("push") else ""
        try:
            i = int(name[len(kind):]) - 1 if kind else -1
        except ValueError:
            i = -1
        if not 0 <= i < self._n:
            raise ValueError(f"no hinge {name!r}: the hinges are servo1..{self._n}, "
                             f"push1..{self._n}")
        adr = (self._servo_qposadr if kind == "servo" else self._push_qposadr)[i]
        angle = float(self.data.qpos[adr])
        ids = self.geometry.servo_actuator_id if kind == "servo" else self.geometry.push_actuator_id
        self.data.ctrl[int(ids[i])] = angle
        self._stuck[name] = (kind, i, angle)
        self._faulted = True
        return angle

    def set_external_force(self, force: np.ndarray | tuple[float, float, float]) -> None:
        """An extra constant force (world frame, N) at the core's centre of mass from the next
        physics step on, added to ``xfrc_applied`` with the damping (a wind gust); (0, 0, 0)
        removes it. Cleared by `reset`.

        Raises:
            ValueError: not 3 finite numbers.
        """
        try:
            fx, fy, fz = (float(v) for v in force)
        except (TypeError, ValueError):
            raise ValueError(f"external force must be 3 numbers (N), got {force!r}") from None
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            raise ValueError(f"external force must be finite, got {force!r}")
        self._gust = (fx, fy, fz)

    @property
    def failed_rotors(self) -> tuple[int, ...]:
        """Failed rotors (0-based), sorted."""
        return self._failed_rotors

    @property
    def stuck_joints(self) -> dict[str, float]:
        """Stuck hinges and the angle each holds, rad."""
        return {name: angle for name, (_, _, angle) in self._stuck.items()}

    @property
    def external_force(self) -> tuple[float, float, float]:
        """The extra world-frame force (gust) applied now, N."""
        return self._gust

    def _rotor_index(self, index: int) -> int:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not (
            0 <= index < self._n
        ):
            raise ValueError(f"rotor index must be an integer in 0..{self._n - 1}, got {index!r}")
        return int(index)

    def set_state(
        self,
        xi: np.ndarray | None = None,
        xi_dot: np.ndarray | None = None,
        eta: np.ndarray | None = None,
        omega_b: np.ndarray | None = None,
    ) -> State:
        """Overwrite the core body's pose and velocity (each (3,), None keeps the current one):
        position xi (m) and velocity xi_dot (m/s) in the world frame, ZYX Euler angles eta
        (rad), body rates omega_b (rad/s). Time, gimbals and rotors are kept; the acceleration
        estimate of the mid-step prediction is cleared. Returns the new state."""
        for name, value in (("xi", xi), ("xi_dot", xi_dot), ("eta", eta), ("omega_b", omega_b)):
            if value is not None and not np.all(np.isfinite(np.asarray(value, dtype=float))):
                raise ValueError(f"set_state: {name} must be finite, got {value!r}")
        q, v = self._qpos_free, self._qvel_free
        if xi is not None:
            q[0:3] = xi
        if eta is not None:
            q[3:7] = frames.euler_to_quat(np.asarray(eta, dtype=float))
        if xi_dot is not None:
            v[0:3] = xi_dot
        if omega_b is not None:
            v[3:6] = omega_b
        self._acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        mujoco.mj_forward(self.model, self.data)
        return self.state

    @property
    def t(self) -> float:
        """Time of the current state, s (k dt after k control steps)."""
        return self._steps * self.dt

    @property
    def state(self) -> State:
        """The current `State`: xi = qpos[0:3], xi_dot = qvel[0:3] (world), eta = ZYX Euler
        angles of the core's quaternion, omega_b = qvel[3:6] (body), eta_dot = R1(eta)^-1
        omega_b (eq. 2)."""
        x, y, z, qw, qx, qy, qz = self._qpos_free.tolist()
        vx, vy, vz, p, q, r = self._qvel_free.tolist()
        # frames.quat_to_euler, inlined (the tests check the two agree).
        s = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * s, qx * s, qy * s, qz * s
        phi = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        theta = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx))))
        psi = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        sf, cf, ct = math.sin(phi), math.cos(phi), math.cos(theta)
        a = (sf * q + cf * r) / ct  # R1^-1 omega_b, eq. (2)
        return State(
            self._steps * self.dt,
            np.array((x, y, z)),
            np.array((vx, vy, vz)),
            np.array((phi, theta, psi)),
            np.array((p + a * math.sin(theta), cf * q - sf * r, a)),
            np.array((p, q, r)),
        )

    def step(self, command: ActuatorCommand | Wrench) -> State:
        """Apply ``command`` over one control period (n_substeps physics steps); returns the
        new state.

        Args:
            command: an `ActuatorCommand` (the real actuators) or a `Wrench` (an ideal body
                wrench, rotors off, gimbals held at zero); see the module docstring.

        Raises:
            ValueError: a command field is not finite or has the wrong length (the message
                names it; a non-finite value is refused as `NonFiniteCommandError` and nothing
                is written to ``data.ctrl``).
            TypeError: ``command`` is neither.
            PhysicsError: MuJoCo reported a diverged state (then call `reset`); with
                ``strict``, any new MuJoCo warning.
        """
        if self._failed is not None:
            raise PhysicsError(self._failed.t, f"{self._failed.cause}; call reset() first")
        if isinstance(command, Wrench):
            self._set_wrench(command)
        elif isinstance(command, ActuatorCommand):
            self._set_actuators(command)
        else:
            raise TypeError(
                f"command must be an ActuatorCommand or a Wrench, got {type(command).__name__}"
            )
        m, d, h = self.model, self.data, self.timestep
        qvel_free, update, mj_step = self._qvel_free, self.update_applied_forces, mujoco.mj_step
        inv_h = 1.0 / h
        for _ in range(self.n_substeps):
            a0, a1, a2, a3, a4, a5 = update()
            t_end = (self._physics_steps + 1) * h
            mj_step(m, d)
            self._physics_steps += 1
            b0, b1, b2, b3, b4, b5 = qvel_free.tolist()
            # MuJoCo resets the data (time 0) on a bad qpos/qvel/qacc; with autoreset
            # disabled the state goes non-finite instead.
            if abs(d.time - t_end) > 0.5 * h or not math.isfinite(b0 + b1 + b2 + b3 + b4 + b5):
                self._fail(t_end - h)
            if self.strict and self._count_warnings() != self._warning_total:
                self._fail(t_end - h, strict=True)
            self._acc = ((b0 - a0) * inv_h, (b1 - a1) * inv_h, (b2 - a2) * inv_h,
                         (b3 - a3) * inv_h, (b4 - a4) * inv_h, (b5 - a5) * inv_h)
        self._steps += 1
        return self.state

    # ----------------------------------------------------------------------------------------
    # The applied forces (damping, ideal wrench) and the inertia

    def update_applied_forces(self) -> list[float]:
        """Write ``xfrc_applied`` of the core body and, if the inertia varies, its
        ``body_inertia`` for the coming physics step [t, t + h]; `step` calls it before every
        physics step. Returns the free joint's current qvel (6 values) it started from.

        Everything is evaluated at the mid-step time t + h/2 with the state predicted there
        (module docstring): omega_m = omega_b + (h/2) a_omega, v_m = xi_dot + (h/2) a_v (a: the
        accelerations of the previous physics step, 0 after `reset`), and the body-to-world
        rotation R_m of the quaternion turned by omega_b h/2 + a_omega h^2/8 (body frame).
        Then, with the ideal wrench (u, tau_b) (zero in actuator mode):

            xfrc_applied[core] = [R_m u + F_f(v_m, d(t + h/2)) + F_gust,
                                  R_m (tau_b + tau_f^b(omega_m, g(t + h/2)))]
            body_inertia[core] = I_core(0) + variation(t + h/2)
        """
        h = self.timestep
        half = 0.5 * h
        t = (self._physics_steps + 0.5) * h
        qw, qx, qy, qz = self._quat_view.tolist()
        vel = self._qvel_free.tolist()
        vx, vy, vz, p, q, r = vel
        avx, avy, avz, ap, aq, ar = self._acc
        sin = math.sin
        # Mid-step velocities.
        vx, vy, vz = vx + half * avx, vy + half * avy, vz + half * avz
        pm, qm, rm = p + half * ap, q + half * aq, r + half * ar
        # Mid-step attitude: q (x) exp(theta / 2), theta = omega h/2 + omega_dot h^2/8 (body).
        c2 = 0.125 * h * h
        tx, ty, tz = half * p + c2 * ap, half * q + c2 * aq, half * r + c2 * ar
        angle = math.sqrt(tx * tx + ty * ty + tz * tz)
        if angle > 1e-300:
            k = sin(0.5 * angle) / angle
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
        ux, uy, uz, cx, cy, cz = self._wrench
        (g0, ga0, gw0, gp0), (g1, ga1, gw1, gp1), (g2, ga2, gw2, gp2) = self._gdamp
        cx -= (g0 + ga0 * sin(gw0 * t + gp0)) * abs(pm) * pm
        cy -= (g1 + ga1 * sin(gw1 * t + gp1)) * abs(qm) * qm
        cz -= (g2 + ga2 * sin(gw2 * t + gp2)) * abs(rm) * rm
        # World-frame force: R u + F_f = -d |xi_dot| xi_dot (Table 2).
        (d0, da0, dw0, dp0), (d1, da1, dw1, dp1), (d2, da2, dw2, dp2) = self._ddamp
        gx, gy, gz = self._gust  # external force (a gust), world frame
        self._xfrc[:] = (
            r00 * ux + r01 * uy + r02 * uz - (d0 + da0 * sin(dw0 * t + dp0)) * abs(vx) * vx + gx,
            r10 * ux + r11 * uy + r12 * uz - (d1 + da1 * sin(dw1 * t + dp1)) * abs(vy) * vy + gy,
            r20 * ux + r21 * uy + r22 * uz - (d2 + da2 * sin(dw2 * t + dp2)) * abs(vz) * vz + gz,
            r00 * cx + r01 * cy + r02 * cz,
            r10 * cx + r11 * cy + r12 * cz,
            r20 * cx + r21 * cy + r22 * cz,
        )
        if self._vary_inertia:
            self._core_inertia_view[:] = [
                i0 + mu + a * sin(w * t + ph) for i0, mu, a, w, ph in self._inertia_cols
            ]
        return vel

    def core_inertia(self, t: float) -> np.ndarray:
        """The core body's principal inertia the plant writes for mid-step time t, (3,),
        kg m^2: I_core(0) + variation(t), i.e. I_v(t) - (I_v(0) - I_core(0))."""
        if not self._vary_inertia:
            return self._core_inertia0.copy()
        return self._core_inertia0 + self.uncertainty.inertia_variation(t)

    # ----------------------------------------------------------------------------------------
    # Commands

    def _set_wrench(self, command: Wrench) -> None:
        isfinite = math.isfinite
        values = []
        for name in ("force", "torque"):
            raw = getattr(command, name)
            try:
                x, y, z = raw.tolist() if type(raw) is np.ndarray else (float(v) for v in raw)
                if not (isfinite(x) and isfinite(y) and isfinite(z)):
                    raise ValueError("not finite")
            except (TypeError, ValueError) as err:
                raise ValueError(f"Wrench.{name} must be 3 finite numbers, got {raw!r}") from err
            values += (x, y, z)
        if self._mode != "wrench":
            d = self.data
            d.ctrl[self._thrust_act] = 0.0
            d.act[self._thrust_actadr] = 0.0
            d.ctrl[self._servo_act] = 0.0
            d.ctrl[self._push_act] = 0.0
            self._rotor_speed = np.zeros(self._n)
            self._mode = "wrench"
        self._wrench = tuple(values)

    def _set_actuators(self, command: ActuatorCommand) -> None:
        n = self._n
        servo, push, speed = command.servo, command.push, command.rotor_speed
        if not len(servo) == len(push) == len(speed) == n:
            name = next(k for k, v in zip(("servo", "push", "rotor_speed"), (servo, push, speed))
                        if len(v) != n)
            raise ValueError(
                f"ActuatorCommand.{name} has {len(getattr(command, name))} values, the model "
                f"has {n} rotors"
            )
        kf = self._kf
        speed_l = speed.tolist()
        thrust = [min(kf * w * w, t_max) for w, t_max in zip(speed_l, self._thrust_max_list)]
        servo_l, push_l = servo.tolist(), push.tolist()
        if self._faulted:
            speed = self._apply_faults(thrust, servo_l, push_l, speed)
        values = thrust + servo_l + push_l
        # ActuatorCommand checks finiteness when built; this guard is the last line before
        # data.ctrl (one sum: NaN and inf propagate into it; an infinite speed would be
        # clipped to T_max silently, so the speeds are summed too).
        if not math.isfinite(sum(values) + sum(speed_l)):
            self._reject(speed_l, servo_l, push_l)
        if self._ctrl_all is not None:  # thrust, servo, push actuators consecutive: one write
            self._ctrl_all[:] = values
        else:
            ctrl = self.data.ctrl
            ctrl[self._thrust_act] = thrust
            ctrl[self._servo_act] = servo_l
            ctrl[self._push_act] = push_l
        self._rotor_speed = speed
        if self._mode != "actuator":
            self._wrench = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self._mode = "actuator"

    def _apply_faults(self, thrust: list[float], servo: list[float], push: list[float],
                      speed: np.ndarray) -> np.ndarray:
        if self._failed_rotors:
            speed = np.array(speed, dtype=float)
            for i in self._failed_rotors:
                thrust[i] = 0.0
                speed[i] = 0.0
        for kind, i, angle in self._stuck.values():
            (servo if kind == "servo" else push)[i] = angle
        return speed

    @staticmethod
    def _reject(speed: list[float], servo: list[float], push: list[float]) -> None:
        for name, values in (("rotor_speed", speed), ("servo", servo), ("push", push)):
            if not all(map(math.isfinite, values)):
                raise NonFiniteCommandError(
                    f"non-finite {name} command {values} refused: nothing was written to "
                    "data.ctrl")

    def hover_command(self) -> ActuatorCommand:
        """Untilted gimbals and every rotor at the hover speed sqrt(m g / (n k_f))."""
        speed = math.sqrt(self._hover_thrust / self._kf)
        return ActuatorCommand(np.zeros(self._n), np.zeros(self._n), np.full(self._n, speed))

    @property
    def mode(self) -> str:
        """``"actuator"`` or ``"wrench"``: the kind of the last command (``"actuator"`` after
        `reset`, with the rotors at hover thrust)."""
        return self._mode

    # ----------------------------------------------------------------------------------------
    # What a logger needs

    @property
    def quat(self) -> np.ndarray:
        """Orientation of the core body, MuJoCo quaternion (w, x, y, z), body to world, (4,)."""
        return self._qpos_free[3:7].copy()

    @property
    def servo(self) -> np.ndarray:
        """Measured servo hinge angles, (n,), rad."""
        return self.data.qpos[self._servo_qposadr]

    @property
    def push(self) -> np.ndarray:
        """Measured push hinge angles, (n,), rad."""
        return self.data.qpos[self._push_qposadr]

    @property
    def thrust(self) -> np.ndarray:
        """Actual rotor thrusts (the lagged actuator activations), (n,), N."""
        return self.data.act[self._thrust_actadr].copy()

    @property
    def thrust_command(self) -> np.ndarray:
        """Commanded rotor thrusts (the thrust actuators' ctrl), (n,), N."""
        return self.data.ctrl[self._thrust_act].copy()

    @property
    def rotor_speed(self) -> np.ndarray:
        """Commanded rotor speeds, (n,), rad/s (zero in ideal-wrench mode)."""
        return np.array(self._rotor_speed, dtype=float)

    def achieved_wrench(self) -> np.ndarray:
        """The body wrench [u; tau_b] (6,) acting on the vehicle from its actuation at the
        current state, body frame, torque about the centre of mass (N, N m).

        Actuator mode: A f with f the thrust vectors of the measured gimbal angles and the
        actual (lagged) thrusts (`tiltquad.model.wrench_map`; equals MuJoCo's
        ``qfrc_actuator`` of the free joint in the body frame). Ideal-wrench mode: the
        commanded wrench itself. Damping is not included.
        """
        if self._mode == "wrench":
            return np.array(self._wrench)
        f = thrust_vectors_from_angles(self.geometry, self.servo, self.push, self.thrust)
        return self._wrench_map @ f.ravel()

    def touching_floor(self) -> bool:
        """Whether any vehicle geom is in contact with the floor (False without a floor).
        The contacts are those MuJoCo found at its last collision pass (the last RK4 stage)."""
        d = self.data
        if self._floor < 0 or d.ncon == 0:
            return False
        geom = d.contact.geom[: d.ncon]
        a, b = geom[:, 0], geom[:, 1]
        return bool(np.any(((a == self._floor) & self._vehicle_geom[b])
                           | ((b == self._floor) & self._vehicle_geom[a])))

    def warnings(self) -> dict[str, int]:
        """MuJoCo's warning counts since `reset`, by name without the ``mjWARN_`` prefix
        (e.g. ``{"CONTACTFULL": 3}``); only warnings that occurred."""
        out = {}
        for i, stat in enumerate(self.data.warning):
            if stat.number:
                out[mujoco.mjtWarning(i).name.removeprefix("mjWARN_")] = int(stat.number)
        return out

    def _count_warnings(self) -> int:
        return sum(int(stat.number) for stat in self.data.warning)

    def _fail(self, t: float, strict: bool = False) -> None:
        m, d = self.model, self.data
        causes = []
        kinds = [mujoco.mjtWarning(i) for i in range(len(d.warning))] if strict else _DIVERGENCE
        for kind in kinds:
            stat = d.warning[int(kind)]
            if stat.number:
                what = f"{kind.name.removeprefix('mjWARN_')} x{stat.number}"
                if kind in _DIVERGENCE:
                    index = stat.lastinfo
                    if kind == mujoco.mjtWarning.mjWARN_BADQPOS:
                        joint = int(np.searchsorted(m.jnt_qposadr, index, side="right") - 1)
                        what += f" at qpos[{index}]"
                    else:
                        joint = int(m.dof_jntid[index]) if 0 <= index < m.nv else -1
                        what += f" at dof {index}"
                    if joint >= 0:
                        what += f" ({m.joint(joint).name})"
                causes.append(what)
        if not causes:
            causes.append("non-finite state")
        if not strict:
            causes.append("MuJoCo reset the data")
        self._failed = PhysicsError(t, "; ".join(causes))
        raise self._failed
