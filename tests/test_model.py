"""Tests of the MuJoCo model (models/*.xml) and tiltquad.model, in both variants.

Oracles: the paper's nominal mass and inertia, MuJoCo's own mass matrix, qfrc_actuator and
actuator torques, and the closed-form responses of the linear servo (PID on the hinge inertia)
and of the rotor lags. The model files' own physics in plain MuJoCo (servo limits, gyroscopic
and spin-up torques, landing, formatting): tests/test_model_files_menagerie.py.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import mujoco
import numpy as np
import pytest
from helpers import mujoco_warnings

from tiltquad.model import (
    MODEL_DIR,
    VARIANTS,
    RotorGeometry,
    load_model,
    model_variant,
    physics_model,
    rotor_geometry,
    thrust_vectors_from_angles,
    vehicle_params,
    wrench_map,
)

PAPER_MASS = 2.878  # kg, Table 2
PAPER_INERTIA = np.array([0.04463, 0.04463, 0.08844])  # kg m^2, Table 1 (nominal)
MASS_RTOL = 1e-9  # the model's numbers are chosen to give the paper's exactly
WRENCH_RTOL = 1e-9

MODELS = {
    "vehicle": {},
    "vehicle-ideal": {"variant": "ideal"},
    "scene": {"scene": True},
    "scene-ideal": {"scene": True, "variant": "ideal"},
}
#: The documented servo classes (models/README.md): stall torque (N m) and no-load speed,
#: 0.10 s per 60 deg (rad/s).
SERVO_STALL = {"servo": 1.5, "push": 0.6}
NO_LOAD_SPEED = np.pi / 3 / 0.10


@pytest.fixture(scope="module", params=list(MODELS), ids=list(MODELS))
def any_model(request: pytest.FixtureRequest) -> mujoco.MjModel:
    return load_model(**MODELS[request.param])


@pytest.fixture(scope="module", params=list(VARIANTS), ids=list(VARIANTS))
def vehicle(request: pytest.FixtureRequest) -> mujoco.MjModel:
    return load_model(variant=request.param)


@pytest.fixture(scope="module")
def scene() -> mujoco.MjModel:
    return load_model(scene=True)


def hover_data(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    mujoco.mj_forward(model, data)
    return data


def random_unit_quaternion(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


# --------------------------------------------------------------------------------------------
# Compiling and stepping (Menagerie's model test)


@pytest.mark.parametrize("name", list(MODELS))
def test_compiles_without_warnings(name: str) -> None:
    with mujoco_warnings() as messages:
        model = load_model(**MODELS[name])
        mujoco.mj_forward(model, mujoco.MjData(model))
    assert messages == []


def test_steps_under_random_controls_without_warnings(any_model: mujoco.MjModel) -> None:
    model = any_model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(20240603)
    low, high = model.actuator_ctrlrange.T
    n_steps = round(2.0 / model.opt.timestep)
    with mujoco_warnings() as messages:
        for _ in range(n_steps):
            data.ctrl[:] = rng.uniform(low, high)
            mujoco.mj_step(model, data)
    assert messages == []
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert data.time == pytest.approx(2.0)


def test_hover_keyframe_is_an_equilibrium(any_model: mujoco.MjModel) -> None:
    """1 s from the hover keyframe (the thrust controls held, as written in it): nothing
    accelerates, the vehicle and its gimbals stay still, the propellers (realistic) keep their
    speed and the thrust lags (ideal) their settled value."""
    model = any_model
    geometry = rotor_geometry(model)
    data = hover_data(model)
    start, speed = data.qpos.copy(), data.qvel.copy()
    mujoco.mj_step(model, data, nstep=round(1.0 / model.opt.timestep))
    assert np.abs(data.qacc).max() < 1e-6
    spins = geometry.spin_dofadr[geometry.spin_dofadr >= 0]
    angles = model.jnt_qposadr[geometry.spin_joint_id[geometry.spin_joint_id >= 0]]
    assert np.abs(np.delete(data.qvel, spins)).max() < 1e-9
    assert np.abs(np.delete(data.qpos - start, angles)).max() < 1e-9
    np.testing.assert_allclose(data.qvel[spins], speed[spins], rtol=1e-12)
    np.testing.assert_allclose(data.qpos[angles], speed[spins] * data.time, rtol=1e-9)
    if not geometry.spinning:
        lagged = model.actuator_actadr[geometry.thrust_actuator_id]
        np.testing.assert_allclose(data.act[lagged], data.ctrl[geometry.thrust_actuator_id],
                                   rtol=1e-12)


def test_sensors_at_hover(vehicle: mujoco.MjModel) -> None:
    model = vehicle
    data = hover_data(model)
    np.testing.assert_allclose(data.sensor("body_quat").data, [1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(data.sensor("body_gyro").data, 0, atol=1e-12)
    # An accelerometer in hover reads the specific force -g.
    np.testing.assert_allclose(data.sensor("body_linacc").data, -model.opt.gravity, atol=1e-9)


# --------------------------------------------------------------------------------------------
# Mass properties


def test_mass_and_inertia_are_the_papers(vehicle: mujoco.MjModel) -> None:
    params = vehicle_params(vehicle)
    assert params.mass == pytest.approx(PAPER_MASS, rel=MASS_RTOL)
    np.testing.assert_allclose(params.inertia, PAPER_INERTIA, rtol=MASS_RTOL)
    np.testing.assert_array_equal(params.gravity, vehicle.opt.gravity)


def test_vehicle_params_agree_with_mujoco_mass_matrix(vehicle: mujoco.MjModel) -> None:
    """The free joint's block of M is the composite rigid-body inertia about the body origin."""
    model = vehicle
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    params = vehicle_params(model)
    np.testing.assert_allclose(mass_matrix[:3, :3], params.mass * np.eye(3), rtol=1e-12)
    # Zero coupling block: the centre of mass is at the body origin.
    np.testing.assert_allclose(mass_matrix[:3, 3:6], 0, atol=1e-12)
    np.testing.assert_allclose(
        mass_matrix[3:6, 3:6], np.diag(params.inertia), rtol=1e-12, atol=1e-15
    )


def test_ideal_variant_moves_the_rotor_groups_mass_into_the_core() -> None:
    default, massless = load_model(), load_model(variant="ideal")
    core = default.body("tiltquad").id
    tilt = [b for b in range(default.nbody) if default.body_rootid[b] == core and b != core]
    assert np.all(default.body_mass[tilt] >= 0.03)
    assert np.all(massless.body_mass[tilt] <= 1e-6)
    assert np.all(massless.body_inertia[tilt] <= 1e-10)
    assert massless.body_mass[core] == pytest.approx(PAPER_MASS, rel=1e-5)
    # The core's principal axes stay the body axes, so the plant can write diag inertia to it.
    np.testing.assert_array_equal(massless.body_iquat[core], [1, 0, 0, 0])
    np.testing.assert_allclose(massless.body_inertia[core], PAPER_INERTIA, rtol=1e-4)


@pytest.mark.parametrize("variant", VARIANTS)
def test_centre_of_mass_stays_at_the_body_origin_for_any_tilt(variant: str) -> None:
    model = load_model(variant=variant)
    geometry = rotor_geometry(model)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    spins = model.jnt_qposadr[geometry.spin_joint_id[geometry.spin_joint_id >= 0]]
    for _ in range(20):
        data.qpos[3:7] = random_unit_quaternion(rng)
        data.qpos[geometry.servo_qposadr] = rng.uniform(*geometry.servo_range.T)
        data.qpos[geometry.push_qposadr] = rng.uniform(*geometry.push_range.T)
        data.qpos[spins] = rng.uniform(-np.pi, np.pi, len(spins))
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        np.testing.assert_allclose(data.subtree_com[geometry.body_id], data.qpos[:3], atol=1e-12)


# --------------------------------------------------------------------------------------------
# Rotor geometry and the wrench map


def test_rotor_geometry_layout() -> None:
    geometry = rotor_geometry(load_model())
    assert geometry.n_rotors == 4
    # X layout, arms at +-45 and +-135 deg, all at one arm length in the plane of the COM.
    angles = np.degrees(np.arctan2(geometry.position[:, 1], geometry.position[:, 0]))
    np.testing.assert_allclose(angles, [45, 135, -135, -45], atol=1e-9)
    arm_length = np.linalg.norm(geometry.position, axis=1)
    np.testing.assert_allclose(arm_length, arm_length[0], rtol=1e-12)
    np.testing.assert_allclose(geometry.position[:, 2], 0, atol=1e-12)
    for p, rot in zip(geometry.position, geometry.arm_rotation, strict=True):
        np.testing.assert_allclose(rot[:, 0], p / np.linalg.norm(p), atol=1e-12)  # servo = arm
        np.testing.assert_allclose(rot[:, 2], [0, 0, 1], atol=1e-12)  # thrust at zero tilt
    # Spin in diagonal pairs.
    assert geometry.spin[0] == geometry.spin[2] == -geometry.spin[1] == -geometry.spin[3]
    np.testing.assert_allclose(geometry.servo_range, [[-np.pi / 2, np.pi / 2]] * 4)
    np.testing.assert_allclose(geometry.push_range, [[-np.pi / 2, np.pi / 2]] * 4)


@pytest.mark.parametrize("variant", VARIANTS)
def test_wrench_map_matches_mujoco_qfrc_actuator(variant: str) -> None:
    """A f against MuJoCo's generalised actuator force on the free joint (the drag torque
    acting on the spinning propeller included; the motors' torques are internal)."""
    model = load_model(variant=variant)
    geometry = rotor_geometry(model)
    a = wrench_map(model)
    data = mujoco.MjData(model)
    act = model.actuator_actadr[geometry.thrust_actuator_id]
    spins = model.jnt_qposadr[geometry.spin_joint_id[geometry.spin_joint_id >= 0]]
    rng = np.random.default_rng(42)
    for _ in range(64):
        servo = rng.uniform(*geometry.servo_range.T)
        push = rng.uniform(*geometry.push_range.T)
        thrust = rng.uniform(0, geometry.thrust_max)
        data.qpos[:3] = rng.normal(size=3)
        data.qpos[3:7] = random_unit_quaternion(rng)
        data.qpos[geometry.servo_qposadr] = servo
        data.qpos[geometry.push_qposadr] = push
        data.qpos[spins] = rng.uniform(-np.pi, np.pi, len(spins))
        data.qvel[:] = 0
        data.ctrl[:] = 0
        data.act[:] = 0
        if geometry.spinning:  # force = ctrl (the thrust written from the spin speed)
            data.ctrl[geometry.thrust_actuator_id] = thrust
        else:  # force = gain * act for the lagged rotors
            data.act[act] = thrust
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.actuator_force[geometry.thrust_actuator_id], thrust)

        rot = data.xmat[geometry.body_id].reshape(3, 3)
        # Free joint: linear dofs take the world-frame force, angular dofs the body-frame torque
        # about the body origin (their velocities are world linear and body angular velocity).
        qfrc = data.qfrc_actuator[:6]
        mujoco_wrench = np.concatenate([rot.T @ qfrc[:3], qfrc[3:]])
        f = thrust_vectors_from_angles(geometry, servo, push, thrust)
        mapped = a @ f.ravel()
        err = np.linalg.norm(mapped - mujoco_wrench) / np.linalg.norm(mujoco_wrench)
        assert err < WRENCH_RTOL

        # The forward kinematics also agree with the thrust sites' z axes.
        for i, site in enumerate(geometry.thrust_site_id):
            z_body = rot.T @ data.site_xmat[site].reshape(3, 3)[:, 2]
            np.testing.assert_allclose(
                geometry.arm_rotation[i] @ f[i], thrust[i] * z_body, atol=1e-12 * thrust[i]
            )


def test_angle_convention_round_trip() -> None:
    """The allocator's inverse: alpha = atan2(-f_y, f_z), beta = atan2(f_x, hypot(f_y, f_z))."""
    geometry = rotor_geometry(load_model())
    rng = np.random.default_rng(3)
    for _ in range(50):
        servo = rng.uniform(-1.5, 1.5, 4)
        push = rng.uniform(-1.5, 1.5, 4)
        thrust = rng.uniform(0.1, 20, 4)
        f = thrust_vectors_from_angles(geometry, servo, push, thrust)
        np.testing.assert_allclose(np.linalg.norm(f, axis=1), thrust, rtol=1e-12)
        np.testing.assert_allclose(np.arctan2(-f[:, 1], f[:, 2]), servo, atol=1e-12)
        beta = np.arctan2(f[:, 0], np.hypot(f[:, 1], f[:, 2]))
        np.testing.assert_allclose(beta, push, atol=1e-12)


def untilted_rank(geometry: RotorGeometry) -> int:
    """Rank of the fixed-rotor (zero tilt) allocation: the f_z columns of A."""
    return int(np.linalg.matrix_rank(wrench_map(geometry)[:, 2::3]))


def test_wrench_map_has_full_rank_and_independent_yaw() -> None:
    geometry = rotor_geometry(load_model())
    assert np.linalg.matrix_rank(wrench_map(geometry)) == 6
    # Untilted, the vehicle is an ordinary quad: thrust, roll, pitch and yaw independent.
    assert untilted_rank(geometry) == 4


@pytest.mark.parametrize(
    "spin",
    [[1, 1, -1, -1], [1, -1, -1, 1], [1, 1, 1, 1]],
    ids=["same-side-left-right", "same-side-front-back", "all-same"],
)
def test_rank_check_catches_wrong_spin_directions(spin: list[int]) -> None:
    """The Skydio X2 bug: spins by side make the yaw row dependent; the rank test sees it."""
    geometry = dataclasses.replace(rotor_geometry(load_model()), spin=np.array(spin, float))
    assert untilted_rank(geometry) == 3


def test_rotor_geometry_rejects_a_broken_gimbal() -> None:
    spec = mujoco.MjSpec.from_file(str(MODEL_DIR / "tiltquad.xml"))
    spec.site("thrust2").pos = [0.0, 0.0, 0.01]  # propeller off the hinge intersection
    with pytest.raises(ValueError, match="misses site thrust2"):
        rotor_geometry(spec.compile())


def test_thrust_limit_allows_the_papers_manoeuvres() -> None:
    """Hold position (or accelerate at 3 m/s^2) at any attitude up to 1 rad: the least-norm
    allocation keeps every rotor inside its hemisphere with at least 40 % thrust to spare."""
    model = load_model()
    geometry = rotor_geometry(model)
    params = vehicle_params(model)
    pinv = np.linalg.pinv(wrench_map(geometry))
    rng = np.random.default_rng(11)
    for _ in range(200):
        eta = rng.uniform(-1, 1, 3)
        rot = np.zeros(9)
        quat = np.zeros(4)
        mujoco.mju_euler2Quat(quat, eta[::-1], "ZYX")
        mujoco.mju_quat2Mat(rot, quat)
        accel = rng.normal(size=3)
        accel *= 3.0 / np.linalg.norm(accel)
        force_world = params.mass * (accel - params.gravity)
        f = (pinv @ np.concatenate([rot.reshape(3, 3).T @ force_world, np.zeros(3)])).reshape(4, 3)
        assert np.all(f[:, 2] >= 0)
        assert np.all(np.linalg.norm(f, axis=1) <= 0.6 * geometry.thrust_max)


# --------------------------------------------------------------------------------------------
# Actuator dynamics


def hinge_inertia(model: mujoco.MjModel, dof: int) -> float:
    """The inertia a hinge servo drives on the free-floating vehicle at zero tilt:
    1 / (M^-1)_jj, armature included (kg m^2)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    return 1.0 / np.linalg.inv(mass_matrix)[dof, dof]


def servo_gains(model: mujoco.MjModel, actuator: int) -> tuple[float, float, float]:
    """kp (N m/rad), kd (N m s/rad), ki (N m/(rad s)) of a hinge servo below its limits, as
    MuJoCo's own torque changes with the hinge angle, its speed and the integral state (the
    last activation; with actearly the integral's Euler step adds ki h to kp, included)."""
    data = mujoco.MjData(model)
    dof = model.jnt_dofadr[model.actuator_trnid[actuator, 0]]
    qadr = model.jnt_qposadr[model.actuator_trnid[actuator, 0]]
    last = model.actuator_actadr[actuator] + model.actuator_actnum[actuator] - 1

    def torque(dq: float = 0.0, dv: float = 0.0, dz: float = 0.0) -> float:
        mujoco.mj_resetData(model, data)
        data.qpos[qadr] += dq
        data.qvel[dof] += dv
        if dz:
            data.act[last] += dz
        mujoco.mj_forward(model, data)
        return float(data.actuator_force[actuator])

    eps = 1e-4
    kp = -(torque(dq=eps) - torque(dq=-eps)) / (2 * eps)
    kd = -(torque(dv=eps) - torque(dv=-eps)) / (2 * eps)
    ki = (torque(dz=eps) - torque(dz=-eps)) / (2 * eps) if model.actuator_actnum[actuator] else 0.0
    return kp, kd, ki


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("name", ["servo1", "push3"])
def test_servo_step_response_is_the_documented_linear_servo(name: str, variant: str) -> None:
    """A 0.005 rad step (below the torque limit and within one step of the slew limit): the
    hinge follows the linear PID on its inertia, I q'' = kp (r - q) - kd q' + ki z, z' = r - q,
    integrated exactly (matrix exponential), to 2e-3 of the step over 150 ms. Its PD part is the
    documented ~20 Hz, slightly underdamped servo."""
    from scipy.linalg import expm

    model = load_model(variant=variant)
    model.opt.gravity[:] = 0  # the servo alone: no thrust, no weight
    actuator = model.actuator(name).id
    dof = model.jnt_dofadr[model.actuator_trnid[actuator, 0]]
    inertia = hinge_inertia(model, dof)
    kp, kd, ki = servo_gains(model, actuator)
    omega, zeta = np.sqrt(kp / inertia), kd / (2 * np.sqrt(kp * inertia))
    bandwidth = omega * np.sqrt(1 - 2 * zeta**2 + np.sqrt((1 - 2 * zeta**2) ** 2 + 1))
    assert 15 <= bandwidth / (2 * np.pi) <= 25
    assert 0.6 <= zeta <= 1.0
    assert 5 <= ki / kp <= 20  # the integral removes an offset within ~0.1 s

    step = 0.005
    # State [q, q', z] with z the integral of r - q: x' = A x + b r.
    a = np.array([[0, 1, 0], [-kp / inertia, -kd / inertia, ki / inertia], [-1, 0, 0]])
    b = np.array([0, kp / inertia, 1]) * step
    data = mujoco.MjData(model)
    data.ctrl[actuator] = step
    qadr = model.jnt_qposadr[model.actuator_trnid[actuator, 0]]
    worst = 0.0
    for _ in range(150):
        mujoco.mj_step(model, data)
        t = data.time
        block = expm(np.block([[a, b[:, None]], [np.zeros((1, 4))]]) * t)
        expected = block[0, 3]  # x(t) from x(0) = 0 under the constant input
        worst = max(worst, abs(data.qpos[qadr] - expected))
    assert worst < 2e-3 * step


@pytest.mark.parametrize("kind", ["servo", "push"])
def test_servo_limits_are_the_documented_servo_class(kind: str) -> None:
    """The realistic servos' stall torque and no-load speed in RotorGeometry (read from MuJoCo's
    own torques) are the documented datasheet class, and MuJoCo's torque at the supply limit
    falls on the motor's line tau_stall (1 - w / w_noload) at any speed."""
    model = load_model()
    geometry = rotor_geometry(model)
    torque = getattr(geometry, f"{kind}_torque_limit")
    speed = getattr(geometry, f"{kind}_speed_limit")
    np.testing.assert_allclose(torque, SERVO_STALL[kind], rtol=1e-9)
    np.testing.assert_allclose(speed, NO_LOAD_SPEED, rtol=1e-4)
    assert geometry.servo_rate == pytest.approx(NO_LOAD_SPEED, rel=1e-4)
    actuator = getattr(geometry, f"{kind}_actuator_id")[0]
    joint = model.actuator_trnid[actuator, 0]
    data = mujoco.MjData(model)
    for w in (-5.0, 0.0, 3.0, 8.0, 12.0):  # 12 rad/s: beyond it the motor brakes
        mujoco.mj_resetData(model, data)
        data.qpos[model.jnt_qposadr[joint]] = -3.0  # far behind a command of 0
        data.qvel[model.jnt_dofadr[joint]] = w
        mujoco.mj_forward(model, data)
        line = torque[0] * (1 - w / speed[0])
        assert data.actuator_force[actuator] == pytest.approx(line, rel=1e-9, abs=1e-12)


def test_ideal_variant_servos_have_no_limits() -> None:
    """The ideal variant's servos are the realistic ones' PID gains without their supply,
    slew and integral limits: torque proportional to the error at any error, the same gains."""
    realistic, ideal = load_model(), load_model(variant="ideal")
    geometry = rotor_geometry(ideal)
    for field in ("servo_speed_limit", "push_speed_limit", "servo_torque_limit",
                  "push_torque_limit"):
        assert np.all(np.isinf(getattr(geometry, field))), field
    assert geometry.servo_rate == math.inf
    for name in ("servo2", "push4"):
        a, b = servo_gains(realistic, realistic.actuator(name).id), servo_gains(
            ideal, ideal.actuator(name).id)
        np.testing.assert_allclose(a, b, rtol=1e-6)
        data = mujoco.MjData(ideal)
        actuator = ideal.actuator(name).id
        data.qpos[ideal.jnt_qposadr[ideal.actuator_trnid[actuator, 0]]] = -1.0
        mujoco.mj_forward(ideal, data)
        assert data.actuator_force[actuator] == pytest.approx(b[0] * 1.0, rel=1e-9)


def test_spinning_rotors_carry_the_lag_on_their_speed() -> None:
    """Realistic: the propellers' spin inertia I_p is the documented 7.5e-5 kg m^2 (the spin
    dof's own inertia), the speed loop's slow pole is 30 ms, and a speed step follows
    I_p s^2 + kv s + kp (drag-free: thrust 0) with the slow pole as its lag. Ideal: no spin
    joint, the same 30 ms on the thrust (test_rotor_lag_is_first_order)."""
    model = load_model()
    geometry = rotor_geometry(model)
    assert geometry.spinning
    np.testing.assert_allclose(geometry.spin_inertia, 7.5e-5, rtol=1e-12)
    np.testing.assert_allclose(geometry.time_constant, 0.03, rtol=1e-9)
    ideal = rotor_geometry(load_model(variant="ideal"))
    assert not ideal.spinning
    np.testing.assert_array_equal(ideal.spin_joint_id, -1)
    np.testing.assert_array_equal(ideal.spin_inertia, 0.0)
    np.testing.assert_allclose(ideal.time_constant, geometry.time_constant, rtol=1e-12)
    assert model_variant(model) == "realistic"
    assert model_variant(load_model(variant="ideal")) == "ideal"


def test_rotor_lag_is_first_order() -> None:
    """The ideal variant: the thrust follows its command with the first-order lag."""
    model = load_model(variant="ideal")
    model.opt.gravity[:] = 0
    geometry = rotor_geometry(model)
    tau = geometry.time_constant[0]
    assert 0.02 <= tau <= 0.04
    data = mujoco.MjData(model)
    command = 10.0
    data.ctrl[geometry.thrust_actuator_id[0]] = command
    act = model.actuator_actadr[geometry.thrust_actuator_id[0]]
    for _ in range(3):
        mujoco.mj_step(model, data, nstep=round(tau / model.opt.timestep))
        expected = command * (1 - np.exp(-data.time / tau))
        assert data.act[act] == pytest.approx(expected, rel=1e-6)


def test_thrust_is_clamped_to_its_range() -> None:
    model = load_model()
    geometry = rotor_geometry(model)
    np.testing.assert_array_equal(model.actuator_ctrlrange[geometry.thrust_actuator_id, 0], 0)
    assert np.all(geometry.thrust_max > 2 * PAPER_MASS * 9.81 / 4)
    # Realistic 10-inch rotor: hover near 7000 rpm, top speed below 15000 rpm.
    hover_speed = np.sqrt(PAPER_MASS * 9.81 / 4 / geometry.kf)
    assert 5000 < hover_speed * 60 / (2 * np.pi) < 9000
    assert np.all(geometry.omega_max * 60 / (2 * np.pi) < 15000)


# --------------------------------------------------------------------------------------------
# Contacts


def test_vehicle_does_not_collide_with_itself(scene: mujoco.MjModel) -> None:
    model = scene
    geometry = rotor_geometry(model)
    body_of = model.body_rootid[model.geom_bodyid]
    vehicle = np.flatnonzero(body_of == geometry.body_id)
    floor = model.geom("floor").id
    colliding = {
        model.geom(g).name
        for g in vehicle
        if (model.geom_contype[g] & model.geom_conaffinity[floor])
        or (model.geom_contype[floor] & model.geom_conaffinity[g])
    }
    assert colliding == {"core"} | {f"{part}{i}" for part in ("leg", "prop") for i in range(1, 5)}
    # Pairs of the vehicle's own collision geoms: on one body (never collide) or on a body pair
    # the model excludes; geoms of other vehicles are not excluded (tests/
    # test_model_files_menagerie.py flies two into each other).
    excluded = {(int(x) >> 16, int(x) & 0xFFFF) for x in model.exclude_signature}
    for g in vehicle:
        for h in vehicle:
            pair = tuple(sorted((int(model.geom_bodyid[g]), int(model.geom_bodyid[h]))))
            compatible = (model.geom_contype[g] & model.geom_conaffinity[h]
                          or model.geom_contype[h] & model.geom_conaffinity[g])
            if compatible and pair[0] != pair[1]:
                assert pair in excluded, (model.geom(g).name, model.geom(h).name)
    # And in every gimbal position, nothing touches (the vehicle is in the air).
    data = mujoco.MjData(model)
    rng = np.random.default_rng(5)
    extremes = np.array([-np.pi / 2, np.pi / 2])
    for k in range(40):
        sample = rng.choice(extremes, size=(2, 4)) if k % 2 else rng.uniform(-1.6, 1.6, (2, 4))
        data.qpos[geometry.servo_qposadr], data.qpos[geometry.push_qposadr] = sample
        mujoco.mj_forward(model, data)
        assert data.ncon == 0


def test_vehicle_lands_on_its_legs(scene: mujoco.MjModel) -> None:
    model = scene
    geometry = rotor_geometry(model)
    floor = model.geom("floor").id
    floor_z = model.geom_pos[floor, 2]
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    legs = [model.geom(f"leg{i}").id for i in range(1, 5)]
    # Lowest point of each leg capsule relative to the centre of mass: the lower end of its
    # segment (half-length size[1] along its local z) minus its radius.
    lowest_leg = min(
        data.geom_xpos[g, 2]
        - model.geom_size[g, 1] * abs(data.geom_xmat[g, 8])
        - model.geom_size[g, 0]
        for g in legs
    )
    assert lowest_leg == pytest.approx(-0.15)
    data.qpos[2] = floor_z - lowest_leg - 1e-3  # legs 1 mm into the floor
    tilts = (-np.pi / 2, 0.0, np.pi / 2)  # propellers at their lowest, and level
    for servo, push in itertools.product(tilts, tilts):
        data.qpos[geometry.servo_qposadr] = servo
        data.qpos[geometry.push_qposadr] = push
        mujoco.mj_forward(model, data)
        assert data.ncon >= 4
        touching = {model.geom(g).name for c in data.contact[: data.ncon] for g in c.geom}
        assert touching == {"floor", "leg1", "leg2", "leg3", "leg4"}


def test_dropped_vehicle_comes_to_rest_on_its_legs(scene: mujoco.MjModel) -> None:
    model = scene
    data = mujoco.MjData(model)  # rotors off, untilted, 1.5 m above the floor
    with mujoco_warnings() as messages:
        mujoco.mj_step(model, data, nstep=round(3.0 / model.opt.timestep))
    assert messages == []
    floor_z = model.geom_pos[model.geom("floor").id, 2]
    assert data.qpos[2] - floor_z == pytest.approx(0.15, abs=1e-3)
    np.testing.assert_allclose(data.qpos[3:7], [1, 0, 0, 0], atol=1e-9)
    assert np.abs(data.qvel).max() < 1e-4


# --------------------------------------------------------------------------------------------
# Loading


def test_load_model_errors(tmp_path) -> None:
    missing = tmp_path / "nope.xml"
    with pytest.raises(FileNotFoundError, match="nope.xml"):
        load_model(missing)
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ValueError, match="broken.xml"):
        load_model(broken)
    other = tmp_path / "other.xml"
    other.write_text("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    with pytest.raises(ValueError, match="other.xml"):
        load_model(other)
    with pytest.raises(ValueError, match="either"):
        load_model(MODEL_DIR / "tiltquad.xml", scene=True)


def test_load_model_variants() -> None:
    """variant names the variant, massless_tilt is its former spelling, bad values are refused
    naming them."""
    assert load_model(massless_tilt=True).nq == load_model(variant="ideal").nq
    assert load_model(massless_tilt=False).nq == load_model().nq == load_model(
        variant="realistic").nq
    assert load_model(variant="ideal").nq == load_model().nq - 4  # no spin joints
    with pytest.raises(ValueError, match="'massless'"):
        load_model(variant="massless")
    with pytest.raises(ValueError, match="contradicts"):
        load_model(variant="realistic", massless_tilt=True)
    model = load_model(MODEL_DIR / "scene.xml", variant="ideal")
    assert model.geom("floor").id >= 0 and not rotor_geometry(model).spinning


def test_load_model_from_explicit_path_equals_default() -> None:
    a, b = load_model(MODEL_DIR / "tiltquad.xml"), load_model()
    assert a.nq == b.nq and a.nu == b.nu
    np.testing.assert_array_equal(a.body_inertia, b.body_inertia)


# --------------------------------------------------------------------------------------------
# The physics-only twin (faster, same physics)


def test_physics_twin_drops_only_visual_elements(any_model: mujoco.MjModel) -> None:
    model = any_model
    twin = physics_model(model)
    assert twin is not None
    collision = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    assert twin.ngeom == collision.sum() < model.ngeom
    assert [twin.geom(g).name for g in range(twin.ngeom)] == [
        model.geom(g).name for g in np.flatnonzero(collision)]  # same geoms, same order
    assert twin.ntex == 0 and twin.nmat == 0
    for kind, count in (("body", "nbody"), ("joint", "njnt"), ("actuator", "nu"),
                        ("site", "nsite"), ("sensor", "nsensor"), ("camera", "ncam")):
        assert getattr(twin, count) == getattr(model, count)
        for i in range(getattr(model, count)):
            assert getattr(twin, kind)(i).name == getattr(model, kind)(i).name
    for name in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "dof_armature",
                 "actuator_gear", "actuator_gainprm", "jnt_range", "dof_length"):
        np.testing.assert_array_equal(getattr(twin, name), getattr(model, name), err_msg=name)
    for field in dataclasses.fields(RotorGeometry):
        np.testing.assert_array_equal(getattr(rotor_geometry(twin), field.name),
                                      getattr(rotor_geometry(model), field.name))
    a, b = vehicle_params(twin), vehicle_params(model)
    assert a.mass == b.mass
    np.testing.assert_array_equal(a.inertia, b.inertia)


# The twin against the complete model: two computations (the twin's broad phase sees other
# geoms), so they agree to round-off, not bit for bit. 1 ulp of qpos, qvel and act at every
# step moves this drop by at most 3e-15 (m, rad) before its first contact (3e-14 m and
# 3e-13 m/s after it); TWIN_SAME is over 1e5 times that and far below the drop's integration
# error (halving the physics step moves it by 2e-4 rad of hinge angle before the contact).
# After the first contact a contact event may come a step earlier or later (a depth within
# round-off of 0): that changes the drop about as much as halving the physics step does
# (5e-3 m of position, 0.014 of the quaternion, 0.018 rad of hinge angle): the TWIN_LANDED
# bounds are 10 times that.
TWIN_SAME = 1e-9
TWIN_LANDED = {"xi": 5e-2, "quat": 0.14, "hinge": 0.18}


def test_physics_twin_steps_like_the_complete_model(scene: mujoco.MjModel) -> None:
    """Bare MuJoCo, a drop onto the floor with the gimbals swinging (contacts on and off): the
    same states to TWIN_SAME up to the first contact, which comes at the same step (to one
    step), the rotor states at every step to TWIN_SAME (no contact changes them), and after the
    first contact the pose and hinge angles within TWIN_LANDED."""
    twin = physics_model(scene)
    runs = []
    for model in (scene, twin):
        data = mujoco.MjData(model)
        data.qpos[2] = -1.1
        data.qvel[:6] = [0.3, -0.2, -1.0, 2.0, -1.5, 0.7]
        ncon, states = [], []
        for k in range(800):
            data.ctrl[8:] = 1.2 * np.sin(0.02 * k + np.arange(8))  # the gimbals
            data.ctrl[4:8] = 300.0  # the motors, rad/s
            data.ctrl[:4] = 3.0
            mujoco.mj_step(model, data)
            ncon.append(data.ncon)
            states.append(np.concatenate([data.qpos, data.qvel, data.act]))
        runs.append((np.array(ncon), np.array(states)))
    (ncon_full, full), (ncon_twin, lean) = runs
    nq, nv = scene.nq, scene.nv
    first = int(np.argmax(ncon_full > 0))
    assert ncon_full.max() > 0 and 50 < first < 700  # it hit the floor, after a free fall
    assert abs(int(np.argmax(ncon_twin > 0)) - first) <= 1
    clear = first - 1  # steps before any contact in either
    assert not ncon_twin[:clear].any()
    np.testing.assert_allclose(lean[:clear], full[:clear], rtol=0,
                               atol=TWIN_SAME * (1 + np.abs(full[:clear]).max()))
    act = slice(nq + nv, None)
    np.testing.assert_allclose(lean[:, act], full[:, act], rtol=0,
                               atol=TWIN_SAME * (1 + np.abs(full[:, act]).max()))
    for name, cols in (("xi", slice(0, 3)), ("quat", slice(3, 7)), ("hinge", slice(7, nq))):
        worst = np.abs(lean[clear:, cols] - full[clear:, cols]).max()
        assert worst <= TWIN_LANDED[name], (name, worst)


def test_physics_twin_only_for_unmodified_models() -> None:
    model = load_model(scene=True)
    model.opt.timestep = 5e-4  # changed after loading: the spec no longer describes it
    assert physics_model(model) is None
    model = load_model()
    model.body_mass[1] += 0.1
    assert physics_model(model) is None
    spec = mujoco.MjSpec.from_file(str(MODEL_DIR / "tiltquad.xml"))
    assert physics_model(spec.compile()) is None  # not from load_model
