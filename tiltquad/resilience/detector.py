"""The fault detector: a stage of the flight loop after the physics that finds a rotor which
lost its thrust without the flight being told, from what the vehicle does, and names it
(docs/reliability.md, "Rotor failures"). The paper has no faults; the
rigid-body equations inverted here are eq. (3)'s, with the nominal mass and inertia.

After each control step (`detect`, compiled):

1. the measured body wrench, from the accelerations the vehicle's IMU measures (the free
   joint's, over the last physics step) with the nominal mass m and zero-tilt inertia I:

       u_m = m R_E2B(eta) (xi_ddot - g),   tau_m = I omega_b_dot + omega_b x I omega_b;

2. what every rotor should be producing from its telemetry: c_i = A_i f_i, A_i its columns of
   the wrench map (`tiltquad.model.wrench_map`), f_i the thrust vector of the measured hinge
   angles (servo alpha, push beta) and the thrust of the measured spin speed, T_i = k_f w_i^2
   (a rotor that lost its propeller still spins: the speed loop does not know); on a plant
   without spinning propellers, T_i from the commanded speeds through the rotor lag;
3. the residual r = w_m - sum_i c_i and every c_i low-pass filtered (time constant ``tau``),
   then per rotor not yet known failed the thrust fraction it lost that best explains r,

       delta_i = -<c_i, r>_W / <c_i, c_i>_W,   W = diag(1, 1, 1, 1/L^2, 1/L^2, 1/L^2)

   (L the arm length: torques count as forces at the arm's end), and how much of r it explains,
   e_i = <c_i, r>_W^2 / (<c_i, c_i>_W <r, r>_W);
4. rotor i is declared lost when, for ``persist`` s without a break, it is the rotor that
   explains r best, delta_i >= ``loss``, e_i >= ``fit`` and |r|_W >= ``min_residual`` N:
   the loop stops (`DETECTED`) and the flight tells the allocator and the governor. A rotor
   that keeps explaining r with ``degraded`` <= delta_i < ``loss`` for ``persist_degraded`` s
   is reported (an event naming its estimated thrust fraction), not handed to the allocator:
   the controller's adaptation is the answer to a partial loss.

The damping and inertia variation of Tables 1-2 are unknown to the detector: they and the
spinning propellers' gyroscopic torques are the residual's floor, which the thresholds sit
above (measured in docs/reliability.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit
from numba.extending import overload

from .. import frames
from .settings import positive_fields

#: Scalars of the detector (a structured array of one record).
DETECTOR_PARAMS = np.dtype([
    ("dt", "f8"), ("alpha", "f8"),       # control period, s; filter factor dt / (tau + dt)
    ("loss", "f8"), ("fit", "f8"), ("min_residual", "f8"), ("degraded", "f8"),
    ("persist", "i8"), ("persist_degraded", "i8"),
    ("mass", "f8"), ("inertia", "f8", (3,)), ("gravity", "f8", (3,)),
    ("arm", "f8"),                       # L, m
    ("kf", "f8"), ("spinning", "i8"),    # 1: thrust from the spin speeds
    ("lag", "f8"),                       # without spin: the rotor lag factor dt / (T + dt)
])

#: The detector's state (a structured array of one record).
DETECTOR_STATE = np.dtype([
    ("started", "i8"),
    ("candidate", "i8"), ("count", "i8"),        # the rotor explaining r best, for how long
    ("dcandidate", "i8"), ("dcount", "i8"),      # the same for a degradation
    ("detected", "i8"),                          # rotor + 1 declared lost this step (0: none)
    ("reported", "i8"),                          # rotor + 1 reported degraded (0: none)
    ("fraction", "f8"),                          # its estimated thrust fraction
    ("residual", "f8"),                          # |r|_W of the last step, N
    ("steps", "i8"),                             # steps run (the control step k + 1)
    ("reported_step", "i8"),                     # the step of the degradation report
])


@dataclass(frozen=True)
class DetectorSettings:
    """The detector's thresholds (module docstring), SI units.

    Raises:
        ValueError: a value out of its range (naming it): ``tau``, ``persist``,
            ``persist_degraded``, ``min_residual`` > 0; 0 < ``degraded`` < ``loss`` <= 1;
            0 < ``fit`` <= 1.
    """

    tau: float = 0.02
    loss: float = 0.7
    fit: float = 0.6
    min_residual: float = 3.0
    persist: float = 0.03
    degraded: float = 0.25
    persist_degraded: float = 0.5

    def __post_init__(self) -> None:
        positive_fields(self)
        if not self.degraded < self.loss <= 1.0:
            raise ValueError(f"DetectorSettings needs 0 < degraded < loss <= 1, got degraded "
                             f"{self.degraded!r}, loss {self.loss!r}")
        if self.fit > 1.0:
            raise ValueError(f"DetectorSettings.fit must be in (0, 1], got {self.fit!r}")


class DetectorKernel(NamedTuple):
    """The detector as the loop runs it (n rotors)."""

    params: np.ndarray   # (1,) DETECTOR_PARAMS
    state: np.ndarray    # (1,) DETECTOR_STATE
    blocks: np.ndarray   # (n, 6, 3) A_i: rotor i's columns of the wrench map
    known: np.ndarray    # (n,) 1.0 for a rotor known failed (told or detected)
    thrust: np.ndarray   # (n,) the telemetry thrust of the step, N
    contrib: np.ndarray  # (n, 6) c_i, filtered
    residual: np.ndarray  # (6,) r, filtered
    estimate: np.ndarray  # (n,) delta_i of the step
    log: np.ndarray      # (N, 2) per log row: the best delta_i and |r|_W



@njit(cache=True)
def _persist(hit, best, candidate, count):
    """(candidate, count) after one step: ``count`` steps in a row that ``best`` was the rotor
    a test ``hit`` on (a new rotor starts at 1, a miss resets to 0)."""
    if hit and best == candidate:
        return candidate, count + 1
    if hit:
        return best, 1
    return candidate, 0

@njit(cache=True)
def detector_step(dk, pk):
    """One detector step after the physics of a MuJoCo plant ``pk`` (module docstring).
    Returns 1 when a rotor is declared lost (its index + 1 in ``state.detected``), else 0."""
    p = dk.params[0]
    st = dk.state[0]
    n = dk.known.shape[0]
    mp = pk.params[0]
    q = pk.free_qpos
    v = pk.free_qvel
    acc = mp.acc
    # 1. The measured wrench (body frame).
    eta = np.empty(3)
    frames.quat_to_euler_into(q[3:7], eta)
    r = np.empty((3, 3))
    frames.rot_e2b_into(eta, r)
    meas = np.empty(6)
    for i in range(3):
        meas[i] = p.mass * (r[i, 0] * (acc[0] - p.gravity[0]) + r[i, 1] * (acc[1] - p.gravity[1])
                            + r[i, 2] * (acc[2] - p.gravity[2]))
    w0, w1, w2 = v[3], v[4], v[5]
    i0, i1, i2 = p.inertia[0], p.inertia[1], p.inertia[2]
    meas[3] = i0 * acc[3] + (i2 - i1) * w1 * w2
    meas[4] = i1 * acc[4] + (i0 - i2) * w2 * w0
    meas[5] = i2 * acc[5] + (i1 - i0) * w0 * w1
    # 2. What every rotor should produce.
    raw = np.empty(6)
    for c in range(6):
        raw[c] = meas[c]
    a = p.alpha
    first = st.started == 0
    for i in range(n):
        rot = pk.rotors[i]
        if p.spinning != 0:
            w = pk.qvel[rot.spin_dof]
            t = min(p.kf * w * w, rot.thrust_max)
        else:
            cmd = min(p.kf * pk.speed[i] * pk.speed[i], rot.thrust_max)
            t = cmd if first else dk.thrust[i] + p.lag * (cmd - dk.thrust[i])
        if dk.known[i] != 0.0:
            t = 0.0
        dk.thrust[i] = t
        al = pk.qpos[pk.servo_adr[i]]
        be = pk.qpos[pk.push_adr[i]]
        cb = math.cos(be)
        fx, fy, fz = t * math.sin(be), -t * math.sin(al) * cb, t * math.cos(al) * cb
        for c in range(6):
            ci = dk.blocks[i, c, 0] * fx + dk.blocks[i, c, 1] * fy + dk.blocks[i, c, 2] * fz
            raw[c] -= ci
            if first:
                dk.contrib[i, c] = ci
            else:
                dk.contrib[i, c] += a * (ci - dk.contrib[i, c])
    # 3. Filtered residual and per-rotor estimates.
    for c in range(6):
        if first:
            dk.residual[c] = raw[c]
        else:
            dk.residual[c] += a * (raw[c] - dk.residual[c])
    st.started = 1
    st.steps += 1
    inv_l2 = 1.0 / (p.arm * p.arm)
    rr = 0.0
    for c in range(6):
        wt = 1.0 if c < 3 else inv_l2
        rr += wt * dk.residual[c] * dk.residual[c]
    st.residual = math.sqrt(rr)
    best, best_fit, best_delta = -1, 0.0, 0.0
    for i in range(n):
        if dk.known[i] != 0.0:
            dk.estimate[i] = 0.0
            continue
        cr = 0.0
        cc = 0.0
        for c in range(6):
            wt = 1.0 if c < 3 else inv_l2
            cr += wt * dk.contrib[i, c] * dk.residual[c]
            cc += wt * dk.contrib[i, c] * dk.contrib[i, c]
        if cc < p.min_residual * p.min_residual:  # too little expected of it to judge
            dk.estimate[i] = 0.0
            continue
        delta = -cr / cc
        dk.estimate[i] = delta
        fit = cr * cr / (cc * rr) if rr > 0.0 else 0.0
        if delta > 0.0 and fit > best_fit:
            best, best_fit, best_delta = i, fit, delta
    # 4. Persistence.
    lost = (best >= 0 and best_delta >= p.loss and best_fit >= p.fit
            and st.residual >= p.min_residual)
    st.candidate, st.count = _persist(lost, best, st.candidate, st.count)
    degraded = (best >= 0 and p.degraded <= best_delta < p.loss and best_fit >= p.fit
                and st.residual >= p.min_residual * p.degraded)
    st.dcandidate, st.dcount = _persist(degraded, best, st.dcandidate, st.dcount)
    if st.reported == 0 and st.dcount >= p.persist_degraded:
        st.reported = st.dcandidate + 1
        st.fraction = 1.0 - dk.estimate[st.dcandidate]
        st.reported_step = st.steps - 1
    if st.count >= p.persist:
        st.detected = st.candidate + 1
        st.count = 0
        return 1
    return 0


def detect(dk, pk, j):
    """The detector stage after the physics of a step (log row j): 0, or 1 when a rotor was
    declared lost (the loop stops with DETECTED). ``dk`` None: no detector (0)."""


def _is(x, cls):
    return getattr(x, "instance_class", None) is cls


def _none(x):
    from numba import types

    return isinstance(x, (types.NoneType, types.Omitted)) or x is None


@overload(detect)
def _detect(dk, pk, j):
    if _none(dk):
        return lambda dk, pk, j: 0
    if _is(dk, DetectorKernel):
        def impl(dk, pk, j):
            code = detector_step(dk, pk)
            best = 0.0
            for i in range(dk.estimate.shape[0]):
                best = max(best, dk.estimate[i])
            dk.log[j, 0] = best
            dk.log[j, 1] = dk.state[0].residual
            return code
        return impl


class Detector:
    """The fault detector of one flight on a `tiltquad.plants.MujocoPlant`.

    Args:
        settings: `DetectorSettings`.
        plant: the MuJoCo plant (its geometry, nominal mass and inertia, rotor lag).
        size: log rows of the flight.
    """

    def __init__(self, settings: DetectorSettings, plant: Any, size: int) -> None:
        from ..model import wrench_map

        geo = plant.geometry
        n = geo.n_rotors
        dt = plant.dt
        params = np.zeros(1, dtype=DETECTOR_PARAMS)
        p = params[0]
        p["dt"] = dt
        p["alpha"] = dt / (settings.tau + dt)
        p["loss"], p["fit"] = settings.loss, settings.fit
        p["min_residual"], p["degraded"] = settings.min_residual, settings.degraded
        p["persist"] = max(1, int(round(settings.persist / dt)))
        p["persist_degraded"] = max(1, int(round(settings.persist_degraded / dt)))
        p["mass"] = plant.params.mass
        p["inertia"] = plant.params.inertia
        p["gravity"] = plant.params.gravity
        p["arm"] = float(np.linalg.norm(geo.position, axis=1).mean())
        p["kf"] = geo.kf
        p["spinning"] = int(plant.kernel.params[0]["has_spin"])
        p["lag"] = dt / (float(np.mean(geo.time_constant)) + dt)
        a = wrench_map(geo)
        self.settings = settings
        self.kernel = DetectorKernel(
            params=params, state=np.zeros(1, dtype=DETECTOR_STATE),
            blocks=np.ascontiguousarray(a.reshape(6, n, 3).transpose(1, 0, 2)),
            known=np.zeros(n), thrust=np.zeros(n), contrib=np.zeros((n, 6)),
            residual=np.zeros(6), estimate=np.zeros(n), log=np.zeros((size, 2)))

    def known(self, rotor: int) -> None:
        """Rotor ``rotor`` (0-based) is known failed: not a candidate any more."""
        self.kernel.known[rotor] = 1.0

    def degradation(self, dt: float) -> tuple[float, int, float] | None:
        """The partial loss the detector reported (step 4 of the module docstring): (t, rotor
        0-based, estimated thrust fraction), or None."""
        st = self.kernel.state[0]
        if int(st["reported"]) == 0:
            return None
        return (int(st["reported_step"]) + 1) * dt, int(st["reported"]) - 1, float(st["fraction"])

    def take_detection(self) -> int | None:
        """The rotor (0-based) the detector declared lost at the step that stopped the loop,
        now marked known (None: none)."""
        st = self.kernel.state[0]
        rotor = int(st["detected"]) - 1
        st["detected"] = 0
        if rotor < 0:
            return None
        self.known(rotor)
        return rotor
