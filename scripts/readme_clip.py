"""Fly the paper's scenario in MuJoCo with AFTNC for a few seconds and write the README's clip:
an animated GIF (``.gif``) or a PNG filmstrip (``.png``) of the tracking camera, from the same
video recorder as ``tiltquad fly --video`` (tiltquad.video). A thin wrapper:

    python scripts/readme_clip.py [--out docs/img/flight.gif] [--duration 4] [--fps 10]
                                  [--size 240x180] [--colors 128] [--strip-frames 6]
                                  [--mp4 PATH]
"""

import argparse
import tempfile
from pathlib import Path

from tiltquad import video
from tiltquad.allocation import Allocator
from tiltquad.control import make_controller
from tiltquad.io import save_with
from tiltquad.plants import MujocoPlant
from tiltquad.sim import simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="docs/img/flight.gif",
                        help=".gif: an animation; .png: a filmstrip")
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--fps", type=float, default=10.0)
    parser.add_argument("--size", default="240x180")
    parser.add_argument("--colors", type=int, default=128, help="GIF palette size")
    parser.add_argument("--camera", default=video.DEFAULT_CAMERA)
    parser.add_argument("--strip-frames", type=int, default=6,
                        help="frames in a PNG filmstrip, evenly spaced")
    parser.add_argument("--mp4", default=None, help="also keep the MP4 here")
    args = parser.parse_args()
    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".png"):
        parser.error(f"--out must end in .gif or .png, got {args.out!r}")
    if not 2 <= args.colors <= 256:
        parser.error(f"--colors must be in 2..256, got {args.colors}")
    if args.strip_frames < 1:
        parser.error(f"--strip-frames must be at least 1, got {args.strip_frames}")

    from PIL import Image

    plant = MujocoPlant()
    with tempfile.TemporaryDirectory() as tmp:
        mp4 = Path(args.mp4) if args.mp4 else Path(tmp) / "clip.mp4"
        options = video.video_options(mp4, fps=args.fps, size=args.size, camera=args.camera,
                                      model=plant.render_model, dt=plant.dt)
        video.check_backend()
        images: list[Image.Image] = []
        with video.VideoRecorder(
            plant, options, on_frame=lambda k, rgb: images.append(Image.fromarray(rgb.copy()))
        ) as recorder:
            log = simulate(plant, make_controller("aftnc", plant.params), args.duration,
                           allocator=Allocator(plant.model), plant_name="mujoco",
                           hook=recorder, hook_every=recorder.every)

    if out.suffix.lower() == ".gif":
        # One palette for all frames (from a mosaic of eight of them), no dithering: far
        # smaller than per-frame dithered palettes.
        picks = images[:: max(1, len(images) // 8)][:8]
        w, h = picks[0].size
        mosaic = Image.new("RGB", (w * len(picks), h))
        for i, im in enumerate(picks):
            mosaic.paste(im, (i * w, 0))
        palette = mosaic.quantize(colors=args.colors, method=Image.Quantize.FASTOCTREE)
        frames = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
        duration_ms = round(1000 * recorder.every * plant.dt)

        def write(tmp_path: Path) -> None:
            frames[0].save(tmp_path, format="GIF", save_all=True, append_images=frames[1:],
                           duration=duration_ms, loop=0, optimize=True)
    else:
        n = min(args.strip_frames, len(images))
        picks = [images[round(i * (len(images) - 1) / max(n - 1, 1))] for i in range(n)]
        w, h = picks[0].size
        strip = Image.new("RGB", (w * n, h))
        for i, im in enumerate(picks):
            strip.paste(im, (i * w, 0))

        def write(tmp_path: Path) -> None:
            strip.save(tmp_path, format="PNG", optimize=True)

    save_with(out, write)
    print(f"{log.status}: {args.duration:g} s, {recorder.frames} frames at "
          f"{recorder.fps:.1f} fps ({recorder.render_s / recorder.frames * 1e3:.0f} ms render, "
          f"{recorder.encode_s / recorder.frames * 1e3:.0f} ms encode per frame) -> {out} "
          f"({out.stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
