"""The adaptive finite-time neural controller (AFTNC) of Sect. 3.3 and 3.4.

Rotational subsystem: virtual control (19), integral (20), the NN decomposition (23)-(25), the
filters (27), the estimation-error-based scheme (28)-(29) and the control and adaptive law (30).
Translational subsystem: (42)-(48) likewise.

Filter starts (Open point 6): the filtered S11 derivative is formed as (S11 - S11f)/l1 with
S11f(0) = S11(z(0)), and the filtered e2 derivative as (e2 - e2f)/l2 with e2f(0) = e2(0), so
both equal the zero-started filters of S11_dot and e2_dot that the derivation assumes, instead
of a spurious 1/l-sized start. All other filters start at 0 as in the paper.

The controllers output body-frame quantities (tau_b, u) and take no MuJoCo objects: they drive
the paper plant and the MuJoCo plant unchanged.
"""

from __future__ import annotations

import numpy as np

from .. import _kernels, frames
from ..estimation import EstimationErrorScheme, Excitation, FirstOrderFilter
from ..state import VehicleParams
from ..trajectories import RefSample
from .base import _Subsystem, gravity_term, torque_from_generalised
from .common import SubsystemOutput, rotational_bank, translational_network
from .gains import RotationalGains, TranslationalGains

#: Regularisation of P^T L / |L| (Open point 5), in the units of |L|.
L_EPS = 1e-9


class RotationalAFTNC(_Subsystem):
    """AFTNC for the attitude, eqs. (19)-(30).

    Args:
        gains: Table 1 by default.
        dt: control period, s.
        seed: seeds the RBF centres.
        fast: low-rank P1 (True) or the dense oracle (False).
    """

    def __init__(
        self, gains: RotationalGains | None = None, dt: float = 1e-3, *, seed: int = 0,
        fast: bool = True,
    ) -> None:
        gains = gains if gains is not None else RotationalGains()
        self.bank = rotational_bank(gains.nodes, seed)
        self.fast = fast
        m, ell = gains.nodes, gains.ell
        # S1f = [(S11 - S11f)/l1; S12f; -S13f] = c_s * S + c_f * Sf, blockwise (25), (27).
        self._c_s = np.concatenate([np.full(m, 1.0 / ell), np.zeros(2 * m)])
        self._c_f = np.concatenate([np.full(m, -1.0 / ell), np.ones(m), -np.ones(m)])
        self._s11_mask = np.concatenate([np.ones(m), np.zeros(2 * m)])
        self._s1f = np.zeros(3 * m)
        super().__init__(gains, dt)

    def reset(self) -> None:
        super().reset()
        m = self.gains.nodes
        # W_hat_1 = [W_c1, W_c2, W_c3] (3 m1 x 3) lives in the scheme, rows [W11; W12; W13].
        self.scheme = EstimationErrorScheme(3 * m, self.gains.delta, self.dt, fast=self.fast)
        self._s13 = slice(2 * m, 3 * m)
        self._prev: tuple | None = None  # (S1, tau, tau_b) of the last step

    def update(self, eta: np.ndarray, eta_dot: np.ndarray, ref: RefSample) -> SubsystemOutput:
        """One control step from the measured eta, eta_dot (rad, rad/s) and eta_d; returns
        the body torque tau_b and the step's signals."""
        g, ell = self.gains, self.gains.ell
        z1, z2, alpha, alpha_dot = self._errors(eta, eta_dot, ref)
        s1 = self.bank(np.array(eta.tolist()[:2] + eta_dot.tolist() + z2 + alpha + alpha_dot))
        r1 = frames.r1(eta)
        if self._prev is None:
            # S11f starts at S11(z(0)) (Open point 6); S12f, S13f and tau^fl at 0.
            self._fs = FirstOrderFilter(ell, self.dt, s1 * self._s11_mask)
            self._ftau = FirstOrderFilter(ell, self.dt, np.zeros(3))
        else:
            s1_prev, tau_prev, tau_b_prev = self._prev
            self._fs.step(s1_prev, s1)
            # tau_b is held over the step; the generalised tau = R1^T tau_b moves with eta.
            self._ftau.step(tau_prev, r1.T @ tau_b_prev)
        _kernels.combine(self._c_s, s1, self._c_f, self._fs.x, self._s1f)
        self.scheme.update(self._s1f, self._ftau.x)
        # Adaptive law (30): dW_ci = Gamma (S1bar z2i - c P^T L_i / |L_i|), S1bar = [0; 0; S13];
        # the estimate W_hat^T S1bar of F13 uses the weights before the step.
        z2a = np.array(z2)
        f13_hat = self.scheme.estimate_then_adapt(
            s1[self._s13], z2a, self.dt * g.gamma, g.c, L_EPS, self._s13
        )
        ft = self._finite_time_terms(z2)
        tau = np.array([ft[i] - z1[i] - self._chi[i] for i in range(3)]) - f13_hat
        tau_b = torque_from_generalised(eta, tau)
        self._prev = (s1, tau, tau_b)
        self._r1_now = r1
        return SubsystemOutput(tau_b, tau, f13_hat, np.array(z1), z2a, np.array(alpha),
                               np.array(alpha_dot))

    def applied(self, torque_b: np.ndarray) -> None:
        """Tell the controller the body torque (3,) actually applied over the coming step
        (after allocation limits); the filtered torque tau^fl of (27) must see what the
        plant received. Without this call it is the demanded torque."""
        if self._prev is not None:
            s1, _, _ = self._prev
            self._prev = (s1, self._r1_now.T @ torque_b, np.asarray(torque_b, dtype=float))

    def excitation(self) -> Excitation:
        """The Remark 1 check on P1."""
        return self.scheme.excitation()


class TranslationalAFTNC(_Subsystem):
    """AFTNC for the position, eqs. (42)-(48).

    Args:
        params: nominal mass and gravity (H2 = m_v R_E2B, F_g of (48)).
        gains: Table 2 by default.
        dt: control period, s.
        seed: seeds the RBF centres.
        fast: low-rank P2 (True) or the dense oracle (False).
    """

    def __init__(
        self, params: VehicleParams, gains: TranslationalGains | None = None, dt: float = 1e-3,
        *, seed: int = 0, fast: bool = True,
    ) -> None:
        gains = gains if gains is not None else TranslationalGains()
        self.params = params
        self.net = translational_network(gains.nodes, seed)
        self.fast = fast
        self._g = gravity_term(params)
        super().__init__(gains, dt)

    def reset(self) -> None:
        super().reset()
        m = self.gains.nodes
        self.scheme = EstimationErrorScheme(m, self.gains.delta, self.dt, fast=self.fast)
        self._prev: tuple | None = None  # (S2, e2, f2 at the step start, u) of the last step

    def update(
        self, xi: np.ndarray, xi_dot: np.ndarray, eta: np.ndarray, ref: RefSample
    ) -> SubsystemOutput:
        """One control step from the measured xi, xi_dot (m, m/s), eta (rad) and xi_d;
        returns the body force u and the step's signals."""
        g, ell, mass = self.gains, self.gains.ell, self.params.mass
        e1, e2, alpha, alpha_dot = self._errors(xi, xi_dot, ref)
        e2a = np.array(e2)
        s2 = self.net(np.array([abs(v) * v for v in xi_dot.tolist()] + alpha_dot))
        r_e2b = frames.rot_e2b(eta)
        if self._prev is None:
            self._fs = FirstOrderFilter(ell, self.dt, np.zeros(g.nodes))
            self._fe = FirstOrderFilter(ell, self.dt, e2a)  # e2f(0) = e2(0), Open point 6
            self._ff = FirstOrderFilter(ell, self.dt, np.zeros(3))
        else:
            s2_prev, e2_prev, f2_start, u_prev = self._prev
            self._fs.step(s2_prev, s2)
            self._fe.step(e2_prev, e2a)
            # f2 = (R_E2B^T u + F_g)/m_v with u held: its end value uses the new attitude.
            self._ff.step(f2_start, r_e2b.T @ u_prev / mass + self._g)
        target = (e2a - self._fe.x) / ell - self._ff.x
        self.scheme.update(self._fs.x, target)
        f2_hat = self.scheme.estimate_then_adapt(s2, e2a, self.dt * g.gamma, g.c, L_EPS)
        ft = self._finite_time_terms(e2)
        v = np.array([ft[i] - e1[i] - self._chi[i] for i in range(3)]) - self._g - f2_hat
        u = mass * (r_e2b @ v)
        self._prev = (s2, e2a, v + self._g, u)
        self._r_now = r_e2b
        return SubsystemOutput(u, u, f2_hat, np.array(e1), e2a, np.array(alpha),
                               np.array(alpha_dot))

    def applied(self, force_b: np.ndarray) -> None:
        """Tell the controller the body force (3,) actually applied over the coming step
        (after allocation limits), so that the filtered f2 of (45)-(46) sees what the plant
        received. Without this call it is the demanded force."""
        if self._prev is not None:
            s2, e2a, _, _ = self._prev
            u = np.asarray(force_b, dtype=float)
            self._prev = (s2, e2a, self._r_now.T @ u / self.params.mass + self._g, u)

    def excitation(self) -> Excitation:
        """The Remark 1 check on P2."""
        return self.scheme.excitation()
