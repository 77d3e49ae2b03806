"""`FlightLog`: everything one flight recorded, and the bookkeeping around its rows (sizes,
the ring buffer of a log window, the running statistics of the whole flight, the report of
non-finite values)."""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

STATUSES = ("completed", "diverged", "singularity", "floor")
#: P1/P2 excitation (lambda_min, rank) is sampled every this many control steps (the dense
#: P2 needs a full eigendecomposition, about 1 ms).
EXCITATION_EVERY = 100
#: Peak memory of a flight per logged row, bytes, with a margin (docs/reliability.md gives
#: the measurement); `log_rows` refuses a log that will not fit in physical memory.
PEAK_BYTES_PER_ROW = 3300

#: The built-in controllers' signals, name -> width (`FlightLog.signals`).
BUILTIN_SIGNALS = ("alpha1", "alpha1_dot", "alpha2_dot", "f13_hat", "f2_hat", "w_c_norm",
                   "w_b_norm", "l1_norm", "l2_norm", "f13_true", "f2_true")


def _signal(name: str) -> property:
    def get(self: FlightLog) -> np.ndarray | None:
        return self.signals.get(name)

    get.__doc__ = f"``signals[{name!r}]`` (None when the controller does not log it)."
    return property(get)


@dataclass
class FlightLog:
    """Everything one flight recorded, one row per control step (N rows, t = k dt; with a
    ``log_window`` the last N rows only, t starting at ``t[0] > 0``).

    Arrays of shape (N, 3) unless noted: eta, eta_d (rad; the yaw unwrapped, continuous
    through +-pi), eta_dot (rad/s); xi, xi_d (m), xi_dot (m/s); force (N, body), torque (N m,
    body), the controller's demand. Shape (N,): t (s).

    ``signals``: the controller's named signals (`tiltquad.control.LogsSignals`), each (N,)
    for one value or (N, w). The built-in controllers log alpha1 (rad/s), alpha1_dot
    (rad/s^2), alpha2_dot (m/s^2), f13_hat (N m), f2_hat (m/s^2), w_c_norm, w_b_norm,
    l1_norm, l2_norm (NaN for ANC, which has no L); the flight adds f13_true, f2_true (the
    true values, evaluated after the flight from the plant's true parameters). Each is also
    an attribute (``log.alpha1``), None when not logged.

    Excitation samples every `EXCITATION_EVERY` steps (controllers with an estimation scheme,
    `tiltquad.control.ReportsExcitation`; empty otherwise): exc_t (s), p1_lambda_min,
    p1_rank, p2_lambda_min, p2_rank.
    """

    controller: str
    plant: str
    seed: int
    dt: float
    t: np.ndarray
    eta: np.ndarray
    eta_d: np.ndarray
    eta_dot: np.ndarray
    xi: np.ndarray
    xi_d: np.ndarray
    xi_dot: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    exc_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p1_lambda_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p1_rank: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    p2_lambda_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p2_rank: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    status: str = "completed"
    message: str = ""
    wall_s: float = 0.0
    # Plants with actuators (MuJoCo) only, None otherwise; one row per control step:
    quat: np.ndarray | None = None  # (N, 4) core body orientation, MuJoCo w, x, y, z
    servo: np.ndarray | None = None  # (N, 4) measured servo joint angles, rad
    push: np.ndarray | None = None  # (N, 4) measured push joint angles, rad
    rotor_speed: np.ndarray | None = None  # (N, 4) rotor speeds commanded at the step, rad/s
    servo_command: np.ndarray | None = None  # (N, 4) servo angles commanded at the step, rad
    push_command: np.ndarray | None = None  # (N, 4) push angles commanded at the step, rad
    thrust: np.ndarray | None = None  # (N, 4) actual rotor thrusts (after the lag), N
    wrench_achieved: np.ndarray | None = None  # (N, 6) body wrench the actuators produce
    alloc_margin: np.ndarray | None = None  # (N,) allocation margin (docs/allocation.md)
    alloc_feasible: np.ndarray | None = None  # (N,) bool
    alloc_residual: np.ndarray | None = None  # (N, 6) achieved - demanded wrench when not
    # feasible (0 when feasible), [N; N m]: the attitude priority of the allocator
    #: (t, level, text) events: saturation begins/ends, faults, exit. level: INFO/WARN/ERROR.
    events: list[tuple[float, str, str]] = field(default_factory=list)
    #: Statistics of every row flown (also those a ``log_window`` dropped): rows_flown,
    #: rows_kept, rms_eta_err, rms_xi_err (3 each: RMS of eta - eta_d, rad, and xi - xi_d, m),
    #: max_abs_eta_err, max_abs_xi_err (3 each), and with an allocator saturated_steps,
    #: alloc_margin_min, torque_error_max (N m), force_error_max (N) over the saturated steps.
    stats: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    alpha1 = _signal("alpha1")
    alpha1_dot = _signal("alpha1_dot")
    alpha2_dot = _signal("alpha2_dot")
    f13_hat = _signal("f13_hat")
    f13_true = _signal("f13_true")
    f2_hat = _signal("f2_hat")
    f2_true = _signal("f2_true")
    w_c_norm = _signal("w_c_norm")
    w_b_norm = _signal("w_b_norm")
    l1_norm = _signal("l1_norm")
    l2_norm = _signal("l2_norm")

    @property
    def duration_s(self) -> float:
        """Simulated time actually flown, s."""
        return float(self.t[-1]) if self.t.size else 0.0

    def tracking_rms(self, a: float, b: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Per-axis RMS of eta - eta_d (rad) and xi - xi_d (m) over the rows a <= t <= b (s),
        each (3,); None unless the log holds rows from a to b (a flight that stopped before
        b, or a ring buffer that dropped a)."""
        t = self.t
        if not t.size or a > b or t[0] > a + 1e-9 or t[-1] < b - 1e-9:
            return None
        sel = (t >= a - 1e-9) & (t <= b + 1e-9)
        e_eta, e_xi = (self.eta - self.eta_d)[sel], (self.xi - self.xi_d)[sel]
        return np.sqrt(np.mean(e_eta**2, axis=0)), np.sqrt(np.mean(e_xi**2, axis=0))


def _physical_memory() -> int | None:
    """This machine's physical memory, bytes (None where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


def log_rows(duration: float, dt: float, log_window: float | None = None) -> tuple[int, int]:
    """The control steps of a ``duration`` s flight at period ``dt`` s and the rows its log
    keeps (all steps + 1, or the last ``log_window`` s).

    Raises:
        ValueError: a duration or log window that is not a positive number of seconds, a
            duration shorter than one control period, or a log whose peak memory
            (`PEAK_BYTES_PER_ROW` a row) exceeds this machine's physical memory; the message
            names the value and suggests ``log_window``.
    """
    def seconds(v: Any) -> bool:
        return (isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                and v > 0)

    if not seconds(duration):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    if log_window is not None and not seconds(log_window):
        raise ValueError(f"log_window must be a positive number of seconds, got {log_window!r}")
    steps = int(round(duration / dt))
    if steps < 1:
        raise ValueError(f"duration {duration:g} s is shorter than one control period "
                         f"({dt:g} s)")
    n = steps + 1
    size = n if log_window is None else max(2, min(n, int(round(log_window / dt))))
    need, ram = size * PEAK_BYTES_PER_ROW, _physical_memory()
    if ram is not None and need > ram:
        raise ValueError(
            f"a log of {size} rows ({duration:g} s at {dt:g} s a step) needs about "
            f"{need / 1e9:.3g} GB, more than this machine's {ram / 1e9:.3g} GB: keep only the "
            "last seconds of it with log_window (tiltquad fly --log-window S)")
    return steps, size


class RunningStats:
    """Running statistics of the rows flown, folded in block by block (`FlightLog.stats`)."""

    def __init__(self) -> None:
        self.rows = 0
        self.sq_eta, self.sq_xi = np.zeros(3), np.zeros(3)
        self.max_eta, self.max_xi = np.zeros(3), np.zeros(3)
        self.alloc = False
        self.saturated, self.margin_min = 0, math.inf
        self.torque_max, self.force_max = 0.0, 0.0

    def fold(self, log: FlightLog, m: int) -> None:
        """Add rows [0, m) of the log's buffers."""
        e_eta, e_xi = log.eta[:m] - log.eta_d[:m], log.xi[:m] - log.xi_d[:m]
        ok = np.isfinite(e_eta).all(axis=1) & np.isfinite(e_xi).all(axis=1)
        e_eta, e_xi = e_eta[ok], e_xi[ok]
        self.rows += int(ok.sum())
        self.sq_eta += (e_eta**2).sum(axis=0)
        self.sq_xi += (e_xi**2).sum(axis=0)
        if e_eta.size:
            self.max_eta = np.maximum(self.max_eta, np.abs(e_eta).max(axis=0))
            self.max_xi = np.maximum(self.max_xi, np.abs(e_xi).max(axis=0))
        if log.alloc_margin is not None:
            self.alloc = True
            margin = log.alloc_margin[:m]
            done = np.isfinite(margin)
            sat = done & ~log.alloc_feasible[:m].astype(bool)
            self.saturated += int(sat.sum())
            if done.any():
                self.margin_min = min(self.margin_min, float(margin[done].min()))
            if sat.any():
                res = log.alloc_residual[:m][sat]
                self.torque_max = max(self.torque_max,
                                      float(np.linalg.norm(res[:, 3:], axis=1).max()))
                self.force_max = max(self.force_max,
                                     float(np.linalg.norm(res[:, :3], axis=1).max()))

    def result(self, rows_flown: int, rows_kept: int) -> dict[str, Any]:
        """The statistics as `FlightLog.stats`."""
        rows = max(self.rows, 1)
        out: dict[str, Any] = {
            "rows_flown": rows_flown,
            "rows_kept": rows_kept,
            "rms_eta_err": np.sqrt(self.sq_eta / rows).tolist(),
            "rms_xi_err": np.sqrt(self.sq_xi / rows).tolist(),
            "max_abs_eta_err": self.max_eta.tolist(),
            "max_abs_xi_err": self.max_xi.tolist(),
        }
        if self.alloc:
            out["saturated_steps"] = self.saturated
            out["alloc_margin_min"] = self.margin_min if math.isfinite(self.margin_min) else None
            out["torque_error_max"] = self.torque_max
            out["force_error_max"] = self.force_max
        return out


#: Row fields that are finite in every row of a healthy flight (reported otherwise).
_FINITE_FIELDS = ("eta", "eta_d", "eta_dot", "xi", "xi_d", "xi_dot", "force", "torque",
                  "quat", "servo", "push", "thrust", "rotor_speed")
_FINITE_SIGNALS = ("alpha1", "alpha1_dot", "alpha2_dot", "f13_hat", "f2_hat", "w_c_norm",
                   "w_b_norm")
EXCITATION_FIELDS = ("exc_t", "p1_lambda_min", "p1_rank", "p2_lambda_min", "p2_rank")


def report_non_finite(log: FlightLog) -> None:
    """An ERROR event naming every logged field that holds NaN or inf, and when it first
    does: nothing non-finite is in a log without being reported."""
    bad, first = [], math.inf
    items = [(name, getattr(log, name)) for name in _FINITE_FIELDS]
    items += [(name, log.signals.get(name)) for name in _FINITE_SIGNALS]
    for name, value in items:
        if value is None or not value.size:
            continue
        finite = np.isfinite(value)
        row_ok = finite if finite.ndim == 1 else finite.all(axis=1)
        if not row_ok.all():
            bad.append(name)
            first = min(first, float(log.t[np.argmin(row_ok)]))
    if bad:
        log.events.append((first, "ERROR", (
            f"the log holds non-finite values from t = {first:.3f} s in {', '.join(bad)}: "
            "kept as recorded (the step that diverged)")))


def finish_rows(log: FlightLog, k: int, rows: int, base: int, size: int, dt: float) -> None:
    """Turn the buffers into the rows flown, in time order: the first ``rows`` rows when the
    buffer never wrapped (``base`` 0), else the ring unrolled so that it ends at step k."""
    def arrays():
        for name, value in vars(log).items():
            if (isinstance(value, np.ndarray) and name not in EXCITATION_FIELDS
                    and name != "t" and value.shape[:1] == (size,)):
                yield name, value

    if base == 0:
        if rows < size:
            for name, value in list(arrays()):
                setattr(log, name, value[:rows])
            log.signals = {name: v[:rows] for name, v in log.signals.items()}
            log.t = log.t[:rows]
        return
    order = np.r_[rows:size, 0:rows]
    for name, value in list(arrays()):
        setattr(log, name, value[order])
    log.signals = {name: v[order] for name, v in log.signals.items()}
    log.t = (k + 1 - size + np.arange(size)) * dt
