"""Control allocation: body wrench -> tilt angles and rotor speeds, with feasibility checks.

The body wrench is linear in the rotors' arm-frame thrust vectors f = [f_1; ...; f_n]
(``tiltquad.model.wrench_map``): w = [u; tau_b] = A f, A in R^{6 x 3n}. `Allocator.allocate`
finds commands (tilt angles, rotor speeds) whose thrust vectors are inside every rotor's limits
and reproduce w if they can, says whether they do (``feasible``) and by how much (``margin``),
and what they give when they cannot. The math, the layers and their measured costs are in
docs/allocation.md; each module's docstring gives the part it implements:

* `tiltquad.allocation.allocator`: the `Allocator` facade, running the layers in order;
* `tiltquad.allocation.settings`: its arguments, checked, and the rotors' feasible sets;
* `tiltquad.allocation.pinv`: layer 1, the pseudo-inverse, compiled (`FastPath`);
* `tiltquad.allocation.qp`: layer 2, the QPs (DAQP);
* `tiltquad.allocation.continuity`, `tiltquad.allocation.lift`: the continuity term and the
  lift floor of the QPs;
* `tiltquad.allocation.rates`: layer 3, the rate limits;
* `tiltquad.allocation.problem`: the precomputation for one set of healthy rotors;
* `tiltquad.allocation.polytope`: the thrust-ball polytope and support functions;
* `tiltquad.allocation.answer`: the `Allocation` and how thrust vectors become commands;
* `tiltquad.allocation.trajectory`: whole trajectories and the paper reference's wrenches.

The allocation is not in the paper; only `paper_reference_wrenches` implements a paper
equation (eq. 3, inverted, with R1 of eq. 2).
"""

from typing import Any, Protocol, runtime_checkable

from .._lazy import lazy_attributes

#: The public names and their modules, imported on first use: the compiled layer 1
#: (`tiltquad.allocation.pinv`, which the flight loop uses) loads without MuJoCo and DAQP.
_LAZY = {
    "DEFAULT_TILT_MARGIN": ".allocator", "Allocator": ".allocator",
    "WRENCH_COMPONENTS": ".answer", "Allocation": ".answer", "to_json": ".answer",
    "FastPath": ".pinv", "ball_polytope": ".polytope", "TrajectoryReport": ".trajectory",
    "check_trajectory": ".trajectory", "format_report": ".trajectory",
    "paper_reference_wrenches": ".trajectory",
}

__all__ = sorted([*_LAZY, "Allocates", "HasFastPath"])


@runtime_checkable
class Allocates(Protocol):
    """What a flight needs of an allocator (`tiltquad.sim.simulate`): ``allocate(wrench,
    previous, failed, *, up)`` -> an `Allocation`, and ``lift_floor`` (N or None: whether it
    wants ``up``, the world's up axis in the body frame)."""

    lift_floor: Any

    def allocate(self, wrench: Any, previous: Any = None, failed: Any = None, *,
                 up: Any = None) -> Any: ...


@runtime_checkable
class HasFastPath(Protocol):
    """An allocator whose layer 1 the flight loop can run compiled: ``fast_path(failed)`` ->
    a `FastPath` (or None for a rotor set without one) and ``answer_from_fast_path`` (the
    `Allocation` of an answer the loop made)."""

    def fast_path(self, failed: Any = None) -> Any: ...

    def answer_from_fast_path(self, failed: Any, margin: float, w: Any, big: Any,
                              cmd: Any) -> Any: ...


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY)
