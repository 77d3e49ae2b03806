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


def _load_model(path: Path | None, *, scene: bool, variant: str | None = None):
    from ..model import load_model

    try:
        return load_model(path, scene=scene and path is None, variant=variant)
    except (OSError, ValueError) as exc:  # FileNotFoundError, a file that does not compile
        raise UsageError(f"--model: {exc}") from None


def make_plant(name: str, *, model: Path | None = None, dt: float = 1e-3,
               lift_floor: float | None = None, variant: str | None = None,
               integrator: str | None = None):
    """The plant called ``name`` ('mujoco' or 'paper') and its allocator (None for 'paper'),
    with a lift floor of ``lift_floor`` times the vehicle's weight (0 or None: none). Mass, inertia
    and every actuator number come from the compiled MuJoCo model (``model``: an MJCF file;
    default the package's) of ``variant`` (`tiltquad.model.VARIANTS`; None: the realistic
    vehicle), stepped with ``integrator`` (`tiltquad.model.INTEGRATORS`; None: the model's).
    Raises UsageError for an unknown name, a missing or invalid model, a control period ``dt``
    that is not a multiple of the physics step, or a lift floor, a variant or an integrator on
    the paper plant."""
    if name not in PLANTS:
        raise UsageError(f"unknown plant {name!r}; choose one of {', '.join(PLANTS)}")
    if name == "paper" and variant is not None:
        raise UsageError("--variant needs the MuJoCo plant (the paper plant is the rigid-body "
                         "model of eq. 3)")
    if name == "paper" and integrator is not None:
        raise UsageError("--integrator needs the MuJoCo plant (the paper plant integrates eq. 3 "
                         "with its own RK4 step)")
    mj_model = _load_model(model, scene=name == "mujoco", variant=variant)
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
    from ..plants import MujocoPlant

    h = float(mj_model.opt.timestep)
    ratio = dt / h
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise UsageError(f"--dt {dt:g} s must be a positive integer multiple of the model's "
                         f"physics step {h:g} s")
    try:
        plant = MujocoPlant(model=mj_model, dt=dt, physics_only=True, integrator=integrator)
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
    reference: Any = None
    reference_name: str = "paper"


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
    plant, allocator = make_plant(args.plant, model=args.model, dt=args.dt, lift_floor=floor,
                                  variant=getattr(args, "variant", None),
                                  integrator=getattr(args, "integrator", None))
    reference = make_reference(getattr(args, "reference", "paper"))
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
                       getattr(args, "log_window", None), reference,
                       getattr(args, "reference", "paper"))


def make_reference(name: str):
    """The reference ``--reference`` names: a library reference or a CSV file (read and
    checked now: a bad file is a UsageError naming the line)."""
    from ..references import reference_from_name

    try:
        return reference_from_name(name)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--reference: {exc}") from None


def default_setup(plant_name: str, controller: str, duration: float, seed: int) -> FlightSetup:
    """The setup of a flight with every option at its default."""
    from . import build_parser

    args = build_parser().parse_args(["fly", "--plant", plant_name, "--controller", controller,
                                      "--duration", repr(duration), "--seed", str(seed)])
    return setup_flight(args, controller)


def fly(setup: FlightSetup, hook: Any = None, hook_every: int = 1) -> FlightLog:
    """Fly one `FlightSetup`, with a progress bar on a terminal (and a ``simulate`` hook, e.g.
    a video recorder)."""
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
                        reference=setup.reference if setup.reference is not None
                        else make_reference("paper"),
                        allocator=setup.allocator, seed=setup.seed,
                        plant_name=setup.plant_name, progress=progress, faults=setup.faults,
                        log_window=setup.log_window, hook=hook, hook_every=hook_every)
    finally:
        if bar is not None:
            bar.close()


def _video_recorder(args: argparse.Namespace, setup: FlightSetup):
    """The `tiltquad.video.VideoRecorder` of ``--video`` (None without), its options and the
    rendering backend checked before the flight (UsageError, one line)."""
    if args.video is None:
        for flag in ("fps", "size", "camera"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag} needs --video F.mp4 (it sets the video's {flag})")
        return None
    if setup.plant_name != "mujoco":
        raise UsageError("--video needs the MuJoCo plant (the paper plant has no model to "
                         "render)")
    from .. import video

    try:
        width, height = video.parse_size(args.size or video.DEFAULT_SIZE)
        options = video.video_options(args.video, fps=args.fps or video.DEFAULT_FPS,
                                      size=(width, height),
                                      camera=args.camera or video.DEFAULT_CAMERA,
                                      model=setup.plant.render_model,
                                      dt=setup.plant.dt)
        video.check_backend()
    except (ValueError, video.BackendError) as exc:
        raise UsageError(str(exc)) from None
    return video.VideoRecorder(setup.plant, options, keep_samples=args.rrd is not None)


def cmd_fly(args: argparse.Namespace) -> int:
    """Run ``tiltquad fly``; returns the exit code."""
    paths = [(args.metrics, "--metrics"), (args.rrd, "--rrd"), (args.video, "--video")]
    for path, what in paths:
        if path is not None:
            check_writable(path, what)
    given = [(p.resolve(), what) for p, what in paths if p is not None]
    for i, (a, what_a) in enumerate(given):
        for b, what_b in given[i + 1:]:
            if a == b:
                raise UsageError(f"{what_a} and {what_b} name the same file {str(a)!r}")
    setup = setup_flight(args, args.controller)
    recorder = _video_recorder(args, setup)
    if recorder is None:
        log = fly(setup)
    else:
        with recorder:
            log = fly(setup, hook=recorder, hook_every=recorder.every)
        print(f"video written to {recorder.options.path} ({recorder.frames} frames)")
    m = flight_metrics(log)
    m["events"] = [list(e) for e in log.events]
    print(summary_table({args.controller: {k: v for k, v in m.items() if k != "events"}}))
    for t, level, text in filter(notable, log.events):
        print(f"  [{t:7.3f} s] {level:5s} {text}")
    report_stop(log)
    for path, write, what in (
        (args.rrd, lambda p: write_rrd(log, setup.plant, p,
                                       recorder.encoded if recorder is not None else None),
         "flight log"),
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
