"""The `tiltquad` command. Bad arguments give a one-line error naming the value and its allowed
range, and exit code 2, before any work starts; outputs are written atomically.

    tiltquad fly [--plant mujoco|paper] [--controller aftnc|anc] [FLIGHT OPTIONS]
                 [--rrd F.rrd] [--metrics F.json]
    tiltquad compare [--plant mujoco|paper] [FLIGHT OPTIONS] [--out DIR]
    tiltquad allocate --force FX FY FZ --torque TX TY TZ [--json]
    tiltquad allocate --check-trajectory paper
    tiltquad inspect F.rrd
    tiltquad demo [--out DIR]

FLIGHT OPTIONS: [--duration S] [--dt S] [--seed N] [--model F.xml] [--gain KEY=VALUE ...]
[--fail-rotor I@T ...] [--lift-floor K] [--stuck-servo NAME@T ...]
[--sensor-noise SA,SP[,SAD,SPD]] [--gust FX,FY,FZ@T0-T1 ...] [--log-window S]

Exit codes: 0 the flight(s) completed; 1 a flight stopped early (diverged, singularity, floor:
the message says when and why; its outputs are still written, but never over an existing
file, see `flight_output`); 2 a usage error; 3 the run failed with an unexpected error (files
being written are left as they were); 130 interrupted (Ctrl-C), 143 terminated (SIGTERM);
141 the reader of the standard error went away. When the reader of the standard output goes
away (``tiltquad fly | head -1``), the rest of the output is dropped and the run still writes
its files and exits with its own code.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from numba.core import event as numba_event

from .control import CONTROLLERS, make_controller
from .control.gains import RotationalGains, TranslationalGains
from .faults import (
    FaultSchedule,
    parse_gust,
    parse_rotor_failure,
    parse_sensor_noise,
    parse_stuck_joint,
)
from .io import check_folder as _check_folder
from .io import check_writable as _check_writable
from .io import write_json
from .metrics import flight_metrics
from .sim import FlightLog, log_rows, simulate

PLANTS = ("mujoco", "paper")
EXIT_COMPLETED, EXIT_STOPPED, EXIT_USAGE, EXIT_FAILED = 0, 1, 2, 3
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a program killed by it
#: Gain groups of ``--gain GROUP.NAME=VALUE``: the rotational (Table 1) and translational
#: (Table 2) gains of both controllers.
GAIN_GROUPS = {"rot": RotationalGains, "tra": TranslationalGains}
GAIN_NAMES = tuple(f.name for f in dataclasses.fields(RotationalGains))


class UsageError(ValueError):
    """A bad command-line value; printed as one line, exit code 2."""


def check_writable(path: Path, what: str) -> Path:
    """`tiltquad.io.check_writable`, reported as a usage error."""
    try:
        return _check_writable(path, what)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def check_folder(path: Path, what: str) -> Path:
    """`tiltquad.io.check_folder`, reported as a usage error."""
    try:
        return _check_folder(path, what)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise UsageError(message)


# --------------------------------------------------------------------------------------------
# Argument types (argparse prefixes their messages with "argument --name:")


def _checked(convert: Any, ok: Any, not_a_number: str, out_of_range: str):
    """An argparse type: ``convert(text)`` if it converts and passes ``ok``, else an
    ArgumentTypeError from the template ({text} is the text, quoted when it does not
    convert)."""
    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(not_a_number.format(text=repr(text))) from None
        if not ok(value):
            raise argparse.ArgumentTypeError(out_of_range.format(text=text))
        return value

    return parse


def _seconds(flag: str):
    return _checked(float, lambda v: math.isfinite(v) and v > 0,
                    f"{flag} must be a number of seconds, got {{text}}",
                    f"{flag} must be > 0 s, got {{text}}")


_duration = _seconds("--duration")

#: Default ``--lift-floor`` (multiples of the weight m g) of a flight with a rotor failure:
#: (g + 1 m/s^2) / g, the paper reference's largest vertical acceleration (docs/reliability.md).
FAULT_LIFT_FLOOR = 1.1

_lift_floor = _checked(float, lambda v: math.isfinite(v) and v >= 0,
                       "--lift-floor must be a number (multiples of the weight m g), got {text}",
                       "--lift-floor must be >= 0 (0: off), got {text}")
_seed = _checked(int, lambda v: v >= 0, "--seed must be a non-negative integer, got {text}",
                 "--seed must be a non-negative integer, got {text}")
_finite = _checked(float, math.isfinite, "expected a number, got {text}",
                   "expected a finite number, got {text}")


def _syntax(parse):
    def wrapped(text: str):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    wrapped.__name__ = parse.__name__
    return wrapped


def _gain_item(text: str) -> tuple[str, str, Any]:
    """``GROUP.NAME=VALUE`` -> (group, name, value): K gains take 1 or 3 numbers (1 is used
    on all three axes), nodes an integer, the others one number. The ranges are checked by
    the gain dataclasses (`build_gains`)."""
    key, sep, raw = text.partition("=")
    group, dot, name = key.strip().partition(".")
    names = f"k1..k6, {', '.join(GAIN_NAMES[6:])}"
    if not sep or not dot or group not in GAIN_GROUPS or name not in GAIN_NAMES:
        raise argparse.ArgumentTypeError(
            f"expected GROUP.NAME=VALUE with GROUP rot or tra and NAME one of {names}, "
            f"got {text!r}")
    parts = [p.strip() for p in raw.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: expected numbers, got {raw!r}") from None
    if name.startswith("k"):
        if len(values) not in (1, 3):
            raise argparse.ArgumentTypeError(f"{key}: expected 1 or 3 numbers (the diagonal "
                                             f"of K), got {len(values)}")
        return group, name, tuple(values * 3 if len(values) == 1 else values)
    if len(values) != 1:
        raise argparse.ArgumentTypeError(f"{key}: expected one number, got {raw!r}")
    value: Any = values[0]
    if name == "nodes" and math.isfinite(value) and value == int(value):
        value = int(value)
    return group, name, value


def build_gains(items: list[tuple[str, str, Any]] | None
                ) -> tuple[RotationalGains | None, TranslationalGains | None]:
    """The gains with the ``--gain`` overrides applied (None: the paper's, unchanged).

    Raises:
        UsageError: a value out of its range: K gains positive, 0 < beta < 1, c, gamma, ell,
            delta positive, nodes an integer >= 2 (the message names the field and the range).
    """
    out: dict[str, Any] = {}
    for group, cls in GAIN_GROUPS.items():
        overrides = {name: value for g, name, value in items or () if g == group}
        if not overrides:
            out[group] = None
            continue
        try:
            out[group] = cls(**overrides)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"--gain: {exc}") from None
    return out["rot"], out["tra"]


def _add_flight_options(p: argparse.ArgumentParser, *, controller: bool) -> None:
    p.add_argument("--plant", default="mujoco", choices=PLANTS)
    if controller:
        p.add_argument("--controller", default="aftnc", choices=CONTROLLERS)
    p.add_argument("--duration", type=_duration, default=20.0, metavar="S",
                   help="simulated time, s (default 20)")
    p.add_argument("--dt", type=_seconds("--dt"), default=1e-3, metavar="S",
                   help="control period, s; on the MuJoCo plant a multiple of the model's "
                        "physics step (default 0.001)")
    p.add_argument("--seed", type=_seed, default=0, metavar="N",
                   help="seeds the RBF centres and the sensor noise")
    p.add_argument("--model", type=Path, metavar="F.xml",
                   help="MJCF file of the vehicle (default: models/scene.xml for the MuJoCo "
                        "plant, models/tiltquad.xml for the paper plant's numbers)")
    p.add_argument("--gain", type=_gain_item, action="append", metavar="GROUP.NAME=VALUE",
                   help="override one gain of Table 1 (rot) or 2 (tra), e.g. rot.k1=0.6,0.6,0.6 "
                        "or tra.beta=0.97 or rot.nodes=256; repeatable")
    p.add_argument("--fail-rotor", type=_syntax(parse_rotor_failure), action="append",
                   metavar="I@T", default=[],
                   help="rotor I (1..4) produces no thrust from T s on; repeatable")
    p.add_argument("--lift-floor", type=_lift_floor, metavar="K",
                   help="MuJoCo plant: when a demand is out of reach, the allocator keeps at "
                        "least K m g of lift along the world's up axis before the torque (0: "
                        f"off; default {FAULT_LIFT_FLOOR:g} with --fail-rotor, else off)")
    p.add_argument("--stuck-servo", type=_syntax(parse_stuck_joint), action="append",
                   metavar="NAME@T", default=[],
                   help="hinge NAME (servo1..4, push1..4) holds its angle from T s on; "
                        "repeatable")
    p.add_argument("--sensor-noise", type=_syntax(parse_sensor_noise),
                   metavar="SA,SP[,SAD,SPD]",
                   help="Gaussian noise on the state the controller sees: sigma of eta (rad), "
                        "xi (m) and optionally eta_dot (rad/s), xi_dot (m/s) (default: SA, SP)")
    p.add_argument("--gust", type=_syntax(parse_gust), action="append", default=[],
                   metavar="FX,FY,FZ@T0-T1",
                   help="extra world-frame force (N) at the centre of mass from T0 to T1 s; "
                        "repeatable")
    p.add_argument("--log-window", type=_seconds("--log-window"), metavar="S",
                   help="keep only the last S seconds of the log (bounded memory for long "
                        "flights; metrics windows outside it are empty)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the `tiltquad` command."""
    parser = _Parser(prog="tiltquad", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fly = sub.add_parser("fly", help="fly one controller and print its metrics")
    _add_flight_options(fly, controller=True)
    fly.add_argument("--rrd", type=Path, metavar="F.rrd",
                     help="write the flight log to this Rerun file")
    fly.add_argument("--metrics", type=Path, metavar="F.json",
                     help="write the metrics object to this JSON file")

    cmp_ = sub.add_parser("compare", help="AFTNC against ANC on the same plant and seed")
    _add_flight_options(cmp_, controller=False)
    cmp_.add_argument("--out", type=Path, default=Path("out/compare"),
                      help="folder for metrics.json and the figures (created)")

    alloc = sub.add_parser("allocate", help="body wrench -> tilt angles and rotor speeds")
    alloc.add_argument("--force", type=_finite, nargs=3, metavar=("FX", "FY", "FZ"),
                       help="body force about the centre of mass, N")
    alloc.add_argument("--torque", type=_finite, nargs=3, metavar=("TX", "TY", "TZ"),
                       help="body torque, N m (default 0 0 0)")
    alloc.add_argument("--json", action="store_true", help="print the answer as JSON")
    alloc.add_argument("--check-trajectory", choices=("paper",),
                       help="check the wrench the paper's 6-DOF reference needs, instant by "
                            "instant")

    insp = sub.add_parser("inspect", help="headless summary of a logged flight (.rrd)")
    insp.add_argument("rrd", type=Path)

    demo = sub.add_parser("demo", help="the main job (make demo)")
    demo.add_argument("--out", type=Path, default=Path("out"))
    demo.add_argument("--duration", type=_duration, default=20.0)
    return parser


# --------------------------------------------------------------------------------------------
# Flights


def _load_model(path: Path | None, *, scene: bool):
    from .model import load_model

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
        from .model import vehicle_params
        from .plants import PaperPlant

        try:
            params = vehicle_params(mj_model)
            return PaperPlant(params, dt=dt), None
        except ValueError as exc:
            raise UsageError(f"--model: {exc}") from None
    from .allocation import Allocator
    from .mujoco_plant import MujocoPlant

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
    args = build_parser().parse_args(["fly", "--plant", plant_name, "--controller", controller,
                                      "--duration", repr(duration), "--seed", str(seed)])
    return setup_flight(args, controller)


def fly(setup: FlightSetup) -> FlightLog:
    """Fly one `FlightSetup`, with a progress bar on a terminal."""
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=int(round(setup.duration / setup.plant.dt)), unit="step", leave=False,
                   desc=f"{setup.controller_name} on {setup.plant_name}")
    last = [0]

    def progress(k: int) -> None:
        if _TERMINATE_REQUESTED[0]:
            raise _Terminated()
        if bar is not None:
            bar.update(k - last[0])
            last[0] = k

    try:
        return simulate(setup.plant, setup.controller, setup.duration,
                        allocator=setup.allocator, seed=setup.seed,
                        plant_name=setup.plant_name, progress=progress, faults=setup.faults,
                        log_window=setup.log_window)
    finally:
        if bar is not None:
            bar.close()


def flight_output(path: Path, status: str) -> Path:
    """Where an output of a flight that ended with ``status`` is written: ``path``, unless the
    flight did not complete and a file is already there; then beside it, ``NAME.STATUS.EXT``
    (e.g. ``flight.diverged.rrd``), so a failed run never replaces an existing result."""
    if status == "completed" or not path.exists():
        return path
    return path.with_name(f"{path.stem}.{status}{path.suffix}")


def _write_rrd(log: FlightLog, plant: Any, path: Path) -> None:
    from .rerun_log import write_rrd

    write_rrd(log, path, geometry=getattr(plant, "geometry", None))


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, list):
        return " ".join(_fmt(x) for x in v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def summary_table(metrics: dict[str, dict[str, Any]]) -> str:
    """Metrics of one or more flights side by side, one row per key."""
    names = list(metrics)
    keys = [k for k in next(iter(metrics.values())) if k not in ("message",)]
    rows = [[k] + [_fmt(metrics[n].get(k)) for n in names] for k in keys]
    header = ["metric"] + [n.upper() for n in names]
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths))  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths])] + [line(r) for r in rows])


def _report_stop(log: FlightLog) -> None:
    if log.status != "completed":
        print(f"tiltquad: flight {log.status} at t = {log.duration_s:.3f} s: {log.message}",
              file=sys.stderr)


def _notable(event: tuple[float, str, str]) -> bool:
    """Events worth a line on the terminal: faults, errors, the saturation summary, the exit
    (the saturation changes themselves are in the log)."""
    t, level, text = event
    return (level == "ERROR" or text.startswith(("fault", "exit", "gust"))
            or text.startswith("allocation saturated in"))


def cmd_fly(args: argparse.Namespace) -> int:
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
    for t, level, text in filter(_notable, log.events):
        print(f"  [{t:7.3f} s] {level:5s} {text}")
    _report_stop(log)
    for path, write, what in (
        (args.rrd, lambda p: _write_rrd(log, setup.plant, p), "flight log"),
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


def compare(setups: list[FlightSetup], out: Path) -> dict[str, dict[str, Any]]:
    """Fly the setups (AFTNC and ANC on the same plant, seed and faults); write metrics.json
    and the figures into ``out``."""
    from .plots import paper_figures

    out.mkdir(parents=True, exist_ok=True)
    logs = [fly(s) for s in setups]
    metrics = {log.controller: flight_metrics(log) for log in logs}
    for log in logs:
        _report_stop(log)
    write_json(out / "metrics.json", metrics)
    paths = paper_figures(logs, out)
    print(summary_table(metrics))
    print(f"\nwrote {out / 'metrics.json'} and {len(paths)} figures in {out}/")
    return metrics


def cmd_compare(args: argparse.Namespace) -> int:
    check_folder(args.out, "--out")
    setups = [setup_flight(args, name) for name in CONTROLLERS]
    metrics = compare(setups, args.out)
    done = all(m["status"] == "completed" for m in metrics.values())
    return EXIT_COMPLETED if done else EXIT_STOPPED


def cmd_allocate(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from .allocation import (
        Allocator,
        check_trajectory,
        format_report,
        paper_reference_wrenches,
        to_json,
    )
    from .model import load_model

    if args.check_trajectory is not None:
        given = [flag for flag, value in (("--force", args.force), ("--torque", args.torque),
                                          ("--json", args.json or None)) if value is not None]
        if given:
            raise UsageError(f"--check-trajectory checks the paper's reference wrenches; it "
                             f"takes no {', '.join(given)}")
    elif args.force is None:
        raise UsageError("allocate needs --force FX FY FZ (and --torque) or --check-trajectory")
    model = load_model()
    allocator = Allocator(model)
    if args.check_trajectory == "paper":
        times = np.arange(0.0, 20.0 + 1e-9, 1e-3)
        report = check_trajectory(allocator, times, paper_reference_wrenches(model, times))
        print("The wrench the paper's 6-DOF reference needs (Sect. 4, Tables 1 and 2 damping),")
        print("checked every 1 ms over 20 s:")
        print(format_report(report))
        return 0
    answer = allocator.allocate(np.array(args.force + (args.torque or [0.0, 0.0, 0.0])))
    if args.json:
        print(json.dumps(to_json(answer)))
    else:
        print(f"feasible {answer.feasible}   margin {answer.margin:.4g}   stage {answer.stage}")
        print(f"residual   {np.array2string(answer.residual, precision=4)}  [N, N m]")
        for i in range(answer.thrust.size):
            print(f"rotor {i + 1}: thrust {answer.thrust[i]:7.3f} N  speed "
                  f"{answer.rotor_speed[i]:7.1f} rad/s  servo {answer.servo[i]:+.4f} rad  "
                  f"push {answer.push[i]:+.4f} rad")
        if answer.active:
            print("active limits ([i] is rotor i + 1): " + ", ".join(answer.active))
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from .rerun_log import format_summary, summarise_rrd

    try:
        summary = summarise_rrd(args.rrd)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(format_summary(summary))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .plots import flight_figure, paper_figures

    out: Path = args.out
    check_folder(out, "--out")
    setup = default_setup("mujoco", "aftnc", args.duration, 0)
    out.mkdir(parents=True, exist_ok=True)
    print(f"tiltquad demo: the paper's {args.duration:g} s 6-DOF scenario (Sect. 4) flown in "
          "MuJoCo by AFTNC, through the allocation solver")
    log = fly(setup)
    m = flight_metrics(log)
    print(summary_table({"aftnc": m}))
    _report_stop(log)
    write_json(out / "metrics.json", m)
    _write_rrd(log, setup.plant, out / "flight.rrd")
    figures = paper_figures([log], out) + [flight_figure(log, out / "flight.png")]
    print(f"\nstatus: {log.status} {log.message}")
    print(f"wrote {out / 'metrics.json'}, {out / 'flight.rrd'} and {len(figures)} figures in "
          f"{out}/")
    print(f"replay the flight: .venv/bin/rerun {out / 'flight.rrd'}")
    return EXIT_COMPLETED if log.status == "completed" else EXIT_STOPPED


class _Terminated(Exception):
    pass


_TERMINATED_TEXT = "tiltquad: terminated (files being written were left as they were)"


#: Set by SIGTERM. The flight's progress callback checks it too, as library code may swallow
#: the exception the handler raises.
_TERMINATE_REQUESTED = [False]


class _QuietPipe:
    """Standard output that survives its reader going away (``tiltquad fly | head -1``): the
    first BrokenPipeError sends the rest to /dev/null, so the run still writes its files and
    exits with its own code instead of failing on a print."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.gone = False

    def _drop(self) -> None:
        self.gone = True
        try:  # also the interpreter's own flush at exit
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())
            os.close(devnull)
        except (OSError, ValueError, AttributeError):  # a stream without a file (tests)
            pass

    def write(self, text: str) -> int:
        if not self.gone:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._drop()
        return len(text)

    def flush(self) -> None:
        if not self.gone:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._drop()

    def __getattr__(self, name: str) -> Any:  # isatty, fileno, encoding ...
        return getattr(self._stream, name)


class _NumbaCompiling(numba_event.Listener):
    """Counts the nesting of numba's compiler lock (compiling kernels on first use)."""

    depth = 0

    def on_start(self, event: Any) -> None:
        self.depth += 1

    def on_end(self, event: Any) -> None:
        self.depth -= 1


_COMPILING = _NumbaCompiling()
numba_event.register("numba:compiler_lock", _COMPILING)


def _on_sigterm(signum: int, frame: Any) -> None:
    """Unwind (so temporary files are removed and nothing half-written replaces an output);
    while numba compiles a kernel, exit at once instead: an exception unwinding through the
    compiler can leave the process to crash later, and no output is being written then (the
    kernels compile on the first control steps, outputs are written after the flight)."""
    _TERMINATE_REQUESTED[0] = True
    if _COMPILING.depth > 0:
        print(_TERMINATED_TEXT, file=sys.stderr, flush=True)
        os._exit(143)
    raise _Terminated()


#: Options whose values may start with '-' (a negative force or a negative, invalid sigma):
#: argparse would read "--gust -3,0,0@1-2" as two options, so such values are joined first.
_SIGNED_VALUES = ("--gust", "--sensor-noise", "--gain", "--fail-rotor", "--stuck-servo")


def _join_signed_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if a in _SIGNED_VALUES and nxt[:1] == "-" and nxt[1:2] in tuple("0123456789."):
            out.append(f"{a}={nxt}")
            i += 2
        else:
            out.append(a)
            i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `tiltquad` console script; returns the exit code (module
    docstring). Set TILTQUAD_TRACEBACK=1 to see the traceback of an unexpected error."""
    in_main_thread = threading.current_thread() is threading.main_thread()
    _TERMINATE_REQUESTED[0] = False
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main_thread else None
    stdout = sys.stdout
    sys.stdout = _QuietPipe(stdout)
    try:
        args = build_parser().parse_args(
            _join_signed_values(list(sys.argv[1:] if argv is None else argv)))
        handler = {"fly": cmd_fly, "compare": cmd_compare, "allocate": cmd_allocate,
                   "inspect": cmd_inspect, "demo": cmd_demo}[args.command]
        return handler(args)
    except UsageError as exc:
        print(f"tiltquad: error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("tiltquad: interrupted (files being written were left as they were)",
              file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stderr went away: nothing left to tell
        return EXIT_BROKEN_PIPE
    except _Terminated:
        print(_TERMINATED_TEXT, file=sys.stderr)
        return 143
    except Exception as exc:  # noqa: BLE001 - one line instead of a traceback
        if os.environ.get("TILTQUAD_TRACEBACK"):
            raise
        text = " ".join(str(exc).split()) or "(no message)"
        print(f"tiltquad: error: the run failed: {type(exc).__name__}: {text} (files being "
              "written were left as they were; TILTQUAD_TRACEBACK=1 shows the traceback)",
              file=sys.stderr)
        return EXIT_FAILED
    finally:
        sys.stdout.flush()
        sys.stdout = stdout
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
