"""The checks the resilience stages' settings share (`tiltquad.resilience.GovernorSettings`,
`tiltquad.resilience.DetectorSettings`). No paper equation lives here."""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import numpy as np


def positive_fields(settings: Any, zero_ok: tuple[str, ...] = ()) -> None:
    """Check that every field of the frozen dataclass ``settings`` is a finite number > 0
    (>= 0 for the fields named in ``zero_ok``) and store it as a float. Raises ValueError
    naming the class, the field and the value."""
    name = type(settings).__name__
    for f in fields(settings):
        v = getattr(settings, f.name)
        zero = f.name in zero_ok
        ok = (not isinstance(v, bool) and isinstance(v, (int, float, np.number))
              and math.isfinite(v) and (v >= 0 if zero else v > 0))
        if not ok:
            raise ValueError(f"{name}.{f.name} must be a finite number "
                             f"{'>= 0' if zero else '> 0'}, got {v!r}")
        object.__setattr__(settings, f.name, float(v))
