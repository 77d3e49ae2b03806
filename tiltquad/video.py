"""Videos of a flight: the MuJoCo plant rendered offscreen from one of its cameras, encoded to an
H.264 MP4 while it flies, and optionally kept as a Rerun video stream (docs/rerun.md). No paper
equation lives here.

A `VideoRecorder` is a hook of `tiltquad.sim.simulate`::

    from tiltquad import video
    options = video.video_options("flight.mp4", fps=30, size="640x480", camera="track",
                                  model=plant.render_model, dt=plant.dt)   # ValueError
    video.check_backend()                                                 # BackendError
    with video.VideoRecorder(plant, options, keep_samples=True) as recorder:
        log = simulate(plant, controller, 3.0, allocator=allocator,
                       hook=recorder, hook_every=recorder.every)
    write_rrd(log, "flight.rrd", model=plant.render_model, video=recorder.encoded)

Frames. Frame i is rendered before control step k_i = round(i every), ``every =
frame_every(fps, dt) = 1 / (fps dt)`` steps (`tiltquad.sim.hook_step`), from the plant's state
at step k_i: at 1 kHz and 30 fps, every = 33.3 and the frames fall on steps 0, 33, 67, 100,
..., never more than half a control step from i / fps. A flight of K control steps that
completes has ``frame_count(K, every)`` frames (the first at t = 0), e.g. 91 for 3 s. Frame
i has the presentation time k_i dt exactly, the time of the state it shows; the stream's
frame rate is fps, and the video plays in real time.

Memory stays bounded: each frame is encoded as soon as it is rendered and never kept as pixels;
with ``keep_samples`` the encoded frames (a few kB each) are kept for the .rrd.

Rendering uses its own OpenGL context from MuJoCo's EGL or OSMesa bindings (whichever works,
`check_backend`), independent of the ``MUJOCO_GL`` default of ``mujoco.Renderer``. The encoder
is PyAV's libx264. Heavy imports (PyAV, the GL bindings) happen only in the functions that use
them.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BackendError",
    "EncodedVideo",
    "OffscreenRenderer",
    "VideoOptions",
    "VideoRecorder",
    "check_backend",
    "frame_count",
    "frame_every",
    "parse_size",
    "planes_as_boxes",
    "read_video_info",
    "video_options",
    "DEFAULT_CAMERA",
    "DEFAULT_FPS",
    "DEFAULT_SIZE",
    "MAX_FPS",
    "MAX_SIZE",
    "QUALITIES",
]

DEFAULT_FPS = 30.0
"""Frames per simulated second by default."""
MAX_FPS = 240.0
"""Largest frame rate accepted, frames/s."""
DEFAULT_SIZE = (640, 480)
"""Default frame size (width, height), pixels."""
MAX_SIZE = (3840, 2160)
"""Largest frame size accepted (width, height), pixels."""
MIN_SIDE = 16
"""Smallest frame width or height accepted, pixels."""
DEFAULT_CAMERA = "track"
"""The camera of models/tiltquad.xml that follows the vehicle (``mode="trackcom"``)."""
QUALITIES = ("fast", "full")
"""Rendering settings: ``fast`` (default) draws without shadows, reflections and
multisampling, with at most `FAST_SLICES` x `FAST_STACKS` facets on round geoms and planes as
thin boxes (`planes_as_boxes`), a fraction of the cost on a software renderer and hardly
different from the tracking camera; ``full`` uses the model's own visual settings."""
FAST_SLICES = 16
"""``fast`` quality: most slices around round geoms (cylinders, spheres, ellipsoids, discs);
MuJoCo's default is 28."""
FAST_STACKS = 8
"""``fast`` quality: most stacks along round geoms; MuJoCo's default is 16."""
PLANE_BOX_THICKNESS = 1e-3
"""``fast`` quality: half-thickness of the box a plane is drawn as, m (its top face is the
plane)."""
BACKENDS = ("egl", "osmesa")
"""Offscreen OpenGL backends tried by `check_backend`, in order (``MUJOCO_GL`` first if it
names one of these or ``glfw``)."""
CODEC = "H264"
ENCODER = "libx264"
DEFAULT_CRF = 23
"""x264 constant rate factor: 0 lossless .. 51 worst; 23 is x264's default."""
DEFAULT_PRESET = "veryfast"
"""x264 preset: speed against file size at the same quality."""
KEYFRAME_INTERVAL_S = 2.0
"""Time between keyframes, s (where a player or Rerun can start decoding)."""

_INSTALL_HINT = ("install Mesa's EGL (Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri) "
                 "or OSMesa (apt-get install libosmesa6), or a GPU driver with EGL")


class BackendError(RuntimeError):
    """No way to render or encode a video on this machine; the message (one line) says what
    was tried and what to install."""


# --------------------------------------------------------------------------------------------
# Options, checked before anything runs


@dataclass(frozen=True)
class VideoOptions:
    """A checked video request (build it with `video_options`).

    Attributes:
        path: the MP4 file to write.
        fps: frames per second asked for, (0, MAX_FPS].
        width, height: frame size, pixels, even, within MIN_SIDE..MAX_SIZE.
        camera: name of a camera of the model.
        quality: one of `QUALITIES`.
    """

    path: Path
    fps: float = DEFAULT_FPS
    width: int = DEFAULT_SIZE[0]
    height: int = DEFAULT_SIZE[1]
    camera: str = DEFAULT_CAMERA
    quality: str = "fast"

    def every(self, dt: float) -> float:
        """Control steps between frames for control period ``dt`` (s): `frame_every`."""
        return frame_every(self.fps, dt)


def frame_every(fps: float, dt: float) -> float:
    """Control steps between two frames, 1 / (fps dt) (at least 1), for ``fps`` frames/s and
    control period ``dt`` s: an int when it is one to 1e-9 (25 fps at 1 kHz: 40), else a
    float (30 fps at 1 kHz: 33.33; frame i falls on step round(i every))."""
    every = max(1.0, 1.0 / (float(fps) * float(dt)))
    nearest = round(every)
    return int(nearest) if abs(every - nearest) <= 1e-9 * every else every


def frame_count(steps: int, every: float) -> int:
    """Frames of a completed flight of ``steps`` control steps with frame i before step
    round(i every), i = 0, 1, ... (`tiltquad.sim.hook_calls`): 91 for 3000 steps at every =
    1000/30."""
    from .sim.flight import hook_calls

    return hook_calls(int(steps), every)


def parse_size(size: str | tuple[int, int] | list[int]) -> tuple[int, int]:
    """``"640x480"`` (or ``(640, 480)``) -> (width, height) in pixels.

    Raises:
        ValueError: not WxH with positive even integers within MIN_SIDE..MAX_SIZE (H.264 with
            4:2:0 chroma needs even sides); the message names the value.
    """
    raw = size
    if isinstance(size, str):
        parts = size.strip().lower().replace("×", "x").split("x")
        try:
            if len(parts) != 2:
                raise ValueError
            w, h = (int(p.strip()) for p in parts)
        except ValueError:
            raise ValueError(f"video size must be WIDTHxHEIGHT in pixels, e.g. 640x480, got "
                             f"{raw!r}") from None
    else:
        try:
            w, h = size
            if any(isinstance(v, bool) or not float(v).is_integer() for v in (w, h)):
                raise ValueError
            w, h = int(w), int(h)
        except (TypeError, ValueError):
            raise ValueError(f"video size must be (width, height) in whole pixels, got "
                             f"{raw!r}") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"video size must be positive, got {raw!r}")
    if w % 2 or h % 2:
        raise ValueError(f"video size must have even width and height (H.264), got {raw!r}")
    if w < MIN_SIDE or h < MIN_SIDE:
        raise ValueError(f"video size {raw!r} is too small: at least {MIN_SIDE}x{MIN_SIDE}")
    if w > MAX_SIZE[0] or h > MAX_SIZE[1]:
        raise ValueError(f"video size {raw!r} is too large: at most "
                         f"{MAX_SIZE[0]}x{MAX_SIZE[1]}")
    return w, h


def _parse_fps(fps: Any, dt: float | None) -> float:
    if isinstance(fps, bool):
        raise ValueError(f"video fps must be a number of frames per second, got {fps!r}")
    try:
        value = float(fps.strip()) if isinstance(fps, str) else float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"video fps must be a number of frames per second, got {fps!r}") \
            from None
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"video fps must be positive and finite, got {fps!r}")
    if value > MAX_FPS:
        raise ValueError(f"video fps {fps!r} is too high: at most {MAX_FPS:g}")
    if dt is not None and value * dt > 1.0 + 1e-9:
        raise ValueError(f"video fps {fps!r} is above the control rate {1.0 / dt:g} Hz (one "
                         "frame per control step at most)")
    return value


def _camera_names(model) -> list[str]:
    import mujoco

    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) or f"#{i}"
            for i in range(model.ncam)]


def _camera_id(model, camera: str) -> int:
    import mujoco

    if not isinstance(camera, str) or not camera:
        raise ValueError(f"video camera must be the name of a camera of the model, got "
                         f"{camera!r}")
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam < 0:
        names = _camera_names(model)
        have = ("its cameras are " + ", ".join(names)) if names else "it has no cameras"
        raise ValueError(f"video camera {camera!r} is not in the model: {have}")
    return cam


def video_options(
    path: str | os.PathLike[str],
    *,
    fps: float | str = DEFAULT_FPS,
    size: str | tuple[int, int] = DEFAULT_SIZE,
    camera: str = DEFAULT_CAMERA,
    quality: str = "fast",
    model: Any = None,
    dt: float | None = None,
) -> VideoOptions:
    """Check a video request before anything runs; nothing is written or rendered.

    Args:
        path: the MP4 file to write (``.mp4``; its folder must exist and be writable).
        fps: frames per second, positive, at most `MAX_FPS` (and at most 1 / dt).
        size: ``"WxH"`` or (width, height), pixels: `parse_size`.
        camera: a camera name of ``model`` (``track``: the one following the vehicle).
        quality: one of `QUALITIES`.
        model: the MuJoCo model that will be rendered (``plant.render_model``); default the
            package's scene (`tiltquad.model.load_model(scene=True)`).
        dt: the control period, s, if known (fps is then checked against 1 / dt).

    Returns:
        The `VideoOptions`.

    Raises:
        ValueError: a bad path, fps, size, camera or quality; one line naming the value.
    """
    from .io import check_writable

    p = Path(path)
    if p.suffix.lower() != ".mp4":
        raise ValueError(f"video file {str(p)!r} must end in .mp4 (an H.264 MP4 is written)")
    check_writable(p, "video file")
    value = _parse_fps(fps, dt)
    w, h = parse_size(size)
    if quality not in QUALITIES:
        raise ValueError(f"video quality must be one of {', '.join(QUALITIES)}, got "
                         f"{quality!r}")
    if model is None:
        from .model import load_model

        model = load_model(scene=True)
    _camera_id(model, camera)
    return VideoOptions(path=p, fps=value, width=w, height=h, camera=camera, quality=quality)


# --------------------------------------------------------------------------------------------
# Backends


_backend: str | None = None


def _context_class(backend: str):
    """MuJoCo's GLContext class of ``backend`` (importing it may raise)."""
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "glfw":
        from mujoco.glfw import GLContext
    else:
        raise ValueError(f"unknown OpenGL backend {backend!r}")
    return GLContext


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")


def _probe(backend: str) -> None:
    """Create, use and free a tiny context of ``backend``; raise if that fails."""
    platform = os.environ.get("PYOPENGL_PLATFORM", "").lower()
    if "OpenGL.platform" in sys.modules and platform and platform != backend:
        raise RuntimeError(f"PyOpenGL is already set up for {platform!r} in this process")
    ctx = _context_class(backend)(16, 16)
    try:
        ctx.make_current()
    finally:
        ctx.free()


def _check_encoder() -> None:
    try:
        import av
    except ImportError as err:
        raise BackendError(f"cannot encode video: PyAV is not installed ({_one_line(err)}); "
                           "pip install av") from None
    if ENCODER not in av.codecs_available:
        raise BackendError(f"cannot encode video: this PyAV build has no {ENCODER} encoder; "
                           "install PyAV's binary wheel (pip install av)")


def check_backend() -> str:
    """Find an offscreen OpenGL backend and check the H.264 encoder, before a flight starts.

    Tries ``MUJOCO_GL`` first if it names ``egl``, ``osmesa`` or ``glfw``, then `BACKENDS` in
    order; the first that creates a context is used by every `VideoRecorder` of this process
    (remembered). Returns its name.

    Raises:
        BackendError: no backend works (one line: each backend tried and why it failed, and
            what to install), or PyAV or its libx264 encoder is missing.
    """
    global _backend
    _check_encoder()
    if _backend is not None:
        return _backend
    env = os.environ.get("MUJOCO_GL", "").strip().lower()
    order = [env] if env in ("egl", "osmesa", "glfw") else []
    order += [b for b in BACKENDS if b not in order]
    tried = []
    for backend in order:
        try:
            _probe(backend)
        except Exception as err:  # ImportError, OSError, RuntimeError, GL errors ...
            tried.append(f"{backend} ({_one_line(err)})")
            continue
        _backend = backend
        return backend
    raise BackendError("no OpenGL backend for offscreen rendering: tried "
                       + "; ".join(tried) + f"; {_INSTALL_HINT}")


# --------------------------------------------------------------------------------------------
# Rendering


def planes_as_boxes(scene, extent: float) -> None:
    """Draw the plane geoms of a `mujoco.MjvScene` as thin boxes whose top face is the plane
    (``fast`` quality): MuJoCo draws a plane as a fine grid of quads whatever its size, which
    costs a software rasteriser more than the whole vehicle; a box face is a few quads.

    Args:
        scene: the scene after `mujoco.mjv_updateScene` (changed in place).
        extent: half-size of a box drawn for an infinite plane (size 0), m; the camera's far
            clipping distance is enough. A finite plane keeps its half-sizes.
    """
    import mujoco

    plane, box = mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_BOX
    h = PLANE_BOX_THICKNESS
    for i in range(scene.ngeom):
        g = scene.geoms[i]
        if g.type != plane:
            continue
        normal = np.asarray(g.mat, dtype=float).reshape(3, 3)[:, 2]
        size = np.asarray(g.size, dtype=float)
        g.type = box
        g.pos[:] = np.asarray(g.pos, dtype=float) - h * normal
        g.size[:] = [size[0] if size[0] > 0 else extent, size[1] if size[1] > 0 else extent, h]


class OffscreenRenderer:
    """Offscreen renderer of one camera of a MuJoCo model, on its own OpenGL context.

    Args:
        model: the MuJoCo model (its visual settings are read, and left as they were).
        width, height: image size, pixels.
        camera: name of a camera of the model.
        quality: one of `QUALITIES`.
        backend: ``egl``, ``osmesa`` or ``glfw``; default `check_backend`'s choice.

    Attributes:
        gl_renderer: the OpenGL renderer's name (e.g. ``llvmpipe``: software rendering).
    """

    def __init__(self, model, width: int, height: int, camera: str = DEFAULT_CAMERA,
                 quality: str = "fast", backend: str | None = None) -> None:
        import mujoco

        if backend is None:
            backend = check_backend()
        self.model = model
        self.width, self.height = width, height
        self._ctx = _context_class(backend)(width, height)
        self._ctx.make_current()
        # The offscreen buffer is sized from the model's visual settings when the context is
        # made: enlarge them for that moment only (the caller's model is left as it was).
        vis = model.vis
        q = vis.quality
        saved = (vis.global_.offwidth, vis.global_.offheight, q.offsamples, q.numslices,
                 q.numstacks)
        try:
            vis.global_.offwidth = max(width, saved[0])
            vis.global_.offheight = max(height, saved[1])
            if quality == "fast":  # the round geoms' meshes are built with the context
                q.offsamples = 0
                q.numslices = min(q.numslices, FAST_SLICES)
                q.numstacks = min(q.numstacks, FAST_STACKS)
            self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        except BaseException:
            self._ctx.free()
            raise
        finally:
            (vis.global_.offwidth, vis.global_.offheight, q.offsamples, q.numslices,
             q.numstacks) = saved
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        try:
            from OpenGL import GL

            self.gl_renderer = GL.glGetString(GL.GL_RENDERER).decode(errors="replace")
        except Exception:  # only informative
            self.gl_renderer = "unknown"
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._scene = mujoco.MjvScene(model, maxgeom=10000)
        self._option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = _camera_id(model, camera)
        flags = mujoco.mjtRndFlag
        self._flags = ([(flags.mjRND_SHADOW, 0), (flags.mjRND_REFLECTION, 0)]
                       if quality == "fast" else [])
        self._plane_extent = (float(vis.map.zfar * model.stat.extent) if quality == "fast"
                              else None)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    def render(self, data) -> np.ndarray:
        """The camera's view of ``data`` (an MjData of the model), (height, width, 3) uint8,
        top row first; a view of an internal buffer overwritten by the next call."""
        import mujoco

        self._ctx.make_current()
        mujoco.mjv_updateScene(self.model, data, self._option, self._perturb, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        for flag, value in self._flags:
            self._scene.flags[flag] = value
        if self._plane_extent is not None:
            planes_as_boxes(self._scene, self._plane_extent)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        mujoco.mjr_render(self._rect, self._scene, self._mjr)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._mjr)
        return self._pixels[::-1]  # OpenGL's rows start at the bottom

    def close(self) -> None:
        if self._ctx is not None:
            self._ctx.make_current()
            self._mjr.free()
            self._ctx.free()
            self._ctx = None


# --------------------------------------------------------------------------------------------
# Encoded frames, for the .rrd


@dataclass(frozen=True)
class EncodedVideo:
    """The encoded frames of a recorded video, for `tiltquad.rerun_log.write_rrd`.

    Attributes:
        samples: one H.264 access unit per frame in Annex B form (start codes; every keyframe
            carries its SPS and PPS), as Rerun's ``VideoStream`` wants them; F entries.
        steps: control step k of each frame, (F,) int64, increasing; the frame shows the state
            at t = k dt.
        keyframes: whether each sample is a keyframe (IDR), (F,) bool.
        dt: the control period, s.
        width, height: frame size, pixels.
        fps: frame rate, frames per simulated second (1 / (every dt)).
        camera: the camera's name.
        codec: ``"H264"``.
    """

    samples: tuple[bytes, ...]
    steps: np.ndarray
    keyframes: np.ndarray
    dt: float
    width: int
    height: int
    fps: float
    camera: str
    codec: str = CODEC

    @property
    def t(self) -> np.ndarray:
        """Frame times k dt, (F,), s (computed as the flight log's times are)."""
        return self.steps.astype(np.float64) * self.dt

    def __len__(self) -> int:
        return len(self.samples)


def _annex_b_headers(extradata: bytes | None) -> bytes:
    """The SPS and PPS of an H.264 stream as Annex B NAL units, from the encoder's extradata
    (Annex B already, or an avcC record)."""
    if not extradata:
        return b""
    if extradata.startswith((b"\x00\x00\x01", b"\x00\x00\x00\x01")):
        return bytes(extradata)
    # avcC: version, profile, compat, level, 0xFC|len-1, 0xE0|numSPS, (len16, sps)*, numPPS, ...
    out, pos = bytearray(), 5
    for count_mask in (0x1F, 0xFF):
        count = extradata[pos] & count_mask
        pos += 1
        for _ in range(count):
            size = int.from_bytes(extradata[pos:pos + 2], "big")
            out += b"\x00\x00\x00\x01" + extradata[pos + 2:pos + 2 + size]
            pos += 2 + size
    return bytes(out)


# --------------------------------------------------------------------------------------------
# The recorder


class VideoRecorder:
    """Render and encode a flight while it flies: a hook for `tiltquad.sim.simulate`.

    Use it as a context manager around the flight and pass ``hook=recorder,
    hook_every=recorder.every``. On a normal exit the MP4 is finished and renamed onto
    ``options.path`` (written atomically: until then it is a hidden temporary file beside it);
    if the block raises, the temporary file is deleted and an existing file at the path is left
    as it was. A flight that ends early (diverged, floor) still gives a video up to its end.

    Args:
        plant: the MuJoCo plant that will fly (`tiltquad.plants.MujocoPlant`: its
            ``render_model``, ``render_data()`` and ``dt`` are used).
        options: from `video_options`.
        keep_samples: keep the encoded frames (`encoded`) for the .rrd (a few kB a frame).
        on_frame: called as ``on_frame(k, rgb)`` after each frame is rendered, ``rgb`` the
            (height, width, 3) uint8 image (valid only during the call), e.g. for thumbnails.
        crf: x264 constant rate factor (0..51).
        preset: x264 preset (``ultrafast`` .. ``veryslow``).

    Attributes:
        every: control steps between frames (`frame_every`; a float spreads them evenly).
        frames: frames rendered so far.
        render_s, encode_s: time spent rendering and encoding so far, s.
        encoded: the `EncodedVideo` after a successful close with ``keep_samples``, else None.

    Raises:
        ValueError: ``options`` do not fit the plant (camera missing, fps above the control
            rate) or the plant has no render model (the paper plant); nothing is written then.
        BackendError: no OpenGL backend or no encoder (`check_backend`).
    """

    def __init__(self, plant: Any, options: VideoOptions, *, keep_samples: bool = False,
                 on_frame: Callable[[int, np.ndarray], None] | None = None,
                 crf: int = DEFAULT_CRF, preset: str = DEFAULT_PRESET) -> None:
        model = getattr(plant, "render_model", None)
        if model is None or not callable(getattr(plant, "render_data", None)):
            raise ValueError(f"a video needs a MuJoCo plant (render_model, render_data), got "
                             f"{type(plant).__name__}")
        self.dt = float(plant.dt)
        _parse_fps(options.fps, self.dt)
        _camera_id(model, options.camera)
        parse_size((options.width, options.height))
        if options.quality not in QUALITIES:
            raise ValueError(f"video quality must be one of {', '.join(QUALITIES)}, got "
                             f"{options.quality!r}")
        if isinstance(crf, bool) or not isinstance(crf, int) or not 0 <= crf <= 51:
            raise ValueError(f"x264 crf must be an integer in 0..51, got {crf!r}")
        backend = check_backend()
        self.options = options
        self.plant = plant
        self.every = options.every(self.dt)
        self.fps = 1.0 / (self.every * self.dt)
        self.frames = 0
        self.render_s = 0.0
        self.encode_s = 0.0
        self.encoded: EncodedVideo | None = None
        self._keep = bool(keep_samples)
        self._on_frame = on_frame
        self._samples: list[bytes] = []
        self._steps: list[int] = []
        self._keyframes: list[bool] = []
        self._headers = b""
        self._last_k = -1
        self._closed = False
        self._stack = ExitStack()
        try:
            self._renderer = OffscreenRenderer(model, options.width, options.height, options.camera,
                                       options.quality, backend)
            self._stack.callback(self._renderer.close)
            self._open_encoder(crf, preset)
        except BaseException:
            self._stack.__exit__(*sys.exc_info())
            raise

    def _open_encoder(self, crf: int, preset: str) -> None:
        import av

        from .io import atomic_path

        tmp = self._stack.enter_context(atomic_path(self.options.path, suffix=".mp4"))
        container = av.open(str(tmp), mode="w", format="mp4")
        self._stack.callback(container.close)
        time_base = Fraction(self.dt).limit_denominator(1_000_000)
        if not math.isclose(float(time_base), self.dt, rel_tol=1e-12):
            time_base = Fraction(self.dt)
        # The nominal rate (30/1 at 30 fps); each frame's pts is the step of its state.
        rate = Fraction(1, 1) / (Fraction(self.every).limit_denominator(100_000) * time_base)
        stream = container.add_stream(ENCODER, rate=rate)
        stream.width, stream.height = self.options.width, self.options.height
        stream.pix_fmt = "yuv420p"
        ctx = stream.codec_context
        ctx.time_base = time_base
        ctx.max_b_frames = 0  # Rerun's video streams take no B-frames; pts = dts
        ctx.gop_size = max(1, int(round(KEYFRAME_INTERVAL_S * self.fps)))
        stream.options = {"preset": str(preset), "crf": str(crf)}
        self._container, self._stream, self._time_base = container, stream, time_base

    def __call__(self, plant: Any, k: int) -> None:
        """Render the plant at control step ``k`` and encode the frame (the simulate hook)."""
        import time

        import av

        if self._closed:
            raise RuntimeError("the video recorder is closed")
        if plant is not self.plant:
            raise ValueError("the video recorder was made for another plant")
        k = int(k)
        if k <= self._last_k:
            raise ValueError(f"video frames must come in increasing steps: {k} after "
                             f"{self._last_k}")
        t0 = time.perf_counter()
        rgb = self._renderer.render(plant.render_data())
        t1 = time.perf_counter()
        if self._on_frame is not None:
            self._on_frame(k, rgb)
        t2 = time.perf_counter()
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = k
        frame.time_base = self._time_base
        self._mux(self._stream.encode(frame))
        self.render_s += t1 - t0
        self.encode_s += time.perf_counter() - t2
        self.frames += 1
        self._last_k = k

    def _mux(self, packets) -> None:
        for packet in packets:
            if self._keep:
                data = bytes(packet)
                if packet.is_keyframe:
                    if not self._headers:
                        self._headers = _annex_b_headers(self._stream.codec_context.extradata)
                    data = self._headers + data
                self._samples.append(data)
                self._steps.append(int(packet.pts))
                self._keyframes.append(bool(packet.is_keyframe))
            self._container.mux(packet)

    def close(self) -> Path:
        """Flush the encoder, finish the MP4 and move it onto ``options.path``; returns the
        path. Raises ValueError (and writes nothing) if no frame was recorded."""
        if self._closed:
            return self.options.path
        self._closed = True
        try:
            if not self.frames:
                raise ValueError(f"no video frame was recorded for {str(self.options.path)!r}")
            self._mux(self._stream.encode())
        except BaseException:
            self._stack.__exit__(*sys.exc_info())
            raise
        self._stack.close()  # container, then the atomic rename, then the GL context
        if self._keep:
            self.encoded = EncodedVideo(
                samples=tuple(self._samples), steps=np.array(self._steps, dtype=np.int64),
                keyframes=np.array(self._keyframes, dtype=bool), dt=self.dt,
                width=self.options.width, height=self.options.height, fps=self.fps,
                camera=self.options.camera)
            self._samples = []
        return self.options.path

    def abort(self) -> None:
        """Stop without writing: the temporary file is deleted, an existing file at the path
        is left as it was."""
        if self._closed:
            return
        self._closed = True
        error = RuntimeError("video recording aborted")
        self._stack.__exit__(RuntimeError, error, None)

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __del__(self) -> None:  # a recorder dropped without close: no temporary file left
        try:
            if not self._closed:
                self.abort()
        except Exception:
            pass


# --------------------------------------------------------------------------------------------
# Reading back


def read_video_info(path: str | os.PathLike[str], *, decode: bool = True) -> dict[str, Any]:
    """What a video file holds, read with PyAV.

    Args:
        path: the video file.
        decode: also decode every frame and count them (else only the container's count).

    Returns:
        ``{"codec", "width", "height", "frames" (the container's count), "decoded" (frames
        decoded, or None), "pts_s" (presentation times of the decoded frames, s, or None),
        "rate" (the stream's average frame rate, frames/s, as ffprobe's avg_frame_rate),
        "duration_s"}``.

    Raises:
        ValueError: the file is missing or holds no video stream.
    """
    import av

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no such video file: {str(p)!r}")
    with av.open(str(p)) as container:
        if not container.streams.video:
            raise ValueError(f"{str(p)!r} holds no video stream")
        stream = container.streams.video[0]
        info: dict[str, Any] = {
            "codec": stream.codec_context.name, "width": stream.codec_context.width,
            "height": stream.codec_context.height, "frames": int(stream.frames),
            "decoded": None, "pts_s": None,
            "rate": float(stream.average_rate) if stream.average_rate else None,
            "duration_s": (float(stream.duration * stream.time_base)
                           if stream.duration is not None else None),
        }
        if decode:
            pts = [float(f.pts * f.time_base) for f in container.decode(stream)]
            info["decoded"], info["pts_s"] = len(pts), pts
    return info
