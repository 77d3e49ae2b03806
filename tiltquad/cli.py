"""The `tiltquad` command. Bad arguments give a one-line error naming the value and exit
code 2, before any work starts; outputs are written atomically.

    tiltquad fly [--plant mujoco|paper] [--controller aftnc|anc] [--duration S] [--seed N]
                 [--rrd F.rrd] [--metrics F.json]
    tiltquad compare [--plant mujoco|paper] [--duration S] [--seed N] [--out DIR]
    tiltquad allocate --force FX FY FZ --torque TX TY TZ [--json]
    tiltquad allocate --check-trajectory paper
    tiltquad inspect F.rrd
    tiltquad demo [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from .control import CONTROLLERS, make_controller
from .io import check_folder as _check_folder
from .io import check_writable as _check_writable
from .io import write_json
from .metrics import flight_metrics
from .sim import FlightLog, simulate

PLANTS = ("mujoco", "paper")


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


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--duration must be a number of seconds, got {text!r}")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"--duration must be > 0 s, got {text}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer, got {text!r}")
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer, got {text}")
    return value


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}")
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the `tiltquad` command."""
    parser = _Parser(prog="tiltquad", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fly = sub.add_parser("fly", help="fly one controller and print its metrics")
    fly.add_argument("--plant", default="mujoco", choices=PLANTS)
    fly.add_argument("--controller", default="aftnc", choices=CONTROLLERS)
    fly.add_argument("--duration", type=_duration, default=20.0, help="simulated time, s")
    fly.add_argument("--seed", type=_seed, default=0, help="seeds the RBF centres")
    fly.add_argument("--rrd", type=Path, help="write the flight log to this Rerun file")
    fly.add_argument("--metrics", type=Path, help="write the metrics object to this JSON file")

    cmp_ = sub.add_parser("compare", help="AFTNC against ANC on the same plant and seed")
    cmp_.add_argument("--plant", default="mujoco", choices=PLANTS)
    cmp_.add_argument("--duration", type=_duration, default=20.0, help="simulated time, s")
    cmp_.add_argument("--seed", type=_seed, default=0)
    cmp_.add_argument("--out", type=Path, default=Path("out/compare"),
                      help="folder for metrics.json and the figures (created)")

    alloc = sub.add_parser("allocate", help="body wrench -> tilt angles and rotor speeds")
    alloc.add_argument("--force", type=_finite, nargs=3, metavar=("FX", "FY", "FZ"),
                       help="body force about the centre of mass, N")
    alloc.add_argument("--torque", type=_finite, nargs=3, metavar=("TX", "TY", "TZ"),
                       default=[0.0, 0.0, 0.0], help="body torque, N m")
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


def make_plant(name: str):
    """The plant called ``name`` ('mujoco' or 'paper') and its allocator (None for 'paper').
    Mass, inertia and every actuator number come from the compiled MuJoCo model."""
    from .model import load_model, vehicle_params
    from .plants import PaperPlant

    if name == "paper":
        return PaperPlant(vehicle_params(load_model())), None
    if name == "mujoco":
        from .allocation import Allocator
        from .mujoco_plant import MujocoPlant

        plant = MujocoPlant()
        return plant, Allocator(plant.model)
    raise UsageError(f"unknown plant {name!r}; choose one of {', '.join(PLANTS)}")


def fly(plant_name: str, controller: str, duration: float, seed: int) -> tuple[FlightLog, Any]:
    """One flight of ``controller`` on ``plant_name``, with a progress bar on a terminal.
    Returns the log and the plant."""
    plant, allocator = make_plant(plant_name)
    ctrl = make_controller(controller, plant.params, dt=plant.dt, seed=seed)
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=int(round(duration / plant.dt)), unit="step", leave=False,
                   desc=f"{controller} on {plant_name}")
    last = [0]

    def progress(k: int) -> None:
        if bar is not None:
            bar.update(k - last[0])
            last[0] = k

    try:
        log = simulate(plant, ctrl, duration, allocator=allocator, seed=seed,
                       plant_name=plant_name, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    return log, plant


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


def cmd_fly(args: argparse.Namespace) -> int:
    for path, what in ((args.metrics, "--metrics"), (args.rrd, "--rrd")):
        if path is not None:
            check_writable(path, what)
    log, plant = fly(args.plant, args.controller, args.duration, args.seed)
    m = flight_metrics(log, args.duration)
    print(summary_table({args.controller: m}))
    if log.status != "completed":
        print(f"flight stopped: {log.status}: {log.message}")
    if args.metrics is not None:
        write_json(args.metrics, m)
        print(f"metrics written to {args.metrics}")
    if args.rrd is not None:
        _write_rrd(log, plant, args.rrd)
        print(f"flight log written to {args.rrd} (replay: rerun {args.rrd})")
    return 0 if log.status == "completed" else 1


def compare(plant: str, duration: float, seed: int, out: Path) -> dict[str, dict[str, Any]]:
    """Fly AFTNC and ANC on the same plant and seed; write metrics.json and the figures."""
    from .plots import paper_figures

    check_folder(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    logs = [fly(plant, name, duration, seed)[0] for name in CONTROLLERS]
    metrics = {log.controller: flight_metrics(log, duration) for log in logs}
    write_json(out / "metrics.json", metrics)
    paths = paper_figures(logs, out)
    print(summary_table(metrics))
    print(f"\nwrote {out / 'metrics.json'} and {len(paths)} figures in {out}/")
    return metrics


def cmd_compare(args: argparse.Namespace) -> int:
    metrics = compare(args.plant, args.duration, args.seed, args.out)
    return 0 if all(m["status"] == "completed" for m in metrics.values()) else 1


def cmd_allocate(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from .allocation import (
        Allocator, check_trajectory, format_report, paper_reference_wrenches, to_json,
    )
    from .model import load_model

    if args.check_trajectory is None and args.force is None:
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
    answer = allocator.allocate(np.array(args.force + args.torque))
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
            print("active limits: " + ", ".join(answer.active))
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
    from .plots import paper_figures

    out: Path = args.out
    check_folder(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    print(f"tiltquad demo: the paper's {args.duration:g} s 6-DOF scenario (Sect. 4) flown in MuJoCo "
          "by AFTNC, through the allocation solver")
    log, plant = fly("mujoco", "aftnc", args.duration, 0)
    m = flight_metrics(log, args.duration)
    print(summary_table({"aftnc": m}))
    write_json(out / "metrics.json", m)
    _write_rrd(log, plant, out / "flight.rrd")
    figures = paper_figures([log], out)
    print(f"\nstatus: {log.status} {log.message}")
    print(f"wrote {out / 'metrics.json'}, {out / 'flight.rrd'} and {len(figures)} figures in {out}/")
    print(f"replay the flight: .venv/bin/rerun {out / 'flight.rrd'}")
    return 0 if log.status == "completed" else 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `tiltquad` console script; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        handler = {"fly": cmd_fly, "compare": cmd_compare, "allocate": cmd_allocate,
                   "inspect": cmd_inspect, "demo": cmd_demo}[args.command]
        return handler(args)
    except UsageError as exc:
        print(f"tiltquad: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tiltquad: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
