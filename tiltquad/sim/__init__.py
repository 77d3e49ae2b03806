"""Flights: `simulate` (one controller on one plant along one reference, recorded into a
`FlightLog`), built on one compiled control step (`tiltquad.sim.loop`).

Layout: `loop` (the compiled step and loop), `actuation` (its act stage: allocation and
commands), `flight` (`simulate`: the components, the timeline of events, the exit status),
`log` (`FlightLog` and its bookkeeping).
"""

from __future__ import annotations

from .flight import (
    BLOCK,
    RUNAWAY_ERROR,
    SATURATION_EVENTS_MAX,
    SINGULARITY_MARGIN,
    QpAllocation,
    hook_calls,
    hook_step,
    simulate,
)
from .log import EXCITATION_EVERY, PEAK_BYTES_PER_ROW, STATUSES, FlightLog, log_rows

__all__ = [
    "BLOCK", "EXCITATION_EVERY", "FlightLog", "PEAK_BYTES_PER_ROW", "QpAllocation",
    "RUNAWAY_ERROR", "SATURATION_EVENTS_MAX", "SINGULARITY_MARGIN", "STATUSES", "hook_calls",
    "hook_step", "log_rows", "simulate",
]
