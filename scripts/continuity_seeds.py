"""How the allocator's continuity bounds of tests/test_allocation.py vary from flight to flight.

`test_saturated_demands_give_continuous_angles` replays the demands of a chaotic flight (the
first 2.5 s of the paper's MuJoCo flight with AFTNC through an allocator without continuity).
Another controller seed, or another CPU's rounding, changes that flight in detail, so the test's
bounds must hold for any such flight, not only for seed 0's. For each controller seed this
prints, with the test's own criteria (`_jumps`, `_reversals`, `_variation`):

- replayed demands, without / with continuity: reversals > 0.1 rad (test: > 10 without, 0
  with); steps > 0.2 rad outside a branch change (test: > 100 without, <= 5 with) and the
  largest of them; total variation ratio with / without (test: <= 0.6); steps > 0.2 rad in all
  with continuity (test: <= 30);
- the closed-loop flight with the default allocator: steps > 0.2 rad in all and outside a
  branch change (`test_closed_loop_flight_has_continuous_angles`: <= 30 and 0).

Usage: python scripts/continuity_seeds.py [--seeds 0,1,2,3,4,5]   (about 20 s a seed)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import test_allocation as T  # noqa: E402  (the test's own criteria)

from tiltquad.allocation import Allocator  # noqa: E402
from tiltquad.control import make_controller  # noqa: E402
from tiltquad.model import load_model, rotor_geometry  # noqa: E402
from tiltquad.plants import MujocoPlant  # noqa: E402
from tiltquad.sim import simulate  # noqa: E402


def fly(model, seed: int, continuity: float, duration: float = 2.5) -> T._Recorder:
    """The paper's MuJoCo flight with AFTNC (controller seed ``seed``) through a recording
    allocator with the given continuity weight."""
    plant = MujocoPlant()
    recorder = T._Recorder(Allocator(model, continuity=continuity))
    log = simulate(plant, make_controller("aftnc", plant.params, seed=seed), duration,
                   allocator=recorder, plant_name="mujoco")
    if log.status != "completed":
        raise RuntimeError(f"seed {seed}, continuity {continuity}: {log.status} {log.message}")
    return recorder


def largest_unjustified(answers, bad) -> float:
    """The largest servo or push step (rad) among the (k, rotor, ...) entries of ``bad``."""
    if not bad:
        return 0.0
    angles = T._angles(answers)
    n = angles.shape[1] // 2
    step = np.abs(np.diff(angles, axis=0))
    return max(max(step[k, i], step[k, n + i]) for k, i, *_ in bad)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0,1,2,3,4,5")
    args = parser.parse_args()
    model = load_model()
    thrust_max = rotor_geometry(model).thrust_max
    print("seed | reversals old/new | unjustified > 0.2 old/new (largest new) | variation "
          "ratio | > 0.2 new | closed loop > 0.2 all/unjustified")
    for seed in (int(s) for s in args.seeds.split(",")):
        demands = np.array(fly(model, seed, 0.0).wrenches)
        old = T._chain(Allocator(model, continuity=0.0), demands)
        new = T._chain(Allocator(model), demands)
        _, old_bad = T._jumps(old, thrust_max)
        new_big, new_bad = T._jumps(new, thrust_max)
        ratio = T._variation(new) / T._variation(old)
        closed = fly(model, seed, 1.0).answers
        c_big, c_bad = T._jumps(closed, thrust_max)
        print(f"{seed:4d} | {len(T._reversals(old, thrust_max, 0.1)):3d} / "
              f"{len(T._reversals(new, thrust_max, 0.1)):d} | {len(old_bad):3d} / "
              f"{len(new_bad):d} ({largest_unjustified(new, new_bad):.3f} rad) | {ratio:.3f} | "
              f"{new_big:3d} | {c_big:3d} / {len(c_bad):d}", flush=True)


if __name__ == "__main__":
    main()
