"""The MuJoCo plant: ``models/tiltquad.xml`` behind the `tiltquad.plants.Plant` interface.

`MujocoPlant` simulates the tilting quadcopter of the paper's Sect. 2 in MuJoCo and reports the
state of eq. (3) (xi, xi_dot, eta, eta_dot, omega_b). The paper's "unknown" terms of Tables 1 and
2 are added the way `PaperPlant` adds them, so the two plants agree where they should (the
cross-check of docs/model.md):

* aerodynamic damping, through ``data.xfrc_applied`` on the core body (world frame, at its centre
  of mass ``xipos``): the body-frame torque tau_f^b = -g(t) |omega_b| omega_b turned to the world
  frame, and the world-frame force F_f = -d(t) |xi_dot| xi_dot (Open point 3 of
  docs/equations.md);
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

* `ActuatorCommand` (servo angles, push angles, rotor speeds): the angles go to the servo actuators
  ``servo{i}``, ``push{i}``. Realistic variant: the speeds go to the rotor motors ``motor{i}``
  (their speed loops carry the lag) and, before every control step, each thrust actuator
  ``thrust{i}`` gets k_f w^2 of its propeller's actual spin speed w (MuJoCo cannot compute it,
  docs/model.md); ideal variant: the thrust k_f omega^2 of the commanded speed, clipped to
  [0, T_max], goes to the lagged thrust actuators. The real vehicle: servo dynamics and limits,
  rotor lag, moving rotor groups, spinning propellers.
* `tiltquad.state.Wrench` (body force u and body torque tau_b about the centre of mass): an ideal
  body wrench added to the damping in ``xfrc_applied``; all thrusts (commands and activations)
  are zero, the propellers stopped, and the gimbals are held at zero tilt by their servos. For
  cross-checks against `PaperPlant` and for controller development without allocation.

Faults (`tiltquad.faults`, driven by `tiltquad.sim.simulate`): `MujocoPlant.fail_rotor` forces a
rotor's thrust command and thrust to 0 from now on (and stops its motor),
`MujocoPlant.stick_joint` holds a hinge's position command at the angle the joint has now, and
`MujocoPlant.set_external_force` adds a world-frame force at the core's centre of mass (a gust)
to ``xfrc_applied`` at every physics substep. `reset` clears them all. No command reaches ``data.ctrl`` unless it is finite
(`ValueError` naming the field otherwise).

Invalid physics raises `PhysicsError` (as dm_control does): MuJoCo resets the data when qpos,
qvel or qacc turn non-finite, which the plant detects after every physics step.

Speed (none of it changes the trajectory by a single bit, tests/test_mujoco_plant.py):

* a plant that loads its model itself (or ``physics_only=True``) steps the model's
  physics-only twin (`tiltquad.model.physics_model`: the visual-only geoms, materials and
  textures discarded; no sensors): ``model`` is then that twin and ``render_model`` the
  complete model, for viewers and renderers (`MujocoPlant.render_data`);
* contact detection runs only in physics steps where a collision geom can reach a floor
  plane (``mjDSBL_CONTACT`` otherwise; `MujocoPlant.forward`);
* the Python work around ``mj_step`` (commands, mid-step forces, checks, state) is done by
  compiled kernels (`tiltquad._plant_kernels`), the same arithmetic in the same order.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from . import _plant_kernels as kern
from . import frames
from .model import (
    CORE_BODY,
    load_model,
    physics_model,
    rotor_geometry,
    thrust_vectors_from_angles,
    vehicle_params,
    wrench_map,
)
from .plants import _initial_vector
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
_NO_CONTACT = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

#: Slack of the contact gating on top of the bounding radius and the margins, m: covers the
#: second-order motion h^2 |a| of a physics step up to |a| = 2e4 m/s^2 (module docstring of
#: `tiltquad._plant_kernels.contact_needed`; the step's measured acceleration is added too).
CONTACT_SLACK = 0.02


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
            thrust k_f omega_i^2, clipped to [0, T_max] (ideal variant), or the speeds go to the
            rotor motors (realistic).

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


def _state_maker():
    """make(t, o): ``State(t, o[0:3], o[3:6], o[6:9], o[9:12], o[12:15])``. State is a frozen
    dataclass without __post_init__, so filling its __dict__ is all its __init__ does, at a
    third of the cost (frozen __init__ goes through object.__setattr__ per field); if State
    ever changes shape, the plain constructor is used."""
    names = tuple(f.name for f in dataclasses.fields(State))
    if (names != ("t", "xi", "xi_dot", "eta", "eta_dot", "omega_b")
            or hasattr(State, "__post_init__") or hasattr(State, "__slots__")):
        return lambda t, o: State(t, o[0:3], o[3:6], o[6:9], o[9:12], o[12:15])
    new = object.__new__

    def make(t: float, o: np.ndarray) -> State:
        state = new(State)
        fields = state.__dict__
        fields["t"] = t
        fields["xi"] = o[0:3]
        fields["xi_dot"] = o[3:6]
        fields["eta"] = o[6:9]
        fields["eta_dot"] = o[9:12]
        fields["omega_b"] = o[12:15]
        return state

    return make


_make_state = _state_maker()


def _read(view: np.ndarray | None, array: np.ndarray, index: np.ndarray) -> np.ndarray:
    """A copy of array[index]: of ``view`` (a slice view of it) when the entries are
    contiguous, else by gathering."""
    return view.copy() if view is not None else array[index]


def _columns(s: Sinusoids) -> tuple[tuple[float, float, float, float], ...]:
    """Per axis (mean, amplitude, omega, phase) as Python floats, for scalar hot-path code."""
    return tuple(
        tuple(float(v) for v in axis) for axis in zip(s.mean, s.amplitude, s.omega, s.phase)
    )


def _slice_or_index(index: np.ndarray) -> slice | np.ndarray:
    """A slice when ``index`` is an arithmetic run of increasing ids (a view: cheaper to read
    and write), else the index array itself."""
    index = np.asarray(index)
    if len(index) == 1:
        return slice(int(index[0]), int(index[0]) + 1)
    if len(index) > 1:
        step = int(index[1] - index[0])
        if step > 0 and np.all(np.diff(index) == step):
            return slice(int(index[0]), int(index[-1]) + 1, step)
    return index


def _vehicle_radius(m: mujoco.MjModel, core: int, geoms: np.ndarray) -> float:
    """A radius about the core body's origin that contains every point of ``geoms`` (the
    vehicle's) at every joint configuration: per geom |geom_pos| + geom_rbound, plus per body
    up the chain |body_pos| and 2 |jnt_pos| per hinge or ball joint (a rotation about an
    anchor a moves a point by at most 2 |a| farther out). inf with a slide or free joint below
    the core or a plane among ``geoms``."""
    rotations = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_BALL))
    radius = 0.0
    for g in geoms:
        if int(m.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_PLANE):
            return math.inf
        r = float(np.linalg.norm(m.geom_pos[g]) + m.geom_rbound[g])
        b = int(m.geom_bodyid[g])
        while b != core:
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                if int(m.jnt_type[j]) not in rotations:
                    return math.inf
                r += 2.0 * float(np.linalg.norm(m.jnt_pos[j]))
            r += float(np.linalg.norm(m.body_pos[b]))
            b = int(m.body_parentid[b])
        radius = max(radius, r)
    return radius


def _floor_planes(m: mujoco.MjModel, core: int) -> tuple[list[np.ndarray], float] | None:
    """What the contact gating needs: the static planes the vehicle's geoms can collide with,
    each as (unit normal, offset n . p), world frame, and the clearance (bounding radius of
    the vehicle's collision geoms + the largest margin + `CONTACT_SLACK`), m. None when
    contacts cannot be gated: explicit contact pairs, flexes, vehicle geoms of different
    bodies that may collide with each other (not excluded by the model), another moving body
    that collides, or anything but a static plane that the vehicle may collide with."""
    if m.npair or m.nflex:
        return None
    contype, conaffinity = m.geom_contype, m.geom_conaffinity
    mine = m.body_rootid[m.geom_bodyid] == core
    colliding = (contype != 0) | (conaffinity != 0)
    vehicle = np.flatnonzero(mine & colliding)
    others = np.flatnonzero(~mine & colliding)

    def compatible(a: int, b: int) -> bool:
        return bool((contype[a] & conaffinity[b]) or (contype[b] & conaffinity[a]))

    # Body pairs the model's <contact><exclude> takes out of collision detection (MuJoCo's
    # signature: the smaller body id in the high 16 bits).
    excluded = {int(x) for x in m.exclude_signature}

    def excluded_pair(a: int, b: int) -> bool:
        lo, hi = sorted((int(m.geom_bodyid[a]), int(m.geom_bodyid[b])))
        return ((lo << 16) + hi) in excluded

    for i, a in enumerate(vehicle):
        for b in vehicle[i + 1 :]:
            if (m.geom_bodyid[a] != m.geom_bodyid[b] and compatible(a, b)
                    and not excluded_pair(a, b)):
                return None
    data = mujoco.MjData(m)
    mujoco.mj_kinematics(m, data)
    planes, margin = [], float(m.geom_margin[vehicle].max(initial=0.0))
    for g in others:
        body = m.geom_bodyid[g]
        if m.body_weldid[body] != 0 or m.body_mocapid[body] >= 0:
            return None  # something else moves and collides: its contacts are not ours to gate
        if not any(compatible(g, v) for v in vehicle):
            continue
        if int(m.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_PLANE):
            return None
        normal = data.geom_xmat[g].reshape(3, 3)[:, 2].copy()
        planes.append(np.append(normal, normal @ data.geom_xpos[g]))
        margin = max(margin, float(m.geom_margin[g]))
    if m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_OVERRIDE:
        margin = max(margin, float(m.opt.o_margin))
    radius = _vehicle_radius(m, core, vehicle)
    if not math.isfinite(radius):
        return None
    return planes, radius + margin + CONTACT_SLACK


class MujocoPlant:
    """The tiltquad MuJoCo model as a `tiltquad.plants.Plant` (see the module docstring).

    Args:
        model: a compiled tiltquad model; the plant steps it (``plant.model is model``) and
            owns it from now on (it writes ``body_inertia`` of the core), unless
            ``physics_only=True``. Default: ``load_model(variant=variant, scene=scene)`` and its
            physics-only twin.
        variant: the model variant the plant loads (`tiltquad.model.VARIANTS`): ``"realistic"``
            (default) or ``"ideal"`` (massless tilt groups, no spin inertia, linear servos, the
            lag on the thrust: for the cross-check against `PaperPlant`). Only with
            ``model=None``.
        massless_tilt: the former name of ``variant="ideal"`` (True) / ``"realistic"`` (False).
            Only with ``model=None``.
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

    Raises:
        TypeError: ``model`` is not None or a ``mujoco.MjModel`` (a path: load it with
            `tiltquad.model.load_model`); ``xi0`` or ``eta0`` is not real numbers.
        ValueError: ``xi0`` or ``eta0`` is not of shape (3,) or not finite (before anything
            is loaded); dt is not a positive integer multiple of the timestep (the message
            names both); ``model`` given together with ``variant`` or ``massless_tilt``
            (``scene`` is ignored then), an unknown variant; the model has no free joint on the
            core; the inertia varies but the core body's inertia is not diagonal in its frame or
            the body is "simple" (runtime inertia writes ignored).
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
    ) -> None:
        if model is not None and not isinstance(model, mujoco.MjModel):
            raise TypeError(
                f"model must be a mujoco.MjModel or None, got {type(model).__name__} {model!r}; "
                "load an MJCF file with tiltquad.model.load_model(path)"
            )
        x0 = _initial_vector("xi0", xi0)
        eta = _initial_vector("eta0", eta0)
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
        self._thrust_act = _slice_or_index(geo.thrust_actuator_id)
        self._servo_act = _slice_or_index(geo.servo_actuator_id)
        self._push_act = _slice_or_index(geo.push_actuator_id)
        # Realistic variant: the propellers spin, the motors carry the lag and the thrust
        # follows from the spin speed (kern.rotor_thrusts); ideal: the thrust actuator's
        # activation is the lagged thrust.
        self._spinning = spinning = geo.spinning
        actadr = m.actuator_actadr[geo.thrust_actuator_id]
        if not spinning and np.any(actadr < 0):
            raise ValueError("every thrust actuator must have an activation (the rotor lag) when "
                             "the propellers do not spin")
        self._thrust_actadr = _slice_or_index(actadr)
        if spinning:
            if vadr != 0 or qadr != 0:
                raise ValueError(f"the free joint of {CORE_BODY!r} must come first in qpos and "
                                 "qvel (the plant reads the spin speeds after it)")
            motor = geo.motor_actuator_id
            self._motor_act = _slice_or_index(motor)
            self._motor_actadr = m.actuator_actadr[motor].copy()
            self._spin_dofadr = geo.spin_dofadr.copy()
            self._spin_qposadr = m.jnt_qposadr[geo.spin_joint_id].copy()
            # The motor's torque at speed w and setpoint act (spin angle 0), gain * act + bias:
            # solved for act in `reset` (torque = the drag kappa T at hover).
            self._motor_gain = m.actuator_gainprm[motor, 0].copy()
            self._motor_bias = m.actuator_biasprm[motor, :3].copy()
        self._servo_qposadr = geo.servo_qposadr.copy()
        self._push_qposadr = geo.push_qposadr.copy()
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
        self._vehicle_geom = m.body_rootid[m.geom_bodyid] == core
        # Per rotor, for kern.set_controls (the table's columns: kern.ROTOR_COLS): T_max,
        # alive, stuck servo / push angle (NaN: not stuck), ctrl indices of thrust{i},
        # servo{i}, push{i}, motor{i} (-1: none), the spin dof after the free joint's first
        # (-1: none), the thrust of the spin speed. Moved into the kernels' work vector below.
        rotor = np.empty((n, kern.ROTOR_COLS))
        rotor[:, 0] = self._thrust_max
        rotor[:, 4] = geo.thrust_actuator_id
        rotor[:, 5] = geo.servo_actuator_id
        rotor[:, 6] = geo.push_actuator_id
        rotor[:, kern.MOTOR_COL] = geo.motor_actuator_id if spinning else -1
        rotor[:, kern.SPIN_COL] = geo.spin_dofadr - vadr if spinning else -1
        rotor[:, kern.THRUST_COL] = 0.0

        # Cached views into MjData / MjModel for the hot path.
        self._qpos_free = d.qpos[qadr : qadr + 7]
        self._qvel_free = d.qvel[vadr:]  # the free joint's 6 dofs and, after them, the spins
        self._quat_view = d.qpos[qadr + 3 : qadr + 7]
        self._xfrc = d.xfrc_applied[core]
        self._core_inertia_view = m.body_inertia[core]
        self._warning_count = d.warning.number  # a view of the counters
        self._ctrl = d.ctrl
        views = [(d.qpos, geo.servo_qposadr), (d.qpos, geo.push_qposadr), (d.act, actadr),
                 (d.ctrl, geo.thrust_actuator_id)]
        self._servo_view, self._push_view, self._thrust_view, self._thrust_ctrl_view = (
            array[index] if isinstance(index := _slice_or_index(i), slice) and not (
                array is d.act and spinning) else None
            for array, i in views
        )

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
        gating = _floor_planes(m, core) if gate_contacts else None
        if m.opt.disableflags & _NO_CONTACT:
            gating = None  # the model switched contacts off itself: leave them alone
        self.contact_gating = gating is not None
        self._opt = m.opt
        self._collide = not m.opt.disableflags & _NO_CONTACT  # collision detection on now

        # Parameters and scratch of the compiled kernels (tiltquad._plant_kernels).
        planes = gating[0] if gating is not None else []
        rotors = kern.SIZE + 4 * len(planes)  # the rotor table after the planes
        w = np.zeros(rotors + kern.ROTOR_COLS * n)
        w[kern.H] = h
        w[kern.GDAMP : kern.GDAMP + 12] = np.ravel(_columns(unc.rot_damping))
        w[kern.DDAMP : kern.DDAMP + 12] = np.ravel(_columns(unc.trans_damping))
        w[kern.INERTIA : kern.INERTIA + 15] = np.ravel(
            [(i0, *col) for i0, col in zip(self._core_inertia0.tolist(), _columns(var))]
        )
        w[kern.VARY] = float(self._vary_inertia)
        w[kern.STRICT] = float(self.strict)
        w[kern.BADQPOS : kern.BADQPOS + 3] = [int(k) for k in _DIVERGENCE]
        w[kern.NPLANE] = len(planes) if gating is not None else -1
        w[kern.CLEARANCE] = gating[1] if gating is not None else 0.0
        for k, plane in enumerate(planes):
            w[kern.PLANES + 4 * k : kern.PLANES + 4 * k + 4] = plane
        w[kern.KF] = geo.kf
        w[kern.NSPIN] = n if spinning else 0
        w[kern.ROTORS] = rotors
        w[rotors:] = rotor.ravel()
        self._rotor = w[rotors:].reshape(n, kern.ROTOR_COLS)  # a view: kern.ROTOR_COLS
        # The thrust column's flat indices in w (the compiled flight loop logs the thrust there).
        self._thrust_work = rotors + kern.ROTOR_COLS * np.arange(n) + kern.THRUST_COL
        self._work = w
        self._out = np.empty(15)

        self._x0 = x0
        self._quat0 = frames.euler_to_quat(eta)
        self.reset()

    # ----------------------------------------------------------------------------------------
    # Plant interface

    def reset(self) -> State:
        """Back to the initial state at t = 0: pose (xi0, eta0), zero velocities, gimbals at
        zero tilt (commanded 0), rotors at hover thrust m g / n with the lag settled (ctrl and
        activation), nominal inertia, no applied forces. Returns the state."""
        m, d, w = self.model, self.data, self._work
        self._core_inertia_view[:] = self._core_inertia0
        mujoco.mj_resetData(m, d)
        q = self._root_qposadr
        d.qpos[q : q + 3] = self._x0
        d.qpos[q + 3 : q + 7] = self._quat0
        speed = math.sqrt(self._hover_thrust / self._kf)
        if self._spinning:
            # Spinning at hover speed, each speed loop settled: the motor's torque
            # gain * act + bias[0] + bias[2] w balances the drag kappa k_f w^2 (spin angle 0).
            thrust = self._kf * speed * speed
            drag = self.geometry.kappa * thrust
            d.qvel[self._spin_dofadr] = speed
            d.ctrl[self._motor_act] = speed
            d.act[self._motor_actadr] = (
                (drag - self._motor_bias[:, 0] - self._motor_bias[:, 2] * speed)
                / self._motor_gain)
            d.ctrl[self._thrust_act] = thrust
        else:
            d.ctrl[self._thrust_act] = self._hover_thrust
            d.act[self._thrust_actadr] = self._hover_thrust
        self._rotor_speed = np.full(self._n, speed)
        w[kern.STEPS] = 0.0
        w[kern.ACC : kern.ACC + 6] = 0.0
        w[kern.WRENCH : kern.WRENCH + 6] = 0.0
        w[kern.GUST : kern.GUST + 3] = 0.0
        w[kern.NSPIN] = self._n if self._spinning else 0
        self._rotor[:, 1] = 1.0
        self._rotor[:, 2:4] = np.nan
        self.forward()
        self._steps = 0
        self._mode = "actuator"
        self._wrench = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._failed: PhysicsError | None = None
        count = self._warning_count
        w[kern.DIVERGED] = sum(int(count[int(k)]) for k in _DIVERGENCE)
        w[kern.WARNINGS] = self._count_warnings()
        self._failed_rotors: tuple[int, ...] = ()
        self._stuck: dict[str, tuple[str, int, float]] = {}
        self._gust = (0.0, 0.0, 0.0)
        return self.state

    def forward(self) -> None:
        """``mujoco.mj_forward`` at the current state, with contact detection on if a
        collision geom of the vehicle is near a floor plane now (contact gating). Use it
        instead of ``mj_forward(plant.model, plant.data)`` after writing ``data.qpos``: between
        steps ``model.opt`` holds the gating decision of the last physics step."""
        need = kern.contact_needed(self._qpos_free, self._qvel_free, self._work, False)
        if need != self._collide:
            self._set_collide(bool(need))
        mujoco.mj_forward(self.model, self.data)
        kern.rotor_thrusts(self._qvel_free, self._work)  # of the spin speeds now

    def _set_collide(self, on: bool) -> None:
        flags = self._opt.disableflags
        self._opt.disableflags = flags & ~_NO_CONTACT if on else flags | _NO_CONTACT
        self._collide = on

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
        if i not in self._failed_rotors:
            self._failed_rotors = tuple(sorted(self._failed_rotors + (i,)))
        self._rotor[i, 1] = 0.0
        d = self.data
        d.ctrl[int(self.geometry.thrust_actuator_id[i])] = 0.0
        if self._spinning:
            self._rotor[i, kern.THRUST_COL] = 0.0
            d.ctrl[int(self.geometry.motor_actuator_id[i])] = 0.0
        else:
            d.act[int(self.model.actuator_actadr[self.geometry.thrust_actuator_id[i]])] = 0.0
        speed = np.array(self._rotor_speed, dtype=float)
        speed[i] = 0.0
        self._rotor_speed = speed

    def stick_joint(self, name: str) -> float:
        """Hinge ``name`` (``"servo{i}"`` or ``"push{i}"``, 1-based) holds the angle it has now:
        its servo's command is set to the measured joint angle and every later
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
        self._rotor[i, 2 if kind == "servo" else 3] = angle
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
        self._work[kern.GUST : kern.GUST + 3] = self._gust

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
        self._work[kern.ACC : kern.ACC + 6] = 0.0
        self.forward()
        return self.state

    @property
    def t(self) -> float:
        """Time of the current state, s (k dt after k control steps)."""
        return self._steps * self.dt

    @property
    def state(self) -> State:
        """The current `State`: xi = qpos[0:3], xi_dot = qvel[0:3] (world), eta = ZYX Euler
        angles of the core's quaternion (as `frames.quat_to_euler`), omega_b = qvel[3:6]
        (body), eta_dot = R1(eta)^-1 omega_b (eq. 2)."""
        values = kern.state_values(self._qpos_free, self._qvel_free, np.empty(15))
        return _make_state(self._steps * self.dt, values)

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
        if isinstance(command, ActuatorCommand):
            self._set_actuators(command)
        elif isinstance(command, Wrench):
            self._set_wrench(command)
        else:
            raise TypeError(
                f"command must be an ActuatorCommand or a Wrench, got {type(command).__name__}"
            )
        return self._finish_step(0)

    def _finish_step(self, first: int) -> State:
        """Physics steps ``first`` ... n_substeps - 1 of the control period (the commands are
        written), then the new state. `tiltquad._flight` resumes a step here."""
        m, d, w, out = self.model, self.data, self._work, self._out
        qpos, qvel, xfrc = self._qpos_free, self._qvel_free, self._xfrc
        inertia, count = self._core_inertia_view, self._warning_count
        before, after, mj_step = kern.before_step, kern.after_step, mujoco.mj_step
        for _ in range(first, self.n_substeps):
            if before(qpos, qvel, xfrc, inertia, w) != self._collide:
                self._set_collide(not self._collide)
            mj_step(m, d)
            status = after(qpos, qvel, count, w, out)
            if status:
                self._fail_step(status)
        self._steps += 1
        return _make_state(self._steps * self.dt, out.copy())

    def _fail_step(self, status: int) -> None:
        """Raise `PhysicsError` for an `after_step` status (kern.DIVERGED_STATUS or
        kern.NEW_WARNING) of the physics step just taken."""
        # MuJoCo resets the data (time 0) on a bad qpos/qvel/qacc; with autoreset disabled
        # the state goes non-finite instead.
        self._fail(self._work[kern.STEPS] * self.timestep, strict=status == kern.NEW_WARNING)

    def _state_from(self, values: np.ndarray) -> State:
        """The `State` at the current time from 15 state values (a copy)."""
        return _make_state(self._steps * self.dt, values.copy())

    def _compiled_args(self, mj_step: int | None) -> tuple:
        """The plant's part of `tiltquad._flight.fly_chunk`'s arguments: the MuJoCo views
        it reads and writes, the ``work`` vector, ``mj_step``'s address and the addresses of
        ``model`` and ``data``. The loop reads the thrust log from its second entry (``act``
        there) at its sixth (the thrust indices)."""
        d = self.data
        index = np.int64
        # The loop logs the thrust as thrust_source[thrust_index]: the activations (ideal
        # variant) or the rotor table's thrust column in the work vector (realistic).
        if self._spinning:
            thrust_source, thrust_index = self._work, self._thrust_work
        else:
            thrust_source = d.act
            thrust_index = self.model.actuator_actadr[self.geometry.thrust_actuator_id]
        return (d.qpos, thrust_source, self._root_qposadr + 3,
                np.asarray(self.geometry.servo_qposadr, dtype=index),
                np.asarray(self.geometry.push_qposadr, dtype=index),
                np.asarray(thrust_index, dtype=index),
                self._ctrl, self._rotor, float(self._kf), mj_step, self.model._address,
                d._address, int(self.n_substeps), self._qpos_free, self._qvel_free, self._xfrc,
                self._core_inertia_view, self._work, self._warning_count)

    # ----------------------------------------------------------------------------------------
    # The applied forces (damping, ideal wrench) and the inertia

    def update_applied_forces(self) -> list[float]:
        """Write ``xfrc_applied`` of the core body and, if the inertia varies, its
        ``body_inertia`` for the coming physics step [t, t + h]; `step` does this before every
        physics step (`tiltquad._plant_kernels.before_step`). Returns the free joint's current
        qvel (6 values) it started from.

        Everything is evaluated at the mid-step time t + h/2 with the state predicted there
        (module docstring): omega_m = omega_b + (h/2) a_omega, v_m = xi_dot + (h/2) a_v (a: the
        accelerations of the previous physics step, 0 after `reset`), and the body-to-world
        rotation R_m of the quaternion turned by omega_b h/2 + a_omega h^2/8 (body frame).
        Then, with the ideal wrench (u, tau_b) (zero in actuator mode):

            xfrc_applied[core] = [R_m u + F_f(v_m, d(t + h/2)) + F_gust,
                                  R_m (tau_b + tau_f^b(omega_m, g(t + h/2)))]
            body_inertia[core] = I_core(0) + variation(t + h/2)
        """
        kern.before_step(self._qpos_free, self._qvel_free, self._xfrc, self._core_inertia_view,
                         self._work)
        return self._work[kern.VEL0 : kern.VEL0 + 6].tolist()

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
            if self._spinning:  # propellers stopped, motors off (setpoint = angle: no torque)
                d.ctrl[self._motor_act] = 0.0
                d.qvel[self._spin_dofadr] = 0.0
                d.act[self._motor_actadr] = d.qpos[self._spin_qposadr]
                self._rotor[:, kern.THRUST_COL] = 0.0
                self._work[kern.NSPIN] = 0  # the thrust stays 0 (not k_f w^2 of any drift)
            else:
                d.act[self._thrust_actadr] = 0.0
            d.ctrl[self._servo_act] = 0.0
            d.ctrl[self._push_act] = 0.0
            self._rotor_speed = np.zeros(self._n)
            self._mode = "wrench"
        self._wrench = tuple(values)
        self._work[kern.WRENCH : kern.WRENCH + 6] = values

    def _set_actuators(self, command: ActuatorCommand) -> None:
        servo, push, speed = command.servo, command.push, command.rotor_speed
        if not (type(servo) is np.ndarray and type(push) is np.ndarray
                and type(speed) is np.ndarray):  # fields replaced past ActuatorCommand's checks
            servo, push, speed = (np.asarray(v, dtype=float) for v in (servo, push, speed))
        # The last line before data.ctrl: nothing is written unless every value is finite
        # (ActuatorCommand checks this when built; this also guards fields replaced since).
        status = kern.set_controls(self._ctrl, servo, push, speed, self._rotor, self._kf)
        if status:
            self._refuse(command, servo, push, speed)
        if self._failed_rotors:
            speed = np.array(speed, dtype=float)
            speed[list(self._failed_rotors)] = 0.0
        self._rotor_speed = speed
        if self._mode != "actuator":
            self._wrench = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self._work[kern.WRENCH : kern.WRENCH + 6] = 0.0
            self._work[kern.NSPIN] = self._n if self._spinning else 0
            self._mode = "actuator"

    def _refuse(self, command: ActuatorCommand, servo: np.ndarray, push: np.ndarray,
                speed: np.ndarray) -> None:
        """Raise for a command that set_controls refused: a length that is not the number of
        rotors (ValueError) or a non-finite value (NonFiniteCommandError)."""
        n = self._n
        for name, values in (("servo", servo), ("push", push), ("rotor_speed", speed)):
            if len(values) != n:
                raise ValueError(
                    f"ActuatorCommand.{name} has {len(getattr(command, name))} values, the "
                    f"model has {n} rotors"
                )
        self._reject(speed, servo, push)

    @staticmethod
    def _reject(speed: np.ndarray, servo: np.ndarray, push: np.ndarray) -> None:
        for name, values in (("rotor_speed", speed), ("servo", servo), ("push", push)):
            values = np.asarray(values, dtype=float).tolist()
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
    # What a logger needs (each a new array, read from cached views)

    @property
    def quat(self) -> np.ndarray:
        """Orientation of the core body, MuJoCo quaternion (w, x, y, z), body to world, (4,)."""
        return self._quat_view.copy()

    @property
    def servo(self) -> np.ndarray:
        """Measured servo hinge angles, (n,), rad."""
        return _read(self._servo_view, self.data.qpos, self._servo_qposadr)

    @property
    def push(self) -> np.ndarray:
        """Measured push hinge angles, (n,), rad."""
        return _read(self._push_view, self.data.qpos, self._push_qposadr)

    @property
    def thrust(self) -> np.ndarray:
        """Actual rotor thrusts, (n,), N: k_f w^2 of the spin speeds w (realistic variant; the
        thrust the next physics step applies) or the lagged actuator activations (ideal)."""
        if self._spinning:
            return self._rotor[:, kern.THRUST_COL].copy()
        return _read(self._thrust_view, self.data.act, self._thrust_actadr)

    @property
    def thrust_command(self) -> np.ndarray:
        """Commanded rotor thrusts (the thrust actuators' ctrl), (n,), N."""
        return _read(self._thrust_ctrl_view, self.data.ctrl, self._thrust_act)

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
        The contacts are those MuJoCo found at its last collision pass (the last RK4 stage);
        none while the contact gating had collision detection off (the vehicle provably far
        from the floor)."""
        if not self._collide or self._floor < 0:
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
        for i, number in enumerate(self._warning_count.tolist()):
            if number:
                out[mujoco.mjtWarning(i).name.removeprefix("mjWARN_")] = int(number)
        return out

    def _count_warnings(self) -> int:
        return int(self._warning_count.sum())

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
