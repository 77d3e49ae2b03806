"""Tests of tiltquad.plants.mujoco.MujocoPlant.

Oracles: the paper's model integrated independently (`PaperPlant`, RK4), the analytic damping of
Tables 1 and 2, MuJoCo's own mass matrix, generalised forces and qfrc_actuator, and finite
differences of the attitude.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from helpers import mujoco_warnings

from tiltquad import frames
from tiltquad.model import MODEL_DIR, load_model
from tiltquad.plants import (
    ActuatorCommand,
    MujocoPlant,
    NonFiniteCommandError,
    PaperPlant,
    PhysicsError,
    damping_force,
    damping_torque,
)
from tiltquad.state import State, Wrench
from tiltquad.uncertainty import Sinusoids, Uncertainty

# The cross-check: same eta(t) within 1e-3 rad (and xi(t) within 1e-3 m) over 2 s.
ACCEPT_ETA = 1e-3  # rad
ACCEPT_XI = 1e-3  # m
# Measured with the mid-step evaluation: max |d eta| 2.8e-6 rad, max |d xi| 1.5e-5 m (error
# O(h^2): it falls 4x when the physics step is halved). Holding the values of the start of each
# step instead gives 1.6e-4 rad and 1.2e-3 m; these bounds catch such a regression.
TIGHT_ETA = 2e-5  # rad
TIGHT_XI = 1e-4  # m
CROSS_CHECK_S = 2.0


@pytest.fixture()
def massless_scene() -> mujoco.MjModel:
    """The ideal variant (massless tilt groups, no spin inertia): the paper's rigid body. A
    fresh model per test: a plant given a model owns it (it writes the core's body_inertia,
    and a later plant would take that as nominal)."""
    return load_model(variant="ideal", scene=True)


def excitation(t: float) -> tuple[np.ndarray, np.ndarray]:
    """A rich deterministic body torque (N m; attitudes up to ~0.85 rad) and a world force
    excitation (N) to add to the gravity compensation: sums of incommensurate sines."""
    torque = 1.6 * np.array([
        0.12 * math.sin(2.1 * t) + 0.05 * math.sin(5.3 * t + 1.0),
        0.10 * math.sin(1.7 * t + 0.5) + 0.05 * math.sin(4.1 * t),
        0.12 * math.sin(1.3 * t + 2.0) + 0.06 * math.sin(3.7 * t),
    ])
    force = np.array([0.8 * math.sin(1.1 * t), 0.6 * math.sin(1.9 * t + 1.0),
                      0.9 * math.sin(2.3 * t)])
    return torque, force


def fly_both(plant: MujocoPlant, duration: float) -> dict[str, float]:
    """Drive PaperPlant and `plant` (ideal-wrench mode) with the same wrench sequence. The body
    force compensates gravity at the paper plant's attitude (so the vehicle stays airborne and
    the sequence is the same for both plants) plus an excitation."""
    paper = PaperPlant(plant.params, plant.uncertainty, dt=plant.dt, substeps=plant.n_substeps)
    a, b = paper.reset(), plant.reset()
    weight = plant.params.mass * plant.params.gravity
    worst = {"eta": 0.0, "xi": 0.0, "eta_dot": 0.0, "attitude": 0.0, "z_min": 0.0}
    for k in range(round(duration / plant.dt)):
        torque, force = excitation(k * plant.dt)
        wrench = Wrench(frames.rot_e2b(a.eta) @ (force - weight), torque)
        a, b = paper.step(wrench), plant.step(wrench)
        assert b.t == pytest.approx(a.t, abs=1e-12)
        worst["eta"] = max(worst["eta"], np.abs(a.eta - b.eta).max())
        worst["xi"] = max(worst["xi"], np.abs(a.xi - b.xi).max())
        worst["eta_dot"] = max(worst["eta_dot"], np.abs(a.eta_dot - b.eta_dot).max())
        worst["attitude"] = max(worst["attitude"], np.abs(a.eta).max())
        worst["z_min"] = min(worst["z_min"], b.xi[2])
    assert not plant.touching_floor()
    return worst


# --------------------------------------------------------------------------------------------
# Cross-check against the paper's model


@pytest.mark.parametrize(
    "uncertainty",
    [Uncertainty.constant_inertia(), Uncertainty()],
    ids=["constant-inertia", "table1-inertia"],
)
def test_cross_check_against_paper_plant(
    massless_scene: mujoco.MjModel, uncertainty: Uncertainty
) -> None:
    """The ideal variant (massless tilt, no spin inertia), ideal body wrench, damping of
    Tables 1/2 on; with constant inertia and with the time-varying inertia of Table 1 (both
    plants: frozen inertia)."""
    plant = MujocoPlant(massless_scene, uncertainty=uncertainty)
    worst = fly_both(plant, CROSS_CHECK_S)
    assert worst["attitude"] > 0.6  # a rich manoeuvre, not a hover
    assert worst["z_min"] > -1.0  # stayed far above the floor (at -1.5 m)
    assert worst["eta"] < ACCEPT_ETA and worst["xi"] < ACCEPT_XI
    assert worst["eta"] < TIGHT_ETA
    assert worst["xi"] < TIGHT_XI
    assert worst["eta_dot"] < 10 * TIGHT_ETA


def test_cross_check_with_massive_rotor_groups() -> None:
    """The realistic model in ideal-wrench mode (gimbals held at zero by their servos,
    propellers stopped) is the same rigid body: the time-varying inertia written to the core
    gives the vehicle I_v(t)."""
    plant = MujocoPlant()
    worst = fly_both(plant, 1.0)
    assert worst["eta"] < TIGHT_ETA and worst["xi"] < TIGHT_XI


def test_cross_check_with_substeps(massless_scene: mujoco.MjModel) -> None:
    """dt = 2 h: damping and inertia are updated every physics substep, the wrench is held over
    the control period as in PaperPlant(substeps=2)."""
    plant = MujocoPlant(massless_scene, dt=2 * massless_scene.opt.timestep)
    assert plant.n_substeps == 2
    worst = fly_both(plant, 1.0)
    assert worst["eta"] < TIGHT_ETA and worst["xi"] < TIGHT_XI


@pytest.mark.parametrize("integrator, order", [("rk4", 2), ("implicitfast", 1)])
def test_integrator_option_converges_at_its_order(integrator: str, order: int) -> None:
    """``integrator=`` steps the model with that MuJoCo integrator: against the paper's model
    (RK4, same step) the error falls as h^order when the physics step is halved (RK4's O(h^2)
    is the plant's mid-step evaluation of damping and inertia; implicitfast is first order)."""
    worst = []
    for h in (1e-3, 5e-4):
        model = load_model(variant="ideal", scene=True)
        model.opt.timestep = h
        plant = MujocoPlant(model, integrator=integrator)
        assert plant.model.opt.integrator == getattr(mujoco.mjtIntegrator,
                                                      f"mjINT_{integrator.upper()}")
        worst.append(fly_both(plant, 1.0))
    for key in ("eta", "xi"):
        assert worst[0][key] / worst[1][key] == pytest.approx(2.0**order, rel=0.15), key


def test_unknown_integrator_is_refused_before_loading() -> None:
    with pytest.raises(ValueError, match="unknown integrator 'rk5'"):
        MujocoPlant(integrator="rk5")


# --------------------------------------------------------------------------------------------
# Damping through xfrc_applied


def test_damping_in_xfrc_applied_matches_the_analytic_forces(
    massless_scene: mujoco.MjModel,
) -> None:
    model = massless_scene
    plant = MujocoPlant(model)
    h = plant.timestep
    rng = np.random.default_rng(7)
    for _ in range(37):  # advance time so that g(t) and d(t) are not at their t = 0 values
        plant.step(plant.hover_command())
    for _ in range(10):
        xi_dot = rng.uniform(-2, 2, 3)
        omega = rng.uniform(-3, 3, 3)
        eta = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi])
        plant.set_state(eta=eta, xi_dot=xi_dot, omega_b=omega)
        plant.update_applied_forces()
        t_mid = plant.t + h / 2  # the values held over [t, t + h] are taken at mid-step
        unc = plant.uncertainty
        force = damping_force(xi_dot, unc.trans_damping(t_mid))
        torque_b = damping_torque(omega, unc.rot_damping(t_mid))
        # Body-to-world at mid-step: the quaternion turned by omega h/2 (MuJoCo's own update).
        quat = frames.euler_to_quat(eta)
        mujoco.mju_quatIntegrate(quat, omega, h / 2)
        rot_mid = np.zeros(9)
        mujoco.mju_quat2Mat(rot_mid, quat)
        xfrc = plant.data.xfrc_applied[plant.core_id]
        np.testing.assert_allclose(xfrc[:3], force, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(xfrc[3:], rot_mid.reshape(3, 3) @ torque_b, rtol=1e-10,
                                   atol=1e-14)

        # What MuJoCo makes of it: the generalised force of xfrc_applied (with minus without).
        data = plant.data
        mujoco.mj_forward(model, data)
        with_xfrc = data.qfrc_smooth[:6].copy()
        saved = xfrc.copy()
        data.xfrc_applied[plant.core_id] = 0
        mujoco.mj_forward(model, data)
        generalised = with_xfrc - data.qfrc_smooth[:6]
        data.xfrc_applied[plant.core_id] = saved
        # Free joint: world force on the linear dofs, body-frame torque about the centre of
        # mass on the angular dofs; the torque is within the half-step rotation |omega| h/2.
        np.testing.assert_allclose(generalised[:3], force, rtol=1e-9, atol=1e-12)
        turn = np.linalg.norm(omega) * h / 2
        assert np.linalg.norm(generalised[3:] - torque_b) <= 1.01 * turn * np.linalg.norm(
            torque_b
        ) + 1e-12


def test_ideal_wrench_is_added_to_the_damping() -> None:
    plant = MujocoPlant(uncertainty=Uncertainty.none())
    u, tau = np.array([0.3, -0.2, 25.0]), np.array([0.01, -0.02, 0.03])
    plant.set_state(eta=[0.4, -0.3, 1.0])  # at rest: no damping, no rotation within the step
    plant.step(Wrench(u, tau))
    plant.set_state(eta=[0.4, -0.3, 1.0], xi_dot=np.zeros(3), omega_b=np.zeros(3))
    plant.update_applied_forces()
    rot = frames.rot_e2b(np.array([0.4, -0.3, 1.0])).T
    xfrc = plant.data.xfrc_applied[plant.core_id]
    np.testing.assert_allclose(xfrc, np.concatenate([rot @ u, rot @ tau]), atol=1e-13)
    np.testing.assert_allclose(plant.achieved_wrench(), np.concatenate([u, tau]))
    assert plant.mode == "wrench"
    np.testing.assert_array_equal(plant.thrust, 0)
    np.testing.assert_array_equal(plant.thrust_command, 0)
    np.testing.assert_array_equal(plant.data.ctrl, 0)


def test_no_damping_without_uncertainty() -> None:
    plant = MujocoPlant(uncertainty=Uncertainty.none())
    plant.set_state(xi_dot=[1.0, -2.0, 0.5], omega_b=[2.0, 1.0, -1.0])
    plant.update_applied_forces()
    np.testing.assert_array_equal(plant.data.xfrc_applied[plant.core_id], 0)


# --------------------------------------------------------------------------------------------
# Time-varying inertia


@pytest.mark.parametrize("massless", [True, False], ids=["massless", "default"])
def test_time_varying_inertia_is_written_and_takes_effect(massless: bool) -> None:
    plant = MujocoPlant(massless_tilt=massless)
    model = plant.model
    core = plant.core_id
    nominal_core = model.body_inertia[core].copy()
    for _ in range(731):
        plant.step(plant.hover_command())
    t_mid = plant.t - plant.timestep / 2  # the last physics step's mid-time
    variation = plant.uncertainty.inertia_variation(t_mid)
    assert np.abs(variation).min() > 1e-3  # a time where every axis is well away from nominal
    np.testing.assert_allclose(model.body_inertia[core], nominal_core + variation, rtol=1e-14)
    np.testing.assert_allclose(plant.core_inertia(t_mid), nominal_core + variation, rtol=1e-14)

    # It takes effect: the free joint's rotational block of MuJoCo's mass matrix (body frame,
    # zero tilt, any attitude) is the vehicle's I_v(t) = I_v(0) + variation.
    data = mujoco.MjData(model)
    data.qpos[3:7] = frames.euler_to_quat(np.array([0.3, -0.5, 2.0]))
    mujoco.mj_forward(model, data)
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    expected = plant.uncertainty.inertia(t_mid, plant.params.inertia)
    np.testing.assert_allclose(mass_matrix[3:6, 3:6], np.diag(expected), atol=1e-12)

    plant.reset()
    np.testing.assert_array_equal(model.body_inertia[core], nominal_core)


def test_constant_inertia_leaves_body_inertia_alone() -> None:
    plant = MujocoPlant(uncertainty=Uncertainty.constant_inertia())
    before = plant.model.body_inertia.copy()
    for _ in range(200):
        plant.step(plant.hover_command())
    np.testing.assert_array_equal(plant.model.body_inertia, before)


def test_inertia_variation_needs_principal_axes() -> None:
    spec = mujoco.MjSpec.from_file(str(MODEL_DIR / "tiltquad.xml"))
    body = spec.body("tiltquad")
    body.iquat = [math.cos(0.1), 0.0, 0.0, math.sin(0.1)]
    model = spec.compile()
    with pytest.raises(ValueError, match="iquat"):
        MujocoPlant(model)
    MujocoPlant(model, uncertainty=Uncertainty.constant_inertia())  # fine without writes


# --------------------------------------------------------------------------------------------
# Actuator mode


@pytest.mark.parametrize("variant", ["realistic", "ideal"])
def test_hover_command_keeps_the_vehicle_at_rest(variant: str) -> None:
    plant = MujocoPlant(variant=variant)
    start = plant.reset()
    hover = plant.hover_command()
    np.testing.assert_allclose(
        plant.geometry.kf * hover.rotor_speed**2,
        plant.params.mass * np.linalg.norm(plant.params.gravity) / 4,
        rtol=1e-12,
    )
    np.testing.assert_allclose(plant.thrust, plant.geometry.kf * hover.rotor_speed**2)
    for _ in range(1000):
        state = plant.step(hover)
    assert state.t == pytest.approx(1.0)
    spins = plant.geometry.spin_dofadr[plant.geometry.spin_dofadr >= 0]
    still = np.delete(plant.data.qvel, spins)  # every dof but the spinning propellers'
    assert np.abs(still).max() < 1e-9
    np.testing.assert_allclose(plant.data.qvel[spins], hover.rotor_speed[: len(spins)],
                               rtol=1e-12)
    assert np.abs(state.xi - start.xi).max() < 1e-9
    assert np.abs(state.eta).max() < 1e-9
    assert np.abs(plant.data.qacc).max() < 1e-6
    np.testing.assert_allclose(plant.rotor_speed, hover.rotor_speed)
    np.testing.assert_allclose(plant.thrust, plant.thrust_command, rtol=1e-12)
    # Hover wrench: weight along body z, no torque.
    weight = plant.params.mass * np.linalg.norm(plant.params.gravity)
    np.testing.assert_allclose(plant.achieved_wrench(), [0, 0, weight, 0, 0, 0], atol=1e-9)
    assert plant.warnings() == {}


def test_achieved_wrench_matches_qfrc_actuator() -> None:
    plant = MujocoPlant()
    model, data = plant.model, plant.data
    geometry = plant.geometry
    rng = np.random.default_rng(21)
    for _ in range(20):
        plant.set_state(eta=rng.uniform(-1, 1, 3))
        data.qpos[geometry.servo_qposadr] = rng.uniform(-1.5, 1.5, 4)
        data.qpos[geometry.push_qposadr] = rng.uniform(-1.5, 1.5, 4)
        data.act[model.actuator_actadr[geometry.thrust_actuator_id]] = rng.uniform(0, 20, 4)
        mujoco.mj_forward(model, data)
        rot = data.xmat[plant.core_id].reshape(3, 3)
        qfrc = data.qfrc_actuator[:6]
        expected = np.concatenate([rot.T @ qfrc[:3], qfrc[3:]])
        np.testing.assert_allclose(plant.achieved_wrench(), expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("variant", ["realistic", "ideal"])
def test_actuator_command_reaches_the_actuators(variant: str) -> None:
    plant = MujocoPlant(variant=variant)
    geometry = plant.geometry
    speed = np.array([500.0, 900.0, 1300.0, 0.0])  # 1300 rad/s is above the limit: clipped
    servo, push = np.array([0.1, -0.2, 0.3, -2.0]), np.array([-0.4, 0.5, 0.0, 0.2])
    before = plant.thrust  # realistic: the thrust of the spin speeds at the step's start
    plant.step(ActuatorCommand(servo, push, speed))
    ctrl = plant.data.ctrl
    if variant == "realistic":  # the speeds to the motors (MuJoCo clamps them to ctrlrange)
        np.testing.assert_array_equal(ctrl[geometry.motor_actuator_id], speed)
        np.testing.assert_array_equal(ctrl[geometry.thrust_actuator_id], before)
        np.testing.assert_allclose(before, geometry.kf * plant.hover_command().rotor_speed**2,
                                   rtol=1e-15)
    else:
        np.testing.assert_allclose(
            ctrl[geometry.thrust_actuator_id],
            np.minimum(geometry.kf * speed**2, geometry.thrust_max),
            rtol=1e-15,
        )
        assert ctrl[geometry.thrust_actuator_id[2]] == geometry.thrust_max[2]
    np.testing.assert_array_equal(ctrl[geometry.servo_actuator_id], servo)
    np.testing.assert_array_equal(ctrl[geometry.push_actuator_id], push)
    # The servos move towards their commands (MuJoCo clamps -2.0 to -pi/2).
    for _ in range(300):
        plant.step(ActuatorCommand(servo, push, speed))
    np.testing.assert_allclose(plant.servo, np.clip(servo, -np.pi / 2, np.pi / 2), atol=0.05)
    np.testing.assert_allclose(plant.push, push, atol=0.05)


def test_mode_switch_turns_the_rotors_off_and_on() -> None:
    plant = MujocoPlant()
    assert plant.mode == "actuator" and np.all(plant.thrust > 7)
    plant.step(Wrench(np.zeros(3), np.zeros(3)))
    assert plant.mode == "wrench"
    np.testing.assert_array_equal(plant.thrust, 0)
    np.testing.assert_array_equal(plant.rotor_speed, 0)
    plant.step(plant.hover_command())
    assert plant.mode == "actuator"
    np.testing.assert_allclose(plant.achieved_wrench()[3:], 0, atol=1e-9)
    assert 0 < plant.thrust[0] < 1  # the lag starts from zero thrust


# --------------------------------------------------------------------------------------------
# State conversion


def test_state_conversion_for_random_poses(massless_scene: mujoco.MjModel) -> None:
    plant = MujocoPlant(massless_scene)
    data = plant.data
    rng = np.random.default_rng(17)
    eps = 1e-6
    for _ in range(25):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        qvel = rng.uniform(-3, 3, 6)
        data.qpos[0:3] = rng.uniform(-2, 2, 3)
        data.qpos[3:7] = quat
        data.qvel[0:6] = qvel
        state = plant.state
        np.testing.assert_array_equal(state.xi, data.qpos[0:3])
        np.testing.assert_array_equal(state.xi_dot, qvel[0:3])
        np.testing.assert_array_equal(state.omega_b, qvel[3:6])
        np.testing.assert_allclose(state.eta, frames.quat_to_euler(quat), atol=1e-14)
        np.testing.assert_allclose(plant.quat, quat)
        # eta is the attitude: R_E2B(eta)^T is MuJoCo's body-to-world matrix of the quaternion.
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        np.testing.assert_allclose(frames.rot_e2b(state.eta).T, rot.reshape(3, 3), atol=1e-12)
        # eta_dot is the time derivative of eta: central difference of the quaternion turned by
        # the body rate omega_b (MuJoCo's own quaternion integration).
        plus, minus = quat.copy(), quat.copy()
        mujoco.mju_quatIntegrate(plus, qvel[3:6], eps)
        mujoco.mju_quatIntegrate(minus, qvel[3:6], -eps)
        delta = frames.quat_to_euler(plus) - frames.quat_to_euler(minus)
        delta = (delta + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(state.eta_dot, delta / (2 * eps), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(frames.r1(state.eta) @ state.eta_dot, state.omega_b,
                                   atol=1e-12)


def test_initial_pose_and_reset() -> None:
    eta0, xi0 = np.array([0.2, -0.1, 0.7]), np.array([0.5, -0.3, 0.2])
    plant = MujocoPlant(xi0=xi0, eta0=eta0)
    state = plant.reset()
    np.testing.assert_allclose(state.eta, eta0, atol=1e-14)
    np.testing.assert_allclose(state.xi, xi0)
    assert state.t == 0.0
    np.testing.assert_array_equal(state.xi_dot, 0)
    np.testing.assert_array_equal(state.omega_b, 0)
    for _ in range(50):
        plant.step(Wrench(np.array([0.0, 0.0, 10.0]), np.array([0.1, 0.0, 0.0])))
    assert plant.t == pytest.approx(0.05)
    again = plant.reset()
    np.testing.assert_allclose(again.eta, eta0, atol=1e-14)
    np.testing.assert_array_equal(again.omega_b, 0)
    assert plant.data.time == 0.0 and plant.mode == "actuator"
    np.testing.assert_array_equal(plant.data.xfrc_applied, 0)


# --------------------------------------------------------------------------------------------
# Errors, contacts and warnings


@pytest.mark.parametrize("field", ["servo", "push", "rotor_speed"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_actuator_command_names_the_field(field: str, bad: float) -> None:
    values = {"servo": np.zeros(4), "push": np.zeros(4), "rotor_speed": np.full(4, 700.0)}
    values[field] = values[field].copy()
    values[field][2] = bad
    with pytest.raises(ValueError, match=f"ActuatorCommand.{field} must be finite"):
        ActuatorCommand(**values)


def test_malformed_actuator_commands() -> None:
    with pytest.raises(ValueError, match="rotor_speed must be >= 0"):
        ActuatorCommand(np.zeros(4), np.zeros(4), np.array([700.0, -1.0, 700.0, 700.0]))
    with pytest.raises(ValueError, match="push must be 1-D"):
        ActuatorCommand(np.zeros(4), np.zeros((2, 2)), np.zeros(4))
    with pytest.raises(ValueError, match="servo is not numeric"):
        ActuatorCommand(["a", "b", "c", "d"], np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match="differ in length"):
        ActuatorCommand(np.zeros(4), np.zeros(3), np.zeros(4))
    plant = MujocoPlant()
    with pytest.raises(ValueError, match="servo has 3 values, the model has 4 rotors"):
        plant.step(ActuatorCommand(np.zeros(3), np.zeros(3), np.zeros(3)))
    with pytest.raises(TypeError, match="ActuatorCommand or a Wrench"):
        plant.step(np.zeros(12))
    command = plant.hover_command()
    with pytest.raises(ValueError):  # read-only arrays: a validated command stays valid
        command.servo[0] = np.nan


@pytest.mark.parametrize("field", ["force", "torque"])
def test_invalid_wrench_names_the_field(field: str) -> None:
    plant = MujocoPlant()
    values = {"force": np.zeros(3), "torque": np.zeros(3)}
    values[field] = np.array([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match=f"Wrench.{field} must be 3 finite numbers"):
        plant.step(Wrench(**values))
    values[field] = np.zeros(4)
    with pytest.raises(ValueError, match=f"Wrench.{field}"):
        plant.step(Wrench(**values))
    assert plant.t == 0.0  # nothing was stepped


@pytest.mark.parametrize("dt", [1.5e-3, 0.5e-3, 0.0, -1e-3])
def test_control_period_must_be_a_multiple_of_the_timestep(dt: float) -> None:
    with pytest.raises(ValueError, match=rf"dt = {dt!r} s .* timestep 0\.001 s"):
        MujocoPlant(dt=dt)


def test_massless_tilt_with_an_explicit_model_is_refused() -> None:
    with pytest.raises(ValueError, match="massless_tilt"):
        MujocoPlant(load_model(), massless_tilt=True)


def test_touching_floor() -> None:
    plant = MujocoPlant()
    off = ActuatorCommand(np.zeros(4), np.zeros(4), np.zeros(4))
    assert not plant.touching_floor()
    for _ in range(400):  # the rotors spin down; it falls 1.35 m to its legs
        plant.step(off)
    assert not plant.touching_floor()
    for _ in range(1100):
        state = plant.step(off)
    assert plant.touching_floor()
    assert state.xi[2] == pytest.approx(-1.5 + 0.15, abs=2e-3)
    assert plant.warnings() == {}
    no_floor = MujocoPlant(scene=False)
    for _ in range(100):
        no_floor.step(off)
    assert not no_floor.touching_floor()


def test_divergence_raises_physics_error() -> None:
    plant = MujocoPlant()
    plant.step(plant.hover_command())
    with mujoco_warnings() as messages, pytest.raises(PhysicsError, match="BADQACC") as info:
        plant.step(Wrench(np.array([0.0, 0.0, 1e30]), np.zeros(3)))
    assert any("QACC" in text for text in messages)
    assert info.value.t == pytest.approx(1e-3)
    assert "root" in info.value.cause
    assert "BADQACC" in plant.warnings()
    with pytest.raises(PhysicsError, match="reset"):
        plant.step(plant.hover_command())
    plant.reset()
    assert plant.warnings() == {}
    state = plant.step(plant.hover_command())
    assert np.all(np.isfinite(state.eta)) and state.t == pytest.approx(1e-3)


def test_strict_mode_raises_on_any_new_warning() -> None:
    """A NaN ctrl written behind the plant's back: MuJoCo ignores it with a BADCTRL warning,
    which only the strict plant turns into an error."""
    for strict in (False, True):
        plant = MujocoPlant(strict=strict)
        idle = Wrench(np.array([0.0, 0.0, 28.0]), np.zeros(3))
        plant.step(idle)
        plant.data.ctrl[plant.geometry.servo_actuator_id[0]] = np.nan
        with mujoco_warnings() as messages:
            if strict:
                with pytest.raises(PhysicsError, match="BADCTRL"):
                    plant.step(idle)
            else:
                plant.step(idle)
                assert set(plant.warnings()) == {"BADCTRL"}  # one per RK4 stage
        assert messages


def test_plant_protocol_attributes() -> None:
    plant = MujocoPlant(uncertainty=Uncertainty(rot_damping=Sinusoids(mean=(1.0, 1.0, 1.0))))
    assert plant.dt == 1e-3 and plant.timestep == 1e-3 and plant.n_substeps == 1
    assert plant.params.mass == pytest.approx(2.878, rel=1e-9)
    np.testing.assert_allclose(plant.params.inertia, [0.04463, 0.04463, 0.08844], rtol=1e-9)
    assert plant.uncertainty.rot_damping.mean == (1.0, 1.0, 1.0)
    assert plant.servo.shape == plant.push.shape == plant.thrust.shape == (4,)
    assert plant.quat.shape == (4,)
    assert plant.achieved_wrench().shape == (6,)


def test_batched_wrenches_match_achieved_wrench():
    from tiltquad.model import wrenches_from_angles

    plant = MujocoPlant()
    rng = np.random.default_rng(11)
    rows = []
    for _ in range(5):
        cmd = ActuatorCommand(rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 4),
                              rng.uniform(300, 1100, 4))
        for _ in range(20):
            plant.step(cmd)
        rows.append((plant.servo, plant.push, plant.thrust, plant.achieved_wrench()))
    servo, push, thrust, expected = (np.array(c) for c in zip(*rows))
    np.testing.assert_allclose(wrenches_from_angles(plant.geometry, servo, push, thrust),
                               expected, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Speed: the fast path changes nothing in the trajectory

DATA = Path(__file__).with_name("data")
# Replays of recorded commands. Round-off of another CPU or library version, modelled as 1 ulp
# of qpos, qvel and act at every step (`python tests/data/make_plant_reference.py
# --sensitivity`), moves an airborne replay by at most 7e-13 of each sample's scale (1 + max
# |entry| of its row: per row, because a change of qvel moves a near-zero qacc entry by a few
# 1e-13 when the same row holds entries of 1e3). REPLAY is 1000 times that, and still far below
# the replays' integration error (halving the physics step moves them by 1e-6 to 3e-4 m or
# rad), so any change of the physics or of its integration shows.
REPLAY = 1e-9
# After the first contact of the bouncing landing, a contact event may come a step earlier or
# later (a penetration within round-off of 0 at some step): that changes the landing about as
# much as halving the physics step does (which shifts every contact event by up to a step),
# at most 3e-3 m of position, 8e-3 rad of attitude and 7e-3 rad of hinge angle. 10 times that:
LANDED_XI = 3e-2  # m
LANDED_ANGLE = 0.1  # rad
LANDING_STEPS = 2  # the first contact comes within this many steps of the recorded one
FLOOR_Z = -1.5  # m, the scene's floor
NO_CONTACT = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)


def assert_same_rows(actual: np.ndarray, expected: np.ndarray, field: str,
                     tolerance: float = REPLAY) -> None:
    """|actual - expected| <= tolerance (1 + max |expected row|) for every row (sample) of the
    (N, ...) arrays; the message names the field, the sample and the sizes."""
    assert actual.shape == expected.shape, (field, actual.shape, expected.shape)
    n = expected.shape[0]
    assert n > 0, f"{field}: no samples"
    # (Stricter than assert_allclose on NaN: a NaN anywhere fails, as none is recorded.)
    scale = 1.0 + np.abs(expected).reshape(n, -1).max(axis=1, initial=0.0)
    err = np.abs(actual - expected).reshape(n, -1).max(axis=1, initial=0.0)
    k = int(np.argmax(err / scale))
    assert np.all(err <= tolerance * scale), (
        f"{field}: sample {k} differs by {err[k]:.3g}, more than {tolerance:g} x {scale[k]:.3g}")


@pytest.fixture(scope="module")
def recorded():
    """tests/data/make_plant_reference.py (the scenarios) and the trajectories it recorded with
    the plant before its fast path (full model, contacts always on, pure Python)."""
    spec = importlib.util.spec_from_file_location("make_plant_reference",
                                                  DATA / "make_plant_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, np.load(DATA / "plant_reference.npz")


@pytest.mark.parametrize("scenario", ["flight", "faults", "floor", "wrench"])
@pytest.mark.parametrize("fast", [True, False], ids=["fast", "full-model-contacts-always-on"])
def test_reproduces_the_recorded_reference(recorded, scenario: str, fast: bool) -> None:
    """Replay of each recorded command sequence (2 s closed-loop AFTNC commands; the same with
    a gust, a failed rotor and a stuck hinge on a strict plant; a bouncing landing; ideal
    wrenches with 2 physics steps per control step), with the physics-only twin and contact
    gating (fast) and without. Airborne (the vehicle stays over 1 m above the floor): qpos,
    qvel, act, ctrl, qacc, xfrc_applied, body_inertia, eta, eta_dot every 20 steps within
    REPLAY of each sample's scale, and no contact at any step. The landing: the same up to its
    first contact, which comes within LANDING_STEPS of the recorded one; after it the pose
    and hinge angles within LANDED_XI and LANDED_ANGLE of the recording, and the rotor, command,
    inertia and time samples (which no contact changes) within REPLAY."""
    rec, ref = recorded
    plant = rec.make_plant(scenario, physics_only=fast, gate_contacts=fast)
    assert (plant.model.ngeom < plant.render_model.ngeom) == fast
    assert plant.contact_gating == fast
    out = rec.run(scenario, ref["flight_commands"], plant)
    expected = {field: ref[f"{scenario}/{field}"] for field in rec.FIELDS}
    touching = ref[f"{scenario}/touching"]
    if not touching.any():  # airborne throughout, far from the floor: no contact can arise
        assert expected["qpos"][:, 2].min() > FLOOR_Z + 1.0
        for field in rec.FIELDS:
            assert_same_rows(out[field], expected[field], field)
        assert not out["touching"].any() and not out["ncon"].any()
        return
    landing = int(np.argmax(touching))  # the first step (0-based) ending in contact
    assert out["touching"].any()
    assert abs(int(np.argmax(out["touching"])) - landing) <= LANDING_STEPS
    assert not out["ncon"][: landing - LANDING_STEPS].any()
    step = np.round(expected["t"][:, 0] / plant.dt).astype(int) - 1  # each sample's step
    before = step < landing - LANDING_STEPS
    assert before.sum() >= 5
    for field in rec.FIELDS:
        assert_same_rows(out[field][before], expected[field][before], field)
    for field in ("act", "ctrl", "inertia", "t"):
        assert_same_rows(out[field], expected[field], field)
    after = ~before
    xi = np.abs(out["qpos"][after, :3] - expected["qpos"][after, :3]).max()
    d_eta = out["eta"][after] - expected["eta"][after]
    eta = np.abs((d_eta + np.pi) % (2 * np.pi) - np.pi).max()
    hinge = np.abs(out["qpos"][after, 7:] - expected["qpos"][after, 7:]).max()
    assert xi <= LANDED_XI and eta <= LANDED_ANGLE and hinge <= LANDED_ANGLE, (xi, eta, hinge)
    # It lands, bounces: contacts come and go.
    assert not out["touching"].all()
    assert np.any(np.diff(out["touching"].astype(int)) < 0)


def test_fast_path_is_in_use() -> None:
    plant = MujocoPlant()
    assert plant.model is not plant.render_model
    render = plant.render_model
    colliding = np.count_nonzero((render.geom_contype != 0) | (render.geom_conaffinity != 0))
    assert plant.model.ngeom == colliding == 10 < render.ngeom
    assert plant.contact_gating
    for _ in range(20):
        plant.step(plant.hover_command())
        assert plant.model.opt.disableflags & NO_CONTACT  # 1.5 m above the floor
    assert not plant.render_model.opt.disableflags & NO_CONTACT
    model = load_model(scene=True)
    assert MujocoPlant(model).model is model  # a model passed in is the model stepped
    model = load_model(scene=True)  # (the plant above owns the first one: changed)
    twin = MujocoPlant(model, physics_only=True)
    assert twin.model is not model and twin.render_model is model
    assert twin.model.ngeom == 10
    assert not MujocoPlant(scene=False).touching_floor()


def test_contact_gating_is_conservative() -> None:
    """Random poses and gimbal angles near the floor: wherever the complete model (contacts
    always on) finds a contact, the plant's forward() has contact detection on and finds the
    same contacts."""
    plant = MujocoPlant()
    full = mujoco.MjData(plant.render_model)
    geometry, rng = plant.geometry, np.random.default_rng(3)
    counts = {"off": 0, "on": 0, "touching": 0}
    for _ in range(400):
        z = rng.uniform(-1.55, -0.9)
        quat = frames.euler_to_quat(rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi]))
        tilt = rng.uniform(-np.pi / 2, np.pi / 2, (2, 4))
        for data in (plant.data, full):
            data.qpos[0:3] = 0.0, 0.0, z
            data.qpos[3:7] = quat
            data.qpos[geometry.servo_qposadr], data.qpos[geometry.push_qposadr] = tilt
        plant.forward()
        mujoco.mj_forward(plant.render_model, full)
        on = not plant.model.opt.disableflags & NO_CONTACT
        counts["on" if on else "off"] += 1
        if full.ncon:
            assert on
            counts["touching"] += 1
        # The same contacts (by geom names, point and depth), but for contacts at a depth
        # within CONTACT_CLEAR of 0, which round-off may make or not in either model.
        mine = contacts(plant.model, plant.data)
        theirs = contacts(plant.render_model, full)
        for ours, other in ((mine, theirs), (theirs, mine)):
            for key, (pos, dist) in ours.items():
                if abs(dist) <= CONTACT_CLEAR:
                    continue
                assert key in other, key
                assert np.abs(other[key][0] - pos).max() <= CONTACT_CLEAR, (key, pos)
                assert abs(other[key][1] - dist) <= CONTACT_CLEAR, (key, dist)
        if all(abs(dist) > CONTACT_CLEAR for _, dist in theirs.values()):
            assert plant.touching_floor() == (full.ncon > 0)
    assert min(counts.values()) > 40  # each case sampled


CONTACT_CLEAR = 1e-9  # m: far above round-off of positions of order 1 m (1e-15 m)


def contacts(model: mujoco.MjModel, data: mujoco.MjData) -> dict:
    """{(geom name, geom name, index among that pair's contacts): (point, depth)} of the
    contacts in ``data``, pairs in a fixed order and each pair's contacts sorted by point."""
    pairs: dict[tuple[str, str], list] = {}
    if not data.ncon:
        return {}
    found = data.contact
    for geoms, pos, dist in zip(found.geom.tolist(), found.pos.copy(), found.dist.tolist(),
                                strict=True):
        key = tuple(sorted(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
                           for g in geoms))
        pairs.setdefault(key, []).append((tuple(np.round(pos, 6)), pos, dist))
    return {(*key, k): (pos, dist) for key, items in pairs.items()
            for k, (_, pos, dist) in enumerate(sorted(items, key=lambda item: item[0]))}


def test_floor_flight_ends_at_the_same_time() -> None:
    """A closed loop (ANC through the allocator, rotors 1 and 2 failing at 0.05 s) that ends on
    the floor: the same exit, within a control step (the legs reach the floor at about 4 mm a
    step; round-off moves them by 1e-15 m), and the same logged flight to REPLAY of each
    series' scale with and without the fast path (a 1e-15 m change of the start moves this
    flight by 1e-15 of its scale: the closed loop does not amplify round-off)."""
    from tiltquad.allocation import Allocator
    from tiltquad.control import make_controller
    from tiltquad.faults import FaultSchedule, RotorFailure
    from tiltquad.sim import simulate

    logs = []
    for fast in (True, False):
        plant = MujocoPlant(physics_only=fast, gate_contacts=fast)
        faults = FaultSchedule.of(RotorFailure(1, 0.05), RotorFailure(2, 0.05))
        logs.append(simulate(plant, make_controller("anc", plant.params), 1.5,
                             allocator=Allocator(plant.model), plant_name="mujoco",
                             faults=faults))
    fast, full = logs
    assert fast.status == full.status == "floor"
    for log in logs:
        assert log.message.startswith("the vehicle touched the floor at t = ")
        assert 0.5 < log.duration_s < 1.0
    assert abs(fast.duration_s - full.duration_s) <= 1e-3 + 1e-12
    n = min(fast.t.size, full.t.size)
    for name in ("xi", "eta", "eta_dot", "xi_dot", "quat", "servo", "push", "thrust", "force",
                 "torque"):
        a, b = getattr(fast, name)[:n], getattr(full, name)[:n]
        scale = 1.0 + np.abs(b).max()
        np.testing.assert_allclose(a, b, rtol=0, atol=REPLAY * scale, err_msg=name)


def test_render_data_is_the_complete_model_at_the_plant_state() -> None:
    plant = MujocoPlant(eta0=np.array([0.3, -0.2, 0.5]))
    command = ActuatorCommand(np.full(4, 0.4), np.full(4, -0.3), np.full(4, 700.0))
    for _ in range(60):
        plant.step(command)
    render = plant.render_data()
    assert render is plant.render_data()
    data = plant.data
    assert render.time == data.time
    np.testing.assert_array_equal(render.qpos, data.qpos)
    np.testing.assert_array_equal(render.act, data.act)
    plant.forward()  # the plant's geom poses at the current qpos (not the last RK4 stage)
    for g in range(plant.model.ngeom):
        h = plant.render_model.geom(plant.model.geom(g).name).id
        np.testing.assert_allclose(render.geom_xpos[h], data.geom_xpos[g], atol=1e-14)
    # Sensors: computed on the complete model (the twin skips them).
    quat = render.sensor("body_quat").data
    np.testing.assert_allclose(quat / np.linalg.norm(quat), plant.quat, atol=1e-12)
    np.testing.assert_allclose(render.sensor("body_gyro").data, data.qvel[3:6], atol=1e-12)


def test_actuator_command_copies_into_read_only_float_arrays() -> None:
    servo, push, speed = np.array([0.1, 0.2, 0.3, 0.4]), np.zeros(4), np.full(4, 700.0)
    command = ActuatorCommand(servo, push, speed)
    servo[0] = 9.0
    assert command.servo[0] == 0.1
    for field in ("servo", "push", "rotor_speed"):
        value = getattr(command, field)
        assert value.dtype == np.float64 and value.shape == (4,)
        assert not value.flags.writeable
        with pytest.raises(ValueError):
            value[0] = 1.0
    other = ActuatorCommand([0, 1, 0, 1], (0.0, 0.0, 0.0, 0.0), np.arange(4))  # any numbers
    np.testing.assert_array_equal(other.servo, [0.0, 1.0, 0.0, 1.0])
    assert other.rotor_speed.dtype == np.float64
    again = dataclasses.replace(command, push=np.ones(4))
    np.testing.assert_array_equal(again.push, 1.0)
    np.testing.assert_array_equal(again.servo, command.servo)
    with pytest.raises(ValueError, match="servo is not numeric"):
        ActuatorCommand(np.array([1j, 0, 0, 0], dtype=object), np.zeros(4), np.zeros(4))


def test_non_finite_command_refused_even_for_a_held_hinge() -> None:
    plant = MujocoPlant()
    plant.stick_joint("servo2")
    plant.fail_rotor(3)
    before = plant.data.ctrl.copy()
    for field in ("servo", "push", "rotor_speed"):
        bad = plant.hover_command()
        value = np.array(getattr(bad, field))
        value[1 if field != "rotor_speed" else 3] = np.nan  # the stuck hinge, the failed rotor
        object.__setattr__(bad, field, value)
        with pytest.raises(NonFiniteCommandError, match=f"non-finite {field} command"):
            plant.step(bad)
        np.testing.assert_array_equal(plant.data.ctrl, before)


def test_states_are_independent_states() -> None:
    plant = MujocoPlant()
    first = plant.step(plant.hover_command())
    second = plant.step(plant.hover_command())
    assert type(first) is State
    assert [f.name for f in dataclasses.fields(first)] == [
        "t", "xi", "xi_dot", "eta", "eta_dot", "omega_b"]
    first.xi[0] = 5.0  # arrays of one state share nothing with the next or the plant
    assert second.xi[0] != 5.0 and plant.state.xi[0] != 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        first.t = 1.0
    same = dataclasses.replace(second)
    np.testing.assert_array_equal(same.eta, second.eta)
