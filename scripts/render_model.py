"""Render the picture of the model card (models/tiltquad.png) from models/scene.xml.

Headless: MuJoCo's EGL backend (MUJOCO_GL=egl, set here unless already set). The vehicle is
shown in its hover keyframe with the gimbals tilted (servo and push angles per rotor below) so
that the two-axis gimbals are visible.

    python scripts/render_model.py                 # writes models/tiltquad.png
    python scripts/render_model.py --out x.png --width 800 --height 600
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402  (after MUJOCO_GL: the backend is chosen on import)
import numpy as np  # noqa: E402

MODELS = Path(__file__).resolve().parent.parent / "models"
#: Servo and push angles of rotors 1..4 in the picture, rad.
TILT = {"servo": (0.35, -0.5, 0.6, -0.25), "push": (-0.4, 0.3, 0.5, -0.6)}


def render(width: int, height: int) -> np.ndarray:
    """The picture, (height, width, 3) uint8: the scene at hover, gimbals tilted (TILT), seen
    from above and in front of the vehicle."""
    model = mujoco.MjModel.from_xml_path(str(MODELS / "scene.xml"))
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    for kind, angles in TILT.items():
        for i, angle in enumerate(angles, start=1):
            data.qpos[model.jnt_qposadr[model.joint(f"{kind}{i}").id]] = angle
    for i in range(1, 5):  # blades at different angles
        data.qpos[model.jnt_qposadr[model.joint(f"spin{i}").id]] = 0.7 * i
    mujoco.mj_forward(model, data)
    camera = mujoco.MjvCamera()
    camera.lookat[:] = data.qpos[:3]
    camera.distance, camera.azimuth, camera.elevation = 1.25, 135.0, -28.0
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera)
        return renderer.render().copy()


def main() -> None:
    """Command line: render and write the PNG."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=MODELS / "tiltquad.png")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=400)
    args = ap.parse_args()
    from PIL import Image  # matplotlib's image backend, installed with it

    # A 256-colour palette: a third of the size of the RGB image, no visible loss here.
    image = Image.fromarray(render(args.width, args.height)).quantize(256)
    image.save(args.out, optimize=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
