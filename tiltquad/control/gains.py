"""Controller gains as frozen dataclasses; the defaults are the paper's Table 1 (rotational)
and Table 2 (translational). The ANC baselines (49), (50) use the same values.

Gain matrices K are diagonal in the paper and are stored as their diagonals, shape (3,).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


def _diag(*v: float) -> tuple[float, float, float]:
    return tuple(float(x) for x in v)  # type: ignore[return-value]


@dataclass(frozen=True)
class _Gains:
    k1: tuple[float, float, float]
    k2: tuple[float, float, float]
    k3: tuple[float, float, float]
    k4: tuple[float, float, float]
    k5: tuple[float, float, float]
    k6: tuple[float, float, float]
    beta: float
    c: float
    gamma: float
    ell: float
    delta: float
    nodes: int

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.startswith("k"):
                arr = np.asarray(value, dtype=float)
                if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                    raise ValueError(
                        f"{name}.{f.name} must be 3 positive finite numbers, got {value!r}"
                    )
        if not 0.0 < self.beta < 1.0:
            raise ValueError(f"{name}.beta must be in (0, 1), got {self.beta!r}")
        for key in ("c", "gamma", "ell", "delta"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}.{key} must be positive and finite, got {value!r}")
        if int(self.nodes) != self.nodes or self.nodes < 2:
            raise ValueError(f"{name}.nodes must be an integer >= 2, got {self.nodes!r}")

    def vec(self, key: str) -> np.ndarray:
        """The diagonal of gain matrix ``key`` ('k1' ... 'k6') as an array of shape (3,)."""
        return np.asarray(getattr(self, key), dtype=float)


@dataclass(frozen=True)
class RotationalGains(_Gains):
    """Table 1: K1..K6 of (19), (30); beta1; c1i; Gamma1i (x identity); l1; delta1; m1."""

    k1: tuple[float, float, float] = _diag(0.6, 0.6, 0.6)
    k2: tuple[float, float, float] = _diag(1.6, 1.6, 1.6)
    k3: tuple[float, float, float] = _diag(0.4, 0.4, 0.4)
    k4: tuple[float, float, float] = _diag(1.6, 1.6, 1.6)
    k5: tuple[float, float, float] = _diag(0.4, 0.4, 0.4)
    k6: tuple[float, float, float] = _diag(2.0, 2.0, 2.0)
    beta: float = 99 / 101
    c: float = 0.1
    gamma: float = 0.4
    ell: float = 0.01
    delta: float = 100.0
    nodes: int = 512


@dataclass(frozen=True)
class TranslationalGains(_Gains):
    """Table 2: K̄1..K̄6 of (42), (48); beta2; c2i; Gamma2i (x identity); l2; delta2; m2."""

    k1: tuple[float, float, float] = _diag(2.1, 2.1, 2.1)
    k2: tuple[float, float, float] = _diag(3.0, 3.0, 3.0)
    k3: tuple[float, float, float] = _diag(1.4, 1.4, 1.4)
    k4: tuple[float, float, float] = _diag(3.0, 3.0, 3.0)
    k5: tuple[float, float, float] = _diag(1.4, 1.4, 1.4)
    k6: tuple[float, float, float] = _diag(3.0, 3.0, 3.0)
    beta: float = 99 / 101
    c: float = 0.01
    gamma: float = 0.1
    ell: float = 0.01
    delta: float = 100.0
    nodes: int = 125
