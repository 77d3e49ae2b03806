"""Controllers: AFTNC (Sect. 3.3-3.4, `aftnc`) and the ANC baselines ((49), (50), `anc`),
combined into one 6-DOF controller that maps a `State` and a reference sample to a body
`Wrench` (`sixdof`), and the protocol any controller follows to fly (`protocol`;
docs/control.md).

The names are imported on first use: the gains and `CONTROLLERS` come without numba.
"""

from __future__ import annotations

from .._lazy import lazy_attributes
from .gains import RotationalGains, TranslationalGains

CONTROLLERS = ("aftnc", "anc")

_LAZY = {
    "RotationalAFTNC": ".aftnc", "TranslationalAFTNC": ".aftnc", "RotationalANC": ".anc",
    "TranslationalANC": ".anc", "ControlOutput": ".common", "SubsystemOutput": ".common",
    "SixDofController": ".sixdof", "EstimatingController": ".sixdof",
    "make_controller": ".sixdof", "Controller": ".protocol", "AcceptsApplied": ".protocol",
    "LogsSignals": ".protocol", "CompiledController": ".protocol",
    "ReportsExcitation": ".protocol",
}

__all__ = ["CONTROLLERS", "RotationalGains", "TranslationalGains", *sorted(_LAZY)]


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY)
