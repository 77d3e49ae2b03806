"""The MuJoCo plant: ``models/tiltquad.xml`` behind the `tiltquad.plants.Plant` protocol.

`MujocoPlant` simulates the tilting quadcopter of the paper's Sect. 2 in MuJoCo and reports the
state of eq. (3) (xi, xi_dot, eta, eta_dot, omega_b). The paper's "unknown" terms of Tables 1 and
2 are added the way `PaperPlant` adds them, so the two plants agree where they should (the
cross-check of docs/model.md):

* aerodynamic damping, through ``data.xfrc_applied`` on the core body (world frame, at its centre
  of mass ``xipos``): the body-frame torque tau_f^b = -g(t) |omega_b| omega_b turned to the world
  frame, and the world-frame force F_f = -d(t) |xi_dot| xi_dot (Open point 3 of
  docs/paper.md);
* the time-varying inertia of Table 1, written to ``model.body_inertia`` of the core before every
  physics step (frozen inertia, Open point 9): core = I_v(t) - (I_v(0) - I_core(0)), so that the
  whole vehicle's inertia at zero tilt is I_v(t) with or without massive rotor groups.

Mid-step evaluation. MuJoCo holds ``xfrc_applied`` and ``body_inertia`` constant over a physics step
(all four RK4 stages), while `PaperPlant` evaluates damping and inertia at every RK4 stage and holds
the wrench constant in the *body* frame. A value taken at the start of the step would act like a
delay of half a step, a first-order error. So every held quantity is evaluated at the middle of the
step, t + h/2, with the state predicted there: omega_b and xi_dot extrapolated with the acceleration
of the previous step, and the attitude turned by the half-step rotation
(omega_b h/2 + omega_b_dot h^2/8, body frame) for the body-to-world rotation of body-frame vectors.
The held values are then the step averages to O(h^2), and so is the difference from `PaperPlant`
(docs/model.md gives the numbers). Damping and inertia are updated before every physics substep, not
only every control step.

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

Speed (none of it changes the trajectory, tests/test_mujoco_plant.py):

* a plant that loads its model itself (or ``physics_only=True``) steps the model's
  physics-only twin (`tiltquad.model.physics_model`: the visual-only geoms, materials and
  textures discarded; no sensors): ``model`` is then that twin and ``render_model`` the
  complete model, for viewers and renderers (`MujocoPlant.render_data`);
* contact detection runs only in physics steps where a collision geom can reach a floor
  plane (``mjDSBL_CONTACT`` otherwise; `MujocoPlant.forward`);
* every per-step computation around ``mj_step`` (commands, mid-step forces, checks, state) is a
  compiled kernel of `tiltquad.plants.kernels`, which the flight loop calls on the plant's
  `MujocoPlant.kernel`: the plant's own `step` runs the same kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from .. import frames
from .._native import (
    BoundKernel,
    Callback,
    compiled_step_matches,
    disableflags_view,
    mj_step_address,
)
from ..model import (
    CORE_BODY,
    INTEGRATORS,
    load_model,
    physics_model,
    rotor_geometry,
    set_integrator,
    thrust_vectors_from_angles,
    vehicle_params,
    wrench_map,
)
from ..state import State, VehicleParams, Wrench, state_from_vector
from ..uncertainty import Sinusoids, Uncertainty
from . import kernels as kern
from .contact import floor_planes
from .paper import initial_vector

__all__ = ["ActuatorCommand", "MujocoPlant", "NonFiniteCommandError", "PhysicsError"]

FLOOR_GEOM = "floor"
"""Name of the floor geom of ``models/scene.xml`` (used by `MujocoPlant.touching_floor`)."""

# Warnings after which MuJoCo resets the data (mj_checkPos / mj_checkVel / mj_checkAcc).
_DIVERGENCE = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)
_NO_CONTACT = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
_CALLBACK_GETTERS: list = []


def _mujoco_callbacks() -> bool:
    """Whether any of MuJoCo's global ``mjcb_*`` callbacks is installed (then every physics
    step goes through the bindings, which run them safely)."""
    if not _CALLBACK_GETTERS:
        _CALLBACK_GETTERS.extend(getattr(mujoco, name) for name in dir(mujoco)
                                 if name.startswith("get_mjcb_"))
    return any(get() is not None for get in _CALLBACK_GETTERS)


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


@dataclass(frozen=True, init=False)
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

    def __init__(self, servo: np.ndarray, push: np.ndarray, rotor_speed: np.ndarray) -> None:
        # Built once per control step, so the common case is fast (a third of the generic
        # path): three 1-D arrays packed and checked by one compiled call into one read-only
        # float array whose thirds become the fields, written straight into __dict__ (what
        # the frozen dataclass __init__ does through object.__setattr__). Anything else, or a
        # value that fails a check, goes through _validate for the exact message.
        packed = None
        if (type(servo) is np.ndarray and type(push) is np.ndarray
                and type(rotor_speed) is np.ndarray
                and servo.ndim == 1 and push.ndim == 1 and rotor_speed.ndim == 1):
            try:
                packed = kern.pack_command(servo, push, rotor_speed)
            except Exception:  # a dtype numba cannot type (object, complex ...)
                packed = None
        fields = self.__dict__
        if packed is None or not len(packed):
            fields["servo"], fields["push"], fields["rotor_speed"] = servo, push, rotor_speed
            self._validate()
            return
        n = len(servo)
        packed.setflags(write=False)
        fields["servo"] = packed[:n]
        fields["push"] = packed[n : 2 * n]
        fields["rotor_speed"] = packed[2 * n :]

    def _validate(self) -> None:
        """Field by field: convert, check and name the first bad field."""
        isfinite = math.isfinite
        for name in ("servo", "push", "rotor_speed"):
            raw = getattr(self, name)
            if np.asarray(raw).dtype.kind == "c":  # np.array(..., float) drops the imaginary part
                raise ValueError(f"ActuatorCommand.{name} must be real, got {raw!r}")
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


def _columns(s: Sinusoids) -> np.ndarray:
    """Per axis (mean, amplitude, omega, phase), shape (3, 4)."""
    return np.array([s.mean, s.amplitude, s.omega, s.phase], dtype=float).T


class MujocoPlant:
    """The tiltquad MuJoCo model as a `tiltquad.plants.Plant` (see the module docstring).

    Args:
        model: a compiled tiltquad model; the plant steps it (``plant.model is model``) and
            owns it from now on (it writes ``body_inertia`` of the core), unless
            ``physics_only=True``. Default: ``load_model(variant=variant, scene=scene)`` and its
            physics-only twin.
        variant: the model variant the plant loads (`tiltquad.model.VARIANTS`): ``"realistic"``
            (default: servos with speed and torque limits, spinning propellers, the lag on the
            rotor speed) or ``"ideal"`` (massless tilt groups, no spin inertia, ideal servos,
            the lag on the thrust: for the cross-check against `PaperPlant`). Only with
            ``model=None``.
        massless_tilt: another name of ``variant="ideal"`` (True). Only with ``model=None``.
        uncertainty: the true time-varying damping and inertia; default Tables 1 and 2.
            ``Uncertainty.constant_inertia()`` keeps the inertia at its nominal value (no
            ``body_inertia`` writes), ``Uncertainty.none()`` also removes the damping.
        dt: control period, s; an integer multiple of the model's ``opt.timestep``.
        scene: load ``scene.xml`` (with the floor 1.5 m below the origin) rather than the
            vehicle alone. Only with ``model=None``.
        xi0: initial position of the centre of mass, world frame, shape (3,), finite, m
            (default 0).
        eta0: initial ZYX Euler angles, shape (3,), finite, rad (default 0). Velocities start
            at zero, the gimbals at zero tilt and the rotors at hover thrust (settled lag).
        strict: also raise `PhysicsError` on any other new MuJoCo warning (contact buffer full,
            bad inertia, bad ctrl ...) after each physics step, as dm_control does. Divergence
            always raises.
        physics_only: step the physics-only twin of the model
            (`tiltquad.model.physics_model`: no visual-only geoms; same trajectory, faster)
            when there is one. None (default): only when the plant loads the model itself.
            True: also for a ``model`` passed in that came unmodified from `load_model`; it
            then stays untouched as ``render_model`` and must not be used with ``data``.
            False: never (``model`` = ``render_model``; for checks).
        gate_contacts: detect contacts only in physics steps where the vehicle can reach a
            floor plane (default; `forward`). False keeps contact detection on in every step
            (same trajectory, slower: for checks).
        integrator: the MuJoCo integrator ``model`` steps with (`tiltquad.model.INTEGRATORS`):
            None (default) keeps the model's own, RK4 at 1 ms for the package's models;
            ``"implicitfast"`` (or ``"implicit"``, ``"euler"``) trades accuracy for a cheaper
            physics step (docs/model.md, "Integrator"). Set on the model the plant steps.

    Attributes:
        dt: control period, s.
        timestep: physics step h = ``model.opt.timestep``, s.
        n_substeps: physics steps per control step, dt / h.
        params: nominal mass, zero-tilt inertia and gravity from the compiled model.
        uncertainty: the true time-varying parameters.
        model, data: the MuJoCo model the plant steps and its data: the physics-only twin (no
            visual-only geoms, materials or textures; every body, joint, actuator, site,
            sensor, camera and light id as in ``render_model``) when the plant loaded the
            model itself or ``physics_only=True``, else the model passed in. The twin
            computes no sensors (``mjDSBL_SENSOR``: `render_data` has them). The model's
            ``opt.disableflags`` carries ``mjDSBL_CONTACT`` while the vehicle is far from the
            floor: after writing ``data.qpos`` yourself call `forward`, not ``mj_forward``.
        render_model: the complete model (the one passed or loaded), for viewers, renderers
            and loggers: use it with `render_data`, never with ``data`` (unless it is
            ``model``).
        geometry: the rotor geometry (`tiltquad.model.RotorGeometry`).
        core_id: id of the core body ``tiltquad``.
        contact_gating: whether contact detection is gated (False when ``gate_contacts`` is
            False, the model disables contacts itself, or it has other colliders than static
            planes, explicit pairs, flexes or possibly self-colliding vehicle geoms).
        kernel: the `tiltquad.plants.kernels.MujocoKernel` the flight loop steps (views of
            ``data`` and ``model``; the plant's own methods run the same kernels).

    Raises:
        TypeError: ``model`` is not None or a ``mujoco.MjModel`` (a path: load it with
            `tiltquad.model.load_model`); ``xi0`` or ``eta0`` is not real numbers.
        ValueError: ``xi0`` or ``eta0`` is not of shape (3,) or not finite (before anything
            is loaded); dt is not a positive integer multiple of the timestep (the message
            names both); ``model`` given together with ``massless_tilt=True`` (``scene`` is
            ignored then); ``integrator`` is not one of `tiltquad.model.INTEGRATORS` (before
            anything is loaded); the model has no free joint on the core; the inertia varies but the
            core body's inertia is not diagonal in its frame or the body is "simple" (runtime
            inertia writes ignored).
    """

    def __init__(
        self,
        model: mujoco.MjModel | None = None,
        *,
        variant: str | None = None,
        massless_tilt: bool | None = None,
        uncertainty: Uncertainty | None = None,
        dt: float = 1e-3,
        scene: bool = True,
        xi0: np.ndarray | None = None,
        eta0: np.ndarray | None = None,
        strict: bool = False,
        physics_only: bool | None = None,
        gate_contacts: bool = True,
        integrator: str | None = None,
    ) -> None:
        if integrator is not None and integrator not in INTEGRATORS:
            raise ValueError(
                f"unknown integrator {integrator!r}; choose one of {', '.join(INTEGRATORS)}")
        if model is not None and not isinstance(model, mujoco.MjModel):
            raise TypeError(
                f"model must be a mujoco.MjModel or None, got {type(model).__name__} {model!r}; "
                "load an MJCF file with tiltquad.model.load_model(path)"
            )
        x0 = initial_vector("xi0", xi0)
        eta = initial_vector("eta0", eta0)
        if physics_only is None:
            physics_only = model is None
        if model is None:
            model = load_model(variant=variant, massless_tilt=massless_tilt, scene=scene)
        elif massless_tilt or variant is not None:
            raise ValueError(
                "variant and massless_tilt apply only when the plant loads the model "
                "(model=None); pass load_model(variant=...) instead"
            )
        self.render_model = model
        twin = physics_model(model) if physics_only else None
        if twin is not None:
            # Sensors feed nothing back into the dynamics; the twin skips them (render_data
            # computes them on the complete model).
            twin.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        self.model = m = twin if twin is not None else model
        if integrator is not None:
            set_integrator(m, integrator)
        self.data = d = mujoco.MjData(m)
        self._render_data: mujoco.MjData | None = None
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
        self._hover_thrust = min(
            float(self.params.mass * np.linalg.norm(self.params.gravity) / n),
            float(self._thrust_max.min()),
        )
        self._wrench_map = wrench_map(geo)
        # Spinning propellers (realistic variant): the motors carry the lag and the thrust
        # follows from the spin speed (kernels.rotor_thrusts); else the thrust actuator's
        # activation is the lagged thrust.
        self._spinning = spinning = geo.spinning
        actadr = m.actuator_actadr[geo.thrust_actuator_id]
        if not spinning and np.any(actadr < 0):
            raise ValueError("every thrust actuator must have an activation (the rotor lag) when "
                             "the propellers do not spin")
        self._thrust_actadr = np.asarray(actadr, dtype=np.int64)
        self._thrust_act = np.asarray(geo.thrust_actuator_id, dtype=np.int64)
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
        self._vehicle_geom = m.body_rootid[m.geom_bodyid] == core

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

        # Contact gating: the floor planes and the clearance (None: contacts always on).
        gating = floor_planes(m, core) if gate_contacts else None
        if m.opt.disableflags & _NO_CONTACT:
            gating = None  # the model switched contacts off itself: leave them alone
        flags = disableflags_view(m) if gating is not None else None
        if flags is None:
            gating = None
            flags = np.zeros(1, dtype=np.int32)  # a placeholder the kernels never write
        self.contact_gating = gating is not None

        params = np.zeros(1, dtype=kern.MUJOCO_PARAMS)
        p = params[0]
        p["h"] = h
        p["gdamp"] = _columns(unc.rot_damping)
        p["ddamp"] = _columns(unc.trans_damping)
        p["inertia"] = np.column_stack([self._core_inertia0, _columns(var)])
        p["vary"] = int(self._vary_inertia)
        p["strict"] = int(self.strict)
        p["badq"] = [int(k) for k in _DIVERGENCE]
        p["gate"] = int(gating is not None)
        p["clearance"] = gating[1] if gating is not None else 0.0
        rotors = np.zeros(n, dtype=kern.ROTOR)
        rotors["thrust_max"] = self._thrust_max
        rotors["thrust_ctrl"] = geo.thrust_actuator_id
        rotors["servo_ctrl"] = geo.servo_actuator_id
        rotors["push_ctrl"] = geo.push_actuator_id
        for name in ("motor_ctrl", "motor_act", "spin_dof", "spin_qpos"):
            rotors[name] = -1
        if spinning:
            motor = np.asarray(geo.motor_actuator_id, dtype=np.int64)
            rotors["motor_ctrl"] = motor
            rotors["motor_act"] = m.actuator_actadr[motor]
            rotors["spin_dof"] = geo.spin_dofadr
            rotors["spin_qpos"] = m.jnt_qposadr[geo.spin_joint_id]
            # The motor's torque gain * act + bias[0] + bias[2] w at spin angle 0: solved for
            # act in `reset` (torque = the drag kappa T at hover: the speed loop settled).
            self._motor_gain = m.actuator_gainprm[motor, 0].copy()
            self._motor_bias = m.actuator_biasprm[motor, :3].copy()
        p["has_spin"] = int(spinning)
        planes = np.array(gating[0] if gating is not None else np.zeros((0, 4)),
                          dtype=float).reshape(-1, 4)
        self._params, self._rotors = params, rotors
        self._steps = params["steps"]  # a view: the control steps since reset
        # Physics steps through the bindings (while contacts are on, or always when the
        # compiled call is not available): a Callback the kernels call.
        self._binding = Callback(self._binding_step)
        self._floor_callback = Callback(lambda k: int(self.touching_floor()))
        address = mj_step_address()
        self.kernel = kern.MujocoKernel(
            params=params, rotors=rotors, planes=planes, qpos=d.qpos, qvel=d.qvel, act=d.act,
            ctrl=d.ctrl,
            free_qpos=d.qpos[qadr:qadr + 7], free_qvel=d.qvel[vadr:vadr + 6],
            xfrc=d.xfrc_applied[core], inertia=m.body_inertia[core],
            warnings=d.warning.number,
            servo_adr=np.asarray(geo.servo_qposadr, dtype=np.int64),
            push_adr=np.asarray(geo.push_qposadr, dtype=np.int64),
            thrust_adr=self._thrust_actadr, kf=float(self._kf), n_sub=int(n_sub),
            mj_step=int(address or 0), model=int(m._address), data=int(d._address),
            flags=flags, contact_bit=_NO_CONTACT, binding_step=self._binding.address,
            floor_check=self._floor_callback.address, state=np.zeros(15),
            speed=np.zeros(n), work=np.zeros(8), rot=np.zeros((3, 3)),
        )
        self._step_actuators = BoundKernel(kern.step_actuators)
        self._step_wrench = BoundKernel(kern.step_wrench)
        self._x0 = x0
        self._quat0 = frames.euler_to_quat(eta)
        self._compiled_ok: bool | None = None
        self.reset()

    # ----------------------------------------------------------------------------------------
    # Plant interface

    def reset(self) -> State:
        """Back to the initial state at t = 0: pose (xi0, eta0), zero velocities, gimbals at
        zero tilt (commanded 0), rotors at hover thrust m g / n with the lag settled (ctrl and
        activation), nominal inertia, no applied forces. Returns the state."""
        m, d, pk = self.model, self.data, self.kernel
        p = self._params[0]
        pk.inertia[:] = self._core_inertia0
        mujoco.mj_resetData(m, d)
        q = self._root_qposadr
        d.qpos[q : q + 3] = self._x0
        d.qpos[q + 3 : q + 7] = self._quat0
        speed = math.sqrt(self._hover_thrust / self._kf)
        rot = self._rotors
        if self._spinning:
            # Spinning at hover speed, each speed loop settled: the motor's torque
            # gain * act + bias[0] + bias[2] w balances the drag kappa k_f w^2 (spin angle 0).
            thrust = self._kf * speed * speed
            d.qvel[rot["spin_dof"]] = speed
            d.ctrl[rot["motor_ctrl"]] = speed
            d.act[rot["motor_act"]] = ((self.geometry.kappa * thrust - self._motor_bias[:, 0]
                                        - self._motor_bias[:, 2] * speed) / self._motor_gain)
            d.ctrl[self._thrust_act] = thrust
        else:
            d.ctrl[self._thrust_act] = self._hover_thrust
            d.act[self._thrust_actadr] = self._hover_thrust
        pk.speed[:] = speed
        for name in ("substeps", "steps", "failed"):
            p[name] = 0
        p["spinning"] = int(self._spinning)
        for name in ("acc", "vel0", "wrench", "gust"):
            p[name] = 0.0
        p["mode"] = kern.ACTUATORS
        self._rotors["alive"] = 1.0
        self._rotors["fraction"] = 1.0
        self._rotors["stuck_servo"] = np.nan
        self._rotors["stuck_push"] = np.nan
        count = d.warning.number
        p["diverged"] = sum(int(count[int(k)]) for k in _DIVERGENCE)
        p["warnings"] = int(count.sum())
        self._failed: PhysicsError | None = None
        self._stuck: dict[str, tuple[str, int, float]] = {}
        self.forward()
        if self._compiled_ok is None:
            self._compiled_ok = compiled_step_matches(m, d)
        p["compiled_step"] = int(bool(self._compiled_ok) and not _mujoco_callbacks())
        return self.state

    def forward(self) -> None:
        """``mujoco.mj_forward`` at the current state, with contact detection on if a
        collision geom of the vehicle is near a floor plane now (contact gating). Use it
        instead of ``mj_forward(plant.model, plant.data)`` after writing ``data.qpos``: between
        steps ``model.opt`` holds the gating decision of the last physics step."""
        kern.set_contact(self.kernel, kern.mujoco_state(self.kernel))
        mujoco.mj_forward(self.model, self.data)

    def _binding_step(self, k: int) -> None:
        mujoco.mj_step(self.model, self.data)

    def refresh(self) -> None:
        """Re-check, before a flight, whether physics steps may go through MuJoCo's C
        function directly (no ``mjcb_*`` callback installed since the plant was built)."""
        self._params[0]["compiled_step"] = int(bool(self._compiled_ok)
                                               and not _mujoco_callbacks())

    def render_data(self) -> mujoco.MjData:
        """An ``MjData`` of `render_model` at the plant's current state, for viewers and
        renderers: time, qpos, qvel, act, ctrl and the applied forces copied from ``data``,
        then ``mj_forward`` (the render model's inertia stays nominal: the pose, contacts and
        sensors are current). The same object at every call, e.g.
        ``viewer = mujoco.viewer.launch_passive(plant.render_model, plant.render_data())``,
        then ``plant.render_data(); viewer.sync()`` after each step. The simulation never
        reads it."""
        rd = self._render_data
        if rd is None:
            rd = self._render_data = mujoco.MjData(self.render_model)
        d = self.data
        rd.time = d.time
        for name in ("qpos", "qvel", "act", "ctrl", "xfrc_applied", "qfrc_applied",
                     "mocap_pos", "mocap_quat"):
            getattr(rd, name)[:] = getattr(d, name)
        mujoco.mj_forward(self.render_model, rd)
        return rd

    # ----------------------------------------------------------------------------------------
    # Faults (tiltquad.faults)

    def fail_rotor(self, index: int) -> None:
        """Rotor ``index`` (0-based; MJCF ``thrust{index+1}``) produces no thrust from now on:
        its thrust command and its thrust (the lagged activation, or the thrust of the spin
        speed) are set to 0 at once and every later command's thrust for it is replaced by 0;
        a spinning propeller's motor is commanded to stop (its speed loop brakes it). Cleared
        by `reset`.

        Raises:
            ValueError: ``index`` is not a rotor index 0..n-1.
        """
        i = self._rotor_index(index)
        rot = self._rotors[i]
        rot["alive"] = 0.0
        d = self.data
        d.ctrl[int(self._thrust_act[i])] = 0.0
        if self._spinning:
            rot["thrust"] = 0.0
            d.ctrl[int(rot["motor_ctrl"])] = 0.0
        else:
            d.act[int(self._thrust_actadr[i])] = 0.0
        self.kernel.speed[i] = 0.0

    def degrade_rotor(self, index: int, fraction: float) -> None:
        """Rotor ``index`` (0-based) produces only ``fraction`` of its thrust from now on (a
        damaged or lost propeller: 0 is no thrust at all), its motor still driven as
        commanded (its spin speed, the rotor-speed telemetry, follows the command as
        before). The thrust acting now is scaled at once. Cleared by `reset`; a failed rotor
        (`fail_rotor`) stays failed.

        Raises:
            ValueError: ``index`` is not a rotor index 0..n-1, or ``fraction`` is not a
                number in [0, 1].
        """
        i = self._rotor_index(index)
        if isinstance(fraction, bool) or not isinstance(fraction, (int, float, np.number)) \
                or not 0.0 <= float(fraction) <= 1.0:
            raise ValueError(f"thrust fraction must be a number in [0, 1], got {fraction!r}")
        rot = self._rotors[i]
        old, new = float(rot["fraction"]), float(fraction)
        rot["fraction"] = new
        if rot["alive"] == 0.0:
            return
        ratio = new / old if old > 0.0 else 0.0
        d = self.data
        ctrl = int(self._thrust_act[i])
        if self._spinning:
            rot["thrust"] = new * min(self._kf * float(d.qvel[int(rot["spin_dof"])]) ** 2,
                                      float(rot["thrust_max"]))
            d.ctrl[ctrl] = rot["thrust"]
        else:
            adr = int(self._thrust_actadr[i])
            d.act[adr] = d.act[adr] * ratio if old > 0.0 else 0.0
            d.ctrl[ctrl] = d.ctrl[ctrl] * ratio if old > 0.0 else 0.0

    @property
    def thrust_fractions(self) -> np.ndarray:
        """The fraction of its thrust each rotor produces (1 healthy, 0 a failed rotor or a
        lost propeller), (n,)."""
        return np.where(self._rotors["alive"] == 0.0, 0.0, self._rotors["fraction"])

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
        geo = self.geometry
        adr = (geo.servo_qposadr if kind == "servo" else geo.push_qposadr)[i]
        angle = float(self.data.qpos[adr])
        ids = geo.servo_actuator_id if kind == "servo" else geo.push_actuator_id
        self.data.ctrl[int(ids[i])] = angle
        self._stuck[name] = (kind, i, angle)
        self._rotors[i]["stuck_servo" if kind == "servo" else "stuck_push"] = angle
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
        self._params[0]["gust"] = (fx, fy, fz)

    @property
    def failed_rotors(self) -> tuple[int, ...]:
        """Failed rotors (0-based), sorted."""
        return tuple(int(i) for i in np.flatnonzero(self._rotors["alive"] == 0.0))

    @property
    def stuck_joints(self) -> dict[str, float]:
        """Stuck hinges and the angle each holds, rad."""
        return {name: angle for name, (_, _, angle) in self._stuck.items()}

    @property
    def external_force(self) -> tuple[float, float, float]:
        """The extra world-frame force (gust) applied now, N."""
        fx, fy, fz = self._params[0]["gust"].tolist()
        return (fx, fy, fz)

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
        q, v = self.kernel.free_qpos, self.kernel.free_qvel
        if xi is not None:
            q[0:3] = xi
        if eta is not None:
            q[3:7] = frames.euler_to_quat(np.asarray(eta, dtype=float))
        if xi_dot is not None:
            v[0:3] = xi_dot
        if omega_b is not None:
            v[3:6] = omega_b
        self._params[0]["acc"] = 0.0
        self.forward()
        return self.state

    @property
    def t(self) -> float:
        """Time of the current state, s (k dt after k control steps)."""
        return int(self._steps[0]) * self.dt

    @property
    def state(self) -> State:
        """The current `State`: xi = qpos[0:3], xi_dot = qvel[0:3] (world), eta = ZYX Euler
        angles of the core's quaternion (as `frames.quat_to_euler`), omega_b = qvel[3:6]
        (body), eta_dot = R1(eta)^-1 omega_b (eq. 2)."""
        out = np.empty(15)
        kern.state_vector(self.kernel.free_qpos, self.kernel.free_qvel, out)
        return state_from_vector(self.t, out)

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
        pk = self.kernel
        if isinstance(command, ActuatorCommand):
            servo, push, speed = (np.ascontiguousarray(v, dtype=float) for v in
                                  (command.servo, command.push, command.rotor_speed))
            code, status, _ = self._step_actuators(pk, servo, push, speed)
            if code:
                self._refuse(command, servo, push, speed)
        elif isinstance(command, Wrench):
            values = self._wrench_values(command)
            code, status, _ = self._step_wrench(pk, values)
        else:
            raise TypeError(
                f"command must be an ActuatorCommand or a Wrench, got {type(command).__name__}"
            )
        if status != kern.OK:
            raise self.physics_failure(status)
        return self.state

    def physics_failure(self, status: int) -> PhysicsError:
        """The `PhysicsError` for a failed physics step (an `advance` status: DIVERGED,
        NEW_WARNING or BINDING_FAILED), remembered so that `step` refuses to go on until
        `reset`. The exception the bindings raised, if any, is its cause."""
        cause = self._binding.error
        self._binding.error = None
        t = int(self._params[0]["substeps"]) * self.timestep
        error = self._failure(t, strict=status == kern.NEW_WARNING, cause=cause)
        self._failed = error
        return error

    def _wrench_values(self, command: Wrench) -> np.ndarray:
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
        return np.array(values)

    def _refuse(self, command: ActuatorCommand, servo: np.ndarray, push: np.ndarray,
                speed: np.ndarray) -> None:
        """Raise for a command the kernel refused: a length that is not the number of rotors
        (ValueError) or a non-finite value (NonFiniteCommandError)."""
        n = self._n
        for name, values in (("servo", servo), ("push", push), ("rotor_speed", speed)):
            if len(values) != n:
                raise ValueError(
                    f"ActuatorCommand.{name} has {len(getattr(command, name))} values, the "
                    f"model has {n} rotors"
                )
        for name, values in (("rotor_speed", speed), ("servo", servo), ("push", push)):
            listed = np.asarray(values, dtype=float).tolist()
            if not all(map(math.isfinite, listed)):
                raise NonFiniteCommandError(
                    f"non-finite {name} command {listed} refused: nothing was written to "
                    "data.ctrl")
        raise NonFiniteCommandError(f"negative rotor_speed command {speed.tolist()} refused: "
                                    "nothing was written to data.ctrl")

    # ----------------------------------------------------------------------------------------
    # The applied forces (damping, ideal wrench) and the inertia

    def update_applied_forces(self) -> list[float]:
        """Write ``xfrc_applied`` of the core body and, if the inertia varies, its
        ``body_inertia`` for the coming physics step [t, t + h]; `step` does this before every
        physics step (`tiltquad.plants.kernels.before_substep`, which gives the formulas).
        Returns the free joint's current qvel (6 values) it started from."""
        kern.update_forces(self.kernel)
        return self._params[0]["vel0"].tolist()

    def core_inertia(self, t: float) -> np.ndarray:
        """The core body's principal inertia the plant writes for mid-step time t, (3,),
        kg m^2: I_core(0) + variation(t), i.e. I_v(t) - (I_v(0) - I_core(0))."""
        if not self._vary_inertia:
            return self._core_inertia0.copy()
        return self._core_inertia0 + self.uncertainty.inertia_variation(t)

    def hover_command(self) -> ActuatorCommand:
        """Untilted gimbals and every rotor at the hover speed sqrt(m g / (n k_f))."""
        speed = math.sqrt(self._hover_thrust / self._kf)
        return ActuatorCommand(np.zeros(self._n), np.zeros(self._n), np.full(self._n, speed))

    @property
    def mode(self) -> str:
        """``"actuator"`` or ``"wrench"``: the kind of the last command (``"actuator"`` after
        `reset`, with the rotors at hover thrust)."""
        return "wrench" if int(self._params[0]["mode"]) == kern.WRENCH else "actuator"

    # ----------------------------------------------------------------------------------------
    # What a logger needs (each a new array)

    @property
    def quat(self) -> np.ndarray:
        """Orientation of the core body, MuJoCo quaternion (w, x, y, z), body to world, (4,)."""
        return self.kernel.free_qpos[3:7].copy()

    @property
    def servo(self) -> np.ndarray:
        """Measured servo hinge angles, (n,), rad."""
        return self.data.qpos[self.kernel.servo_adr]

    @property
    def push(self) -> np.ndarray:
        """Measured push hinge angles, (n,), rad."""
        return self.data.qpos[self.kernel.push_adr]

    @property
    def thrust(self) -> np.ndarray:
        """Actual rotor thrusts, (n,), N: k_f w^2 of the spin speeds w (spinning propellers:
        the thrust the next physics step applies) or the lagged actuator activations."""
        if self._spinning:
            return self._rotors["thrust"].copy()
        return self.data.act[self._thrust_actadr]

    @property
    def thrust_command(self) -> np.ndarray:
        """Commanded rotor thrusts (the thrust actuators' ctrl), (n,), N."""
        return self.data.ctrl[self._thrust_act]

    @property
    def rotor_speed(self) -> np.ndarray:
        """Commanded rotor speeds, (n,), rad/s (zero in ideal-wrench mode)."""
        return self.kernel.speed.copy()

    def achieved_wrench(self) -> np.ndarray:
        """The body wrench [u; tau_b] (6,) acting on the vehicle from its actuation at the
        current state, body frame, torque about the centre of mass (N, N m).

        Actuator mode: A f with f the thrust vectors of the measured gimbal angles and the
        actual (lagged) thrusts (`tiltquad.model.wrench_map`; equals MuJoCo's
        ``qfrc_actuator`` of the free joint in the body frame). Ideal-wrench mode: the
        commanded wrench itself. Damping is not included.
        """
        if self.mode == "wrench":
            return self._params[0]["wrench"].copy()
        f = thrust_vectors_from_angles(self.geometry, self.servo, self.push, self.thrust)
        return self._wrench_map @ f.ravel()

    def touching_floor(self) -> bool:
        """Whether any vehicle geom is in contact with the floor (False without a floor).
        The contacts are those MuJoCo found at its last collision pass (the last RK4 stage);
        none while the contact gating had collision detection off (the vehicle provably far
        from the floor)."""
        if self._floor < 0 or (self.contact_gating and not self._params[0]["collide"]):
            return False
        d = self.data
        ncon = d.ncon
        if ncon == 0:
            return False
        geom = d.contact.geom[:ncon]
        a, b = geom[:, 0], geom[:, 1]
        return bool(np.any(((a == self._floor) & self._vehicle_geom[b])
                           | ((b == self._floor) & self._vehicle_geom[a])))

    def warnings(self) -> dict[str, int]:
        """MuJoCo's warning counts since `reset`, by name without the ``mjWARN_`` prefix
        (e.g. ``{"CONTACTFULL": 3}``); only warnings that occurred."""
        out = {}
        for i, number in enumerate(self.data.warning.number.tolist()):
            if number:
                out[mujoco.mjtWarning(i).name.removeprefix("mjWARN_")] = int(number)
        return out

    def _failure(self, t: float, strict: bool = False,
                 cause: BaseException | None = None) -> PhysicsError:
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
        if cause is not None:
            causes.append(f"mujoco.mj_step raised {type(cause).__name__}: {cause}")
        if not causes:
            causes.append("non-finite state")
        if not strict and cause is None:
            causes.append("MuJoCo reset the data")
        error = PhysicsError(t, "; ".join(causes))
        if cause is not None:
            error.__cause__ = cause
        return error
