"""The model folder the way MuJoCo Menagerie tests its models, in plain MuJoCo.

Nothing here imports tiltquad: the files are loaded and stepped with ``mujoco`` alone, as a user
of models/ would. Menagerie's checks (the files compile, step under seeded random controls
without a MuJoCo warning, the keyframes are valid, the folder holds README.md, LICENSE,
CHANGELOG.md and a picture, the XML is formatted by Menagerie's rules) and the physics a user
relies on: the servos' speed limit and end stops, the gyroscopic and spin-up torques of the
spinning propellers against their closed forms, the thrust written from the spin speed, landing
on the legs, and two vehicles colliding. The numbers quoted in models/README.md are measured by
these tests; their tolerances come from the documented values.
"""

from __future__ import annotations

import importlib.util
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

MODELS = Path(__file__).resolve().parent.parent / "models"
VEHICLE = MODELS / "tiltquad.xml"
SCENE = MODELS / "scene.xml"
FILES = (VEHICLE, SCENE)
ROTORS = range(1, 5)
HINGES = [f"{kind}{i}" for kind in ("servo", "push") for i in ROTORS]

#: Menagerie's order of MJCF sections (the ones a model or scene file uses).
SECTION_ORDER = ("include", "compiler", "option", "size", "statistic", "visual", "extension",
                 "custom", "default", "asset", "worldbody", "contact", "equality", "tendon",
                 "actuator", "sensor", "keyframe")

#: The servos' documented no-load speed (README.md: 0.10 s per 60 deg), rad/s.
NO_LOAD_SPEED = math.pi / 3 / 0.10


def load(path: Path = VEHICLE) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(path))


def kf(model: mujoco.MjModel) -> float:
    return float(model.numeric("kf").data[0])


def ids(model: mujoco.MjModel, kind: mujoco.mjtObj, names: list[str]) -> np.ndarray:
    return np.array([mujoco.mj_name2id(model, kind, name) for name in names])


def spin_dofs(model: mujoco.MjModel) -> np.ndarray:
    joints = ids(model, mujoco.mjtObj.mjOBJ_JOINT, [f"spin{i}" for i in ROTORS])
    return model.jnt_dofadr[joints]


def thrust_actuators(model: mujoco.MjModel) -> np.ndarray:
    return ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, [f"thrust{i}" for i in ROTORS])


def write_thrust(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """The line a user writes before every mj_step: T = kf w^2 of each spin speed."""
    data.ctrl[thrust_actuators(model)] = kf(model) * data.qvel[spin_dofs(model)] ** 2


def test_bench(spinning: bool, gravity: bool = False) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The vehicle with its core welded to the world (the free joint deleted): a test bench for
    the gimbals. Rotors at the hover keyframe's speed with their speed loops settled, or at
    rest."""
    spec = mujoco.MjSpec.from_file(str(VEHICLE))
    hover = load()
    key = hover.key("hover")
    spec.delete(spec.joint("root"))
    spec.delete(spec.key("hover"))
    model = spec.compile()
    if not gravity:
        model.opt.gravity[:] = 0
    data = mujoco.MjData(model)
    if spinning:  # the keyframe's rotor states (qvel and act of the spins and motors)
        dofs = spin_dofs(model)
        data.qvel[dofs] = key.qvel[spin_dofs(hover)]
        motors = ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, [f"motor{i}" for i in ROTORS])
        data.ctrl[motors] = key.ctrl[motors]
        data.act[model.actuator_actadr[motors]] = key.act[hover.actuator_actadr[motors]]
    mujoco.mj_forward(model, data)
    return model, data


test_bench.__test__ = False  # a helper, not a test


def warning_count(data: mujoco.MjData) -> int:
    return int(sum(w.number for w in data.warning))


# --------------------------------------------------------------------------------------------
# Menagerie's model tests


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_compiles_without_warnings(path: Path) -> None:
    model = load(path)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert warning_count(data) == 0


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_steps_under_random_controls_without_warnings(path: Path) -> None:
    """0.5 s from the hover keyframe with every control drawn uniformly from its ctrlrange at
    every step (Menagerie's model test: any MuJoCo warning fails)."""
    model = load(path)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    rng = np.random.default_rng(20260101)
    low, high = model.actuator_ctrlrange.T
    for _ in range(round(0.5 / model.opt.timestep)):
        data.ctrl[:] = rng.uniform(low, high)
        mujoco.mj_step(model, data)
    assert warning_count(data) == 0
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_keyframes_are_valid(path: Path) -> None:
    """Every keyframe fits the model, and hover is an equilibrium: qacc ~ 0 at the keyframe,
    and over 1 s with the thrust written from the spin speeds the vehicle stays still, the
    rotors keep their hover speed and the gimbals their angles."""
    model = load(path)
    assert model.nkey >= 1
    data = mujoco.MjData(model)
    for k in range(model.nkey):
        mujoco.mj_resetDataKeyframe(model, data, k)
        mujoco.mj_forward(model, data)
        assert np.all(np.isfinite(data.qacc)), model.key(k).name
    key = model.key("hover")
    mujoco.mj_resetDataKeyframe(model, data, key.id)
    mujoco.mj_forward(model, data)
    # Gravity sets the scale of the body's qacc, the spin-up rate w / tau that of the spins'.
    assert np.abs(data.qacc).max() < 1e-9 * 9.81
    speed = key.qvel[spin_dofs(model)]
    np.testing.assert_allclose(kf(model) * speed**2, key.ctrl[thrust_actuators(model)],
                               rtol=1e-12)
    hinges = model.jnt_qposadr[ids(model, mujoco.mjtObj.mjOBJ_JOINT, HINGES)]
    for _ in range(round(1.0 / model.opt.timestep)):
        write_thrust(model, data)
        mujoco.mj_step(model, data)
    assert np.abs(data.qvel[:6]).max() < 1e-9
    assert np.abs(data.qpos[:3] - key.qpos[:3]).max() < 1e-9
    np.testing.assert_allclose(data.qvel[spin_dofs(model)], speed, rtol=1e-12)
    assert np.abs(data.qpos[hinges]).max() < 1e-12
    assert warning_count(data) == 0


def test_folder_is_complete() -> None:
    """README.md (the model card), LICENSE (Apache-2.0), CHANGELOG.md and the picture the card
    shows, a small PNG."""
    for name in ("README.md", "LICENSE", "CHANGELOG.md"):
        assert (MODELS / name).is_file(), f"models/{name} is missing"
    assert "Apache License" in (MODELS / "LICENSE").read_text(encoding="utf-8")
    card = (MODELS / "README.md").read_text(encoding="utf-8")
    pictures = re.findall(r"!\[[^\]]*\]\(([^)\s]+\.png)\)", card)
    assert pictures, "README.md shows no picture"
    for picture in pictures:
        path = MODELS / picture
        assert path.is_file(), picture
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", picture
        assert path.stat().st_size < 300_000, f"{picture}: {path.stat().st_size} bytes"


def _formatter():
    spec = importlib.util.spec_from_file_location(
        "format_mjcf", MODELS.parent / "scripts" / "format_mjcf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.format_mjcf


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_formatted_by_menageries_rules(path: Path) -> None:
    """The file is the fixed point of scripts/format_mjcf.py (Menagerie's format_xml rules:
    2-space indentation, self-closing empty elements, attributes wrapped at 120 columns,
    comments inside the root), and its sections come in Menagerie's order."""
    text = path.read_text(encoding="utf-8")
    assert _formatter()(text) == text, f"run: python scripts/format_mjcf.py --write {path}"
    sections = [child.tag for child in ET.fromstring(text)]
    assert sections == sorted(sections, key=SECTION_ORDER.index), sections


def test_the_formatter_rules() -> None:
    """The formatter on a small case of each rule: indentation, self-closing, wrapping,
    blank lines kept between siblings, comments inside the root, whitespace in values."""
    fmt = _formatter()
    source = ('<mujoco model="m">\n<!-- note -->\n<worldbody>\n\n\n<body name="b">'
              '<geom size="1   2"></geom></body>\n</worldbody>\n</mujoco>')
    assert fmt(source) == ('<mujoco model="m">\n  <!-- note -->\n  <worldbody>\n\n'
                           '    <body name="b">\n      <geom size="1 2"/>\n    </body>\n'
                           '  </worldbody>\n</mujoco>\n')
    long = '<mujoco><geom ' + " ".join(f'a{k}="{k}"' for k in range(30)) + '/></mujoco>'
    lines = fmt(long).splitlines()
    assert all(len(line) <= 120 for line in lines) and len(lines) > 3
    assert lines[2].startswith("    a")  # continuation lines: one level deeper
    assert fmt(fmt(long)) == fmt(long)


# --------------------------------------------------------------------------------------------
# Servos


def stall_torque(model: mujoco.MjModel, name: str) -> float:
    """MuJoCo's torque of servo ``name`` at rest with its hinge 10 rad away from the command
    (far past the error that saturates it), N m."""
    data = mujoco.MjData(model)
    data.qpos[model.jnt_qposadr[model.joint(name).id]] = -10.0
    mujoco.mj_forward(model, data)
    return float(data.actuator_force[model.actuator(name).id])


def random_targets(model: mujoco.MjModel, data: mujoco.MjData, seconds: float, seed: int,
                   spinning: bool) -> tuple[np.ndarray, float]:
    """Every hinge servo commanded to a new uniformly random angle in its range after a random
    hold of 0.1 to 0.5 s, for ``seconds``; returns the largest |speed| of each hinge (rad/s)
    and the largest excursion past a joint limit (rad)."""
    actuators = ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, HINGES)
    joints = ids(model, mujoco.mjtObj.mjOBJ_JOINT, HINGES)
    qadr, dadr = model.jnt_qposadr[joints], model.jnt_dofadr[joints]
    low, high = model.jnt_range[joints].T
    rng = np.random.default_rng(seed)
    change = np.zeros(len(HINGES))
    fastest, past = np.zeros(len(HINGES)), 0.0
    for k in range(round(seconds / model.opt.timestep)):
        t = k * model.opt.timestep
        due = t >= change
        data.ctrl[actuators[due]] = rng.uniform(low[due], high[due])
        change[due] = t + rng.uniform(0.1, 0.5, due.sum())
        if spinning:
            write_thrust(model, data)
        mujoco.mj_step(model, data)
        fastest = np.maximum(fastest, np.abs(data.qvel[dadr]))
        past = max(past, float(np.max(np.maximum(low - data.qpos[qadr],
                                                 data.qpos[qadr] - high))))
    assert warning_count(data) == 0
    return fastest, past


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_servos_keep_their_speed_limit_and_range(seed: int) -> None:
    """5 s of random servo targets on the test bench, rotors at rest: every gimbal stays
    below 1.05 x the documented no-load speed (the servos' back-EMF at their supply voltage
    sets it; README.md) and within its range + 0.01 rad (the end stops)."""
    model, data = test_bench(spinning=False)
    fastest, past = random_targets(model, data, 5.0, seed, spinning=False)
    assert fastest.max() < 1.05 * NO_LOAD_SPEED, fastest
    assert fastest.min() > 0.9 * NO_LOAD_SPEED, fastest  # the targets did drive them to it
    assert past < 0.01


def test_spinning_rotors_can_back_drive_the_servos_by_their_gyroscopic_torque() -> None:
    """The same with the rotors at hover speed and thrust: a hinge moving at w drives the
    other hinge of its gimbal with the gyroscopic torque I_p Omega w, and a servo driven along
    its motion reaches at most w_noload (1 + tau_ext / tau_stall), tau_ext bounded by
    I_p Omega (the fastest other hinge's speed) plus the drag torque kappa T (README.md)."""
    model, data = test_bench(spinning=True)
    fastest, past = random_targets(model, data, 5.0, seed=1, spinning=True)
    prop = model.body("propeller1").id
    inertia = model.body_inertia[prop, 2]
    omega = np.abs(data.qvel[spin_dofs(model)]).max()
    stall = {"servo": 1.5, "push": 0.6}  # README.md: the servos' datasheet classes
    for kind, torque in stall.items():
        assert stall_torque(model, f"{kind}1") == pytest.approx(torque, rel=1e-9)
    drag = 0.016 * kf(model) * omega**2
    for k, name in enumerate(HINGES):
        kind = name[:-1]
        other = fastest[4:] if kind == "servo" else fastest[:4]
        bound = NO_LOAD_SPEED * (1 + (inertia * omega * other.max() + drag) / stall[kind])
        assert fastest[k] <= bound, (name, fastest[k], bound)
    assert fastest.max() > 1.05 * NO_LOAD_SPEED  # the effect is there: the bound is needed
    assert past < 0.02


def test_servo_holds_its_angle_under_the_drag_torque() -> None:
    """Integral action: a servo hinge tilted so that a share of the rotor's drag torque
    kappa T sin(beta) loads it holds its commanded angle without a steady offset, at hover
    and at full thrust (a P servo would sit kappa T sin(beta) / kp off)."""
    for thrust in (7.058295, 20.0):
        model, data = test_bench(spinning=True)
        servo, push = model.actuator("servo1").id, model.actuator("push1").id
        data.ctrl[servo], data.ctrl[push] = 0.4, 1.2
        speed = math.sqrt(thrust / kf(model))
        motor = model.actuator("motor1").id
        data.ctrl[motor] = speed
        for _ in range(round(3.0 / model.opt.timestep)):
            write_thrust(model, data)
            mujoco.mj_step(model, data)
        assert data.qvel[spin_dofs(model)[0]] == pytest.approx(speed, rel=1e-6)
        load = 0.016 * thrust * math.sin(1.2)
        assert abs(data.actuator_force[servo]) == pytest.approx(load, rel=1e-3)
        angle = data.qpos[model.jnt_qposadr[model.joint("servo1").id]]
        assert abs(angle - 0.4) < 1e-6


# --------------------------------------------------------------------------------------------
# Spinning propellers: the torques MuJoCo produces


def world_torque(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The torque the world applies to the welded core (world frame, about the vehicle's
    centre of mass at the core origin): the rate of change of the vehicle's angular momentum.
    MuJoCo's cfrc_int of the core, its interaction with the world, at the current state."""
    mujoco.mj_forward(model, data)
    mujoco.mj_rnePostConstraint(model, data)
    core = model.body("tiltquad").id
    np.testing.assert_allclose(data.subtree_com[core], data.xpos[core], atol=1e-12)
    return data.cfrc_int[core, :3].copy()


def test_gyroscopic_torque_of_a_tilting_rotor() -> None:
    """Rotor 1 spinning at hover speed Omega, its servo hinge turned at a steady 2 rad/s by a
    ramp command, its push hinge held at 0: the world must hold the core with
    omega x h, h = I_p Omega along the spin axis (the rotor pushes on its mount with h x omega),
    to 1e-3 of |h| |omega| once the servos' transients have decayed, across the servo axis
    (along it the servo's own torque acts). I_p is the propeller body's inertia about its axis."""
    model, data = test_bench(spinning=True)
    servo_joint, spin = model.joint("servo1"), model.joint("spin1")
    servo = model.actuator("servo1").id
    rate, start = 2.0, -1.3
    data.qpos[model.jnt_qposadr[servo_joint.id]] = start
    data.act[model.actuator_actadr[servo]] = start  # the servo's slewed setpoint
    inertia = model.body_inertia[model.body("propeller1").id, 2]
    worst, checked = 0.0, 0
    for k in range(round(1.3 / model.opt.timestep)):
        t = k * model.opt.timestep
        data.ctrl[servo] = start + rate * t
        if t >= 0.9:  # at the state the step starts from, with its command
            axis = data.xaxis[servo_joint.id]
            torque = world_torque(model, data)
            # Less its share along the servo axis: the servo accelerating its rotor group (the
            # ramp command steps every 1 ms), which omega x h has none of.
            torque -= (torque @ axis) * axis
            omega_tilt = data.qvel[model.jnt_dofadr[servo_joint.id]] * axis
            h = inertia * data.qvel[model.jnt_dofadr[spin.id]] * data.xaxis[spin.id]
            expected = np.cross(omega_tilt, h)
            worst = max(worst, np.linalg.norm(torque - expected)
                        / (np.linalg.norm(omega_tilt) * np.linalg.norm(h)))
            checked += 1
        mujoco.mj_step(model, data)
    assert checked > 300
    assert np.linalg.norm(omega_tilt) == pytest.approx(rate, rel=1e-2)
    assert np.linalg.norm(expected) == pytest.approx(inertia * 736.85 * rate, rel=1e-2)
    assert worst < 1e-3


def test_spin_up_reaction_torque() -> None:
    """Rotor 1's speed command stepped from 300 to 900 rad/s, gimbal untilted, no thrust: the
    world must hold the core with I_p dOmega/dt along the spin axis (the motor's reaction), to
    1e-3 relative wherever the spin-up is under way (dOmega/dt from central differences of the
    speed MuJoCo integrates)."""
    model, data = test_bench(spinning=False)
    spin, motor = model.joint("spin1"), model.actuator("motor1").id
    dof = model.jnt_dofadr[spin.id]
    inertia = model.body_inertia[model.body("propeller1").id, 2]
    data.qvel[dof] = data.ctrl[motor] = 300.0
    gain, bias = model.actuator_gainprm[motor, 0], model.actuator_biasprm[motor]
    data.act[model.actuator_actadr[motor]] = -bias[2] * 300.0 / gain  # settled at 300 rad/s
    mujoco.mj_forward(model, data)
    data.ctrl[motor] = 900.0
    h = model.opt.timestep
    speeds, torques = [data.qvel[dof]], []
    for _ in range(200):
        mujoco.mj_step(model, data)
        speeds.append(data.qvel[dof])
        torques.append(world_torque(model, data))
    speeds, torques = np.array(speeds), np.array(torques)
    accel = (speeds[2:] - speeds[:-2]) / (2 * h)  # at the states after steps 1 .. 199
    axis = data.xaxis[spin.id]
    expected = inertia * accel[:, None] * axis
    peak = np.abs(accel).max()
    # Under way: past the inner 1 ms pole (10 ms), above a tenth of the peak.
    busy = (np.abs(accel) > 0.1 * peak) & (h * np.arange(1, 200) >= 0.01)
    err = np.linalg.norm(torques[:-1] - expected, axis=1) / (inertia * np.abs(accel))
    assert busy.sum() > 50
    assert err[busy].max() < 1e-3
    # The reaction's peak is several times the change of the drag torque, kappa dT, that the
    # same speed step brings.
    assert inertia * peak > 5 * 0.016 * kf(model) * (900.0**2 - 300.0**2)


def speed_step(write: bool) -> tuple[np.ndarray, float, float]:
    """Rotor 1's speed command stepped from hover to the speed of 10 N on the test bench, the
    thrust (and with it the drag torque) written from the speed or not: the speeds after each
    of 1000 steps, the start and the target speed (rad/s)."""
    model, data = test_bench(spinning=True)
    dof, motor = spin_dofs(model)[0], model.actuator("motor1").id
    start, target = data.qvel[dof], math.sqrt(10.0 / kf(model))
    if not write:  # settled without the drag torque: the motor's torque is 0
        gain, bias = model.actuator_gainprm[motor, 0], model.actuator_biasprm[motor]
        data.act[model.actuator_actadr[motor]] = -bias[2] * start / gain
    data.ctrl[motor] = target
    speeds = []
    for _ in range(1000):
        if write:
            write_thrust(model, data)
        mujoco.mj_step(model, data)
        speeds.append(data.qvel[dof])
    return np.array(speeds), start, target


def test_speed_loop_is_its_two_pole_closed_form() -> None:
    """Without the drag torque the motor's speed loop is linear, I_p s^2 + kv s + kp (act the
    integral of the commanded speed, torque kp (act - q) - kv w): the speed MuJoCo integrates
    is its step response (the loop starts settled without drag): to 1e-6 of the step from
    10 ms on, to 5e-4 before (RK4 at 1 ms integrates the 1 ms pole's mode, a 3.4 % share of
    the step, with 2 % error per step). kp, kv from the actuator's gain and bias."""
    model = load()
    motor = model.actuator("motor1").id
    kp, kv = model.actuator_gainprm[motor, 0], -model.actuator_biasprm[motor, 2]
    inertia = model.body_inertia[model.body("propeller1").id, 2]
    speeds, start, target = speed_step(write=False)
    disc = math.sqrt(kv * kv - 4 * inertia * kp)
    p1, p2 = (kv - disc) / (2 * inertia), (kv + disc) / (2 * inertia)  # 1 / 0.03 s, 1000 / s
    assert p1 == pytest.approx(1 / 0.03, rel=1e-9) and p2 == pytest.approx(1000, rel=1e-9)
    t = model.opt.timestep * np.arange(1, 1001)
    response = 1 - (p2 * np.exp(-p1 * t) - p1 * np.exp(-p2 * t)) / (p2 - p1)
    error = np.abs((speeds - start) / (target - start) - response)
    assert error[t < 0.01].max() < 5e-4
    assert error[t >= 0.01].max() < 1e-6


def test_speed_loop_is_a_30_ms_lag_without_offset_under_drag() -> None:
    """With the thrust and drag torque written from the speed: the speed follows the
    first-order 30 ms lag (delayed by the 1 ms inner pole) to 1.5 % of the step, and settles on
    the command without a steady error."""
    speeds, start, target = speed_step(write=True)
    t = 1e-3 * np.arange(1, 1001)
    first_order = 1 - np.exp(-np.maximum(t - 1e-3, 0) / 0.03)
    assert np.abs((speeds - start) / (target - start) - first_order).max() < 0.015
    assert speeds[-1] == pytest.approx(target, rel=1e-9)


# --------------------------------------------------------------------------------------------
# Contacts


def landing_penetration(speed: float) -> float:
    """The deepest leg penetration (m) when the vehicle, untilted, rotors off, reaches the floor
    of scene.xml at ``speed`` m/s, vertically."""
    model = load(SCENE)
    data = mujoco.MjData(model)
    floor_z = model.geom_pos[model.geom("floor").id, 2]
    data.qpos[2] = floor_z + 0.15 + 1e-4  # legs 0.1 mm above the floor
    data.qvel[2] = -speed
    deepest = 0.0
    for _ in range(round(0.5 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        if data.ncon:
            deepest = max(deepest, -float(data.contact.dist[: data.ncon].min()))
    assert warning_count(data) == 0
    assert data.qpos[2] - floor_z == pytest.approx(0.15, abs=1e-3)  # at rest on the legs
    return deepest


@pytest.mark.parametrize(("speed", "documented"), [(1.0, 1.9e-3), (5.0, 9.7e-3)])
def test_landing_penetration(speed: float, documented: float) -> None:
    """The landing gear's contact (5 ms, critically damped, priority over the floor's
    parameters): the penetration README.md quotes, 1.9 mm at 1 m/s and 9.7 mm at 5 m/s (MuJoCo's
    default contact gives 7.2 and 36 mm), to 10 %."""
    assert landing_penetration(speed) == pytest.approx(documented, rel=0.1)


def test_two_vehicles_collide() -> None:
    """Two copies attached to one world (MjSpec.attach with prefixes) flying at each other
    touch: their collision geoms collide with each other's (and never with their own)."""
    world = mujoco.MjSpec()
    world.compiler.degree = False
    world.option.timestep = 1e-3  # the vehicle's options (the parent's are kept)
    world.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    for prefix, x in (("a/", -0.35), ("b/", 0.35)):
        frame = world.worldbody.add_frame(pos=[x, 0.0, 0.0])
        world.attach(mujoco.MjSpec.from_file(str(VEHICLE)), prefix=prefix, frame=frame)
    model = world.compile()
    model.opt.gravity[:] = 0
    data = mujoco.MjData(model)
    for name, speed in (("a/root", 1.0), ("b/root", -1.0)):
        data.qvel[model.jnt_dofadr[model.joint(name).id]] = speed
    root = model.body_rootid[model.geom_bodyid]
    between = within = 0
    for _ in range(400):
        mujoco.mj_step(model, data)
        for contact in data.contact[: data.ncon]:
            a, b = root[contact.geom]
            between += int(a != b)
            within += int(a == b)
    assert between > 0 and within == 0
    assert data.qvel[model.jnt_dofadr[model.joint("a/root").id]] < 0  # they bounced apart
