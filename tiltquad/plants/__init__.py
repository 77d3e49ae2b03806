"""The plants a flight runs on, behind one protocol: `PaperPlant` (the paper's own model,
eq. (3), `tiltquad.plants.paper`) and `MujocoPlant` (``models/tiltquad.xml`` in MuJoCo,
`tiltquad.plants.mujoco`). Their per-step arithmetic is compiled (`tiltquad.plants.kernels`)
and the flight loop calls it directly on each plant's ``kernel``.

The protocols say what a flight needs of a plant; `tiltquad.sim.simulate` detects which one a
plant follows:

* `Plant`: a control period ``dt``, nominal ``params``, the true ``uncertainty``, ``reset()``
  and ``step(command)``, the current ``state``, and the compiled ``kernel``;
* `ActuatedPlant`: a `Plant` with real actuators (rotors on gimbals): its ``geometry`` gives
  the allocator its numbers, its ``step`` takes an `ActuatorCommand` of tilt angles and rotor
  speeds (or an ideal `tiltquad.state.Wrench`), and it reports the wrench its actuators
  produce (``achieved_wrench()``) and whether it touches the floor.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from .._lazy import lazy_attributes
from ..state import State, VehicleParams
from ..uncertainty import Uncertainty
from .paper import PaperPlant, damping_force, damping_torque, true_f2, true_f13

__all__ = [
    "ActuatedPlant", "ActuatorCommand", "MujocoPlant", "NonFiniteCommandError", "PaperPlant",
    "PhysicsError", "Plant", "damping_force", "damping_torque", "true_f13", "true_f2",
]


@runtime_checkable
class Plant(Protocol):
    """What `tiltquad.sim.simulate` needs of a plant.

    Attributes:
        dt: the control period, s.
        params: nominal vehicle parameters (mass, inertia, gravity).
        uncertainty: the true time-varying parameters.
        kernel: the compiled state the flight loop steps (`tiltquad.plants.kernels`).
    """

    dt: float
    params: VehicleParams
    uncertainty: Uncertainty
    kernel: Any

    def reset(self) -> State:
        """Back to the initial state; returns it."""
        ...

    def step(self, command: Any) -> State:
        """Apply ``command`` over one control period; returns the new state."""
        ...

    @property
    def state(self) -> State:
        """The current state."""
        ...


@runtime_checkable
class ActuatedPlant(Plant, Protocol):
    """A `Plant` with rotors on gimbals, driven through an allocator.

    Attributes:
        geometry: the rotor geometry (`tiltquad.model.RotorGeometry`).
        model: the MuJoCo model it steps.
    """

    geometry: Any
    model: Any

    def achieved_wrench(self) -> Any:
        """The body wrench [u; tau_b] (6,) its actuators produce now."""
        ...

    def touching_floor(self) -> bool:
        """Whether a vehicle geom touches the floor."""
        ...

    def refresh(self) -> None:
        """Re-check, just before a flight, what may have changed since the plant was built
        (`tiltquad.sim.simulate` calls it after ``reset``)."""
        ...

    def fail_rotor(self, index: int) -> None:
        """Rotor ``index`` (0-based) produces no thrust from now on, its motor stopped."""
        ...

    def degrade_rotor(self, index: int, fraction: float) -> None:
        """Rotor ``index`` (0-based) produces only ``fraction`` (in [0, 1]) of its thrust from
        now on, its motor driven as commanded."""
        ...


# The MuJoCo plant imports mujoco: only when asked for, so that the paper plant and the
# controllers run without it.
__getattr__, __dir__ = lazy_attributes(__name__, {
    name: ".mujoco"
    for name in ("MujocoPlant", "ActuatorCommand", "NonFiniteCommandError", "PhysicsError")})
