"""Shared skeleton of the rotational and translational subsystem controllers: tracking errors,
virtual control, integral term chi, and the input conversions at the body frame."""

from __future__ import annotations

import numpy as np

from .. import frames
from ..state import VehicleParams
from ..trajectories import RefSample
from .common import sig, virtual_control
from .gains import RotationalGains, TranslationalGains


class _Subsystem:
    """Backstepping errors of one subsystem: e1 = x - x_d, alpha (19)/(42), e2 = x_dot - alpha
    and chi = int e2 dt (trapezoidal rule), for the AFTNC (finite_time) or ANC form."""

    finite_time: bool = True

    def __init__(self, gains: RotationalGains | TranslationalGains, dt: float) -> None:
        if not dt > 0:
            raise ValueError(f"control period dt must be positive, got {dt}")
        self.gains = gains
        self.dt = float(dt)
        self.power = 2.0 * gains.beta - 1.0
        self._k = {key: gains.vec(key) for key in ("k1", "k2", "k3", "k4", "k5", "k6")}
        self.reset()

    def reset(self) -> None:
        """Forget all internal state (errors, integrals, filters, weights)."""
        self.chi = np.zeros(3)
        self._e2_prev: np.ndarray | None = None

    def _errors(
        self, x: np.ndarray, x_dot: np.ndarray, ref: RefSample
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        k = self._k
        e1 = x - ref.pos
        alpha, alpha_dot = virtual_control(
            e1, x_dot - ref.vel, ref.vel, ref.acc, k["k1"],
            k["k2"] if self.finite_time else None, self.power,
        )
        e2 = x_dot - alpha
        if self._e2_prev is not None:
            self.chi = self.chi + 0.5 * self.dt * (self._e2_prev + e2)
        self._e2_prev = e2
        return e1, e2, alpha, alpha_dot

    def _finite_time_terms(self, e2: np.ndarray) -> np.ndarray:
        """-K3 e2 - K5 e2 (chi.chi) - K4 sig(e2) - K6 e2 (chi.sig(chi)) of (30) / (48)."""
        k, chi = self._k, self.chi
        return (
            -k["k3"] * e2
            - k["k5"] * e2 * (chi @ chi)
            - k["k4"] * sig(e2, self.power)
            - k["k6"] * e2 * (chi @ sig(chi, self.power))
        )


def torque_from_generalised(eta: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Body torque tau_b (3,) with R1(eta)^T tau_b = tau (Open point 3), i.e.
    tau_b = R1^-T tau; singular at |theta| = pi/2."""
    return frames.r1_inv(eta).T @ tau


def gravity_term(params: VehicleParams) -> np.ndarray:
    """F_g / m_v of (48), world frame, (3,), m/s^2."""
    return params.weight / params.mass
