"""Micro-benchmark of `MujocoPlant` per control step: what `tiltquad.sim.simulate` calls on the
plant, per call, for the current plant and (optionally) an earlier one, in the same run.

    python scripts/bench_plant.py [--baseline 37eb52a] [--repeat 5] [--flight 20]

The plant replays the 2 s closed-loop AFTNC command sequence of
``tests/data/plant_reference.npz`` (the paper scenario through the allocator); each control
step times ``ActuatorCommand(...)`` (construction and validation), ``step``, ``quat``,
``servo``, ``push``, ``thrust``, ``touching_floor()`` one by one and the whole step ("all in").
``--baseline REV`` loads ``tiltquad/mujoco_plant.py`` of git revision REV beside the current
one (as ``tiltquad._baseline_mujoco_plant``, with the current model/state modules) and the two
are run alternately, so both see the same machine load. Bare ``mujoco.mj_step`` on the full
and on the plant's stepping model, with and without contacts, is given for scale.
``--flight S`` also flies `tiltquad.sim.simulate` for S seconds (ANC and AFTNC through the
allocator, the paper scenario) on each plant and reports the wall time.

Medians of many calls, BLAS limited to one thread; the machine is shared, so compare numbers
of one run rather than across runs.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
from threadpoolctl import threadpool_limits

REPO = Path(__file__).resolve().parent.parent
REFERENCE = REPO / "tests" / "data" / "plant_reference.npz"
CALLS = ("command", "step", "quat", "servo", "push", "thrust", "touching_floor", "all in")


def load_baseline(rev: str):
    """``tiltquad/mujoco_plant.py`` at git revision ``rev`` as a module of the tiltquad
    package (its relative imports resolve to the current package)."""
    source = subprocess.check_output(["git", "show", f"{rev}:tiltquad/mujoco_plant.py"],
                                     cwd=REPO, text=True)
    name = "tiltquad._baseline_mujoco_plant"
    spec = importlib.util.spec_from_loader(name, loader=None)
    module = importlib.util.module_from_spec(spec)
    module.__package__ = "tiltquad"
    sys.modules[name] = module
    exec(compile(source, f"{rev}:tiltquad/mujoco_plant.py", "exec"), module.__dict__)
    return module


def replay(module, commands: np.ndarray, times: dict[str, list[int]]) -> None:
    """One pass of the command sequence on a fresh plant of ``module``; appends ns per call."""
    plant = module.MujocoPlant()
    command_cls = module.ActuatorCommand
    plant.reset()
    clock = time.perf_counter_ns
    rows = [(r[0:4].copy(), r[4:8].copy(), r[8:12].copy()) for r in commands]
    t_cmd, t_step, t_quat, t_servo, t_push, t_thrust, t_floor, t_all = (
        times[name] for name in CALLS)
    for servo, push, speed in rows:
        t0 = clock()
        cmd = command_cls(servo, push, speed)
        t1 = clock()
        plant.step(cmd)
        t2 = clock()
        _ = plant.quat
        t3 = clock()
        _ = plant.servo
        t4 = clock()
        _ = plant.push
        t5 = clock()
        _ = plant.thrust
        t6 = clock()
        plant.touching_floor()
        t7 = clock()
        t_cmd.append(t1 - t0)
        t_step.append(t2 - t1)
        t_quat.append(t3 - t2)
        t_servo.append(t4 - t3)
        t_push.append(t5 - t4)
        t_thrust.append(t6 - t5)
        t_floor.append(t7 - t6)
        t_all.append(t7 - t0)


def bare_mj_step(model: mujoco.MjModel, contacts: bool, steps: int = 2000) -> float:
    """Median ns of mujoco.mj_step from the hover keyframe (rotors at hover thrust)."""
    m = model
    saved = m.opt.disableflags
    off = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    m.opt.disableflags = saved & ~off if contacts else saved | off
    d = mujoco.MjData(m)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "hover")
    mujoco.mj_resetDataKeyframe(m, d, key)
    out = []
    clock = time.perf_counter_ns
    for _ in range(steps):
        t0 = clock()
        mujoco.mj_step(m, d)
        out.append(clock() - t0)
    m.opt.disableflags = saved
    return statistics.median(out)


def flights(modules: dict, seconds: float) -> None:
    """Wall time of the closed loop (simulate) on each plant, ANC and AFTNC. simulate builds
    its commands with tiltquad.plants.mujoco's classes: swapped for the baseline's while it
    flies."""
    from tiltquad import mujoco_plant
    from tiltquad.allocation import Allocator
    from tiltquad.control import make_controller
    from tiltquad.sim import simulate

    print(f"closed loop, {seconds:g} s paper scenario through the allocator (simulate):")
    current = (mujoco_plant.ActuatorCommand, mujoco_plant.NonFiniteCommandError)
    for name in ("anc", "aftnc"):
        for label, module in modules.items():
            plant = module.MujocoPlant()
            mujoco_plant.ActuatorCommand = module.ActuatorCommand
            mujoco_plant.NonFiniteCommandError = module.NonFiniteCommandError
            try:
                log = simulate(plant, make_controller(name, plant.params), seconds,
                               allocator=Allocator(plant.model), plant_name="mujoco")
            finally:
                mujoco_plant.ActuatorCommand, mujoco_plant.NonFiniteCommandError = current
            print(f"  {name:6s} {label:7s} wall {log.wall_s:6.2f} s   "
                  f"{log.duration_s / log.wall_s:5.1f}x real time   "
                  f"{log.wall_s / log.t.size * 1e6:6.1f} us/step   status {log.status}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default=None, help="git revision to compare against")
    parser.add_argument("--repeat", type=int, default=5, help="passes of the 2 s sequence")
    parser.add_argument("--flight", type=float, default=0.0,
                        help="also fly simulate() for this many seconds on each plant")
    args = parser.parse_args()

    from tiltquad import mujoco_plant

    commands = np.load(REFERENCE)["flight_commands"]
    modules = {"after": mujoco_plant}
    if args.baseline:
        modules = {"before": load_baseline(args.baseline), **modules}
    times = {label: {name: [] for name in CALLS} for label in modules}
    with threadpool_limits(1):
        for module in modules.values():  # warm-up (numba compilation, caches)
            replay(module, commands[:200], {name: [] for name in CALLS})
        for _ in range(args.repeat):
            for label, module in modules.items():
                replay(module, commands, times[label])
        plant = mujoco_plant.MujocoPlant()
        stepping, scene = plant.model, plant.render_model
        bare = {
            "mj_step, full scene model": bare_mj_step(scene, True),
            "mj_step, full scene model, contacts off": bare_mj_step(scene, False),
            "mj_step, plant.model, contacts on": bare_mj_step(stepping, True),
            "mj_step, plant.model, contacts off": bare_mj_step(stepping, False),
        }

    n = len(times["after"]["step"])
    print(f"MujocoPlant per call, median of {n} calls (2 s AFTNC command sequence x "
          f"{args.repeat}), us")
    header = f"{'call':16s}" + "".join(f"{label:>10s}" for label in modules)
    if "before" in modules:
        header += f"{'ratio':>8s}"
    print(header)
    for name in CALLS:
        med = {label: statistics.median(times[label][name]) / 1e3 for label in modules}
        line = f"{name:16s}" + "".join(f"{med[label]:10.2f}" for label in modules)
        if "before" in modules:
            line += f"{med['before'] / med['after']:8.2f}"
        print(line)
    print("for scale, bare MuJoCo (RK4, 1 ms, hover), us:")
    for name, value in bare.items():
        print(f"  {name:42s} {value / 1e3:7.2f}")
    print(f"plant.model: {stepping.ngeom} geoms (full scene {scene.ngeom}), "
          f"disableflags {stepping.opt.disableflags:#x} (contact gating "
          f"{'on' if plant.contact_gating else 'off'})")
    if args.flight > 0:
        flights(modules, args.flight)


if __name__ == "__main__":
    main()
