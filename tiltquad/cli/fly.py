"""``tiltquad fly``: one controller on one plant, its metrics printed and optionally written
(``--metrics``) with its Rerun log (``--rrd``); and the flight setup the other flying commands
(compare, demo) share. Imports numba and MuJoCo (the flight); Rerun only to write ``--rrd``."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..control import make_controller
from ..faults import FaultSchedule
from ..io import write_json
from ..metrics import flight_metrics
from ..sim import FlightLog, log_rows
from .common import (
    EXIT_COMPLETED,
    EXIT_STOPPED,
    FAULT_LIFT_FLOOR,
    PLANTS,
    TERMINATE_REQUESTED,
    Terminated,
    UsageError,
    build_gains,
    check_writable,
    flight_output,
    notable,
    report_stop,
    resume_collector,
    summary_table,
    write_rrd,
)


def _load_model(path: Path | None, *, scene: bool):
    from ..model import load_model

    try:
        return load_model(path, scene=scene and path is None)
    except (OSError, ValueError) as exc:  # FileNotFoundError, a file that does not compile
        raise UsageError(f"--model: {exc}") from None


def make_plant(name: str, *, model: Path | None = None, dt: float = 1e-3,
               lift_floor: float | None = None):
    """The plant called ``name`` ('mujoco' or 'paper') and its allocator (None for 'paper'),
    with a lift floor of ``lift_floor`` times the vehicle's weight (0 or None: none). Mass, inertia
    and every actuator number come from the compiled MuJoCo model (``model``: an MJCF file;
    default the package's). Raises UsageError for an unknown name, a missing or invalid
    model, a control period ``dt`` that is not a multiple of the physics step, or a lift
    floor on the paper plant."""
    if name not in PLANTS:
        raise UsageError(f"unknown plant {name!r}; choose one of {', '.join(PLANTS)}")
    mj_model = _load_model(model, scene=name == "mujoco")
    if name == "paper":
        if lift_floor is not None:
            raise UsageError("--lift-floor needs the MuJoCo plant (the paper plant has no "
                             "allocator)")
        from ..model import vehicle_params
        from ..plants import PaperPlant

        try:
            params = vehicle_params(mj_model)
            return PaperPlant(params, dt=dt), None
        except ValueError as exc:
            raise UsageError(f"--model: {exc}") from None
    from ..allocation import Allocator
    from ..mujoco_plant import MujocoPlant

    h = float(mj_model.opt.timestep)
    ratio = dt / h
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise UsageError(f"--dt {dt:g} s must be a positive integer multiple of the model's "
                         f"physics step {h:g} s")
    try:
        plant = MujocoPlant(model=mj_model, dt=dt, physics_only=True)
        weight = plant.params.mass * math.hypot(*plant.params.gravity)
        return plant, Allocator(plant.model, lift_floor=(lift_floor or 0.0) * weight or None)
    except ValueError as exc:  # e.g. a model without the tiltquad's rotors or free joint
        raise UsageError(f"--model: {exc}") from None


@dataclass
class FlightSetup:
    """Everything one flight needs, built and checked before it starts (`setup_flight`)."""

    plant_name: str
    controller_name: str
    plant: Any
    allocator: Any
    controller: Any
    faults: FaultSchedule
    seed: int
    duration: float
    log_window: float | None = None


def _faults(args: argparse.Namespace, plant: Any, allocator: Any) -> FaultSchedule:
    items = [("--fail-rotor", f) for f in args.fail_rotor]
    items += [("--stuck-servo", f) for f in args.stuck_servo]
    items += [("--gust", f) for f in args.gust]
    if args.sensor_noise is not None:
        items.append(("--sensor-noise", args.sensor_noise))
    for flag, fault in items:
        try:
            FaultSchedule.of(fault).check(plant, allocator, args.duration)
        except ValueError as exc:
            raise UsageError(f"{flag}: {exc}") from None
    return FaultSchedule(tuple(f for _, f in items))


def setup_flight(args: argparse.Namespace, controller: str) -> FlightSetup:
    """Build the plant, allocator, controller and faults of one flight from the command line,
    checking every value (UsageError, one line) before anything runs."""
    rot, tra = build_gains(args.gain)
    floor = getattr(args, "lift_floor", None)
    if floor is None and getattr(args, "fail_rotor", None) and args.plant == "mujoco":
        floor = FAULT_LIFT_FLOOR  # the default with a rotor failure; none otherwise
    plant, allocator = make_plant(args.plant, model=args.model, dt=args.dt, lift_floor=floor)
    try:  # too short for one step, or a log too big for this machine
        log_rows(args.duration, plant.dt, getattr(args, "log_window", None))
    except ValueError as exc:
        raise UsageError(f"--duration: {exc}") from None
    try:
        ctrl = make_controller(controller, plant.params, dt=plant.dt, seed=args.seed,
                               rotational_gains=rot, translational_gains=tra)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return FlightSetup(args.plant, controller, plant, allocator, ctrl,
                       _faults(args, plant, allocator), args.seed, args.duration,
                       getattr(args, "log_window", None))


def default_setup(plant_name: str, controller: str, duration: float, seed: int) -> FlightSetup:
    """The setup of a flight with every option at its default."""
    from . import build_parser

    args = build_parser().parse_args(["fly", "--plant", plant_name, "--controller", controller,
                                      "--duration", repr(duration), "--seed", str(seed)])
    return setup_flight(args, controller)


def fly(setup: FlightSetup) -> FlightLog:
    """Fly one `FlightSetup`, with a progress bar on a terminal."""
    # `tiltquad.cli.simulate`, looked up when the flight starts, so it can be wrapped there.
    from . import simulate

    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=int(round(setup.duration / setup.plant.dt)), unit="step", leave=False,
                   desc=f"{setup.controller_name} on {setup.plant_name}")
    last = [0]

    def progress(k: int) -> None:
        if TERMINATE_REQUESTED[0]:
            raise Terminated()
        if bar is not None:
            bar.update(k - last[0])
            last[0] = k

    resume_collector()  # the steps may make garbage: collect it again
    try:
        return simulate(setup.plant, setup.controller, setup.duration,
                        allocator=setup.allocator, seed=setup.seed,
                        plant_name=setup.plant_name, progress=progress, faults=setup.faults,
                        log_window=setup.log_window)
    finally:
        if bar is not None:
            bar.close()


def cmd_fly(args: argparse.Namespace) -> int:
    """Run ``tiltquad fly``; returns the exit code."""
    for path, what in ((args.metrics, "--metrics"), (args.rrd, "--rrd")):
        if path is not None:
            check_writable(path, what)
    if args.metrics is not None and args.rrd is not None and (
        args.metrics.resolve() == args.rrd.resolve()
    ):
        raise UsageError(f"--metrics and --rrd name the same file {str(args.rrd)!r}")
    setup = setup_flight(args, args.controller)
    log = fly(setup)
    m = flight_metrics(log)
    m["events"] = [list(e) for e in log.events]
    print(summary_table({args.controller: {k: v for k, v in m.items() if k != "events"}}))
    for t, level, text in filter(notable, log.events):
        print(f"  [{t:7.3f} s] {level:5s} {text}")
    report_stop(log)
    for path, write, what in (
        (args.rrd, lambda p: write_rrd(log, setup.plant, p), "flight log"),
        (args.metrics, lambda p: write_json(p, m), "metrics"),
    ):
        if path is None:
            continue
        target = flight_output(path, log.status)
        write(target)
        kept = f" ({path} kept as it was)" if target != path else ""
        replay = f" (replay: rerun {target})" if what == "flight log" else ""
        print(f"{what} written to {target}{kept}{replay}")
    return EXIT_COMPLETED if log.status == "completed" else EXIT_STOPPED
