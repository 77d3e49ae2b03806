"""The adaptive finite-time neural controller (AFTNC) of Sect. 3.3 and 3.4.

Rotational subsystem: virtual control (19), integral (20), the NN decomposition (23)-(25), the
filters (27), the estimation-error-based scheme (28)-(29) and the control and adaptive law (30).
Translational subsystem: (42)-(48) likewise. The arithmetic of a step is compiled
(`tiltquad.control._fused`); these classes hold its state.

Filter starts (Open point 6 of docs/paper.md): the filtered S11 derivative is formed as
(S11 - S11f)/l1 with S11f(0) = S11(z(0)), and the filtered e2 derivative as (e2 - e2f)/l2 with
e2f(0) = e2(0), so both equal the zero-started filters of S11_dot and e2_dot that the
derivation assumes, instead of a spurious 1/l-sized start. All other filters start at 0 as in
the paper.

The controllers output body-frame quantities (tau_b, u) and take no MuJoCo objects: they drive
the paper plant and the MuJoCo plant unchanged.

Beyond the paper (which has no actuator limits): when the allocator cuts the torque demand,
the roll and pitch finite-time terms of (30) are scaled down to the fraction delivered and
released over `AntiWindup.release_time` once the demand is delivered again
(`tiltquad.control._fused.cut_roll_pitch`; docs/control.md, "Beyond the paper").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._native import BoundKernel
from ..estimation import EstimationErrorScheme, Excitation, FirstOrderFilter, LowRankScheme
from ..references import RefSample
from ..state import VehicleParams
from . import _fused
from .base import _Subsystem, as_input, gravity_term
from .common import SubsystemOutput, rotational_bank, translational_network
from .gains import RotationalGains, TranslationalGains

#: Regularisation of P^T L / |L| (Open point 5), in the units of |L|.
L_EPS = 1e-9


@dataclass(frozen=True)
class AntiWindup:
    """The rotational AFTNC's anti-windup under actuator limits (not in the paper; it acts
    only after the allocator cut a torque demand): the roll and pitch finite-time terms of
    (30) are scaled by 1 - c, c = max(c, 1 - the fraction of the roll/pitch demand
    delivered), held while the demand is cut and decaying as exp(-t / release_time) once it
    is delivered.

    Attributes:
        release_time: s, > 0. Default 0.5 s, the reference governor's blend time
            (`tiltquad.resilience.GovernorSettings.blend_time`): the time the attitude
            reference takes to move into what the rotors can give, so the full finite-time
            terms return when the reference they track is attainable again, not sooner.
    """

    release_time: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.release_time) and self.release_time > 0):
            raise ValueError(f"AntiWindup.release_time must be positive and finite, got "
                             f"{self.release_time!r}")


def _dense_norms(scheme, out: np.ndarray) -> None:
    """|W_hat| and |L| of the step into out (the compiled steps compute them themselves)."""
    out[_fused.OUT_WNORM] = scheme.weight_norm()
    out[_fused.OUT_LNORM] = float(np.sqrt(scheme.leak_norms @ scheme.leak_norms))


def _filters(f: FirstOrderFilter) -> _fused.Filters:
    return _fused.Filters(*f.coefficients)


class RotationalAFTNC(_Subsystem):
    """AFTNC for the attitude, eqs. (19)-(30).

    Args:
        gains: Table 1 by default.
        dt: control period, s.
        seed: seeds the RBF centres.
        fast: low-rank P1 (True) or the dense oracle (False).
        anti_windup: `AntiWindup` (default: its defaults).

    Attributes:
        kernel: the compiled step's state (`tiltquad.control._fused.AftncRot`) with the
            low-rank scheme; None with the dense oracle (a Python step, for checks).
        compiled: with the low-rank scheme, run the whole step as one compiled call (True,
            the default); False calls the scheme's own methods between the compiled parts
            (the same arithmetic; lets a test observe or replace the scheme's calls; a flight
            then runs the controller as a Python controller).
    """

    compiled = True

    def __init__(
        self, gains: RotationalGains | None = None, dt: float = 1e-3, *, seed: int = 0,
        fast: bool = True, anti_windup: AntiWindup | None = None,
    ) -> None:
        gains = gains if gains is not None else RotationalGains()
        self.anti_windup = anti_windup if anti_windup is not None else AntiWindup()
        self.bank = rotational_bank(gains.nodes, seed)
        self.fast = fast
        m, ell = gains.nodes, gains.ell
        # S1f = [(S11 - S11f)/l1; S12f; -S13f] = c_s * S + c_f * Sf, blockwise (25), (27).
        self._c_s = np.concatenate([np.full(m, 1.0 / ell), np.zeros(2 * m)])
        self._c_f = np.concatenate([np.full(m, -1.0 / ell), np.ones(m), -np.ones(m)])
        self._s11_mask = np.concatenate([np.ones(m), np.zeros(2 * m)])
        self._s1f = np.zeros(3 * m)
        self._s1 = np.zeros(3 * m)
        self._s1_prev = np.zeros(3 * m)
        self._s13 = slice(2 * m, 3 * m)
        self._step = BoundKernel(_fused.aftnc_rot_step)
        self._pre = BoundKernel(_fused.aftnc_rot_pre)
        self._post = BoundKernel(_fused.aftnc_rot_post)
        self._applied = BoundKernel(_fused.rot_applied)
        self._release = BoundKernel(_fused.release_cut)
        self._cut_rp = BoundKernel(_fused.cut_roll_pitch)
        self._cut = _fused.RollPitchCut(float(np.exp(-dt / self.anti_windup.release_time)))
        super().__init__(gains, dt)

    def reset(self) -> None:
        super().reset()
        g = self.gains
        m = g.nodes
        # W_hat_1 = [W_c1, W_c2, W_c3] (3 m1 x 3) lives in the scheme, rows [W11; W12; W13].
        self.scheme = EstimationErrorScheme(3 * m, g.delta, self.dt, fast=self.fast)
        self._fs = FirstOrderFilter(g.ell, self.dt, np.zeros(3 * m))
        self._ftau = FirstOrderFilter(g.ell, self.dt, np.zeros(3))
        self.pre_kernel = _fused.AftncRotPre(
            self.core, self.bank.kernel, self._s1, self._s1_prev, self._fs.x, self._ftau.x,
            _filters(self._fs), self._c_s, self._c_f, self._s11_mask, self._s1f,
            np.zeros(_fused.TMP_SIZE), np.zeros((3, 3)))
        self.kernel = None
        if isinstance(self.scheme, LowRankScheme):
            self.kernel = _fused.AftncRot(
                self.pre_kernel, self.scheme.kernel_state,
                _fused.Adaptive(self.dt * g.gamma, g.c, L_EPS, self._s13.start), self._cut)

    def update(self, eta: np.ndarray, eta_dot: np.ndarray, ref: RefSample) -> SubsystemOutput:
        """One control step from the measured eta, eta_dot (rad, rad/s) and eta_d; returns
        the body torque tau_b and the step's signals."""
        eta, eta_dot = as_input(eta), as_input(eta_dot)
        rp, rv, ra = as_input(ref.pos), as_input(ref.vel), as_input(ref.acc)
        if self.kernel is not None and self.compiled:
            self._step(self.kernel, eta, eta_dot, rp, rv, ra)
            return self._output()
        # The dense oracle: the same steps around the numpy scheme.
        g, out = self.gains, self._out
        self._release(self.core, self._cut)
        self._pre(self.pre_kernel, eta, eta_dot, rp, rv, ra)
        self.scheme.update(self._s1f, self._ftau.x)
        # Adaptive law (30): dW_ci = Gamma (S1bar z2i - c P^T L_i / |L_i|), S1bar = [0; 0; S13];
        # the estimate W_hat^T S1bar of F13 uses the weights before the step.
        out[_fused.OUT_EST:_fused.OUT_EST + 3] = self.scheme.estimate_then_adapt(
            self._s1[self._s13], out[_fused.OUT_ERR2:_fused.OUT_ERR2 + 3].copy(),
            self.dt * g.gamma, g.c, L_EPS, self._s13)
        _dense_norms(self.scheme, out)
        self._post(self.pre_kernel, eta)
        return self._output()

    def applied(self, torque_b: np.ndarray, *, anti_windup: bool = True) -> None:
        """Tell the controller the body torque (3,) actually applied over the coming step
        (after allocation limits); the filtered torque tau^fl of (27) must see what the
        plant received. Without this call it is the demanded torque. With ``anti_windup``
        it also cuts the roll and pitch finite-time terms to the fraction delivered
        (`AntiWindup`)."""
        torque_b = as_input(torque_b)
        if anti_windup:
            self._cut_rp(self.core, torque_b)
        self._applied(self.core, torque_b)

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

    Attributes:
        kernel: as `RotationalAFTNC.kernel` (`tiltquad.control._fused.AftncTra`).
        compiled: as `RotationalAFTNC.compiled`.
    """

    compiled = True

    def __init__(
        self, params: VehicleParams, gains: TranslationalGains | None = None, dt: float = 1e-3,
        *, seed: int = 0, fast: bool = True,
    ) -> None:
        gains = gains if gains is not None else TranslationalGains()
        self.params = params
        self.net = translational_network(gains.nodes, seed)
        self.fast = fast
        self._g = gravity_term(params)
        self._s2 = np.zeros(gains.nodes)
        self._s2_prev = np.zeros(gains.nodes)
        self._target = np.zeros(3)
        self._step = BoundKernel(_fused.aftnc_tra_step)
        self._pre = BoundKernel(_fused.aftnc_tra_pre)
        self._post = BoundKernel(_fused.aftnc_tra_post)
        self._applied = BoundKernel(_fused.tra_applied)
        super().__init__(gains, dt)

    def reset(self) -> None:
        super().reset()
        g = self.gains
        self.scheme = EstimationErrorScheme(g.nodes, g.delta, self.dt, fast=self.fast)
        self._fs = FirstOrderFilter(g.ell, self.dt, np.zeros(g.nodes))
        self._fe = FirstOrderFilter(g.ell, self.dt, np.zeros(3))
        self._ff = FirstOrderFilter(g.ell, self.dt, np.zeros(3))
        self.pre_kernel = _fused.AftncTraPre(
            self.core, self.net.kernel, self._s2, self._s2_prev, self._fs.x, self._fe.x,
            self._ff.x, _filters(self._fs), float(self.params.mass), self._g, g.ell,
            self._target, np.zeros(_fused.TMP_SIZE), np.zeros((3, 3)))
        self.kernel = None
        if isinstance(self.scheme, LowRankScheme):
            self.kernel = _fused.AftncTra(self.pre_kernel, self.scheme.kernel_state,
                                          _fused.Adaptive(self.dt * g.gamma, g.c, L_EPS, 0))

    def update(
        self, xi: np.ndarray, xi_dot: np.ndarray, eta: np.ndarray, ref: RefSample
    ) -> SubsystemOutput:
        """One control step from the measured xi, xi_dot (m, m/s), eta (rad) and xi_d;
        returns the body force u and the step's signals."""
        xi, xi_dot, eta = as_input(xi), as_input(xi_dot), as_input(eta)
        rp, rv, ra = as_input(ref.pos), as_input(ref.vel), as_input(ref.acc)
        if self.kernel is not None and self.compiled:
            self._step(self.kernel, xi, xi_dot, eta, rp, rv, ra)
            return self._output()
        g, out = self.gains, self._out
        self._pre(self.pre_kernel, xi, xi_dot, eta, rp, rv, ra)
        self.scheme.update(self._fs.x, self._target)
        out[_fused.OUT_EST:_fused.OUT_EST + 3] = self.scheme.estimate_then_adapt(
            self._s2, out[_fused.OUT_ERR2:_fused.OUT_ERR2 + 3].copy(), self.dt * g.gamma, g.c,
            L_EPS)
        _dense_norms(self.scheme, out)
        self._post(self.pre_kernel)
        return self._output()

    def applied(self, force_b: np.ndarray) -> None:
        """Tell the controller the body force (3,) actually applied over the coming step
        (after allocation limits), so that the filtered f2 of (45)-(46) sees what the plant
        received. Without this call it is the demanded force."""
        self._applied(self.pre_kernel, as_input(force_b))

    def excitation(self) -> Excitation:
        """The Remark 1 check on P2."""
        return self.scheme.excitation()
