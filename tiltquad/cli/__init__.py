"""The `tiltquad` command. Bad arguments give a one-line error naming the value and its allowed
range, and exit code 2, before any work starts; outputs are written atomically.

    tiltquad fly [--plant mujoco|paper] [--controller aftnc|anc] [FLIGHT OPTIONS]
                 [--rrd F.rrd] [--metrics F.json]
    tiltquad fly --config RUN.json [--rrd F.rrd] [--metrics F.json]
    tiltquad campaign SPEC.toml --out DIR [--jobs N] [--engine local|ray] [--address ADDR]
                      [--resume] [--keep-rrd]
    tiltquad campaign --summary DIR
    tiltquad compare [--plant mujoco|paper] [FLIGHT OPTIONS] [--out DIR]
    tiltquad allocate --force FX FY FZ --torque TX TY TZ [--failed I,J] [--json]
    tiltquad allocate --check-trajectory paper
    tiltquad faults [--controller aftnc|anc ...] [--reference R] [--out DIR] [--jobs N]
    tiltquad inspect F.rrd
    tiltquad demo [--out DIR]

FLIGHT OPTIONS: [--duration S] [--dt S] [--seed N] [--model F.xml] [--gain KEY=VALUE ...]
[--xi0 X,Y,Z] [--eta0 PHI,THETA,PSI] [--uncertainty-scale K[,KG,KD]]
[--fail-rotor I@T[:silent] ...] [--degrade-rotor I@T:K ...] [--lift-floor K]
[--governor on|off] [--detector on|off] [--stuck-servo NAME@T ...]
[--sensor-noise SA,SP[,SAD,SPD]] [--gust FX,FY,FZ@T0-T1 ...] [--log-window S]
(the fields of a run's config, `tiltquad.config.RunConfig`; ``--config RUN.json`` replays a
run and takes none of them: exit 2)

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
import gc
import importlib
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from .._lazy import lazy_attributes
from ..control import CONTROLLERS
from ..faults import (
    parse_gust,
    parse_rotor_degradation,
    parse_rotor_failure,
    parse_sensor_noise,
    parse_stuck_joint,
)
from .common import (
    EXIT_BROKEN_PIPE,
    EXIT_COMPLETED,
    EXIT_FAILED,
    EXIT_STOPPED,
    EXIT_USAGE,
    FAULT_LIFT_FLOOR,
    GAIN_GROUPS,
    GAIN_NAMES,
    INTEGRATOR_NAMES,
    PLANTS,
    REFERENCE_NAMES,
    TERMINATE_REQUESTED,
    TERMINATED_TEXT,
    VARIANT_NAMES,
    Parser,
    Terminated,
    UsageError,
    build_gains,
    check_folder,
    check_writable,
    duration,
    finite,
    flight_output,
    gain_item,
    lift_floor,
    pause_collector,
    positive_float,
    reference_name,
    resume_collector,
    seconds,
    seed,
    summary_table,
)

__all__ = [
    "EXIT_BROKEN_PIPE", "EXIT_COMPLETED", "EXIT_FAILED", "EXIT_STOPPED", "EXIT_USAGE",
    "FAULT_LIFT_FLOOR", "GAIN_GROUPS", "GAIN_NAMES", "PLANTS", "UsageError", "build_gains",
    "build_parser", "check_folder", "check_writable", "flight_output", "main", "summary_table",
]

#: The commands that set up and fly (the collector is paused while they set up). Each
#: command's module (``tiltquad.cli.fly`` ...) is imported when the command runs; the parser
#: needs none of them: ``tiltquad --help`` and usage errors load no numba, MuJoCo, Rerun or
#: matplotlib.
_FLYING = ("fly", "compare", "demo")

#: Names of the commands' modules offered here too, imported on first use:
#: ``tiltquad.cli.simulate`` is the flight the commands run (`tiltquad.sim.simulate`; the
#: commands look it up here when a flight starts).
_LAZY = {
    "simulate": "..sim", "FlightLog": "..sim", "log_rows": "..sim",
    "flight_metrics": "..metrics", "make_controller": "..control",
    "FlightSetup": ".fly", "make_plant": ".fly", "setup_flight": ".fly",
    "default_setup": ".fly", "cmd_fly": ".fly", "cmd_compare": ".compare",
    "cmd_allocate": ".allocate", "cmd_inspect": ".inspect", "cmd_demo": ".demo",
    "cmd_warmup": ".warmup", "cmd_campaign": ".campaign", "config_from_args": ".fly",
    "setup_from_config": ".fly",
}


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY)


def _kept_text(parse):
    """An argparse type that checks its text with ``parse`` (a ValueError: its message) and
    keeps the text (a run's config holds the command line's syntax)."""
    def check(text: str) -> str:
        try:
            parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text.strip()

    check.__name__ = parse.__name__
    return check


def _numbers(flag: str, what: str, counts: tuple[int, ...], low: float | None = None):
    """An argparse type: comma-separated finite numbers, as many as one of ``counts``, each
    >= ``low`` if given; one number where 3 may be given stands for all three."""
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(p) for p in text.split(","))
        except ValueError:
            values = ()
        ok = (len(values) in counts and all(math.isfinite(v) for v in values)
              and (low is None or all(v >= low for v in values)))
        if not ok:
            raise argparse.ArgumentTypeError(f"{flag} must be {what}, got {text!r}")
        return values * 3 if len(values) == 1 else values

    return parse


def _add_flight_options(p: argparse.ArgumentParser, *, controller: bool,
                        defaults: bool = True) -> None:
    """The flight options (the fields of a `tiltquad.config.RunConfig`); ``defaults=False``
    leaves the options not given out of the namespace (which were given, `main`)."""
    if defaults:
        add = p.add_argument
    else:
        def add(*names: str, **kw: Any) -> Any:
            return p.add_argument(*names, **{**kw, "default": argparse.SUPPRESS})
    add("--plant", default="mujoco", choices=PLANTS)
    if controller:
        add("--controller", default="aftnc", choices=CONTROLLERS)
    add("--reference", type=reference_name, default="paper",
        metavar="|".join(REFERENCE_NAMES) + "|FILE.csv",
        help="what to fly: the paper's 6-DOF scenario (default), a hover, a hover tracking a "
             "slow circle, a figure-eight, a yaw spin at 0.5 rad/s, or timed poses from a CSV "
             "file (header t,x,y,z,phi,theta,psi)")
    add("--variant", choices=VARIANT_NAMES, default=None,
        help="MuJoCo plant: the realistic vehicle (default: servos with speed and torque "
             "limits, spinning propellers) or the ideal one (massless tilt groups, ideal "
             "servos)")
    add("--integrator", choices=INTEGRATOR_NAMES, default=None,
        help="MuJoCo plant: the physics integrator (default rk4, the model's; implicitfast is "
             "cheaper and less accurate: docs/model.md)")
    add("--duration", type=duration, default=20.0, metavar="S",
        help="simulated time, s (default 20)")
    add("--dt", type=seconds("--dt"), default=1e-3, metavar="S",
        help="control period, s; on the MuJoCo plant a multiple of the model's physics step "
             "(default 0.001)")
    add("--seed", type=seed, default=0, metavar="N",
        help="seeds the RBF centres and the sensor noise")
    add("--model", type=Path, metavar="F.xml",
        help="MJCF file of the vehicle (default: models/scene.xml for the MuJoCo plant, "
             "models/tiltquad.xml for the paper plant's numbers)")
    add("--gain", type=gain_item, action="append", metavar="GROUP.NAME=VALUE",
        help="override one gain of Table 1 (rot) or 2 (tra), e.g. rot.k1=0.6,0.6,0.6 or "
             "tra.beta=0.97 or rot.nodes=256; repeatable")
    add("--xi0", type=_numbers("--xi0", "3 finite numbers X,Y,Z (m)", (3,)), metavar="X,Y,Z",
        help="initial position, m (default 0,0,0)")
    add("--eta0", type=_numbers("--eta0", "3 finite numbers PHI,THETA,PSI (rad)", (3,)),
        metavar="PHI,THETA,PSI", help="initial ZYX Euler angles, rad (default 0,0,0)")
    add("--uncertainty-scale", type=_numbers(
            "--uncertainty-scale", "1 or 3 finite factors >= 0 (K or KI,KG,KD)", (1, 3), 0.0),
        metavar="K[,KG,KD]",
        help="factors on the time-varying inertia, rotational and translational damping of "
             "Tables 1-2 (one number: all three; 1: the paper's, the default; 0: none)")
    add("--fail-rotor", type=_kept_text(parse_rotor_failure), action="append",
        metavar="I@T[:silent]", default=[],
        help="rotor I (1..4) produces no thrust from T s on, the allocator told at once; "
             "I@T:silent: nobody is told (only the detector can find it); repeatable")
    add("--degrade-rotor", type=_kept_text(parse_rotor_degradation), action="append",
        metavar="I@T:K", default=[],
        help="rotor I (1..4) keeps only the fraction K (0 <= K < 1) of its thrust from T s on, "
             "unannounced; repeatable")
    add("--lift-floor", type=lift_floor, metavar="K",
        help="MuJoCo plant: when a demand is out of reach, the allocator keeps at least K m g "
             "of lift along the world's up axis before the torque (0: off; default "
             f"{FAULT_LIFT_FLOOR:g} with a rotor fault, else off)")
    add("--governor", choices=("on", "off"), default=None,
        help="MuJoCo plant: the reference governor, which levels the attitude reference when "
             "the demand is out of reach (default: on with a rotor fault, else off)")
    add("--detector", choices=("on", "off"), default=None,
        help="MuJoCo plant: the fault detector, which finds a rotor that lost its thrust and "
             "tells the allocator (default: on with --fail-rotor I@T:silent or "
             "--degrade-rotor, else off)")
    add("--stuck-servo", type=_kept_text(parse_stuck_joint), action="append",
        metavar="NAME@T", default=[],
        help="hinge NAME (servo1..4, push1..4) holds its angle from T s on; repeatable")
    add("--sensor-noise", type=_kept_text(parse_sensor_noise), metavar="SA,SP[,SAD,SPD]",
        help="Gaussian noise on the state the controller sees: sigma of eta (rad), xi (m) and "
             "optionally eta_dot (rad/s), xi_dot (m/s) (default: SA, SP)")
    add("--gust", type=_kept_text(parse_gust), action="append", default=[],
        metavar="FX,FY,FZ@T0-T1",
        help="extra world-frame force (N) at the centre of mass from T0 to T1 s; repeatable")
    add("--log-window", type=seconds("--log-window"), metavar="S",
        help="keep only the last S seconds of the log (bounded memory for long flights; "
             "metrics windows outside it are empty)")


def _jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--jobs must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"--jobs must be an integer >= 1, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the `tiltquad` command."""
    parser = Parser(prog="tiltquad", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    fly = sub.add_parser("fly", help="fly one controller and print its metrics")
    _add_flight_options(fly, controller=True)
    fly.add_argument("--rrd", type=Path, metavar="F.rrd",
                     help="write the flight log to this Rerun file")
    fly.add_argument("--metrics", type=Path, metavar="F.json",
                     help="write the metrics object to this JSON file")
    fly.add_argument("--video", type=Path, metavar="F.mp4",
                     help="MuJoCo plant: render the flight offscreen into this H.264 MP4 (and "
                          "into the .rrd with --rrd)")
    fly.add_argument("--fps", type=positive_float("--fps"), default=None, metavar="FPS",
                     help="video frames per simulated second (default 30)")
    fly.add_argument("--size", default=None, metavar="WxH",
                     help="video frame size in pixels (default 640x480)")
    fly.add_argument("--camera", default=None, metavar="NAME",
                     help="the model's camera to render from (default track)")
    fly.add_argument("--config", type=Path, metavar="RUN.json",
                     help="replay the run of a config file (a campaign's DIR/runs/<id>.json) "
                          "or of a --metrics file: the same flight, to the bit on the same "
                          "machine; no flight option with it (exit 2)")

    camp = sub.add_parser("campaign", help="many flights from a TOML spec (a grid or random "
                                           "draws), on this machine or a Ray cluster")
    camp.add_argument("spec", type=Path, nargs="?", metavar="SPEC.toml",
                      help="the campaign spec (docs/campaigns.md)")
    camp.add_argument("--out", type=Path, metavar="DIR",
                      help="folder of the results (created): results.parquet, results.csv, "
                           "summary.png, runs/<id>.json")
    camp.add_argument("--jobs", type=_jobs, metavar="N",
                      help="worker processes (default: this machine's cores; with --engine "
                           "ray, the runs in flight / 2, default the cluster's CPUs)")
    camp.add_argument("--engine", choices=("local", "ray"), default="local",
                      help="local: a process pool on this machine (default); ray: Ray tasks "
                           "(pip install 'tiltquad[cluster]')")
    camp.add_argument("--address", metavar="ADDR",
                      help="with --engine ray: the cluster to join (auto, ray://HOST:PORT); "
                           "default a local Ray instance")
    camp.add_argument("--resume", action="store_true",
                      help="run only the runs of the spec without a result in DIR")
    camp.add_argument("--keep-rrd", action="store_true",
                      help="write each run's flight log to DIR/runs/<id>.rrd")
    camp.add_argument("--summary", type=Path, metavar="DIR",
                      help="print the summary of the campaign in DIR (finished or "
                           "interrupted) and exit")

    cmp_ = sub.add_parser("compare", help="AFTNC against ANC on the same plant and seed")
    _add_flight_options(cmp_, controller=False)
    cmp_.add_argument("--out", type=Path, default=Path("out/compare"),
                      help="folder for metrics.json and the figures (created)")

    alloc = sub.add_parser("allocate", help="body wrench -> tilt angles and rotor speeds")
    alloc.add_argument("--force", type=finite, nargs=3, metavar=("FX", "FY", "FZ"),
                       help="body force about the centre of mass, N")
    alloc.add_argument("--torque", type=finite, nargs=3, metavar=("TX", "TY", "TZ"),
                       help="body torque, N m (default 0 0 0)")
    alloc.add_argument("--failed", metavar="I,J",
                       help="rotors failed (1-based like --fail-rotor, e.g. 1,3): the answer "
                            "over the others, with the failure priorities")
    alloc.add_argument("--json", action="store_true",
                       help="print the answer as JSON (with the active limits, the stage and "
                            "the unmet priority)")
    alloc.add_argument("--check-trajectory", choices=("paper",),
                       help="check the wrench the paper's 6-DOF reference needs, instant by "
                            "instant")

    flt = sub.add_parser("faults", help="the fault table: each rotor failing (known, silent), "
                                        "two rotors, one at 50 %%, as a campaign")
    flt.add_argument("--controller", choices=CONTROLLERS, action="append",
                     help="a controller to fly (repeatable; default: aftnc and anc)")
    flt.add_argument("--reference", type=reference_name, default="paper",
                     metavar="|".join(REFERENCE_NAMES) + "|FILE.csv",
                     help="what to fly (default: the paper's scenario)")
    flt.add_argument("--duration", type=duration, default=20.0, metavar="S",
                     help="simulated time, s (default 20)")
    flt.add_argument("--at", type=seconds("--at"), default=10.0, metavar="T",
                     help="when the faults start, s (default 10)")
    flt.add_argument("--out", type=Path, default=Path("out/faults"), metavar="DIR",
                     help="folder of the results (created): faults.txt, faults.json, "
                          "faults.png and the campaign's files (default out/faults)")
    flt.add_argument("--jobs", type=_jobs, metavar="N",
                     help="worker processes (default: this machine's cores)")
    flt.add_argument("--resume", action="store_true",
                     help="fly only the runs without a result in DIR")

    insp = sub.add_parser("inspect", help="headless summary of a logged flight (.rrd)")
    insp.add_argument("rrd", type=Path)

    warm = sub.add_parser("warmup", help="compile the flight kernels for this machine ahead "
                                         "of use (in parallel processes)")
    warm.add_argument("--jobs", type=_jobs, default=1, metavar="N",
                      help="processes (default 1)")

    demo = sub.add_parser("demo", help="the main job (make demo)")
    demo.add_argument("--out", type=Path, default=Path("out"))
    demo.add_argument("--duration", type=duration, default=20.0)
    return parser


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


def _numba_compiling() -> bool:
    """Whether numba is compiling a kernel in this thread (it holds its compiler lock); False
    when numba was never imported."""
    lock = sys.modules.get("numba.core.compiler_lock")
    return lock is not None and lock.global_compiler_lock.is_locked()


def _on_sigterm(signum: int, frame: Any) -> None:
    """Unwind (so temporary files are removed and nothing half-written replaces an output);
    while numba compiles a kernel, exit at once instead: an exception unwinding through the
    compiler can leave the process to crash later, and no output is being written then (the
    kernels compile on the first control steps, outputs are written after the flight)."""
    TERMINATE_REQUESTED[0] = True
    if _numba_compiling():
        print(TERMINATED_TEXT, file=sys.stderr, flush=True)
        os._exit(143)
    raise Terminated()


#: Options whose values may start with '-' (a negative force or a negative, invalid sigma):
#: argparse would read "--gust -3,0,0@1-2" as two options, so such values are joined first.
_SIGNED_VALUES = ("--gust", "--sensor-noise", "--gain", "--fail-rotor", "--degrade-rotor",
                  "--stuck-servo", "--xi0", "--eta0", "--uncertainty-scale")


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


def _flight_options_given(argv: list[str]) -> list[str]:
    """The flight options given in the ``fly`` command line ``argv`` (without the command)."""
    p = Parser(prog="tiltquad fly", add_help=False)
    _add_flight_options(p, controller=True, defaults=False)
    known, _ = p.parse_known_args(argv)
    return sorted("--" + dest.replace("_", "-") for dest in vars(known))


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `tiltquad` console script; returns the exit code (module
    docstring). Set TILTQUAD_TRACEBACK=1 to see the traceback of an unexpected error.

    ``argv`` None (the command line, ``sys.argv``) means the process ends after this call:
    the objects left are then frozen out of the garbage collector (`gc.freeze`), so that the
    interpreter's exit does not scan the libraries' objects again."""
    in_main_thread = threading.current_thread() is threading.main_thread()
    frozen_before = gc.get_freeze_count()
    TERMINATE_REQUESTED[0] = False
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main_thread else None
    stdout = sys.stdout
    sys.stdout = _QuietPipe(stdout)
    try:
        words = _join_signed_values(list(sys.argv[1:] if argv is None else argv))
        args = build_parser().parse_args(words)
        if args.command == "fly" and args.config is not None:
            given = _flight_options_given(words[words.index("fly") + 1:])
            if given:
                raise UsageError(f"--config replays the run as it is in {str(args.config)!r}; "
                                 f"{', '.join(given)} cannot be given with it (edit a copy of "
                                 "the file instead)")
        if args.command in _FLYING:
            pause_collector()  # until the flight starts (`tiltquad.cli.fly.fly`)
        module = importlib.import_module(f".{args.command}", __name__)
        return getattr(module, f"cmd_{args.command}")(args)
    except UsageError as exc:
        print(f"tiltquad: error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("tiltquad: interrupted (files being written were left as they were)",
              file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stderr went away: nothing left to tell
        return EXIT_BROKEN_PIPE
    except Terminated:
        print(TERMINATED_TEXT, file=sys.stderr)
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
        resume_collector()
        if argv is None:
            gc.freeze()
        elif not frozen_before:  # a caller that goes on: the collector sees everything again
            gc.unfreeze()

