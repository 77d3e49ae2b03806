"""tiltquad benchmarks: medians and ratios measured in one run, on this machine.

    python scripts/bench.py [--only paper,estimator,mujoco,integrator,allocation]
                            [--duration 20]

* paper: wall time of the paper's 20 s flight on the paper plant, AFTNC and ANC (m1 = 512,
  m2 = 125), with the per-step cost of the controller and the plant.
* estimator: per-step cost of the rotational estimation scheme (P1 is 1536 x 1536), fast
  (low-rank) against dense, replaying the same recorded inputs from a real flight.
* mujoco: the 20 s flight in MuJoCo through the allocator, AFTNC and ANC, including writing
  the Rerun log, with the compiled flight chunks (the default) and with every step in Python;
  the per-step cost inside the chunks; the per-step split of controller, allocation and plant
  called one by one from Python.
* integrator: the MuJoCo flights with the model's RK4 and with MuJoCo's implicitfast
  integrator: wall time and how far the flight moves.
* allocation: median and p99 per call of the allocator's fast path and QP path
  (scripts/bench_allocation.py).

Timings are medians over repeated calls; the machine is shared, so compare ratios measured
in the same run rather than numbers across runs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from threadpoolctl import threadpool_limits

from tiltquad.control import make_controller
from tiltquad.estimation import DenseScheme, LowRankScheme
from tiltquad.model import load_model, vehicle_params
from tiltquad.plants import PaperPlant
from tiltquad.sim import simulate
from tiltquad.state import Wrench
from tiltquad.trajectories import PAPER_REFERENCE


def bench_paper(duration: float) -> None:
    params = vehicle_params(load_model())
    print(f"== paper plant, {duration:g} s flight (wall time, one run each; 'python': every "
          "step in Python, compiled=False) ==")
    for name in ("aftnc", "anc"):
        walls = {}
        for compiled in (True, False):
            log = simulate(PaperPlant(params), make_controller(name, params), duration,
                           compiled=compiled)
            walls[compiled] = log.wall_s
            print(f"{name:6s} {'chunks' if compiled else 'python':6s} wall {log.wall_s:6.2f} s"
                  f"   {duration / log.wall_s:5.2f}x real time   "
                  f"{log.wall_s / (log.t.size) * 1e6:6.0f} us/step   status {log.status}")
        print(f"{name:6s} python / chunks: {walls[False] / walls[True]:.2f}x")
    # Per-step split: controller and plant, median over a 2 s flight.
    plant, ctrl = PaperPlant(params), make_controller("aftnc", params)
    s = plant.state
    tc, tp = [], []
    with threadpool_limits(1):
        for _ in range(2000):
            t0 = time.perf_counter_ns()
            out = ctrl.update(s, PAPER_REFERENCE)
            t1 = time.perf_counter_ns()
            s = plant.step(out.wrench)
            tc.append(t1 - t0)
            tp.append(time.perf_counter_ns() - t1)
    print(f"AFTNC controller median {statistics.median(tc) / 1e3:6.1f} us/step, "
          f"paper plant (RK4) median {statistics.median(tp) / 1e3:6.1f} us/step")


def _recorded_inputs(steps: int):
    params = vehicle_params(load_model())
    plant, ctrl = PaperPlant(params), make_controller("aftnc", params)
    ctrl.rotational.compiled = False  # record the scheme's calls one by one
    scheme = ctrl.rotational.scheme
    calls = []
    update, adapt = scheme.update, scheme.estimate_then_adapt
    scheme.update = lambda s_f, y: (calls.append((s_f.copy(), y.copy())), update(s_f, y))[1]

    def rec_adapt(*args):
        calls[-1] = calls[-1] + (tuple(a.copy() if isinstance(a, np.ndarray) else a
                                       for a in args),)
        return adapt(*args)

    scheme.estimate_then_adapt = rec_adapt
    s = plant.state
    for _ in range(steps):
        s = plant.step(ctrl.update(s, PAPER_REFERENCE).wrench)
    return calls, scheme.size


def bench_estimator(steps: int = 1500, skip: int = 500) -> None:
    from numba import njit

    from tiltquad import _kernels

    calls, size = _recorded_inputs(steps)
    print(f"== rotational estimation scheme, h = {size}, {len(calls)} recorded steps "
          f"(statistics over steps {skip}..: past the start-up transient) ==")
    medians = {}
    ranks = []
    with threadpool_limits(1):
        for name, cls in (("fast (low-rank)", LowRankScheme), ("dense (oracle)", DenseScheme)):
            scheme = cls(size, 100.0, 1e-3)
            times = []
            for s_f, y, adapt_args in calls:
                t0 = time.perf_counter_ns()
                scheme.advance(s_f, y)  # as in flight: L itself is not formed
                scheme.estimate_then_adapt(*adapt_args)
                times.append(time.perf_counter_ns() - t0)
                if cls is LowRankScheme:
                    ranks.append(scheme.rank)
            medians[name] = statistics.median(times[skip:]) / 1e3
            print(f"{name:16s} median {medians[name]:8.1f} us/step   "
                  f"mean {np.mean(times[skip:]) / 1e3:8.1f} us   "
                  f"p99 {np.percentile(times[skip:], 99) / 1e3:8.1f} us   (called from Python)")
    print(f"ratio dense / fast: {medians['dense (oracle)'] / medians['fast (low-rank)']:.0f}x; "
          f"rank of the fast factor: mean {np.mean(ranks[skip:]):.1f}, max {max(ranks[skip:])}")

    # As in flight: the kernels called from compiled code (no Python call per step).
    @njit
    def replay(state, s_f, y, s_bar, e, b0, gain, c, eps, k0, k1):
        est = np.empty(3)
        for k in range(k0, k1):
            _kernels.lowrank_update(state, s_f[k], y[k])
            _kernels.lowrank_adapt(state, s_bar[k], b0, e[k], gain, c, eps, est)

    s_f, y = np.array([cl[0] for cl in calls]), np.array([cl[1] for cl in calls])
    s_bar, e = np.array([cl[2][0] for cl in calls]), np.array([cl[2][1] for cl in calls])
    gain, c, eps, block = calls[0][2][2:]
    means = []
    for _ in range(5):
        state = LowRankScheme(size, 100.0, 1e-3).kernel_state
        replay(state, s_f, y, s_bar, e, block.start, gain, c, eps, 0, skip)
        t0 = time.perf_counter()
        replay(state, s_f, y, s_bar, e, block.start, gain, c, eps, skip, len(calls))
        means.append((time.perf_counter() - t0) / (len(calls) - skip) * 1e6)
    print(f"fast (low-rank), kernels called from compiled code (as in flight): mean "
          f"{min(means):.1f} us/step (the least disturbed of 5 replays; median "
          f"{statistics.median(means):.1f})")


def _chunk_timer():
    """Wrap tiltquad._flight.fly_chunk to total its time and the steps it flew; returns the
    totals dict (cleared by the caller) and a function that removes the wrapper."""
    from tiltquad import _flight

    inner, totals = _flight.fly_chunk, {"ns": 0, "steps": 0}

    def timed(k0, kend, *args):
        t0 = time.perf_counter_ns()
        value = inner(k0, kend, *args)
        totals["ns"] += time.perf_counter_ns() - t0
        totals["steps"] += int(args[-1][1]) - k0
        return value

    _flight.fly_chunk = timed
    return totals, lambda: setattr(_flight, "fly_chunk", inner)


def bench_mujoco(duration: float, repeats: int = 3) -> None:
    import tempfile
    from pathlib import Path

    from tiltquad.allocation import Allocator
    from tiltquad.mujoco_plant import ActuatorCommand, MujocoPlant
    from tiltquad.rerun_log import write_rrd

    print(f"== MuJoCo plant through the allocator, {duration:g} s flight, with the Rerun log "
          f"(median of {repeats} runs; 'python': every step in Python, compiled=False) ==")
    plant = MujocoPlant()
    allocator = Allocator(plant.model)
    totals, unwrap = _chunk_timer()
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("aftnc", "anc"):
            walls = {}
            for compiled in (True, False):
                runs = []
                for _ in range(repeats if compiled else 1):
                    totals.update(ns=0, steps=0)
                    start = time.perf_counter()
                    log = simulate(plant, make_controller(name, plant.params), duration,
                                   allocator=allocator, plant_name="mujoco", compiled=compiled)
                    write_rrd(log, Path(tmp) / f"{name}.rrd", geometry=plant.geometry)
                    runs.append((time.perf_counter() - start, log.wall_s, dict(totals)))
                wall, flight, chunk = sorted(runs)[len(runs) // 2]
                walls[compiled] = wall
                label = "chunks" if compiled else "python"
                print(f"{name:6s} {label:6s} wall {wall:6.2f} s   "
                      f"{log.duration_s / wall:5.2f}x real time (flight {flight:.2f} s + log "
                      f"{wall - flight:.2f} s)   status {log.status}")
                if compiled and chunk["steps"]:
                    print(f"{'':13s} {chunk['steps']} of {log.t.size} steps in chunks, "
                          f"{chunk['ns'] / chunk['steps'] / 1e3:.1f} us/step there; the other "
                          f"{log.t.size - chunk['steps']} in Python: "
                          f"{flight - chunk['ns'] / 1e9:.2f} s")
            print(f"{name:6s} python / chunks: {walls[False] / walls[True]:.2f}x")
    unwrap()
    for name in ("aftnc", "anc"):
        ctrl = make_controller(name, plant.params)
        s, previous = plant.reset(), None
        tc, ta, tp = [], [], []
        with threadpool_limits(1):
            for _ in range(6000):
                t0 = time.perf_counter_ns()
                out = ctrl.update(s, PAPER_REFERENCE)
                t1 = time.perf_counter_ns()
                previous = allocator.allocate(out.wrench.as_vector(), previous)
                if not previous.feasible:  # as simulate() does
                    ctrl.applied(Wrench(previous.achieved[:3], previous.achieved[3:]))
                cmd = ActuatorCommand(previous.servo, previous.push, previous.rotor_speed)
                t2 = time.perf_counter_ns()
                s = plant.step(cmd)
                tc.append(t1 - t0)
                ta.append(t2 - t1)
                tp.append(time.perf_counter_ns() - t2)
        # Medians over t >= 3 s, past the saturated start of the paper scenario.
        tc, ta, tp = tc[3000:], ta[3000:], tp[3000:]
        print(f"{name:6s} called one by one from Python, per step (t = 3-6 s), median: controller "
              f"{statistics.median(tc) / 1e3:6.1f} us, allocation + command "
              f"{statistics.median(ta) / 1e3:5.1f} us, MuJoCo plant "
              f"{statistics.median(tp) / 1e3:5.1f} us")


def bench_integrator(duration: float) -> None:
    """The 20 s MuJoCo flights with the model's RK4 against MuJoCo's implicitfast integrator
    at the same 1 ms step: wall time (with the Rerun log) and how far the flight moves."""
    import tempfile
    from pathlib import Path

    import mujoco

    from tiltquad.allocation import Allocator
    from tiltquad.mujoco_plant import MujocoPlant
    from tiltquad.rerun_log import write_rrd

    print(f"== MuJoCo integrator, {duration:g} s flight with the Rerun log: RK4 (the model's) "
          "against implicitfast ==")
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("aftnc", "anc"):
            logs = {}
            for integrator in ("RK4", "IMPLICITFAST"):
                plant = MujocoPlant()
                plant.model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator}")
                start = time.perf_counter()
                log = simulate(plant, make_controller(name, plant.params), duration,
                               allocator=Allocator(plant.model), plant_name="mujoco")
                write_rrd(log, Path(tmp) / f"{name}.rrd", geometry=plant.geometry)
                wall = time.perf_counter() - start
                logs[integrator] = log
                line = (f"{name:6s} {integrator:12s} wall {wall:5.2f} s   "
                        f"{log.duration_s / wall:5.2f}x real time (flight {log.wall_s:.2f} s)")
                if integrator != "RK4":
                    ref = logs["RK4"]
                    e0, x0 = ref.tracking_rms(5.0, duration)
                    e1, x1 = log.tracking_rms(5.0, duration)
                    rms = max(np.abs(e1 - e0).max(), np.abs(x1 - x0).max())
                    line += (f"   vs RK4: max |dxi| {np.abs(log.xi - ref.xi).max():.2e} m, "
                             f"max |deta| {np.abs(log.eta - ref.eta).max():.2e} rad, RMS 5-20 s "
                             f"differs by <= {rms:.1e}")
                print(line)


def bench_allocation() -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    import bench_allocation

    print("== allocation (scripts/bench_allocation.py), per call incl. Python overhead ==")
    results = bench_allocation.run()
    for name, r in results.items():
        print(f"{name:34s} {r['calls']:7d} calls   median {r['median_us']:7.1f} us   "
              f"p99 {r['p99_us']:7.1f} us")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", default="paper,estimator,mujoco,integrator,allocation")
    parser.add_argument("--duration", type=float, default=20.0)
    args = parser.parse_args()
    parts = set(args.only.split(","))
    if "paper" in parts:
        bench_paper(args.duration)
    if "estimator" in parts:
        bench_estimator()
    if "mujoco" in parts:
        bench_mujoco(args.duration)
    if "integrator" in parts:
        bench_integrator(args.duration)
    if "allocation" in parts:
        bench_allocation()


if __name__ == "__main__":
    main()
