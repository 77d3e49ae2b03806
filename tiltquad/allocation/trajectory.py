"""Allocation along a whole trajectory, and the wrench the paper's reference needs
(docs/allocation.md, "Trajectories").

`check_trajectory` allocates a wrench trajectory in order, each call given the previous answer
(as in flight), and summarises it in a `TrajectoryReport` (`format_report` prints it).
`paper_reference_wrenches` is the paper's eq. (3) inverted along a 6-DOF reference, with R1 of
eq. (2):

    u     = R_E2B(eta_d) (m xi_d'' - m g - F_f(xi_d')),
    tau_b = I w_d' + w_d x I w_d - tau_f^b(w_d),
    w_d   = R1(eta_d) eta_d',   w_d' = R1 eta_d'' + R1' eta_d'.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from .. import frames
from ..model import vehicle_params
from ..plants import damping_force, damping_torque
from ..references import PAPER_REFERENCE, Reference, sample_block
from ..uncertainty import Uncertainty

if TYPE_CHECKING:
    from .allocator import Allocator
    from .answer import Allocation


@dataclass(frozen=True)
class TrajectoryReport:
    """Feasibility of a wrench trajectory, instant by instant (N instants, n rotors).

    Attributes:
        times: sample times, shape (N,), s.
        feasible: per instant, shape (N,), bool.
        margin: per instant (see :class:`Allocation`), shape (N,).
        thrust: shape (N, n), N. servo, push: shape (N, n), rad.
        fraction_feasible: share of feasible instants, in [0, 1].
        fraction_qp: share of instants answered by a QP (the pseudo-inverse broke a limit).
        worst_margin: the smallest margin; worst_time: when (s).
        max_residual: the largest residual component over the trajectory, N or N m.
        saturated: time ranges (t_start, t_end) in s where some limit is active.
        saturated_limits: per range, the limits active in it.
        infeasible: time ranges where the demand is infeasible.
        peak_thrust: the largest T_i, N; peak_thrust_time (s), peak_thrust_rotor (0-based
            index; MuJoCo rotor ``thrust{index+1}``).
        thrust_max: T_max of that rotor, N.
        peak_servo, peak_push: the largest |alpha_i|, |beta_i|, rad.
        peak_tilt: the largest angle between a thrust vector and its arm's z axis,
            arccos(cos alpha cos beta), rad.
    """

    times: np.ndarray
    feasible: np.ndarray
    margin: np.ndarray
    thrust: np.ndarray
    servo: np.ndarray
    push: np.ndarray
    fraction_feasible: float
    fraction_qp: float
    worst_margin: float
    worst_time: float
    max_residual: float
    saturated: tuple[tuple[float, float], ...]
    saturated_limits: tuple[tuple[str, ...], ...]
    infeasible: tuple[tuple[float, float], ...]
    peak_thrust: float
    peak_thrust_time: float
    peak_thrust_rotor: int
    thrust_max: float
    peak_servo: float
    peak_push: float
    peak_tilt: float


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, end] (inclusive) of consecutive True entries."""
    runs, start = [], None
    for k, flag in enumerate(flags.tolist()):
        if flag and start is None:
            start = k
        elif not flag and start is not None:
            runs.append((start, k - 1))
            start = None
    if start is not None:
        runs.append((start, len(flags) - 1))
    return runs


def check_trajectory(
    allocator: Allocator,
    times: Sequence[float] | np.ndarray,
    wrenches: Sequence[Sequence[float]] | np.ndarray,
    *,
    failed: Iterable[int] | None = None,
) -> TrajectoryReport:
    """Allocate a whole wrench trajectory in order (each call given the previous answer: its
    angles held where undefined, the continuity term, the allocator's rate limits if set).

    Args:
        allocator: the allocator.
        times: sample times, shape (N,), s, N >= 1.
        wrenches: demanded [u; tau_b] per instant, shape (N, 6), N and N m.
        failed: failed rotors for every instant (None: the allocator's default).

    Returns:
        The :class:`TrajectoryReport`.

    Raises:
        TypeError: ``times`` or ``wrenches`` is complex (its imaginary part would be dropped).
        ValueError: shapes do not match, or a wrench is not finite (names instant and component).
    """
    t, w = np.asarray(times), np.asarray(wrenches)
    for name, raw in (("times", t), ("wrenches", w)):
        if raw.dtype.kind == "c":
            raise TypeError(f"{name} must be real, got a {raw.dtype} array of shape {raw.shape}")
    t = np.asarray(t, dtype=float)
    w = np.asarray(w, dtype=float)
    if t.ndim != 1 or t.size == 0 or w.shape != (t.size, 6):
        raise ValueError(f"need times (N,) and wrenches (N, 6), got {t.shape} and {w.shape}")
    failed_set = None if failed is None else frozenset(failed)
    answers: list[Allocation] = []
    previous = None
    for k in range(t.size):
        try:
            previous = allocator.allocate(w[k], previous, failed_set)
        except ValueError as err:
            raise ValueError(f"at t = {t[k]:.6g} s (instant {k}): {err}") from err
        answers.append(previous)
    feasible = np.array([a.feasible for a in answers])
    margin = np.array([a.margin for a in answers])
    thrust = np.array([a.thrust for a in answers])
    servo = np.array([a.servo for a in answers])
    push = np.array([a.push for a in answers])
    saturated_flags = np.array(
        [any(not s.startswith("failed") for s in a.active) or not a.feasible for a in answers]
    )
    ranges, limits = [], []
    for start, end in _runs(saturated_flags):
        ranges.append((float(t[start]), float(t[end])))
        names = sorted({s for a in answers[start : end + 1] for s in a.active
                        if not s.startswith("failed")})
        limits.append(tuple(names))
    worst = int(np.argmin(margin))
    peak_k, peak_i = np.unravel_index(int(np.argmax(thrust)), thrust.shape)
    tilt = np.arccos(np.clip(np.cos(servo) * np.cos(push), -1.0, 1.0))
    tilt = np.where(thrust > allocator.hold_thrust, tilt, 0.0)
    return TrajectoryReport(
        times=t,
        feasible=feasible,
        margin=margin,
        thrust=thrust,
        servo=servo,
        push=push,
        fraction_feasible=float(feasible.mean()),
        fraction_qp=float(np.mean([a.stage == "qp" for a in answers])),
        worst_margin=float(margin[worst]),
        worst_time=float(t[worst]),
        max_residual=float(max(np.abs(a.residual).max() for a in answers)),
        saturated=tuple(ranges),
        saturated_limits=tuple(limits),
        infeasible=tuple(
            (float(t[s]), float(t[e])) for s, e in _runs(~feasible)
        ),
        peak_thrust=float(thrust[peak_k, peak_i]),
        peak_thrust_time=float(t[peak_k]),
        peak_thrust_rotor=int(peak_i),
        thrust_max=float(allocator.thrust_max[peak_i]),
        peak_servo=float(np.abs(servo).max()),
        peak_push=float(np.abs(push).max()),
        peak_tilt=float(tilt.max()),
    )


def format_report(report: TrajectoryReport) -> str:
    """A human-readable block of a :class:`TrajectoryReport` (for the CLI)."""
    n = report.times.size
    deg = math.degrees

    def ranges(items: tuple[tuple[float, float], ...]) -> str:
        if not items:
            return "none"
        shown = ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in items[:8])
        return shown + (f", ... ({len(items)} ranges)" if len(items) > 8 else "")

    lines = [
        f"allocation along the trajectory: {n} instants, t = {report.times[0]:.3f} .. "
        f"{report.times[-1]:.3f} s",
        f"  feasible:     {100 * report.fraction_feasible:.1f} % "
        f"({int(report.feasible.sum())} / {n}); answered by QP: {100 * report.fraction_qp:.1f} %",
        f"  worst margin: {report.worst_margin:+.4f} at t = {report.worst_time:.3f} s "
        f"(slack / T_max; < 0: infeasible)",
        f"  max residual: {report.max_residual:.3g} (N, N m)",
        f"  saturation:   {ranges(report.saturated)}",
    ]
    for (a, b), names in list(zip(report.saturated, report.saturated_limits, strict=True))[:8]:
        lines.append(f"                {a:.3f}-{b:.3f} s: {', '.join(names) or 'infeasible'}")
    lines += [
        f"  infeasible:   {ranges(report.infeasible)}",
        f"  peak thrust:  {report.peak_thrust:.3f} N "
        f"({100 * report.peak_thrust / report.thrust_max:.1f} % of T_max) on rotor "
        f"{report.peak_thrust_rotor + 1} (index {report.peak_thrust_rotor}) at "
        f"t = {report.peak_thrust_time:.3f} s",
        f"  peak tilt:    servo {report.peak_servo:.3f} rad ({deg(report.peak_servo):.1f} deg), "
        f"push {report.peak_push:.3f} rad ({deg(report.peak_push):.1f} deg), "
        f"off the arm's z {report.peak_tilt:.3f} rad ({deg(report.peak_tilt):.1f} deg)",
    ]
    return "\n".join(lines)


def paper_reference_wrenches(
    model: mujoco.MjModel,
    times: Sequence[float] | np.ndarray,
    *,
    uncertainty: Uncertainty | None = None,
    reference: Reference = PAPER_REFERENCE,
) -> np.ndarray:
    """The body wrench that makes the vehicle follow a 6-DOF reference exactly (eq. 3 inverted).

    With eta_d, xi_d and their derivatives from ``reference``:

        u     = R_E2B(eta_d) (m xi_d'' - m g - F_f(xi_d')),
        tau_b = I w_d' + w_d x I w_d - tau_f^b(w_d),
        w_d   = R1(eta_d) eta_d',   w_d' = R1 eta_d'' + R1' eta_d',

    m and g from the model (``vehicle_params``; g = [0, 0, -9.81] m/s^2, z up), I(t) the true
    inertia (Table 1: nominal + ``uncertainty.inertia_variation``), F_f = -d(t)|xi'| xi' (Table
    2) and tau_f^b = -g(t)|w| w (Table 1), as in ``PaperPlant`` (frozen inertia).

    Args:
        model: the compiled tiltquad model.
        times: sample times, shape (N,), s.
        uncertainty: true time-varying parameters; None means Tables 1 and 2
            (``Uncertainty()``), ``Uncertainty.none()`` a rigid body in vacuum.
        reference: the 6-DOF reference (default: the paper's, Sect. 4).

    Returns:
        [u; tau_b] per instant, shape (N, 6), N and N m, body frame, about the centre of mass.
    """
    params = vehicle_params(model)
    unc = uncertainty if uncertainty is not None else Uncertainty()
    mass = params.mass
    out = []
    t_all = np.asarray(times, dtype=float).ravel()
    block = sample_block(reference, t_all)
    for k, t in enumerate(t_all.tolist()):
        eta, eta_dot, eta_ddot = block[k, 0]
        _, vel, acc = block[k, 1]
        force_world = mass * acc - mass * params.gravity - damping_force(
            vel, unc.trans_damping(t)
        )
        u = frames.rot_e2b(eta) @ force_world
        omega = frames.body_rates(eta, eta_dot)
        omega_dot = frames.body_rates(eta, eta_ddot) + frames.r1_dot_times(eta, eta_dot)
        inertia = unc.inertia(t, params.inertia)
        tau = (
            inertia * omega_dot
            + np.cross(omega, inertia * omega)
            - damping_torque(omega, unc.rot_damping(t))
        )
        out.append(np.concatenate([u, tau]))
    return np.array(out).reshape(-1, 6)
