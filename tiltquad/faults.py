"""Fault injection: what can go wrong in a flight, when, and how the run is told.

A `FaultSchedule` lists faults, each a frozen dataclass with its start time; pass it to
``tiltquad.sim.simulate(..., faults=...)`` or build it from the command line
(``tiltquad fly --fail-rotor 2@10 --stuck-servo push3@5 --sensor-noise 0.002,0.005
--gust 3,0,0@4-6``). Faults act from the first control step k with t_k = k dt >= their time and
are logged as events (t, "WARN", text) in ``FlightLog.events``.

* `RotorFailure` (rotor i, 1-based like the MJCF names ``thrust1..4``): from t on the rotor
  produces no thrust. Known (the default): the plant forces its thrust command and its lagged
  thrust to 0 and stops its motor (`tiltquad.plants.MujocoPlant.fail_rotor`; a failed motor,
  reported at once by its controller) and the allocator is told: ``allocate(..., failed={i -
  1})`` re-allocates over the healthy rotors. ``silent=True``: the propeller is lost, the motor
  spins on as commanded (`tiltquad.plants.MujocoPlant.degrade_rotor` to 0) and nobody is told:
  only the fault detector (`tiltquad.resilience.detector`) can find it and tell the allocator.
* `RotorDegradation` (rotor i, fraction K in [0, 1)): from t on the rotor produces K times the
  thrust of its spin speed (a damaged propeller), unknown to the allocator; the controller's
  adaptation is the answer to it.
* `StuckJoint` (``servo{i}`` or ``push{i}``): from t on the hinge's position actuator holds the
  angle the joint had at t (`tiltquad.plants.MujocoPlant.stick_joint`). The allocator is not
  told (its API has no stuck-joint input); the controller sees the effect through the state.
* `SensorNoise`: zero-mean Gaussian noise, independent per component and per step, added to the
  state the controller sees (eta in rad, eta_dot in rad/s, xi in m, xi_dot in m/s); the plant,
  the log's state columns and the exit checks keep the true state. Seeded: the same seed gives
  the same noise.
* `Gust`: a constant extra force (world frame, N) at the core body's centre of mass over
  [t0, t1), through MuJoCo's ``xfrc_applied``
  (`tiltquad.plants.MujocoPlant.set_external_force`). Overlapping gusts add.

Rotor failures, stuck joints and gusts need the MuJoCo plant (the paper plant of eq. (3) takes a
body wrench and has neither rotors nor an external-force input); `FaultSchedule.check` says so
before a run starts. The ``parse_*`` functions read the command-line syntax and raise ValueError
with a one-line message naming the syntax.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np

__all__ = [
    "Fault", "FaultSchedule", "Gust", "RotorDegradation", "RotorFailure", "SensorNoise",
    "StuckJoint", "parse_gust", "parse_rotor_degradation", "parse_rotor_failure",
    "parse_sensor_noise", "parse_stuck_joint",
]

_JOINT = re.compile(r"(servo|push)([1-9][0-9]*)")
#: Offset of the noise generator's seed sequence, so the noise stream differs from any other
#: stream seeded with the same user seed (the RBF centres).
NOISE_STREAM = 6


def _time(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise ValueError(f"{what} must be a number of seconds, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{what} must be a finite time >= 0 s, got {value!r}")
    return value


def _sigma(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise ValueError(f"{what} must be a number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{what} must be a finite standard deviation >= 0, got {value!r}")
    return value


def _rotor(r: Any, what: str) -> int:
    if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or r < 1:
        raise ValueError(f"{what} must be an integer >= 1 (1-based), got {r!r}")
    return int(r)


@dataclass(frozen=True)
class RotorFailure:
    """Rotor ``rotor`` (1-based: MJCF ``thrust{rotor}``) produces no thrust from ``t`` (s) on;
    known to the flight at once, or ``silent`` (a lost propeller nobody reports: module
    docstring).

    Raises:
        ValueError: ``rotor`` is not an integer >= 1, ``t`` is not a finite time >= 0, or
            ``silent`` is not a bool.
    """

    rotor: int
    t: float
    silent: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotor", _rotor(self.rotor, "RotorFailure.rotor"))
        object.__setattr__(self, "t", _time(self.t, "RotorFailure.t"))
        if not isinstance(self.silent, (bool, np.bool_)):
            raise ValueError(f"RotorFailure.silent must be True or False, got {self.silent!r}")
        object.__setattr__(self, "silent", bool(self.silent))

    @property
    def start(self) -> float:
        return self.t

    def describe(self) -> str:
        if self.silent:
            return f"rotor {self.rotor} lost its propeller (no thrust; not announced)"
        return f"rotor {self.rotor} failed (no thrust)"


@dataclass(frozen=True)
class RotorDegradation:
    """Rotor ``rotor`` (1-based) produces only ``fraction`` of its thrust from ``t`` (s) on,
    unknown to the allocator (a damaged propeller).

    Raises:
        ValueError: ``rotor`` is not an integer >= 1, ``t`` not a finite time >= 0, or
            ``fraction`` not a number in [0, 1).
    """

    rotor: int
    t: float
    fraction: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotor", _rotor(self.rotor, "RotorDegradation.rotor"))
        object.__setattr__(self, "t", _time(self.t, "RotorDegradation.t"))
        k = self.fraction
        if isinstance(k, bool) or not isinstance(k, (int, float, np.number)) or not (
                math.isfinite(k) and 0.0 <= k < 1.0):
            raise ValueError(f"RotorDegradation.fraction must be a number in [0, 1), got {k!r}")
        object.__setattr__(self, "fraction", float(k))

    @property
    def start(self) -> float:
        return self.t

    def describe(self) -> str:
        return (f"rotor {self.rotor} degraded to {100 * self.fraction:g} % of its thrust "
                "(not announced)")


@dataclass(frozen=True)
class StuckJoint:
    """Hinge ``joint`` (``"servo{i}"`` or ``"push{i}"``, 1-based) holds, from ``t`` (s) on, the
    angle it had at ``t``.

    Raises:
        ValueError: ``joint`` is not servoN / pushN, or ``t`` is not a finite time >= 0.
    """

    joint: str
    t: float

    def __post_init__(self) -> None:
        if not isinstance(self.joint, str) or not _JOINT.fullmatch(self.joint):
            raise ValueError(
                f"StuckJoint.joint must be servoN or pushN (N = 1, 2, ...), got {self.joint!r}"
            )
        object.__setattr__(self, "t", _time(self.t, "StuckJoint.t"))

    @property
    def kind(self) -> str:
        """``"servo"`` or ``"push"``."""
        return _JOINT.fullmatch(self.joint).group(1)  # type: ignore[union-attr]

    @property
    def rotor(self) -> int:
        """The rotor group (1-based)."""
        return int(_JOINT.fullmatch(self.joint).group(2))  # type: ignore[union-attr]

    @property
    def start(self) -> float:
        return self.t

    def describe(self) -> str:
        return f"joint {self.joint} stuck"


@dataclass(frozen=True)
class SensorNoise:
    """Gaussian noise on the state the controller sees, for the whole flight.

    Attributes:
        eta: standard deviation on the Euler angles, rad.
        xi: standard deviation on the position, m.
        eta_dot: on the Euler rates, rad/s (default: the number given for ``eta``).
        xi_dot: on the velocity, m/s (default: the number given for ``xi``).
        seed: seed of the noise generator; None: the seed of the run (``simulate(seed=...)``,
            ``tiltquad fly --seed``).

    Raises:
        ValueError: a standard deviation is negative or not finite, or the seed is not an
            integer >= 0.
    """

    eta: float = 0.0
    xi: float = 0.0
    eta_dot: float | None = None
    xi_dot: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("eta", "xi"):
            object.__setattr__(self, name, _sigma(getattr(self, name), f"SensorNoise.{name}"))
        for name, base in (("eta_dot", "eta"), ("xi_dot", "xi")):
            value = getattr(self, name)
            value = getattr(self, base) if value is None else _sigma(value, f"SensorNoise.{name}")
            object.__setattr__(self, name, value)
        s = self.seed
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, np.integer))
                              or s < 0):
            raise ValueError(f"SensorNoise.seed must be an integer >= 0 or None, got {s!r}")

    @property
    def start(self) -> float:
        return 0.0

    @property
    def sigmas(self) -> np.ndarray:
        """Standard deviations in the order [xi (3), xi_dot (3), eta (3), eta_dot (3)], (12,)."""
        return np.repeat([self.xi, self.xi_dot, self.eta, self.eta_dot], 3)

    def describe(self) -> str:
        return (f"sensor noise sigma eta {self.eta:g} rad, eta_dot {self.eta_dot:g} rad/s, "
                f"xi {self.xi:g} m, xi_dot {self.xi_dot:g} m/s")


@dataclass(frozen=True)
class Gust:
    """A constant extra force ``force`` (world frame, N) at the centre of mass over
    [``t0``, ``t1``) s.

    Raises:
        ValueError: ``force`` is not 3 finite numbers, or not 0 <= t0 < t1 < inf.
    """

    force: tuple[float, float, float]
    t0: float
    t1: float

    def __post_init__(self) -> None:
        try:
            f = tuple(float(v) for v in self.force)
        except (TypeError, ValueError):
            raise ValueError(f"Gust.force must be 3 numbers (N), got {self.force!r}") from None
        if len(f) != 3 or not all(map(math.isfinite, f)):
            raise ValueError(f"Gust.force must be 3 finite numbers (N), got {self.force!r}")
        object.__setattr__(self, "force", f)
        t0, t1 = _time(self.t0, "Gust.t0"), _time(self.t1, "Gust.t1")
        if not t1 > t0:
            raise ValueError(f"Gust.t1 must be after Gust.t0, got t0 = {t0:g} s, t1 = {t1:g} s")
        object.__setattr__(self, "t0", t0)
        object.__setattr__(self, "t1", t1)

    @property
    def start(self) -> float:
        return self.t0

    def describe(self) -> str:
        fx, fy, fz = self.force
        return f"gust ({fx:g}, {fy:g}, {fz:g}) N world frame until t = {self.t1:g} s"


Fault = Union[RotorFailure, RotorDegradation, StuckJoint, SensorNoise, Gust]
_FAULT_TYPES = (RotorFailure, RotorDegradation, StuckJoint, SensorNoise, Gust)


@dataclass(frozen=True)
class FaultSchedule:
    """The faults of one flight (any number of each kind; at most one `SensorNoise`).

    ``FaultSchedule((RotorFailure(2, 10.0), Gust((3, 0, 0), 4, 6)))``, or
    ``FaultSchedule.of(RotorFailure(2, 10.0), ...)``.

    Raises:
        ValueError: an item is not a fault, or there is more than one `SensorNoise`.
    """

    faults: tuple[Fault, ...] = field(default=())

    def __post_init__(self) -> None:
        faults = tuple(self.faults)
        for i, f in enumerate(faults):
            if not isinstance(f, _FAULT_TYPES):
                raise ValueError(f"FaultSchedule.faults[{i}] is not a fault: {f!r}")
        if sum(isinstance(f, SensorNoise) for f in faults) > 1:
            raise ValueError("FaultSchedule: at most one SensorNoise")
        object.__setattr__(self, "faults", faults)

    @classmethod
    def of(cls, *faults: Fault) -> FaultSchedule:
        return cls(tuple(faults))

    def __bool__(self) -> bool:
        return bool(self.faults)

    def of_type(self, kind: type) -> tuple[Any, ...]:
        return tuple(f for f in self.faults if isinstance(f, kind))

    @property
    def noise(self) -> SensorNoise | None:
        found = self.of_type(SensorNoise)
        return found[0] if found else None

    def check(self, plant: Any, allocator: Any, duration: float) -> None:
        """Raise ValueError (one line, naming the fault) unless every fault applies to this
        plant and allocator and starts within the flight [0, duration)."""
        for f in self.faults:
            if f.start >= duration:
                raise ValueError(f"{f.describe()} at t = {f.start:g} s: after the end of the "
                                 f"{duration:g} s flight")
            if isinstance(f, SensorNoise):
                continue
            from .plants import ActuatedPlant

            if not isinstance(plant, ActuatedPlant):
                raise ValueError(f"{f.describe()}: needs the MuJoCo plant (the paper plant "
                                 "takes a body wrench: it has no rotors, hinges or external "
                                 "force input)")
            if isinstance(f, (RotorFailure, RotorDegradation)):
                n = plant.geometry.n_rotors
                if f.rotor > n:
                    what = "rotor failure" if isinstance(f, RotorFailure) else \
                        "rotor degradation"
                    raise ValueError(f"{what}: rotor {f.rotor} out of range 1..{n}")
                if allocator is None:
                    raise ValueError(f"{f.describe()}: needs the allocator (the plant's "
                                     "ideal-wrench mode has no rotors)")
            if isinstance(f, StuckJoint) and f.rotor > plant.geometry.n_rotors:
                raise ValueError(f"stuck joint {f.joint}: rotor {f.rotor} out of range "
                                 f"1..{plant.geometry.n_rotors}")


# --------------------------------------------------------------------------------------------
# Command-line syntax


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{what}: {text!r} is not finite")
    return value


def _split_at(text: str, syntax: str) -> tuple[str, str]:
    head, sep, tail = text.partition("@")
    if not sep or not head or not tail:
        raise ValueError(f"expected {syntax}, got {text!r}")
    return head.strip(), tail.strip()


def _rotor_head(head: str, text: str) -> int:
    if not head.isdigit() or int(head) < 1:
        raise ValueError(f"rotor must be an integer >= 1 (1-based), got {head!r} in {text!r}")
    return int(head)


def parse_rotor_failure(text: str) -> RotorFailure:
    """``"I@T"`` (rotor I, 1-based, fails at T s, known at once) or ``"I@T:silent"`` (its
    propeller is lost, nobody is told) -> `RotorFailure`."""
    syntax = "I@T or I@T:silent (rotor 1..4 @ time in s), e.g. 2@10"
    head, tail = _split_at(text, syntax)
    when, colon, kind = tail.partition(":")
    if colon and kind.strip() != "silent":
        raise ValueError(f"expected {syntax}, got {text!r} (unknown kind {kind.strip()!r})")
    return RotorFailure(_rotor_head(head, text),
                        _time(_number(when.strip(), "failure time"), "failure time"),
                        silent=bool(colon))


def parse_rotor_degradation(text: str) -> RotorDegradation:
    """``"I@T:K"`` (rotor I, 1-based, keeps a fraction K in [0, 1) of its thrust from T s on,
    unannounced) -> `RotorDegradation`."""
    syntax = "I@T:K (rotor 1..4 @ time in s : thrust fraction in [0, 1)), e.g. 3@10:0.5"
    head, tail = _split_at(text, syntax)
    when, colon, fraction = tail.partition(":")
    if not colon or not fraction.strip():
        raise ValueError(f"expected {syntax}, got {text!r}")
    k = _number(fraction.strip(), "thrust fraction")
    if not 0.0 <= k < 1.0:
        raise ValueError(f"thrust fraction must be in [0, 1), got {fraction.strip()!r} in "
                         f"{text!r}")
    return RotorDegradation(_rotor_head(head, text),
                            _time(_number(when.strip(), "degradation time"),
                                  "degradation time"), k)


def parse_stuck_joint(text: str) -> StuckJoint:
    """``"NAME@T"`` (NAME servoN or pushN, stuck from T s) -> `StuckJoint`."""
    head, tail = _split_at(text, "NAME@T (servoN or pushN @ time in s), e.g. servo2@5")
    if not _JOINT.fullmatch(head):
        raise ValueError(f"joint must be servoN or pushN (N = 1..4), got {head!r}")
    return StuckJoint(head, _time(_number(tail, "stuck time"), "stuck time"))


def parse_sensor_noise(text: str) -> SensorNoise:
    """``"SIGMA_ANG,SIGMA_POS"`` or ``"SIGMA_ANG,SIGMA_POS,SIGMA_ANG_RATE,SIGMA_VEL"`` (rad, m,
    rad/s, m/s) -> `SensorNoise`."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 4):
        raise ValueError(f"expected SIGMA_ANG,SIGMA_POS[,SIGMA_ANG_RATE,SIGMA_VEL] (rad, m, "
                         f"rad/s, m/s), got {text!r}")
    names = ("SIGMA_ANG", "SIGMA_POS", "SIGMA_ANG_RATE", "SIGMA_VEL")
    values = [_number(p, n) for p, n in zip(parts, names)]
    for value, name in zip(values, names):
        if value < 0:
            raise ValueError(f"{name} must be >= 0, got {value:g}")
    if len(values) == 2:
        return SensorNoise(eta=values[0], xi=values[1])
    return SensorNoise(eta=values[0], xi=values[1], eta_dot=values[2], xi_dot=values[3])


def parse_gust(text: str) -> Gust:
    """``"FX,FY,FZ@T0-T1"`` (world-frame N, from T0 to T1 s) -> `Gust`."""
    syntax = "FX,FY,FZ@T0-T1 (world-frame N @ s-s), e.g. 3,0,0@4-6"
    head, tail = _split_at(text, syntax)
    parts = head.split(",")
    if len(parts) != 3:
        raise ValueError(f"expected {syntax}, got {text!r}")
    force = tuple(_number(p, "gust force") for p in parts)
    # The '-' between the times (not one of an exponent, as in 1e-3).
    cut = next((i for i in range(1, len(tail)) if tail[i] == "-" and tail[i - 1] not in "eE"),
               None)
    if cut is None:
        raise ValueError(f"expected {syntax}, got {text!r}")
    t0, t1 = tail[:cut], tail[cut + 1:]
    return Gust(force, _number(t0, "gust start"), _number(t1, "gust end"))  # type: ignore[arg-type]
