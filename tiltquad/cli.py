"""The `tiltquad` command: fly | compare | demo (allocate and inspect come with the MuJoCo
flight). Bad arguments give a one-line error naming the value and exit code 2, before any work
starts; outputs are written atomically.

    tiltquad fly --plant paper --controller aftnc|anc [--duration S] [--seed N] [--metrics F]
    tiltquad compare --plant paper [--duration S] [--seed N] [--out DIR]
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

PLANTS = ("paper",)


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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the `tiltquad` command."""
    parser = _Parser(prog="tiltquad", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fly = sub.add_parser("fly", help="fly one controller and print its metrics")
    fly.add_argument("--plant", default="paper", choices=PLANTS)
    fly.add_argument("--controller", default="aftnc", choices=CONTROLLERS)
    fly.add_argument("--duration", type=_duration, default=20.0, help="simulated time, s")
    fly.add_argument("--seed", type=_seed, default=0, help="seeds the RBF centres")
    fly.add_argument("--metrics", type=Path, help="write the metrics object to this JSON file")

    cmp_ = sub.add_parser("compare", help="AFTNC against ANC on the same plant and seed")
    cmp_.add_argument("--plant", default="paper", choices=PLANTS)
    cmp_.add_argument("--duration", type=_duration, default=20.0, help="simulated time, s")
    cmp_.add_argument("--seed", type=_seed, default=0)
    cmp_.add_argument("--out", type=Path, default=Path("out/compare"),
                      help="folder for metrics.json and the figures (created)")

    demo = sub.add_parser("demo", help="the main job (make demo)")
    demo.add_argument("--out", type=Path, default=Path("out"))
    demo.add_argument("--duration", type=_duration, default=20.0)
    return parser


def fly(plant_name: str, controller: str, duration: float, seed: int) -> FlightLog:
    """One flight of ``controller`` on ``plant_name``, with a progress bar on a terminal."""
    from .model import load_model, vehicle_params
    from .plants import PaperPlant

    params = vehicle_params(load_model())
    plant = PaperPlant(params)
    ctrl = make_controller(controller, params, dt=plant.dt, seed=seed)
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
        log = simulate(plant, ctrl, duration, seed=seed, plant_name=plant_name,
                       progress=progress)
    finally:
        if bar is not None:
            bar.close()
    return log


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
    if args.metrics is not None:
        check_writable(args.metrics, "--metrics")
    log = fly(args.plant, args.controller, args.duration, args.seed)
    m = flight_metrics(log, args.duration)
    print(summary_table({args.controller: m}))
    if args.metrics is not None:
        write_json(args.metrics, m)
        print(f"metrics written to {args.metrics}")
    return 0 if log.status == "completed" else 1


def compare(plant: str, duration: float, seed: int, out: Path) -> dict[str, dict[str, Any]]:
    """Fly AFTNC and ANC on the same plant and seed; write metrics.json and the figures."""
    from .plots import paper_figures

    check_folder(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    logs = [fly(plant, name, duration, seed) for name in CONTROLLERS]
    metrics = {log.controller: flight_metrics(log, duration) for log in logs}
    write_json(out / "metrics.json", metrics)
    paths = paper_figures(logs, out)
    print(summary_table(metrics))
    print(f"\nwrote {out / 'metrics.json'} and {len(paths)} figures in {out}/")
    return metrics


def cmd_compare(args: argparse.Namespace) -> int:
    metrics = compare(args.plant, args.duration, args.seed, args.out)
    return 0 if all(m["status"] == "completed" for m in metrics.values()) else 1


def cmd_demo(args: argparse.Namespace) -> int:
    print("tiltquad demo: the paper's Sect. 4 scenario, AFTNC against ANC on the paper plant")
    metrics = compare("paper", args.duration, 0, args.out)
    return 0 if all(m["status"] == "completed" for m in metrics.values()) else 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `tiltquad` console script; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        handler = {"fly": cmd_fly, "compare": cmd_compare, "demo": cmd_demo}[args.command]
        return handler(args)
    except UsageError as exc:
        print(f"tiltquad: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tiltquad: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
