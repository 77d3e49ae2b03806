"""Controllers: AFTNC (Sect. 3.3-3.4, `aftnc`) and the ANC baselines ((49), (50), `anc`),
combined into one 6-DOF controller that maps a `State` and a reference to a body `Wrench`."""

from __future__ import annotations

from typing import Protocol

from ..state import State, VehicleParams, Wrench
from ..trajectories import Reference
from .aftnc import RotationalAFTNC, TranslationalAFTNC
from .anc import RotationalANC, TranslationalANC
from .common import ControlOutput, SubsystemOutput
from .gains import RotationalGains, TranslationalGains

CONTROLLERS = ("aftnc", "anc")

__all__ = [
    "CONTROLLERS", "ControlOutput", "Controller", "RotationalAFTNC", "RotationalANC",
    "RotationalGains", "SixDofController", "SubsystemOutput", "TranslationalAFTNC",
    "TranslationalANC", "TranslationalGains", "make_controller",
]


class Controller(Protocol):
    """A 6-DOF controller: ``update(state, reference)`` -> `ControlOutput` once per step."""

    dt: float

    def reset(self) -> None: ...

    def update(self, state: State, reference: Reference) -> ControlOutput: ...


class SixDofController:
    """The rotational and translational subsystems run together (Sect. 4), coupled through
    R_E2B(eta) in the force; outputs the body wrench (u, tau_b).

    Attributes:
        name: 'aftnc' or 'anc'.
        rotational, translational: the subsystem controllers.
        dt: control period, s.
    """

    def __init__(self, name: str, rotational, translational) -> None:
        self.name = name
        self.rotational = rotational
        self.translational = translational
        self.dt = rotational.dt

    def reset(self) -> None:
        """Forget all internal state."""
        self.rotational.reset()
        self.translational.reset()

    def update(self, state: State, reference: Reference) -> ControlOutput:
        """One control step at time state.t (s)."""
        rot = self.rotational.update(state.eta, state.eta_dot, reference.attitude(state.t))
        tra = self.translational.update(
            state.xi, state.xi_dot, state.eta, reference.position(state.t)
        )
        return ControlOutput(Wrench(tra.command, rot.command), rot, tra)

    def last_output(self) -> ControlOutput:
        """The last step's output again, as `update` returned it (fresh arrays)."""
        rot, tra = self.rotational._output(), self.translational._output()
        return ControlOutput(Wrench(tra.command, rot.command), rot, tra)

    def applied(self, wrench: Wrench, *, anti_windup: bool = True) -> None:
        """Tell the controller the body wrench actually applied over the coming step, when
        allocation limits cut the demand: AFTNC's filters then see the applied input, and
        with ``anti_windup`` the integral terms chi1, chi2 hold this step (conditional
        integration). Call it after `update`, only when the demand was not delivered."""
        for sub, value in ((self.rotational, wrench.torque), (self.translational, wrench.force)):
            if hasattr(sub, "applied"):
                sub.applied(value)
            if anti_windup:
                sub.hold_integral()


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
    """Build the 6-DOF 'aftnc' or 'anc' controller with Table 1/2 gains unless given."""
    if name == "aftnc":
        rot = RotationalAFTNC(rotational_gains, dt, seed=seed, fast=fast)
        tra = TranslationalAFTNC(params, translational_gains, dt, seed=seed, fast=fast)
    elif name == "anc":
        rot = RotationalANC(rotational_gains, dt, seed=seed)
        tra = TranslationalANC(params, translational_gains, dt, seed=seed)
    else:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    return SixDofController(name, rot, tra)
