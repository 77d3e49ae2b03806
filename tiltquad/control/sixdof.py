"""The 6-DOF controllers of the paper: the rotational and translational subsystems run together
(Sect. 4), coupled through R_E2B(eta) in the force, mapping the measured `State` and the
reference sample to the body wrench (u, tau_b). `make_controller` builds AFTNC (Sect. 3.3-3.4)
or the ANC baselines ((49), (50)).

Each follows the `tiltquad.control.Controller` protocol with its optional parts
(`tiltquad.control.AcceptsApplied`, `tiltquad.control.LogsSignals`) and, with compiled
subsystems, `tiltquad.control.CompiledController`: its ``kernel`` is what the flight loop
steps; its Python ``update`` runs the same compiled subsystem steps.
"""

from __future__ import annotations

import numpy as np

from ..references import Reference, ReferenceSample
from ..state import State, VehicleParams, Wrench
from . import _fused
from .aftnc import RotationalAFTNC, TranslationalAFTNC
from .anc import RotationalANC, TranslationalANC
from .common import ControlOutput
from .gains import RotationalGains, TranslationalGains

CONTROLLERS = ("aftnc", "anc")


class SixDofController:
    """A rotational and a translational subsystem controller run together (Sect. 4); outputs
    the body wrench (u, tau_b).

    Attributes:
        name: 'aftnc' or 'anc'.
        rotational, translational: the subsystem controllers.
        dt: control period, s.
        signal_widths: the signals logged each step (alpha1, alpha1_dot, alpha2_dot, f13_hat,
            f2_hat, w_c_norm, w_b_norm, l1_norm, l2_norm) and their widths.
        kernel: the `tiltquad.control._fused.SixDofKernel` the flight loop steps (only with
            compiled subsystems: absent with AFTNC's dense oracle, which flies as a Python
            controller).
    """

    signal_widths = dict(_fused.SIGNALS)

    def __init__(self, name: str, rotational, translational) -> None:
        self.name = name
        self.rotational = rotational
        self.translational = translational
        self.dt = rotational.dt
        self._last: ControlOutput | None = None

    def __getattr__(self, name: str):
        if name == "kernel":  # compiled subsystems only (CompiledController)
            rot, tra = self.rotational.kernel, self.translational.kernel
            if (rot is not None and tra is not None
                    and getattr(self.rotational, "compiled", True)
                    and getattr(self.translational, "compiled", True)):
                return _fused.SixDofKernel(rot, tra)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def reset(self) -> None:
        """Forget all internal state."""
        self.rotational.reset()
        self.translational.reset()
        self._last = None

    def update(self, state: State, reference: ReferenceSample | Reference) -> ControlOutput:
        """One control step at time state.t (s) from the reference sample of that time (or a
        `tiltquad.references.Reference`, then sampled at state.t)."""
        if not isinstance(reference, ReferenceSample):
            reference = reference(state.t)
        rot = self.rotational.update(state.eta, state.eta_dot, reference.attitude)
        tra = self.translational.update(state.xi, state.xi_dot, state.eta, reference.position)
        self._last = ControlOutput(Wrench(tra.command, rot.command), rot, tra)
        return self._last

    def last_output(self) -> ControlOutput:
        """The last step's output again, as `update` returned it (fresh arrays)."""
        rot, tra = self.rotational._output(), self.translational._output()
        return ControlOutput(Wrench(tra.command, rot.command), rot, tra)

    def signals(self) -> dict[str, np.ndarray]:
        """The signals of the last step (`signal_widths`), as the flight loop logs them."""
        ro, to = self.rotational.last_outputs, self.translational.last_outputs
        return {
            "alpha1": ro[_fused.OUT_ALPHA:_fused.OUT_ALPHA + 3].copy(),
            "alpha1_dot": ro[_fused.OUT_ALPHA_DOT:_fused.OUT_ALPHA_DOT + 3].copy(),
            "alpha2_dot": to[_fused.OUT_ALPHA_DOT:_fused.OUT_ALPHA_DOT + 3].copy(),
            "f13_hat": ro[_fused.OUT_EST:_fused.OUT_EST + 3].copy(),
            "f2_hat": to[_fused.OUT_EST:_fused.OUT_EST + 3].copy(),
            "w_c_norm": np.array([ro[_fused.OUT_WNORM]]),
            "w_b_norm": np.array([to[_fused.OUT_WNORM]]),
            "l1_norm": np.array([ro[_fused.OUT_LNORM]]),
            "l2_norm": np.array([to[_fused.OUT_LNORM]]),
        }

    def applied(self, wrench: Wrench, *, anti_windup: bool = True) -> None:
        """Tell the controller the body wrench actually applied over the coming step, when
        allocation limits cut the demand: AFTNC's filters then see the applied input, and
        with ``anti_windup`` the integral terms chi1, chi2 hold this step (conditional
        integration) and AFTNC's roll and pitch finite-time terms are cut to the fraction
        delivered (`tiltquad.control.aftnc.AntiWindup`). Call it after `update`, only when
        the demand was not delivered."""
        if isinstance(self.rotational, RotationalAFTNC):
            self.rotational.applied(wrench.torque, anti_windup=anti_windup)
        if isinstance(self.translational, TranslationalAFTNC):
            self.translational.applied(wrench.force)
        for sub in (self.rotational, self.translational):
            if anti_windup:
                sub.hold_integral()


class EstimatingController(SixDofController):
    """A `SixDofController` whose subsystems run the estimation-error-based scheme (AFTNC):
    it also reports the online excitation check of Remark 1
    (`tiltquad.control.ReportsExcitation`)."""

    def excitation(self):
        """(P1's, P2's) `tiltquad.estimation.Excitation`."""
        return self.rotational.excitation(), self.translational.excitation()


def make_controller(
    name: str,
    params: VehicleParams,
    *,
    dt: float = 1e-3,
    seed: int = 0,
    rotational_gains: RotationalGains | None = None,
    translational_gains: TranslationalGains | None = None,
    fast: bool = True,
) -> SixDofController:
    """Build the 6-DOF 'aftnc' or 'anc' controller (Sect. 4).

    Args:
        name: ``"aftnc"`` (Sect. 3.3-3.4) or ``"anc"`` (the baselines (49), (50)).
        params: nominal vehicle parameters (mass m_v, kg; gravity, shape (3,), m/s^2; the
            translational subsystem uses them), e.g. ``plant.params``.
        dt: control period, s, > 0.
        seed: integer >= 0 (Python or numpy) seeding the RBF centres of both subsystems.
        rotational_gains, translational_gains: Table 1 / Table 2 when None.
        fast: AFTNC only: the low-rank P scheme (True) or the dense oracle (False).

    Returns:
        A `SixDofController`: ``update(state, reference_sample)`` gives a `ControlOutput`
        whose wrench is the body force u (3,), N, and body torque tau_b (3,), N m.

    Raises:
        ValueError: ``name`` is not one of `CONTROLLERS`, ``seed`` is negative, or ``dt`` is
            not positive.
        TypeError: ``params`` is not a `VehicleParams`, or ``seed`` is not an integer (bool
            excluded).
    """
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    if not isinstance(params, VehicleParams):
        raise TypeError(f"params must be a VehicleParams (e.g. plant.params), got {params!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer >= 0, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if name == "aftnc":
        rot = RotationalAFTNC(rotational_gains, dt, seed=seed, fast=fast)
        tra = TranslationalAFTNC(params, translational_gains, dt, seed=seed, fast=fast)
        return EstimatingController(name, rot, tra)
    rot = RotationalANC(rotational_gains, dt, seed=seed)
    tra = TranslationalANC(params, translational_gains, dt, seed=seed)
    return SixDofController(name, rot, tra)
