"""Flying on when something fails: the reference governor (`tiltquad.resilience.governor`) and
the fault detector (`tiltquad.resilience.detector`), two stages of the flight loop
(docs/reliability.md, "Rotor failures"). The failure priorities of the allocator are
`tiltquad.allocation.priority`. No paper equations: the paper has no actuator faults.
"""

from __future__ import annotations

from .detector import DetectorSettings
from .governor import GovernorSettings

__all__ = ["DetectorSettings", "GovernorSettings"]
