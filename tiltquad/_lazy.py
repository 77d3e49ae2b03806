"""Module attributes imported on first use (PEP 562), for the packages whose heavy parts (MuJoCo,
DAQP, numba kernels, the commands) load only when a name of theirs is asked for."""

from __future__ import annotations

import sys
from collections.abc import Callable
from importlib import import_module
from typing import Any


def lazy_attributes(package: str, table: dict[str, str]) -> tuple[Callable[[str], Any],
                                                                   Callable[[], list[str]]]:
    """A module's ``__getattr__`` and ``__dir__`` for the package ``package`` (its
    ``__name__``): a name of ``table`` (name -> module, relative to the package: ``".fly"``,
    ``"..sim"``) is imported from its module on first use and kept in the package's
    namespace; any other name is an AttributeError."""

    def __getattr__(name: str) -> Any:
        module = table.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(import_module(module, package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(table))

    return __getattr__, __dir__
