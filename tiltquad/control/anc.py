"""The paper's comparison controllers (ANC): eq. (49) for the attitude and eq. (50) for the
position, "without finite-time convergence and estimation error-based adaptive law".

They use the same gains (Tables 1 and 2) and the same RBF networks as AFTNC. Only the S13
block of W_hat_1 is ever non-zero under (49) (S1bar = [0; 0; S13] and the sigma-modification
-c W keeps the other blocks at their zero start), so only S13 is evaluated. The arithmetic of
a step is compiled (`tiltquad.control._fused`).
"""

from __future__ import annotations

import numpy as np

from .._native import BoundKernel
from ..rbf import RBFBank
from ..references import RefSample
from ..state import VehicleParams
from . import _fused
from .base import _Subsystem, as_input, gravity_term
from .common import (
    ROTATIONAL_INPUTS,
    SubsystemOutput,
    rotational_networks,
    translational_network,
)
from .gains import RotationalGains, TranslationalGains


class RotationalANC(_Subsystem):
    """ANC for the attitude, eq. (49): alpha1 = eta_d_dot - K1 z1,
    tau = -K3 z2 - z1 - W_hat^T S1bar, dW_ci = Gamma (S1bar z2i - c W_ci)."""

    def __init__(
        self, gains: RotationalGains | None = None, dt: float = 1e-3, *, seed: int = 0
    ) -> None:
        gains = gains if gains is not None else RotationalGains()
        self.net13 = rotational_networks(gains.nodes, seed)[2]
        # S13 evaluated on the rotational input vector (the one AFTNC's bank reads).
        self._bank13 = RBFBank([self.net13], [ROTATIONAL_INPUTS[2]])
        self.w13 = np.zeros((gains.nodes, 3))
        self._s13 = np.zeros(gains.nodes)
        self._step = BoundKernel(_fused.anc_rot_step)
        super().__init__(gains, dt)
        #: The compiled step's state (`tiltquad.control._fused.AncRot`).
        self.kernel = _fused.AncRot(self.core, self._bank13.kernel, self._s13, self.w13,
                                    self.dt * gains.gamma, gains.c)

    def reset(self) -> None:
        super().reset()
        self.w13[:] = 0.0

    def update(self, eta: np.ndarray, eta_dot: np.ndarray, ref: RefSample) -> SubsystemOutput:
        """One control step; see `RotationalAFTNC.update`."""
        self._step(self.kernel, as_input(eta), as_input(eta_dot), as_input(ref.pos),
                   as_input(ref.vel), as_input(ref.acc))
        return self._output()


class TranslationalANC(_Subsystem):
    """ANC for the position, eq. (50): alpha2 = xi_d_dot - K̄1 e1,
    u = H2 (-K̄3 e2 - e1 - F_g/m_v - W_hat^T S2), dW_bi = Gamma (S2 e2i - c W_bi)."""

    def __init__(
        self, params: VehicleParams, gains: TranslationalGains | None = None, dt: float = 1e-3,
        *, seed: int = 0,
    ) -> None:
        gains = gains if gains is not None else TranslationalGains()
        self.params = params
        self.net = translational_network(gains.nodes, seed)
        self._g = gravity_term(params)
        self.w = np.zeros((gains.nodes, 3))
        self._s2 = np.zeros(gains.nodes)
        self._step = BoundKernel(_fused.anc_tra_step)
        super().__init__(gains, dt)
        #: The compiled step's state (`tiltquad.control._fused.AncTra`).
        self.kernel = _fused.AncTra(self.core, self.net.kernel, self._s2, self.w,
                                    self.dt * gains.gamma, gains.c, float(params.mass), self._g)

    def reset(self) -> None:
        super().reset()
        self.w[:] = 0.0

    def update(
        self, xi: np.ndarray, xi_dot: np.ndarray, eta: np.ndarray, ref: RefSample
    ) -> SubsystemOutput:
        """One control step; see `TranslationalAFTNC.update`."""
        self._step(self.kernel, as_input(xi), as_input(xi_dot), as_input(eta),
                   as_input(ref.pos), as_input(ref.vel), as_input(ref.acc))
        return self._output()
