"""What the commands of `tiltquad.cli` share: the usage error and exit codes, the argument
types of the parser, the gain overrides, and the output helpers (summary table, where a
flight's outputs go, the stop message). Light: it imports no numba, MuJoCo, Rerun or
matplotlib, so the parser can be built without them."""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..control.gains import RotationalGains, TranslationalGains
from ..io import check_folder as _check_folder
from ..io import check_writable as _check_writable

if TYPE_CHECKING:
    from ..sim import FlightLog

PLANTS = ("mujoco", "paper")
#: ``--reference`` names (`tiltquad.references.REFERENCES`; a path ending in .csv reads a file).
REFERENCE_NAMES = ("paper", "hover", "hover-track", "figure8", "yaw-spin")
#: ``--variant`` names (`tiltquad.model.VARIANTS`).
VARIANT_NAMES = ("realistic", "ideal")
#: ``--integrator`` names (`tiltquad.model.INTEGRATORS`; kept here so ``--help`` needs no MuJoCo).
INTEGRATOR_NAMES = ("rk4", "implicitfast", "implicit", "euler")
EXIT_COMPLETED, EXIT_STOPPED, EXIT_USAGE, EXIT_FAILED = 0, 1, 2, 3
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a program killed by it
#: Gain groups of ``--gain GROUP.NAME=VALUE``: the rotational (Table 1) and translational
#: (Table 2) gains of both controllers.
GAIN_GROUPS = {"rot": RotationalGains, "tra": TranslationalGains}
GAIN_NAMES = tuple(f.name for f in dataclasses.fields(RotationalGains))
#: Default ``--lift-floor`` (multiples of the weight m g) of a flight with a rotor failure:
#: (g + 1 m/s^2) / g, the paper reference's largest vertical acceleration (docs/reliability.md).
FAULT_LIFT_FLOOR = 1.1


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


# --------------------------------------------------------------------------------------------
# Interruption (SIGTERM), shared by the entry point and the flights' progress callback


class Terminated(Exception):
    """Raised by the SIGTERM handler (exit code 143)."""


TERMINATED_TEXT = "tiltquad: terminated (files being written were left as they were)"

#: Set by SIGTERM. The flight's progress callback checks it too, as library code may swallow
#: the exception the handler raises.
TERMINATE_REQUESTED = [False]


#: Whether `pause_collector` paused the garbage collector.
_COLLECTOR_PAUSED = [False]


def pause_collector() -> None:
    """Pause Python's cyclic garbage collector while a flying command sets up (imports, the
    model, the controller: long-lived objects, so its passes would only scan them); a no-op
    if it is off already."""
    if gc.isenabled():
        gc.disable()
        _COLLECTOR_PAUSED[0] = True


def resume_collector() -> None:
    """Resume the collector `pause_collector` paused (before a flight), with the objects made
    so far frozen out of its passes (`gc.freeze`); a no-op if it was not paused."""
    if _COLLECTOR_PAUSED[0]:
        _COLLECTOR_PAUSED[0] = False
        gc.freeze()
        gc.enable()


# --------------------------------------------------------------------------------------------
# Argument types (argparse prefixes their messages with "argument --name:")


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are `UsageError` (one line, exit 2, no usage dump)."""

    def error(self, message: str) -> None:
        raise UsageError(message)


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


def seconds(flag: str):
    """The argparse type of option ``flag``: a finite number of seconds > 0."""
    return _checked(float, lambda v: math.isfinite(v) and v > 0,
                    f"{flag} must be a number of seconds, got {{text}}",
                    f"{flag} must be > 0 s, got {{text}}")


duration = seconds("--duration")
lift_floor = _checked(float, lambda v: math.isfinite(v) and v >= 0,
                      "--lift-floor must be a number (multiples of the weight m g), got {text}",
                      "--lift-floor must be >= 0 (0: off), got {text}")
seed = _checked(int, lambda v: v >= 0, "--seed must be a non-negative integer, got {text}",
                "--seed must be a non-negative integer, got {text}")
finite = _checked(float, math.isfinite, "expected a number, got {text}",
                  "expected a finite number, got {text}")


def positive_float(flag: str):
    """The argparse type of option ``flag``: a finite number > 0."""
    return _checked(float, lambda v: math.isfinite(v) and v > 0,
                    f"{flag} must be a number, got {{text}}", f"{flag} must be > 0, got {{text}}")


def reference_name(text: str) -> str:
    """The argparse type of ``--reference``: a library name or a path ending in .csv (read and
    checked when the flight is set up)."""
    if text in REFERENCE_NAMES or text.lower().endswith(".csv"):
        return text
    raise argparse.ArgumentTypeError(
        f"--reference must be one of {', '.join(REFERENCE_NAMES)} or a FILE.csv, got {text!r}")


def syntax(parse):
    """An argparse type from a parser that raises ValueError (its message kept)."""
    def wrapped(text: str):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    wrapped.__name__ = parse.__name__
    return wrapped


def gain_item(text: str) -> tuple[str, str, Any]:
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


# --------------------------------------------------------------------------------------------
# Output helpers


def flight_output(path: Path, status: str) -> Path:
    """Where an output of a flight that ended with ``status`` is written: ``path``, unless the
    flight did not complete and a file is already there; then beside it, ``NAME.STATUS.EXT``
    (e.g. ``flight.diverged.rrd``), so a failed run never replaces an existing result."""
    if status == "completed" or not path.exists():
        return path
    return path.with_name(f"{path.stem}.{status}{path.suffix}")


def write_rrd(log: FlightLog, plant: Any, path: Path, video: Any = None) -> None:
    """Write ``log`` to the Rerun file ``path`` with ``plant``'s rotor geometry and model (if
    it has them) and a recorded ``video`` (`tiltquad.video.EncodedVideo`, or None); imports
    Rerun."""
    from ..rerun_log import write_rrd as write

    write(log, path, getattr(plant, "geometry", None),
          model=getattr(plant, "render_model", None), video=video)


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


def report_stop(log: FlightLog) -> None:
    """Tell the standard error when and why a flight stopped early (nothing if it
    completed)."""
    if log.status != "completed":
        print(f"tiltquad: flight {log.status} at t = {log.duration_s:.3f} s: {log.message}",
              file=sys.stderr)


def notable(event: tuple[float, str, str]) -> bool:
    """Events worth a line on the terminal: faults, detections, the governor's changes,
    errors, the saturation summary, the exit (the saturation changes themselves are in the
    log)."""
    t, level, text = event
    return (level == "ERROR" or text.startswith(("fault", "exit", "gust", "detector",
                                                  "governor"))
            or text.startswith("allocation saturated in"))
