"""tiltquad benchmarks: medians and ratios measured in one run, on this machine.

    python scripts/bench.py [--only flights,breakdown,estimator,integrator,allocation,rerun,
                             video,cli]
                            [--duration 20]

* flights: the 20 s MuJoCo flights through the allocator (AFTNC, ANC, the Python PD
  controller of examples/, a built-in and a user-written figure-eight, AFTNC with sensor noise)
  beside the bare physics floor of the same model (as many mj_step calls of the plant's model
  in a plain loop) and their ratio; the paper-plant flights; the loop one step per call
  against many.
* breakdown: where a MuJoCo control step goes (AFTNC and ANC): the controller, the QP
  allocations, the plant's physics step and the rest, each timed on its own over the same
  flight, beside the flight's wall time per step and the bare mj_step.
* estimator: per-step cost of the rotational estimation scheme (P1 is 1536 x 1536), fast
  (low-rank) against dense, replaying the same recorded inputs from a real flight.
* integrator: the MuJoCo flights with the model's RK4 and with MuJoCo's implicitfast
  integrator (``MujocoPlant(integrator=...)``): wall time beside each integrator's physics
  floor, and how far the flight moves.
* allocation: median and p99 per call of the allocator's fast path and QP path
  (scripts/bench_allocation.py).
* rerun: wall time of writing the Rerun log (tiltquad.rerun_log.write_rrd) of the 20 s
  MuJoCo flight at 1 kHz, every field logged.
* video: the offscreen renderer's cost per frame by size and quality, x264's cost per frame by
  preset, and the MuJoCo flight's wall time and .rrd write time without and with a 640x480,
  30 fps video (tiltquad.video). Not in the default set (run with --only video).
* cli (only with ``--only cli``): start-up of the `tiltquad` command, each a fresh process,
  median of 3: ``tiltquad --help``, a usage error, and ``tiltquad fly --controller anc
  --duration 20 --rrd --metrics`` (whole process, its ``wall_s``, the bare import of mujoco,
  numba and rerun measured alongside, and what is left: the command's own overhead).
* campaign (only with ``--only campaign``): a 16-run campaign of 5 s ANC flights on the local
  engine with 1 and 2 processes (speed-up) and on a local Ray instance (overhead)
  (scripts/bench_campaign.py).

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
from tiltquad.references import PAPER_REFERENCE
from tiltquad.sim import simulate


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


def physics_floor(plant, steps: int, repeats: int = 3, contacts: bool = True) -> float:
    """The bare physics floor of a MuJoCo flight of ``steps`` control steps: as many
    ``mujoco.mj_step`` calls of the plant's own model (the physics-only twin; contacts as the
    model has them, or contact detection off with ``contacts=False``) in a plain Python loop,
    from the hover state; median wall time, s."""
    import mujoco

    m = plant.model
    d = mujoco.MjData(m)
    flags = m.opt.disableflags
    bit = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    m.opt.disableflags = (flags & ~bit) if contacts else (flags | bit)
    n = steps * plant.n_substeps
    walls = []
    try:
        for _ in range(repeats):
            mujoco.mj_resetDataKeyframe(m, d, 0) if m.nkey else mujoco.mj_resetData(m, d)
            step = mujoco.mj_step
            t0 = time.perf_counter()
            for _ in range(n):
                step(m, d)
            walls.append(time.perf_counter() - t0)
    finally:
        m.opt.disableflags = flags
    return statistics.median(walls)


def _flight(plant_of, controller_of, duration, repeats, kw=None):
    """Median (wall_s, log) of ``repeats`` flights (a new plant and controller each)."""
    runs = []
    for _ in range(repeats):
        plant = plant_of()
        extra = kw(plant) if callable(kw) else (kw or {})
        log = simulate(plant, controller_of(plant), duration, **extra)
        runs.append((log.wall_s, log, plant))
    runs.sort(key=lambda r: r[0])
    return runs[len(runs) // 2]


def bench_flights(duration: float, repeats: int = 3) -> None:
    """Every flight beside the bare physics floor of the same model (module docstring)."""
    import sys
    from pathlib import Path

    from tiltquad.allocation import Allocator
    from tiltquad.faults import FaultSchedule, SensorNoise
    from tiltquad.plants import MujocoPlant
    from tiltquad.references import Figure8

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    from pd_controller import PD

    steps = int(round(duration / 1e-3))
    floor = physics_floor(MujocoPlant(), steps, repeats)
    print(f"== {duration:g} s flights (median of {repeats}), beside the bare physics floor: "
          f"{steps} control steps = {steps} mj_step calls of the plant's model in a plain loop: "
          f"{floor:.3f} s ({floor / steps * 1e6:.1f} us a step) ==")

    def through_allocator(**extra):
        return lambda plant: dict(allocator=Allocator(plant.model), **extra)

    cases = [
        ("AFTNC, paper reference", lambda p: make_controller("aftnc", p.params), {}),
        ("ANC, paper reference", lambda p: make_controller("anc", p.params), {}),
        ("PD (Python, examples/), figure-eight", lambda p: PD(p.params),
         {"reference": Figure8()}),
        ("ANC, figure-eight (built-in)", lambda p: make_controller("anc", p.params),
         {"reference": Figure8()}),
        ("ANC, figure-eight (user class)", lambda p: make_controller("anc", p.params),
         {"reference": _user_figure8()}),
        ("AFTNC, sensor noise 0.002, 0.005", lambda p: make_controller("aftnc", p.params),
         {"faults": FaultSchedule((SensorNoise(eta=0.002, xi=0.005),))}),
        ("ANC, sensor noise 0.002, 0.005", lambda p: make_controller("anc", p.params),
         {"faults": FaultSchedule((SensorNoise(eta=0.002, xi=0.005),))}),
    ]
    walls = {}
    for label, controller_of, extra in cases:
        wall, log, _ = _flight(MujocoPlant, controller_of, duration, repeats,
                               kw=through_allocator(**extra))
        walls[label] = wall
        sat = log.stats.get("saturated_steps", 0)
        rank = (f", P1's mean excited rank {np.mean(log.p1_rank):.1f}" if log.p1_rank.size
                else "")
        print(f"{label:40s} wall {wall:6.2f} s  {duration / wall:6.1f}x real time  "
              f"{wall / floor:5.2f}x the floor  ({sat} saturated steps{rank}, {log.status})")
    ratio = walls["ANC, figure-eight (user class)"] / walls["ANC, figure-eight (built-in)"]
    print(f"a user's figure-eight / the built-in: {ratio:.3f}x")
    for name in ("AFTNC", "ANC"):
        noisy = walls[f"{name}, sensor noise 0.002, 0.005"]
        plain = walls[f"{name}, paper reference"]
        print(f"{name} with sensor noise / without: {noisy / plain:.3f}x")
    params = vehicle_params(load_model())
    for name in ("aftnc", "anc"):
        wall, log, _ = _flight(lambda: PaperPlant(params),
                               lambda p, n=name: make_controller(n, params),
                               duration, repeats, kw={})
        print(f"{name.upper() + ', the paper plant':40s} wall {wall:6.2f} s  "
              f"{duration / wall:6.1f}x real time  ({log.t.size / wall / 1e3:.0f} k steps/s)")
    for name in ("aftnc", "anc"):
        one, _, _ = _flight(MujocoPlant, lambda p, n=name: make_controller(n, p.params), 2.0, 1,
                            kw=through_allocator(compiled=False))
        many, _, _ = _flight(MujocoPlant, lambda p, n=name: make_controller(n, p.params), 2.0, 1,
                             kw=through_allocator())
        print(f"{name.upper()}, 2 s, the loop one step per call (compiled=False) / many: "
              f"{one / many:.2f}x")


def bench_breakdown(duration: float, repeats: int = 3) -> None:
    """Where a MuJoCo flight's control step goes: each stage timed on its own over the same
    flight (medians of ``repeats``), beside the flight's wall time per step. The controller
    replays the flight's measured states and reference rows through its compiled update; the
    QP path is timed inside the flight (the Python allocator's calls); the physics is the
    plant's own step (forces, inertia, rotor thrusts, mj_step with contacts gated, state
    read-back) from hover, and the bare mj_step of its model with contact detection off; the
    rest (measurement, reference, layer-1 allocation, actuator commands, log rows, the loop
    and its callbacks) is what remains."""
    from numba import njit

    from tiltquad import frames
    from tiltquad.allocation import Allocator
    from tiltquad.allocation.qp import Qp
    from tiltquad.control.kernels import update
    from tiltquad.plants import MujocoPlant
    from tiltquad.plants.kernels import advance
    from tiltquad.references import sample_block

    # Compiled as the loop is, without reference counting (docs/flight-loop.md, "Speed").
    @njit(_nrt=False)
    def controller_steps(ck, seen, refs, wrench, signals):
        for k in range(seen.shape[0]):
            update(ck, k, seen[k], refs[k], wrench, signals)

    @njit(_nrt=False)
    def physics_steps(pk, n):
        for _ in range(n):
            advance(pk)

    print(f"== per control step, the {duration:g} s MuJoCo flights (median of {repeats}) ==")
    for name in ("aftnc", "anc"):
        rows = {k: [] for k in ("flight", "controller", "qp", "daqp", "physics", "mj_step")}
        qp_calls = solves = 0
        for _ in range(repeats):
            plant = MujocoPlant()
            allocator = Allocator(plant.model)
            spent = [0.0, 0]
            inner = allocator.allocate

            def timed(*args, _inner=inner, _spent=spent, **kw):
                t0 = time.perf_counter()
                try:
                    return _inner(*args, **kw)
                finally:
                    _spent[0] += time.perf_counter() - t0
                    _spent[1] += 1

            allocator.allocate = timed
            solver = [0.0, 0]  # DAQP's update and solve calls (Qp.solve, Qp.solve_all)
            originals = {m: getattr(Qp, m) for m in ("solve", "solve_all")}

            def solver_timed(method, _solver=solver):
                def call(*args, **kw):
                    t0 = time.perf_counter()
                    try:
                        return method(*args, **kw)
                    finally:
                        _solver[0] += time.perf_counter() - t0
                        _solver[1] += 1
                return call

            for m, method in originals.items():
                setattr(Qp, m, solver_timed(method))
            try:
                log = simulate(plant, make_controller(name, plant.params), duration,
                               allocator=allocator)
            finally:
                for m, method in originals.items():
                    setattr(Qp, m, method)
            n = log.t.size
            rows["flight"].append(log.wall_s / n)
            rows["qp"].append(spent[0] / n)
            rows["daqp"].append(solver[0] / n)
            qp_calls, solves = spent[1], solver[1]

            ctrl = make_controller(name, plant.params)
            ctrl.reset()
            omega = np.einsum("nij,nj->ni", np.array([frames.r1(e) for e in log.eta]),
                              log.eta_dot)
            seen = np.ascontiguousarray(np.hstack([log.xi, log.xi_dot, log.eta, log.eta_dot,
                                                   omega]))
            refs = sample_block(PAPER_REFERENCE, log.t)
            wrench = np.zeros(6)
            signals = np.zeros(sum(ctrl.signal_widths.values()))
            controller_steps(ctrl.kernel, seen[:5], refs[:5], wrench, signals)  # compile
            ctrl = make_controller(name, plant.params)
            ctrl.reset()
            t0 = time.perf_counter()
            controller_steps(ctrl.kernel, seen, refs, wrench, signals)
            rows["controller"].append((time.perf_counter() - t0) / n)

            hover = MujocoPlant()
            hover.step(hover.hover_command())
            physics_steps(hover.kernel, 5)
            t0 = time.perf_counter()
            physics_steps(hover.kernel, n)
            rows["physics"].append((time.perf_counter() - t0) / n)
        rows["mj_step"] = [physics_floor(MujocoPlant(), n, repeats, contacts=False) / n]
        us = {k: statistics.median(v) * 1e6 for k, v in rows.items()}
        rest = us["flight"] - us["controller"] - us["qp"] - us["physics"]
        print(f"{name.upper():6s} flight {us['flight']:6.1f} us = controller "
              f"{us['controller']:5.1f} + QP allocations {us['qp']:5.1f} ({qp_calls} calls, "
              f"{us['qp'] * n / max(qp_calls, 1):.0f} us each, of which DAQP "
              f"{us['daqp'] * n / max(qp_calls, 1):.0f} us in {solves} solves) + physics "
              f"{us['physics']:5.1f} "
              f"(bare mj_step, no contact detection, {us['mj_step']:.1f}) + the rest "
              f"{rest:5.1f}")
        if name == "aftnc":
            parts = _aftnc_parts(plant.params, seen, refs, repeats)
            print("       of the controller: " + ", ".join(
                f"{label} {value:.1f}" for label, value in parts.items()) + " us")


def _aftnc_parts(params, seen, refs, repeats):
    """us/step of AFTNC's hot parts over a flight's measured states (medians of
    ``repeats``): each subsystem's estimation scheme (update and adaptive step) and RBF
    regressor, replayed on its own from the inputs the controller saw. A first compiled
    pass runs the controller's steps as `tiltquad.control._fused.aftnc_rot_step` and
    `aftnc_tra_step` do, recording those inputs."""
    from collections import namedtuple

    from numba import njit

    from tiltquad import _kernels
    from tiltquad.control import _fused
    from tiltquad.rbf import rbf_bank

    lo_err, lo_est = _fused.OUT_ERR2, _fused.OUT_EST

    @njit
    def step(sc, ad, pre, s_f, y, s_bar, b0, est):
        _kernels.lowrank_update(sc, s_f, y)
        out = pre.core.out
        _kernels.lowrank_adapt(sc, s_bar, b0, out[lo_err:lo_err + 3], ad.gain, ad.c, ad.eps,
                               est)
        for i in range(3):
            out[lo_est + i] = est[i]
        _fused._scheme_norms(sc, out)

    @njit
    def record(ck, seen, refs, rec):
        rot, tra = ck.rot, ck.tra
        est = np.empty(3)
        for k in range(seen.shape[0]):
            eta, eta_dot, xi, xi_dot = seen[k, 6:9], seen[k, 9:12], seen[k, 0:3], seen[k, 3:6]
            p = rot.pre
            _fused.aftnc_rot_pre(p, eta, eta_dot, refs[k, 0, 0], refs[k, 0, 1], refs[k, 0, 2])
            rec.v_rot[k] = _fused._rotational_inputs(eta, eta_dot, p.core.out)
            rec.s_rot[k], rec.y_rot[k] = p.s1f, p.ftau_x
            rec.e_rot[k] = p.core.out[lo_err:lo_err + 3]
            b0 = rot.adapt.b0
            rec.sb_rot[k] = p.s1[b0:]
            step(rot.scheme, rot.adapt, p, p.s1f, p.ftau_x, p.s1[b0:], b0, est)
            _fused.aftnc_rot_post(p, eta)
            q = tra.pre
            _fused.aftnc_tra_pre(q, xi, xi_dot, eta, refs[k, 1, 0], refs[k, 1, 1], refs[k, 1, 2])
            for i in range(3):
                rec.v_tra[k, i] = abs(xi_dot[i]) * xi_dot[i]
                rec.v_tra[k, 3 + i] = q.core.out[_fused.OUT_ALPHA_DOT + i]
            rec.s_tra[k], rec.y_tra[k], rec.sb_tra[k] = q.fs_x, q.target, q.s2
            rec.e_tra[k] = q.core.out[lo_err:lo_err + 3]
            step(tra.scheme, tra.adapt, q, q.fs_x, q.target, q.s2, 0, est)
            _fused.aftnc_tra_post(q)

    @njit
    def schemes(sc, s_f, y, s_bar, e, b0, gain, c, eps):
        est = np.empty(3)
        for k in range(s_f.shape[0]):
            _kernels.lowrank_update(sc, s_f[k], y[k])
            _kernels.lowrank_adapt(sc, s_bar[k], b0, e[k], gain, c, eps, est)

    @njit
    def banks(net, v, out):
        for k in range(v.shape[0]):
            rbf_bank(v[k], net, out)

    ctrl = make_controller("aftnc", params)
    ctrl.reset()
    n, h1, h2 = seen.shape[0], ctrl.rotational.scheme.size, ctrl.translational.scheme.size
    b0 = ctrl.kernel.rot.adapt.b0
    shapes = dict(v_rot=14, s_rot=h1, y_rot=3, sb_rot=h1 - b0, e_rot=3, v_tra=6, s_tra=h2,
                  y_tra=3, sb_tra=h2, e_tra=3)
    rec = namedtuple("Recorded", list(shapes))(*(np.zeros((n, w)) for w in shapes.values()))
    record(ctrl.kernel, seen, refs, rec)
    times = {"rotational scheme": [], "rotational RBF bank": [], "translational scheme": [],
             "translational RBF": []}
    for _ in range(repeats):
        for label, s_f, y, s_bar, e, first in (
                ("rotational", rec.s_rot, rec.y_rot, rec.sb_rot, rec.e_rot, b0),
                ("translational", rec.s_tra, rec.y_tra, rec.sb_tra, rec.e_tra, 0)):
            for count in (2, n):  # compile, then time from a fresh scheme
                fresh = make_controller("aftnc", params)
                fresh.reset()
                ad = (fresh.kernel.rot if label == "rotational" else fresh.kernel.tra).adapt
                sc = getattr(fresh, label).scheme.kernel_state
                t0 = time.perf_counter()
                schemes(sc, s_f[:count], y[:count], s_bar[:count], e[:count], first, ad.gain,
                        ad.c, ad.eps)
            times[f"{label} scheme"].append((time.perf_counter() - t0) / n)
        for label, net, v in (("rotational RBF bank", ctrl.rotational.bank, rec.v_rot),
                              ("translational RBF", ctrl.translational.net, rec.v_tra)):
            out = np.empty(net.size)
            banks(net.kernel, v[:2], out)
            t0 = time.perf_counter()
            banks(net.kernel, v, out)
            times[label].append((time.perf_counter() - t0) / n)
    return {k: statistics.median(v) * 1e6 for k, v in times.items()}


def _user_figure8():
    """The figure-eight as a user writes it (numpy functions of t), as tests/test_loop.py."""
    import math

    from tiltquad.references import ReferenceSample, RefSample

    class UserFigure8:
        def __call__(self, t):
            t = np.asarray(t, dtype=float)
            w = 2.0 * math.pi / 10.0
            zero = np.zeros_like(t)
            pos = np.stack([np.sin(w * t), 0.5 * np.sin(2 * w * t), zero], axis=-1)
            vel = np.stack([w * np.cos(w * t), w * np.cos(2 * w * t), zero], axis=-1)
            acc = np.stack([-w * w * np.sin(w * t), -2 * w * w * np.sin(2 * w * t), zero],
                           axis=-1)
            level = np.zeros(t.shape + (3,))
            return ReferenceSample(RefSample(level, level, level), RefSample(pos, vel, acc))

    return UserFigure8()


def bench_integrator(duration: float) -> None:
    """The 20 s MuJoCo flights stepped with the model's RK4 and with MuJoCo's implicitfast at
    the same 1 ms step (``MujocoPlant(integrator=...)``): each flight's wall time (with its
    Rerun log) beside the physics floor of the same integrator, and how far the flight moves
    from the RK4 one."""
    import tempfile
    from pathlib import Path

    from tiltquad.allocation import Allocator
    from tiltquad.plants import MujocoPlant
    from tiltquad.rerun_log import write_rrd

    steps = int(round(duration / 1e-3))
    print(f"== MuJoCo integrator, {duration:g} s flights with their Rerun logs: RK4 (the "
          "model's) against implicitfast ==")
    floors = {name: physics_floor(MujocoPlant(integrator=name), steps)
              for name in ("rk4", "implicitfast")}
    for name, floor in floors.items():
        print(f"physics floor, {name:12s} {floor:6.3f} s ({floor / steps * 1e6:.1f} us a step)")
    with tempfile.TemporaryDirectory() as tmp:
        for controller in ("aftnc", "anc"):
            logs = {}
            for integrator in ("rk4", "implicitfast"):
                plant = MujocoPlant(integrator=integrator)
                start = time.perf_counter()
                log = simulate(plant, make_controller(controller, plant.params), duration,
                               allocator=Allocator(plant.model), plant_name="mujoco")
                write_rrd(log, Path(tmp) / f"{controller}.rrd", geometry=plant.geometry)
                wall = time.perf_counter() - start
                logs[integrator] = log
                line = (f"{controller:6s} {integrator:12s} wall {wall:5.2f} s "
                        f"({wall / floors[integrator]:4.2f}x its floor; flight {log.wall_s:.2f} "
                        f"s, {log.status})")
                if integrator != "rk4":
                    ref = logs["rk4"]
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


def bench_rerun(duration: float, repeats: int = 3) -> None:
    import tempfile
    from pathlib import Path

    from tiltquad.allocation import Allocator
    from tiltquad.plants import MujocoPlant
    from tiltquad.rerun_log import write_rrd

    plant = MujocoPlant()
    log = simulate(plant, make_controller("aftnc", plant.params), duration,
                   allocator=Allocator(plant.model), plant_name="mujoco")
    print(f"== Rerun log of the {log.duration_s:g} s MuJoCo flight, {log.t.size} steps, every "
          f"field (median of {repeats} writes) ==")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "flight.rrd"
        walls = []
        for _ in range(repeats):
            start = time.perf_counter()
            write_rrd(log, path, geometry=plant.geometry)
            walls.append(time.perf_counter() - start)
        size = path.stat().st_size
    wall = statistics.median(walls)
    print(f"write_rrd {wall:6.2f} s   {wall / log.t.size * 1e6:6.1f} us/step   "
          f"file {size / 1e6:.1f} MB")
def bench_video(duration: float, size: str = "640x480", fps: float = 30.0,
                frames: int = 40) -> None:
    """Video recording: the renderer per frame (median of ``frames`` renders of a tilted
    vehicle), the encoder per frame (frames of a real flight), and the flight's wall time and
    .rrd write time with and without a video."""
    import os
    import tempfile
    from pathlib import Path

    from tiltquad import video
    from tiltquad.allocation import Allocator
    from tiltquad.control import make_controller
    from tiltquad.plants import MujocoPlant
    from tiltquad.rerun_log import write_rrd
    from tiltquad.sim import simulate

    backend = video.check_backend()
    renderer_name = "?"
    plant = MujocoPlant()
    plant.set_state(xi=np.array([0.2, -0.1, 0.3]), eta=np.array([0.3, -0.2, 0.5]))
    data = plant.render_data()
    print(f"== video: {backend} backend, {duration:g} s MuJoCo flight, {size} at {fps:g} fps "
          f"(rendering: median of {frames} frames) ==")
    for wh in ("320x240", "640x480", "1280x720"):
        for quality in video.QUALITIES:
            if quality == "full" and wh == "1280x720":
                continue
            w, h = video.parse_size(wh)
            r = video.OffscreenRenderer(plant.render_model, w, h, "track", quality, backend)
            if renderer_name == "?":
                renderer_name = r.gl_renderer
            r.render(data)
            times = []
            for _ in range(frames):
                t0 = time.perf_counter()
                r.render(data)
                times.append(time.perf_counter() - t0)
            r.close()
            print(f"render {wh:9s} {quality:4s}  median {statistics.median(times) * 1e3:6.1f} ms"
                  f"   min {min(times) * 1e3:6.1f} ms   per frame")
    print(f"(OpenGL renderer: {renderer_name})")

    with tempfile.TemporaryDirectory() as tmp:
        # Frames of a real flight, kept as pixels here only to time the encoder alone.
        keep: list[np.ndarray] = []
        opts = video.video_options(Path(tmp) / "clip.mp4", fps=fps, size=size,
                                   model=plant.render_model, dt=plant.dt)
        with video.VideoRecorder(plant, opts, on_frame=lambda k, rgb: keep.append(rgb.copy())) \
                as rec:
            simulate(plant, make_controller("aftnc", plant.params), 3.0,
                     allocator=Allocator(plant.model), hook=rec, hook_every=rec.every)
        import av

        for preset in ("ultrafast", "veryfast", "medium"):
            path = Path(tmp) / f"{preset}.mp4"
            with av.open(str(path), mode="w") as out:
                stream = out.add_stream(video.ENCODER, rate=round(fps))
                stream.width, stream.height, stream.pix_fmt = *keep[0].shape[1::-1], "yuv420p"
                stream.codec_context.max_b_frames = 0
                stream.options = {"preset": preset, "crf": str(video.DEFAULT_CRF)}
                t0 = time.perf_counter()
                for i, rgb in enumerate(keep):
                    frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
                    frame.pts = i
                    for packet in stream.encode(frame):
                        out.mux(packet)
                for packet in stream.encode():
                    out.mux(packet)
                elapsed = time.perf_counter() - t0
            print(f"encode {size} x264 {preset:9s} {elapsed / len(keep) * 1e3:6.1f} ms per frame"
                  f"   {os.path.getsize(path) / len(keep) / 1e3:6.1f} kB per frame")

        # The flight without and with the recorder, and its .rrd.
        controller = make_controller("aftnc", plant.params)
        start = time.perf_counter()
        log = simulate(plant, controller, duration, allocator=Allocator(plant.model))
        plain = time.perf_counter() - start
        start = time.perf_counter()
        write_rrd(log, Path(tmp) / "plain.rrd", plant.geometry, model=plant.render_model)
        rrd_plain = time.perf_counter() - start
        opts = video.video_options(Path(tmp) / "flight.mp4", fps=fps, size=size,
                                   model=plant.render_model, dt=plant.dt)
        start = time.perf_counter()
        with video.VideoRecorder(plant, opts, keep_samples=True) as rec:
            log_v = simulate(plant, make_controller("aftnc", plant.params), duration,
                             allocator=Allocator(plant.model), hook=rec, hook_every=rec.every)
        recorded = time.perf_counter() - start
        start = time.perf_counter()
        write_rrd(log_v, Path(tmp) / "video.rrd", plant.geometry, model=plant.render_model,
                  video=rec.encoded)
        rrd_video = time.perf_counter() - start
        n = rec.frames
        print(f"flight {duration:g} s without video: {plain:6.2f} s wall (loop {log.wall_s:.2f} s)"
              f"   status {log.status}")
        print(f"flight {duration:g} s with video:    {recorded:6.2f} s wall (loop "
              f"{log_v.wall_s:.2f} s, {n} frames: render {rec.render_s / n * 1e3:.1f} ms + "
              f"encode {rec.encode_s / n * 1e3:.1f} ms per frame)   status {log_v.status}")
        mb = 1e6
        print(f"MP4 {os.path.getsize(opts.path) / mb:.2f} MB; .rrd without video "
              f"{os.path.getsize(Path(tmp) / 'plain.rrd') / mb:.2f} MB written in "
              f"{rrd_plain:.2f} s, with video {os.path.getsize(Path(tmp) / 'video.rrd') / mb:.2f}"
              f" MB in {rrd_video:.2f} s")
def bench_cli(repeats: int = 3, command: list[str] | None = None) -> None:
    """Wall time of `tiltquad` commands, each in a fresh process (median of ``repeats``);
    ``command``: how to start the command (default: the console script beside this Python)."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    if command is None:
        script = Path(sys.executable).with_name("tiltquad")
        command = [str(script)] if script.is_file() else [sys.executable, "-m", "tiltquad.cli"]

    def run(argv: list[str]) -> float:
        start = time.perf_counter()
        subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - start

    print(f"== the tiltquad command, each a fresh process (median of {repeats}) ==")
    help_s = [run(command + ["--help"]) for _ in range(repeats)]
    usage_s = [run(command + ["fly", "--duration", "-1"]) for _ in range(repeats)]
    print(f"tiltquad --help                  {statistics.median(help_s):6.2f} s")
    print(f"tiltquad fly --duration -1       {statistics.median(usage_s):6.2f} s   (usage "
          "error, exit 2)")
    with tempfile.TemporaryDirectory() as tmp:
        rrd, metrics = Path(tmp) / "f.rrd", Path(tmp) / "m.json"
        fly = command + ["fly", "--controller", "anc", "--duration", "20", "--rrd", str(rrd),
                         "--metrics", str(metrics)]
        run(fly)  # warm-up: numba's caches (compiles the kernels on a machine's first run)
        # numba's one-time start-up at the first compiled call of a process (it loads its
        # numpy support and checks for BLAS by importing scipy.linalg), through one cached
        # kernel of the package
        first_call = ("import mujoco, numba, rerun, numpy; from tiltquad import frames; "
                      "frames.euler_to_quat(numpy.zeros(3))")
        whole, flight, bare, init, rest, rest_init = [], [], [], [], [], []
        for _ in range(repeats):
            whole.append(run(fly))
            flight.append(json.loads(metrics.read_text())["wall_s"])
            bare.append(run([sys.executable, "-c", "import mujoco, numba, rerun"]))
            init.append(run([sys.executable, "-c", first_call]))
            rest.append(whole[-1] - flight[-1] - bare[-1])
            rest_init.append(whole[-1] - flight[-1] - init[-1])
    print(f"tiltquad fly --controller anc --duration 20 --rrd --metrics: whole process "
          f"{statistics.median(whole):5.2f} s, its wall_s {statistics.median(flight):5.2f} s, "
          f"bare import of mujoco, numba, rerun {statistics.median(bare):5.2f} s; the rest "
          f"(whole - wall_s - bare, per run) {statistics.median(rest):5.2f} s")
    print(f"  the same with numba's start-up at its first compiled call counted as the "
          f"library's ({statistics.median(init):5.2f} s for the imports and one cached "
          f"kernel): the rest {statistics.median(rest_init):5.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only",
                        default="flights,breakdown,estimator,integrator,allocation,rerun")
    parser.add_argument("--duration", type=float, default=20.0)
    args = parser.parse_args()
    parts = set(args.only.split(","))
    if "flights" in parts:
        bench_flights(args.duration)
    if "estimator" in parts:
        bench_estimator()
    if "breakdown" in parts:
        bench_breakdown(args.duration)
    if "integrator" in parts:
        bench_integrator(args.duration)
    if "allocation" in parts:
        bench_allocation()
    if "rerun" in parts:
        bench_rerun(args.duration)
    if "video" in parts:
        bench_video(args.duration)
    if "cli" in parts:
        bench_cli()
    if "campaign" in parts:
        from bench_campaign import bench_campaign  # scripts/ is on sys.path (this script's)

        bench_campaign()


if __name__ == "__main__":
    main()
