"""Record ``plant_reference.npz``: MujocoPlant trajectories for the fast-path regression test
(``tests/test_mujoco_plant.py::test_reproduces_the_recorded_reference``).

Re-running this script records the *current* plant: only do that on purpose, after a
deliberate change of the physics or the model, and say so in the commit. The recording in the
repository is of the realistic vehicle (models/tiltquad.xml) and, for ``wrench``, the ideal
variant.

    PYTHONPATH=. python tests/data/make_plant_reference.py
    PYTHONPATH=. python tests/data/make_plant_reference.py --sensitivity

The second records nothing: it prints, per scenario, what the test's tolerances are derived
from: how far the replay moves when qpos, qvel and act are nudged by 1 ulp (random signs) before
every step (round-off of another CPU or library version, amplified by the flight), and how far
it moves when the physics step is halved (the integration error; after the first contact of
``floor`` also what a contact event shifted by a step does).

Scenarios (``SCENARIOS``), each replayed open loop by the test from the commands below:

* ``flight``: the AFTNC controller through the allocator, 2 s of the paper scenario from its
  saturated start (default model, Tables 1/2); the 2000 actuator commands are stored.
* ``faults``: the first 1000 of those commands on a strict plant, with a gust from step 200,
  rotor 2 failed at step 300 and hinge push3 stuck at step 400.
* ``floor``: 0.45 m above the floor, tilted and moving down, rotors weak and gimbals swinging:
  the vehicle lands on its legs and props, bounces and tumbles (contacts on and off).
* ``wrench``: massless tilt, ideal body wrench mode, dt = 2 ms (2 physics steps per control
  step), 1 s of a sum-of-sines wrench.

Every ``EVERY`` control steps (and at the last one) the full MuJoCo state and what the plant
derives from it are stored; ``ncon`` and ``touching_floor()`` at every step.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tiltquad.plants import ActuatorCommand, MujocoPlant
from tiltquad.state import Wrench
from tiltquad.uncertainty import Uncertainty

PATH = Path(__file__).with_name("plant_reference.npz")
EVERY = 20
SCENARIOS = ("flight", "faults", "floor", "wrench")
FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc", "xfrc", "inertia", "eta", "eta_dot", "t")


def make_plant(name: str, **options) -> MujocoPlant:
    """The plant of scenario ``name``; ``options``: further MujocoPlant keywords."""
    if name == "flight":
        return MujocoPlant(**options)
    if name == "faults":
        return MujocoPlant(strict=True, **options)
    if name == "floor":
        return MujocoPlant(xi0=np.array([0.1, -0.2, -1.05]), eta0=np.array([0.5, -0.3, 0.2]),
                           **options)
    if name == "wrench":
        return MujocoPlant(variant="ideal", uncertainty=Uncertainty(), dt=2e-3, **options)
    raise ValueError(name)


def floor_command(k: int) -> ActuatorCommand:
    t = k * 1e-3
    i = np.arange(4)
    return ActuatorCommand(1.2 * np.sin(2 * math.pi * 2.0 * t + i),
                           0.8 * np.sin(2 * math.pi * 1.5 * t + 2 * i),
                           500.0 + 250.0 * np.sin(2 * math.pi * t + i))


def wrench_command(k: int) -> Wrench:
    t = k * 2e-3
    torque = 1.6 * np.array([0.12 * math.sin(2.1 * t), 0.10 * math.sin(1.7 * t + 0.5),
                             0.12 * math.sin(1.3 * t + 2.0)])
    force = np.array([0.8 * math.sin(1.1 * t), 0.6 * math.sin(1.9 * t + 1.0),
                      28.2 + 0.9 * math.sin(2.3 * t)])
    return Wrench(force, torque)


def commands(name: str, flight: np.ndarray) -> list:
    if name == "flight":
        return [ActuatorCommand(*row.reshape(3, 4)) for row in flight]
    if name == "faults":
        return [ActuatorCommand(*row.reshape(3, 4)) for row in flight[:1000]]
    if name == "floor":
        return [floor_command(k) for k in range(1500)]
    return [wrench_command(k) for k in range(500)]


def start(name: str, plant: MujocoPlant) -> None:
    """After reset: the initial velocities of a scenario."""
    plant.reset()
    if name == "floor":
        plant.set_state(xi_dot=np.array([0.5, 0.0, -1.0]), omega_b=np.array([2.0, -1.0, 0.5]))


def before_step(name: str, plant: MujocoPlant, k: int) -> None:
    """The faults of a scenario, applied before control step k."""
    if name != "faults":
        return
    if k == 200:
        plant.set_external_force((1.5, -0.5, 0.8))
    elif k == 300:
        plant.fail_rotor(1)
    elif k == 400:
        plant.stick_joint("push3")


def snapshot(plant: MujocoPlant, state) -> dict[str, np.ndarray]:
    d, core = plant.data, plant.core_id
    return {"qpos": d.qpos.copy(), "qvel": d.qvel.copy(), "act": d.act.copy(),
            "ctrl": d.ctrl.copy(), "qacc": d.qacc.copy(), "xfrc": d.xfrc_applied[core].copy(),
            "inertia": plant.model.body_inertia[core].copy(), "eta": state.eta.copy(),
            "eta_dot": state.eta_dot.copy(), "t": np.array([state.t])}


def run(name: str, flight: np.ndarray, plant: MujocoPlant | None = None) -> dict[str, np.ndarray]:
    """Replay scenario ``name``; returns the sampled rows (FIELDS), ncon and touching."""
    plant = plant if plant is not None else make_plant(name)
    start(name, plant)
    cmds = commands(name, flight)
    rows, ncon, touching = [], [], []
    for k, cmd in enumerate(cmds):
        before_step(name, plant, k)
        state = plant.step(cmd)
        ncon.append(plant.data.ncon)
        touching.append(plant.touching_floor())
        if (k + 1) % EVERY == 0 or k + 1 == len(cmds):
            rows.append(snapshot(plant, state))
    out = {f: np.array([r[f] for r in rows]) for f in FIELDS}
    out["ncon"] = np.array(ncon, dtype=np.int16)
    out["touching"] = np.array(touching, dtype=bool)
    return out


def relative_rows(actual: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Per sample (row): max |actual - expected| / (1 + max |expected|), shape (N,)."""
    n = expected.shape[0]
    scale = 1.0 + np.abs(expected).reshape(n, -1).max(axis=1, initial=0.0)
    return np.abs(actual - expected).reshape(n, -1).max(axis=1, initial=0.0) / scale


def nudged(plant: MujocoPlant, seed: int) -> MujocoPlant:
    """``plant`` whose qpos, qvel and act move by 1 ulp (random signs) before every step."""
    rng = np.random.default_rng(seed)
    step = plant.step

    def nudged_step(command):
        for values in (plant.data.qpos, plant.data.qvel, plant.data.act):
            values[:] = np.nextafter(values, rng.choice([-np.inf, np.inf], size=values.shape))
        return step(command)

    plant.step = nudged_step
    return plant


def half_step_plant(name: str) -> MujocoPlant:
    """The plant of scenario ``name`` with half its physics step (two per control step)."""
    from tiltquad.model import load_model

    model = load_model(scene=True, massless_tilt=name == "wrench")
    model.opt.timestep /= 2
    if name == "wrench":
        return MujocoPlant(model, uncertainty=Uncertainty(), dt=2e-3)
    options = {"faults": {"strict": True},
               "floor": {"xi0": np.array([0.1, -0.2, -1.05]),
                         "eta0": np.array([0.5, -0.3, 0.2])}}.get(name, {})
    return MujocoPlant(model, dt=1e-3, **options)


def sensitivity(flight: np.ndarray) -> None:
    """Print the 1-ulp and half-step effects of every scenario (module docstring)."""
    for name in SCENARIOS:
        base = run(name, flight)
        touching = base["touching"]
        first = int(np.argmax(touching)) if touching.any() else len(touching)
        before = (np.arange(len(base["t"])) + 1) * EVERY <= first
        ulp = max(relative_rows(run(name, flight, nudged(make_plant(name), seed))[f],
                                base[f]).max() for seed in range(3) for f in FIELDS)
        half = run(name, flight, half_step_plant(name))
        eta = np.abs(half["eta"] - base["eta"]).max(axis=1)
        xi = np.abs(half["qpos"][:, :3] - base["qpos"][:, :3]).max(axis=1)
        hinge = np.abs(half["qpos"][:, 7:] - base["qpos"][:, 7:]).max(axis=1)
        line = (f"{name}: 1 ulp per step moves a sample by <= {ulp:.1e} of its scale; half "
                f"step: |d xi| {xi[before].max():.1e} m, |d eta| {eta[before].max():.1e} rad, "
                f"|d hinge| {hinge[before].max():.1e} rad")
        if not before.all():
            line += (f" before the first contact (step {first}), after it {xi[~before].max():.1e}"
                     f" m, {eta[~before].max():.1e} rad, {hinge[~before].max():.1e} rad")
        print(line)


def record_flight_commands() -> np.ndarray:
    from tiltquad.allocation import Allocator
    from tiltquad.control import make_controller
    from tiltquad.sim import simulate

    plant = MujocoPlant()
    log = simulate(plant, make_controller("aftnc", plant.params), 2.0,
                   allocator=Allocator(plant.model), plant_name="mujoco")
    assert log.status == "completed", log.message
    # The commands of the 2000 steps that were stepped (the last row is not).
    return np.hstack([log.servo_command, log.push_command, log.rotor_speed])[:-1]


def main() -> None:
    flight = record_flight_commands()
    out = {"flight_commands": flight}
    for name in SCENARIOS:
        for key, value in run(name, flight).items():
            out[f"{name}/{key}"] = value
        print(name, "rows", len(out[f"{name}/t"]), "contact steps",
              int((out[f"{name}/ncon"] > 0).sum()), "touching", int(out[f"{name}/touching"].sum()))
    np.savez_compressed(PATH, **out)
    print(PATH, PATH.stat().st_size, "bytes")


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["--sensitivity"]:
        sensitivity(np.load(PATH)["flight_commands"])
    else:
        main()
