"""A campaign spec: the ``[campaign]`` table of a TOML file, read with `tomllib`, expanded into
the `RunConfig` of every run.

A key's value is fixed (one value for every run), a grid axis (a list of values: the runs are
every combination of the axes) or, with ``samples = N``, a range ``{min = A, max = B}`` drawn
uniformly, N seeded draws shared by every grid combination. docs/campaigns.md has the
vocabulary; every key not given takes the `tiltquad fly` default. Unknown keys and bad values
raise `SpecError` (one line naming the file and the key) before anything runs.
"""

from __future__ import annotations

import itertools
import math
import numbers
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import RunConfig

__all__ = ["KEYS", "RANGE_KEYS", "Campaign", "SpecError", "load_spec", "parse_spec"]

#: The keys of ``[campaign]``, in the order the grid is expanded (the last varies fastest).
KEYS = (
    "name", "plant", "variant", "integrator", "model", "controllers", "reference", "duration",
    "dt",
    "uncertainty_scale", "inertia_scale", "rot_damping_scale", "trans_damping_scale",
    "xi0", "eta0", "sensor_noise", "gusts", "faults", "gains", "lift_floor", "governor",
    "detector", "log_window",
    "windows", "samples", "sample_seed", "seeds",
)
#: Keys that take a range ``{min, max}`` (with ``samples``).
RANGE_KEYS = ("uncertainty_scale", "inertia_scale", "rot_damping_scale",
              "trans_damping_scale", "xi0", "eta0", "lift_floor")
#: Keys that are not a run's field (or not under their own name).
_FIELD = {"controllers": "controller", "seeds": "seed"}
_SCALES = ("inertia_scale", "rot_damping_scale", "trans_damping_scale")
_VECTORS = ("xi0", "eta0")
_META = ("name", "samples", "sample_seed", "windows")
#: Standard metric windows (tiltquad.metrics.WINDOWS), longest last.
_WINDOWS = ((0.0, 2.0), (2.0, 5.0), (5.0, 20.0))


class SpecError(ValueError):
    """A bad campaign spec (one line: the file, the key and what is wrong)."""


@dataclass(frozen=True)
class Range:
    """A uniform range of a key: ``low`` and ``high`` (floats, or 3-tuples for a vector)."""

    low: Any
    high: Any


@dataclass(frozen=True)
class Campaign:
    """A campaign expanded from its spec.

    Attributes:
        path: the spec file. name: the campaign's name (default: the file's stem).
        runs: the `RunConfig` of every run, in order (duplicates dropped).
        labels: per run, the value of each swept key that is not a config column
            (``uncertainty_scale``, a vector as text), keyed by its column name.
        group_by: the columns of the summary's groups: ``controller`` and the swept keys.
        window: the metric window of the summary (``"5_20"``), None if no run is long
            enough for one.
        spec: the ``[campaign]`` table as read.
        duplicates: runs dropped because an earlier run had the same config.
    """

    path: Path
    name: str
    runs: tuple[RunConfig, ...]
    labels: tuple[dict[str, Any], ...]
    group_by: tuple[str, ...]
    window: str | None
    spec: dict[str, Any]
    duplicates: int = 0


def load_spec(path: str | os.PathLike[str]) -> Campaign:
    """Read and expand the campaign spec ``path`` (`parse_spec`); SpecError for a file that
    cannot be read or is not TOML."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise SpecError(f"{p}: cannot read the spec: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{p}: not a TOML file: {exc}") from None
    return parse_spec(data, p)


def _fail(path: Path, key: str, detail: str) -> SpecError:
    return SpecError(f"{path}: campaign.{key}: {detail}")


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _is_vector(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v)


def _path_value(value: Any, base: Path) -> Any:
    """A path relative to the spec's folder, made absolute (a run replays from anywhere)."""
    if isinstance(value, str) and value and not os.path.isabs(value):
        return str((base / value).resolve())
    return value


def _values(key: str, value: Any, base: Path) -> list[Any] | Range:
    """The values of one key: a list of one (fixed) or more (a grid axis), or a Range."""
    if isinstance(value, dict) and key in RANGE_KEYS:
        unknown = set(value) - {"min", "max"}
        if unknown or set(value) != {"min", "max"}:
            raise ValueError("a range is {min = A, max = B}" + (
                f"; unknown key {sorted(unknown)[0]!r}" if unknown else ""))
        low, high = value["min"], value["max"]
        if key in _VECTORS:
            low = [low] * 3 if _is_number(low) else low
            high = [high] * 3 if _is_number(high) else high
            if not (_is_vector(low) and _is_vector(high)):
                raise ValueError("min and max must be numbers or 3 numbers")
            if any(not (math.isfinite(a) and math.isfinite(b) and a <= b)
                   for a, b in zip(low, high)):
                raise ValueError(f"need finite min <= max, got {value!r}")
            return Range(tuple(map(float, low)), tuple(map(float, high)))
        if not (_is_number(low) and _is_number(high) and math.isfinite(low)
                and math.isfinite(high) and low <= high):
            raise ValueError(f"need finite numbers min <= max, got {value!r}")
        return Range(float(low), float(high))
    if key == "controllers":
        values = [value] if isinstance(value, str) else value
        if not isinstance(values, list) or not values:
            raise ValueError(f"must be a controller name or a non-empty list of them, got "
                             f"{value!r}")
        return values
    if key == "seeds":
        if isinstance(value, dict):
            if set(value) - {"start", "count"} or "count" not in value:
                raise ValueError("must be a list of integers or {start = S, count = N}")
            start, count = value.get("start", 0), value["count"]
            if not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0
                       for x in (start, count)) or count < 1:
                raise ValueError(f"start must be an integer >= 0 and count >= 1, got {value!r}")
            return list(range(start, start + count))
        if not isinstance(value, list) or not value:
            raise ValueError(f"must be a non-empty list of integers or {{start = S, count = N}},"
                             f" got {value!r}")
        return value
    if key in _VECTORS:
        if _is_vector(value):
            return [value]
        if isinstance(value, list) and value and all(isinstance(v, list) for v in value):
            return value
        raise ValueError(f"must be 3 numbers, a list of such vectors (a grid) or a range "
                         f"{{min, max}}, got {value!r}")
    if key == "sensor_noise":
        if isinstance(value, str) or (isinstance(value, list) and all(map(_is_number, value))
                                      and value):
            return [value]
        if isinstance(value, list) and value:  # a grid; [] or "" is no noise
            return [None if v in ([], "") else v for v in value]
        raise ValueError(f"must be 2 or 4 standard deviations, a list of such (a grid; [] for "
                         f"none), got {value!r}")
    if key in ("gusts", "faults"):
        if isinstance(value, str):
            return [[value]]
        if isinstance(value, list) and all(isinstance(v, str) for v in value):
            return [value]
        if isinstance(value, list) and value and all(isinstance(v, (list, str))
                                                     for v in value):
            return [[v] if isinstance(v, str) else v for v in value]
        raise ValueError(f"must be a list of specs (one run's) or a list of such lists (a "
                         f"grid), got {value!r}")
    if key == "gains":
        if isinstance(value, dict):
            return [value]
        if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            return value
        raise ValueError(f"must be a table GROUP.NAME = value or a list of tables (a grid), "
                         f"got {value!r}")
    if isinstance(value, dict):
        raise ValueError(f"a range {{min, max}} is for {', '.join(RANGE_KEYS)} only")
    values = value if isinstance(value, list) else [value]
    if not values:
        raise ValueError("an empty list")
    if key in ("model", "reference"):
        values = [v if key == "reference" and not str(v).lower().endswith(".csv")
                  else _path_value(v, base) for v in values]
    return values


def _fields(key: str, value: Any) -> dict[str, Any]:
    """The RunConfig fields one key's value sets."""
    if key == "uncertainty_scale":
        return {name: value for name in _SCALES}
    return {_FIELD.get(key, key): value}


def _text(value: Any) -> Any:
    """A swept value as a table cell: numbers and strings as they are, vectors and lists as
    text."""
    if value is None or isinstance(value, (str, numbers.Real)):
        return value
    if isinstance(value, dict):
        return "; ".join(f"{k}={v}" for k, v in value.items())
    return ",".join(f"{v:g}" if _is_number(v) else str(v) for v in value) if all(
        _is_number(v) for v in value) else "; ".join(map(str, value))


def _column(key: str) -> str:
    """The results column a swept key is grouped by."""
    return _FIELD.get(key, key)


def parse_spec(data: dict[str, Any], path: str | os.PathLike[str] = "campaign.toml"
               ) -> Campaign:
    """Expand the parsed TOML ``data`` of the spec file ``path`` into a `Campaign`: every key
    and value checked (SpecError naming the key) before anything runs."""
    import numpy as np

    path = Path(path)
    base = path.resolve().parent
    for top in data:
        if top != "campaign":
            raise SpecError(f"{path}: unknown table or key {top!r}; the spec is one "
                            "[campaign] table")
    spec = data.get("campaign")
    if not isinstance(spec, dict):
        raise SpecError(f"{path}: no [campaign] table")
    for key in spec:
        if key not in KEYS:
            raise _fail(path, key, f"unknown key; the keys are {', '.join(KEYS)}")
    name = spec.get("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise _fail(path, "name", f"must be a non-empty string, got {name!r}")
    samples = spec.get("samples")
    if samples is not None and not (isinstance(samples, int) and not isinstance(samples, bool)
                                    and samples >= 1):
        raise _fail(path, "samples", f"must be an integer >= 1, got {samples!r}")
    sample_seed = spec.get("sample_seed", 0)
    if not (isinstance(sample_seed, int) and not isinstance(sample_seed, bool)
            and sample_seed >= 0):
        raise _fail(path, "sample_seed", f"must be an integer >= 0, got {sample_seed!r}")
    if "uncertainty_scale" in spec:
        for key in _SCALES:
            if key in spec:
                raise _fail(path, key, "give either uncertainty_scale (all three) or the "
                            "separate scale factors")

    fixed: dict[str, Any] = {}
    axes: list[tuple[str, list[Any]]] = []
    ranges: dict[str, Range] = {}
    if "windows" in spec:
        fixed["windows"] = spec["windows"]
    for key in KEYS:
        if key not in spec or key in _META:
            continue
        try:
            values = _values(key, spec[key], base)
        except ValueError as exc:
            raise _fail(path, key, str(exc)) from None
        if isinstance(values, Range):
            if samples is None:
                raise _fail(path, key, "a range {min, max} needs samples = N (the number of "
                            "draws)")
            ranges[key] = values
            continue
        for v in values:  # each value alone, so that the message names this key
            try:
                RunConfig(**_fields(key, v))
            except ValueError as exc:
                raise _fail(path, key, f"{v!r}: {getattr(exc, 'detail', exc)}") from None
        if len(values) == 1 and key not in ("controllers", "seeds"):
            fixed.update(_fields(key, values[0]))
        else:
            axes.append((key, values))
    try:
        RunConfig(windows=fixed.get("windows", ()))
    except ValueError as exc:
        raise _fail(path, "windows", getattr(exc, "detail", str(exc))) from None

    # The draws: one generator, N draws of every range key (the same for every combination).
    rng = np.random.default_rng(sample_seed)
    draws: list[dict[str, Any]] = []
    for _ in range(samples or 1):
        draw: dict[str, Any] = {}
        for key, r in ranges.items():
            if key in _VECTORS:
                draw[key] = tuple(float(x) for x in rng.uniform(r.low, r.high))
            else:
                draw[key] = float(rng.uniform(r.low, r.high))
        draws.append(draw)
    seeded_by_draw = samples is not None and "seeds" not in spec

    runs: list[RunConfig] = []
    labels: list[dict[str, Any]] = []
    seen: set[str] = set()
    duplicates = 0
    keys = [k for k, _ in axes]
    for combo in itertools.product(*(values for _, values in axes)):
        for i, draw in enumerate(draws):
            fields = dict(fixed)
            for key, value in zip(keys, combo):
                fields.update(_fields(key, value))
            for key, value in draw.items():
                fields.update(_fields(key, value))
            if seeded_by_draw:
                fields["seed"] = i
            try:
                config = RunConfig(**fields)
            except ValueError as exc:
                key = getattr(exc, "key", "campaign").split("[")[0].split(".")[0]
                spec_key = {"controller": "controllers", "seed": "seeds"}.get(key, key)
                if spec_key in _SCALES and "uncertainty_scale" in spec:
                    spec_key = "uncertainty_scale"
                raise _fail(path, spec_key, getattr(exc, "detail", str(exc))) from None
            if config.id in seen:
                duplicates += 1
                continue
            seen.add(config.id)
            runs.append(config)
            labels.append({_column(k): _text(v) for k, v in zip(keys, combo)
                           if k in ("uncertainty_scale",) + _VECTORS})
    group_by = ["controller"] + [_column(k) for k, values in axes
                                 if k not in ("controllers", "seeds") and len(values) > 1]
    return Campaign(path, name.strip(), tuple(runs), tuple(labels), tuple(group_by),
                    _summary_window(runs), dict(spec), duplicates)


def _summary_window(runs: list[RunConfig]) -> str | None:
    """The summary's window: the first extra window of the runs if they have one, else the
    longest standard window every run reaches."""
    if not runs:
        return None
    if runs[0].windows:
        a, b = runs[0].windows[0]
        return f"{a:g}_{b:g}"
    shortest = min(r.duration for r in runs)
    fit = [w for w in _WINDOWS if w[1] <= shortest + 1e-9]
    return f"{fit[-1][0]:g}_{fit[-1][1]:g}" if fit else None
