"""`PaperPlant`: the paper's own model, eq. (3), for the full 6-DOF vehicle, the two subsystems
coupled through R_E2B(eta):

    J(eta) eta_ddot + C(eta, eta_dot) eta_dot = R1^T (tau_b + tau_f^b)
    m_v xi_ddot = R_E2B^T u + F_g + F_f

with the time-varying inertia and damping of Tables 1 and 2 (`tiltquad.uncertainty`; the
equations and the open points cited here are in docs/paper.md):

* tau_f^b = -g(t) |omega_b| omega_b is a body-frame damping torque on the body rates, so its
  generalised form is R1^T tau_f^b like the control torque (Open point 3); the paper adds its
  tau_f to tau directly, which differs by R1^T.
* F_f = -d(t) |xi_dot| xi_dot in the world frame; F_g = m_v g with g = [0, 0, -9.81] (z up,
  Open point 2).
* Frozen inertia (Open point 9): I_v(t) enters J and C, the R1^T I_v_dot R1 eta_dot term is
  dropped, as in MuJoCo when `body_inertia` is rewritten each step.

Integrator: classical Runge-Kutta 4 with the wrench (u, tau_b, both body frame) held over each
control step (zero-order hold, as a real actuator command) and the time-varying parameters
evaluated at the stage times (`tiltquad.plants.kernels.paper_rk4`). The dynamics are smooth
with time scales of 0.1 s or more, so RK4 at 1 ms has a local error far below 1e-9 rad and the
plant is an accurate oracle for the MuJoCo cross-check; ``substeps`` subdivides the control
step if a user wants it finer.

Also here: the true F13 and F2 of a flight (eqs. (23), (43)), evaluated after the fact from
the plant's true parameters.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import frames
from ..state import State, VehicleParams, Wrench, state_from_vector
from ..uncertainty import Sinusoids, Uncertainty
from . import kernels as kern


def damping_torque(omega_b: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Body-frame rotational damping tau_f^b = -g |omega_b| omega_b, (3,) or (N, 3), N m
    (Table 1)."""
    return -g * np.abs(omega_b) * omega_b


def damping_force(xi_dot: np.ndarray, d: np.ndarray) -> np.ndarray:
    """World-frame translational damping F_f = -d |xi_dot| xi_dot, (3,) or (N, 3), N
    (Table 2)."""
    return -d * np.abs(xi_dot) * xi_dot


def initial_vector(name: str, value: Any) -> np.ndarray:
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
    return np.array([s.mean, s.amplitude, s.omega, s.phase], dtype=float).T


class PaperPlant:
    """The paper's 6-DOF model, eq. (3), integrated with RK4 (see the module docstring).

    Args:
        params: nominal mass, inertia and gravity (from the compiled MuJoCo model).
        uncertainty: true time-varying inertia and damping (Tables 1 and 2 by default).
        dt: control period, s (1 ms: the paper's filters have l = 10 ms).
        substeps: RK4 steps per control period.
        xi0, eta0: initial position (m) and Euler angles (rad), shape (3,), finite (None:
            zeros); velocities start at zero (Sect. 4).

    Attributes:
        kernel: the `tiltquad.plants.kernels.PaperKernel` the flight loop steps (the plant's
            own `step` runs the same kernel).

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
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive, got {dt}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        xi0 = initial_vector("xi0", xi0)
        eta0 = initial_vector("eta0", eta0)
        self.params = params
        self.uncertainty = unc = uncertainty if uncertainty is not None else Uncertainty()
        self.dt = float(dt)
        self.substeps = int(substeps)
        p = np.zeros(1, dtype=kern.PAPER_PARAMS)
        p["dt"], p["h"], p["substeps"] = self.dt, self.dt / self.substeps, self.substeps
        p["mass"] = float(params.mass)
        p["gravity"] = np.asarray(params.gravity, dtype=float)
        p["i0"] = np.asarray(params.inertia, dtype=float)
        p["inertia"] = _columns(unc.inertia_variation)
        p["gdamp"] = _columns(unc.rot_damping)
        p["ddamp"] = _columns(unc.trans_damping)
        self.kernel = kern.PaperKernel(params=p, x=np.zeros(12), wrench=np.zeros(6))
        self._x0 = np.zeros(12)
        self._x0[0:3] = xi0
        self._x0[6:9] = eta0
        self.reset()

    @property
    def x(self) -> np.ndarray:
        """The integrated state [xi, xi_dot, eta, eta_dot] (12,), a live view."""
        return self.kernel.x

    @property
    def t(self) -> float:
        """Time of the current state, s."""
        return int(self.kernel.params[0]["steps"]) * self.dt

    def reset(self) -> State:
        """Back to the initial state at t = 0."""
        self.kernel.params[0]["steps"] = 0
        self.kernel.x[:] = self._x0
        self.kernel.wrench[:] = 0.0
        return self.state

    @property
    def state(self) -> State:
        """The current `State`."""
        out = np.empty(15)
        kern.paper_state(self.kernel, out)
        return state_from_vector(self.t, out)

    def derivative(self, t: float, x: np.ndarray, wrench: Wrench) -> np.ndarray:
        """dx/dt of the state x = [xi, xi_dot, eta, eta_dot] (12,) under a body wrench.

        eq. (3) is evaluated in its Newton-Euler form, I omega_dot + omega x I omega =
        tau_b + tau_f^b with omega = R1 eta_dot, then eta_ddot = R1^-1 (omega_dot - R1_dot
        eta_dot). For a frozen inertia this is the same equation as J eta_ddot + C eta_dot =
        R1^T (tau_b + tau_f^b) (the tests check it against `frames.inertia_and_coriolis`).
        """
        out = np.empty(12)
        kern.paper_rhs(float(t), np.asarray(x, dtype=float),
                       np.asarray(wrench.force, dtype=float),
                       np.asarray(wrench.torque, dtype=float), self.kernel.params[0], out)
        return out

    def step(self, command: Wrench) -> State:
        """Hold the body wrench ``command`` over one control period; returns the new state.

        Raises:
            ValueError: the wrench is not finite.
        """
        w = np.concatenate([np.asarray(command.force, dtype=float),
                            np.asarray(command.torque, dtype=float)])
        code, _, _ = kern.step_wrench(self.kernel, w)
        if code:
            raise ValueError(f"the wrench must be finite, got {w.tolist()}")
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
    omega_b = frames.body_rates(eta, eta_dot)
    tau_f = frames.generalised_torque(eta, damping_torque(omega_b, uncertainty.rot_damping(t)))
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
