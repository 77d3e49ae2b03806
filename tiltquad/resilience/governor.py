"""The reference governor: a stage of the flight loop between the reference and the controller
that moves the attitude reference toward what the vehicle can fly when the demanded wrench
leaves the attainable set, and back to the mission reference when the mission is attainable
again (docs/reliability.md, "Rotor failures"). The paper has no such stage; the
reference it governs is the one the controllers of eqs. (19) and (42) track.

Per control step k (`govern`, compiled), from the mission reference row (eta_d, xi_d and their
first two derivatives), the allocation verdict of the previous step and the measured state:

* **engage**: the allocation saturated for ``engage_after`` s without a break, or a rotor
  failure became known (the flight tells the governor at once, `Governor.fault`): the roll and
  pitch reference blends to level, b(s) eta_level + (1 - b(s)) eta_mission, s rising from 0 to
  1 in ``blend_time`` s and b the quintic smoothstep 10 s^3 - 15 s^4 + 6 s^5 (zero first and
  second derivatives at both ends), its derivatives exact: the controllers see a reference
  with consistent rates and accelerations, never a step;
* **yaw given up last**: still saturating ``yaw_after`` s after the roll and pitch reference is
  level, the yaw reference blends (the same smoothstep) to a follower of the measured yaw (a
  critically damped second-order filter of bandwidth ``yaw_bandwidth`` rad/s on psi and
  psi_dot): the controller stops fighting for a yaw the rotors cannot give, and does not wind
  up;
* **release**: once the allocation has been feasible for ``release_after`` s, the governor asks
  every ``probe_every`` s whether the mission reference itself is attainable over the next
  ``probe_horizon`` s (a `tiltquad._native.Callback` into Python: the allocator on the
  inverse-dynamics wrench of the mission reference, `tiltquad.allocation.paper_reference_wrenches`,
  with the rotors failed now); if it is, yaw and then roll and pitch blend back to the mission
  reference in ``blend_time`` s each (a saturation of ``engage_after`` s on the way engages
  again);
* **descent**: with the roll and pitch level and the yaw given up, if the allocation still cannot
  give the lift floor (`tiltquad.allocation.Allocation.unmet` == "lift") for
  ``descend_after`` s, the height reference descends at ``descent_rate`` m/s from the mission's
  to the floor (a controlled descent rather than a controller winding up for a height it cannot
  hold).

The position reference is otherwise the mission's: position has priority over attitude. Every
change is an event (`EVENTS`); the log's eta_d and xi_d are the governed reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit
from numba.extending import overload

from .._native import call_hook
from .settings import positive_fields

#: Event kinds of `GovernorKernel.events` (step, kind, value).
ENGAGED, LEVEL, YAW_GIVEN_UP, RELEASING, MISSION, DESCENDING = 1, 2, 3, 4, 5, 6
#: Their texts (value: the cause of an engagement, 0 saturation, 1 a rotor failure).
EVENTS = {
    ENGAGED: "governor: the attitude reference moves to level",
    LEVEL: "governor: the roll and pitch reference is level",
    YAW_GIVEN_UP: "governor: yaw given up (the yaw reference follows the vehicle)",
    RELEASING: "governor: the mission is attainable again; back to the mission reference",
    MISSION: "governor: flying the mission reference again",
    DESCENDING: "governor: the lift floor is out of reach; controlled descent",
}
#: `Allocation.unmet` as the loop's allocation stage codes it (ALLOC_STATE.unmet).
UNMET_CODES = {"": 0, "lift": 1, "roll_pitch": 2, "force": 3, "yaw": 4}

#: Scalars of the governor (a structured array of one record).
GOVERNOR_PARAMS = np.dtype([
    ("dt", "f8"),              # control period, s
    ("engage_steps", "i8"),    # saturated steps in a row that engage
    ("release_steps", "i8"),   # feasible steps in a row before a release is probed
    ("blend", "f8"),           # blend time, s
    ("yaw_steps", "i8"),       # saturated steps in a row, level, that give up yaw
    ("yaw_omega", "f8"),       # bandwidth of the yaw follower, rad/s
    ("probe_every", "i8"),     # steps between release probes
    ("descend_steps", "i8"),   # steps in a row without the lift floor that start a descent
    ("descent_rate", "f8"),    # m/s
    ("floor_z", "f8"),         # the height the descent stops at, m
])

#: The governor's state (a structured array of one record).
GOVERNOR_STATE = np.dtype([
    ("mode", "i8"),        # 0 mission, 1 governing, 2 releasing
    ("s", "f8"),           # roll/pitch blend variable in [0, 1]
    ("s_rate", "f8"),      # its rate this step, 1/s
    ("y", "f8"),           # yaw blend variable in [0, 1]
    ("y_rate", "f8"),
    ("yaw_given", "i8"),   # 1: yaw given up
    ("sat", "i8"),         # saturated steps in a row (the previous steps' verdicts)
    ("ok", "i8"),          # feasible steps in a row
    ("short", "i8"),       # steps in a row without the lift floor
    ("fault", "i8"),       # set by the flight: a rotor failure became known
    ("probe", "i8"),       # the last probe's answer (1: the mission is attainable)
    ("has_f", "i8"),       # 1 once the yaw follower started
    ("psi_f", "f8"), ("psi_f_rate", "f8"), ("psi_f_acc", "f8"),  # the yaw follower
    ("descending", "i8"),  # 1 in a descent
    ("z0", "f8"),          # the height the descent started from, m
    ("k0", "i8"),          # its step
    ("changes", "i8"),     # events so far
])


@dataclass(frozen=True)
class GovernorSettings:
    """The reference governor's settings (module docstring), SI units.

    Raises:
        ValueError: a value that is not a finite number > 0 (``descent_rate``, times,
            bandwidth; ``floor_clearance`` >= 0), naming it.
    """

    engage_after: float = 0.02
    blend_time: float = 0.5
    yaw_after: float = 0.3
    yaw_bandwidth: float = 10.0
    release_after: float = 1.0
    probe_every: float = 0.1
    probe_horizon: float = 6.0
    descend_after: float = 0.5
    descent_rate: float = 0.5
    floor_clearance: float = 0.2

    def __post_init__(self) -> None:
        positive_fields(self, zero_ok=("floor_clearance",))


class GovernorKernel(NamedTuple):
    """The governor as the loop runs it."""

    params: np.ndarray   # (1,) GOVERNOR_PARAMS
    state: np.ndarray    # (1,) GOVERNOR_STATE
    out: np.ndarray      # (2, 3, 3) the governed reference row of the step
    events: np.ndarray   # (E, 3) step, kind, value
    log: np.ndarray      # (N, 3) per log row: roll/pitch blend b, yaw blend, descending
    probe_fn: int        # Callback address: is the mission attainable? (writes state.probe)


@njit(cache=True)
def smooth(s):
    """The quintic smoothstep b(s) = 10 s^3 - 15 s^4 + 6 s^5 and its first two derivatives."""
    s2 = s * s
    return (s2 * s * (10.0 - 15.0 * s + 6.0 * s2), s2 * (30.0 - 60.0 * s + 30.0 * s2),
            s * (60.0 - 180.0 * s + 120.0 * s2))


@njit(cache=True)
def _event(gk, k, kind, value):
    st = gk.state[0]
    c = st.changes
    if c < gk.events.shape[0]:
        gk.events[c, 0] = k
        gk.events[c, 1] = kind
        gk.events[c, 2] = value
    st.changes = c + 1


@njit(cache=True)
def _advance(x, target, rate, dt):
    """x moved toward target at ``rate`` per s for dt; returns (new x, its rate)."""
    if x < target:
        nx = min(target, x + rate * dt)
    elif x > target:
        nx = max(target, x - rate * dt)
    else:
        return x, 0.0
    return nx, (nx - x) / dt


@njit(cache=True)
def governor_step(gk, k, seen, ref, feasible, unmet):
    """The governed reference row of step k into ``gk.out`` (module docstring) from the
    mission row ``ref`` (2, 3, 3), the measured state ``seen`` (15,) and the previous
    step's allocation verdict (``feasible``: 1 or 0; ``unmet``: `UNMET_CODES`). Returns 0, or 1
    if the release probe (Python) raised."""
    p = gk.params[0]
    st = gk.state[0]
    dt = p.dt
    if feasible != 0:
        st.ok += 1
        st.sat = 0
    else:
        st.sat += 1
        st.ok = 0
    st.short = st.short + 1 if unmet == 1 else 0
    # The yaw follower: always running, so that it is on the vehicle when yaw is given up.
    psi, psi_rate = seen[8], seen[11]
    if st.has_f == 0:
        st.psi_f, st.psi_f_rate, st.has_f = psi, psi_rate, 1
    w = p.yaw_omega
    acc = w * w * (psi - st.psi_f) + 2.0 * w * (psi_rate - st.psi_f_rate)
    st.psi_f_acc = acc
    # Mode changes.
    if st.mode != 1 and (st.fault != 0 or st.sat >= p.engage_steps):
        _event(gk, k, ENGAGED, 1.0 if st.fault != 0 else 0.0)
        st.mode = 1
    st.fault = 0
    if st.mode == 1 and st.s >= 1.0:
        if st.yaw_given == 0 and st.sat >= p.yaw_steps:
            st.yaw_given = 1
            _event(gk, k, YAW_GIVEN_UP, 0.0)
        if st.ok >= p.release_steps and k % p.probe_every == 0 and st.descending == 0:
            if call_hook(gk.probe_fn, k) != 0:
                return 1
            if st.probe != 0:
                st.mode = 2
                st.yaw_given = 0
                _event(gk, k, RELEASING, 0.0)
        if (st.descending == 0 and st.yaw_given != 0 and st.y >= 1.0
                and st.short >= p.descend_steps):
            st.descending = 1
            st.z0 = ref[1, 0, 2]
            st.k0 = k
            _event(gk, k, DESCENDING, 0.0)
    # The blends.
    rate = 1.0 / p.blend
    s_target = 1.0 if st.mode == 1 else 0.0
    y_target = 1.0 if st.yaw_given != 0 else 0.0
    if st.mode == 2 and st.y > 0.0:
        s_target = 1.0  # yaw first, then roll and pitch
    was_s = st.s
    st.s, st.s_rate = _advance(st.s, s_target, rate, dt)
    st.y, st.y_rate = _advance(st.y, y_target, rate, dt)
    if was_s < 1.0 and st.s >= 1.0:
        _event(gk, k, LEVEL, 0.0)
    if st.mode == 2 and st.s <= 0.0 and st.y <= 0.0:
        st.mode = 0
        _event(gk, k, MISSION, 0.0)
    # The governed row.
    out = gk.out
    for a in range(2):
        for d in range(3):
            for i in range(3):
                out[a, d, i] = ref[a, d, i]
    b, b1, b2 = smooth(st.s)
    bd, bdd = b1 * st.s_rate, b2 * st.s_rate * st.s_rate
    for i in range(2):  # roll, pitch toward level
        mp, mv, ma = ref[0, 0, i], ref[0, 1, i], ref[0, 2, i]
        out[0, 0, i] = (1.0 - b) * mp
        out[0, 1, i] = (1.0 - b) * mv - bd * mp
        out[0, 2, i] = (1.0 - b) * ma - 2.0 * bd * mv - bdd * mp
    c, c1, c2 = smooth(st.y)
    cd, cdd = c1 * st.y_rate, c2 * st.y_rate * st.y_rate
    mp, mv, ma = ref[0, 0, 2], ref[0, 1, 2], ref[0, 2, 2]
    fp, fv, fa = st.psi_f, st.psi_f_rate, st.psi_f_acc
    out[0, 0, 2] = (1.0 - c) * mp + c * fp
    out[0, 1, 2] = (1.0 - c) * mv + c * fv + cd * (fp - mp)
    out[0, 2, 2] = (1.0 - c) * ma + c * fa + 2.0 * cd * (fv - mv) + cdd * (fp - mp)
    if st.descending != 0:
        z = max(p.floor_z, st.z0 - p.descent_rate * (k - st.k0) * dt)
        out[1, 0, 2] = z
        out[1, 1, 2] = -p.descent_rate if z > p.floor_z else 0.0
        out[1, 2, 2] = 0.0
    # The follower's next state (semi-implicit Euler).
    st.psi_f_rate += acc * dt
    st.psi_f += st.psi_f_rate * dt
    return 0


def govern(gk, k, j, lk, ak, ref):
    """The governor stage of step k (log row j) on the mission reference row ``ref``: 0, or 1
    if the release probe (Python) raised. ``gk`` None: nothing (no governor); a
    `GovernorKernel`: `governor_step` (the governed row in ``gk.out``) and its log row."""


def last_verdict(ak):
    """(feasible, unmet code) of the allocator's last answer: (1, 0) without an allocator or
    before the first answer."""


def _is(x, cls):
    return getattr(x, "instance_class", None) is cls


def _none(x):
    from numba import types

    return isinstance(x, (types.NoneType, types.Omitted)) or x is None


@overload(last_verdict)
def _last_verdict(ak):
    if _none(ak):
        return lambda ak: (1, 0)

    def impl(ak):
        st = ak.state[0]
        if st.has_prev == 0:
            return 1, 0
        return st.feasible, st.unmet
    return impl


@overload(govern)
def _govern(gk, k, j, lk, ak, ref):
    if _none(gk):
        return lambda gk, k, j, lk, ak, ref: 0
    if _is(gk, GovernorKernel):
        def impl(gk, k, j, lk, ak, ref):
            feasible, unmet = last_verdict(ak)
            if governor_step(gk, k, lk.seen, ref, feasible, unmet) != 0:
                return 1
            st = gk.state[0]
            gk.log[j, 0] = smooth(st.s)[0]
            gk.log[j, 1] = smooth(st.y)[0]
            gk.log[j, 2] = st.descending
            return 0
        return impl


class Governor:
    """The reference governor of one flight (`tiltquad.sim.simulate(..., governor=...)`): its
    compiled kernel and the Python probe of the mission's attainability.

    Args:
        settings: `GovernorSettings`.
        dt: control period, s.
        size: log rows of the flight.
        probe: ``probe(k) -> bool``, is the mission reference attainable from step k on.
        floor_z: the lowest height reference of a descent, m (-inf: none).
    """

    def __init__(self, settings: GovernorSettings, dt: float, size: int, probe: Any,
                 floor_z: float) -> None:
        from .._native import Callback

        self.settings = settings
        params = np.zeros(1, dtype=GOVERNOR_PARAMS)
        p = params[0]
        steps = lambda s: max(1, int(round(s / dt)))  # noqa: E731
        p["dt"] = dt
        p["engage_steps"] = steps(settings.engage_after)
        p["release_steps"] = steps(settings.release_after)
        p["blend"] = settings.blend_time
        p["yaw_steps"] = steps(settings.yaw_after)
        p["yaw_omega"] = settings.yaw_bandwidth
        p["probe_every"] = steps(settings.probe_every)
        p["descend_steps"] = steps(settings.descend_after)
        p["descent_rate"] = settings.descent_rate
        p["floor_z"] = floor_z
        self._probe = probe
        self.callback = Callback(self._probe_step)
        self.kernel = GovernorKernel(
            params=params, state=np.zeros(1, dtype=GOVERNOR_STATE), out=np.zeros((2, 3, 3)),
            events=np.zeros((256, 3)), log=np.zeros((size, 3)), probe_fn=self.callback.address)

    def _probe_step(self, k: int) -> None:
        self.kernel.state[0]["probe"] = int(bool(self._probe(k)))

    def fault(self) -> None:
        """A rotor failure became known: engage at the next step."""
        self.kernel.state["fault"] = 1

    def events(self, dt: float) -> list[tuple[float, str, str]]:
        """The governor's changes as flight-log events (t, level, text)."""
        st = self.kernel.state[0]
        out = []
        for k, kind, value in self.kernel.events[:min(int(st["changes"]),
                                                      len(self.kernel.events))].tolist():
            text = EVENTS[int(kind)]
            if int(kind) == ENGAGED:
                text += " (a rotor failure)" if value else " (the demand out of reach)"
            out.append((round(k) * dt, "WARN" if int(kind) in (ENGAGED, YAW_GIVEN_UP,
                                                                DESCENDING) else "INFO", text))
        return out
