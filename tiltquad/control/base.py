"""Shared skeleton of the rotational and translational subsystem controllers: the state the
compiled steps of `tiltquad.control._fused` work on (the integral term chi (20) / (42), the
values held from the last step, the outputs), and the conversion of a step's outputs to a
`SubsystemOutput`.

The equations themselves (tracking errors, the virtual control (19) / (42) with its exact
derivative, chi by the trapezoidal rule, the finite-time terms of (30) / (48)) are in
`tiltquad.control._fused`.
"""

from __future__ import annotations

import math

import numpy as np

from .._native import BoundKernel
from ..state import VehicleParams
from . import _fused
from .common import SubsystemOutput
from .gains import RotationalGains, TranslationalGains


def as_input(x: np.ndarray) -> np.ndarray:
    """A new writable C-contiguous float array (3,) of a 3-vector input: the one argument type
    the subsystems' bound kernels take."""
    return np.array(x, dtype=float)


class _Subsystem:
    """State of one subsystem controller: ``_mem`` (chi, chi before the step's increment,
    the last e2, the values held over the step; layout in `_fused`), ``_out`` (the last
    step's outputs) and the gains as a (6, 3) array K1 ... K6; ``core`` is them as the
    compiled steps take them (`tiltquad.control._fused.Core`)."""

    def __init__(self, gains: RotationalGains | TranslationalGains, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"control period dt must be positive, got {dt}")
        self.gains = gains
        self.dt = float(dt)
        self.power = 2.0 * gains.beta - 1.0
        self._k = np.array([getattr(gains, key) for key in ("k1", "k2", "k3", "k4", "k5", "k6")],
                           dtype=float)
        self._mem = np.zeros(_fused.MEM_SIZE)
        self._out = np.zeros(_fused.OUT_SIZE)
        self.core = _fused.Core(self._k, self.power, self.dt, self._mem, self._out)
        self._hold = BoundKernel(_fused.hold_integral)
        self.reset()

    def reset(self) -> None:
        """Forget all internal state (errors, integrals, filters, weights)."""
        self._mem[:] = 0.0
        self._out[:] = 0.0

    def hold_integral(self) -> None:
        """Undo this step's increment of chi (conditional integration, an anti-windup used
        only while the actuators cannot deliver the demand; the paper has no limits)."""
        self._hold(self.core)

    @property
    def chi(self) -> np.ndarray:
        """The integral term chi = int_0^t e2 ds, (3,)."""
        return self._mem[_fused.CHI:_fused.CHI + 3].copy()

    @property
    def chi_before(self) -> np.ndarray:
        """chi before the last step's increment, (3,) (what `hold_integral` restores)."""
        return self._mem[_fused.CHI_BEFORE:_fused.CHI_BEFORE + 3].copy()

    def _output(self) -> SubsystemOutput:
        """The last step's outputs as fresh arrays."""
        o = self._out.copy()
        return SubsystemOutput(o[0:3], o[3:6], o[6:9], o[9:12], o[12:15], o[15:18], o[18:21],
                               float(o[21]), float(o[22]))

    @property
    def last_outputs(self) -> np.ndarray:
        """The last step's outputs as the compiled steps left them, (23,), read-only view
        (layout in `tiltquad.control._fused`; `SubsystemOutput` holds copies)."""
        view = self._out.view()
        view.setflags(write=False)
        return view


def gravity_term(params: VehicleParams) -> np.ndarray:
    """F_g / m_v of (48), world frame, (3,), m/s^2."""
    return params.weight / params.mass
