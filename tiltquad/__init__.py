"""tiltquad: a fully actuated tilting quadcopter, its adaptive finite-time neural controller
(AFTNC) and ANC baselines, an allocation solver, and flight logs in Rerun.

Paper: "Adaptive finite-time neural control for a tilting quadcopter with unknown
nonlinearities", Neural Computing and Applications 33 (2021) 15987-16004.
"""

__version__ = "0.1.0"

import sys

from . import _numba_cache


class _RefreshKernelCaches:
    """Runs `_numba_cache.refresh` once, just before the first of the package's kernel modules
    is imported (not at ``import tiltquad``: the refresh asks numba where its caches are, and
    importing numba takes most of a second that ``tiltquad --help`` does not need)."""

    modules = frozenset(
        f"{__name__}.{name[:-3].replace('/', '.')}" for name in _numba_cache.KERNEL_MODULES)

    def find_spec(self, name, path=None, target=None):  # noqa: ANN001 - importlib protocol
        if name in self.modules:
            try:
                sys.meta_path.remove(self)
            except ValueError:  # already done
                return None
            _numba_cache.refresh()
        return None  # the usual finders import the module


sys.meta_path.insert(0, _RefreshKernelCaches())
