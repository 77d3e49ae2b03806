"""`simulate`: one flight of a controller on a plant along a reference, recorded into a
`FlightLog`.

The control steps run in the compiled loop `tiltquad.sim.loop.fly`; this module builds its
components from the plant, the controller, the allocator and the reference, and drives it
between the steps where something happens outside the loop (the timeline):

* a block of the reference and of the sensor noise is sampled (every `BLOCK` steps; the noise
  from the seeded generator, the reference in one call of the whole block,
  `tiltquad.references.sample_block`);
* a fault starts or ends (`tiltquad.faults`): the plant is told, the allocator gets the new set
  of healthy rotors (a known rotor failure; the governor is told too), an event is logged;
* the fault detector declares a rotor lost (the loop stops after that step's physics,
  `tiltquad.sim.loop.DETECTED`): the allocator and the governor are told, an event is logged;
* the ring buffer of a ``log_window`` wraps (its rows are folded into the running statistics);
* the P1/P2 excitation check of an estimation scheme is sampled (every `EXCITATION_EVERY`
  steps);
* ``progress`` is called (every 1000 steps), a ``hook`` (at the steps `hook_step` gives:
  every ``hook_every`` steps, spread evenly when ``hook_every`` is not an integer).

Exit statuses: ``completed``; ``diverged`` (a non-finite state or command, a tracking error
beyond `RUNAWAY_ERROR`, a failed physics step: checked first); ``singularity`` (|theta| within
`SINGULARITY_MARGIN` of pi/2 or past it, where eq. (2) and the paper's controllers break down);
``floor`` (the MuJoCo vehicle touched the ground). Each gives the time and the cause in
``FlightLog.message`` and a last event. Whatever was recorded up to the exit is kept; a logged
row that holds a non-finite value (the state at the step that diverged) is reported as an
ERROR event naming the fields.
"""

from __future__ import annotations

import heapq
import inspect
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from .._native import BoundKernel, Callback
from ..control.protocol import (
    CompiledController,
    PythonAdapter,
    ReportsExcitation,
    check_controller,
)
from ..faults import NOISE_STREAM, FaultSchedule, Gust, RotorDegradation, RotorFailure, StuckJoint
from ..plants import ActuatedPlant, PaperPlant, Plant, true_f2, true_f13
from ..references import PAPER_REFERENCE, Reference, sample_block
from ..resilience.governor import UNMET_CODES as _UNMET
from . import loop as L
from .log import (
    EXCITATION_EVERY,
    FlightLog,
    RunningStats,
    finish_rows,
    log_rows,
    report_non_finite,
)

#: |theta| closer than this to pi/2 (rad) stops the run with status 'singularity'.
SINGULARITY_MARGIN = 0.05
#: A tracking error beyond this (rad or m) stops the run with status 'diverged'.
RUNAWAY_ERROR = 100.0
#: At most this many allocation saturation changes are listed as events; later ones are
#: counted, and the count is reported at the exit (keeps the event list bounded).
SATURATION_EVENTS_MAX = 200
#: Control steps per block of reference and noise samples (and between progress calls).
BLOCK = 1000


def hook_step(i: int, every: float) -> int:
    """The control step of the i-th hook call (i = 0, 1, ...) for a hook every ``every`` >= 1
    steps: round(i every), halves rounded up, so an integer ``every`` gives its multiples
    and a fraction spreads the calls evenly (30 frames/s at 1 kHz: ``every`` = 1000/30,
    steps 0, 33, 67, 100, ...)."""
    return int(math.floor(i * every + 0.5))


def hook_calls(steps: int, every: float) -> int:
    """Hook calls of a completed flight of ``steps`` control steps: the i >= 0 with
    `hook_step` (i, every) <= steps (one before each of those steps, the first at k = 0)."""
    i = int(math.floor((steps + 0.5) / every))
    while i > 0 and hook_step(i, every) > steps:
        i -= 1
    while hook_step(i + 1, every) <= steps:
        i += 1
    return i + 1


def _next_hook(k: int, every: float) -> int:
    """The first hook step > k."""
    i = int(math.floor((k + 0.5) / every))
    while i > 0 and hook_step(i - 1, every) > k:
        i -= 1
    while hook_step(i, every) <= k:
        i += 1
    return hook_step(i, every)


def _is_hook_step(k: int, every: float) -> bool:
    """Whether a hook call falls on step k."""
    return k == 0 or _next_hook(k - 1, every) == k


def _first_step(t: float, dt: float) -> int:
    """Index of the first control step with k dt >= t."""
    return max(0, math.ceil(t / dt - 1e-9))


def _saturation_text(answer: Any) -> str:
    res = answer.residual
    how = answer.stage + (f" {answer.qp_step}" if answer.qp_step else "")
    return (f"allocation saturated ({how}: torque error {float(np.linalg.norm(res[3:])):.3g} "
            f"N m, force error {float(np.linalg.norm(res[:3])):.3g} N; "
            f"{', '.join(answer.active) or 'limits'}), margin {answer.margin:.3g}")


def _no_fast_path(n: int) -> Any:
    """A `tiltquad.allocation.pinv.FastPath` of the right types for a rotor set without a
    compiled layer 1 (the loop never reads it: every demand goes to the allocator)."""
    from ..allocation.pinv import FastPath

    matrix, rotors = np.zeros((3 * n + 12, 6)), np.zeros((0, 6))
    matrix.setflags(write=False)
    rotors.setflags(write=False)
    return FastPath(matrix, rotors, 3 * n, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0)


class QpAllocation:
    """The allocator's QP layers inside the compiled loop: a `tiltquad._native.Callback` that
    answers the demands layer 1 does not take (`tiltquad.sim.actuation.allocate`) with
    `tiltquad.allocation.Allocator.allocate`, from the arrays of the flight's
    `tiltquad.sim.actuation.AllocKernel`, and writes the answer back."""

    def __init__(self, allocator: Any, n: int) -> None:
        from ..allocation.pinv import FastPath  # noqa: F401  (the allocation package)
        from .actuation import ALLOC_STATE, AllocKernel, AllocLog

        self.allocator = allocator
        self.failed: frozenset[int] | None = None  # None: the allocator's default set
        self.previous: Any = None  # the last answer made here
        self.texts: dict[int, str] = {}  # step -> text of a saturation that began there
        self._n = n
        self._state = np.zeros(1, dtype=ALLOC_STATE)
        self._state["lift"] = int(getattr(allocator, "lift_floor", None) is not None)
        # Each field as a view of one element (faster to read and write than the record's).
        self._field = {name: self._state[name] for name in ALLOC_STATE.names}
        if not callable(getattr(allocator, "allocate", None)):
            raise TypeError(f"allocator must be a tiltquad.allocation.Allocator (or have its "
                            f"allocate method), got {type(allocator).__name__}")
        # Whether its allocate takes the loop's layer 1 (`Allocator.allocate`'s ``layer1``; a
        # subclass overriding allocate without it evaluates layer 1 itself).
        try:
            takes = "layer1" in inspect.signature(allocator.allocate).parameters
        except (TypeError, ValueError):
            takes = False
        self._takes_layer1 = takes
        self.callback = Callback(self._answer)
        self._kernel_cls, self._log_cls = AllocKernel, AllocLog
        self.kernel: Any = None

    def _fast_path(self, failed: frozenset[int] | None) -> Any:
        """The allocator's compiled layer 1 for ``failed`` (None without one)."""
        from ..allocation import HasFastPath

        if isinstance(self.allocator, HasFastPath):
            return self.allocator.fast_path(failed)
        return None

    def build(self, log: FlightLog) -> Any:
        """The `AllocKernel` of the flight, writing the allocation columns of ``log``."""
        n = self._n
        fast = self._fast_path(None)
        st = self._state
        st["use_fast"] = int(fast is not None)
        if fast is None:  # a placeholder of the same type, never read
            fast = _no_fast_path(n)
        rows = fast.matrix.shape[0]
        self.kernel = self._kernel_cls(
            fast=fast, state=st, prev=np.zeros(4 * n), cur=np.zeros(4 * n), big=np.zeros(rows),
            prev_big=np.zeros(rows), demand=np.zeros(6), prev_demand=np.zeros(6),
            achieved=np.zeros(6), residual=np.zeros(6), up=np.array([0.0, 0.0, 1.0]),
            rot=np.zeros((3, 3)),
            qp_fn=self.callback.address, flips=np.zeros((SATURATION_EVENTS_MAX, 3)),
            log=self._log_cls(log.alloc_margin, log.alloc_feasible, log.alloc_residual))
        return self.kernel

    def _kernel_answer(self) -> Any:
        """The `Allocation` of the last answer layer 1 made in the loop."""
        ak = self.kernel
        return self.allocator.answer_from_fast_path(
            self.failed, float(self._state[0]["margin"]), ak.prev_demand.copy(),
            ak.prev_big.copy(), ak.prev.copy())

    def previous_answer(self) -> Any:
        """The last answer, made here or in the loop (None before the first)."""
        f = self._field
        if not f["has_prev"][0]:
            return None
        return self._kernel_answer() if f["by_kernel"][0] else self.previous

    def set_failed(self, failed: frozenset[int]) -> None:
        """A new set of failed rotors from now on: the last answer is kept as an
        `Allocation` (it was made with the old set) and layer 1 switches to the new set."""
        self.previous = self.previous_answer()
        self._state["by_kernel"] = 0
        self.failed = failed
        fast = self._fast_path(failed)
        self._state["use_fast"] = int(fast is not None)
        if fast is None:
            fast = _no_fast_path(self._n)
        rows = fast.matrix.shape[0]
        self.kernel = self.kernel._replace(fast=fast, big=np.zeros(rows),
                                           prev_big=np.zeros(rows))

    def _answer(self, k: int) -> None:
        ak, n, f = self.kernel, self._n, self._field
        previous = self.previous_answer()
        up = ak.up.copy() if f["lift"][0] else None
        code = int(f["layer1"][0])
        if code < 0 or not self._takes_layer1:  # no layer 1 in the loop, or not taken
            answer = self.allocator.allocate(ak.demand.copy(), previous, self.failed, up=up)
        else:  # layer 1, evaluated by the loop: not made again
            layer1 = (code, float(f["layer1_value"][0]), ak.big.copy(), ak.cur.copy())
            answer = self.allocator.allocate(ak.demand.copy(), previous, self.failed, up=up,
                                             layer1=layer1)
        ak.cur[:n], ak.cur[n:2 * n] = answer.thrust, answer.rotor_speed
        ak.cur[2 * n:3 * n], ak.cur[3 * n:] = answer.servo, answer.push
        ak.achieved[:] = answer.achieved
        ak.residual[:] = answer.residual
        f["margin"][0] = answer.margin
        f["feasible"][0] = answer.feasible
        f["unmet"][0] = _UNMET.get(getattr(answer, "unmet", ""), 0)
        if not answer.feasible and not f["saturated"][0]:
            self.texts[k] = _saturation_text(answer)
        self.previous = answer


class _Timeline:
    """The steps at which something happens outside the loop (module docstring), in order."""

    def __init__(self, faults: FaultSchedule, dt: float, n: int, size: int,
                 excitation: bool, hook_every: float | None) -> None:
        self.n, self.size = n, size
        self.excitation, self.hook_every = excitation, hook_every
        self.actions: list[tuple[int, int, int, Any]] = []
        for i, f in enumerate(faults.faults):
            if isinstance(f, (RotorFailure, RotorDegradation, StuckJoint)):
                self.actions.append((_first_step(f.t, dt), 0, i, f))
            elif isinstance(f, Gust):
                self.actions.append((_first_step(f.t0, dt), 1, i, f))
                self.actions.append((_first_step(f.t1, dt), 2, i, f))
        self.actions = [a for a in self.actions if a[0] < n]
        heapq.heapify(self.actions)
        self.wrap = size  # the next step that starts a new ring block (>= n: never)

    def next_after(self, k: int) -> int:
        """The first step > k where something is due (n: none before the end)."""
        candidates = [self.n, (k // BLOCK + 1) * BLOCK]
        if self.actions:
            candidates.append(self.actions[0][0] if self.actions[0][0] > k else k + 1)
        if self.wrap < self.n:
            candidates.append(self.wrap if self.wrap > k else k + 1)
        if self.excitation:
            candidates.append((k - 1) // EXCITATION_EVERY * EXCITATION_EVERY + 1
                              + EXCITATION_EVERY if k >= 1 else 1)
        if self.hook_every:
            candidates.append(_next_hook(k, self.hook_every))
        return min(c for c in candidates if c > k)

    def due(self, k: int) -> list[tuple[int, Any]]:
        """The fault actions of step k, in order."""
        out = []
        while self.actions and self.actions[0][0] <= k:
            _, what, _, f = heapq.heappop(self.actions)
            out.append((what, f))
        return out


def simulate(
    plant: Plant,
    controller: Any,
    duration: float,
    *,
    reference: Reference = PAPER_REFERENCE,
    allocator: Any = None,
    seed: int = 0,
    plant_name: str | None = None,
    progress: Callable[[int], None] | None = None,
    faults: FaultSchedule | None = None,
    log_window: float | None = None,
    compiled: bool = True,
    hook: Callable[[Any, int], None] | None = None,
    hook_every: float = 1,
    governor: Any = None,
    detector: Any = None,
) -> FlightLog:
    """Fly ``controller`` on ``plant`` for ``duration`` s along ``reference``.

    With an ``allocator`` (`tiltquad.allocation.Allocator`) each body wrench is turned into
    servo and push angles and rotor speeds for an actuated plant (`tiltquad.plants.MujocoPlant`);
    without one the wrench goes to the plant as it is (the paper plant, or the MuJoCo plant's
    ideal-wrench mode). The controller's period must equal the plant's control period.

    Args:
        plant: a `tiltquad.plants.Plant` (`PaperPlant` or `MujocoPlant`).
        controller: any `tiltquad.control.Controller` (the built-in AFTNC and ANC of
            `tiltquad.control.make_controller`, or one of yours; docs/control.md).
        duration: s, at least one control period.
        reference: any `tiltquad.references.Reference` (a function of time); default the
            paper's.
        allocator: see above.
        seed: seed of the sensor noise (`tiltquad.faults.SensorNoise`), an integer >= 0;
            recorded in the log.
        plant_name: the plant's name in the log and metrics; default "mujoco" for an
            actuated plant, "paper" for a `PaperPlant`, else the plant's class name.
        progress: called with the number of steps done, every 1000 steps.
        faults: faults to inject (`tiltquad.faults`); each is logged as an event. Rotor
            failures are passed to the allocator (``failed=``) from their time on.
        log_window: keep only the last ``log_window`` s of rows (a ring buffer; memory bounded
            whatever the duration); ``FlightLog.stats`` still covers every row flown. None
            (default) keeps every row.
        compiled: run the control steps as long compiled runs between the timeline's steps
            (default); False runs the same compiled loop one step at a time (the same flight,
            slower: for checks).
        hook: called as ``hook(plant, k)`` before control step k for every k that is a
            `hook_step` (i, hook_every), i = 0, 1, ... (a renderer, a live plot, a logger of
            your own); the
            plant is at step k's state. It must not change the plant.
        hook_every: steps between hook calls, a number >= 1: an integer calls the hook at
            its multiples; a fraction spreads the calls evenly (1000/30 for 30 frames per
            simulated second at 1 kHz).
        governor: the reference governor (`tiltquad.resilience.governor`): a
            `tiltquad.resilience.GovernorSettings`, or True for the default settings; None (the
            default): none, the controller tracks the reference as it is. With a governor the
            log's ``eta_d`` and ``xi_d`` are the governed reference, its blends are in
            ``FlightLog.extra["governor"]`` ((N, 3): roll/pitch blend, yaw blend, descending)
            and its changes are events.
        detector: the fault detector (`tiltquad.resilience.detector`, MuJoCo plant and
            allocator only): a `tiltquad.resilience.DetectorSettings`, True for the defaults,
            or None (default: none). A rotor it declares lost is given to the allocator (and
            the governor) from the next step on; ``FlightLog.extra["detections"]`` lists
            (t, rotor, 1-based) and ``extra["detector"]`` (N, 2) its best loss estimate and
            residual per step.

    Returns:
        A `FlightLog` whose status says how the run ended (module docstring).

    Raises:
        TypeError: the controller does not follow the `tiltquad.control.Controller` protocol,
            the plant is not a `tiltquad.plants.Plant`, the reference is not callable.
        ValueError: a duration or log window that `log_rows` refuses (not positive, shorter
            than a control period, or a log too big for this machine's memory), different
            control periods, a negative or non-integer seed, an allocator without an actuated
            plant, a fault that does not apply to this plant or starts after the flight, a bad
            ``hook_every``, a governor or detector that is not settings/True/None, a detector
            without an allocator (the message names it). Nothing has run then.
        Exception: whatever a Python controller, the reference or the hook raised (the flight
            stops there).
    """
    check_controller(controller)
    if not isinstance(plant, Plant):
        raise TypeError(f"plant must be a tiltquad.plants.Plant (PaperPlant, MujocoPlant), got "
                        f"{type(plant).__name__}")
    if not math.isclose(controller.dt, plant.dt, rel_tol=1e-12):
        raise ValueError(
            f"controller period {controller.dt} s differs from the plant's {plant.dt} s"
        )
    dt = plant.dt
    steps, size = log_rows(duration, dt, log_window)
    n = steps + 1
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    actuated = isinstance(plant, ActuatedPlant)
    if plant_name is None:
        plant_name = ("mujoco" if actuated else "paper" if isinstance(plant, PaperPlant)
                      else type(plant).__name__)
    elif not isinstance(plant_name, str):
        raise ValueError(f"plant_name must be a string, got {plant_name!r}")
    if allocator is not None and not actuated:
        raise ValueError("an allocator needs a plant with actuators (the paper plant takes "
                         "wrenches)")
    if not callable(reference):
        raise TypeError(f"reference must be a tiltquad.references.Reference (a function of "
                        f"time), got {reference!r}")
    if hook is not None and not callable(hook):
        raise TypeError(f"hook must be callable as hook(plant, k), got {hook!r}")
    if isinstance(hook_every, bool) or not isinstance(hook_every, (int, float, np.integer,
                                                                   np.floating)) \
            or not math.isfinite(hook_every) or hook_every < 1:
        raise ValueError(f"hook_every must be a number of steps >= 1, got {hook_every!r}")
    hook_every = int(hook_every) if float(hook_every).is_integer() else float(hook_every)
    faults = faults if faults is not None else FaultSchedule()
    faults.check(plant, allocator, duration)
    from ..resilience import DetectorSettings, GovernorSettings

    if governor is True:
        governor = GovernorSettings()
    if governor is not None and not isinstance(governor, GovernorSettings):
        raise ValueError(f"governor must be a GovernorSettings, True or None, got {governor!r}")
    if detector is True:
        detector = DetectorSettings()
    if detector is not None and not isinstance(detector, DetectorSettings):
        raise ValueError(f"detector must be a DetectorSettings, True or None, got {detector!r}")
    if detector is not None and allocator is None:
        raise ValueError("a detector needs the MuJoCo plant and the allocator (it compares what "
                         "the rotors should give with what the vehicle does)")

    controller.reset()
    plant.reset()
    if actuated:
        plant.refresh()

    # The controller: compiled, or Python through callbacks.
    compiled_ctrl = isinstance(controller, CompiledController)
    widths = dict(controller.signal_widths) if compiled_ctrl else {}
    adapter = None
    if not compiled_ctrl:
        from ..control.protocol import LogsSignals

        if isinstance(controller, LogsSignals):
            widths = {str(k): int(v) for k, v in controller.signal_widths.items()}
    n_signals = sum(widths.values())
    scalars = np.zeros(1, dtype=L.LOOP_STATE)
    scalars["dt"] = dt
    scalars["pitch_limit"] = math.pi / 2 - SINGULARITY_MARGIN
    scalars["runaway"] = RUNAWAY_ERROR
    scalars["last"] = steps
    noise_spec = faults.noise
    scalars["noisy"] = int(noise_spec is not None)
    lk = L.LoopKernel(scalars=scalars, info=np.zeros(4, dtype=np.int64), sv=np.zeros(15),
                      seen=np.zeros(15), ref=np.zeros((BLOCK, 2, 3, 3)),
                      noise=np.zeros((BLOCK, 12)), wrench=np.zeros(6), achieved=np.zeros(6),
                      signals=np.full(n_signals, np.nan))
    if compiled_ctrl:
        ck = controller.kernel
    else:
        adapter = PythonAdapter(controller, lk, dt)
        ck = adapter.kernel()

    # The log.
    def rows(width: int | None = 3) -> np.ndarray:
        return np.full((size, width) if width else size, np.nan)

    log = FlightLog(controller=getattr(controller, "name", type(controller).__name__),
                    plant=plant_name, seed=int(seed), dt=dt, t=np.arange(size) * dt,
                    eta=rows(), eta_d=rows(), eta_dot=rows(), xi=rows(), xi_d=rows(),
                    xi_dot=rows(), force=rows(), torque=rows())
    signal_rows = np.full((size, n_signals), np.nan)
    columns = L.LogColumns(log.eta, log.eta_d, log.eta_dot, log.xi, log.xi_d, log.xi_dot,
                           log.force, log.torque, signal_rows)
    plog = None
    if actuated:
        from ..plants.kernels import MujocoLog

        nr = plant.geometry.n_rotors
        for name, width in (("quat", 4), ("servo", nr), ("push", nr), ("rotor_speed", nr),
                            ("thrust", nr), ("servo_command", nr), ("push_command", nr)):
            setattr(log, name, rows(width))
        plog = MujocoLog(log.quat, log.servo, log.push, log.thrust, log.rotor_speed,
                         log.servo_command, log.push_command)
    qp = None
    ak = None
    if allocator is not None:
        log.alloc_margin = rows(None)
        log.alloc_feasible = np.zeros(size, dtype=bool)
        log.alloc_residual = rows(6)
        qp = QpAllocation(allocator, plant.geometry.n_rotors)
        ak = qp.build(log)

    # The governor and the detector.
    told: set[int] = set()  # rotors the allocator is told failed (known or detected)
    detections: list[tuple[float, int]] = []
    floor_z = _floor_height(plant)
    gov = det = None
    gk = dk = None
    if governor is not None:
        from ..resilience.governor import Governor

        gov = Governor(governor, dt, size, _mission_probe(plant, allocator, reference,
                                                           governor, dt, lambda: told),
                       -math.inf if floor_z is None else floor_z + governor.floor_clearance)
        gk = gov.kernel
        log.governor = gk.log  # ring-ordered with the other columns (moved to extra)
    if detector is not None:
        from ..resilience.detector import Detector

        det = Detector(detector, plant, size)
        dk = det.kernel
        log.detector = dk.log

    # The timeline.
    excitation = isinstance(controller, ReportsExcitation)
    timeline = _Timeline(faults, dt, n, size, excitation, hook_every if hook else None)
    rng = None
    if noise_spec is not None:
        rng = np.random.default_rng([NOISE_STREAM, noise_spec.seed if noise_spec.seed
                                     is not None else seed])
        sigma = noise_spec.sigmas
        log.events.append((0.0, "WARN", f"fault: {noise_spec.describe()}"))
    stats = RunningStats()
    samples: list[tuple[float, float, int, float, int]] = []
    gusts: list[Gust] = []
    events = log.events
    callbacks: list[Callback] = list(adapter.callbacks) if adapter else []
    if qp is not None:
        callbacks.append(qp.callback)
    if gov is not None:
        callbacks.append(gov.callback)
    pk = plant.kernel

    def sample_excitation(step: int) -> None:
        e1, e2 = controller.excitation()
        samples.append((step * dt, e1.lambda_min, e1.rank, e2.lambda_min, e2.rank))

    def tell(text: str, t: float) -> None:
        """The allocator, the governor and the detector told the rotors in ``told``."""
        nonlocal ak
        failed = frozenset(told)
        qp.set_failed(failed)
        ak = qp.kernel
        if gov is not None:
            gov.fault()
        if det is not None:
            for i in failed:
                det.known(i)
        healthy = [i + 1 for i in range(plant.geometry.n_rotors) if i not in failed]
        events.append((t, "WARN", f"{text}; the allocator re-allocates over rotors "
                       f"{', '.join(map(str, healthy)) or 'none'}"))

    def detected(step: int) -> None:
        """The detector declared a rotor lost after step ``step``: told from the next step."""
        rotor = det.take_detection()
        if rotor is None or rotor in told:
            return
        t = (step + 1) * dt
        told.add(rotor)
        detections.append((t, rotor + 1))
        tell(f"detector: rotor {rotor + 1} lost its thrust (loss estimate "
             f"{float(det.kernel.estimate[rotor]):.2f} of its expected thrust)", t)

    def fire(k: int) -> None:
        s = scalars[0]
        if k == timeline.wrap and k > 0:
            stats.fold(log, size)
            s["base"] = k
            timeline.wrap = k + size
        for what, f in timeline.due(k):
            t = k * dt
            if isinstance(f, RotorFailure) and f.silent:
                plant.degrade_rotor(f.rotor - 1, 0.0)
                events.append((t, "WARN", f"fault: {f.describe()}"))
            elif isinstance(f, RotorFailure):
                plant.fail_rotor(f.rotor - 1)
                told.add(f.rotor - 1)
                tell(f"fault: {f.describe()}", t)
            elif isinstance(f, RotorDegradation):
                plant.degrade_rotor(f.rotor - 1, f.fraction)
                events.append((t, "WARN", f"fault: {f.describe()}"))
            elif isinstance(f, StuckJoint):
                angle = plant.stick_joint(f.joint)
                events.append((t, "WARN", f"fault: {f.describe()} at {angle:+.4f} rad "
                               "(the allocator is not told)"))
            elif what == 1:
                gusts.append(f)
                plant.set_external_force(np.sum([g.force for g in gusts], axis=0))
                events.append((t, "WARN", f"fault: {f.describe()}"))
            else:
                gusts.remove(f)
                plant.set_external_force(np.sum([g.force for g in gusts], axis=0)
                                         if gusts else (0.0, 0.0, 0.0))
                events.append((t, "INFO", f"gust ({', '.join(f'{v:g}' for v in f.force)}) N "
                               "ended"))
        if k % BLOCK == 0:
            count = min(BLOCK, n - k)
            lk.ref[:count] = sample_block(reference, (k + np.arange(count)) * dt)
            if rng is not None:
                lk.noise[:] = rng.standard_normal((BLOCK, 12)) * sigma
            s["block0"] = k
        if excitation and k >= 1 and (k - 1) % EXCITATION_EVERY == 0:
            sample_excitation(k - 1)
        if progress is not None and k > 0 and k % 1000 == 0:
            progress(k)
        if hook is not None and _is_hook_step(k, hook_every):
            hook(plant, k)

    status, message = "completed", ""
    k, code = 0, L.CONTINUE
    _fly = BoundKernel(L.fly)  # this flight's argument types
    _fly(0, 0, pk, ck, ak, gk, dk, lk, columns, plog)  # compiled or loaded, not timed
    start = time.perf_counter()
    with threadpool_limits(1):  # tiny linear algebra: BLAS threads only add latency
        while True:
            fire(k)
            k1 = min(timeline.next_after(k), n)
            if compiled:
                code = _fly(k, k1, pk, ck, ak, gk, dk, lk, columns, plog)
            else:
                for kk in range(k, k1):
                    code = _fly(kk, kk + 1, pk, ck, ak, gk, dk, lk, columns, plog)
                    if code != L.CONTINUE:
                        break
            if code == L.DETECTED:  # step info[1] done: tell, go on from the next one
                step = int(lk.info[1])
                detected(step)
                k = step + 1
                continue
            if code != L.CONTINUE:
                break
            k = k1
    wall = time.perf_counter() - start
    k = int(lk.info[1])
    t_stop = k * dt
    for cb in callbacks:
        cb.raise_pending()  # a Python controller or the allocator raised: so does the flight
    if code == L.LAST:
        status = "completed"
    elif code in (L.NON_FINITE, L.RUNAWAY, L.SINGULAR):
        status, message = _stop(code, float(scalars[0]["value"]), t_stop)
    elif code == L.FLOOR:
        status, message = "floor", f"the vehicle touched the floor at t = {t_stop:.3f} s"
    elif code == L.PLANT_FAILED:
        status, message = "diverged", str(plant.physics_failure(int(lk.info[2])))
    elif code == L.COMMAND_REFUSED:
        status, message = "diverged", f"a non-finite command was refused at t = {t_stop:.3f} s"
    if excitation and k % EXCITATION_EVERY == 0 and (not samples or samples[-1][0] < t_stop):
        sample_excitation(k)
    log.wall_s = wall
    base = int(scalars[0]["base"])
    kept = k - base + 1
    stats.fold(log, kept)
    log.signals = _signal_views(widths, signal_rows)
    finish_rows(log, k, kept, base, size, dt)
    for name in ("governor", "detector"):  # ring-ordered by finish_rows with the rest
        if name in vars(log):
            log.extra[name] = vars(log).pop(name)
    rotor_faults = [f for f in faults.faults if isinstance(f, (RotorFailure, RotorDegradation))]
    log.extra["faults"] = [
        {"kind": "degradation" if isinstance(f, RotorDegradation) else
         "silent" if f.silent else "failure", "rotor": f.rotor, "t": f.t,
         "fraction": f.fraction if isinstance(f, RotorDegradation) else 0.0}
        for f in rotor_faults if f.t <= t_stop]
    log.extra["detections"] = detections
    log.extra["floor_z"] = floor_z
    if det is not None and (partial := det.degradation(dt)) is not None:
        t_p, rotor, fraction = partial
        log.events.append((t_p, "WARN", f"detector: rotor {rotor + 1} gives about "
                           f"{fraction:.2f} of its expected thrust (a partial loss, left to the "
                           "controller's adaptation)"))
    if gov is not None:
        log.events.extend(gov.events(dt))
    if det is not None or gov is not None:
        log.events.sort(key=lambda e: e[0])
    if samples:
        exc = np.array(samples)
        keep = exc[:, 0] >= log.t[0] - 0.5 * dt
        exc = exc[keep]
        log.exc_t, log.p1_lambda_min, log.p2_lambda_min = exc[:, 0], exc[:, 1], exc[:, 3]
        log.p1_rank, log.p2_rank = exc[:, 2].astype(int), exc[:, 4].astype(int)
    if actuated:
        if allocator is not None:  # A f of the measured gimbal angles and actual thrusts
            from ..model import wrenches_from_angles

            log.wrench_achieved = wrenches_from_angles(plant.geometry, log.servo, log.push,
                                                       log.thrust)
        else:  # ideal-wrench mode: the wrench applied is the one commanded
            log.wrench_achieved = np.hstack([log.force, log.torque])
    if all(name in log.signals for name in ("alpha1", "alpha1_dot", "alpha2_dot")):
        log.signals["f13_true"] = true_f13(log.t, log.eta, log.eta_dot, log.alpha1,
                                           log.alpha1_dot, plant.params, plant.uncertainty)
        log.signals["f2_true"] = true_f2(log.t, log.xi_dot, log.alpha2_dot, plant.params,
                                         plant.uncertainty)
    log.status, log.message = status, message
    log.stats = stats.result(k + 1, log.t.size)
    if qp is not None:
        _saturation_events(log, qp, dt)
    report_non_finite(log)
    log.events.append((log.duration_s, "INFO" if status == "completed" else "ERROR",
                       f"exit: {status}" + (f" ({message})" if message else "")))
    return log


def _floor_height(plant: Plant) -> float | None:
    """The height of the plant's floor (a horizontal floor plane), m; None without one."""
    planes = getattr(getattr(plant, "kernel", None), "planes", None)
    if planes is None or not len(planes):
        return None
    up = [row for row in np.asarray(planes) if abs(row[2] - 1.0) < 1e-9]
    return float(max(row[3] for row in up)) if up else None


#: Sample spacing of the governor's release probe over its horizon, s.
PROBE_SPACING = 0.1


def _mission_probe(plant: Plant, allocator: Any, reference: Reference, settings: Any,
                   dt: float, failed: Callable[[], set[int]]) -> Callable[[int], bool]:
    """The governor's release probe: whether the mission reference's inverse-dynamics wrench
    (`tiltquad.allocation.paper_reference_wrenches`, Tables 1-2 damping) is attainable with
    the rotors failed now at every `PROBE_SPACING` s of the next ``probe_horizon`` s (always
    True without an allocator)."""
    if allocator is None or not isinstance(plant, ActuatedPlant):
        return lambda k: True
    from ..allocation import paper_reference_wrenches

    offsets = np.arange(0.0, settings.probe_horizon + 1e-9, PROBE_SPACING)

    def probe(k: int) -> bool:
        wrenches = paper_reference_wrenches(plant.model, k * dt + offsets, reference=reference)
        down = frozenset(failed())
        return all(allocator.allocate(w, failed=down).feasible for w in wrenches)

    return probe


def _signal_views(widths: dict[str, int], rows: np.ndarray) -> dict[str, np.ndarray]:
    out, i = {}, 0
    for name, width in widths.items():
        out[name] = rows[:, i] if width == 1 else rows[:, i:i + width]
        i += width
    return out


def _saturation_events(log: FlightLog, qp: QpAllocation, dt: float) -> None:
    """The allocation's verdict changes as events (in time order with the others), the count
    of those not listed, and the summary of the saturated steps."""
    st = qp.kernel.state[0]
    changes = int(st["changes"])
    flips = qp.kernel.flips[:min(changes, SATURATION_EVENTS_MAX)]
    events = []
    for k, saturated, margin in flips.tolist():
        k = int(round(k))
        if saturated:
            text = qp.texts.get(k, f"allocation saturated, margin {margin:.3g}")
            events.append((k * dt, "WARN", text))
        else:
            events.append((k * dt, "INFO", f"allocation feasible again, margin {margin:.3g}"))
    merged = sorted(log.events + events, key=lambda e: e[0])  # stable: faults first
    log.events[:] = merged
    if changes > SATURATION_EVENTS_MAX:
        log.events.append((log.duration_s, "INFO", f"{changes - SATURATION_EVENTS_MAX} more "
                           "allocation saturation changes not listed"))
    if log.stats.get("saturated_steps"):
        s = log.stats
        floor = getattr(qp.allocator, "lift_floor", None) is not None
        log.events.append((log.duration_s, "INFO", (
            f"allocation saturated in {s['saturated_steps']} of {s['rows_flown']} steps; "
            f"largest torque error {s['torque_error_max']:.3g} N m, largest force error "
            f"{s['force_error_max']:.3g} N (the allocator gives "
            + ("a lift floor, then the torque (the attitude), priority over the rest of the "
               "force)" if floor else "the torque, i.e. the attitude, priority over the force)"))))


def _stop(code: int, value: float, t: float) -> tuple[str, str]:
    """Status and message of an exit check at time t (s)."""
    if code == L.NON_FINITE:
        return "diverged", f"non-finite state or command at t = {t:.3f} s"
    if code == L.SINGULAR:
        where = (f"within {SINGULARITY_MARGIN} rad of" if abs(value) < math.pi / 2
                 else "past")  # (crossed within one step)
        return "singularity", (
            f"pitch {value:+.3f} rad {where} the Euler singularity at +-pi/2, t = {t:.3f} s")
    return "diverged", f"tracking error {value:.3g} beyond {RUNAWAY_ERROR} at t = {t:.3f} s"
