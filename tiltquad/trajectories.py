"""Reference trajectories with analytic derivatives.

The paper's Sect. 4 references: eta_d(t) = [cos(t - 1), cos t, cos t + 0.5] rad and
xi_d(t) = [cos(t - 0.8), cos t, cos t + 0.3] m, read in the z-up world frame (Open point 2 of
docs/equations.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from . import _kernels


class RefSample(NamedTuple):
    """A reference at one time: value, first and second derivative, each shape (3,) (an
    immutable named tuple)."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray


class Trajectory(Protocol):
    """Anything that gives a `RefSample` at time t (s)."""

    def __call__(self, t: float) -> RefSample: ...


@dataclass(frozen=True)
class Cosine:
    """x_d(t) = amplitude * cos(omega t + phase) + offset, per axis (all shape (3,)).

    Units are those of the signal (rad or m); omega in rad/s, phase in rad.
    """

    amplitude: tuple[float, float, float] = (1.0, 1.0, 1.0)
    omega: tuple[float, float, float] = (1.0, 1.0, 1.0)
    phase: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        params = np.array([self.amplitude, self.omega, self.phase, self.offset], dtype=float)
        if params.shape != (4, 3) or not np.isfinite(params).all():
            raise ValueError("Cosine needs finite amplitude, omega, phase and offset of 3 "
                             f"values each, got {params.tolist()}")
        object.__setattr__(self, "_params", params)

    def __call__(self, t: float) -> RefSample:
        rows = np.empty((3, 3))  # one array, three views
        _kernels.cosine_sample(float(t), self._params, rows)
        return RefSample(rows[0], rows[1], rows[2])


@dataclass(frozen=True)
class Constant:
    """A constant reference (hover), shape (3,)."""

    value: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __call__(self, t: float) -> RefSample:
        z = np.zeros(3)
        return RefSample(np.asarray(self.value, dtype=float), z, z.copy())


#: eta_d of Sect. 4.1, rad.
PAPER_ATTITUDE = Cosine(phase=(-1.0, 0.0, 0.0), offset=(0.0, 0.0, 0.5))
#: xi_d of Sect. 4.2, m.
PAPER_POSITION = Cosine(phase=(-0.8, 0.0, 0.0), offset=(0.0, 0.0, 0.3))


@dataclass(frozen=True)
class Reference:
    """A 6-DOF reference: attitude eta_d (rad) and position xi_d (m) trajectories."""

    attitude: Trajectory = PAPER_ATTITUDE
    position: Trajectory = PAPER_POSITION


#: The paper's 6-DOF scenario: both references at once (Sect. 4).
PAPER_REFERENCE = Reference()
