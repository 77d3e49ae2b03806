"""References: what the vehicle is asked to fly, as functions of time only.

A `Reference` gives, at time t, the attitude reference eta_d (ZYX Euler angles, rad) and the
position reference xi_d (m, world frame, z up) with their first and second derivatives: the
inputs the controllers of the paper need (eta_d_dot, eta_d_ddot enter alpha1 of (19) and its
derivative; xi_d_dot, xi_d_ddot enter alpha2 of (42)). The protocol, for a reference of your own:

    class MyReference:
        def __call__(self, t):            # t: a float, or an array of shape (n,)
            ...
            return ReferenceSample(RefSample(eta, eta_dot, eta_ddot),
                                   RefSample(xi, xi_dot, xi_ddot))

with every array of shape (3,) for a float t and (n, 3) for an array (shape (3,) is also
accepted for an array t: a constant). Write it with numpy functions of the array ``t`` and the
flight samples the whole control grid in a few calls (`sample_block`), so that a reference of
yours flies exactly as fast as the built-ins. A reference that only takes a float (it raises
TypeError on an array) is sampled one time at a time: the same flight, slower. A reference is
a function of time only: it cannot look at the state (a reference governor that does is part of
the flight loop).

The library:

* `PAPER_REFERENCE` (Sect. 4): eta_d(t) = [cos(t - 1), cos t, cos t + 0.5] rad and
  xi_d(t) = [cos(t - 0.8), cos t, cos t + 0.3] m, read in the z-up world frame
  (docs/paper.md, open point 2);
* `Hover`: a constant pose;
* `Figure8`: a figure-eight (Lissajous 1:2) in a horizontal plane at a fixed yaw;
* `YawSpin`: a constant yaw rate about a fixed position (the yaw reference grows past +-pi: the
  flight loop unwraps the measured yaw, so several turns are tracked);
* `MinimumJerk`: rest-to-rest minimum-jerk segments through timed waypoint poses;
* `CsvReference`: timed poses read from a CSV file, with smooth derivatives from a clamped
  cubic spline (scipy.interpolate.CubicSpline).

`Combined` makes a `Reference` of an attitude `Trajectory` and a position `Trajectory` (e.g.
`Cosine`, `Constant`, `Linear`), each a function of t giving a `RefSample`.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Combined", "Constant", "Cosine", "CsvReference", "Figure8", "Hover", "Linear",
    "MinimumJerk", "PAPER_ATTITUDE", "PAPER_POSITION", "PAPER_REFERENCE", "REFERENCES",
    "RefSample", "Reference", "ReferenceSample", "Trajectory", "YawSpin", "reference_from_name",
    "sample_block",
]


class RefSample(NamedTuple):
    """One 3-vector reference signal at one time (each (3,)) or at n times (each (n, 3)):
    value, first and second time derivative (units of the signal: rad or m, per s, per s^2)."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray


class ReferenceSample(NamedTuple):
    """A 6-DOF reference sample: the attitude eta_d (rad, rad/s, rad/s^2) and the position
    xi_d (m, m/s, m/s^2), each a `RefSample`."""

    attitude: RefSample
    position: RefSample


@runtime_checkable
class Reference(Protocol):
    """A 6-DOF reference: ``reference(t)`` -> `ReferenceSample`, t a float (s) or an array of
    times (n,) (module docstring)."""

    def __call__(self, t: Any) -> ReferenceSample: ...


class Trajectory(Protocol):
    """One 3-vector reference signal: ``trajectory(t)`` -> `RefSample`, t a float or (n,)."""

    def __call__(self, t: Any) -> RefSample: ...


def _shape(t: Any) -> tuple[np.ndarray, bool]:
    """t as a float array and whether it was a scalar."""
    a = np.asarray(t, dtype=float)
    return a, a.ndim == 0


def _vec3(value: Any, what: str) -> tuple[float, float, float]:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be 3 numbers, got {value!r}") from None
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{what} must be 3 finite numbers, got {value!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _positive(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{what} must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{what} must be a positive finite number, got {value!r}")
    return float(value)


def _finite(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{what} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return float(value)


# ---------------------------------------------------------------------------------------------
# Trajectories of one 3-vector


@dataclass(frozen=True)
class Cosine:
    """x_d(t) = amplitude cos(omega t + phase) + offset, per axis (each 3 numbers; units of
    the signal, omega in rad/s, phase in rad)."""

    amplitude: tuple[float, float, float] = (1.0, 1.0, 1.0)
    omega: tuple[float, float, float] = (1.0, 1.0, 1.0)
    phase: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("amplitude", "omega", "phase", "offset"):
            object.__setattr__(self, name, _vec3(getattr(self, name), f"Cosine.{name}"))

    def __call__(self, t: Any) -> RefSample:
        a, w = np.array(self.amplitude), np.array(self.omega)
        tt, scalar = _shape(t)
        arg = np.multiply.outer(tt, w) + np.array(self.phase)
        c, s = np.cos(arg), np.sin(arg)
        return RefSample(a * c + np.array(self.offset), -a * w * s, -a * w * w * c)


@dataclass(frozen=True)
class Constant:
    """A constant 3-vector (units of the signal)."""

    value: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _vec3(self.value, "Constant.value"))

    def __call__(self, t: Any) -> RefSample:
        tt, scalar = _shape(t)
        pos = np.broadcast_to(np.array(self.value), tt.shape + (3,)).copy()
        return RefSample(pos, np.zeros_like(pos), np.zeros_like(pos))


@dataclass(frozen=True)
class Linear:
    """x_d(t) = offset + rate t, per axis (a constant rate: a yaw spin, a steady climb)."""

    rate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate", _vec3(self.rate, "Linear.rate"))
        object.__setattr__(self, "offset", _vec3(self.offset, "Linear.offset"))

    def __call__(self, t: Any) -> RefSample:
        tt, scalar = _shape(t)
        rate = np.array(self.rate)
        pos = np.array(self.offset) + np.multiply.outer(tt, rate)
        vel = np.broadcast_to(rate, pos.shape).copy()
        return RefSample(pos, vel, np.zeros_like(pos))


@dataclass(frozen=True)
class Combined:
    """A `Reference` made of an attitude trajectory (eta_d, rad) and a position trajectory
    (xi_d, m)."""

    attitude: Trajectory
    position: Trajectory

    def __call__(self, t: Any) -> ReferenceSample:
        return ReferenceSample(self.attitude(t), self.position(t))


#: eta_d of Sect. 4.1, rad.
PAPER_ATTITUDE = Cosine(phase=(-1.0, 0.0, 0.0), offset=(0.0, 0.0, 0.5))
#: xi_d of Sect. 4.2, m.
PAPER_POSITION = Cosine(phase=(-0.8, 0.0, 0.0), offset=(0.0, 0.0, 0.3))
#: The paper's 6-DOF scenario: both references at once (Sect. 4).
PAPER_REFERENCE = Combined(PAPER_ATTITUDE, PAPER_POSITION)


# ---------------------------------------------------------------------------------------------
# 6-DOF references of the library


@dataclass(frozen=True)
class Hover:
    """Hold the pose ``position`` (m) and ``attitude`` (ZYX Euler angles, rad)."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec3(self.position, "Hover.position"))
        object.__setattr__(self, "attitude", _vec3(self.attitude, "Hover.attitude"))

    def __call__(self, t: Any) -> ReferenceSample:
        return ReferenceSample(Constant(self.attitude)(t), Constant(self.position)(t))


@dataclass(frozen=True)
class Figure8:
    """A horizontal figure-eight at a level attitude and fixed yaw:

        x_d = c_x + a sin(w t),   y_d = c_y + b sin(2 w t),   z_d = c_z,   w = 2 pi / period

    (a, b) = ``size`` (m), ``center`` (m), ``period`` (s), ``yaw`` (rad). It starts at the
    centre with velocity (a w, 2 b w, 0)."""

    size: tuple[float, float] = (1.0, 0.5)
    period: float = 10.0
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0

    def __post_init__(self) -> None:
        try:
            a, b = (float(v) for v in self.size)
        except (TypeError, ValueError):
            raise ValueError(f"Figure8.size must be 2 numbers (m), got {self.size!r}") from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f"Figure8.size must be finite, got {self.size!r}")
        object.__setattr__(self, "size", (a, b))
        object.__setattr__(self, "period", _positive(self.period, "Figure8.period"))
        object.__setattr__(self, "center", _vec3(self.center, "Figure8.center"))
        object.__setattr__(self, "yaw", _finite(self.yaw, "Figure8.yaw"))

    def __call__(self, t: Any) -> ReferenceSample:
        tt, _ = _shape(t)
        a, b = self.size
        w = 2.0 * math.pi / self.period
        s1, c1 = np.sin(w * tt), np.cos(w * tt)
        s2, c2 = np.sin(2.0 * w * tt), np.cos(2.0 * w * tt)
        zero = np.zeros_like(tt)
        cx, cy, cz = self.center
        pos = np.stack([cx + a * s1, cy + b * s2, cz + zero], axis=-1)
        vel = np.stack([a * w * c1, 2.0 * b * w * c2, zero], axis=-1)
        acc = np.stack([-a * w * w * s1, -4.0 * b * w * w * s2, zero], axis=-1)
        return ReferenceSample(Constant((0.0, 0.0, self.yaw))(t), RefSample(pos, vel, acc))


@dataclass(frozen=True)
class YawSpin:
    """Turn at a constant yaw rate ``rate`` (rad/s) from yaw 0, level, about the fixed
    ``position`` (m)."""

    rate: float = 0.5
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate", _finite(self.rate, "YawSpin.rate"))
        object.__setattr__(self, "position", _vec3(self.position, "YawSpin.position"))

    def __call__(self, t: Any) -> ReferenceSample:
        return ReferenceSample(Linear((0.0, 0.0, self.rate))(t), Constant(self.position)(t))


def _poses(values: Any, what: str) -> np.ndarray:
    try:
        a = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numbers, got {values!r}") from None
    if a.ndim != 2 or a.shape[1] != 6 or a.shape[0] < 1:
        raise ValueError(f"{what} must have shape (m, 6) = (x, y, z, phi, theta, psi) per "
                         f"waypoint, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what} must be finite")
    return a


@dataclass(frozen=True)
class MinimumJerk:
    """Rest-to-rest minimum-jerk segments through timed waypoint poses.

    ``times`` (m,) strictly increasing, s; ``poses`` (m, 6): x, y, z (m), phi, theta, psi
    (rad). Between waypoints i and i + 1 each coordinate follows
    p_i + (p_{i+1} - p_i) s(tau), s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (t - t_i) / (t_{i+1}
    - t_i) (zero velocity and acceleration at every waypoint); before the first time and after
    the last the pose is held.
    """

    times: tuple[float, ...]
    poses: tuple[tuple[float, ...], ...]
    _t: np.ndarray = field(init=False, repr=False, compare=False)
    _p: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p = _poses(self.poses, "MinimumJerk.poses")
        try:
            t = np.array(self.times, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ValueError(f"MinimumJerk.times must be numbers, got {self.times!r}") from None
        if t.shape != (p.shape[0],) or not np.isfinite(t).all():
            raise ValueError(f"MinimumJerk.times must be {p.shape[0]} finite times (one per "
                             f"pose), got {self.times!r}")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"MinimumJerk.times must increase strictly, got {t.tolist()}")
        object.__setattr__(self, "times", tuple(t.tolist()))
        object.__setattr__(self, "poses", tuple(map(tuple, p.tolist())))
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_p", p)

    def __call__(self, t: Any) -> ReferenceSample:
        tt, _ = _shape(t)
        times, p = self._t, self._p
        flat = tt.reshape(-1)
        pos = np.empty((flat.size, 6))
        vel = np.zeros((flat.size, 6))
        acc = np.zeros((flat.size, 6))
        seg = np.clip(np.searchsorted(times, flat, side="right") - 1, 0, max(len(times) - 2, 0))
        if len(times) == 1:
            pos[:] = p[0]
        else:
            t0, t1 = times[seg], times[seg + 1]
            length = t1 - t0
            tau = np.clip((flat - t0) / length, 0.0, 1.0)
            inside = ((flat > t0) & (flat < t1))[:, None]
            s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
            ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / length
            dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / length**2
            delta = p[seg + 1] - p[seg]
            pos[:] = p[seg] + delta * s[:, None]
            vel[:] = np.where(inside, delta * ds[:, None], 0.0)
            acc[:] = np.where(inside, delta * dds[:, None], 0.0)
        shape = tt.shape + (3,)
        return ReferenceSample(
            RefSample(*(x[:, 3:].reshape(shape) for x in (pos, vel, acc))),
            RefSample(*(x[:, :3].reshape(shape) for x in (pos, vel, acc))))


#: The columns of a reference CSV file, in any order (a header line names them).
CSV_COLUMNS = ("t", "x", "y", "z", "phi", "theta", "psi")


class CsvReference:
    """Timed poses read from a CSV file: a header line naming the columns t, x, y, z, phi,
    theta, psi (in any order; t in s, positions in m, ZYX Euler angles in rad), then one pose
    per line, times strictly increasing, at least 2 lines. Each coordinate is a clamped cubic
    spline through its samples (zero velocity at the first and last pose, continuous
    acceleration), its derivatives analytic; before the first time and after the last the
    end pose is held.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a bad file, in one line naming the file and the line: a missing or wrong
            header, a line without 7 numbers, a number that is not finite, a time that does
            not increase, fewer than 2 poses.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        if not os.path.isfile(self.path):
            raise FileNotFoundError(f"reference file {self.path!r} not found")
        times, rows = self._read()
        from scipy.interpolate import CubicSpline  # only for CSV references

        self._t0, self._t1 = times[0], times[-1]
        self._spline = CubicSpline(times, rows, bc_type="clamped", axis=0)
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        self._first, self._last = rows[0].copy(), rows[-1].copy()

    def _read(self) -> tuple[np.ndarray, np.ndarray]:
        name = self.path
        with open(name, newline="") as f:
            lines = list(csv.reader(f))
        numbered = [(i + 1, [c.strip() for c in row]) for i, row in enumerate(lines)
                    if row and any(c.strip() for c in row)
                    and not row[0].lstrip().startswith("#")]
        if not numbered:
            raise ValueError(f"{name}: empty file; expected a header line "
                             f"{','.join(CSV_COLUMNS)} and at least 2 poses")
        line, header = numbered[0]
        if sorted(header) != sorted(CSV_COLUMNS):
            raise ValueError(f"{name} line {line}: the header must name the columns "
                             f"{', '.join(CSV_COLUMNS)} (any order), got {','.join(header)}")
        order = [header.index(c) for c in CSV_COLUMNS]
        values = []
        for line, row in numbered[1:]:
            if len(row) != len(CSV_COLUMNS):
                raise ValueError(f"{name} line {line}: expected {len(CSV_COLUMNS)} numbers, "
                                 f"got {len(row)}: {','.join(row)}")
            try:
                numbers = [float(row[k]) for k in order]
            except ValueError:
                raise ValueError(f"{name} line {line}: not a number in {','.join(row)}") from None
            if not all(map(math.isfinite, numbers)):
                raise ValueError(f"{name} line {line}: values must be finite, got "
                                 f"{','.join(row)}")
            if values and numbers[0] <= values[-1][1][0]:
                raise ValueError(f"{name} line {line}: time {numbers[0]:g} s does not come "
                                 f"after the previous time {values[-1][1][0]:g} s")
            values.append((line, numbers))
        if len(values) < 2:
            raise ValueError(f"{name}: needs at least 2 poses, got {len(values)}")
        data = np.array([v for _, v in values])
        return data[:, 0], data[:, 1:]

    def __call__(self, t: Any) -> ReferenceSample:
        tt, _ = _shape(t)
        flat = tt.reshape(-1)
        inside = ((flat >= self._t0) & (flat <= self._t1))[:, None]
        clipped = np.clip(flat, self._t0, self._t1)
        pos = np.where(inside, self._spline(clipped),
                       np.where((flat < self._t0)[:, None], self._first, self._last))
        vel = np.where(inside, self._d1(clipped), 0.0)
        acc = np.where(inside, self._d2(clipped), 0.0)
        shape = tt.shape + (3,)
        return ReferenceSample(
            RefSample(*(x[:, 3:].reshape(shape) for x in (pos, vel, acc))),
            RefSample(*(x[:, :3].reshape(shape) for x in (pos, vel, acc))))

    def __repr__(self) -> str:
        return f"CsvReference({self.path!r})"


#: Hover at the origin and track a slow circle with a gentle attitude, starting at the initial
#: pose (no start transient; 0.25 m/s along y): xi_d = (0.5 (cos 0.5t - 1), 0.5 sin 0.5t,
#: 0.2 (cos 0.25t - 1)) m, eta_d = (0.1 (cos 0.3t - 1), 0.1 sin 0.3t, 0.3 sin 0.1t) rad.
HOVER_AND_TRACK = Combined(
    Cosine(amplitude=(0.1, 0.1, 0.3), omega=(0.3, 0.3, 0.1),
           phase=(0.0, -math.pi / 2, -math.pi / 2), offset=(-0.1, 0.0, 0.0)),
    Cosine(amplitude=(0.5, 0.5, 0.2), omega=(0.5, 0.5, 0.25),
           phase=(0.0, -math.pi / 2, 0.0), offset=(-0.5, 0.0, -0.2)))

#: The references of ``tiltquad fly --reference NAME`` (a path ending in .csv reads a file).
REFERENCES: dict[str, Reference] = {
    "paper": PAPER_REFERENCE,
    "hover": Hover(),
    "hover-track": HOVER_AND_TRACK,
    "figure8": Figure8(),
    "yaw-spin": YawSpin(),
}


def reference_from_name(name: str) -> Reference:
    """The library reference ``name`` (`REFERENCES`), or a `CsvReference` for a path ending in
    ``.csv``.

    Raises:
        ValueError: an unknown name, or a bad CSV file (one line naming it).
        FileNotFoundError: a CSV path that does not exist.
    """
    if name in REFERENCES:
        return REFERENCES[name]
    if str(name).lower().endswith(".csv"):
        return CsvReference(name)
    raise ValueError(f"unknown reference {name!r}; choose one of {', '.join(REFERENCES)} "
                     "or a FILE.csv")


# ---------------------------------------------------------------------------------------------
# Sampling on the control grid


def _describe(reference: object) -> str:
    text = repr(reference)
    return text if len(text) <= 80 else type(reference).__name__


def _block(sample: Any, n: int, reference: object) -> np.ndarray:
    """A `ReferenceSample` of n times as an array (n, 2, 3, 3), checked."""
    out = np.empty((n, 2, 3, 3))
    try:
        parts = (sample.attitude, sample.position)
    except AttributeError:
        raise ValueError(f"reference {_describe(reference)} must return a ReferenceSample "
                         f"(attitude, position), got {type(sample).__name__}") from None
    for i, part in enumerate(parts):
        for j in range(3):
            value = np.asarray(part[j], dtype=float)
            if value.shape not in ((n, 3), (3,)):
                raise ValueError(
                    f"reference {_describe(reference)}: {('attitude', 'position')[i]} "
                    f"{('value', 'velocity', 'acceleration')[j]} has shape {value.shape}, "
                    f"expected ({n}, 3) or (3,)")
            out[:, i, j, :] = value
    return out


def sample_block(reference: Reference, t: np.ndarray) -> np.ndarray:
    """The reference at the times t (n,), s, as one array (n, 2, 3, 3): index 1 attitude (0)
    or position (1), index 2 value, first and second derivative, index 3 the axis. The
    reference is called once with the array t, or once per time if it takes floats only.

    Raises:
        ValueError: the reference returns the wrong shapes or a non-finite value (the message
            names the reference, the signal and the first bad time).
    """
    t = np.asarray(t, dtype=float)
    n = t.size
    try:
        out = _block(reference(t), n, reference)
    except TypeError:  # a float-only reference (math functions of t): one call per time
        out = np.empty((n, 2, 3, 3))
        for k in range(n):
            out[k] = _block(reference(float(t[k])), 1, reference)[0]
    bad = ~np.isfinite(out).reshape(n, -1).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"reference {_describe(reference)} is not finite at t = {t[k]:.6g} s")
    return out
