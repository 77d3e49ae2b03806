"""The paper's comparison controllers (ANC): eq. (49) for the attitude and eq. (50) for the
position, "without finite-time convergence and estimation error-based adaptive law".

They use the same gains (Tables 1 and 2) and the same RBF networks as AFTNC. Only the S13
block of W_hat_1 is ever non-zero under (49) (S1bar = [0; 0; S13] and the sigma-modification
-c W keeps the other blocks at their zero start), so only S13 is evaluated.
"""

from __future__ import annotations

import numpy as np

from .. import _kernels, frames
from ..state import VehicleParams
from ..trajectories import RefSample
from .base import _Subsystem, gravity_term, torque_from_generalised
from .common import SubsystemOutput, rotational_networks, translational_network
from .gains import RotationalGains, TranslationalGains


class RotationalANC(_Subsystem):
    """ANC for the attitude, eq. (49): alpha1 = eta_d_dot - K1 z1,
    tau = -K3 z2 - z1 - W_hat^T S1bar, dW_ci = Gamma (S1bar z2i - c W_ci)."""

    finite_time = False

    def __init__(
        self, gains: RotationalGains | None = None, dt: float = 1e-3, *, seed: int = 0
    ) -> None:
        gains = gains if gains is not None else RotationalGains()
        self.net13 = rotational_networks(gains.nodes, seed)[2]
        super().__init__(gains, dt)

    def reset(self) -> None:
        super().reset()
        self.w13 = np.zeros((self.gains.nodes, 3))

    def update(self, eta: np.ndarray, eta_dot: np.ndarray, ref: RefSample) -> SubsystemOutput:
        """One control step; see `RotationalAFTNC.update`."""
        g, k3 = self.gains, self._k["k3"]
        z1, z2, alpha, alpha_dot = self._errors(eta, eta_dot, ref)
        s13 = self.net13(np.array(eta.tolist()[:2] + eta_dot.tolist() + alpha + alpha_dot))
        z2a = np.array(z2)
        f13_hat = np.empty(3)
        _kernels.sigma_mod_step(self.w13, s13, z2a, self.dt * g.gamma, g.c, f13_hat)
        tau = np.array([-k3[i] * z2[i] - z1[i] for i in range(3)]) - f13_hat
        tau_b = torque_from_generalised(eta, tau)
        return SubsystemOutput(tau_b, tau, f13_hat, np.array(z1), z2a, np.array(alpha),
                               np.array(alpha_dot))


class TranslationalANC(_Subsystem):
    """ANC for the position, eq. (50): alpha2 = xi_d_dot - K̄1 e1,
    u = H2 (-K̄3 e2 - e1 - F_g/m_v - W_hat^T S2), dW_bi = Gamma (S2 e2i - c W_bi)."""

    finite_time = False

    def __init__(
        self, params: VehicleParams, gains: TranslationalGains | None = None, dt: float = 1e-3,
        *, seed: int = 0,
    ) -> None:
        gains = gains if gains is not None else TranslationalGains()
        self.params = params
        self.net = translational_network(gains.nodes, seed)
        self._g = gravity_term(params)
        super().__init__(gains, dt)

    def reset(self) -> None:
        super().reset()
        self.w = np.zeros((self.gains.nodes, 3))

    def update(
        self, xi: np.ndarray, xi_dot: np.ndarray, eta: np.ndarray, ref: RefSample
    ) -> SubsystemOutput:
        """One control step; see `TranslationalAFTNC.update`."""
        g, k3 = self.gains, self._k["k3"]
        e1, e2, alpha, alpha_dot = self._errors(xi, xi_dot, ref)
        s2 = self.net(np.array([abs(v) * v for v in xi_dot.tolist()] + alpha_dot))
        e2a = np.array(e2)
        f2_hat = np.empty(3)
        _kernels.sigma_mod_step(self.w, s2, e2a, self.dt * g.gamma, g.c, f2_hat)
        v = np.array([-k3[i] * e2[i] - e1[i] for i in range(3)]) - self._g - f2_hat
        u = self.params.mass * (frames.rot_e2b(eta) @ v)
        return SubsystemOutput(u, u, f2_hat, np.array(e1), e2a, np.array(alpha),
                               np.array(alpha_dot))
