"""Videos of a flight (tiltquad.video) and what the .rrd holds of them and of the model's
geometry: the MP4's frames and times, the video stream read back from the .rrd, the option
checks, atomic writing, the backend check, and the logged geometry against MuJoCo's own poses."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from rerun.chunk import RrdReader

from tiltquad import frames, video
from tiltquad import rerun_log as rl
from tiltquad.allocation import Allocator
from tiltquad.control import make_controller
from tiltquad.plants import MujocoPlant
from tiltquad.sim import hook_step, simulate

RERUN = Path(sys.executable).with_name("rerun")
SIZE = (160, 120)  # small frames where the size does not matter
DURATION = 3.0
FPS = 30.0


@pytest.fixture(scope="module")
def backend() -> str:
    try:
        return video.check_backend()
    except video.BackendError as err:
        pytest.skip(f"no offscreen OpenGL backend on this machine: {err}")


@pytest.fixture(scope="module")
def recorded(backend, tmp_path_factory):
    """A 3 s MuJoCo AFTNC flight recorded at 30 fps, 160x120, with its .rrd."""
    folder = tmp_path_factory.mktemp("video")
    plant = MujocoPlant()
    options = video.video_options(folder / "flight.mp4", fps=FPS, size=SIZE,
                                  model=plant.render_model, dt=plant.dt)
    seen: dict[int, np.ndarray] = {}
    with video.VideoRecorder(plant, options, keep_samples=True,
                             on_frame=lambda k, rgb: seen.setdefault(k, rgb.copy())) as rec:
        log = simulate(plant, make_controller("aftnc", plant.params), DURATION,
                       allocator=Allocator(plant.model), hook=rec, hook_every=rec.every)
    rrd = folder / "flight.rrd"
    rl.write_rrd(log, rrd, plant.geometry, model=plant.render_model, video=rec.encoded)
    return {"plant": plant, "log": log, "rec": rec, "options": options, "rrd": rrd,
            "seen": seen, "folder": folder}


# --------------------------------------------------------------------------------------------
# Frames: how many, and when


def frame_steps(count: int, every: float) -> np.ndarray:
    return np.array([hook_step(i, every) for i in range(count)], dtype=np.int64)


def test_frame_schedule():
    every = video.frame_every(30, 1e-3)
    assert every == pytest.approx(1000 / 30, rel=1e-12)  # spread evenly: 33 or 34 steps
    assert list(frame_steps(7, every)) == [0, 33, 67, 100, 133, 167, 200]
    # Frame i is never more than half a step from i / fps.
    steps = frame_steps(3001, every)
    assert np.abs(steps * 1e-3 - np.arange(3001) / 30).max() <= 0.5e-3 + 1e-12
    assert video.frame_every(25, 1e-3) == 40 and isinstance(video.frame_every(25, 1e-3), int)
    assert video.frame_every(240, 1e-3) == pytest.approx(1000 / 240, rel=1e-12)
    assert video.frame_every(30, 0.05) == 1  # never less than one step
    assert video.frame_count(3000, every) == 91  # k = 0, 33, 67, ..., 3000
    assert video.frame_count(2999, every) == 90
    assert video.frame_count(3000, 40) == 76 and video.frame_count(2999, 40) == 75


def test_mp4_has_30_frames_a_second(recorded):
    log, rec = recorded["log"], recorded["rec"]
    assert log.status == "completed"
    steps = log.t.size - 1
    expected = video.frame_count(steps, rec.every)
    assert abs(expected - DURATION * FPS) <= 1 and rec.frames == expected
    info = video.read_video_info(recorded["options"].path)
    assert info["codec"] == "h264" and (info["width"], info["height"]) == SIZE
    assert info["frames"] == info["decoded"] == expected
    # 30 frames a second: the stream's rate, and the frames' times over the flight.
    assert info["rate"] == pytest.approx(FPS, rel=1e-3)
    assert (expected - 1) / info["pts_s"][-1] == pytest.approx(FPS, rel=1e-9)
    # Presentation times are the steps' times k dt: the video plays in real time.
    np.testing.assert_allclose(info["pts_s"], frame_steps(expected, rec.every) * log.dt,
                               atol=1e-9)
    np.testing.assert_array_equal(sorted(recorded["seen"]), frame_steps(expected, rec.every))


def test_mp4_frames_are_the_rendered_images(recorded):
    import av

    seen = recorded["seen"]
    with av.open(str(recorded["options"].path)) as container:
        decoded = [f.to_ndarray(format="rgb24").astype(float)
                   for _, f in zip(range(3), container.decode(video=0))]
    for i, image in enumerate(decoded):
        rendered = seen[hook_step(i, recorded["rec"].every)].astype(float)
        assert rendered.shape == (SIZE[1], SIZE[0], 3) and rendered.std() > 10  # a picture
        error = np.abs(image - rendered).mean()
        # Within the lossy coding's error, and far from the image upside down.
        assert error < 6.0, error
        assert np.abs(image - rendered[::-1]).mean() > 3 * error
    # The vehicle moves: the first and last frames differ by far more than the coding error.
    last = seen[max(seen)].astype(float)
    assert np.abs(last - seen[0].astype(float)).mean() > 10.0


# --------------------------------------------------------------------------------------------
# The .rrd


def video_rows(path: Path) -> dict[str, list]:
    rows: dict[str, list] = {"t": [], "step": [], "sample": [], "key": []}
    for chunk in RrdReader(path).stream().filter(content=rl.VIDEO, is_static=False).to_chunks():
        if chunk.entity_path != rl.VIDEO:
            continue
        batch = chunk.to_record_batch()
        rows["t"] += batch.column(rl.TIMELINE).cast("int64").to_pylist()
        rows["step"] += batch.column(rl.STEP_TIMELINE).to_pylist()
        rows["sample"] += [bytes(r[0]) for r in batch.column("VideoStream:sample").to_pylist()]
        rows["key"] += [r[0] for r in batch.column("VideoStream:is_keyframe").to_pylist()]
    return rows


def test_rrd_passes_verify(recorded):
    result = subprocess.run([str(RERUN), "rrd", "verify", str(recorded["rrd"])],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "without error" in result.stdout + result.stderr


def test_rrd_video_stream_on_sim_time(recorded):
    import av

    log, rec = recorded["log"], recorded["rec"]
    rows = video_rows(recorded["rrd"])
    steps = frame_steps(rec.frames, rec.every)
    assert len(rows["sample"]) == rec.frames == len(rec.encoded)
    np.testing.assert_array_equal(rows["step"], steps)
    np.testing.assert_array_equal(rows["t"], np.round(steps * log.dt * 1e9).astype(np.int64))
    # The same times as the series rows of those steps.
    t_series, _ = rl.read_series(recorded["rrd"], rl.ERROR_ETA)
    np.testing.assert_array_equal(rows["t"], t_series[steps])
    # Annex B access units that a decoder alone (no container) turns into every frame.
    assert all(s.startswith((b"\x00\x00\x00\x01", b"\x00\x00\x01")) for s in rows["sample"])
    assert rows["key"][0] and sum(rows["key"]) >= 1
    decoder = av.CodecContext.create("h264", "r")
    decoded = []
    for sample in rows["sample"]:
        decoded += decoder.decode(av.Packet(sample))
    decoded += decoder.decode(None)
    assert len(decoded) == rec.frames
    assert (decoded[0].width, decoded[0].height) == SIZE
    # The codec is static; the summary counts the frames.
    (chunk,) = [c for c in RrdReader(recorded["rrd"]).stream().filter(
        content=rl.VIDEO, is_static=True).to_chunks() if c.entity_path == rl.VIDEO]
    assert chunk.to_record_batch().column("VideoStream:codec").to_pylist()[0][0] == \
        0x61766331  # 'avc1': H.264
    summary = rl.summarise_rrd(recorded["rrd"])
    assert summary["video_frames"] == rec.frames
    assert f"video: {rec.frames} frames" in rl.format_summary(summary)


def test_blueprint_shows_the_video_beside_the_scene(recorded):
    reader = RrdReader(recorded["rrd"])
    (store,) = reader.blueprints()
    views = {}
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origin = batch.column("ViewBlueprint:space_origin").to_pylist()[0][0]
            views[origin] = batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
    assert views[rl.VIDEO] == "2D" and views[rl.WORLD] == "3D"


def test_without_video_nothing_is_paid(tmp_path):
    # With MUJOCO_GL=egl (or osmesa) in the environment `import mujoco` itself loads its GL
    # module: only what the flight adds to that counts.
    code = f"""
import sys
import mujoco
WATCHED = ("av", "OpenGL", "mujoco.egl", "mujoco.osmesa")
before = set(m for m in WATCHED if m in sys.modules)
import numpy as np
from tiltquad import video, rerun_log
from tiltquad.control import make_controller
from tiltquad.model import load_model, vehicle_params
from tiltquad.plants import PaperPlant
from tiltquad.sim import simulate
params = vehicle_params(load_model())
log = simulate(PaperPlant(params), make_controller("anc", params), 0.05)
rerun_log.write_rrd(log, {str(tmp_path / 'plain.rrd')!r})
print(sorted(m for m in WATCHED if m in sys.modules and m not in before))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
    entities = {c.entity_path for c in RrdReader(tmp_path / "plain.rrd").stream().to_chunks()}
    assert rl.VIDEO not in entities


# --------------------------------------------------------------------------------------------
# Checks before anything runs


BAD = [
    ({"fps": 0}, "0"), ({"fps": -5}, "-5"), ({"fps": float("nan")}, "nan"),
    ({"fps": float("inf")}, "inf"), ({"fps": 241}, "241"), ({"fps": "fast"}, "fast"),
    ({"fps": True}, "True"), ({"fps": 240, "dt": 0.01}, "240"),
    ({"size": "640x481"}, "640x481"), ({"size": "0x480"}, "0x480"), ({"size": "640"}, "640"),
    ({"size": "8x8"}, "8x8"), ({"size": "7680x4320"}, "7680x4320"), ({"size": "axb"}, "axb"),
    ({"size": (641, 480)}, "641"), ({"size": (640.5, 480)}, "640.5"),
    ({"camera": "nope"}, "nope"), ({"camera": ""}, "''"), ({"quality": "best"}, "best"),
]


@pytest.mark.parametrize("kwargs, named", BAD)
def test_bad_options_one_line_errors_nothing_written(kwargs, named, tmp_path):
    with pytest.raises(ValueError) as err:
        video.video_options(tmp_path / "out.mp4", **kwargs)
    message = str(err.value)
    assert "\n" not in message and named in message, message
    assert list(tmp_path.iterdir()) == []


def test_bad_paths(tmp_path):
    for path, named in ((tmp_path / "out.avi", "out.avi"),
                        (tmp_path / "missing" / "out.mp4", "missing"),
                        (tmp_path, str(tmp_path))):
        with pytest.raises(ValueError, match=None) as err:
            video.video_options(path)
        assert named in str(err.value) and "\n" not in str(err.value)
    assert list(tmp_path.iterdir()) == []


def test_camera_names_listed(model):
    with pytest.raises(ValueError, match="its cameras are track"):
        video.video_options("out.mp4", camera="front", model=model)
    assert video.video_options("out.mp4", camera="track", model=model).camera == "track"
    assert video.parse_size("1280X720") == (1280, 720)


def test_recorder_checks_options_against_the_plant(backend, tmp_path):
    plant = MujocoPlant()
    for options in (video.VideoOptions(tmp_path / "a.mp4", camera="nope"),
                    video.VideoOptions(tmp_path / "b.mp4", fps=2000.0),
                    video.VideoOptions(tmp_path / "c.mp4", width=161)):
        with pytest.raises(ValueError):
            video.VideoRecorder(plant, options)
    from tiltquad.plants import PaperPlant

    with pytest.raises(ValueError, match="needs a MuJoCo plant"):
        video.VideoRecorder(PaperPlant(plant.params), video.VideoOptions(tmp_path / "d.mp4"))
    assert list(tmp_path.iterdir()) == []


def test_backend_error_names_what_was_tried(monkeypatch):
    def fail(backend):
        raise OSError(f"lib{backend}.so: cannot open shared object file\nsecond line")

    monkeypatch.setattr(video, "_backend", None)
    monkeypatch.setattr(video, "_probe", fail)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(video.BackendError) as err:
        video.check_backend()
    message = str(err.value)
    assert "\n" not in message
    assert "tried egl (OSError: libegl.so" in message and "osmesa (OSError" in message
    assert "apt-get install" in message and "second line" not in message


# --------------------------------------------------------------------------------------------
# Atomic writing


def test_failed_flight_writes_nothing(backend, tmp_path):
    plant = MujocoPlant()
    target = tmp_path / "keep.mp4"
    target.write_bytes(b"old video")
    options = video.video_options(target, size=SIZE, model=plant.render_model)

    def boom(p, k):
        if k >= 66:
            raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        with video.VideoRecorder(plant, options) as rec:
            simulate(plant, make_controller("anc", plant.params), 0.5,
                     allocator=Allocator(plant.model), hook=lambda p, k: (rec(p, k), boom(p, k)),
                     hook_every=rec.every)
    assert target.read_bytes() == b"old video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.mp4"]
    # A recorder closed before any frame writes nothing either.
    empty = video.VideoRecorder(plant, video.video_options(tmp_path / "empty.mp4", size=SIZE))
    with pytest.raises(ValueError, match="no video frame"):
        empty.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.mp4"]


# --------------------------------------------------------------------------------------------
# The logged geometry against MuJoCo's own poses (no rendering needed)


@pytest.fixture(scope="module")
def posed_flight(tmp_path_factory):
    """A 1 s MuJoCo flight with MuJoCo's geom poses taken before every 100th step (each a row
    of the 50 Hz scene), and its .rrd drawn from the render model."""
    plant = MujocoPlant()
    seen: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def hook(p, k):
        d = p.render_data()
        seen[k] = (d.geom_xpos.copy(), d.geom_xmat.reshape(-1, 3, 3).copy())

    log = simulate(plant, make_controller("aftnc", plant.params), 1.0,
                   allocator=Allocator(plant.model), hook=hook, hook_every=100)
    path = tmp_path_factory.mktemp("pose") / "pose.rrd"
    rl.write_rrd(log, path, plant.geometry, model=plant.render_model)
    return plant, log, seen, path


def drawn_geoms(model) -> list[int]:
    """The geoms MuJoCo draws with its default options, without planes."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scene = mujoco.MjvScene(model, maxgeom=1000)
    mujoco.mjv_updateScene(model, data, mujoco.MjvOption(), None, mujoco.MjvCamera(),
                           mujoco.mjtCatBit.mjCAT_ALL, scene)
    return sorted(int(g.objid) for g in scene.geoms[:scene.ngeom]
                  if g.objtype == mujoco.mjtObj.mjOBJ_GEOM
                  and model.geom_type[g.objid] != mujoco.mjtGeom.mjGEOM_PLANE)


def compose(body_pos, body_rot, model, g):
    """World pose of geom g from its body's pose and its pose in the body."""
    local = frames.quat_to_rot(model.geom_quat[g])
    return body_pos + body_rot @ model.geom_pos[g], body_rot @ local


def spin_bodies(m) -> set[int]:
    """The bodies that turn with a propeller's spin hinge (and their children)."""
    hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
    out: set[int] = set()
    for b in range(m.nbody):
        c = b
        while c > 0:
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or ""
                     for j in range(m.body_jntadr[c], m.body_jntadr[c] + m.body_jntnum[c])
                     if m.jnt_type[j] == hinge]
            if any(n.startswith("spin") for n in names):
                out.add(b)
                break
            c = m.body_parentid[c]
    return out


def test_logged_poses_are_mujocos(posed_flight):
    plant, log, seen, path = posed_flight
    m = plant.render_model
    steps = np.array(sorted(seen))
    assert steps.size >= 8 and log.servo is not None and np.abs(log.servo).max() > 0.05
    geoms = drawn_geoms(m)
    # The poses the scene computes (float64, before Rerun stores them) are MuJoCo's, to 1e-9.
    # A propeller's angle about its spin axis is not drawn (at 1000 rad/s it turns 20 rad
    # between two scene samples): its geoms are compared by position and spin axis.
    spinning = spin_bodies(m)
    cols = lambda g: slice(2, 3) if m.geom_bodyid[g] in spinning else slice(0, 3)  # noqa: E731
    pos, quat = rl.body_poses(m, log, steps)
    for i, k in enumerate(steps):
        for g in geoms:
            b = m.geom_bodyid[g]
            p, r = compose(pos[i, b], frames.quat_to_rot(quat[i, b]), m, g)
            np.testing.assert_allclose(p, seen[k][0][g], rtol=0, atol=1e-9)
            np.testing.assert_allclose(r[:, cols(g)], seen[k][1][g][:, cols(g)], rtol=0,
                                       atol=1e-9)
    # Read back: every drawn geom sits on its body's logged transform. Rerun stores transforms
    # as float32, so they match to float32 resolution (6e-8 relative) on metre-scale values.
    chunks = RrdReader(path).stream().filter(content=f"{rl.BODIES}/**").to_chunks()
    static, temporal = {}, {}
    for c in chunks:
        batch = c.to_record_batch()
        if "Transform3D:translation" not in batch.schema.names:
            continue
        t = [r[0] for r in batch.column("Transform3D:translation").to_pylist()]
        q = [r[0] for r in batch.column("Transform3D:quaternion").to_pylist()]
        if c.is_static:
            static[c.entity_path] = (np.array(t[0]), np.array(q[0]))
        else:
            temporal.setdefault(c.entity_path, []).append(
                (batch.column(rl.STEP_TIMELINE).to_numpy(), np.array(t), np.array(q)))
    tol = 4 * np.finfo(np.float32).eps * 2.0  # |values| < 2 m
    for g in geoms:
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
        name = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
                or mujoco.mjtGeom(m.geom_type[g]).name.removeprefix("mjGEOM_").lower() + str(g))
        local_t, local_q = static[f"{rl.BODIES}/{body}/{name}"]
        local = frames.quat_to_rot(local_q[[3, 0, 1, 2]] / np.linalg.norm(local_q))
        ((k, t, q),) = temporal[f"{rl.BODIES}/{body}"]
        for step in steps:
            (row,) = np.flatnonzero(k == step)
            rot = frames.quat_to_rot(q[row][[3, 0, 1, 2]] / np.linalg.norm(q[row]))
            np.testing.assert_allclose(t[row] + rot @ local_t, seen[step][0][g], rtol=0,
                                       atol=tol)
            np.testing.assert_allclose((rot @ local)[:, cols(g)], seen[step][1][g][:, cols(g)],
                                       rtol=0, atol=tol)
    # Only the drawn geoms are there: no collision geoms, no floor.
    drawn = {e for e in static if e.count("/") == 4}
    assert len(drawn) == len(geoms)


# --------------------------------------------------------------------------------------------
# Fast quality: planes drawn as boxes, fewer facets


TILTED_PLANE = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05"/>
    <geom name="ramp" type="plane" size="2 3 0.1" pos="1 2 0.5" euler="0.3 -0.2 0.4"/>
    <body pos="0 0 1"><freejoint/><geom name="ball" type="sphere" size="0.1"/></body>
  </worldbody>
</mujoco>
"""


def _scene_of(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scene = mujoco.MjvScene(model, maxgeom=100)
    camera = mujoco.MjvCamera()
    mujoco.mjv_updateScene(model, data, mujoco.MjvOption(), mujoco.MjvPerturb(), camera,
                           mujoco.mjtCatBit.mjCAT_ALL, scene)
    return scene


def test_planes_are_drawn_as_boxes_whose_top_face_is_the_plane():
    """`planes_as_boxes` (no GL needed): each plane becomes a box of the plane's half-sizes
    (the given extent for an infinite one) and PLANE_BOX_THICKNESS, whose top face lies in
    the plane with the same centre and orientation; other geoms are left as they were."""
    model = mujoco.MjModel.from_xml_string(TILTED_PLANE)
    before = _scene_of(model)
    after = _scene_of(model)
    video.planes_as_boxes(after, extent=50.0)
    h = video.PLANE_BOX_THICKNESS
    kinds = []
    for i in range(before.ngeom):
        g0, g1 = before.geoms[i], after.geoms[i]
        mat = np.asarray(g0.mat, dtype=float).reshape(3, 3)
        np.testing.assert_allclose(g1.mat, g0.mat)  # orientation unchanged
        if g0.type != mujoco.mjtGeom.mjGEOM_PLANE:
            assert g1.type == g0.type
            np.testing.assert_allclose(g1.pos, g0.pos)
            np.testing.assert_allclose(g1.size, g0.size)
            continue
        assert g1.type == mujoco.mjtGeom.mjGEOM_BOX
        # The box's top face centre, pos + h n, is the plane's centre (float32 geometry).
        top = np.asarray(g1.pos, dtype=float) + h * mat[:, 2]
        np.testing.assert_allclose(top, g0.pos, atol=1e-6)
        sx, sy = (float(v) for v in g0.size[:2])
        expected = [sx if sx > 0 else 50.0, sy if sy > 0 else 50.0, h]
        np.testing.assert_allclose(g1.size, expected, rtol=1e-6)
        kinds.append("infinite" if sx <= 0 else "finite")
    assert sorted(kinds) == ["finite", "infinite"]


def test_fast_renderer_leaves_the_models_visual_settings(backend):
    """The fast renderer builds its meshes with fewer facets and no multisampling, and the
    caller's model keeps its own visual settings."""
    plant = MujocoPlant()
    q = plant.render_model.vis.quality
    before = (q.offsamples, q.numslices, q.numstacks)
    r = video.OffscreenRenderer(plant.render_model, *SIZE, quality="fast", backend=backend)
    try:
        image = r.render(plant.render_data())
        assert image.shape == (SIZE[1], SIZE[0], 3) and image.std() > 10  # a picture
    finally:
        r.close()
    assert (q.offsamples, q.numslices, q.numstacks) == before
    assert before[1] > video.FAST_SLICES and before[2] > video.FAST_STACKS
