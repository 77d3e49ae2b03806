"""tiltquad: a fully actuated tilting quadcopter, its adaptive finite-time neural controller
(AFTNC) and ANC baselines, an allocation solver, and flight logs in Rerun.

Paper: "Adaptive finite-time neural control for a tilting quadcopter with unknown
nonlinearities", Neural Computing and Applications 33 (2021) 15987-16004.
"""

__version__ = "0.1.0"

from . import _numba_cache

_numba_cache.refresh()
