"""The closed loop: plant state -> controller -> (allocation) -> plant, at the control period
of the plant, recorded into a `FlightLog`.

Exit statuses: ``completed``; ``diverged`` (a non-finite state or command, or a tracking error
beyond `RUNAWAY_ERROR`); ``singularity`` (|theta| within `SINGULARITY_MARGIN` of pi/2, where
eq. (2) and the paper's controllers break down); ``floor`` (the MuJoCo vehicle touched the
ground). Whatever was recorded up to the exit is kept.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from threadpoolctl import threadpool_limits

from .control import SixDofController
from .plants import Plant, true_f13, true_f2
from .state import Wrench
from .trajectories import PAPER_REFERENCE, Reference

STATUSES = ("completed", "diverged", "singularity", "floor")
#: |theta| closer than this to pi/2 (rad) stops the run with status 'singularity'.
SINGULARITY_MARGIN = 0.05
#: A tracking error beyond this (rad or m) stops the run with status 'diverged'.
RUNAWAY_ERROR = 100.0
#: P1/P2 excitation (lambda_min, rank) is sampled every this many control steps (the dense
#: P2 needs a full eigendecomposition, about 1 ms).
EXCITATION_EVERY = 100


@dataclass
class FlightLog:
    """Everything one flight recorded, one row per control step (N rows, t = k dt).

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
    #: (t, level, text) events: saturation begins/ends, faults, exit. level: INFO/WARN/ERROR.
    events: list[tuple[float, str, str]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Simulated time actually flown, s."""
        return float(self.t[-1]) if self.t.size else 0.0


def _alloc(n: int, width: int | None = 3) -> np.ndarray:
    return np.full((n, width) if width else n, np.nan)


def simulate(
    plant: Plant,
    controller: SixDofController,
    duration: float,
    *,
    reference: Reference = PAPER_REFERENCE,
    allocator: Any = None,
    seed: int = 0,
    plant_name: str = "paper",
    progress: Callable[[int], None] | None = None,
) -> FlightLog:
    """Fly ``controller`` on ``plant`` for ``duration`` s along ``reference``.

    With an ``allocator`` (`tiltquad.allocation.Allocator`) each body wrench is turned into
    servo and push angles and rotor speeds (`tiltquad.mujoco_plant.ActuatorCommand`) for a
    `MujocoPlant`; without one the wrench goes to the plant as it is (the paper plant, or the
    MuJoCo plant's ideal-wrench mode). The controller's period must equal the plant's control
    period. ``progress`` is called with the number of steps done every 1000 steps. Returns a
    `FlightLog` whose status says how the run ended.
    """
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    if not math.isclose(controller.dt, plant.dt, rel_tol=1e-12):
        raise ValueError(
            f"controller period {controller.dt} s differs from the plant's {plant.dt} s"
        )
    dt = plant.dt
    steps = int(round(duration / dt))
    n = steps + 1
    ne = n // EXCITATION_EVERY + 1
    vec3 = ("eta", "eta_d", "eta_dot", "xi", "xi_d", "xi_dot", "alpha1", "alpha1_dot",
            "alpha2_dot", "force", "torque", "f13_hat", "f13_true", "f2_hat", "f2_true")
    log = FlightLog(
        controller=controller.name, plant=plant_name, seed=seed, dt=dt, t=np.arange(n) * dt,
        **{name: _alloc(n) for name in vec3},
        **{name: _alloc(n, None) for name in ("w_c_norm", "w_b_norm", "l1_norm", "l2_norm")},
        exc_t=np.full(ne, np.nan), p1_lambda_min=np.full(ne, np.nan),
        p1_rank=np.full(ne, -1), p2_lambda_min=np.full(ne, np.nan), p2_rank=np.full(ne, -1),
    )
    params, unc = plant.params, plant.uncertainty
    rot, tra = controller.rotational, controller.translational
    has_p = hasattr(rot, "scheme")
    mujoco_run = hasattr(plant, "achieved_wrench")
    if mujoco_run:
        for name, width in (("quat", 4), ("servo", 4), ("push", 4), ("rotor_speed", 4),
                            ("thrust", 4), ("wrench_achieved", 6)):
            setattr(log, name, _alloc(n, width))
    if allocator is not None:
        from .mujoco_plant import ActuatorCommand

        if not mujoco_run:
            raise ValueError("an allocator needs a MuJoCo plant (the paper plant takes wrenches)")
        log.alloc_margin = _alloc(n, None)
        log.alloc_feasible = np.zeros(n, dtype=bool)
    controller.reset()
    state = plant.reset()
    start = time.perf_counter()
    status, message, k = "completed", "", 0
    previous, saturated = None, False
    with threadpool_limits(1):  # tiny linear algebra: BLAS threads only add latency
        for k in range(n):
            out = controller.update(state, reference)
            r, tr = out.rotational, out.translational
            log.eta[k] = state.eta
            log.eta_d[k] = state.eta - r.error
            log.eta_dot[k] = state.eta_dot
            log.xi[k] = state.xi
            log.xi_d[k] = state.xi - tr.error
            log.xi_dot[k] = state.xi_dot
            log.alpha1[k] = r.alpha
            log.alpha1_dot[k] = r.alpha_dot
            log.alpha2_dot[k] = tr.alpha_dot
            log.force[k] = out.wrench.force
            log.torque[k] = out.wrench.torque
            log.f13_hat[k] = r.estimate
            log.f2_hat[k] = tr.estimate
            if has_p:
                log.w_c_norm[k] = rot.scheme.weight_norm()
                log.w_b_norm[k] = tra.scheme.weight_norm()
                log.l1_norm[k] = math.sqrt(float(rot.scheme.leak_norms @ rot.scheme.leak_norms))
                log.l2_norm[k] = math.sqrt(float(tra.scheme.leak_norms @ tra.scheme.leak_norms))
                if k % EXCITATION_EVERY == 0:
                    j = k // EXCITATION_EVERY
                    e1, e2 = rot.excitation(), tra.excitation()
                    log.exc_t[j] = state.t
                    log.p1_lambda_min[j], log.p1_rank[j] = e1.lambda_min, e1.rank
                    log.p2_lambda_min[j], log.p2_rank[j] = e2.lambda_min, e2.rank
            else:
                log.w_c_norm[k] = np.linalg.norm(rot.w13)
                log.w_b_norm[k] = np.linalg.norm(tra.w)
            status, message = _check(state, out, k)
            command: Any = out.wrench
            if allocator is not None and status == "completed":
                previous = allocator.allocate(out.wrench.as_vector(), previous)
                command = ActuatorCommand(previous.servo, previous.push, previous.rotor_speed)
                log.alloc_margin[k] = previous.margin
                log.alloc_feasible[k] = previous.feasible
                if not previous.feasible:  # the filters must see what the plant gets
                    achieved = previous.achieved
                    controller.applied(Wrench(achieved[:3], achieved[3:]))
                if previous.feasible == saturated:
                    saturated = not previous.feasible
                    text = (f"allocation saturated ({', '.join(previous.active) or 'limits'}), "
                            f"margin {previous.margin:.3g}" if saturated else
                            f"allocation feasible again, margin {previous.margin:.3g}")
                    log.events.append((state.t, "WARN" if saturated else "INFO", text))
            if mujoco_run:
                log.quat[k] = plant.quat
                log.servo[k] = plant.servo
                log.push[k] = plant.push
                log.thrust[k] = plant.thrust
                # The command issued at this step (the plant's is still the previous one).
                log.rotor_speed[k] = previous.rotor_speed if allocator is not None else 0.0
                if status == "completed" and plant.touching_floor():
                    status = "floor"
                    message = f"the vehicle touched the floor at t = {state.t:.3f} s"
            if status != "completed" or k == steps:
                break
            try:
                state = plant.step(command)
            except RuntimeError as exc:  # mujoco_plant.PhysicsError
                status, message = "diverged", str(exc)
                break
            if progress is not None and (k + 1) % 1000 == 0:
                progress(k + 1)
    if k < steps:
        _truncate_log(log, k + 1)
    if mujoco_run:
        if allocator is not None:  # A f of the measured gimbal angles and actual thrusts
            from .model import wrenches_from_angles

            log.wrench_achieved[:] = wrenches_from_angles(plant.geometry, log.servo, log.push,
                                                          log.thrust)
        else:  # ideal-wrench mode: the wrench applied is the one commanded
            log.wrench_achieved[:] = np.hstack([log.force, log.torque])
    log.f13_true[:] = true_f13(log.t, log.eta, log.eta_dot, log.alpha1, log.alpha1_dot,
                               params, unc)
    log.f2_true[:] = true_f2(log.t, log.xi_dot, log.alpha2_dot, params, unc)
    log.wall_s = time.perf_counter() - start
    log.status, log.message = status, message
    log.events.append((log.duration_s, "INFO" if status == "completed" else "ERROR",
                       f"exit: {status}" + (f" ({message})" if message else "")))
    return log


def _check(state, out, k: int) -> tuple[str, str]:
    # One dot product per vector: NaN and inf propagate into the sum.
    total = sum(float(v @ v) for v in (state.xi, state.xi_dot, state.eta, state.eta_dot,
                                        out.wrench.force, out.wrench.torque))
    if not math.isfinite(total):
        return "diverged", f"non-finite state or command at t = {state.t:.3f} s"
    if abs(float(state.eta[1])) > math.pi / 2 - SINGULARITY_MARGIN:
        return "singularity", (
            f"pitch {float(state.eta[1]):+.3f} rad within {SINGULARITY_MARGIN} rad of the "
            f"Euler singularity at t = {state.t:.3f} s"
        )
    err = max(float(abs(out.rotational.error).max()), float(abs(out.translational.error).max()))
    if err > RUNAWAY_ERROR:
        return "diverged", f"tracking error {err:.3g} beyond {RUNAWAY_ERROR} at t = {state.t:.3f} s"
    return "completed", ""


def _truncate_log(log: FlightLog, n: int) -> None:
    for name, value in vars(log).items():
        if isinstance(value, np.ndarray) and value.shape[0] == log.t.shape[0] and name != "t":
            setattr(log, name, value[:n])
    j = (n - 1) // EXCITATION_EVERY + 1
    for name in ("exc_t", "p1_lambda_min", "p1_rank", "p2_lambda_min", "p2_rank"):
        setattr(log, name, getattr(log, name)[:j])
    log.t = log.t[:n]
