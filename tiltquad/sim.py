"""The closed loop: plant state -> controller -> (allocation) -> plant, at the control period
of the plant, recorded into a `FlightLog`.

Exit statuses: ``completed``; ``diverged`` (a non-finite state or command, or a tracking error
beyond `RUNAWAY_ERROR`, checked first); ``singularity`` (|theta| within `SINGULARITY_MARGIN` of
pi/2 or past it, where eq. (2) and the paper's controllers break down); ``floor`` (the MuJoCo
vehicle touched the ground). Each gives the time and the cause in ``FlightLog.message`` and a
last event. Whatever was recorded up to the exit is kept; a logged row that holds a non-finite
value (the state at the step that diverged) is reported as an ERROR event naming the fields.

Faults (`tiltquad.faults.FaultSchedule`, ``simulate(..., faults=...)``) act from the first
control step at or after their time and are logged as WARN events. Long flights can keep only
the last ``log_window`` seconds of rows (a ring buffer) with running statistics of the whole
flight in ``FlightLog.stats``, so memory does not grow with the flight's length.

Speed: the steps that need nothing but the control law, the allocator's pseudo-inverse layer
(MuJoCo) and the physics run as compiled chunks of many steps (`tiltquad._flight`); every
other step runs here, in Python. Both give the same flight to the bit (``compiled=False`` runs
every step here).
"""

from __future__ import annotations

import math
import numbers
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from threadpoolctl import threadpool_limits

from . import _flight, _record, frames
from .control import SixDofController
from .faults import NOISE_STREAM, FaultSchedule, Gust, RotorFailure, SensorNoise, StuckJoint
from .plants import PaperPlant, Plant, true_f2, true_f13
from .state import State, Wrench
from .trajectories import PAPER_REFERENCE, Reference

STATUSES = ("completed", "diverged", "singularity", "floor")
#: |theta| closer than this to pi/2 (rad) stops the run with status 'singularity'.
SINGULARITY_MARGIN = 0.05
#: A tracking error beyond this (rad or m) stops the run with status 'diverged'.
RUNAWAY_ERROR = 100.0
#: P1/P2 excitation (lambda_min, rank) is sampled every this many control steps (the dense
#: P2 needs a full eigendecomposition, about 1 ms).
EXCITATION_EVERY = 100
#: At most this many allocation saturation changes are listed as events; later ones are
#: counted, and the count is reported at the exit (keeps the event list bounded).
SATURATION_EVENTS_MAX = 200
#: Peak memory of a flight per logged row, bytes, with a margin: the FlightLog's arrays take
#: 665 B a row in a MuJoCo flight; measured on a 60 s ANC flight, the peak RSS grows by 1744 B
#: a row over the flight and its true-value series and by 2283 B with the .rrd write. `log_rows`
#: refuses a log that will not fit in the machine's physical memory.
PEAK_BYTES_PER_ROW = 3300


@dataclass
class FlightLog:
    """Everything one flight recorded, one row per control step (N rows, t = k dt; with a
    ``log_window`` the last N rows only, t starting at ``t[0] > 0``).

    Arrays of shape (N, 3) unless noted: eta, eta_d (rad), eta_dot (rad/s); xi, xi_d (m),
    xi_dot (m/s); force (N, body), torque (N m, body); alpha1 (rad/s), alpha1_dot (rad/s^2),
    alpha2_dot (m/s^2) of the controller; f13_hat, f13_true (N m); f2_hat, f2_true (m/s^2),
    the true values evaluated after the flight from the plant's true parameters. Shape (N,):
    t (s),
    w_c_norm, w_b_norm, l1_norm, l2_norm. Excitation samples every `EXCITATION_EVERY` steps:
    exc_t (s), p1_lambda_min, p1_rank, p2_lambda_min, p2_rank (NaN / -1 for ANC, which has
    no P).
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
    alpha1: np.ndarray
    alpha1_dot: np.ndarray
    alpha2_dot: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    f13_hat: np.ndarray
    f13_true: np.ndarray
    f2_hat: np.ndarray
    f2_true: np.ndarray
    w_c_norm: np.ndarray
    w_b_norm: np.ndarray
    l1_norm: np.ndarray
    l2_norm: np.ndarray
    exc_t: np.ndarray
    p1_lambda_min: np.ndarray
    p1_rank: np.ndarray
    p2_lambda_min: np.ndarray
    p2_rank: np.ndarray
    status: str = "completed"
    message: str = ""
    wall_s: float = 0.0
    # MuJoCo runs only (None on the paper plant), one row per control step:
    quat: np.ndarray | None = None  # (N, 4) core body orientation, MuJoCo w, x, y, z
    servo: np.ndarray | None = None  # (N, 4) measured servo joint angles, rad
    push: np.ndarray | None = None  # (N, 4) measured push joint angles, rad
    rotor_speed: np.ndarray | None = None  # (N, 4) rotor speeds commanded at the step, rad/s
    thrust: np.ndarray | None = None  # (N, 4) actual rotor thrusts (after the lag), N
    wrench_achieved: np.ndarray | None = None  # (N, 6) body wrench the actuators produce
    alloc_margin: np.ndarray | None = None  # (N,) allocation margin (see allocation.py)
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


def _alloc(n: int, width: int | None = 3) -> np.ndarray:
    return np.full((n, width) if width else n, np.nan)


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


def simulate(
    plant: Plant,
    controller: SixDofController,
    duration: float,
    *,
    reference: Reference = PAPER_REFERENCE,
    allocator: Any = None,
    seed: int = 0,
    plant_name: str | None = None,
    progress: Callable[[int], None] | None = None,
    faults: FaultSchedule | None = None,
    log_window: float | None = None,
    compiled: bool = True,
) -> FlightLog:
    """Fly ``controller`` on ``plant`` for ``duration`` s along ``reference``.

    With an ``allocator`` (`tiltquad.allocation.Allocator`) each body wrench is turned into
    servo and push angles and rotor speeds (`tiltquad.mujoco_plant.ActuatorCommand`) for a
    `MujocoPlant`; without one the wrench goes to the plant as it is (the paper plant, or the
    MuJoCo plant's ideal-wrench mode). The controller's period must equal the plant's control
    period. ``progress`` is called with the number of steps done every 1000 steps.

    Args:
        seed: seed of the sensor noise (`tiltquad.faults.SensorNoise`), an integer >= 0;
            recorded in the log.
        plant_name: the plant's name in the log and metrics; default "mujoco" for a
            `MujocoPlant`, "paper" for a `PaperPlant`, else the plant's class name.
        faults: faults to inject (`tiltquad.faults`); each is logged as an event. Rotor
            failures are passed to the allocator (``failed=``) from their time on.
        log_window: keep only the last ``log_window`` s of rows (a ring buffer; memory bounded
            whatever the duration); ``FlightLog.stats`` still covers every row flown. None
            (default) keeps every row.
        compiled: run the steps that need nothing but the control law, the allocator's fast
            path and the physics as compiled chunks (`tiltquad._flight`; paper-plant flights
            and MuJoCo flights through an allocator). False runs every step in Python: the
            same flight to the bit, several times slower (for checks).

    Returns:
        A `FlightLog` whose status says how the run ended (module docstring).

    Raises:
        ValueError: a duration or log window that `log_rows` refuses (not positive, shorter
            than a control period, or a log too big for this machine's memory), different
            control periods, a negative or non-integer seed, an allocator without a MuJoCo
            plant, or a fault that does not apply to this plant or starts after the flight
            (the message names it). Nothing has run then.
    """
    if not math.isclose(controller.dt, plant.dt, rel_tol=1e-12):
        raise ValueError(
            f"controller period {controller.dt} s differs from the plant's {plant.dt} s"
        )
    dt = plant.dt
    steps, size = log_rows(duration, dt, log_window)
    n = steps + 1
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    mujoco_run = hasattr(plant, "achieved_wrench")
    if plant_name is None:
        plant_name = ("mujoco" if mujoco_run else "paper" if isinstance(plant, PaperPlant)
                      else type(plant).__name__)
    elif not isinstance(plant_name, str):
        raise ValueError(f"plant_name must be a string, got {plant_name!r}")
    if allocator is not None and not mujoco_run:
        raise ValueError("an allocator needs a MuJoCo plant (the paper plant takes wrenches)")
    faults = faults if faults is not None else FaultSchedule()
    faults.check(plant, allocator, duration)
    ne = n // EXCITATION_EVERY + 1 if size == n else size // EXCITATION_EVERY + 2
    vec3 = ("eta", "eta_d", "eta_dot", "xi", "xi_d", "xi_dot", "alpha1", "alpha1_dot",
            "alpha2_dot", "force", "torque", "f13_hat", "f13_true", "f2_hat", "f2_true")
    log = FlightLog(
        controller=controller.name, plant=plant_name, seed=seed, dt=dt, t=np.arange(size) * dt,
        **{name: _alloc(size) for name in vec3},
        **{name: _alloc(size, None) for name in ("w_c_norm", "w_b_norm", "l1_norm", "l2_norm")},
        exc_t=np.full(ne, np.nan), p1_lambda_min=np.full(ne, np.nan),
        p1_rank=np.full(ne, -1), p2_lambda_min=np.full(ne, np.nan), p2_rank=np.full(ne, -1),
    )
    params, unc = plant.params, plant.uncertainty
    rot, tra = controller.rotational, controller.translational
    has_p = hasattr(rot, "scheme")
    if mujoco_run:
        for name, width in (("quat", 4), ("servo", 4), ("push", 4), ("rotor_speed", 4),
                            ("thrust", 4), ("wrench_achieved", 6)):
            setattr(log, name, _alloc(size, width))
        from .mujoco_plant import NonFiniteCommandError as refused
    else:  # the paper plant: no MuJoCo import
        refused = _NeverRaised
    if allocator is not None:
        from .mujoco_plant import ActuatorCommand

        log.alloc_margin = _alloc(size, None)
        log.alloc_feasible = np.zeros(size, dtype=bool)
        log.alloc_residual = np.zeros((size, 6))
    record = _record.record_step
    columns = (log.eta, log.eta_d, log.eta_dot, log.xi, log.xi_d, log.xi_dot, log.alpha1,
               log.alpha1_dot, log.alpha2_dot, log.force, log.torque, log.f13_hat, log.f2_hat,
               log.w_c_norm, log.w_b_norm, log.l1_norm, log.l2_norm)
    pitch_limit = math.pi / 2 - SINGULARITY_MARGIN
    rot_out, tra_out = rot.last_outputs, tra.last_outputs  # views, refreshed by every step
    controller.reset()
    state = plant.reset()
    timeline = _Timeline(faults, plant, log, dt, n, size)
    noise = _Noise(faults.noise, seed) if faults.noise is not None else None
    next_event = timeline.next_step()
    chunks = None
    if compiled and noise is None:  # (compiles its kernel on a machine's first flight)
        chunks = _flight.Chunks.build(plant, controller, allocator, reference, columns, has_p,
                                      pitch_limit, RUNAWAY_ERROR, log)
    start = time.perf_counter()
    status, message, k, j, base = "completed", "", 0, 0, 0
    previous, saturated, changes, failed = None, False, 0, None
    floor = getattr(allocator, "lift_floor", None) is not None  # it needs the up axis
    resume: tuple[int, int, float] | None = None
    with threadpool_limits(1):  # tiny linear algebra: BLAS threads only add latency
        k = 0
        while True:
            if (chunks is not None and not saturated and failed is None and k < next_event
                    and k < steps and not (has_p and k % EXCITATION_EVERY == 0)
                    and chunks.usable()):
                # Steps up to the next one this loop handles itself, compiled (_flight).
                kend = min(next_event, steps, (k // 1000 + 1) * 1000,
                           (k // EXCITATION_EVERY + 1) * EXCITATION_EVERY if has_p else steps)
                info, value, new_state, previous = chunks.run(k, kend, base, state, previous)
                if progress is not None and info[1] > k and info[1] % 1000 == 0:
                    progress(info[1])
                k = info[1]
                if new_state is not None:
                    state = new_state
                if info[0] == _flight.DONE:
                    continue
                resume = (info[0], info[2], value if info[0] == _flight.RECORDED else info[3])
            if k == next_event:  # a fault starts or ends, or the ring buffer wraps
                next_event = timeline.fire(k, state.t)
                base, failed = timeline.base, timeline.failed
            j = k - base
            seen = state if noise is None else noise(state)
            if resume is not None and resume[0] != _flight.RECORDED:
                # A chunk did this step up to a physics step: finish it (or report its failure).
                try:
                    if resume[0] == _flight.IN_PLANT:
                        state = plant._finish_step(resume[1])
                    else:
                        plant._fail_step(int(resume[2]))
                except (RuntimeError, refused) as exc:  # PhysicsError
                    status, message = "diverged", str(exc)
                    break
                resume = None
                if progress is not None and (k + 1) % 1000 == 0:
                    progress(k + 1)
                k += 1
                continue
            if resume is None:
                out = controller.update(seen, reference)
                code, value = record(
                    j, state.xi, state.xi_dot, state.eta, state.eta_dot, seen.xi, seen.eta,
                    rot_out, tra_out, *columns, has_p, pitch_limit,
                    RUNAWAY_ERROR)
                if has_p and k % EXCITATION_EVERY == 0:
                    je = (k // EXCITATION_EVERY) % ne
                    e1, e2 = rot.excitation(), tra.excitation()
                    log.exc_t[je] = state.t
                    log.p1_lambda_min[je], log.p1_rank[je] = e1.lambda_min, e1.rank
                    log.p2_lambda_min[je], log.p2_rank[je] = e2.lambda_min, e2.rank
            else:  # a chunk did this step's controller and log row (never an excitation step)
                out = controller.last_output()
                code, value = resume[1], resume[2]
                resume = None
            status, message = ("completed", "") if code == _record.OK else _stop(code, value,
                                                                                 state.t)
            command: Any = out.wrench
            if allocator is not None and status == "completed":
                if floor:  # the world's up axis in the body frame, R_E2B e_z
                    previous = allocator.allocate(out.wrench.as_vector(), previous, failed,
                                                  up=frames.rot_e2b(seen.eta)[:, 2])
                else:
                    previous = allocator.allocate(out.wrench.as_vector(), previous, failed)
                try:
                    command = ActuatorCommand(previous.servo, previous.push, previous.rotor_speed)
                except ValueError as exc:  # not expected: the allocator's commands are finite
                    status, message = "diverged", f"allocation at t = {state.t:.3f} s: {exc}"
                log.alloc_margin[j] = previous.margin
                log.alloc_feasible[j] = previous.feasible
                log.alloc_residual[j] = previous.residual
                if not previous.feasible:  # the filters must see what the plant gets
                    achieved = previous.achieved
                    controller.applied(Wrench(achieved[:3], achieved[3:]))
                if previous.feasible == saturated:
                    saturated = not previous.feasible
                    changes += 1
                    if changes <= SATURATION_EVENTS_MAX:
                        log.events.append((state.t, "WARN" if saturated else "INFO",
                                           _saturation_text(previous, saturated)))
            elif allocator is not None:  # the last row, not allocated (a ring may hold an
                log.alloc_margin[j] = np.nan  # older row's values there)
                log.alloc_feasible[j] = False
                log.alloc_residual[j] = np.nan
            if mujoco_run:
                log.quat[j] = plant.quat
                log.servo[j] = plant.servo
                log.push[j] = plant.push
                log.thrust[j] = plant.thrust
                # The command issued at this step (the plant's is still the previous one).
                log.rotor_speed[j] = previous.rotor_speed if allocator is not None else 0.0
                if status == "completed" and plant.touching_floor():
                    status = "floor"
                    message = f"the vehicle touched the floor at t = {state.t:.3f} s"
            if status != "completed" or k == steps:
                break
            try:
                state = plant.step(command)
            except (RuntimeError, refused) as exc:  # PhysicsError, a refused NaN command
                status, message = "diverged", str(exc)
                break
            if progress is not None and (k + 1) % 1000 == 0:
                progress(k + 1)
            k += 1
    log.wall_s = time.perf_counter() - start
    timeline.stats.fold(log, j + 1)
    _finish_rows(log, k, j, base, size, dt)
    if mujoco_run:
        if allocator is not None:  # A f of the measured gimbal angles and actual thrusts
            from .model import wrenches_from_angles

            log.wrench_achieved[:] = wrenches_from_angles(plant.geometry, log.servo, log.push,
                                                          log.thrust)
        else:  # ideal-wrench mode: the wrench applied is the one commanded
            log.wrench_achieved[:] = np.hstack([log.force, log.torque])
    log.f13_true[:] = true_f13(log.t, log.eta, log.eta_dot, log.alpha1,
                               log.alpha1_dot, params, unc)
    log.f2_true[:] = true_f2(log.t, log.xi_dot, log.alpha2_dot, params, unc)
    log.status, log.message = status, message
    log.stats = timeline.stats.result(k + 1, log.t.size)
    if changes > SATURATION_EVENTS_MAX:
        log.events.append((log.duration_s, "INFO", f"{changes - SATURATION_EVENTS_MAX} more "
                           "allocation saturation changes not listed"))
    if log.stats.get("saturated_steps"):
        st = log.stats
        log.events.append((log.duration_s, "INFO", (
            f"allocation saturated in {st['saturated_steps']} of {st['rows_flown']} steps; "
            f"largest torque error {st['torque_error_max']:.3g} N m, largest force error "
            f"{st['force_error_max']:.3g} N (the allocator gives "
            + ("a lift floor, then the torque (the attitude), priority over the rest of the "
               "force)" if floor else "the torque, i.e. the attitude, priority over the force)"))))
    _report_non_finite(log)
    log.events.append((log.duration_s, "INFO" if status == "completed" else "ERROR",
                       f"exit: {status}" + (f" ({message})" if message else "")))
    return log


class _NeverRaised(Exception):
    pass


def _first_step(t: float, dt: float) -> int:
    """Index of the first control step with k dt >= t."""
    return max(0, math.ceil(t / dt - 1e-9))


def _saturation_text(answer: Any, saturated: bool) -> str:
    if not saturated:
        return f"allocation feasible again, margin {answer.margin:.3g}"
    res = answer.residual
    how = answer.stage + (f" {answer.qp_step}" if answer.qp_step else "")
    return (f"allocation saturated ({how}: torque error {float(np.linalg.norm(res[3:])):.3g} "
            f"N m, force error {float(np.linalg.norm(res[:3])):.3g} N; "
            f"{', '.join(answer.active) or 'limits'}), margin {answer.margin:.3g}")


class _Noise:
    """Seeded Gaussian noise on the state the controller sees (`tiltquad.faults.SensorNoise`),
    drawn in blocks of `BLOCK` steps."""

    BLOCK = 1000

    def __init__(self, noise: SensorNoise, seed: int) -> None:
        self._rng = np.random.default_rng([NOISE_STREAM, noise.seed if noise.seed is not None
                                           else seed])
        self._sigma = noise.sigmas
        self._i = self.BLOCK
        self._block = np.empty((0, 12))

    def __call__(self, state: State) -> State:
        if self._i == self.BLOCK:
            self._block = self._rng.standard_normal((self.BLOCK, 12)) * self._sigma
            self._i = 0
        d = self._block[self._i]
        self._i += 1
        eta, eta_dot = state.eta + d[6:9], state.eta_dot + d[9:12]
        return State(state.t, state.xi + d[0:3], state.xi_dot + d[3:6], eta, eta_dot,
                     frames.r1(eta) @ eta_dot)


class _Stats:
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
                self.torque_max = max(self.torque_max, float(np.linalg.norm(res[:, 3:],
                                                                            axis=1).max()))
                self.force_max = max(self.force_max, float(np.linalg.norm(res[:, :3],
                                                                          axis=1).max()))

    def result(self, rows_flown: int, rows_kept: int) -> dict[str, Any]:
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


class _Timeline:
    """The steps at which something happens outside the control law: a fault starts or ends
    (applied to the plant, told to the allocator, logged), or the ring buffer of a
    ``log_window`` wraps (its rows are folded into the running statistics)."""

    def __init__(self, faults: FaultSchedule, plant: Any, log: FlightLog, dt: float, n: int,
                 size: int) -> None:
        actions: list[tuple[int, int, Any]] = []
        for f in faults.faults:
            if isinstance(f, (RotorFailure, StuckJoint)):
                actions.append((_first_step(f.t, dt), 0, f))
            elif isinstance(f, Gust):
                actions.append((_first_step(f.t0, dt), 1, f))
                actions.append((_first_step(f.t1, dt), 2, f))
        actions.sort(key=lambda a: (a[0], a[1]))
        self._actions = [a for a in actions if a[0] < n]
        self._i = 0
        self._plant, self._log, self._n, self._size = plant, log, n, size
        self._gusts: list[Gust] = []
        self.base = 0  # step of ring row 0
        self._wrap = size  # next step that starts a new ring block (>= n: never)
        self.failed: frozenset[int] | None = None
        self.stats = _Stats()
        noise = faults.noise
        if noise is not None:
            log.events.append((0.0, "WARN", f"fault: {noise.describe()}"))

    def next_step(self) -> int:
        k = self._actions[self._i][0] if self._i < len(self._actions) else self._n
        return min(k, self._wrap)

    def fire(self, k: int, t: float) -> int:
        """Do what happens at step k (state time t); returns the next such step."""
        if k == self._wrap:
            self.stats.fold(self._log, self._size)
            self.base, self._wrap = k, k + self._size
        plant, events = self._plant, self._log.events
        while self._i < len(self._actions) and self._actions[self._i][0] == k:
            _, what, f = self._actions[self._i]
            self._i += 1
            if isinstance(f, RotorFailure):
                plant.fail_rotor(f.rotor - 1)
                self.failed = frozenset(plant.failed_rotors)
                healthy = [i + 1 for i in range(plant.geometry.n_rotors) if i not in self.failed]
                events.append((t, "WARN", f"fault: {f.describe()}; the allocator re-allocates "
                               f"over rotors {', '.join(map(str, healthy))}"))
            elif isinstance(f, StuckJoint):
                angle = plant.stick_joint(f.joint)
                events.append((t, "WARN", f"fault: {f.describe()} at {angle:+.4f} rad "
                               "(the allocator is not told)"))
            elif what == 1:
                self._gusts.append(f)
                plant.set_external_force(np.sum([g.force for g in self._gusts], axis=0))
                events.append((t, "WARN", f"fault: {f.describe()}"))
            else:
                self._gusts.remove(f)
                plant.set_external_force(np.sum([g.force for g in self._gusts], axis=0)
                                         if self._gusts else (0.0, 0.0, 0.0))
                events.append((t, "INFO", f"gust ({', '.join(f'{v:g}' for v in f.force)}) N "
                               "ended"))
        return self.next_step()


#: Row fields that are finite in every row of a healthy flight (reported otherwise).
_FINITE_FIELDS = ("eta", "eta_d", "eta_dot", "xi", "xi_d", "xi_dot", "alpha1", "alpha1_dot",
                  "alpha2_dot", "force", "torque", "f13_hat", "f2_hat", "w_c_norm", "w_b_norm",
                  "quat", "servo", "push", "thrust", "rotor_speed")
_EXC_FIELDS = ("exc_t", "p1_lambda_min", "p1_rank", "p2_lambda_min", "p2_rank")


def _report_non_finite(log: FlightLog) -> None:
    """An ERROR event naming every logged field that holds NaN or inf, and when it first
    does: nothing non-finite is in a log without being reported."""
    bad, first = [], math.inf
    for name in _FINITE_FIELDS:
        value = getattr(log, name)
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


def _finish_rows(log: FlightLog, k: int, j: int, base: int, size: int, dt: float) -> None:
    """Turn the buffers into the rows flown, in time order: the first j + 1 rows when the
    buffer never wrapped, else the ring unrolled so that it ends at step k."""
    rows = j + 1
    names = [name for name, value in vars(log).items()
             if isinstance(value, np.ndarray) and name not in _EXC_FIELDS and name != "t"
             and value.shape[:1] == (size,)]
    if base == 0:
        if rows < size:
            for name in names:
                setattr(log, name, getattr(log, name)[:rows])
            je = (rows - 1) // EXCITATION_EVERY + 1
            for name in _EXC_FIELDS:
                setattr(log, name, getattr(log, name)[:je])
            log.t = log.t[:rows]
        return
    order = np.r_[rows:size, 0:rows]
    for name in names:
        setattr(log, name, getattr(log, name)[order])
    log.t = (k + 1 - size + np.arange(size)) * dt
    exc_t = log.exc_t
    keep = np.flatnonzero(np.isfinite(exc_t) & (exc_t >= log.t[0] - 0.5 * dt))
    keep = keep[np.argsort(exc_t[keep], kind="stable")]
    for name in _EXC_FIELDS:
        setattr(log, name, getattr(log, name)[keep])


def _stop(code: int, value: float, t: float) -> tuple[str, str]:
    """Status and message of a `_record.record_step` exit code at time t (s)."""
    if code == _record.NON_FINITE:
        return "diverged", f"non-finite state or command at t = {t:.3f} s"
    if code == _record.SINGULAR:
        where = (f"within {SINGULARITY_MARGIN} rad of" if abs(value) < math.pi / 2
                 else "past")  # (crossed within one step)
        return "singularity", (
            f"pitch {value:+.3f} rad {where} the Euler singularity at +-pi/2, t = {t:.3f} s")
    return "diverged", f"tracking error {value:.3g} beyond {RUNAWAY_ERROR} at t = {t:.3f} s"
