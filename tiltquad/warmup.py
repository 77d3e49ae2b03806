"""Compile the package's numba kernels ahead of use, in parallel processes.

The flight loop is compiled for each kind of flight (plant, controller, allocator: one
specialisation each) the first time one flies on a machine, and cached next to the sources
(or in ``NUMBA_CACHE_DIR``). `warm` flies each kind for a few steps so that every later flight
loads the cached code in a fraction of a second; ``tiltquad warmup --jobs N`` (or
``python -m tiltquad.warmup``) spreads the kinds over N processes, so the compile takes about
1/N of the time on N cores: before a test run, a campaign, or a benchmark.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

#: The kinds of flight, heaviest first: (name, plant, controller, with an allocator, resilience
#: stages: "" none, "governor" (a known rotor failure), "governor+detector" (a silent one)).
KINDS = (
    ("aftnc-mujoco", "mujoco", "aftnc", True, ""),
    ("aftnc-paper", "paper", "aftnc", False, ""),
    ("anc-mujoco", "mujoco", "anc", True, ""),
    ("python-mujoco", "mujoco", "python", True, ""),
    ("anc-paper", "paper", "anc", False, ""),
    ("python-paper", "paper", "python", False, ""),
    ("anc-mujoco-wrench", "mujoco", "anc", False, ""),
    ("aftnc-mujoco-wrench", "mujoco", "aftnc", False, ""),
    ("aftnc-mujoco-governed", "mujoco", "aftnc", True, "governor"),
    ("anc-mujoco-governed", "mujoco", "anc", True, "governor"),
    ("aftnc-mujoco-detected", "mujoco", "aftnc", True, "governor+detector"),
    ("anc-mujoco-detected", "mujoco", "anc", True, "governor+detector"),
)
#: Kinds that reuse most of an earlier kind's kernels: flown last, once those are cached.
LATE = ("aftnc-mujoco-wrench", "aftnc-mujoco-governed", "aftnc-mujoco-detected")


class _Hold:
    """A minimal Python controller (a weight-compensating wrench): the Python-controller
    flight kinds do not depend on the controller's class."""

    def __init__(self, params: Any, dt: float) -> None:
        self.params, self.dt = params, dt

    def reset(self) -> None:
        pass

    def update(self, state: Any, reference: Any) -> Any:
        import numpy as np

        from .frames import rot_e2b
        from .state import Wrench

        weight = -self.params.mass * self.params.gravity
        return Wrench(rot_e2b(state.eta) @ weight, np.zeros(3))


def fly_kind(name: str) -> float:
    """Fly the kind of flight ``name`` (`KINDS`) for a few steps; returns the wall time, s
    (the compile, or the load from the cache)."""
    kinds = {k[0]: k for k in KINDS}
    if name not in kinds:
        raise ValueError(f"unknown kind {name!r}; choose from {', '.join(kinds)}")
    _, plant_name, controller, allocated, stages = kinds[name]
    start = time.perf_counter()
    from .control import make_controller
    from .sim import simulate

    if plant_name == "mujoco":
        from .allocation import Allocator
        from .plants import MujocoPlant

        plant = MujocoPlant()
        allocator = Allocator(plant.model) if allocated else None
    else:
        from .model import load_model, vehicle_params
        from .plants import PaperPlant

        plant, allocator = PaperPlant(vehicle_params(load_model())), None
    ctrl = (_Hold(plant.params, plant.dt) if controller == "python"
            else make_controller(controller, plant.params, dt=plant.dt))
    if stages:  # a rotor failure at the first step: the loop with the governor (and detector)
        from .faults import FaultSchedule, RotorFailure
        from .resilience import DetectorSettings, GovernorSettings

        silent = "detector" in stages
        simulate(plant, ctrl, 3 * plant.dt, allocator=allocator,
                 faults=FaultSchedule((RotorFailure(1, 0.0, silent=silent),)),
                 governor=GovernorSettings(), detector=DetectorSettings() if silent else None)
    else:
        simulate(plant, ctrl, 3 * plant.dt, allocator=allocator)
    return time.perf_counter() - start


def _fly_kinds(names: list[str]) -> dict[str, float]:
    return {name: fly_kind(name) for name in names}


def partition(names: list[str], jobs: int) -> list[list[str]]:
    """The kinds ``names`` split over ``jobs`` processes: the AFTNC kinds together (they share
    the controller's kernels, the largest to compile) followed by the `LATE` kinds (AFTNC
    loops that reuse those kernels), the others round-robin over the other processes (with
    one process, everything)."""
    if jobs <= 1:
        return [list(names)]
    first = [n for n in names if n.startswith("aftnc") and n not in LATE]
    rest = [n for n in names if not n.startswith("aftnc") and n not in LATE]
    buckets: list[list[str]] = [first] + [[] for _ in range(jobs - 1)]
    for i, name in enumerate(rest):
        buckets[1 + i % (jobs - 1)].append(name)
    # The late kinds after the AFTNC kinds whose kernels they reuse, balancing the others.
    buckets[0].extend(n for n in names if n in LATE)
    return [b for b in buckets if b]


def warm(names: list[str] | None = None, jobs: int = 1) -> dict[str, float]:
    """Compile (or load) the loop of each kind of flight ``names`` (default: all `KINDS`)
    with ``jobs`` processes (`partition`); returns each kind's wall time, s."""
    names = [k[0] for k in KINDS] if names is None else list(names)
    for name in names:
        if name not in {k[0] for k in KINDS}:
            raise ValueError(f"unknown kind {name!r}; choose from "
                             f"{', '.join(k[0] for k in KINDS)}")
    groups = partition(names, jobs)
    if len(groups) == 1:
        return _fly_kinds(groups[0])
    out: dict[str, float] = {}
    with ProcessPoolExecutor(max_workers=len(groups)) as pool:
        for times in pool.map(_fly_kinds, groups):
            out.update(times)
    return {name: out[name] for name in names}


def main(argv: list[str] | None = None) -> int:
    """``python -m tiltquad.warmup [--jobs N] [KIND ...]``."""
    parser = argparse.ArgumentParser(prog="tiltquad warmup", description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=1, help="processes (default 1)")
    parser.add_argument("kinds", nargs="*", help="kinds of flight (default: all)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    times = warm(args.kinds or None, args.jobs)
    for name, seconds in times.items():
        print(f"{name:20s} {seconds:6.1f} s")
    print(f"{'all':20s} {time.perf_counter() - start:6.1f} s wall ({args.jobs} processes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
