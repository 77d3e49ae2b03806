"""Shared skeleton of the rotational and translational subsystem controllers: tracking errors,
the virtual control (19) / (42) and its exact derivative (Open point 4), the integral term chi
(20) / (42), and the finite-time feedback terms of (30) / (48).

These are 3-vectors computed 1000 times a simulated second, so they are written as scalar
Python arithmetic (about four times faster than numpy on arrays of three) and converted to
arrays once per step.
"""

from __future__ import annotations

import math

import numpy as np

from .. import frames
from ..state import VehicleParams
from ..trajectories import RefSample
from .common import SIG_FLOOR
from .gains import RotationalGains, TranslationalGains


def _sig(x: float, k: float) -> float:
    return math.copysign(abs(x) ** k, x) if x != 0.0 else 0.0


class _Subsystem:
    """Backstepping errors of one subsystem: e1 = x - x_d, alpha (19)/(42), e2 = x_dot - alpha
    and chi = int e2 dt (trapezoidal rule), for the AFTNC (finite_time) or ANC form."""

    finite_time: bool = True

    def __init__(self, gains: RotationalGains | TranslationalGains, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"control period dt must be positive, got {dt}")
        self.gains = gains
        self.dt = float(dt)
        self.power = 2.0 * gains.beta - 1.0
        self._k = {key: tuple(float(v) for v in getattr(gains, key))
                   for key in ("k1", "k2", "k3", "k4", "k5", "k6")}
        self.reset()

    def reset(self) -> None:
        """Forget all internal state (errors, integrals, filters, weights)."""
        self._chi = [0.0, 0.0, 0.0]
        self._chi_before = self._chi
        self._e2_prev: list[float] | None = None

    def hold_integral(self) -> None:
        """Undo this step's increment of chi (conditional integration, an anti-windup used
        only while the actuators cannot deliver the demand; the paper has no limits)."""
        self._chi = self._chi_before

    @property
    def chi(self) -> np.ndarray:
        """The integral term chi = int_0^t e2 ds, (3,)."""
        return np.array(self._chi)

    def _errors(
        self, x: np.ndarray, x_dot: np.ndarray, ref: RefSample
    ) -> tuple[list[float], list[float], list[float], list[float]]:
        """e1, e2, alpha, alpha_dot as lists; advances chi. With finite_time, alpha = ref_vel
        - K1 e1 - K2 sig^p(e1) and alpha_dot = ref_acc - K1 e1_dot - K2 p |e1|^(p-1) e1_dot
        with |e1| floored at SIG_FLOOR; else the ANC form alpha = ref_vel - K1 e1."""
        k1, k2, p = self._k["k1"], self._k["k2"], self.power
        xs, xds = x.tolist(), x_dot.tolist()
        rp, rv, ra = ref.pos.tolist(), ref.vel.tolist(), ref.acc.tolist()
        e1, e2, alpha, alpha_dot = [], [], [], []
        for i in range(3):
            e = xs[i] - rp[i]
            ed = xds[i] - rv[i]
            a = rv[i] - k1[i] * e
            ad = ra[i] - k1[i] * ed
            if self.finite_time:
                a -= k2[i] * _sig(e, p)
                ad -= k2[i] * p * max(abs(e), SIG_FLOOR) ** (p - 1.0) * ed
            e1.append(e)
            alpha.append(a)
            alpha_dot.append(ad)
            e2.append(xds[i] - a)
        self._chi_before = self._chi
        if self._e2_prev is not None:
            h = 0.5 * self.dt
            self._chi = [c + h * (q + r) for c, q, r in zip(self._chi, self._e2_prev, e2)]
        self._e2_prev = e2
        return e1, e2, alpha, alpha_dot

    def _finite_time_terms(self, e2: list[float]) -> list[float]:
        """-K3 e2 - K5 e2 (chi.chi) - K4 sig^p(e2) - K6 e2 (chi.sig^p(chi)) of (30) / (48)."""
        k, chi, p = self._k, self._chi, self.power
        cc = sum(c * c for c in chi)
        cs = sum(c * _sig(c, p) for c in chi)
        return [
            -k["k3"][i] * e2[i] - k["k5"][i] * e2[i] * cc - k["k4"][i] * _sig(e2[i], p)
            - k["k6"][i] * e2[i] * cs
            for i in range(3)
        ]


def torque_from_generalised(eta: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Body torque tau_b (3,) with R1(eta)^T tau_b = tau (Open point 3), i.e.
    tau_b = R1^-T tau; singular at |theta| = pi/2."""
    return frames.r1_inv(eta).T @ tau


def gravity_term(params: VehicleParams) -> np.ndarray:
    """F_g / m_v of (48), world frame, (3,), m/s^2."""
    return params.weight / params.mass
