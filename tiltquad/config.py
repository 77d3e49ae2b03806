"""A run as a config: `RunConfig` holds everything one flight needs (plant, controller,
reference, initial conditions, the uncertainty of Tables 1-2, sensor noise, gusts, faults, gain
overrides), as one JSON document; `build` makes the flight's objects from it and `run` flies it.

    config = RunConfig(plant="paper", controller="anc", duration=5.0, seed=3)
    log, metrics = run(config)
    Path("run.json").write_text(config.to_json())      # tiltquad fly --config run.json

The same config gives the same flight: `tiltquad fly` builds its flight from a RunConfig (its
options map onto the fields), writes it into ``--metrics`` (key ``config``) and into the .rrd,
and ``tiltquad fly --config RUN.json`` replays it; every run of a campaign
(`tiltquad.campaign`) is one. The uncertainty scales multiply the mean and amplitude of the
time-varying parameters of Tables 1 and 2 (`tiltquad.uncertainty`: 1 is the paper's, 0 none).
docs/campaigns.md lists the fields and the JSON form.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from . import faults as _faults
from .cli.common import (
    FAULT_LIFT_FLOOR,
    GAIN_GROUPS,
    INTEGRATOR_NAMES,
    PLANTS,
    REFERENCE_NAMES,
    VARIANT_NAMES,
)
from .control import CONTROLLERS
from .control.gains import RotationalGains, TranslationalGains

__all__ = [
    "FAULT_KINDS", "FORMAT", "ConfigError", "Flight", "RunConfig", "build", "fly",
    "make_plant", "run", "run_metrics", "scaled_uncertainty",
]

#: Version of the JSON document (`RunConfig.to_json`, key ``format``).
FORMAT = 1
#: Fault kinds of `RunConfig.faults` ("KIND SPEC"): each KIND is the `tiltquad fly` option
#: ``--KIND SPEC`` and names the `tiltquad.faults` function that reads SPEC. A new kind of
#: fault is one entry here (and its option in `tiltquad.cli`).
FAULT_KINDS = {"fail-rotor": "parse_rotor_failure", "degrade-rotor": "parse_rotor_degradation",
               "stuck-servo": "parse_stuck_joint"}


class ConfigError(ValueError):
    """A bad field of a run config: ``key`` (the field, e.g. ``"xi0"`` or ``"faults[1]"``) and
    a one-line ``detail``; ``str()`` is ``"KEY: DETAIL"``."""

    def __init__(self, key: str, detail: str) -> None:
        super().__init__(f"{key}: {detail}")
        self.key, self.detail = key, detail


# --------------------------------------------------------------------------------------------
# Field checks (each returns the normalised value or raises ConfigError naming the field)


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _float(key: str, v: Any, *, low: float | None = None, positive: bool = False,
           what: str = "a number") -> float:
    if not _is_number(v) or not math.isfinite(float(v)):
        raise ConfigError(key, f"must be {what}, got {v!r}")
    v = float(v)
    if positive and not v > 0:
        raise ConfigError(key, f"must be > 0, got {v!r}")
    if low is not None and v < low:
        raise ConfigError(key, f"must be >= {low:g}, got {v!r}")
    return v


def _optional_float(key: str, v: Any, **kw: Any) -> float | None:
    return None if v is None else _float(key, v, **kw)


def _choice(key: str, v: Any, choices: tuple[str, ...]) -> str:
    if v not in choices:
        raise ConfigError(key, f"must be one of {', '.join(choices)}, got {v!r}")
    return v


def _vector3(key: str, v: Any) -> tuple[float, float, float]:
    if isinstance(v, str) or not hasattr(v, "__len__") or len(v) != 3:
        raise ConfigError(key, f"must be 3 finite numbers, got {v!r}")
    return tuple(_float(key, x, what="3 finite numbers") for x in v)  # type: ignore[return-value]


def _strings(key: str, v: Any) -> tuple[str, ...]:
    if isinstance(v, str) or not isinstance(v, (list, tuple)):
        raise ConfigError(key, f"must be a list of strings, got {v!r}")
    out = []
    for i, item in enumerate(v):
        if not isinstance(item, str) or not item.strip():
            raise ConfigError(f"{key}[{i}]", f"must be a non-empty string, got {item!r}")
        out.append(" ".join(item.split()))
    return tuple(out)


def _sensor_noise(v: Any) -> tuple[float, ...] | None:
    """None, 2 or 4 sigmas (eta rad, xi m[, eta_dot rad/s, xi_dot m/s]) or the CLI text."""
    if v is None:
        return None
    if isinstance(v, str):
        try:
            _faults.parse_sensor_noise(v)
        except ValueError as exc:
            raise ConfigError("sensor_noise", str(exc)) from None
        return tuple(float(p) for p in v.split(","))
    if not isinstance(v, (list, tuple)) or len(v) not in (2, 4):
        raise ConfigError("sensor_noise", "must be 2 or 4 standard deviations [eta (rad), xi "
                          f"(m)[, eta_dot (rad/s), xi_dot (m/s)]] or null, got {v!r}")
    return tuple(_float("sensor_noise", x, low=0.0, what="standard deviations >= 0")
                 for x in v)


def _gains(v: Any) -> tuple[tuple[str, Any], ...]:
    """``{"GROUP.NAME": value}`` (or pairs) -> sorted pairs; K gains as 3 floats, nodes int;
    the ranges checked by the gain dataclasses."""
    items = v.items() if isinstance(v, dict) else v
    try:
        pairs = [(k, val) for k, val in items]
    except (TypeError, ValueError):
        raise ConfigError("gains", f"must be a table of GROUP.NAME = value, got {v!r}") from None
    names = [f.name for f in dataclasses.fields(RotationalGains)]
    out: dict[str, Any] = {}
    for key, value in pairs:
        group, _, name = str(key).partition(".")
        where = f"gains.{key}"
        if group not in GAIN_GROUPS or name not in names:
            raise ConfigError(where, f"unknown gain; GROUP is rot or tra and NAME one of "
                              f"k1..k6, {', '.join(names[6:])}")
        if name.startswith("k"):
            vals = list(value) if isinstance(value, (list, tuple)) else [value]
            if len(vals) not in (1, 3):
                raise ConfigError(where, f"must be 1 or 3 numbers (the diagonal of K), got "
                                  f"{value!r}")
            vals = [_float(where, x, what="numbers") for x in vals]
            out[key] = tuple(vals * 3 if len(vals) == 1 else vals)
        elif name == "nodes":
            if not (_is_number(value) and float(value) == int(value)):
                raise ConfigError(where, f"must be an integer >= 2, got {value!r}")
            out[key] = int(value)
        else:
            out[key] = _float(where, value)
    for group, cls in GAIN_GROUPS.items():
        overrides = {k.partition(".")[2]: x for k, x in out.items() if k.startswith(group + ".")}
        if overrides:
            try:
                cls(**overrides)
            except (TypeError, ValueError) as exc:
                raise ConfigError("gains", str(exc)) from None
    return tuple(sorted(out.items()))


def _windows(v: Any) -> tuple[tuple[float, float], ...]:
    """``[[a, b], ...]`` or ``["A-B", ...]`` (s) -> pairs with 0 <= a < b."""
    if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)):
        raise ConfigError("windows", f"must be a list of [a, b] pairs or 'A-B' strings (s), got "
                          f"{v!r}")
    out = []
    for i, w in enumerate(v):
        key = f"windows[{i}]"
        if isinstance(w, str):
            head, sep, tail = w.partition("-")
            try:
                w = (float(head), float(tail)) if sep else None
            except ValueError:
                w = None
            if w is None:
                raise ConfigError(key, f"expected A-B (s), e.g. 12-20, got {v[i]!r}")
        if not isinstance(w, (list, tuple)) or len(w) != 2:
            raise ConfigError(key, f"expected [a, b] (s), got {w!r}")
        a, b = (_float(key, x, low=0.0, what="times >= 0 s") for x in w)
        if not b > a:
            raise ConfigError(key, f"the end must be after the start, got [{a:g}, {b:g}]")
        out.append((a, b))
    return tuple(out)


def _parse_fault(text: str) -> Any:
    """``"KIND SPEC"`` -> the `tiltquad.faults` fault (ValueError with a one-line message)."""
    kind, _, spec = text.partition(" ")
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault kind {kind!r}; expected 'KIND SPEC' with KIND one of "
                         f"{', '.join(FAULT_KINDS)}, e.g. 'fail-rotor 2@10'")
    return getattr(_faults, FAULT_KINDS[kind])(spec.strip())


# --------------------------------------------------------------------------------------------
# The config


@dataclass(frozen=True)
class RunConfig:
    """Everything one flight needs; frozen, checked when made (`ConfigError` naming the field).

    Attributes:
        plant: ``"mujoco"`` (the MJCF model through the allocator) or ``"paper"`` (eq. 3).
        variant: MuJoCo model variant, ``"realistic"`` (default on the MuJoCo plant) or
            ``"ideal"``; None on the paper plant.
        integrator: MuJoCo plant: the physics integrator (`tiltquad.model.INTEGRATORS`; None:
            the model's, RK4); None on the paper plant.
        model: path of an MJCF file of the vehicle (None: the package's model).
        controller: ``"aftnc"`` or ``"anc"``.
        reference: ``"paper"``, ``"hover"``, ``"figure8"``, ``"yaw-spin"`` or a path ending in
            .csv (`tiltquad.references.reference_from_name`).
        duration: simulated time, s, > 0.
        dt: control period, s, > 0 (on the MuJoCo plant a multiple of the physics step).
        seed: integer >= 0: the RBF centres and the sensor noise.
        xi0: initial position, m, (3,). eta0: initial ZYX Euler angles, rad, (3,).
        inertia_scale, rot_damping_scale, trans_damping_scale: factors >= 0 on the
            time-varying inertia, rotational and translational damping of Tables 1-2 (1: the
            paper's, 0: none); `scaled_uncertainty`.
        sensor_noise: None, or 2 or 4 standard deviations (eta rad, xi m[, eta_dot rad/s,
            xi_dot m/s]) of the noise on the state the controller sees.
        gusts: gusts in the syntax of ``tiltquad fly --gust``, ``"FX,FY,FZ@T0-T1"`` (N, s).
        faults: ``"KIND SPEC"``, KIND a `FAULT_KINDS` key and SPEC the syntax of ``tiltquad
            fly --KIND``: ``"fail-rotor 2@10"`` (known at once), ``"fail-rotor 2@10:silent"``
            (only the detector can find it), ``"degrade-rotor 3@10:0.5"`` (half its thrust
            left, unannounced), ``"stuck-servo push3@5"``.
        gains: overrides of Tables 1-2 as (``"GROUP.NAME"``, value) pairs, sorted (JSON: a
            table); K gains 3 numbers, ``nodes`` an integer (``tiltquad fly --gain``).
        lift_floor: the allocator's lift floor, multiples of m g (MuJoCo plant; 0: off; None:
            1.1 with a rotor failure, else off).
        governor: the reference governor (`tiltquad.resilience.governor`; MuJoCo plant): True
            on, False off, None (default) on with a rotor fault (``fail-rotor`` or
            ``degrade-rotor``), else off.
        detector: the fault detector (`tiltquad.resilience.detector`; MuJoCo plant): True on,
            False off, None (default) on with an unannounced rotor fault (``fail-rotor
            I@T:silent`` or ``degrade-rotor``), else off.
        log_window: keep only the last ``log_window`` s of the log (None: all).
        windows: extra tracking windows [a, b] s of the metrics (`run_metrics`).
    """

    plant: str = "mujoco"
    variant: str | None = None
    integrator: str | None = None
    model: str | None = None
    controller: str = "aftnc"
    reference: str = "paper"
    duration: float = 20.0
    dt: float = 1e-3
    seed: int = 0
    xi0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    eta0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia_scale: float = 1.0
    rot_damping_scale: float = 1.0
    trans_damping_scale: float = 1.0
    sensor_noise: tuple[float, ...] | None = None
    gusts: tuple[str, ...] = ()
    faults: tuple[str, ...] = ()
    gains: tuple[tuple[str, Any], ...] = ()
    lift_floor: float | None = None
    governor: bool | None = None
    detector: bool | None = None
    log_window: float | None = None
    windows: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        put("plant", _choice("plant", self.plant, PLANTS))
        variant = self.variant
        if variant is not None:
            _choice("variant", variant, VARIANT_NAMES)
            if self.plant == "paper":
                raise ConfigError("variant", "needs the MuJoCo plant (the paper plant is the "
                                  "rigid-body model of eq. 3)")
        put("variant", "realistic" if variant is None and self.plant == "mujoco" else variant)
        if self.integrator is not None:
            _choice("integrator", self.integrator, INTEGRATOR_NAMES)
            if self.plant == "paper":
                raise ConfigError("integrator", "needs the MuJoCo plant (the paper plant "
                                  "integrates eq. 3 with its own RK4 step)")
        if self.model is not None:
            if not isinstance(self.model, (str, Path)) or not str(self.model).strip():
                raise ConfigError("model", f"must be the path of an MJCF file, got "
                                  f"{self.model!r}")
            put("model", str(self.model))
        put("controller", _choice("controller", self.controller, CONTROLLERS))
        ref = self.reference
        if not isinstance(ref, (str, Path)) or not (
                str(ref) in REFERENCE_NAMES or str(ref).lower().endswith(".csv")):
            raise ConfigError("reference", f"must be one of {', '.join(REFERENCE_NAMES)} or a "
                              f"FILE.csv, got {ref!r}")
        put("reference", str(ref))
        put("duration", _float("duration", self.duration, positive=True,
                               what="a number of seconds"))
        put("dt", _float("dt", self.dt, positive=True, what="a number of seconds"))
        s = self.seed
        if not (isinstance(s, numbers.Integral) and not isinstance(s, bool) and s >= 0):
            raise ConfigError("seed", f"must be an integer >= 0, got {s!r}")
        put("seed", int(s))
        put("xi0", _vector3("xi0", self.xi0))
        put("eta0", _vector3("eta0", self.eta0))
        for name in ("inertia_scale", "rot_damping_scale", "trans_damping_scale"):
            put(name, _float(name, getattr(self, name), low=0.0, what="a factor >= 0"))
        put("sensor_noise", _sensor_noise(self.sensor_noise))
        put("gusts", _strings("gusts", self.gusts))
        for i, g in enumerate(self.gusts):
            try:
                _faults.parse_gust(g)
            except ValueError as exc:
                raise ConfigError(f"gusts[{i}]", str(exc)) from None
        put("faults", _strings("faults", self.faults))
        for i, f in enumerate(self.faults):
            try:
                _parse_fault(f)
            except ValueError as exc:
                raise ConfigError(f"faults[{i}]", str(exc)) from None
        put("gains", _gains(self.gains))
        put("lift_floor", _optional_float("lift_floor", self.lift_floor, low=0.0,
                                          what="a multiple of the weight m g"))
        if self.lift_floor is not None and self.plant == "paper":
            raise ConfigError("lift_floor", "needs the MuJoCo plant (the paper plant has no "
                              "allocator)")
        for name in ("governor", "detector"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, bool):
                raise ConfigError(name, f"must be true, false or null (the default), got {v!r}")
            if v and self.plant == "paper":
                raise ConfigError(name, "needs the MuJoCo plant (it acts on the allocator)")
        put("log_window", _optional_float("log_window", self.log_window, positive=True,
                                          what="a number of seconds"))
        put("windows", _windows(self.windows))

    # ---- JSON

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready document: ``format`` and every field (tuples as lists, ``gains`` as
        a table)."""
        out: dict[str, Any] = {"format": FORMAT}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "gains":
                value = {k: list(v) if isinstance(v, tuple) else v for k, v in value}
            elif f.name == "windows":
                value = [list(w) for w in value]
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    def to_json(self, indent: int | None = 2) -> str:
        """The config as a JSON document (floats written exactly: they read back the same)."""
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        """The config of a `to_dict` document; missing fields take their defaults.

        Raises:
            ConfigError: an unknown key, a ``format`` this version does not read, or a bad
                value (one line naming the key).
        """
        if not isinstance(data, dict):
            raise ConfigError("config", f"must be a JSON object, got {type(data).__name__}")
        data = dict(data)
        fmt = data.pop("format", FORMAT)
        if fmt != FORMAT:
            raise ConfigError("format", f"this version reads format {FORMAT}, got {fmt!r}")
        names = [f.name for f in dataclasses.fields(cls)]
        for key in data:
            if key not in names:
                raise ConfigError(str(key), f"unknown key; the keys are format, "
                                  f"{', '.join(names)}")
        return cls(**data)

    @classmethod
    def from_json(cls, text: str) -> RunConfig:
        """The config of a JSON document (`to_json`); ConfigError as `from_dict`, or for text
        that is not JSON."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError("config", f"not a JSON document: {exc}") from None
        return cls.from_dict(data)

    @property
    def id(self) -> str:
        """A stable name of this config: 12 hex digits of the SHA-256 of its canonical JSON
        (the same config, the same id, on any machine)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def replace(self, **changes: Any) -> RunConfig:
        """A copy with ``changes`` (checked again)."""
        return dataclasses.replace(self, **changes)

    def fault_schedule(self) -> Any:
        """The `tiltquad.faults.FaultSchedule` of the faults, the gusts and the sensor noise,
        in that order."""
        items = [_parse_fault(f) for f in self.faults] + [_faults.parse_gust(g)
                                                           for g in self.gusts]
        if self.sensor_noise is not None:
            n = self.sensor_noise
            items.append(_faults.SensorNoise(eta=n[0], xi=n[1]) if len(n) == 2 else
                         _faults.SensorNoise(eta=n[0], xi=n[1], eta_dot=n[2], xi_dot=n[3]))
        return _faults.FaultSchedule(tuple(items))

    def gain_objects(self) -> tuple[RotationalGains | None, TranslationalGains | None]:
        """The rotational and translational gains with the overrides (None: the paper's)."""
        out = []
        for group, cls in GAIN_GROUPS.items():
            overrides = {k.partition(".")[2]: v for k, v in self.gains
                         if k.startswith(group + ".")}
            out.append(cls(**overrides) if overrides else None)
        return out[0], out[1]


# --------------------------------------------------------------------------------------------
# Building and flying


def scaled_uncertainty(inertia: float = 1.0, rot_damping: float = 1.0,
                       trans_damping: float = 1.0) -> Any:
    """The time-varying parameters of Tables 1-2 with the mean and amplitude of the inertia
    variation, the rotational and the translational damping multiplied by the three factors
    (dimensionless, >= 0); None (the plants' default, Tables 1-2) when all three are 1."""
    from .uncertainty import Sinusoids, Uncertainty

    if inertia == rot_damping == trans_damping == 1.0:
        return None

    def scaled(s: Sinusoids, k: float) -> Sinusoids:
        return Sinusoids(mean=tuple(k * m for m in s.mean),
                         amplitude=tuple(k * a for a in s.amplitude), omega=s.omega,
                         phase=s.phase)

    base = Uncertainty()
    return Uncertainty(inertia_variation=scaled(base.inertia_variation, inertia),
                       rot_damping=scaled(base.rot_damping, rot_damping),
                       trans_damping=scaled(base.trans_damping, trans_damping))


def _key(key: str, item: str | None = None) -> str:
    """How a bad value is named by default: the field (and the item of a list field)."""
    return key if item is None else f"{key} {item!r}"


#: ``label(key, item=None)``: the name of a field in an error message (`build`).
Label = Callable[..., str]


#: Compiled MuJoCo models by (path, its modification time, scene, variant), so that the runs
#: of a campaign in one worker process compile each model once: a plant steps the model's
#: physics-only twin and leaves the model itself untouched (`tiltquad.plants.MujocoPlant`,
#: ``physics_only=True``). At most `_MODELS_KEPT`.
_MODELS: dict[tuple[Any, ...], Any] = {}
_MODELS_KEPT = 8


def _compiled_model(config: RunConfig) -> tuple[Any, tuple[Any, ...]]:
    """The compiled MuJoCo model of ``config`` (from `_MODELS` or `tiltquad.model.load_model`)
    and its key."""
    from .model import load_model

    path = config.model
    scene = config.plant == "mujoco" and path is None
    variant = None if config.plant == "paper" else config.variant
    stamp = os.stat(path).st_mtime_ns if path is not None and os.path.isfile(path) else None
    key = (path, stamp, scene, variant)
    model = _MODELS.get(key)
    if model is None:
        model = load_model(path, scene=scene, variant=variant)
        if len(_MODELS) >= _MODELS_KEPT:
            _MODELS.clear()
        _MODELS[key] = model
    return model, key


def make_plant(config: RunConfig, lift_floor: float | None = None,
               label: Label = _key) -> tuple[Any, Any]:
    """The plant of ``config`` and its allocator (None on the paper plant), with a lift floor
    of ``lift_floor`` times the weight m g (0 or None: none). Mass, inertia and every actuator
    number come from the compiled MuJoCo model.

    Raises:
        ValueError: a missing or invalid model, or a control period that is not a multiple of
            the model's physics step (one line, the field named by ``label``).
    """
    try:
        mj_model, key = _compiled_model(config)
    except (OSError, ValueError) as exc:  # FileNotFoundError, a file that does not compile
        raise ValueError(f"{label('model')}: {exc}") from None
    uncertainty = scaled_uncertainty(config.inertia_scale, config.rot_damping_scale,
                                     config.trans_damping_scale)
    if config.plant == "paper":
        from .model import vehicle_params
        from .plants import PaperPlant

        try:
            params = vehicle_params(mj_model)
        except ValueError as exc:
            raise ValueError(f"{label('model')}: {exc}") from None
        return PaperPlant(params, uncertainty, dt=config.dt, xi0=config.xi0,
                          eta0=config.eta0), None
    from .allocation import Allocator
    from .plants import MujocoPlant

    h, dt = float(mj_model.opt.timestep), config.dt
    ratio = dt / h
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise ValueError(f"{label('dt')} {dt:g} s must be a positive integer multiple of the "
                         f"model's physics step {h:g} s")
    try:
        plant = MujocoPlant(model=mj_model, dt=dt, physics_only=True, uncertainty=uncertainty,
                            xi0=config.xi0, eta0=config.eta0, integrator=config.integrator)
        if plant.model is mj_model:  # no physics-only twin: the plant steps (changes) it
            _MODELS.pop(key, None)
        weight = plant.params.mass * math.hypot(*plant.params.gravity)
        return plant, Allocator(plant.model, lift_floor=(lift_floor or 0.0) * weight or None)
    except ValueError as exc:  # e.g. a model without the tiltquad's rotors or free joint
        raise ValueError(f"{label('model')}: {exc}") from None


class Flight(NamedTuple):
    """The objects of one flight (`build`): plant, allocator (None on the paper plant),
    controller, reference, faults (`tiltquad.faults.FaultSchedule`) and the config."""

    plant: Any
    allocator: Any
    controller: Any
    reference: Any
    faults: Any
    config: RunConfig
    governor: Any = None  # `tiltquad.resilience.GovernorSettings` or None
    detector: Any = None  # `tiltquad.resilience.DetectorSettings` or None


def rotor_fault_defaults(config: RunConfig, schedule: Any) -> tuple[bool, bool]:
    """(governor, detector) of ``config``: its fields, or where None the defaults
    (`RunConfig`: the governor on with a rotor fault on the MuJoCo plant, the detector with an
    unannounced one)."""
    mujoco = config.plant == "mujoco"
    failures = schedule.of_type(_faults.RotorFailure)
    degradations = schedule.of_type(_faults.RotorDegradation)
    governor = config.governor
    if governor is None:
        governor = mujoco and bool(failures or degradations)
    detector = config.detector
    if detector is None:
        detector = mujoco and (any(f.silent for f in failures) or bool(degradations))
    return governor, detector


def _fault_label(label: Label, config: RunConfig, index: int) -> str:
    n_faults, n_gusts = len(config.faults), len(config.gusts)
    if index < n_faults:
        return label("faults", config.faults[index])
    if index < n_faults + n_gusts:
        return label("gusts", config.gusts[index - n_faults])
    return label("sensor_noise")


def build(config: RunConfig, label: Label = _key) -> Flight:
    """Make the plant, allocator, controller, reference and faults of ``config``, checking
    what needs them (the model, the control period, the reference file, the log size, the
    faults against the plant and the duration) before anything flies.

    ``label(key, item=None)`` names a field in the messages (default: the field itself;
    `tiltquad fly` names its options).

    Raises:
        ValueError: one line naming the bad field.
    """
    from .control import make_controller
    from .references import reference_from_name
    from .sim import log_rows

    schedule = config.fault_schedule()
    floor = config.lift_floor
    if floor is None and config.plant == "mujoco" and schedule.of_type(
            (_faults.RotorFailure, _faults.RotorDegradation)):
        floor = FAULT_LIFT_FLOOR  # the default with a rotor fault; none otherwise
    plant, allocator = make_plant(config, floor, label)
    try:
        reference = reference_from_name(config.reference)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{label('reference')}: {exc}") from None
    try:  # too short for one step, or a log too big for this machine
        log_rows(config.duration, plant.dt, config.log_window)
    except ValueError as exc:
        raise ValueError(f"{label('duration')}: {exc}") from None
    rot, tra = config.gain_objects()
    controller = make_controller(config.controller, plant.params, dt=plant.dt,
                                 seed=config.seed, rotational_gains=rot,
                                 translational_gains=tra)
    for i, fault in enumerate(schedule.faults):
        try:
            _faults.FaultSchedule.of(fault).check(plant, allocator, config.duration)
        except ValueError as exc:
            raise ValueError(f"{_fault_label(label, config, i)}: {exc}") from None
    from .resilience import DetectorSettings, GovernorSettings

    governor, detector = rotor_fault_defaults(config, schedule)
    return Flight(plant, allocator, controller, reference, schedule, config,
                  GovernorSettings() if governor else None,
                  DetectorSettings() if detector else None)


def run_metrics(log: Any, config: RunConfig) -> dict[str, Any]:
    """The metrics of a flight of ``config``: `tiltquad.metrics.flight_metrics` and, for each
    extra window of ``config.windows``, `tiltquad.metrics.window_metrics`."""
    from .metrics import flight_metrics, window_metrics

    m = flight_metrics(log)
    if config.windows:
        m.update(window_metrics(log, config.windows))
    return m


def fly(flight: Flight, *, progress: Callable[[int], None] | None = None, hook: Any = None,
        hook_every: int = 1) -> Any:
    """Fly a `build` result: its `tiltquad.sim.FlightLog`. ``progress(k)`` and
    ``hook(plant, k)`` as in `tiltquad.sim.simulate`."""
    from .sim import simulate

    config = flight.config
    return simulate(flight.plant, flight.controller, config.duration,
                    reference=flight.reference, allocator=flight.allocator, seed=config.seed,
                    plant_name=config.plant, progress=progress, faults=flight.faults,
                    log_window=config.log_window, hook=hook, hook_every=hook_every,
                    governor=flight.governor, detector=flight.detector)


def run(config: RunConfig, *, progress: Callable[[int], None] | None = None,
        hook: Any = None, hook_every: int = 1) -> tuple[Any, dict[str, Any]]:
    """Fly ``config``: its `tiltquad.sim.FlightLog` and metrics (`run_metrics`)."""
    log = fly(build(config), progress=progress, hook=hook, hook_every=hook_every)
    return log, run_metrics(log, config)
