"""Rerun flight logs: write a FlightLog to .rrd, verify the file, read it back."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from tiltquad import frames
from tiltquad import rerun_log as rl
from tiltquad.control import make_controller
from tiltquad.model import rotor_geometry, vehicle_params
from tiltquad.plants import PaperPlant
from tiltquad.sim import FlightLog, simulate

RERUN = Path(sys.executable).with_name("rerun")


# --------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def geometry(model):
    return rotor_geometry(model)


@pytest.fixture(scope="module")
def anc_log(model) -> FlightLog:
    params = vehicle_params(model)
    return simulate(PaperPlant(params), make_controller("anc", params), 0.5)


@pytest.fixture(scope="module")
def aftnc_log(model) -> FlightLog:
    params = vehicle_params(model)
    return simulate(PaperPlant(params), make_controller("aftnc", params), 0.5)


def with_mujoco_fields(log: FlightLog) -> FlightLog:
    """A copy of ``log`` with synthetic MuJoCo-only fields and events."""
    t = log.t[:, None]
    k = np.arange(4)
    out = dataclasses.replace(log, events=list(log.events), extra=dict(log.extra))
    out.quat = np.array([frames.euler_to_quat(e) for e in log.eta])
    out.servo = 0.6 * np.sin(7.0 * t + k)
    out.push = 0.4 * np.cos(5.0 * t + 2 * k)
    out.rotor_speed = 600.0 + 50.0 * np.sin(3.0 * t + k)
    out.thrust = 5.0 + np.cos(4.0 * t + k)
    out.wrench_achieved = np.column_stack([log.force, log.torque]) + 0.01
    out.alloc_margin = 0.2 * np.sin(9.0 * log.t)
    out.alloc_feasible = out.alloc_margin >= 0
    out.events = [(0.1, "WARN", "saturation begins"), (0.25, "INFO", "saturation ends")]
    return out


@pytest.fixture(scope="module")
def mujoco_log(aftnc_log) -> FlightLog:
    return with_mujoco_fields(aftnc_log)


@pytest.fixture(scope="module")
def anc_rrd(tmp_path_factory, anc_log, geometry) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "anc.rrd"
    rl.write_rrd(anc_log, path, geometry=geometry)
    return path


@pytest.fixture(scope="module")
def mujoco_rrd(tmp_path_factory, mujoco_log, geometry) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "mujoco.rrd"
    rl.write_rrd(mujoco_log, path, geometry=geometry)
    return path


# --------------------------------------------------------------------------------------------
# Reading helpers (independent of rerun_log's own reader)


def temporal(path: Path, entity: str) -> dict[str, np.ndarray]:
    """All temporal rows of ``entity``: {column name: numpy array}, sorted by sim_time."""
    chunks = RrdReader(path).stream().filter(content=entity, is_static=False).to_chunks()
    chunks = [c for c in chunks if c.entity_path == entity]
    cols: dict[str, list] = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name == "rerun.controls.RowId":
                continue
            column = batch.column(name)
            if name == rl.TIMELINE:
                values = column.cast("int64").to_numpy()
            elif name == rl.STEP_TIMELINE:
                values = column.to_numpy()
            else:
                values = np.array(column.to_pylist(), dtype=object)
            cols.setdefault(name, []).append(values)
    out = {name: np.concatenate(v) for name, v in cols.items()}
    if out:
        order = np.argsort(out[rl.TIMELINE], kind="stable")
        out = {name: v[order] for name, v in out.items()}
    return out


def scalars(rows: np.ndarray) -> np.ndarray:
    return np.array([list(r) for r in rows], dtype=float)


def static_entities(path: Path) -> set[str]:
    return {c.entity_path for c in RrdReader(path).stream().filter(is_static=True).to_chunks()}


def all_entities(path: Path) -> set[str]:
    return {c.entity_path for c in RrdReader(path).stream().to_chunks()}


def t_ns(t: np.ndarray) -> np.ndarray:
    return np.round(t * 1e9).astype(np.int64)


# --------------------------------------------------------------------------------------------
# File validity


@pytest.mark.parametrize("which", ["anc_rrd", "mujoco_rrd"])
def test_rrd_verify_passes(which, request):
    path = request.getfixturevalue(which)
    result = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "without error" in result.stdout + result.stderr


def blueprint_views(path: Path) -> dict[str, str]:
    """{space origin: view class} of the default blueprint stored in ``path``."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    views = {}
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "ViewBlueprint:space_origin" in names:
            origin = batch.column("ViewBlueprint:space_origin").to_pylist()[0][0]
            views[origin] = batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
    return views


def test_default_blueprint(mujoco_rrd, anc_rrd):
    assert len(RrdReader(mujoco_rrd).recordings()) == 1
    views = blueprint_views(mujoco_rrd)
    assert views["/world"] == "3D" and views["/events"] == "TextLog"
    for origin in (*rl.TRACKING_SERIES, rl.ERROR_ETA, rl.ERROR_XI, "/plots/nn",
                   "/plots/excitation/lambda_min", "/plots/actuators/servo",
                   "/plots/allocation/margin", "/plots/wrench/fx"):
        assert views[origin] == "TimeSeries", origin
    # No views of series that were not logged (ANC on the paper plant).
    views = blueprint_views(anc_rrd)
    assert "/plots/actuators/servo" not in views and "/plots/excitation/rank" not in views
    assert views["/plots/nn"] == "TimeSeries"


# --------------------------------------------------------------------------------------------
# Time series


@pytest.mark.parametrize("which", ["anc", "mujoco"])
def test_tracking_series_one_row_per_step_exact_times(which, request):
    log = request.getfixturevalue(f"{which}_log")
    path = request.getfixturevalue(f"{which}_rrd")
    n = log.t.size
    expected = {
        **{f"/plots/attitude/{a}": np.column_stack([log.eta[:, i], log.eta_d[:, i]])
           for i, a in enumerate(rl.AXES_ETA)},
        **{f"/plots/position/{a}": np.column_stack([log.xi[:, i], log.xi_d[:, i]])
           for i, a in enumerate(rl.AXES_XI)},
        rl.ERROR_ETA: log.eta - log.eta_d,
        rl.ERROR_XI: log.xi - log.xi_d,
    }
    assert set(rl.TRACKING_SERIES) <= set(expected)
    for entity, values in expected.items():
        cols = temporal(path, entity)
        assert cols[rl.TIMELINE].size == n, entity
        np.testing.assert_array_equal(cols[rl.TIMELINE], t_ns(log.t))
        np.testing.assert_array_equal(cols[rl.STEP_TIMELINE], np.arange(n))
        np.testing.assert_array_equal(scalars(cols["Scalars:scalars"]), values)
    # The module's own reader agrees.
    t, v = rl.read_series(path, rl.ERROR_XI)
    np.testing.assert_array_equal(t, t_ns(log.t))
    np.testing.assert_array_equal(v, log.xi - log.xi_d)


def test_series_names_are_static(anc_rrd):
    static = static_entities(anc_rrd)
    for entity in rl.TRACKING_SERIES + (rl.ERROR_ETA, rl.ERROR_XI):
        assert entity in static


def test_all_nan_series_skipped_for_anc(anc_rrd, anc_log):
    entities = all_entities(anc_rrd)
    assert np.all(np.isnan(anc_log.l1_norm))
    assert "/plots/nn/l1_norm" not in entities and "/plots/nn/l2_norm" not in entities
    assert not any(e.startswith("/plots/excitation") for e in entities)
    assert not any(e.startswith("/plots/actuators") for e in entities)
    assert "/plots/nn/w_c_norm" in entities and "/plots/nn/w_b_norm" in entities
    # The paper plant's wrench series hold only the demanded wrench.
    cols = temporal(anc_rrd, "/plots/wrench/fz")
    np.testing.assert_array_equal(scalars(cols["Scalars:scalars"])[:, 0], anc_log.force[:, 2])


def test_excitation_on_its_own_times(mujoco_rrd, mujoco_log):
    ok = np.isfinite(mujoco_log.exc_t)
    cols = temporal(mujoco_rrd, "/plots/excitation/lambda_min")
    np.testing.assert_array_equal(cols[rl.TIMELINE], t_ns(mujoco_log.exc_t[ok]))
    np.testing.assert_array_equal(
        scalars(cols["Scalars:scalars"]),
        np.column_stack([mujoco_log.p1_lambda_min, mujoco_log.p2_lambda_min])[ok])
    rank = scalars(temporal(mujoco_rrd, "/plots/excitation/rank")["Scalars:scalars"])
    np.testing.assert_array_equal(rank[:, 0], mujoco_log.p1_rank[ok])


def test_mujoco_series(mujoco_rrd, mujoco_log):
    log = mujoco_log
    n = log.t.size
    for name in ("servo", "push", "rotor_speed", "thrust"):
        cols = temporal(mujoco_rrd, f"/plots/actuators/{name}")
        np.testing.assert_array_equal(cols[rl.TIMELINE], t_ns(log.t))
        np.testing.assert_array_equal(scalars(cols["Scalars:scalars"]), getattr(log, name))
    for i, axis in enumerate(rl.WRENCH_AXES):
        got = scalars(temporal(mujoco_rrd, f"/plots/wrench/{axis}")["Scalars:scalars"])
        demanded = np.column_stack([log.force, log.torque])[:, i]
        np.testing.assert_array_equal(got, np.column_stack([demanded,
                                                            log.wrench_achieved[:, i]]))
    margin = scalars(temporal(mujoco_rrd, "/plots/allocation/margin")["Scalars:scalars"])
    np.testing.assert_array_equal(margin[:, 0], log.alloc_margin)
    feasible = scalars(temporal(mujoco_rrd, "/plots/allocation/feasible")["Scalars:scalars"])
    np.testing.assert_array_equal(feasible[:, 0], log.alloc_feasible.astype(float))
    assert feasible.shape == (n, 1)


# --------------------------------------------------------------------------------------------
# 3D scene


def decimated_rows(log: FlightLog, cols) -> np.ndarray:
    k = cols[rl.STEP_TIMELINE]
    np.testing.assert_array_equal(cols[rl.TIMELINE], t_ns(log.t[k]))
    stride = int(round(1 / (rl.SCENE_RATE_HZ * log.dt)))
    assert k[0] == 0 and k[-1] == log.t.size - 1
    assert np.all(np.diff(k) <= stride)
    assert k.size <= log.t.size // stride + 2
    return k


def test_vehicle_pose(mujoco_rrd, mujoco_log, anc_rrd, anc_log):
    for path, log, quat in (
        (mujoco_rrd, mujoco_log, mujoco_log.quat),
        (anc_rrd, anc_log, np.array([frames.euler_to_quat(e) for e in anc_log.eta])),
    ):
        cols = temporal(path, rl.VEHICLE)
        k = decimated_rows(log, cols)
        translation = np.array([r[0] for r in cols["Transform3D:translation"]], dtype=float)
        q_xyzw = np.array([r[0] for r in cols["Transform3D:quaternion"]], dtype=float)
        np.testing.assert_allclose(translation, log.xi[k], atol=1e-6)
        np.testing.assert_allclose(q_xyzw, quat[k][:, [1, 2, 3, 0]], atol=1e-6)
    assert "/world" in static_entities(anc_rrd)


def test_rotor_z_axis_is_thrust_direction(mujoco_rrd, mujoco_log, geometry):
    log = mujoco_log
    for i in range(4):
        cols = temporal(mujoco_rrd, f"/world/vehicle/rotor{i + 1}")
        k = decimated_rows(log, cols)
        translation = np.array([r[0] for r in cols["Transform3D:translation"]], dtype=float)
        np.testing.assert_allclose(translation, np.tile(geometry.position[i], (k.size, 1)),
                                   atol=1e-7)
        q = np.array([r[0] for r in cols["Transform3D:quaternion"]], dtype=float)  # x y z w
        alpha, beta = log.servo[k, i], log.push[k, i]
        f_hat = np.column_stack([np.sin(beta), -np.sin(alpha) * np.cos(beta),
                                 np.cos(alpha) * np.cos(beta)])
        for row in range(k.size):
            rot = frames.quat_to_rot(q[row, [3, 0, 1, 2]])
            np.testing.assert_allclose(rot[:, 2], geometry.arm_rotation[i] @ f_hat[row],
                                       atol=1e-6)
            # The push hinge axis (rotor y) is the arm y turned only by the servo about x.
            np.testing.assert_allclose(
                rot[:, 1], geometry.arm_rotation[i] @ [0, np.cos(alpha[row]), np.sin(alpha[row])],
                atol=1e-6)
        arrows = temporal(mujoco_rrd, f"/world/vehicle/rotor{i + 1}/thrust")
        vectors = np.array([r[0] for r in arrows["Arrows3D:vectors"]], dtype=float)
        np.testing.assert_array_equal(arrows[rl.STEP_TIMELINE], k)
        np.testing.assert_allclose(vectors[:, :2], 0.0)
        np.testing.assert_allclose(vectors[:, 2], rl.THRUST_ARROW_SCALE * log.thrust[k, i],
                                   rtol=1e-6)


def test_rotor_frame_is_the_mujoco_thrust_site_frame(model, geometry):
    import mujoco

    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        servo, push = rng.uniform(-1.2, 1.2, 4), rng.uniform(-0.8, 0.8, 4)
        data.qpos[geometry.servo_qposadr] = servo
        data.qpos[geometry.push_qposadr] = push
        mujoco.mj_kinematics(model, data)
        core = data.xmat[geometry.body_id].reshape(3, 3)
        q = rl.rotor_quaternions(geometry, servo[None], push[None])[0]
        for i in range(4):
            site = core.T @ data.site_xmat[geometry.thrust_site_id[i]].reshape(3, 3)
            np.testing.assert_allclose(frames.quat_to_rot(q[i]), site, atol=1e-12)


def test_rotor_quaternions_zero_tilt_is_arm_frame(geometry):
    q = rl.rotor_quaternions(geometry, np.zeros((1, 4)), np.zeros((1, 4)))
    for i in range(4):
        np.testing.assert_allclose(frames.quat_to_rot(q[0, i]), geometry.arm_rotation[i],
                                   atol=1e-12)


def test_paper_scene_static_geometry(anc_rrd):
    static = static_entities(anc_rrd)
    for entity in ("/world", "/world/reference_path", "/world/flown_path",
                   f"{rl.BODIES}/tiltquad/core_plate", f"{rl.BODIES}/tiltquad/battery",
                   *(f"/world/vehicle/rotor{i}" for i in range(1, 5))):
        assert entity in static, entity
    assert not any(e.endswith("/thrust") for e in all_entities(anc_rrd))  # no thrust field


# The package's vehicle with one geom of every drawn type added to the core, a box on the
# world body and a floor plane.
TEST_GEOMS = """
      <geom class="visual" name="t_sphere" type="sphere" size="0.02" pos="0 0 0.1"
        rgba="1 0 0 1"/>
      <geom class="visual" name="t_ellipsoid" type="ellipsoid" size="0.03 0.02 0.01"
        pos="0.1 0 0.1" euler="0.3 0.2 0.1" rgba="0 1 0 0.5"/>
      <geom class="visual" name="t_cylinder" type="cylinder" size="0.01 0.04"
        pos="-0.1 0 0.1" euler="0 1.2 0" material="servo"/>
      <geom class="visual" name="t_mesh" type="mesh" mesh="tetra" pos="0 0.1 0.1"
        material="motor"/>
"""
TEST_WORLD = """
    <geom name="t_floor" type="plane" size="0 0 0.05" pos="0 0 -2"/>
    <geom name="t_post" type="box" size="0.05 0.05 0.5" pos="2 0 -1" euler="0 0 0.4"
      rgba="0.2 0.4 0.6 1"/>
"""


@pytest.fixture(scope="module")
def test_model(tmp_path_factory):
    from tiltquad.model import MODEL_DIR, load_model

    xml = (MODEL_DIR / "tiltquad.xml").read_text()
    xml = xml.replace('<site name="imu"/>', '<site name="imu"/>' + TEST_GEOMS, 1)
    xml = xml.replace("</asset>", '<mesh name="tetra" vertex="0 0 0  0.05 0 0  0 0.05 0  '
                      '0 0 0.05"/>\n  </asset>', 1)
    xml = xml.replace("</worldbody>", TEST_WORLD + "  </worldbody>", 1)
    path = tmp_path_factory.mktemp("model") / "tiltquad_test.xml"
    path.write_text(xml)
    return load_model(path)


def static_batch(path: Path, entity: str):
    (chunk,) = [c for c in RrdReader(path).stream().filter(content=entity, is_static=True)
                .to_chunks() if c.entity_path == entity]
    return chunk.to_record_batch()


def first(batch, column: str) -> np.ndarray:
    return np.array(batch.column(column).to_pylist()[0], dtype=float)


def test_model_geoms_drawn_as_mujoco_draws_them(test_model, mujoco_log, tmp_path):
    import mujoco

    m = test_model
    path = tmp_path / "geoms.rrd"
    rl.write_rrd(mujoco_log, path, model=m)
    entities = all_entities(path)
    # MuJoCo's visualiser, default options: what it draws, in which colour.
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    scene = mujoco.MjvScene(m, maxgeom=1000)
    mujoco.mjv_updateScene(m, data, mujoco.MjvOption(), None, mujoco.MjvCamera(),
                           mujoco.mjtCatBit.mjCAT_ALL, scene)
    drawn = {int(g.objid): np.array(g.rgba) for g in scene.geoms[:scene.ngeom]
             if g.objtype == mujoco.mjtObj.mjOBJ_GEOM}
    gt = mujoco.mjtGeom
    shapes = {gt.mjGEOM_BOX: "Boxes3D", gt.mjGEOM_SPHERE: "Ellipsoids3D",
              gt.mjGEOM_ELLIPSOID: "Ellipsoids3D", gt.mjGEOM_CAPSULE: "Capsules3D",
              gt.mjGEOM_CYLINDER: "Cylinders3D", gt.mjGEOM_MESH: "Mesh3D"}
    geoms = [e for e in entities if e.startswith(rl.BODIES + "/") and e.count("/") == 4]
    assert len(geoms) == len([g for g in drawn if m.geom_type[g] != gt.mjGEOM_PLANE])
    for g in range(m.ngeom):
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        kind = mujoco.mjtGeom(int(m.geom_type[g]))
        entity = f"{rl.BODIES}/{body}/{name or kind.name[7:].lower() + str(g)}"
        if g not in drawn or kind == gt.mjGEOM_PLANE:
            assert entity not in entities, entity  # collision geoms (group 3), the floor
            continue
        batch = static_batch(path, entity)
        np.testing.assert_allclose(first(batch, "Transform3D:translation")[0], m.geom_pos[g],
                                   atol=1e-7)
        q = first(batch, "Transform3D:quaternion")[0]
        np.testing.assert_allclose(frames.quat_to_rot(q[[3, 0, 1, 2]]),
                                   frames.quat_to_rot(m.geom_quat[g]), atol=1e-6)
        arch = shapes[kind]
        color_col = "Mesh3D:albedo_factor" if arch == "Mesh3D" else f"{arch}:colors"
        rgba = batch.column(color_col).to_pylist()[0][0]
        rgba = [(rgba >> s) & 0xFF for s in (24, 16, 8, 0)]
        np.testing.assert_allclose(rgba, 255 * drawn[g], atol=0.5 + 1e-4)  # 8-bit colour
        size = m.geom_size[g]
        if kind in (gt.mjGEOM_BOX, gt.mjGEOM_ELLIPSOID):
            np.testing.assert_allclose(first(batch, f"{arch}:half_sizes")[0], size, rtol=1e-6)
        elif kind == gt.mjGEOM_SPHERE:
            np.testing.assert_allclose(first(batch, f"{arch}:half_sizes")[0], [size[0]] * 3,
                                       rtol=1e-6)
        elif kind in (gt.mjGEOM_CAPSULE, gt.mjGEOM_CYLINDER):
            np.testing.assert_allclose(first(batch, f"{arch}:lengths"), [2 * size[1]],
                                       rtol=1e-6)
            np.testing.assert_allclose(first(batch, f"{arch}:radii"), [size[0]], rtol=1e-6)
            if kind == gt.mjGEOM_CAPSULE:  # centred on the geom frame like MuJoCo's
                np.testing.assert_allclose(first(batch, f"{arch}:translations")[0],
                                           [0, 0, -size[1]], rtol=1e-6)
        else:
            mesh = m.geom_dataid[g]
            v0, nv = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            np.testing.assert_allclose(first(batch, "Mesh3D:vertex_positions"),
                                       m.mesh_vert[v0:v0 + nv], atol=1e-7)
            f0, nf = m.mesh_faceadr[mesh], m.mesh_facenum[mesh]
            np.testing.assert_array_equal(first(batch, "Mesh3D:triangle_indices"),
                                          m.mesh_face[f0:f0 + nf])
    # The world body's box has a static pose (the identity); the vehicle's bodies move.
    world = static_batch(path, f"{rl.BODIES}/world")
    np.testing.assert_allclose(first(world, "Transform3D:translation")[0], 0.0)
    assert temporal(path, f"{rl.BODIES}/tiltquad")[rl.STEP_TIMELINE].size > 1
    assert not temporal(path, f"{rl.BODIES}/world")


def test_bodies_posed_per_scene_row(mujoco_rrd, mujoco_log, anc_rrd, anc_log, model,
                                    geometry):
    # The scene draws the package's scene model (default): same bodies as the vehicle model.
    import mujoco

    for path, log in ((mujoco_rrd, mujoco_log), (anc_rrd, anc_log)):
        k = decimated_rows(log, temporal(path, rl.VEHICLE))
        pos, quat = rl.body_poses(model, log, k)
        for body in range(1, model.nbody):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)
            cols = temporal(path, f"{rl.BODIES}/{name}")
            np.testing.assert_array_equal(cols[rl.STEP_TIMELINE], k)
            got = np.array([r[0] for r in cols["Transform3D:translation"]], dtype=float)
            np.testing.assert_allclose(got, pos[:, body], atol=1e-6)
            q = np.array([r[0] for r in cols["Transform3D:quaternion"]], dtype=float)
            np.testing.assert_allclose(q, quat[:, body][:, [1, 2, 3, 0]], atol=1e-6)
        # The core body is the logged pose; the rotor groups turn with the logged gimbal
        # angles (zero tilt on the paper plant): the push bodies are the rotor frames.
        np.testing.assert_allclose(pos[:, 1], log.xi[k], atol=1e-12)
        servo = np.zeros((k.size, 4)) if log.servo is None else log.servo[k]
        push = np.zeros((k.size, 4)) if log.push is None else log.push[k]
        rotor = rl.rotor_quaternions(geometry, servo, push)
        for i in range(4):
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"push{i + 1}")
            for row in range(0, k.size, 7):
                core = frames.quat_to_rot(quat[row, 1])
                np.testing.assert_allclose(frames.quat_to_rot(quat[row, body]),
                                           core @ frames.quat_to_rot(rotor[row, i]),
                                           atol=1e-12)
                np.testing.assert_allclose(pos[row, body],
                                           pos[row, 1] + core @ geometry.position[i],
                                           atol=1e-12)


def test_paths_decimated(geometry, anc_log, tmp_path):
    # 5001 rows at dt = 0.1 ms: the paths must be thinned to PATH_POINTS_MAX points.
    log = stretch(anc_log, 10 * anc_log.t.size, 1e-4)
    path = tmp_path / "long.rrd"
    rl.write_rrd(log, path, geometry=geometry)
    for entity in ("/world/reference_path", "/world/flown_path"):
        (chunk,) = [c for c in RrdReader(path).stream().filter(content=entity).to_chunks()
                    if c.entity_path == entity]
        strips = chunk.to_record_batch().column("LineStrips3D:strips").to_pylist()[0]
        assert len(strips) == 1 and 2 <= len(strips[0]) <= rl.PATH_POINTS_MAX


# --------------------------------------------------------------------------------------------
# Events


def test_events_and_exit(mujoco_rrd, mujoco_log):
    cols = temporal(mujoco_rrd, rl.EVENTS)
    text = [r[0] for r in cols["TextLog:text"]]
    level = [r[0] for r in cols["TextLog:level"]]
    assert text == ["saturation begins", "saturation ends", "exit: completed"]
    assert level == ["WARN", "INFO", "INFO"]
    np.testing.assert_array_equal(cols[rl.TIMELINE], t_ns(np.array([0.1, 0.25,
                                                                     mujoco_log.t[-1]])))


def test_failed_flight_exit_is_an_error(anc_log, geometry, tmp_path):
    # simulate() records its own exit event; without one, write_rrd adds it from the status.
    assert [e[2] for e in anc_log.events if e[2].startswith("exit")] == ["exit: completed"]
    log = dataclasses.replace(anc_log, status="diverged", message="tracking error too large",
                              events=[(0.2, "warning", "something odd")])
    path = tmp_path / "diverged.rrd"
    rl.write_rrd(log, path, geometry=geometry)
    events = rl.summarise_rrd(path)["events"]
    assert events[0] == [0.2, "WARN", "something odd"]
    assert events[-1] == [0.5, "ERROR", "exit: diverged (tracking error too large)"]
    assert len(events) == 2


def test_non_finite_rows_of_a_diverged_flight(anc_log, geometry, tmp_path):
    log = with_mujoco_fields(anc_log)
    for name in ("eta", "xi", "quat", "servo"):
        value = getattr(log, name).copy()
        value[-1] = np.nan
        setattr(log, name, value)
    log.status, log.message = "diverged", "non-finite state"
    path = tmp_path / "nan.rrd"
    rl.write_rrd(log, path, geometry=geometry)
    n = log.t.size
    assert temporal(path, "/plots/attitude/phi")[rl.TIMELINE].size == n  # NaN rows kept
    k = temporal(path, rl.VEHICLE)[rl.STEP_TIMELINE]  # no pose from the NaN row
    assert k[-1] < n - 1 and np.array_equal(k, temporal(path, "/world/vehicle/rotor1")["step"])
    result = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True,
                            timeout=60)
    assert result.returncode == 0


# --------------------------------------------------------------------------------------------
# Atomic writing


def leftovers(folder: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def test_invalid_field_leaves_existing_file(anc_log, geometry, tmp_path):
    path = tmp_path / "flight.rrd"
    path.write_bytes(b"previous contents")
    bad = dataclasses.replace(anc_log, eta=anc_log.eta[:, :2])
    with pytest.raises(ValueError, match="eta"):
        rl.write_rrd(bad, path, geometry=geometry)
    assert path.read_bytes() == b"previous contents"
    bad = dataclasses.replace(anc_log, events=[(0.1, "INFO")])
    with pytest.raises(ValueError, match="events"):
        rl.write_rrd(bad, path, geometry=geometry)
    assert path.read_bytes() == b"previous contents"
    assert leftovers(tmp_path, {"flight.rrd"}) == []


def test_failure_while_writing_leaves_existing_file(anc_log, geometry, tmp_path, monkeypatch,
                                                    anc_rrd):
    path = tmp_path / "flight.rrd"
    before = anc_rrd.read_bytes()
    path.write_bytes(before)
    real_send = rl._send
    seen = []

    def send_then_fail(rec, plan):
        real_send(rec, plan)  # the whole recording goes to the temporary file first
        seen.extend(p.name for p in tmp_path.iterdir())
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(rl, "_send", send_then_fail)
    with pytest.raises(RuntimeError, match="disk on fire"):
        rl.write_rrd(anc_log, path, geometry=geometry)
    assert len(seen) == 2  # the target and the temporary file beside it
    assert path.read_bytes() == before
    assert leftovers(tmp_path, {"flight.rrd"}) == []
    with pytest.raises(RuntimeError):
        rl.write_rrd(anc_log, tmp_path / "new.rrd", geometry=geometry)
    assert not (tmp_path / "new.rrd").exists()
    assert leftovers(tmp_path, {"flight.rrd"}) == []


def test_overwrites_existing_file(anc_log, geometry, tmp_path):
    path = tmp_path / "flight.rrd"
    path.write_bytes(b"old")
    rl.write_rrd(anc_log, path, geometry=geometry)
    assert rl.summarise_rrd(path)["steps"] == anc_log.t.size


# --------------------------------------------------------------------------------------------
# Summary


def test_summarise_a_log_window_log(model, geometry, tmp_path):
    """The time span is that of the control steps the log holds (an event at t = 0 does not
    widen it), and the 15 s RMS is n/a because the log holds 1 s of a 16 s flight."""
    params = vehicle_params(model)
    log = simulate(PaperPlant(params), make_controller("anc", params), 16.0, log_window=1.0)
    log.events.insert(0, (0.0, "WARN", "an event at the start"))
    path = tmp_path / "ring.rrd"
    rl.write_rrd(log, path, geometry=geometry)
    s = rl.summarise_rrd(path)
    assert s["steps"] == 1000
    assert s["time_span_s"] == [pytest.approx(15.001, abs=1e-9), pytest.approx(16.0, abs=1e-9)]
    assert s["rms_last_15s"] is None
    assert s["events"][0] == [0.0, "WARN", "an event at the start"]
    assert "n/a (the log holds 0.999 s)" in rl.format_summary(s)


def test_summarise(mujoco_rrd, mujoco_log):
    log = mujoco_log
    s = rl.summarise_rrd(mujoco_rrd)
    n = log.t.size
    assert s["steps"] == n
    for entity in rl.TRACKING_SERIES + (rl.ERROR_ETA, rl.ERROR_XI):
        assert s["rows"][entity] == n
    assert s["rows"]["/plots/excitation/rank"] == int(np.isfinite(log.exc_t).sum())
    assert s["time_span_s"] == [0.0, pytest.approx(log.t[-1], abs=1e-9)]
    np.testing.assert_array_equal(s["final_error"]["eta"], log.eta[-1] - log.eta_d[-1])
    np.testing.assert_array_equal(s["final_error"]["xi"], log.xi[-1] - log.xi_d[-1])
    assert s["rms_last_15s"] is None  # a 0.5 s flight
    assert s["events"][-1][1:] == ["INFO", "exit: completed"]
    assert s["flight"]["controller"] == "aftnc" and s["flight"]["plant"] == "paper"
    assert s["flight"]["steps"] == n
    assert "/world/vehicle/rotor1" in s["entities"]
    assert not any(e.startswith("/__") for e in s["entities"])
    text = rl.format_summary(s)
    assert f"{n} control steps" in text and "exit: completed" in text
    assert "/plots/errors/eta" in text


def stretch(log: FlightLog, n: int, dt: float) -> FlightLog:
    """``log`` resampled (by repeating rows) to n rows at period dt: a long flight, cheaply."""
    rows = np.arange(n) * log.t.size // n
    out = dataclasses.replace(log, dt=dt, t=np.arange(n) * dt, events=[])
    for name, value in vars(log).items():
        if isinstance(value, np.ndarray) and value.shape[:1] == log.t.shape and name != "t":
            setattr(out, name, value[rows])
    out.signals = {name: value[rows] for name, value in log.signals.items()}
    return out


def test_summarise_rms_last_15_s(aftnc_log, geometry, tmp_path):
    log = stretch(aftnc_log, 2001, 0.01)  # 20 s
    path = tmp_path / "long.rrd"
    rl.write_rrd(log, path, geometry=geometry)
    s = rl.summarise_rrd(path)
    assert s["rms_last_15s"]["window_s"] == [pytest.approx(5.0), pytest.approx(20.0)]
    sel = log.t >= 5.0 - 1e-9
    for key, err in (("eta", log.eta - log.eta_d), ("xi", log.xi - log.xi_d)):
        np.testing.assert_allclose(s["rms_last_15s"][key],
                                   np.sqrt(np.mean(err[sel] ** 2, axis=0)), rtol=1e-12)
    assert "RMS 5.000 .. 20.000 s" in rl.format_summary(s)


def test_summarise_bad_paths(tmp_path, anc_rrd):
    source = anc_rrd
    missing = tmp_path / "missing.rrd"
    with pytest.raises(ValueError, match="missing.rrd"):
        rl.summarise_rrd(missing)
    text = tmp_path / "notes.rrd"
    text.write_text("not a rerun file\n" * 10)
    with pytest.raises(ValueError, match="notes.rrd"):
        rl.summarise_rrd(text)
    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.rrd"):
        rl.summarise_rrd(empty)
    truncated = tmp_path / "truncated.rrd"
    truncated.write_bytes(source.read_bytes()[:5000])
    with pytest.raises(ValueError, match="truncated.rrd"):
        rl.summarise_rrd(truncated)
    with pytest.raises(ValueError, match=str(tmp_path.name)):
        rl.summarise_rrd(tmp_path)


# --------------------------------------------------------------------------------------------
# Speed


def test_write_20_s_flight(mujoco_log, geometry, tmp_path):
    """A 20 s flight at 1 kHz with every MuJoCo field: every step is written (its speed is
    measured by ``python scripts/bench.py --only rerun``)."""
    log = with_mujoco_fields(stretch(mujoco_log, 20001, 0.001))  # 20 s at 1 kHz
    path = tmp_path / "f20.rrd"
    rl.write_rrd(log, path, geometry=geometry)
    summary = rl.summarise_rrd(path)
    assert summary["steps"] == 20001
    for entity in rl.TRACKING_SERIES + (rl.ERROR_ETA, rl.ERROR_XI):
        assert summary["rows"][entity] == 20001, entity
    assert summary["time_span_s"] == [0.0, pytest.approx(20.0, abs=1e-9)]


def test_default_geometry_is_the_package_model(anc_log, geometry, tmp_path):
    path = tmp_path / "default.rrd"
    rl.write_rrd(anc_log, path)  # geometry=None: rotor_geometry(load_model())
    (chunk,) = [c for c in RrdReader(path).stream().filter(content="/world/vehicle/rotor2",
                                                           is_static=True).to_chunks()
                if c.entity_path == "/world/vehicle/rotor2"]
    translation = chunk.to_record_batch().column("Transform3D:translation").to_pylist()[0][0]
    np.testing.assert_allclose(translation, geometry.position[1], atol=1e-7)
