"""Plants behind one interface: `PaperPlant`, the paper's own model (eq. 3); the MuJoCo plant
lives in `tiltquad.mujoco_plant` and follows the same `Plant` protocol.

PaperPlant integrates eq. (3) for the full 6-DOF vehicle, the two subsystems coupled through
R_E2B(eta):

    J(eta) eta_ddot + C(eta, eta_dot) eta_dot = R1^T (tau_b + tau_f^b)
    m_v xi_ddot = R_E2B^T u + F_g + F_f

with the time-varying inertia and damping of Tables 1 and 2 (`tiltquad.uncertainty`; the
equations and the open points cited here are in docs/equations.md):

* tau_f^b = -g(t) |omega_b| omega_b is a body-frame damping torque on the body rates, so its
  generalised form is R1^T tau_f^b like the control torque (Open point 3); the paper adds its
  tau_f to tau directly, which differs by R1^T.
* F_f = -d(t) |xi_dot| xi_dot in the world frame; F_g = m_v g with g = [0, 0, -9.81] (z up,
  Open point 2).
* Frozen inertia (Open point 9): I_v(t) enters J and C, the R1^T I_v_dot R1 eta_dot term is
  dropped, as in MuJoCo when `body_inertia` is rewritten each step.

Integrator: classical Runge-Kutta 4 with the wrench (u, tau_b, both body frame) held over each
control step (zero-order hold, as a real actuator command) and the time-varying parameters
evaluated at the stage times. The dynamics are smooth with time scales of 0.1 s or more, so
RK4 at 1 ms has a local error far below 1e-9 rad and the plant is an accurate oracle for the
MuJoCo cross-check; ``substeps`` subdivides the control step if a user wants it finer.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from . import _kernels, frames
from .state import State, VehicleParams, Wrench
from .uncertainty import Sinusoids, Uncertainty


class Plant(Protocol):
    """What `tiltquad.sim.simulate` needs of a plant.

    Attributes:
        dt: the control period, s.
        params: nominal vehicle parameters (mass, inertia, gravity).
        uncertainty: the true time-varying parameters.
    """

    dt: float
    params: VehicleParams
    uncertainty: Uncertainty

    def reset(self) -> State:
        """Back to the initial state; returns it."""
        ...

    def step(self, command: Any) -> State:
        """Apply ``command`` over one control period; returns the new state."""
        ...


def damping_torque(omega_b: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Body-frame rotational damping tau_f^b = -g |omega_b| omega_b, (3,), N m (Table 1)."""
    return -g * np.abs(omega_b) * omega_b


def damping_force(xi_dot: np.ndarray, d: np.ndarray) -> np.ndarray:
    """World-frame translational damping F_f = -d |xi_dot| xi_dot, (3,), N (Table 2)."""
    return -d * np.abs(xi_dot) * xi_dot


def _body_rates(eta: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    """omega_b = R1(eta) eta_dot, eq. (2), in scalar arithmetic; (3,), rad/s."""
    phi, theta, _ = eta.tolist()
    dphi, dtheta, dpsi = eta_dot.tolist()
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([dphi - st * dpsi, cf * dtheta + sf * ct * dpsi,
                     -sf * dtheta + cf * ct * dpsi])


def _initial_vector(name: str, value: Any) -> np.ndarray:
    """``value`` (xi0 or eta0 of a plant) as a new float array (3,), zeros for None.

    Raises:
        TypeError: not real numbers (complex, bool, strings ...); the message names it.
        ValueError: not shape (3,), or not finite (a None entry is NaN); the message names it
            and shows the value on one line.
    """
    if value is None:
        return np.zeros(3)
    shown = value.tolist() if isinstance(value, np.ndarray) else value  # one line
    try:
        raw = np.asarray(value)
        out = np.array(raw, dtype=float) if raw.dtype.kind in "iufO" else None
    except (TypeError, ValueError):
        out = None
    if out is None:
        raise TypeError(f"{name} must be 3 real numbers, got {shown!r}")
    if out.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got shape {out.shape}: {shown!r}")
    if not all(map(math.isfinite, out.tolist())):
        raise ValueError(f"{name} must be finite, got {shown!r}")
    return out


def _columns(s: Sinusoids) -> np.ndarray:
    """Per axis (mean, amplitude, omega, phase), shape (3, 4)."""
    return np.ascontiguousarray(
        np.array([s.mean, s.amplitude, s.omega, s.phase], dtype=float).T)


class PaperPlant:
    """The paper's 6-DOF model, eq. (3), integrated with RK4 (see the module docstring).

    Args:
        params: nominal mass, inertia and gravity (from the compiled MuJoCo model).
        uncertainty: true time-varying inertia and damping (Tables 1 and 2 by default).
        dt: control period, s (1 ms: the paper's filters have l = 10 ms).
        substeps: RK4 steps per control period.
        xi0, eta0: initial position (m) and Euler angles (rad), shape (3,), finite (None:
            zeros); velocities start at zero (Sect. 4).

    Raises:
        ValueError: ``dt`` not positive, ``substeps`` not a positive integer, ``xi0`` or
            ``eta0`` not of shape (3,) or not finite (the message names the value).
        TypeError: ``xi0`` or ``eta0`` not real numbers.
    """

    def __init__(
        self,
        params: VehicleParams,
        uncertainty: Uncertainty | None = None,
        *,
        dt: float = 1e-3,
        substeps: int = 1,
        xi0: np.ndarray | None = None,
        eta0: np.ndarray | None = None,
    ) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        xi0 = _initial_vector("xi0", xi0)
        eta0 = _initial_vector("eta0", eta0)
        self.params = params
        self.uncertainty = unc = uncertainty if uncertainty is not None else Uncertainty()
        # The constants of the compiled right-hand side (`_kernels.paper_rhs`).
        self._consts = (
            float(params.mass), np.asarray(params.gravity, dtype=float),
            np.asarray(params.inertia, dtype=float), _columns(unc.inertia_variation),
            _columns(unc.rot_damping), _columns(unc.trans_damping),
        )
        self.dt = float(dt)
        self.substeps = int(substeps)
        self._x0 = np.zeros(12)
        self._x0[0:3] = xi0
        self._x0[6:9] = eta0
        self.reset()

    def reset(self) -> State:
        """Back to the initial state at t = 0."""
        self.t = 0.0
        self._steps = 0
        self.x = self._x0.copy()
        return self.state

    @property
    def state(self) -> State:
        """The current `State`."""
        x = self.x
        eta, eta_dot = x[6:9].copy(), x[9:12].copy()
        return State(self.t, x[0:3].copy(), x[3:6].copy(), eta, eta_dot, _body_rates(eta, eta_dot))

    def derivative(self, t: float, x: np.ndarray, wrench: Wrench) -> np.ndarray:
        """dx/dt of the state x = [xi, xi_dot, eta, eta_dot] (12,) under a body wrench.

        eq. (3) is evaluated in its Newton-Euler form, I omega_dot + omega x I omega =
        tau_b + tau_f^b with omega = R1 eta_dot, then eta_ddot = R1^-1 (omega_dot - R1_dot
        eta_dot). For a frozen inertia this is the same equation as J eta_ddot + C eta_dot =
        R1^T (tau_b + tau_f^b) (the tests check it against `frames.inertia_and_coriolis`),
        compiled (`tiltquad._kernels.paper_rhs`) because RK4 calls it four times a step.
        """
        out = np.empty(12)
        _kernels.paper_rhs(t, np.asarray(x, dtype=float), wrench.force, wrench.torque,
                           *self._consts, out)
        return out

    def step(self, command: Wrench) -> State:
        """Hold the body wrench ``command`` over one control period; returns the new state."""
        _kernels.paper_rk4(self.x, self.t, self.dt / self.substeps, self.substeps,
                           np.asarray(command.force, dtype=float),
                           np.asarray(command.torque, dtype=float), *self._consts)
        self._steps += 1
        self.t = self._steps * self.dt
        return self.state
        return self.state


def true_f13(
    t: np.ndarray, eta: np.ndarray, eta_dot: np.ndarray, alpha1: np.ndarray,
    alpha1_dot: np.ndarray, params: VehicleParams, uncertainty: Uncertainty,
) -> np.ndarray:
    """The true F13 = tau_f - C(eta, eta_dot) alpha1 - J(eta) alpha1_dot of eq. (23) for N
    samples (t (N,), the others (N, 3)), with the true inertia and damping at each t, the
    generalised damping R1^T tau_f^b (Open point 3) and the Christoffel C (Open point 1);
    (N, 3), N m."""
    inertia = uncertainty.inertia(t, params.inertia)
    jm, c = frames.inertia_and_coriolis_batch(eta, eta_dot, inertia)
    sf, cf = np.sin(eta[:, 0]), np.cos(eta[:, 0])
    st, ct = np.sin(eta[:, 1]), np.cos(eta[:, 1])
    # omega_b = R1 eta_dot and R1^T tau, eq. (2), row by row.
    p = eta_dot[:, 0] - st * eta_dot[:, 2]
    q = cf * eta_dot[:, 1] + sf * ct * eta_dot[:, 2]
    r = -sf * eta_dot[:, 1] + cf * ct * eta_dot[:, 2]
    tb = damping_torque(np.stack([p, q, r], axis=1), uncertainty.rot_damping(t))
    tau_f = np.stack([
        tb[:, 0],
        cf * tb[:, 1] - sf * tb[:, 2],
        -st * tb[:, 0] + sf * ct * tb[:, 1] + cf * ct * tb[:, 2],
    ], axis=1)
    return (tau_f - np.einsum("nij,nj->ni", c, alpha1)
            - np.einsum("nij,nj->ni", jm, alpha1_dot))


def true_f2(
    t: np.ndarray, xi_dot: np.ndarray, alpha2_dot: np.ndarray, params: VehicleParams,
    uncertainty: Uncertainty,
) -> np.ndarray:
    """The true F2 = F_f / m_v - alpha2_dot of eq. (43) for N samples (t (N,), the others
    (N, 3)); (N, 3), m/s^2."""
    d = uncertainty.trans_damping(t)
    return damping_force(xi_dot, d) / params.mass - alpha2_dot
