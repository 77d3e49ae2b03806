"""The time-varying ("unknown") parameters of Tables 1 and 2.

Every parameter is p(t) = mean + amplitude * sin(omega t + phase), per axis:

* inertia (Table 1): Ixx = I0x + 0.01 sin 2t, Iyy = I0y + 0.01 sin(4t + 1),
  Izz = I0z + 0.02 sin(3t - 2), where I0 is the model's nominal inertia (from MuJoCo);
* rotational damping g1, g2, g3 of tau_f (Table 1);
* translational damping d1, d2, d3 of F_f (Table 2; d1 = 0.7 + 0.2 cos 5t is written as a sine
  with phase pi/2).

The plants use these as the true values; controllers never see them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Sinusoids:
    """Three signals p(t) = mean + amplitude * sin(omega t + phase); each field shape (3,)."""

    mean: Vec3 = (0.0, 0.0, 0.0)
    amplitude: Vec3 = (0.0, 0.0, 0.0)
    omega: Vec3 = (0.0, 0.0, 0.0)
    phase: Vec3 = (0.0, 0.0, 0.0)

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """The three values at time t (s): shape (3,) for a scalar t, (N, 3) for t of (N,)."""
        t = np.asarray(t, dtype=float)[..., None]
        return np.asarray(self.mean) + np.asarray(self.amplitude) * np.sin(
            np.asarray(self.omega) * t + np.asarray(self.phase)
        )


@dataclass(frozen=True)
class Uncertainty:
    """True time-varying parameters of the paper's scenario; defaults are Tables 1 and 2.

    Attributes:
        inertia_variation: added to the model's nominal principal inertia, kg m^2.
        rot_damping: g1, g2, g3 of tau_f = -g |omega_b| omega_b, N m s^2.
        trans_damping: d1, d2, d3 of F_f = -d |xi_dot| xi_dot, N s^2 / m^2.
    """

    inertia_variation: Sinusoids = field(
        default_factory=lambda: Sinusoids(
            amplitude=(0.01, 0.01, 0.02), omega=(2.0, 4.0, 3.0), phase=(0.0, 1.0, -2.0)
        )
    )
    rot_damping: Sinusoids = field(
        default_factory=lambda: Sinusoids(
            mean=(0.5, 0.5, 0.6), amplitude=(0.1, 0.2, 0.0), omega=(5.0, 2.0, 0.0),
            phase=(2.0, -1.0, 0.0),
        )
    )
    trans_damping: Sinusoids = field(
        default_factory=lambda: Sinusoids(
            mean=(0.7, 0.7, 0.7), amplitude=(0.2, 0.3, 0.2), omega=(5.0, 5.0, 2.0),
            phase=(math.pi / 2, -3.0, -1.0),
        )
    )

    def inertia(self, t: float | np.ndarray, nominal: np.ndarray) -> np.ndarray:
        """True principal inertia at time t (scalar or (N,)) given the nominal one (3,):
        (3,) or (N, 3), kg m^2."""
        return nominal + self.inertia_variation(t)

    @classmethod
    def constant_inertia(cls) -> Uncertainty:
        """Tables 1 and 2 but with the inertia held at its nominal value."""
        return cls(inertia_variation=Sinusoids())

    @classmethod
    def none(cls) -> Uncertainty:
        """No damping and constant inertia (a rigid body in vacuum)."""
        return cls(inertia_variation=Sinusoids(), rot_damping=Sinusoids(),
                   trans_damping=Sinusoids())
