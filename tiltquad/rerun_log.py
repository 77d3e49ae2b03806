"""Rerun flight logs: a whole `FlightLog` written to an ``.rrd`` file in one pass, and a headless
summary read back from one (``tiltquad inspect F.rrd``).

Writing uses ``send_columns`` only (one call per entity for the whole flight, far cheaper
than per-step ``rr.log``: docs/rerun.md). Times are integer nanoseconds on the duration timeline
``sim_time`` (t = k dt) and the control step k on the sequence timeline ``step``. The file is
written to a temporary file beside the target and renamed onto it, so a failed write leaves an
existing file untouched.

What is logged where (docs/rerun.md has the full table):

* ``/plots/...`` time series, one row per logged control step (excitation: one row per
  ``exc_t`` sample), each with static ``SeriesLines`` names and colours; all-NaN series (the
  leakage norms and excitation of ANC, MuJoCo-only fields of the paper plant) are left out.
* ``/world`` the 3D scene, z up, decimated to `SCENE_RATE_HZ`: ``/world/bodies/{body}`` the
  compiled MuJoCo model's bodies, posed by ``mj_kinematics`` from the logged state (free joint
  and gimbal angles), each with its drawn geoms (type, size, colour as MuJoCo draws them) as
  static shapes; ``/world/vehicle`` the core body pose (ξ, orientation) and
  ``/world/vehicle/rotor{i}`` (i = 1..4) each rotor frame, with a thrust arrow; the reference
  and flown paths as static line strips. The floor plane is the 3D view's grid.
* ``/video`` (with a recorded video, `tiltquad.video`): the camera's H.264 frames as a
  ``VideoStream`` on the same timelines.
* ``/events`` a text log of ``log.events`` plus the exit status.
* the recording property ``flight`` (controller, plant, seed, dt, status, message, and the
  JSON of the run's `tiltquad.config.RunConfig` as ``config``: ``tiltquad fly --config``).
* a default blueprint: the 3D scene (and the video beside it) and the events beside tabs of
  time-series views.
"""

from __future__ import annotations

import math
import os
import uuid
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .io import atomic_path

if TYPE_CHECKING:  # Rerun is imported by the functions that write (tiltquad.model: mujoco,
    # tiltquad.sim: numba, only for their types)
    import mujoco
    import rerun as rr
    import rerun.blueprint as rrb

    from .model import RotorGeometry
    from .sim import FlightLog
    from .video import EncodedVideo

__all__ = [
    "write_rrd",
    "summarise_rrd",
    "format_summary",
    "read_series",
    "rotor_quaternions",
    "body_poses",
    "TIMELINE",
    "STEP_TIMELINE",
    "SCENE_RATE_HZ",
    "PATH_POINTS_MAX",
    "THRUST_ARROW_SCALE",
    "AXES_ETA",
    "AXES_XI",
    "WRENCH_AXES",
    "ERROR_ETA",
    "ERROR_XI",
    "EVENTS",
    "WORLD",
    "VEHICLE",
    "BODIES",
    "VIDEO",
    "TRACKING_SERIES",
]

TIMELINE = "sim_time"
"""Duration timeline: simulated time t = k dt, integer nanoseconds."""
STEP_TIMELINE = "step"
"""Sequence timeline: control step k."""
SCENE_RATE_HZ = 50.0
"""Rate (Hz) at which the 3D transforms and thrust arrows are logged (the series: every step)."""
PATH_POINTS_MAX = 2000
"""Largest number of points in the static reference and flown paths."""
THRUST_ARROW_SCALE = 0.02
"""Length of a thrust arrow per newton of thrust, m/N."""
GRID_SPACING = 0.5
"""Spacing of the 3D view's grid drawn on the model's floor plane, m."""

AXES_ETA = ("phi", "theta", "psi")
AXES_XI = ("x", "y", "z")
WRENCH_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")
ERROR_ETA = "/plots/errors/eta"
ERROR_XI = "/plots/errors/xi"
EVENTS = "/events"
WORLD = "/world"
VEHICLE = "/world/vehicle"
BODIES = "/world/bodies"
VIDEO = "/video"
#: The tracking series: one row per logged control step, [actual, desired] each.
TRACKING_SERIES = tuple(f"/plots/attitude/{a}" for a in AXES_ETA) + tuple(
    f"/plots/position/{a}" for a in AXES_XI
)
#: Window (s) at the end of the flight over which `summarise_rrd` gives RMS errors.
RMS_WINDOW_S = 15.0

_AXIS_COLORS = [(220, 50, 47), (60, 160, 60), (38, 110, 210)]  # x / phi red, y green, z blue
_ROTOR_COLORS = [(230, 120, 20), (150, 60, 200), (20, 170, 170), (200, 160, 20)]
_ACTUAL, _DESIRED, _TRUE = (31, 119, 180), (140, 140, 140), (214, 39, 40)
_TEAL = (20, 150, 140)
_LEVELS = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")


# --------------------------------------------------------------------------------------------
# Writing


def write_rrd(
    log: FlightLog,
    path: str | os.PathLike[str],
    geometry: RotorGeometry | None = None,
    *,
    model: mujoco.MjModel | None = None,
    video: EncodedVideo | None = None,
    application_id: str = "tiltquad",
    config: str | None = None,
) -> None:
    """Write the whole flight ``log`` to the Rerun file ``path`` in one pass.

    Args:
        log: the flight (N rows, one per control step; see `FlightLog` for shapes and units).
            MuJoCo-only fields that are None are left out; so are all-NaN series.
        path: the ``.rrd`` file to write. Written atomically: on any error an existing file at
            ``path`` is left as it was and no temporary file remains.
        geometry: rotor pivots and arm frames of the rotor frames and thrust arrows; default:
            ``rotor_geometry(model)``.
        model: the compiled MuJoCo model whose bodies and geoms are drawn, posed from the
            logged state (``plant.render_model`` of a MuJoCo flight: the complete model, not
            the physics-only twin); default the package's scene
            (``load_model(scene=True)``). It must hold the vehicle (body ``tiltquad`` on a
            free joint, hinges ``servo{i}`` and ``push{i}``).
        video: the encoded frames of a video recorded during the flight
            (`tiltquad.video.VideoRecorder` with ``keep_samples``; its ``encoded``), logged as
            a video stream at ``/video``; None (default) logs no video.
        application_id: the Rerun application id.
        config: the JSON document of the run's `tiltquad.config.RunConfig` (``tiltquad fly
            --config`` replays it), kept as the field ``config`` of the recording property
            ``flight``; None: none.

    Raises:
        ValueError: a field of ``log`` has the wrong shape, ``t`` is not finite and increasing,
            an event is not (t, level, text), the model is not a tiltquad model, or ``video``
            does not fit the log (the message names the field).
    """
    import rerun as rr

    from .model import load_model

    _check_log(log)
    if model is None:
        model = load_model(scene=True)
    scene = _ModelScene(model)
    if geometry is None:
        geometry = scene.geometry
    _check_geometry(geometry)
    if video is not None:
        _check_video(video, log)
    plan = _plan(log, geometry, scene, video)
    plan["config"] = config
    blueprint = _blueprint(plan)
    with atomic_path(path, suffix=".rrd") as tmp:
        rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
        try:
            rec.save(tmp, default_blueprint=blueprint)
            _send(rec, plan)
            rec.flush()
        finally:
            rec.disconnect()


def _check_log(log: FlightLog) -> None:
    """Raise ValueError naming the first field of ``log`` with a wrong shape or value."""
    t = np.asarray(log.t)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"FlightLog.t must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("FlightLog.t must be finite and strictly increasing")
    if not (math.isfinite(log.dt) and log.dt > 0):
        raise ValueError(f"FlightLog.dt must be a positive number of seconds, got {log.dt!r}")
    n = t.size
    shapes: dict[str, tuple[int, ...]] = {
        name: (n, 3) for name in ("eta", "eta_d", "xi", "xi_d", "force", "torque")
    }
    ne = np.asarray(log.exc_t).shape
    if len(ne) != 1:
        raise ValueError(f"FlightLog.exc_t must be 1-D, got shape {ne}")
    shapes.update({name: ne for name in ("p1_lambda_min", "p1_rank", "p2_lambda_min",
                                          "p2_rank")})
    optional = {"quat": (n, 4), "servo": (n, 4), "push": (n, 4), "rotor_speed": (n, 4),
                "thrust": (n, 4), "wrench_achieved": (n, 6), "alloc_margin": (n,),
                "alloc_feasible": (n,)}
    # The controller's signals: None when the controller does not log them.
    optional.update({name: (n, 3) for name in ("f13_hat", "f13_true", "f2_hat", "f2_true")})
    optional.update({name: (n,) for name in ("w_c_norm", "w_b_norm", "l1_norm", "l2_norm")})
    for name, shape in (shapes | optional).items():
        value = getattr(log, name)
        if value is None and name in optional:
            continue
        got = np.shape(value)
        if got != shape:
            raise ValueError(f"FlightLog.{name} must have shape {shape}, got {got}")
        if not np.issubdtype(np.asarray(value).dtype, np.number) and not np.issubdtype(
            np.asarray(value).dtype, np.bool_
        ):
            raise ValueError(f"FlightLog.{name} must be numeric, got {np.asarray(value).dtype}")
    if (log.servo is None) != (log.push is None):
        raise ValueError("FlightLog.servo and FlightLog.push must be given together")
    for i, event in enumerate(log.events):
        ok = (
            isinstance(event, (tuple, list))
            and len(event) == 3
            and isinstance(event[0], (int, float, np.number))
            and math.isfinite(float(event[0]))
            and isinstance(event[1], str)
            and isinstance(event[2], str)
        )
        if not ok:
            raise ValueError(f"FlightLog.events[{i}] must be (t, level, text), got {event!r}")


def _check_geometry(geometry: RotorGeometry) -> None:
    n = np.shape(geometry.position)[0]
    if np.shape(geometry.position) != (n, 3) or np.shape(geometry.arm_rotation) != (n, 3, 3):
        raise ValueError(
            "RotorGeometry.position must be (n, 3) and arm_rotation (n, 3, 3), got "
            f"{np.shape(geometry.position)} and {np.shape(geometry.arm_rotation)}"
        )


def _check_video(video: EncodedVideo, log: FlightLog) -> None:
    """Raise ValueError naming the first field of ``video`` that does not fit ``log``."""
    n = len(video.samples)
    steps = np.asarray(video.steps)
    if n == 0:
        raise ValueError("video has no frames")
    if steps.shape != (n,) or not np.issubdtype(steps.dtype, np.integer):
        raise ValueError(f"video.steps must be {n} integers (one per sample), got shape "
                         f"{steps.shape} of {steps.dtype}")
    if np.any(np.diff(steps) <= 0) or steps[0] < 0:
        raise ValueError("video.steps must be non-negative and strictly increasing")
    if np.shape(video.keyframes) != (n,):
        raise ValueError(f"video.keyframes must have shape ({n},), got "
                         f"{np.shape(video.keyframes)}")
    if not all(isinstance(b, (bytes, bytearray, memoryview)) and len(b) for b in video.samples):
        raise ValueError("video.samples must be non-empty bytes, one H.264 access unit each")
    if video.codec != "H264":
        raise ValueError(f"video.codec must be 'H264', got {video.codec!r}")
    if not math.isclose(float(video.dt), float(log.dt), rel_tol=1e-9):
        raise ValueError(f"video.dt {video.dt!r} s differs from the log's dt {log.dt!r} s")


class _ModelScene:
    """What the 3D scene draws of a compiled MuJoCo model: the geoms MuJoCo's visualiser draws
    with its default options (their type, size, colour and pose in their body), the bodies
    they hang on, the floor plane, and the qpos addresses of the logged state."""

    def __init__(self, model: mujoco.MjModel) -> None:
        import mujoco

        from .model import CORE_BODY, rotor_geometry

        self.model = model
        self.geometry = rotor_geometry(model)  # raises ValueError for a non-tiltquad model
        core = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, CORE_BODY)
        jnt = int(model.body_jntadr[core])
        if jnt < 0 or model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"model body {CORE_BODY!r} has no free joint")
        self.free_adr = int(model.jnt_qposadr[jnt])
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        # MuJoCo's own choice of what to draw and in which colour (materials applied).
        vscene = mujoco.MjvScene(model, maxgeom=model.ngeom + 100)
        mujoco.mjv_updateScene(model, data, mujoco.MjvOption(), mujoco.MjvPerturb(),
                               mujoco.MjvCamera(), mujoco.mjtCatBit.mjCAT_ALL, vscene)
        rgba: dict[int, np.ndarray] = {}
        for i in range(vscene.ngeom):
            g = vscene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.rgba[3] > 0:
                rgba[int(g.objid)] = np.array(g.rgba, dtype=np.float64)
        gt = mujoco.mjtGeom
        shapes = {gt.mjGEOM_BOX, gt.mjGEOM_SPHERE, gt.mjGEOM_ELLIPSOID, gt.mjGEOM_CAPSULE,
                  gt.mjGEOM_CYLINDER, gt.mjGEOM_MESH}
        self.floor: tuple[np.ndarray, float] | None = None
        self.geoms: list[tuple[int, str, int]] = []  # (geom id, entity path, body id)
        bodies: set[int] = set()
        for g in sorted(rgba):
            kind = int(model.geom_type[g])
            if kind == gt.mjGEOM_PLANE:
                if self.floor is None:
                    normal = data.geom_xmat[g].reshape(3, 3)[:, 2].copy()
                    self.floor = (normal, float(normal @ data.geom_xpos[g]))
                continue
            if kind not in shapes:  # height fields, SDFs: not drawn
                continue
            body = int(model.geom_bodyid[g])
            bodies.add(body)
            self.geoms.append((g, f"{self.body_path(body)}/{_name(model, 'geom', g)}", body))
        # Bodies that move get a pose per scene row; bodies welded to the world a static one.
        self.moving = [b for b in sorted(bodies) if b != 0 and model.body_weldid[b] != 0]
        self.fixed = [b for b in sorted(bodies) if b not in self.moving]
        self.rgba = rgba
        self.static_pos = data.xpos.copy()
        self.static_quat = data.xquat.copy()

    def body_path(self, body: int) -> str:
        return f"{BODIES}/{_name(self.model, 'body', body)}"

    def qpos(self, pos: np.ndarray, quat: np.ndarray, servo: np.ndarray | None,
             push: np.ndarray | None) -> np.ndarray:
        """qpos rows (M, nq): the model's qpos0 with the free joint at ``pos`` (M, 3) and
        ``quat`` (M, 4, w x y z) and the hinges at ``servo``, ``push`` (M, n) if given."""
        q = np.tile(np.asarray(self.model.qpos0, dtype=np.float64), (len(pos), 1))
        q[:, self.free_adr:self.free_adr + 3] = pos
        q[:, self.free_adr + 3:self.free_adr + 7] = quat
        if servo is not None:
            q[:, self.geometry.servo_qposadr] = servo
            q[:, self.geometry.push_qposadr] = push
        return q

    def poses(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World poses of every body for each qpos row: positions (M, nbody, 3) and
        quaternions (M, nbody, 4, w x y z), by ``mj_kinematics``."""
        import mujoco

        m = self.model
        d = mujoco.MjData(m)
        pos = np.empty((len(qpos), m.nbody, 3))
        quat = np.empty((len(qpos), m.nbody, 4))
        for i, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            pos[i] = d.xpos
            quat[i] = d.xquat
        return pos, quat


def _name(model: mujoco.MjModel, kind: str, i: int) -> str:
    """The entity path part for MuJoCo object ``i`` of ``kind`` ("body", "geom"): its name,
    or for an unnamed one the geom type (or "body") and the id, e.g. ``capsule8``."""
    import mujoco
    import rerun as rr

    obj = mujoco.mjtObj.mjOBJ_BODY if kind == "body" else mujoco.mjtObj.mjOBJ_GEOM
    name = mujoco.mj_id2name(model, obj, i)
    if name:
        return rr.escape_entity_path_part(name)
    if kind == "geom":
        return f"{mujoco.mjtGeom(int(model.geom_type[i])).name.removeprefix('mjGEOM_').lower()}{i}"
    return f"{kind}{i}"


def _log_quat(log: FlightLog, rows: np.ndarray) -> np.ndarray:
    """Core body orientation (w, x, y, z) at ``rows``: MuJoCo's ``quat``, or on the paper
    plant ``frames.euler_to_quat(eta)``; NaN where it is not finite."""
    from . import frames  # (numba: only to write)

    if log.quat is not None:
        return np.asarray(log.quat, dtype=np.float64)[rows]
    eta = np.asarray(log.eta, dtype=np.float64)[rows]
    finite = np.all(np.isfinite(eta), axis=1)
    quat = np.full((rows.size, 4), np.nan)
    if finite.any():
        quat[finite] = frames.euler_to_quat(eta[finite])
    return quat


def body_poses(model: mujoco.MjModel, log: FlightLog,
               rows: Sequence[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses of the bodies of ``model`` at logged ``rows`` of ``log``, as the 3D scene
    of `write_rrd` draws them: qpos = the model's qpos0 with the free joint of body
    ``tiltquad`` at (ξ, orientation) and the hinges ``servo{i}``, ``push{i}`` at the logged
    angles (zero tilt without them), then ``mujoco.mj_kinematics``.

    Args:
        model: a compiled tiltquad model (the one the flight rendered or flew).
        log: the flight.
        rows: M row indices of ``log`` whose pose is finite.

    Returns:
        (pos, quat): positions (M, nbody, 3), m, and unit quaternions (M, nbody, 4), w x y z,
        body frame to world, for every body of the model (MuJoCo's ``xpos``, ``xquat``).
    """
    rows = np.asarray(rows, dtype=np.int64)
    scene = _ModelScene(model)
    quat = _log_quat(log, rows)
    quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    servo = None if log.servo is None else np.asarray(log.servo, dtype=np.float64)[rows]
    push = None if log.push is None else np.asarray(log.push, dtype=np.float64)[rows]
    qpos = scene.qpos(np.asarray(log.xi, dtype=np.float64)[rows], quat, servo, push)
    return scene.poses(qpos)


def _time_ns(t: np.ndarray) -> np.ndarray:
    """Seconds -> integer nanoseconds (int64), rounded."""
    return np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)


class _Series:
    """One time-series entity: values (rows, K) on the given rows of a time base."""

    def __init__(self, path: str, values: np.ndarray, names: Sequence[str],
                 colors: Sequence[tuple[int, int, int]], base: str = "step") -> None:
        values = np.asarray(values, dtype=np.float64)
        self.path = path
        self.values = values[:, None] if values.ndim == 1 else values
        self.names = list(names)
        self.colors = list(colors)
        self.base = base  # "step": one row per control step; "exc": per excitation sample


def _plan(log: FlightLog, geometry: RotorGeometry, scene: _ModelScene,
          video: EncodedVideo | None) -> dict[str, Any]:
    """Everything to send, as arrays, before the file is opened."""
    n = log.t.size
    t_ns = _time_ns(log.t)
    step = np.round(np.asarray(log.t) / log.dt).astype(np.int64)
    series: list[_Series] = []

    def add(path, values, names, colors, base="step"):
        values = np.asarray(values, dtype=np.float64)
        if values.size and np.isfinite(values).any():
            series.append(_Series(path, values, names, colors, base))

    sym_eta = ("φ", "θ", "ψ")
    for i, (axis, sym) in enumerate(zip(AXES_ETA, sym_eta)):
        add(f"/plots/attitude/{axis}", np.column_stack([log.eta[:, i], log.eta_d[:, i]]),
            [f"{sym} (rad)", f"{sym}_d (rad)"], [_ACTUAL, _DESIRED])
    for i, axis in enumerate(AXES_XI):
        add(f"/plots/position/{axis}", np.column_stack([log.xi[:, i], log.xi_d[:, i]]),
            [f"{axis} (m)", f"{axis}_d (m)"], [_ACTUAL, _DESIRED])
    add(ERROR_ETA, log.eta - log.eta_d, [f"{s} − {s}_d (rad)" for s in sym_eta], _AXIS_COLORS)
    add(ERROR_XI, log.xi - log.xi_d, [f"{a} − {a}_d (m)" for a in AXES_XI], _AXIS_COLORS)
    for name, label, color in (("w_c_norm", "‖Ŵ_c‖", _AXIS_COLORS[0]),
                               ("w_b_norm", "‖Ŵ_b‖", _AXIS_COLORS[1]),
                               ("l1_norm", "‖L1‖", _AXIS_COLORS[2]),
                               ("l2_norm", "‖L2‖", _ROTOR_COLORS[1])):
        if getattr(log, name) is not None:
            add(f"/plots/nn/{name}", getattr(log, name), [label], [color])

    exc_ok = np.isfinite(np.asarray(log.exc_t, dtype=np.float64))
    exc_t = np.asarray(log.exc_t, dtype=np.float64)[exc_ok]
    lam = np.column_stack([log.p1_lambda_min, log.p2_lambda_min]).astype(np.float64)[exc_ok]
    rank = np.column_stack([log.p1_rank, log.p2_rank]).astype(np.float64)[exc_ok]
    rank[rank < 0] = np.nan  # -1: no P (ANC)
    add("/plots/excitation/lambda_min", lam, ["λ_min(P1)", "λ_min(P2)"],
        [_AXIS_COLORS[0], _AXIS_COLORS[2]], base="exc")
    add("/plots/excitation/rank", rank, ["rank(P1)", "rank(P2)"],
        [_AXIS_COLORS[0], _AXIS_COLORS[2]], base="exc")

    def pair(est, true, i):
        nan = np.full(n, np.nan)
        return np.column_stack([nan if est is None else est[:, i],
                                nan if true is None else true[:, i]])

    if log.f13_hat is not None or log.f13_true is not None:
        for i, (axis, sym) in enumerate(zip(AXES_ETA, sym_eta)):
            add(f"/plots/estimates/f13/{axis}", pair(log.f13_hat, log.f13_true, i),
                [f"F13_{sym} estimate (N m)", f"F13_{sym} true (N m)"], [_ACTUAL, _TRUE])
    if log.f2_hat is not None or log.f2_true is not None:
        for i, axis in enumerate(AXES_XI):
            add(f"/plots/estimates/f2/{axis}", pair(log.f2_hat, log.f2_true, i),
                [f"F2_{axis} estimate (m/s²)", f"F2_{axis} true (m/s²)"], [_ACTUAL, _TRUE])

    demanded = np.column_stack([log.force, log.torque])
    units = ("N", "N", "N", "N m", "N m", "N m")
    for i, (axis, unit) in enumerate(zip(WRENCH_AXES, units)):
        if log.wrench_achieved is None:
            add(f"/plots/wrench/{axis}", demanded[:, i], [f"{axis} demanded ({unit})"],
                [_ACTUAL])
        else:
            add(f"/plots/wrench/{axis}",
                np.column_stack([demanded[:, i], log.wrench_achieved[:, i]]),
                [f"{axis} demanded ({unit})", f"{axis} achieved ({unit})"], [_ACTUAL, _TRUE])

    rotors = range(1, 5)
    for name, label, unit in (("servo", "servo α", "rad"), ("push", "push β", "rad"),
                              ("rotor_speed", "ω", "rad/s"), ("thrust", "T", "N")):
        value = getattr(log, name)
        if value is not None:
            add(f"/plots/actuators/{name}", value, [f"{label}{i} ({unit})" for i in rotors],
                _ROTOR_COLORS)
    if log.alloc_margin is not None:
        add("/plots/allocation/margin", log.alloc_margin, ["allocation margin (T_max)"], [_TEAL])
    if log.alloc_feasible is not None:
        add("/plots/allocation/feasible", np.asarray(log.alloc_feasible, dtype=np.float64),
            ["feasible (1 = yes)"], [_TEAL])

    # 3D scene, decimated to SCENE_RATE_HZ; rows with a non-finite pose are left out.
    stride = max(1, int(round(1.0 / (SCENE_RATE_HZ * log.dt))))
    idx = np.arange(0, n, stride)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    quat = _log_quat(log, idx)
    pos = np.asarray(log.xi, dtype=np.float64)[idx]
    ok = np.all(np.isfinite(quat), axis=1) & np.all(np.isfinite(pos), axis=1)
    ok &= np.linalg.norm(np.nan_to_num(quat), axis=1) > 0
    rotor_q = servo = push = None
    if log.servo is not None:
        servo = np.asarray(log.servo, dtype=np.float64)[idx]
        push = np.asarray(log.push, dtype=np.float64)[idx]
        ok &= np.all(np.isfinite(servo), axis=1) & np.all(np.isfinite(push), axis=1)
        servo, push = servo[ok], push[ok]
        rotor_q = rotor_quaternions(geometry, servo, push)
    thrust = None
    if log.thrust is not None:
        thrust = np.nan_to_num(np.asarray(log.thrust, dtype=np.float64)[idx][ok])
    idx, quat, pos = idx[ok], quat[ok], pos[ok]
    quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    body_pos, body_quat = scene.poses(scene.qpos(pos, quat, servo, push))

    events = sorted(((float(t), str(level).upper(), str(text)) for t, level, text in log.events),
                    key=lambda e: e[0])
    aliases = {"WARNING": "WARN", "FATAL": "CRITICAL"}
    events = [(t, aliases.get(level, level if level in _LEVELS else "INFO"), text)
              for t, level, text in events]
    if not any(text.lower().startswith("exit") for _, _, text in events):
        level = "INFO" if log.status == "completed" else "ERROR"
        text = f"exit: {log.status}" + (f" ({log.message})" if log.message else "")
        events.append((float(log.t[-1]), level, text))

    return {
        "log": log,
        "geometry": geometry,
        "t_ns": t_ns,
        "step": step,
        "exc_ns": _time_ns(exc_t),
        "exc_step": np.round(exc_t / log.dt).astype(np.int64),
        "series": series,
        "scene_idx": idx,
        "scene_quat_wxyz": quat,
        "scene_pos": pos,
        "rotor_quat_wxyz": rotor_q,
        "thrust": thrust,
        "scene": scene,
        "body_pos": body_pos,
        "body_quat_wxyz": body_quat,
        "video": video,
        "paths": {
            "/world/reference_path": _decimate_path(np.asarray(log.xi_d, dtype=np.float64)),
            "/world/flown_path": _decimate_path(np.asarray(log.xi, dtype=np.float64)),
        },
        "events": events,
    }


def _decimate_path(points: np.ndarray) -> np.ndarray:
    """The finite rows of ``points`` (N, 3), thinned to at most PATH_POINTS_MAX (ends kept)."""
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) > PATH_POINTS_MAX:
        keep = np.unique(np.linspace(0, len(points) - 1, PATH_POINTS_MAX).round().astype(int))
        points = points[keep]
    return points


def rotor_quaternions(geometry: RotorGeometry, servo: np.ndarray, push: np.ndarray) -> np.ndarray:
    """Orientation of each rotor frame in the core body frame: R_i Rx(alpha) Ry(beta).

    The rotor frame's z axis is the thrust direction
    R_i [sin(beta), -sin(alpha) cos(beta), cos(alpha) cos(beta)] (model.py).

    Args:
        geometry: the rotor geometry (n rotors; R_i = ``arm_rotation[i]``).
        servo: servo angles alpha, shape (M, n), rad.
        push: push angles beta, shape (M, n), rad.

    Returns:
        Unit quaternions (w, x, y, z), shape (M, n, 4).
    """
    from . import frames

    servo = np.asarray(servo, dtype=np.float64)
    push = np.asarray(push, dtype=np.float64)
    zeros = np.zeros_like(servo)
    q_servo = np.stack([np.cos(servo / 2), np.sin(servo / 2), zeros, zeros], axis=-1)
    q_push = np.stack([np.cos(push / 2), zeros, np.sin(push / 2), zeros], axis=-1)
    q_arm = frames.rot_to_quat(np.asarray(geometry.arm_rotation))  # (n, 4)
    m, n = servo.shape
    arm = np.broadcast_to(q_arm[None], (m, n, 4)).reshape(-1, 4)
    q = frames.quat_mul(frames.quat_mul(arm, q_servo.reshape(-1, 4)), q_push.reshape(-1, 4))
    return q.reshape(m, n, 4)


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo (w, x, y, z) -> Rerun (x, y, z, w), float32-friendly contiguous copy."""
    return np.ascontiguousarray(q_wxyz[..., [1, 2, 3, 0]])


def _send(rec: rr.RecordingStream, plan: dict[str, Any]) -> None:
    """Send every entity of ``plan`` to ``rec``."""
    import rerun as rr

    from . import frames

    log: FlightLog = plan["log"]
    geometry: RotorGeometry = plan["geometry"]
    t_ns, step = plan["t_ns"], plan["step"]
    td = t_ns.astype("timedelta64[ns]")
    bases = {
        "step": [rr.TimeColumn(TIMELINE, duration=td), rr.TimeColumn(STEP_TIMELINE,
                                                                      sequence=step)],
        "exc": [rr.TimeColumn(TIMELINE, duration=plan["exc_ns"].astype("timedelta64[ns]")),
                rr.TimeColumn(STEP_TIMELINE, sequence=plan["exc_step"])],
    }
    rec.send_property("flight", rr.AnyValues(
        controller=str(log.controller), plant=str(log.plant), seed=int(log.seed),
        dt=float(log.dt), status=str(log.status), message=str(log.message),
        wall_s=float(log.wall_s), steps=int(log.t.size),
        **({} if plan.get("config") is None else {"config": str(plan["config"])}),
    ))

    # Time series.
    for s in plan["series"]:
        rows, k = s.values.shape
        rec.log(s.path, rr.SeriesLines(names=s.names, colors=s.colors[:k]), static=True)
        columns = rr.Scalars.columns(scalars=s.values.ravel())
        if k > 1:
            columns = columns.partition(lengths=np.full(rows, k))
        rec.send_columns(s.path, indexes=bases[s.base], columns=columns)

    # 3D scene: static geometry (the model's geoms in their bodies' frames).
    rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    scene: _ModelScene = plan["scene"]
    _send_geoms(rec, scene)
    n_rotors = geometry.position.shape[0]
    # A marker of the body x axis (forward), so that yaw can be seen.
    rec.log(f"{VEHICLE}/forward", rr.Arrows3D(vectors=[[0.15, 0.0, 0.0]],
                                              colors=[_AXIS_COLORS[0]], radii=0.005),
            static=True)
    for i in range(n_rotors):
        rotor = f"{VEHICLE}/rotor{i + 1}"
        if plan["rotor_quat_wxyz"] is None:
            q = frames.rot_to_quat(geometry.arm_rotation[i])
            rec.log(rotor, rr.Transform3D(translation=geometry.position[i],
                                          quaternion=rr.Quaternion(xyzw=_xyzw(q))), static=True)
    for path, points in plan["paths"].items():
        if len(points) >= 2:
            color = (120, 120, 120) if "reference" in path else (31, 119, 180)
            rec.log(path, rr.LineStrips3D([points], radii=0.004, colors=[color]), static=True)

    # 3D scene: poses at SCENE_RATE_HZ.
    idx = plan["scene_idx"]
    if idx.size:
        scene_index = [rr.TimeColumn(TIMELINE, duration=td[idx]),
                       rr.TimeColumn(STEP_TIMELINE, sequence=step[idx])]
        rec.send_columns(VEHICLE, indexes=scene_index, columns=rr.Transform3D.columns(
            translation=plan["scene_pos"], quaternion=_xyzw(plan["scene_quat_wxyz"])))
        for body in scene.moving:
            rec.send_columns(scene.body_path(body), indexes=scene_index,
                             columns=rr.Transform3D.columns(
                                 translation=plan["body_pos"][:, body],
                                 quaternion=_xyzw(plan["body_quat_wxyz"][:, body])))
        rotor_q = plan["rotor_quat_wxyz"]
        for i in range(n_rotors):
            rotor = f"{VEHICLE}/rotor{i + 1}"
            if rotor_q is not None:
                rec.send_columns(rotor, indexes=scene_index, columns=rr.Transform3D.columns(
                    translation=np.tile(geometry.position[i], (idx.size, 1)),
                    quaternion=_xyzw(rotor_q[:, i])))
            if plan["thrust"] is not None:
                vectors = np.zeros((idx.size, 3))
                vectors[:, 2] = THRUST_ARROW_SCALE * plan["thrust"][:, i]
                color = _ROTOR_COLORS[i % len(_ROTOR_COLORS)]
                rec.send_columns(f"{rotor}/thrust", indexes=scene_index,
                                 columns=rr.Arrows3D.columns(
                                     vectors=vectors, colors=np.tile(color, (idx.size, 1)),
                                     radii=np.full(idx.size, 0.006)))

    # The video, on the same timelines (frame k shows the state at t = k dt).
    video = plan["video"]
    if video is not None:
        steps = np.asarray(video.steps, dtype=np.int64)
        rec.log(VIDEO, rr.VideoStream(codec=rr.VideoCodec.H264), static=True)
        rec.send_columns(VIDEO, indexes=[
            rr.TimeColumn(TIMELINE, duration=_time_ns(steps * log.dt).astype("timedelta64[ns]")),
            rr.TimeColumn(STEP_TIMELINE, sequence=steps),
        ], columns=rr.VideoStream.columns(
            sample=[np.frombuffer(bytes(b), dtype=np.uint8) for b in video.samples],
            is_keyframe=np.asarray(video.keyframes, dtype=bool)))

    # Events.
    events = plan["events"]
    if events:
        times = np.array([e[0] for e in events])
        rec.send_columns(EVENTS, indexes=[
            rr.TimeColumn(TIMELINE, duration=_time_ns(times).astype("timedelta64[ns]")),
            rr.TimeColumn(STEP_TIMELINE, sequence=np.round(times / log.dt).astype(np.int64)),
        ], columns=rr.TextLog.columns(text=[e[2] for e in events], level=[e[1] for e in events]))


def _rgba8(rgba: np.ndarray) -> tuple[int, int, int, int]:
    r, g, b, a = (int(round(255 * min(max(float(c), 0.0), 1.0))) for c in rgba)
    return (r, g, b, a)


def _send_geoms(rec: rr.RecordingStream, scene: _ModelScene) -> None:
    """Each drawn geom as a static shape at ``{body}/{geom}``, placed by its pose in the body
    frame (``geom_pos``, ``geom_quat``); bodies welded to the world get their static pose."""
    import mujoco
    import rerun as rr

    m = scene.model
    gt = mujoco.mjtGeom
    for body in scene.fixed:
        rec.log(scene.body_path(body), rr.Transform3D(
            translation=scene.static_pos[body],
            quaternion=rr.Quaternion(xyzw=_xyzw(scene.static_quat[body]))), static=True)
    for g, path, _ in scene.geoms:
        kind, size = int(m.geom_type[g]), np.asarray(m.geom_size[g], dtype=np.float64)
        color = [_rgba8(scene.rgba[g])]
        if kind == gt.mjGEOM_BOX:
            shape = rr.Boxes3D(half_sizes=[size], colors=color, fill_mode="solid")
        elif kind == gt.mjGEOM_SPHERE:
            shape = rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=color,
                                    fill_mode="solid")
        elif kind == gt.mjGEOM_ELLIPSOID:
            shape = rr.Ellipsoids3D(half_sizes=[size], colors=color, fill_mode="solid")
        elif kind == gt.mjGEOM_CAPSULE:  # Rerun's capsule runs from 0 to +length along z
            shape = rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]],
                                  translations=[[0.0, 0.0, -size[1]]], colors=color,
                                  fill_mode="solid")
        elif kind == gt.mjGEOM_CYLINDER:
            shape = rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=color,
                                   fill_mode="solid")
        else:  # mesh: vertices in the geom frame
            mesh = int(m.geom_dataid[g])
            v0, nv = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
            f0, nf = int(m.mesh_faceadr[mesh]), int(m.mesh_facenum[mesh])
            shape = rr.Mesh3D(vertex_positions=m.mesh_vert[v0:v0 + nv],
                              triangle_indices=m.mesh_face[f0:f0 + nf],
                              albedo_factor=color[0])
        rec.log(path, rr.Transform3D(translation=m.geom_pos[g],
                                     quaternion=rr.Quaternion(xyzw=_xyzw(m.geom_quat[g]))),
                shape, static=True)


def _blueprint(plan: dict[str, Any]) -> rrb.Blueprint:
    """The default layout: scene and events on the left, tabs of time series on the right."""
    import rerun as rr
    import rerun.blueprint as rrb

    present = {s.path for s in plan["series"]}

    def views(paths: Sequence[str], names: Sequence[str]) -> list[rrb.TimeSeriesView]:
        return [rrb.TimeSeriesView(origin=p, name=n) for p, n in zip(paths, names)
                if p in present]

    tabs: list[rrb.Container] = []

    def tab(name: str, items: list, container=rrb.Vertical) -> None:
        if items:
            tabs.append(container(*items, name=name))

    tab("Attitude", views([f"/plots/attitude/{a}" for a in AXES_ETA],
                          ["roll φ vs φ_d", "pitch θ vs θ_d", "yaw ψ vs ψ_d"]))
    tab("Position", views([f"/plots/position/{a}" for a in AXES_XI],
                          ["x vs x_d", "y vs y_d", "z vs z_d"]))
    tab("Errors", views([ERROR_ETA, ERROR_XI], ["η − η_d", "ξ − ξ_d"]))
    nn = [p for p in present if p.startswith("/plots/nn/")]
    nn_views = []
    if nn:
        nn_views.append(rrb.TimeSeriesView(origin="/plots/nn", name="NN norms"))
    nn_views += views(["/plots/excitation/lambda_min", "/plots/excitation/rank"],
                      ["λ_min(P)", "excited rank"])
    tab("NN", nn_views)
    tab("Estimates", views(
        [f"/plots/estimates/f13/{a}" for a in AXES_ETA]
        + [f"/plots/estimates/f2/{a}" for a in AXES_XI],
        [f"F13 {a}" for a in ("φ", "θ", "ψ")] + [f"F2 {a}" for a in AXES_XI]),
        container=lambda *v, name: rrb.Grid(*v, grid_columns=3, name=name))
    tab("Wrench", views([f"/plots/wrench/{a}" for a in WRENCH_AXES],
                        ["force x", "force y", "force z", "torque x", "torque y", "torque z"]),
        container=lambda *v, name: rrb.Grid(*v, grid_columns=3, name=name))
    tab("Actuators", views(
        [f"/plots/actuators/{a}" for a in ("servo", "push", "rotor_speed", "thrust")]
        + ["/plots/allocation/margin", "/plots/allocation/feasible"],
        ["servo angles", "push angles", "rotor speeds", "thrusts", "allocation margin",
         "feasible"]),
        container=lambda *v, name: rrb.Grid(*v, grid_columns=2, name=name))

    floor = plan["scene"].floor
    grid = None
    if floor is not None:
        grid = rrb.archetypes.LineGrid3D(visible=True, spacing=GRID_SPACING,
                                         plane=rr.components.Plane3D(floor[0], floor[1]))
    view3d = rrb.Spatial3DView(origin=WORLD, name="Scene", line_grid=grid)
    video = plan["video"]
    if video is not None:
        top = rrb.Horizontal(view3d, rrb.Spatial2DView(origin=VIDEO,
                                                        name=f"Camera {video.camera}"))
    else:
        top = view3d
    left = rrb.Vertical(top, rrb.TextLogView(origin=EVENTS, name="Events"), row_shares=[4, 1])
    shares = [3, 2] if video is not None else [1, 1]
    layout = rrb.Horizontal(left, rrb.Tabs(*tabs, active_tab=0), column_shares=shares) \
        if tabs else left
    return rrb.Blueprint(layout, rrb.TimePanel(timeline=TIMELINE, state="expanded"),
                         collapse_panels=False)


# --------------------------------------------------------------------------------------------
# Reading back


def _open(path: str | os.PathLike[str]):
    """RrdReader for ``path``; ValueError naming it if it is missing or not an .rrd file."""
    from rerun.chunk import RrdReader

    p = Path(path)
    if not p.exists():
        raise ValueError(f"no such file: {str(p)!r}")
    if not p.is_file():
        raise ValueError(f"{str(p)!r} is not a file")
    try:
        with warnings.catch_warnings():  # e.g. "no footer": the error below says enough
            warnings.simplefilter("ignore")
            reader = RrdReader(str(p))
            recordings = reader.recordings()
    except Exception as err:  # rerun raises its own error types for a bad file
        raise ValueError(f"{str(p)!r} is not a Rerun .rrd file: {err}") from None
    if not recordings:
        raise ValueError(f"{str(p)!r} holds no Rerun recording")
    return reader, recordings[0]


def _ns(column) -> np.ndarray:
    """A duration[ns] / int64 Arrow column -> int64 numpy array."""
    import pyarrow as pa

    if pa.types.is_duration(column.type):
        column = column.cast(pa.int64())
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.int64)


def _scalars(column) -> np.ndarray:
    """A list<double> Arrow column of equal-length lists -> (rows, K) float array."""
    import pyarrow as pa

    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    rows = len(column)
    flat = np.asarray(column.flatten().to_numpy(zero_copy_only=False), dtype=np.float64)
    return flat.reshape(rows, -1) if rows else flat.reshape(0, 0)


def read_series(path: str | os.PathLike[str], entity: str) -> tuple[np.ndarray, np.ndarray]:
    """Read one scalar series back from an .rrd file.

    Args:
        path: the .rrd file.
        entity: the series' entity path, e.g. ``"/plots/errors/eta"``.

    Returns:
        (t_ns, values): times on ``sim_time`` as int64 nanoseconds, shape (rows,), sorted;
        values shape (rows, K). Empty arrays if the entity is not in the file.

    Raises:
        ValueError: ``path`` is missing or not an .rrd file.
    """
    reader, store = _open(path)
    chunks = reader.stream(store=store).filter(content=entity, is_static=False).to_chunks()
    return _series_from_chunks([c for c in chunks if c.entity_path == entity])


def _series_from_chunks(chunks) -> tuple[np.ndarray, np.ndarray]:
    times, values = [], []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if TIMELINE not in names or "Scalars:scalars" not in names:
            continue
        times.append(_ns(batch.column(TIMELINE)))
        values.append(_scalars(batch.column("Scalars:scalars")))
    if not times:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    t = np.concatenate(times)
    v = np.concatenate(values)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def summarise_rrd(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A headless summary of a flight logged by `write_rrd`, read back from the file.

    Args:
        path: the .rrd file.

    Returns:
        A JSON-friendly dict: ``path``; ``application_id``, ``recording_id``; ``flight`` (the
        recording property: controller, plant, seed, dt, status, message, ... or {});
        ``entities`` (sorted entity paths, without Rerun's internal ones); ``rows``
        ({entity: temporal rows} for every ``/plots`` series); ``steps`` (rows of the tracking
        series ``/plots/errors/eta``, or None); ``time_span_s`` ([first, last] time of those
        rows, s; without them, over all temporal data; or None); ``final_error``
        ({"eta": [3] rad, "xi": [3] m} at the last row, or None each); ``rms_last_15s``
        ({"window_s": [t0, t1], "eta": [3] rad, "xi": [3] m} over the last `RMS_WINDOW_S` s,
        or None if the log holds less: a shorter flight, or a ``log_window`` log);
        ``events`` ([[t s, level, text], ...] in time order); ``video_frames`` (frames of
        the ``/video`` stream on ``sim_time``, or None without a video).

    Raises:
        ValueError: ``path`` is missing, a folder, or not an .rrd file (the message names it).
    """
    reader, store = _open(path)
    try:
        chunks = reader.stream(store=store).to_chunks()
    except Exception as err:
        raise ValueError(f"{str(path)!r}: cannot read the Rerun recording: {err}") from None
    entities: set[str] = set()
    rows: dict[str, int] = {}
    by_entity: dict[str, list] = {}
    t_min, t_max = None, None
    flight: dict[str, Any] = {}
    for chunk in chunks:
        entity = chunk.entity_path
        if entity.startswith("/__properties"):
            if entity == "/__properties/flight":
                flight.update(_any_values(chunk))
            continue
        entities.add(entity)
        if chunk.is_static or TIMELINE not in chunk.timeline_names:
            continue
        by_entity.setdefault(entity, []).append(chunk)
        if entity.startswith("/plots/") or entity == VIDEO:
            rows[entity] = rows.get(entity, 0) + chunk.num_rows
        if chunk.num_rows:
            t = _ns(chunk.to_record_batch().column(TIMELINE))
            lo, hi = int(t.min()), int(t.max())
            t_min = lo if t_min is None else min(t_min, lo)
            t_max = hi if t_max is None else max(t_max, hi)

    errors = {}
    for key, entity in (("eta", ERROR_ETA), ("xi", ERROR_XI)):
        errors[key] = _series_from_chunks(by_entity.get(entity, []))
    final = {key: (v[-1].tolist() if v.size else None) for key, (t, v) in errors.items()}
    steps_t = errors["eta"][0]
    if steps_t.size:  # the control steps; events and the scene may start earlier
        t_min, t_max = int(steps_t.min()), int(steps_t.max())
    rms = None
    if t_min is not None and (t_max - t_min) >= RMS_WINDOW_S * 1e9 - 1:
        start = t_max - int(round(RMS_WINDOW_S * 1e9))
        rms = {"window_s": [start / 1e9, t_max / 1e9]}
        for key, (t, v) in errors.items():
            sel = v[t >= start] if v.size else v
            rms[key] = (np.sqrt(np.nanmean(sel**2, axis=0)).tolist() if sel.size else None)

    events = []
    for chunk in by_entity.get(EVENTS, []):
        batch = chunk.to_record_batch()
        names = batch.schema.names
        t = _ns(batch.column(TIMELINE))
        text = _strings(batch.column("TextLog:text")) if "TextLog:text" in names else []
        level = (_strings(batch.column("TextLog:level")) if "TextLog:level" in names
                 else [""] * len(t))
        events += [[int(a) / 1e9, b, c] for a, b, c in zip(t, level, text)]
    events.sort(key=lambda e: e[0])

    video_frames = rows.pop(VIDEO, None)
    return {
        "path": str(path),
        "application_id": store.application_id,
        "recording_id": store.recording_id,
        "flight": flight,
        "entities": sorted(entities),
        "rows": dict(sorted(rows.items())),
        "steps": rows.get(ERROR_ETA),
        "time_span_s": None if t_min is None else [t_min / 1e9, t_max / 1e9],
        "final_error": final,
        "rms_last_15s": rms,
        "events": events,
        "video_frames": video_frames,
    }


def _strings(column) -> list[str]:
    """A list<utf8> (one string a row) or utf8 Arrow column -> list of str."""
    out = []
    for item in column.to_pylist():
        if isinstance(item, list):
            out.append(item[0] if item else "")
        else:
            out.append("" if item is None else str(item))
    return out


def _any_values(chunk) -> dict[str, Any]:
    """The AnyValues of a property chunk as {name: python value}."""
    batch = chunk.to_record_batch()
    out: dict[str, Any] = {}
    for field, column in zip(batch.schema, batch.columns):
        meta = field.metadata or {}
        if meta.get(b"rerun:kind") != b"data":
            continue
        value = column.to_pylist()[-1] if len(column) else None
        if isinstance(value, list) and len(value) == 1:
            value = value[0]
        out[field.name.split(":")[-1]] = value
    return out


def format_summary(summary: dict[str, Any]) -> str:
    """The `summarise_rrd` dict as a short human-readable text (a few dozen lines)."""

    def vec(v, unit):
        if v is None:
            return "n/a"
        return "[" + ", ".join(f"{x:+.4f}" for x in v) + f"] {unit}"

    f = summary.get("flight") or {}
    lines = [f"{summary['path']}"]
    if f:
        lines.append(
            f"  flight: controller {f.get('controller', '?')}, plant {f.get('plant', '?')}, "
            f"seed {f.get('seed', '?')}, dt {f.get('dt', '?')} s, status {f.get('status', '?')}"
            + (f" ({f['message']})" if f.get("message") else "")
        )
    span = summary.get("time_span_s")
    lines.append(
        "  time span: " + (f"{span[0]:.3f} .. {span[1]:.3f} s" if span else "no temporal data")
        + (f", {summary['steps']} control steps" if summary.get("steps") is not None else "")
    )
    final = summary.get("final_error") or {}
    lines.append(f"  final error: η − η_d {vec(final.get('eta'), 'rad')}, "
                 f"ξ − ξ_d {vec(final.get('xi'), 'm')}")
    rms = summary.get("rms_last_15s")
    if rms:
        w = rms["window_s"]
        lines.append(f"  RMS {w[0]:.3f} .. {w[1]:.3f} s: η − η_d {vec(rms.get('eta'), 'rad')}, "
                     f"ξ − ξ_d {vec(rms.get('xi'), 'm')}")
    else:
        held = f"{span[1] - span[0]:.3f} s" if span else "no control steps"
        lines.append(f"  RMS over the last {RMS_WINDOW_S:g} s: n/a (the log holds {held})")
    rows = summary.get("rows") or {}
    lines.append(f"  series ({len(rows)}):")
    width = max((len(k) for k in rows), default=0)
    lines += [f"    {k:<{width}}  {v:>7} rows" for k, v in rows.items()]
    if summary.get("video_frames") is not None:
        lines.append(f"  video: {summary['video_frames']} frames ({VIDEO})")
    others = [e for e in summary.get("entities", []) if e not in rows]
    model = [e for e in others if e.startswith(BODIES + "/")]
    if model:  # the model's bodies and geoms: counted, not listed
        others = [e for e in others if e not in model] + [f"{BODIES}/* ({len(model)})"]
    if others:
        lines.append(f"  other entities ({len(others)}): " + ", ".join(others))
    events = summary.get("events") or []
    lines.append(f"  events ({len(events)}):")
    lines += [f"    {t:9.3f} s  {level:<5} {text}" for t, level, text in events]
    return "\n".join(lines)
