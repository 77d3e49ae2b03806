"""Controllers: AFTNC (Sect. 3.3-3.4, `aftnc`) and the ANC baselines ((49), (50), `anc`),
combined into one 6-DOF controller that maps a `State` and a reference to a body `Wrench`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..state import State, VehicleParams, Wrench
from .gains import RotationalGains, TranslationalGains

if TYPE_CHECKING:
    from ..trajectories import Reference
    from .aftnc import RotationalAFTNC, TranslationalAFTNC
    from .anc import RotationalANC, TranslationalANC
    from .common import ControlOutput, SubsystemOutput

CONTROLLERS = ("aftnc", "anc")

#: Names imported on first use: their modules load numba's kernels and the RBF layouts, which
#: the names above (gains, CONTROLLERS) do not need.
_LAZY = {
    "RotationalAFTNC": "aftnc", "TranslationalAFTNC": "aftnc", "RotationalANC": "anc",
    "TranslationalANC": "anc", "ControlOutput": "common", "SubsystemOutput": "common",
}


def _import_controllers() -> None:
    """Bind the names of `_LAZY` in this module (importing the controller modules)."""
    if "ControlOutput" in globals():
        return
    from . import aftnc, anc, common

    modules = {"aftnc": aftnc, "anc": anc, "common": common}
    globals().update({name: getattr(modules[m], name) for name, m in _LAZY.items()})


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        _import_controllers()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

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
        _import_controllers()  # ControlOutput, used by update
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
        A `SixDofController`: ``update(state, reference)`` gives a `ControlOutput` whose
        wrench is the body force u (3,), N, and body torque tau_b (3,), N m.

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
    _import_controllers()
    if name == "aftnc":
        rot = RotationalAFTNC(rotational_gains, dt, seed=seed, fast=fast)
        tra = TranslationalAFTNC(params, translational_gains, dt, seed=seed, fast=fast)
    else:
        rot = RotationalANC(rotational_gains, dt, seed=seed)
        tra = TranslationalANC(params, translational_gains, dt, seed=seed)
    return SixDofController(name, rot, tra)
