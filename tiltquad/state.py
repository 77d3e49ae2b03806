"""Plain data passed between plant, controller and allocator.

Conventions (used everywhere in the package): SI units, radians, world frame z up with gravity
along -z. Euler angles are ZYX (roll phi, pitch theta, yaw psi) as in eq. (1) of the paper.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class State:
    """Rigid-body state of the core body at time ``t`` (s).

    Attributes:
        t: time (s).
        xi: position of the centre of mass in the world frame, shape (3,), m.
        xi_dot: its velocity in the world frame, shape (3,), m/s.
        eta: ZYX Euler angles [phi, theta, psi], shape (3,), rad.
        eta_dot: Euler angle rates, shape (3,), rad/s.
        omega_b: body angular velocity [p, q, r] = R1(eta) eta_dot, shape (3,), rad/s (eq. 2).
    """

    t: float
    xi: np.ndarray
    xi_dot: np.ndarray
    eta: np.ndarray
    eta_dot: np.ndarray
    omega_b: np.ndarray


@dataclass(frozen=True)
class Wrench:
    """A body wrench demanded by a controller.

    Attributes:
        force: force u in the body frame, shape (3,), N (the paper's u in eq. 3).
        torque: torque tau_b in the body frame about the centre of mass, shape (3,), N m.
            The paper's generalised torque is tau = R1(eta)^T tau_b.
    """

    force: np.ndarray
    torque: np.ndarray

    def as_vector(self) -> np.ndarray:
        """The wrench as [force; torque], shape (6,)."""
        return np.concatenate([self.force, self.torque])


@dataclass(frozen=True)
class VehicleParams:
    """Nominal rigid-body numbers of the vehicle, read from the compiled MuJoCo model
    (``tiltquad.model.vehicle_params``) so that no number is written twice.

    Attributes:
        mass: total mass m_v, kg.
        inertia: principal inertia diag(Ixx, Iyy, Izz) at zero tilt about the centre of mass,
            shape (3,), kg m^2.
        gravity: gravity acceleration vector in the world frame, shape (3,), m/s^2 (z up:
            [0, 0, -9.81]).
    """

    mass: float
    inertia: np.ndarray
    gravity: np.ndarray

    @property
    def weight(self) -> np.ndarray:
        """The gravity force F_g = m_v g in the world frame, shape (3,), N (Open point 2,
        docs/paper.md)."""
        return self.mass * self.gravity


def _state_maker():
    """make(t, v): ``State(t, v[0:3], v[3:6], v[6:9], v[9:12], v[12:15])``. State is a frozen
    dataclass without __post_init__, so filling its __dict__ is all its __init__ does, at a
    third of the cost (frozen __init__ goes through object.__setattr__ per field); if State
    ever changes shape, the plain constructor is used."""
    names = tuple(f.name for f in dataclasses.fields(State))
    if (names != ("t", "xi", "xi_dot", "eta", "eta_dot", "omega_b")
            or hasattr(State, "__post_init__") or hasattr(State, "__slots__")):
        return lambda t, v: State(t, v[0:3], v[3:6], v[6:9], v[9:12], v[12:15])
    new = object.__new__

    def make(t: float, v: np.ndarray) -> State:
        state = new(State)
        fields = state.__dict__
        fields["t"] = t
        fields["xi"] = v[0:3]
        fields["xi_dot"] = v[3:6]
        fields["eta"] = v[6:9]
        fields["eta_dot"] = v[9:12]
        fields["omega_b"] = v[12:15]
        return state

    return make


#: ``state_from_vector(t, v)``: the `State` at time t (s) of a state vector v (15,) = [xi,
#: xi_dot, eta, eta_dot, omega_b] (its fields are views of v: pass a copy to keep it).
state_from_vector = _state_maker()
