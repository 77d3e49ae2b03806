"""The MuJoCo model of the tilting quadcopter: loading, rigid-body numbers and rotor geometry.

Every physical constant lives once, in ``models/tiltquad.xml``; this module reads them from the
compiled ``mujoco.MjModel``. It implements the vehicle of the paper's Sect. 2 / Fig. 1
(docs/paper.md, section 7; the chosen numbers in docs/model.md) and the constant wrench map
of docs/allocation.md:

    w = [u; tau_b] = A f,   A = [A_1 ... A_n] (6 x 3n),
    A_i = [R_i ; (S(p_i) + sigma_i kappa I) R_i]

with f_i the thrust vector of rotor i in its arm frame, R_i the arm frame in the core body frame,
p_i the propeller centre (the pivot where both gimbal hinges meet) in the core body frame,
S(.) the cross-product matrix, kappa = k_m / k_f and sigma_i = +-1 the spin sign. u is the body
force and tau_b the body torque about the core body origin, which is the vehicle's centre of mass.

Arm frame convention (checked by :func:`rotor_geometry` against the compiled joints and sites):
x is the servo hinge axis (along the arm, outwards), y the push hinge axis (horizontal, y = z x x)
and z the thrust direction at zero tilt (body z). Both angles are right-handed about their axes,
so servo alpha and push beta give

    f = T [sin(beta), -sin(alpha) cos(beta), cos(alpha) cos(beta)],
    alpha = atan2(-f_y, f_z),   beta = atan2(f_x, sqrt(f_y^2 + f_z^2)).

Sign sigma_i = +1 means the propeller spins clockwise seen from above its thrust axis, so its
reaction torque kappa T points along the thrust.
"""

from __future__ import annotations

import math
import os
import weakref
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from tiltquad.state import VehicleParams

MODEL_DIR: Path = Path(__file__).resolve().parent.parent / "models"
"""Directory of the MJCF files (``tiltquad.xml``: vehicle only, ``scene.xml``: with floor)."""

CORE_BODY = "tiltquad"
"""Name of the core body (the one with the free joint ``root``)."""

VARIANTS = ("realistic", "ideal")
"""The model variants `load_model` builds (docs/model.md, "Variants"): ``"realistic"``, the MJCF as
written (servos with speed and torque limits, spinning propellers, the lag on the rotor speed);
``"ideal"``, the paper's rigid body (massless tilt groups, no spin inertia, linear servos without
limits, the lag on the thrust)."""

INTEGRATORS = ("rk4", "implicitfast", "implicit", "euler")
"""MuJoCo integrators a plant can step the model with (`set_integrator`): ``"rk4"``, the
model's own (4th-order Runge-Kutta at 1 ms, what the accuracy checks of docs/model.md rest
on), and MuJoCo's cheaper first-order ones (docs/model.md, "Integrator", gives what each costs
in accuracy)."""


def set_integrator(model: mujoco.MjModel, name: str) -> None:
    """Make ``model`` step with the MuJoCo integrator ``name`` (one of `INTEGRATORS`), in place.
    Raises ValueError naming an unknown integrator."""
    if name not in INTEGRATORS:
        raise ValueError(f"unknown integrator {name!r}; choose one of {', '.join(INTEGRATORS)}")
    model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{name.upper()}")


def integrator_name(model: mujoco.MjModel) -> str:
    """The name (one of `INTEGRATORS`) of the integrator ``model`` steps with."""
    return mujoco.mjtIntegrator(int(model.opt.integrator)).name.removeprefix("mjINT_").lower()


# Mass and principal inertia left on each tilt body of the ideal variant: small enough to be
# negligible, large enough to keep MuJoCo's inertia checks and the mass matrix well defined.
_TINY_MASS = 1e-6  # kg
_TINY_INERTIA = 1e-10  # kg m^2

# Slots of a compiled dcmotor actuator's parameters (the same in MuJoCo 4.0.1 and 4.1): the
# controller's integral gain and supply limit in gainprm, its setpoint slew limit and integral
# clamp in dynprm. Only the ideal variant edits them (its servos' limits off); tests/test_model.py
# checks the result against MuJoCo's own torques.
_DC_KI, _DC_VMAX = 5, 7  # gainprm
_DC_SLEW, _DC_IMAX = 7, 8  # dynprm


# --------------------------------------------------------------------------------------------
# Loading


def load_model(
    path: str | os.PathLike[str] | None = None,
    *,
    variant: str | None = None,
    massless_tilt: bool | None = None,
    scene: bool = False,
) -> mujoco.MjModel:
    """Compile the tiltquad MJCF, as one of its `VARIANTS`.

    Args:
        path: an MJCF file that contains the vehicle (body ``tiltquad``). Default:
            ``MODEL_DIR / "tiltquad.xml"``, or ``MODEL_DIR / "scene.xml"`` with ``scene=True``.
        variant: ``"realistic"`` (default): the file as written. ``"ideal"``: the spec edited
            before compiling into the paper's rigid body, for the cross-check against its model
            (3): every body below the core keeps only a negligible mass (1e-6 kg) and inertia
            (1e-10 kg m^2) and the core takes theirs (total mass, centre of mass and zero-tilt
            inertia unchanged), each gimbal hinge's armature takes the removed inertia about
            its axis (same servo response at zero tilt); the propellers are welded to their
            mounts (no spin joint, no motor: no spin inertia, no gyroscopic or spin-up torque);
            the thrust actuators get the rotor lag as a first-order filter on the thrust
            (ctrl = commanded thrust, act = thrust) with the time constant of the realistic
            speed loop; the servos keep their PID gains without their supply, slew and integral
            limits (linear: no speed or torque limit, no steady offset). docs/model.md has the
            details.
        massless_tilt: the former name of the ideal variant: True means ``variant="ideal"``,
            False ``"realistic"``; None (default): not given.
        scene: load ``scene.xml`` (floor, light, sky) instead of the vehicle alone. Only with
            ``path=None``.

    Returns:
        The compiled model.

    Raises:
        FileNotFoundError: ``path`` does not name a file.
        ValueError: an unknown ``variant``, ``massless_tilt`` contradicting ``variant``, both
            ``path`` and ``scene`` given, the file does not parse or compile, or it has no body
            ``tiltquad``. The message names the file or the value.
    """
    variant = _variant(variant, massless_tilt)
    if path is None:
        path = MODEL_DIR / ("scene.xml" if scene else "tiltquad.xml")
    elif scene:
        raise ValueError(f"give either a path ({path}) or scene=True, not both")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no MJCF model file at {path}")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        model = spec.compile()
    except ValueError as err:
        raise ValueError(f"cannot compile MuJoCo model {path}: {err}") from err
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, CORE_BODY) < 0:
        raise ValueError(f"{path} has no body named {CORE_BODY!r}: not a tiltquad model")
    if variant == "ideal":
        model = _compile_ideal(spec, model)
    _LOADED[model] = (spec, _image(model))
    return model


def _variant(variant: str | None, massless_tilt: bool | None) -> str:
    """The variant name from `load_model`'s two spellings (ValueError naming a bad value)."""
    if variant is not None and variant not in VARIANTS:
        raise ValueError(
            f"unknown model variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    if massless_tilt is None:
        return variant or "realistic"
    implied = "ideal" if massless_tilt else "realistic"
    if variant is not None and variant != implied:
        raise ValueError(f"massless_tilt={massless_tilt!r} contradicts variant={variant!r}")
    return implied


def model_variant(model: mujoco.MjModel) -> str:
    """``"realistic"`` if the model's propellers spin on joints (``spin{i}``, driven by
    ``motor{i}``), else ``"ideal"`` (the rotor lag on the thrust actuators)."""
    found = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "spin1") >= 0
    return "realistic" if found else "ideal"


def _compile_ideal(spec: mujoco.MjSpec, model: mujoco.MjModel) -> mujoco.MjModel:
    """The ideal variant (`load_model`) of a compiled model and the spec it came from."""
    geometry = rotor_geometry(model)
    hover = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "hover")
    hover_thrust = (model.key_ctrl[hover, geometry.thrust_actuator_id].copy() if hover >= 0
                    else None)
    for i in range(geometry.n_rotors):
        if geometry.motor_actuator_id[i] >= 0:
            # Weld the propeller to its mount; its thrust actuator takes the speed loop's lag.
            spec.delete(spec.actuator(model.actuator(int(geometry.motor_actuator_id[i])).name))
            spec.delete(spec.joint(model.joint(int(geometry.spin_joint_id[i])).name))
            thrust = spec.actuator(model.actuator(int(geometry.thrust_actuator_id[i])).name)
            thrust.dyntype = mujoco.mjtDyn.mjDYN_FILTER
            thrust.dynprm = [float(geometry.time_constant[i])] + [0.0] * 9
            thrust.actdim = 1
        for ids in (geometry.servo_actuator_id, geometry.push_actuator_id):
            servo = spec.actuator(model.actuator(int(ids[i])).name)
            if servo.dyntype == mujoco.mjtDyn.mjDYN_DCMOTOR:
                gain, dyn = list(servo.gainprm), list(servo.dynprm)
                gain[_DC_VMAX], dyn[_DC_SLEW], dyn[_DC_IMAX] = 0.0, 0.0, 0.0
                servo.gainprm, servo.dynprm = gain, dyn
                servo.actdim = int(gain[_DC_KI] > 0)  # the integral; no slew state
    if hover >= 0:
        spec.delete(spec.key("hover"))
    model = _compile_massless_tilt(spec, spec.compile())
    if hover >= 0:
        # Hover: at rest, untilted, the thrust lag settled at the realistic keyframe's thrust.
        ctrl, act = np.zeros(model.nu), np.zeros(model.na)
        ctrl[geometry.thrust_actuator_id] = hover_thrust
        act[model.actuator_actadr[geometry.thrust_actuator_id]] = hover_thrust
        key = spec.add_key(name="hover")
        key.qpos, key.qvel, key.ctrl, key.act = model.qpos0, np.zeros(model.nv), ctrl, act
        model = spec.compile()
    return model


def _compile_massless_tilt(spec: mujoco.MjSpec, model: mujoco.MjModel) -> mujoco.MjModel:
    """Move the tilt bodies' mass and inertia into the core (and their hinge inertia into the
    joint armature), keeping the total mass, centre of mass and zero-tilt inertia."""
    core = _core_id(model)
    tilt = [b for b in _vehicle_bodies(model) if b != core]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mass, com, inertia = _composite_inertia(model, data, _vehicle_bodies(model))
    mass_matrix = _full_mass_matrix(model, data)

    for b in tilt:
        body = spec.body(model.body(b).name)
        body.mass = _TINY_MASS
        body.inertia = [_TINY_INERTIA] * 3
        body.fullinertia = [np.nan] + [0.0] * 5  # use mass/inertia/iquat
    tiny = spec.compile()
    tiny_data = mujoco.MjData(tiny)
    mujoco.mj_forward(tiny, tiny_data)

    # Servo dynamics unchanged: armature takes the hinge inertia the tilt bodies no longer have.
    tiny_matrix = _full_mass_matrix(tiny, tiny_data)
    for j in range(model.njnt):
        if model.jnt_bodyid[j] in tilt:
            dof = model.jnt_dofadr[j]
            spec.joint(model.joint(j).name).armature += (
                mass_matrix[dof, dof] - tiny_matrix[dof, dof]
            )

    # Core = whole vehicle minus the tiny tilt bodies, all in the core frame.
    rot = data.xmat[core].reshape(3, 3)
    com_b = rot.T @ (com - data.xpos[core])
    inertia_b = rot.T @ inertia @ rot
    core_mass = mass
    core_first_moment = mass * com_b
    core_inertia = inertia_b.copy()
    tiny_rot = tiny_data.xmat[core].reshape(3, 3)
    for b in tilt:
        m_b = tiny.body_mass[b]
        c_b = tiny_rot.T @ (tiny_data.xipos[b] - tiny_data.xpos[core])
        r_b = tiny_rot.T @ tiny_data.ximat[b].reshape(3, 3)
        core_inertia -= r_b @ np.diag(tiny.body_inertia[b]) @ r_b.T
        core_inertia -= _parallel_axis(m_b, c_b - com_b)
        core_mass -= m_b
        core_first_moment -= m_b * c_b
    core_com = core_first_moment / core_mass
    core_inertia -= _parallel_axis(core_mass, core_com - com_b)

    body = spec.body(CORE_BODY)
    body.mass = core_mass
    body.ipos = core_com
    off_diagonal = core_inertia - np.diag(np.diag(core_inertia))
    if np.abs(off_diagonal).max() <= 1e-12 * np.trace(core_inertia):
        # Principal axes = body axes: keep iquat = identity, body_inertia = diag(Ixx, Iyy, Izz).
        body.inertia = np.diag(core_inertia)
        body.iquat = [1.0, 0.0, 0.0, 0.0]
        body.fullinertia = [np.nan] + [0.0] * 5
    else:
        i = core_inertia
        body.fullinertia = [i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]
    return spec.compile()


# --------------------------------------------------------------------------------------------
# The physics-only twin of a model

# Every model load_model compiled, with its spec and its binary image (mj_saveModel) at that
# moment: a model that still matches its image is exactly what its spec compiles to.
_LOADED: weakref.WeakKeyDictionary[mujoco.MjModel, tuple[mujoco.MjSpec, np.ndarray]] = (
    weakref.WeakKeyDictionary()
)

# Arrays that describe only what discardvisual removes (geoms, materials, textures, meshes,
# skins, their names and bounding-volume trees), skipped by _same_dynamics; geom rows of the
# geoms kept are compared one by one.
_VISUAL_PREFIXES = ("geom_", "mat_", "tex_", "mesh_", "skin_", "name_", "names", "bvh_", "oct_")
_VISUAL_ARRAYS = {"body_geomadr", "body_geomnum", "body_bvhadr", "body_bvhnum"}
_VISUAL_SIZES = ("ngeom", "nmat", "ntex", "nmesh", "nskin", "nbvh", "noct", "nnames",
                 "npaths", "nbuffer", "signature")
_GEOM_LOOKS = {"geom_matid", "geom_rgba"}  # materials are discarded; colours do not matter


def _image(model: mujoco.MjModel) -> np.ndarray:
    image = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, image)
    return image


def physics_model(model: mujoco.MjModel) -> mujoco.MjModel | None:
    """The physics-only twin of a model that `load_model` compiled and nobody changed since.

    The model's spec compiled with ``compiler.discardvisual``: no visual-only geoms (contype =
    conaffinity = 0, not referenced by another element), materials or textures, so that
    kinematics and collision detection skip them (for tiltquad.xml 10 geoms instead of 36).
    Bodies, joints, actuators, sites, sensors, cameras and lights keep their ids; the geoms
    kept keep their order (contacts come out in the same order). Mass and inertia are
    explicit (every geom has mass 0), the statistics (``stat``) and ``dof_length`` (sleeping
    only; computed from geom sizes) are copied from ``model``; every other array of the twin
    is checked equal to the model's, the kept geoms' rows included. The twin then steps as
    the model does (the same arithmetic; tests/test_mujoco_plant.py).

    Args:
        model: a compiled tiltquad model.

    Returns:
        The twin, or None when ``model`` did not come from `load_model`, was modified since
        (its binary image differs), or the twin would differ in anything but the visual
        elements.
    """
    entry = _LOADED.get(model)
    if entry is None:
        return None
    spec, image = entry
    if not np.array_equal(_image(model), image):
        return None
    lean = spec.copy()
    lean.compiler.discardvisual = True
    for name in ("center", "extent", "meanmass", "meansize"):  # meaninertia: computed, unused
        setattr(lean.stat, name, getattr(model.stat, name))
    try:
        twin = lean.compile()
    except ValueError:
        return None
    if twin.nv != model.nv:
        return None
    twin.dof_length[:] = model.dof_length
    return twin if _same_dynamics(model, twin) else None


def _same_dynamics(model: mujoco.MjModel, twin: mujoco.MjModel) -> bool:
    """Whether ``twin`` differs from ``model`` only in the visual elements (see
    `physics_model`)."""
    kept = np.flatnonzero((model.geom_contype != 0) | (model.geom_conaffinity != 0))
    if len(kept) != twin.ngeom:
        return False
    for name in dir(model):
        if name.startswith("_"):
            continue
        value = getattr(model, name)
        if isinstance(value, np.ndarray):
            other = getattr(twin, name)
            if name.startswith("geom_"):
                if name in _GEOM_LOOKS:
                    continue
                value = value[kept]
            elif name.startswith(_VISUAL_PREFIXES) or name in _VISUAL_ARRAYS:
                continue
            if value.shape != other.shape or not np.array_equal(value, other, equal_nan=True):
                return False
        elif isinstance(value, int) and not name.startswith(_VISUAL_SIZES):
            if value != getattr(twin, name):
                return False
    for group in ("opt", "stat"):
        a, b = getattr(model, group), getattr(twin, group)
        for name in dir(a):
            value = getattr(a, name)
            if name.startswith("_") or callable(value):
                continue
            if not np.array_equal(value, getattr(b, name)):
                return False
    return True


# --------------------------------------------------------------------------------------------
# Rigid-body numbers


def vehicle_params(model: mujoco.MjModel) -> VehicleParams:
    """Total mass, zero-tilt inertia about the centre of mass and gravity of the compiled model.

    The inertia sums every body of the vehicle (core and rotor groups) with its parallel-axis
    term, at ``qpos0`` (zero tilt), and expresses it in the core body frame.

    Args:
        model: a compiled tiltquad model (vehicle or scene).

    Returns:
        ``VehicleParams`` with mass (kg), inertia diag(Ixx, Iyy, Izz) (shape (3,), kg m^2) and
        gravity (shape (3,), m/s^2, world frame).

    Raises:
        ValueError: the zero-tilt inertia is not diagonal in the core body frame.
    """
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mass, _, inertia = _composite_inertia(model, data, _vehicle_bodies(model))
    rot = data.xmat[_core_id(model)].reshape(3, 3)
    inertia_b = rot.T @ inertia @ rot
    off_diagonal = inertia_b - np.diag(np.diag(inertia_b))
    if np.abs(off_diagonal).max() > 1e-9 * np.trace(inertia_b):
        raise ValueError(f"zero-tilt inertia is not diagonal in the body frame:\n{inertia_b}")
    return VehicleParams(
        mass=float(mass), inertia=np.diag(inertia_b).copy(), gravity=model.opt.gravity.copy()
    )


def _core_id(model: mujoco.MjModel) -> int:
    core = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, CORE_BODY)
    if core < 0:
        raise ValueError(f"model has no body named {CORE_BODY!r}")
    return core


def _vehicle_bodies(model: mujoco.MjModel) -> list[int]:
    """Ids of the core body and every body below it."""
    core = _core_id(model)
    return [b for b in range(model.nbody) if model.body_rootid[b] == core]


def _parallel_axis(mass: float, r: np.ndarray) -> np.ndarray:
    """Inertia of a point mass at offset r about the origin, shape (3, 3)."""
    return mass * (np.dot(r, r) * np.eye(3) - np.outer(r, r))


def _composite_inertia(
    model: mujoco.MjModel, data: mujoco.MjData, bodies: list[int]
) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, world centre of mass (3,) and world-frame inertia about it (3, 3) of ``bodies``
    (needs ``mj_kinematics``)."""
    masses = model.body_mass[bodies]
    mass = masses.sum()
    com = masses @ data.xipos[bodies] / mass
    inertia = np.zeros((3, 3))
    for b in bodies:
        rot = data.ximat[b].reshape(3, 3)
        inertia += rot @ np.diag(model.body_inertia[b]) @ rot.T
        inertia += _parallel_axis(model.body_mass[b], data.xipos[b] - com)
    return mass, com, inertia


def _full_mass_matrix(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    return mass_matrix


# --------------------------------------------------------------------------------------------
# Rotor geometry and the wrench map


@dataclass(frozen=True)
class RotorGeometry:
    """Rotor layout and constants read from a compiled model (n rotors; n = 4 for tiltquad).

    Arrays are read-only. Ids index the compiled model they came from; -1 where the variant has
    no such element (the ideal variant has no spin joints and motors).

    Attributes:
        position: p_i, propeller centre (= pivot of both hinges) in the core body frame,
            shape (n, 3), m.
        arm_rotation: R_i, columns = arm frame axes in the core body frame: servo axis, push
            axis, thrust axis at zero tilt. Shape (n, 3, 3).
        spin: sigma_i = +-1, sign of the reaction torque along the thrust (+1: clockwise seen
            from above), shape (n,).
        kappa: k_m / k_f, reaction torque per thrust, m.
        kf: thrust coefficient k_f, T = k_f omega^2, N / (rad/s)^2.
        thrust_max: T_max, upper end of the thrust ctrlrange, shape (n,), N.
        time_constant: the first-order rotor lag, shape (n,), s: of the rotor speed (the motor's
            slow closed-loop pole) when the propellers spin, else of the thrust (its filter).
        spin_inertia: I_p, the propeller's inertia about its spin axis (the spin dof's own
            inertia, armature included), shape (n,), kg m^2; 0 without spin joints.
        servo_range: servo hinge limits [lo, hi], shape (n, 2), rad.
        push_range: push hinge limits [lo, hi], shape (n, 2), rad.
        servo_speed_limit, push_speed_limit: each hinge servo's no-load speed (its supply
            voltage over its back-EMF constant: the speed it cannot exceed unless an external
            torque drives it), shape (n,), rad/s; inf for a servo without a supply limit.
        servo_torque_limit, push_torque_limit: each hinge servo's stall torque, shape (n,),
            N m; inf without a limit.
        body_id: core body id.
        thrust_actuator_id, servo_actuator_id, push_actuator_id: actuator ids, shape (n,).
        motor_actuator_id: ids of the rotor motors ``motor{i}``, shape (n,).
        servo_joint_id, push_joint_id, spin_joint_id: hinge joint ids, shape (n,).
        servo_qposadr, push_qposadr: the hinges' addresses in ``qpos``, shape (n,).
        servo_dofadr, push_dofadr, spin_dofadr: the hinges' addresses in ``qvel``, shape (n,).
        thrust_site_id: site ids, shape (n,).
    """

    position: np.ndarray
    arm_rotation: np.ndarray
    spin: np.ndarray
    kappa: float
    kf: float
    thrust_max: np.ndarray
    time_constant: np.ndarray
    spin_inertia: np.ndarray
    servo_range: np.ndarray
    push_range: np.ndarray
    servo_speed_limit: np.ndarray
    push_speed_limit: np.ndarray
    servo_torque_limit: np.ndarray
    push_torque_limit: np.ndarray
    body_id: int
    thrust_actuator_id: np.ndarray
    servo_actuator_id: np.ndarray
    push_actuator_id: np.ndarray
    motor_actuator_id: np.ndarray
    servo_joint_id: np.ndarray
    push_joint_id: np.ndarray
    spin_joint_id: np.ndarray
    servo_qposadr: np.ndarray
    push_qposadr: np.ndarray
    servo_dofadr: np.ndarray
    push_dofadr: np.ndarray
    spin_dofadr: np.ndarray
    thrust_site_id: np.ndarray

    def __post_init__(self) -> None:
        for value in vars(self).values():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    @property
    def n_rotors(self) -> int:
        """Number of rotor groups n."""
        return len(self.spin)

    @property
    def km(self) -> float:
        """Torque coefficient k_m = kappa k_f, N m / (rad/s)^2."""
        return self.kappa * self.kf

    @property
    def omega_max(self) -> np.ndarray:
        """Rotor speed limit sqrt(T_max / k_f), shape (n,), rad/s."""
        return np.sqrt(self.thrust_max / self.kf)

    @property
    def spinning(self) -> bool:
        """Whether the propellers spin on joints driven by motors (the realistic variant): then
        the rotor speed carries the lag and the thrust follows from the speed."""
        return bool(np.all(self.spin_joint_id >= 0))

    @property
    def servo_rate(self) -> float:
        """The slowest hinge's speed limit, rad/s (inf: none): one rate limit for both hinges
        of every rotor, as the allocator's rate-aware layer takes it."""
        return float(min(self.servo_speed_limit.min(), self.push_speed_limit.min()))


def rotor_geometry(model: mujoco.MjModel) -> RotorGeometry:
    """Read the rotor geometry from a compiled model and check the assumptions of the wrench map.

    Rotor i (1-based) consists of actuator and site ``thrust{i}``, hinges and servo actuators
    ``servo{i}``, ``push{i}``, the custom numeric ``kf`` and, in the realistic variant, the
    spin hinge ``spin{i}`` of the propeller with its motor ``motor{i}``. Geometry is taken at
    ``qpos0`` (zero tilt). The servos' stall torque and no-load speed are MuJoCo's own actuator
    torques at a saturating position error, at rest and at 1 rad/s (`_servo_limits`).

    Args:
        model: a compiled tiltquad model.

    Returns:
        The rotor geometry.

    Raises:
        ValueError: a named element is missing, or the model breaks an assumption of the linear
            wrench map: the hinge axes and the thrust axis are not orthonormal and right-handed,
            the hinges do not meet at the thrust site, a thrust gear is not [0, 0, 1, 0, 0, +-kappa]
            with one common kappa, the thrust gain is not 1; or a spin hinge is not the thrust
            axis turning the way its drag torque opposes, its motor is not a speed loop on it,
            or some rotors spin and others do not.
    """
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # kinematics and the mass matrix at qpos0
    core = _core_id(model)
    core_rot = data.xmat[core].reshape(3, 3)

    def lookup(obj: mujoco.mjtObj, name: str) -> int:
        index = mujoco.mj_name2id(model, obj, name)
        if index < 0:
            raise ValueError(f"model has no {obj.name.removeprefix('mjOBJ_').lower()} {name!r}")
        return index

    n = 0
    while mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"thrust{n + 1}") >= 0:
        n += 1
    if n == 0:
        raise ValueError("model has no actuator 'thrust1'")
    rotors = range(1, n + 1)
    act = mujoco.mjtObj.mjOBJ_ACTUATOR
    jnt = mujoco.mjtObj.mjOBJ_JOINT
    thrust_act = np.array([lookup(act, f"thrust{i}") for i in rotors])
    servo_act = np.array([lookup(act, f"servo{i}") for i in rotors])
    push_act = np.array([lookup(act, f"push{i}") for i in rotors])
    servo_jnt = np.array([lookup(jnt, f"servo{i}") for i in rotors])
    push_jnt = np.array([lookup(jnt, f"push{i}") for i in rotors])
    spin_jnt = np.array([mujoco.mj_name2id(model, jnt, f"spin{i}") for i in rotors])
    motor_act = np.array([mujoco.mj_name2id(model, act, f"motor{i}") for i in rotors])
    site = np.array([lookup(mujoco.mjtObj.mjOBJ_SITE, f"thrust{i}") for i in rotors])
    kf_id = lookup(mujoco.mjtObj.mjOBJ_NUMERIC, "kf")

    gear = model.actuator_gear[thrust_act]
    if np.any(model.actuator_trntype[thrust_act] != mujoco.mjtTrn.mjTRN_SITE) or np.any(
        model.actuator_trnid[thrust_act, 0] != site
    ):
        raise ValueError("each actuator thrust{i} must act on site thrust{i}")
    if np.any(gear[:, [0, 1, 3, 4]] != 0) or np.any(gear[:, 2] != 1):
        raise ValueError(f"thrust gears must be [0, 0, 1, 0, 0, +-kappa], got\n{gear}")
    if np.any(model.actuator_gainprm[thrust_act, 0] != 1) or np.any(
        model.actuator_biastype[thrust_act] != mujoco.mjtBias.mjBIAS_NONE
    ):
        raise ValueError("thrust actuators must have gain 1 and no bias (ctrl in N)")
    kappa = np.abs(gear[:, 5])
    if np.ptp(kappa) > 1e-12 * kappa.max() or kappa.min() == 0:
        raise ValueError(f"thrust reaction torques must share one kappa > 0, got {gear[:, 5]}")
    spinning = spin_jnt >= 0
    if spinning.any() and not spinning.all():
        raise ValueError(f"only some rotors have a spin joint: {np.flatnonzero(spinning) + 1}")
    if np.any(spinning != (motor_act >= 0)):
        raise ValueError("every spin joint spin{i} needs its motor motor{i}, and only those")

    position = np.empty((n, 3))
    arm_rotation = np.empty((n, 3, 3))
    for k in range(n):
        site_pos = data.site_xpos[site[k]]
        for j in (servo_jnt[k], push_jnt[k], *([spin_jnt[k]] if spinning[k] else [])):
            offset = site_pos - data.xanchor[j]
            miss = offset - np.dot(offset, data.xaxis[j]) * data.xaxis[j]
            if np.linalg.norm(miss) > 1e-9:
                raise ValueError(
                    f"hinge {model.joint(j).name!r} misses site thrust{k + 1} by "
                    f"{np.linalg.norm(miss):.3g} m"
                )
        thrust_axis = data.site_xmat[site[k]].reshape(3, 3)[:, 2]
        axes = np.column_stack([data.xaxis[servo_jnt[k]], data.xaxis[push_jnt[k]], thrust_axis])
        rot = core_rot.T @ axes
        if np.abs(rot.T @ rot - np.eye(3)).max() > 1e-9 or np.linalg.det(rot) < 0:
            raise ValueError(
                f"rotor {k + 1}: servo axis, push axis and thrust axis are not a right-handed "
                f"orthonormal frame:\n{rot}"
            )
        if spinning[k]:
            # The spin joint turns the propeller the way its drag torque sigma kappa T z opposes:
            # its axis is -sigma z, so rotor speeds are positive.
            turn = float(np.dot(data.xaxis[spin_jnt[k]], thrust_axis))
            if abs(turn + np.sign(gear[k, 5])) > 1e-9:
                sign = -np.sign(gear[k, 5])
                raise ValueError(
                    f"spin{k + 1}: the axis must be the thrust axis times {sign:+.0f} (the drag "
                    f"torque opposes the spin), got axis . z = {turn:.6g}")
            body = model.site_bodyid[site[k]]
            if model.jnt_bodyid[spin_jnt[k]] != body:
                raise ValueError(f"site thrust{k + 1} must be on the spinning body of spin{k + 1}")
            m = motor_act[k]
            if (model.actuator_trntype[m] != mujoco.mjtTrn.mjTRN_JOINT
                    or model.actuator_trnid[m, 0] != spin_jnt[k]):
                raise ValueError(f"motor{k + 1} must act on joint spin{k + 1}")
        position[k] = core_rot.T @ (site_pos - data.xpos[core])
        arm_rotation[k] = rot

    mass_matrix = _full_mass_matrix(model, data)
    spin_dof = np.where(spinning, model.jnt_dofadr[np.maximum(spin_jnt, 0)], -1)
    spin_inertia = np.where(spinning, np.diag(mass_matrix)[np.maximum(spin_dof, 0)], 0.0)
    if spinning.all():
        time_constant = np.array([_speed_time_constant(model, int(motor_act[k]),
                                                       float(spin_inertia[k]))
                                  for k in range(n)])
    else:
        time_constant = model.actuator_dynprm[thrust_act, 0].copy()
    servo_torque, servo_speed = _servo_limits(model, servo_act, servo_jnt)
    push_torque, push_speed = _servo_limits(model, push_act, push_jnt)

    return RotorGeometry(
        position=position,
        arm_rotation=arm_rotation,
        spin=np.sign(gear[:, 5]),
        kappa=float(kappa[0]),
        kf=float(model.numeric_data[model.numeric_adr[kf_id]]),
        thrust_max=model.actuator_ctrlrange[thrust_act, 1].copy(),
        time_constant=time_constant,
        spin_inertia=spin_inertia,
        servo_range=model.jnt_range[servo_jnt].copy(),
        push_range=model.jnt_range[push_jnt].copy(),
        servo_speed_limit=servo_speed,
        push_speed_limit=push_speed,
        servo_torque_limit=servo_torque,
        push_torque_limit=push_torque,
        body_id=core,
        thrust_actuator_id=thrust_act,
        servo_actuator_id=servo_act,
        push_actuator_id=push_act,
        motor_actuator_id=motor_act,
        servo_joint_id=servo_jnt,
        push_joint_id=push_jnt,
        spin_joint_id=spin_jnt,
        servo_qposadr=model.jnt_qposadr[servo_jnt].copy(),
        push_qposadr=model.jnt_qposadr[push_jnt].copy(),
        servo_dofadr=model.jnt_dofadr[servo_jnt].copy(),
        push_dofadr=model.jnt_dofadr[push_jnt].copy(),
        spin_dofadr=spin_dof,
        thrust_site_id=site,
    )


def _speed_time_constant(model: mujoco.MjModel, motor: int, inertia: float) -> float:
    """The rotor speed's first-order lag of a motor on a spin joint of the given inertia, s.

    An integrating speed loop (``general``: dyntype integrator, act = the integral of the
    commanded speed, gain kp, bias [0, -kp, -kv]) gives I s^2 + kv s + kp: its slow pole is the
    lag, tau = 2 I / (kv - sqrt(kv^2 - 4 I kp)) (2 I / kv if the poles are complex). A
    velocity servo (no dynamics, bias [0, 0, -kv]) gives tau = I / kv."""
    name = model.actuator(motor).name
    gain, bias = model.actuator_gainprm[motor], model.actuator_biasprm[motor]
    fixed_affine = (model.actuator_gaintype[motor] == mujoco.mjtGain.mjGAIN_FIXED
                    and model.actuator_biastype[motor] == mujoco.mjtBias.mjBIAS_AFFINE)
    kv = -float(bias[2])
    if fixed_affine and model.actuator_dyntype[motor] == mujoco.mjtDyn.mjDYN_INTEGRATOR:
        kp = float(gain[0])
        if not (kp > 0 and kv > 0 and abs(bias[1] + kp) <= 1e-12 * kp and bias[0] == 0):
            raise ValueError(f"{name}: an integrating speed loop needs gain kp > 0 and bias "
                             f"[0, -kp, -kv] with kv > 0, got gain {gain[0]}, bias {bias[:3]}")
        disc = kv * kv - 4.0 * inertia * kp
        return 2.0 * inertia / (kv - math.sqrt(disc)) if disc > 0 else 2.0 * inertia / kv
    if fixed_affine and model.actuator_dyntype[motor] == mujoco.mjtDyn.mjDYN_NONE and kv > 0:
        return inertia / kv
    raise ValueError(f"{name}: the rotor motor must be a speed loop (an integrating one, or a "
                     "velocity servo)")


def _servo_limits(model: mujoco.MjModel, actuators: np.ndarray,
                  joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stall torque (N m) and no-load speed (rad/s) of hinge servos, shapes (n,), from MuJoCo's
    own actuator forces: at rest (qpos0, act and ctrl 0) with the hinge turned 10 and 20 rad
    away from the command (equal torques: the servo is at its limit) and at 10 rad with the
    hinge moving at 1 rad/s towards the command. A limited servo's torque falls on the line
    tau_stall (1 - w / w_noload); inf where the torque is unlimited (it grows with the error)
    or does not fall with the speed."""
    data = mujoco.MjData(model)
    qadr, dadr = model.jnt_qposadr[joints], model.jnt_dofadr[joints]
    force = []
    for error, speed in ((10.0, 0.0), (20.0, 0.0), (10.0, 1.0)):
        mujoco.mj_resetData(model, data)
        data.qpos[qadr] -= error
        data.qvel[dadr] = speed
        mujoco.mj_forward(model, data)
        force.append(data.actuator_force[actuators].copy())
    stall, double, moving = force
    limited = np.abs(double - stall) <= 1e-9 * np.abs(stall)
    slope = stall - moving  # N m per rad/s
    torque = np.where(limited, stall, np.inf)
    with np.errstate(divide="ignore"):
        speed = np.where(limited & (slope > 1e-12 * np.abs(stall)), stall / slope, np.inf)
    return torque, speed


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix S(v), S(v) x = v x x."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def wrench_map(model_or_geometry: mujoco.MjModel | RotorGeometry) -> np.ndarray:
    """The constant map A from arm-frame thrust vectors to the body wrench (docs/allocation.md).

    w = [u; tau_b] = A f with f = [f_1; ...; f_n], f_i in rotor i's arm frame (N); u is the body
    force (N) and tau_b the body torque about the core body origin = centre of mass (N m), both in
    the core body frame. A_i = [R_i ; (S(p_i) + sigma_i kappa I) R_i].

    Args:
        model_or_geometry: a compiled model or its :class:`RotorGeometry`.

    Returns:
        A, shape (6, 3 n); columns 3 i .. 3 i + 2 belong to rotor i + 1.
    """
    geometry = (
        model_or_geometry
        if isinstance(model_or_geometry, RotorGeometry)
        else rotor_geometry(model_or_geometry)
    )
    n = geometry.n_rotors
    a = np.empty((6, 3 * n))
    for i in range(n):
        rot = geometry.arm_rotation[i]
        arm = _skew(geometry.position[i]) + geometry.spin[i] * geometry.kappa * np.eye(3)
        a[:3, 3 * i : 3 * i + 3] = rot
        a[3:, 3 * i : 3 * i + 3] = arm @ rot
    return a


def thrust_vectors_from_angles(
    geometry: RotorGeometry,
    servo: np.ndarray,
    push: np.ndarray,
    thrust: np.ndarray,
) -> np.ndarray:
    """Forward kinematics of the gimbals: arm-frame thrust vectors from hinge angles.

    f_i = T_i [sin(beta_i), -sin(alpha_i) cos(beta_i), cos(alpha_i) cos(beta_i)], i.e. the thrust
    axis e_z turned by push beta_i about the arm frame's y, then by servo alpha_i about its x
    (the MJCF chain core -> servo{i} -> push{i}).

    Args:
        geometry: the rotor geometry (sets n).
        servo: servo angles alpha_i, shape (n,), rad.
        push: push angles beta_i, shape (n,), rad.
        thrust: thrust magnitudes T_i, shape (n,), N.

    Returns:
        f, shape (n, 3), N; ``f.ravel()`` is the f of :func:`wrench_map`.
    """
    n = geometry.n_rotors
    alpha, beta, magnitude = (
        np.broadcast_to(np.asarray(x, float), (n,)) for x in (servo, push, thrust)
    )
    return magnitude[:, None] * np.column_stack(
        [np.sin(beta), -np.sin(alpha) * np.cos(beta), np.cos(alpha) * np.cos(beta)]
    )


def wrenches_from_angles(
    geometry: RotorGeometry, servo: np.ndarray, push: np.ndarray, thrust: np.ndarray
) -> np.ndarray:
    """Body wrenches [u; tau_b] of many actuator states at once: servo, push (rad) and thrust
    (N) of shape (N, n) -> (N, 6), N and N m (the batched `thrust_vectors_from_angles`
    followed by `wrench_map`; for evaluating a whole flight log after the fact)."""
    alpha, beta, magnitude = (np.asarray(x, dtype=float) for x in (servo, push, thrust))
    f = magnitude[..., None] * np.stack(
        [np.sin(beta), -np.sin(alpha) * np.cos(beta), np.cos(alpha) * np.cos(beta)], axis=-1
    )
    return f.reshape(f.shape[0], -1) @ wrench_map(geometry).T
