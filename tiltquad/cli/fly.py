"""``tiltquad fly``: one controller on one plant, its metrics printed and optionally written
(``--metrics``) with its Rerun log (``--rrd``); and the flight setup the other flying commands
(compare, demo) share. Imports numba and MuJoCo (the flight); Rerun only to write ``--rrd``."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..faults import FaultSchedule
from ..io import write_json
from ..sim import FlightLog
from .common import (
    EXIT_COMPLETED,
    EXIT_STOPPED,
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
)

#: The `tiltquad fly` option of each `tiltquad.config.RunConfig` field (named in messages).
OPTIONS = {
    "plant": "--plant", "variant": "--variant", "integrator": "--integrator",
    "model": "--model",
    "controller": "--controller", "reference": "--reference", "duration": "--duration",
    "dt": "--dt", "seed": "--seed", "xi0": "--xi0", "eta0": "--eta0",
    "inertia_scale": "--uncertainty-scale", "rot_damping_scale": "--uncertainty-scale",
    "trans_damping_scale": "--uncertainty-scale", "sensor_noise": "--sensor-noise",
    "gusts": "--gust", "gains": "--gain", "lift_floor": "--lift-floor",
    "log_window": "--log-window", "windows": "--config",
}


def option(key: str, item: str | None = None) -> str:
    """The option of field ``key`` (`OPTIONS`; a fault ``"KIND SPEC"``: ``--KIND``), the
    ``label`` of `tiltquad.config.build` for the command line."""
    if key == "faults" and item:
        return "--" + item.split()[0]
    base = key.split("[")[0].split(".")[0]
    return OPTIONS.get(base, "--" + base.replace("_", "-"))


def _usage(exc: ValueError) -> UsageError:
    """A `tiltquad.config.ConfigError` (``KEY: DETAIL``) as ``--OPTION DETAIL``; any other
    ValueError as it is."""
    from ..config import ConfigError

    if isinstance(exc, ConfigError):
        return UsageError(f"{option(exc.key)} {exc.detail}")
    return UsageError(str(exc))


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
    the paper plant (`tiltquad.config.make_plant`)."""
    from ..config import RunConfig
    from ..config import make_plant as make

    if name not in PLANTS:
        raise UsageError(f"unknown plant {name!r}; choose one of {', '.join(PLANTS)}")
    try:
        config = RunConfig(plant=name, model=None if model is None else str(model), dt=dt,
                           variant=variant, integrator=integrator, lift_floor=lift_floor)
        return make(config, lift_floor, option)
    except ValueError as exc:
        raise _usage(exc) from None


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
    config: Any = None  # the tiltquad.config.RunConfig it was built from
    governor: Any = None  # tiltquad.resilience.GovernorSettings or None
    detector: Any = None  # tiltquad.resilience.DetectorSettings or None


def _path(value: Any) -> str | None:
    """A path option as an absolute path (a run replays from any folder)."""
    return None if value is None else os.path.abspath(value)


def _switch(value: str | None) -> bool | None:
    """``on`` / ``off`` / not given -> True / False / None."""
    return None if value is None else value == "on"


def config_from_args(args: argparse.Namespace, controller: str):
    """The `tiltquad.config.RunConfig` of a flight from the command line (the flight options
    map onto its fields); UsageError (one line) for a bad value."""
    from ..config import FAULT_KINDS, RunConfig

    build_gains(args.gain)  # the gains' ranges, reported as --gain
    reference = getattr(args, "reference", "paper")
    faults = [f"{kind} {text}" for kind in FAULT_KINDS
              for text in getattr(args, kind.replace("-", "_"), None) or ()]
    scales = getattr(args, "uncertainty_scale", None) or (1.0, 1.0, 1.0)
    try:
        return RunConfig(
            plant=args.plant, variant=getattr(args, "variant", None),
            integrator=getattr(args, "integrator", None), model=_path(args.model),
            controller=controller,
            reference=_path(reference) if reference.lower().endswith(".csv") else reference,
            duration=args.duration, dt=args.dt, seed=args.seed,
            xi0=getattr(args, "xi0", None) or (0.0, 0.0, 0.0),
            eta0=getattr(args, "eta0", None) or (0.0, 0.0, 0.0),
            inertia_scale=scales[0], rot_damping_scale=scales[1],
            trans_damping_scale=scales[2], sensor_noise=args.sensor_noise,
            gusts=tuple(args.gust), faults=tuple(faults),
            gains={f"{g}.{n}": v for g, n, v in args.gain or ()},
            lift_floor=getattr(args, "lift_floor", None),
            governor=_switch(getattr(args, "governor", None)),
            detector=_switch(getattr(args, "detector", None)),
            log_window=getattr(args, "log_window", None))
    except ValueError as exc:
        raise _usage(exc) from None


def setup_from_config(config: Any, label: Any = option) -> FlightSetup:
    """Build the flight of a `tiltquad.config.RunConfig` (`tiltquad.config.build`),
    checking every value (UsageError, one line, the field named by ``label``) before anything
    runs."""
    from ..config import build

    try:
        flight = build(config, label)
    except ValueError as exc:
        raise _usage(exc) from None
    return FlightSetup(config.plant, config.controller, flight.plant, flight.allocator,
                       flight.controller, flight.faults, config.seed, config.duration,
                       config.log_window, flight.reference, config.reference, config,
                       flight.governor, flight.detector)


def setup_flight(args: argparse.Namespace, controller: str) -> FlightSetup:
    """Build the plant, allocator, controller and faults of one flight from the command line,
    checking every value (UsageError, one line) before anything runs."""
    return setup_from_config(config_from_args(args, controller))


def load_config(path: Path):
    """The `tiltquad.config.RunConfig` of ``tiltquad fly --config FILE``: a config document,
    or a ``--metrics`` file (its ``config``). UsageError naming the file and the key."""
    import json

    from ..config import RunConfig

    try:
        text = path.read_text()
    except OSError as exc:
        raise UsageError(f"--config: cannot read {str(path)!r}: {exc.strerror or exc}") from None
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise UsageError(f"--config {str(path)!r}: not a JSON document: {exc}") from None
    if isinstance(data, dict) and isinstance(data.get("config"), dict) and "status" in data:
        data = data["config"]  # the metrics of a flight
    try:
        return RunConfig.from_dict(data)
    except ValueError as exc:
        raise UsageError(f"--config {str(path)!r}: {exc}") from None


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
                        log_window=setup.log_window, hook=hook, hook_every=hook_every,
                        governor=setup.governor, detector=setup.detector)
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


def _write_rrd(log: FlightLog, setup: FlightSetup, path: Path, video: Any = None) -> None:
    """Write ``log`` to the Rerun file ``path`` with the plant's rotor geometry and model, a
    recorded ``video`` (or None) and the run's config (recording property ``flight``);
    imports Rerun."""
    from ..rerun_log import write_rrd

    plant = setup.plant
    write_rrd(log, path, getattr(plant, "geometry", None),
              model=getattr(plant, "render_model", None), video=video,
              config=None if setup.config is None else setup.config.to_json(indent=None))


def cmd_fly(args: argparse.Namespace) -> int:
    """Run ``tiltquad fly``; returns the exit code. With ``--config RUN.json`` the flight is
    that run's (`tiltquad.config.RunConfig`); the command line then gives only outputs
    (`tiltquad.cli.main` refuses flight options beside it)."""
    from ..config import run_metrics

    paths = [(args.metrics, "--metrics"), (args.rrd, "--rrd"), (args.video, "--video")]
    for path, what in paths:
        if path is not None:
            check_writable(path, what)
    given = [(p.resolve(), what) for p, what in paths if p is not None]
    for i, (a, what_a) in enumerate(given):
        for b, what_b in given[i + 1:]:
            if a == b:
                raise UsageError(f"{what_a} and {what_b} name the same file {str(a)!r}")
    if args.config is not None:
        setup = setup_from_config(load_config(args.config))
    else:
        setup = setup_flight(args, args.controller)
    recorder = _video_recorder(args, setup)
    if recorder is None:
        log = fly(setup)
    else:
        with recorder:
            log = fly(setup, hook=recorder, hook_every=recorder.every)
        print(f"video written to {recorder.options.path} ({recorder.frames} frames)")
    m = run_metrics(log, setup.config)
    print(summary_table({setup.controller_name: m}))
    m["events"] = [list(e) for e in log.events]
    m["config"] = setup.config.to_dict()
    for t, level, text in filter(notable, log.events):
        print(f"  [{t:7.3f} s] {level:5s} {text}")
    report_stop(log)
    for path, write, what in (
        (args.rrd, lambda p: _write_rrd(log, setup, p,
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
