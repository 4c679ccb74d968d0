"""``morphostyle render``: headless rendering of a motion file or the procedural performer to a file.

``morphostyle render <file.bvh | archive.zip::member.bvh | clip.npz> -o out.mp4|out.gif|out.png|frames/``
or ``morphostyle render --procedural [--seed --speed --actions] -o ...``. The input becomes a frame
source (``viewer/source.py``; the runtime's session recordings plug in there through
``register_opener``), every frame is drawn by the headless EGL renderer, and the images go to a
writer chosen by the output's suffix (``viewer/writers.py``): PNG (one still, ``--frame``, default
the middle frame), GIF (Pillow), MP4 (H.264 through the ffmpeg that ``imageio-ffmpeg`` ships, or the
system's), or a folder of numbered PNGs (an output ending in ``/`` or without a suffix). The camera either frames
the whole clip (``--camera fixed``) or follows the actors' roots (``follow``, the default). Bad
inputs and outputs are :class:`~morphostyle.errors.MorphoStyleError`\\ s, printed without a
traceback. Heavy imports (moderngl) stay inside the handler.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from morphostyle.errors import ConfigError, DataError, MorphoStyleError
from morphostyle.viewer.writers import open_writer, output_kind


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a motion file or the procedural performer to .mp4/.gif/.png or a folder of frames",
        description="Render skeleton motion headless (EGL) to a video, GIF, still or PNG frames.",
    )
    p.add_argument("input", nargs="?", help="a .bvh, archive.zip::member.bvh or .npz (joints/positions (T, 22, 3))")
    p.add_argument("-o", "--output", required=True, help="out.mp4, out.gif, out.png or a folder (frames/)")
    p.add_argument("--procedural", action="store_true", help="render the procedural performer instead of a file")
    p.add_argument("--seed", type=int, default=0, help="procedural performer seed (default 0)")
    p.add_argument("--speed", type=float, default=1.2, help="procedural walking speed, m/s (default 1.2)")
    p.add_argument("--actions", default=None,
                   help="procedural script, comma-separated: walk,turn_left,turn_right,stop,wave (default: random)")
    p.add_argument("--seconds", type=float, default=None,
                   help="duration to render (default: the whole file; 8 s for --procedural)")
    p.add_argument("--width", type=int, default=640, help="image width in pixels (default 640)")
    p.add_argument("--height", type=int, default=480, help="image height in pixels (default 480)")
    p.add_argument("--fps", type=float, default=None, help="output frame rate (default: the input's, 20)")
    p.add_argument("--camera", choices=("follow", "fixed"), default="follow",
                   help="follow the actors' roots, or frame the whole clip from a fixed point (default follow)")
    p.add_argument("--yaw", type=float, default=None, help="camera yaw in degrees (0: looking at the front)")
    p.add_argument("--pitch", type=float, default=None, help="camera pitch in degrees above the horizon")
    p.add_argument("--distance", type=float, default=None, help="camera distance in metres")
    p.add_argument("--frame", type=int, default=None, help="for a .png: which frame (default the middle one)")
    p.add_argument("--label", default=None, help="label above the actor (default: the file name)")
    p.add_argument("--no-overlay", action="store_true", help="no text panel")
    p.add_argument("--supersample", type=int, default=2, help="anti-aliasing factor 1..4 (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_render)
    from morphostyle.viewer.app import register as register_view  # the live window app ('view')

    register_view(subparsers)


# ---------------------------------------------------------------------------- the command


def _source(args: argparse.Namespace):
    from morphostyle.viewer.source import ProceduralSource, open_source

    if args.procedural == bool(args.input):
        raise ConfigError("give either an input file or --procedural", hint="morphostyle render --help")
    if args.procedural:
        actions = tuple(a.strip() for a in args.actions.split(",") if a.strip()) if args.actions else None
        seconds = 8.0 if args.seconds is None else args.seconds
        return ProceduralSource(seed=args.seed, speed=args.speed, fps=args.fps or 20.0, seconds=seconds,
                                actions=actions, label=args.label if args.label is not None else "procedural")
    return open_source(args.input, fps=args.fps, label=args.label)


def _render(args: argparse.Namespace) -> int:
    if args.seconds is not None and args.seconds <= 0:
        raise ConfigError(f"--seconds must be positive, got {args.seconds}")
    if args.fps is not None and not 0 < args.fps <= 120:
        raise ConfigError(f"--fps must be in (0, 120], got {args.fps}")
    if not (16 <= args.width <= 8192 and 16 <= args.height <= 8192):
        raise ConfigError(f"image size {args.width}x{args.height} is out of range", hint="use 16..8192 pixels")
    output_kind(args.output)  # a bad output kind fails before any work
    source = _source(args)
    fps = float(source.fps)
    limit = None if args.seconds is None else max(1, int(round(args.seconds * fps)))
    frames = []
    for f in source:
        if limit is not None and len(frames) >= limit:
            break
        frames.append(f)
    if not frames:
        raise DataError("the input has no frames")
    kind = output_kind(args.output)
    if kind == "png":
        idx = len(frames) // 2 if args.frame is None else args.frame
        if not 0 <= idx < len(frames):
            raise ConfigError(f"--frame {idx} is outside 0..{len(frames) - 1}")
        frames = [frames[idx]]
    if args.no_overlay:
        from dataclasses import replace

        from morphostyle.viewer.scene import Overlay

        frames = [replace(f, overlay=Overlay()) for f in frames]
    writer = open_writer(args.output, args.width, args.height, fps)

    from morphostyle.viewer.camera import CameraConfig, OrbitCamera
    from morphostyle.viewer.renderer import RenderConfig, Renderer

    cam_kw = {k: getattr(args, k) for k in ("yaw", "pitch", "distance") if getattr(args, k) is not None}
    camera = OrbitCamera(CameraConfig(**cam_kw))
    aspect = args.width / args.height
    if args.camera == "fixed":
        pts = np.concatenate([np.concatenate([a.positions for a in f.actors]) for f in frames])
        camera.frame_points(pts, aspect)
        if "distance" in cam_kw:
            camera.distance = cam_kw["distance"]
    elif "distance" not in cam_kw:
        first = np.concatenate([a.positions for a in frames[0].actors])
        camera.frame_points(first, aspect, margin=1.6)
        camera.distance = max(camera.distance, camera.config.distance)
    t0 = time.perf_counter()
    try:
        from tqdm import tqdm

        quiet = args.quiet or len(frames) < 30 or not sys.stderr.isatty()
        bar = tqdm(frames, desc="render", unit="frame", disable=quiet, file=sys.stderr)
        config = RenderConfig(supersample=args.supersample) if 1 <= args.supersample <= 4 else None
        if config is None:
            raise ConfigError(f"--supersample must be 1..4, got {args.supersample}")
        with Renderer(args.width, args.height, headless=True, config=config, camera=camera) as renderer:
            for i, f in enumerate(bar):
                if args.camera == "follow" and f.actors:
                    root = np.mean([a.positions[0] for a in f.actors], axis=0)
                    camera.follow(root, None if i == 0 else 1.0 / fps, height=camera.target[1])
                writer.add(renderer.render_frame(f.actors, f.overlay))
    finally:
        writer.close()
    dt = time.perf_counter() - t0
    what = f"{len(frames)} frame{'s' if len(frames) != 1 else ''}"
    print(f"wrote {args.output} ({what}, {args.width}x{args.height}, {fps:g} fps, rendered in {dt:.1f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``render`` alone (``python -m morphostyle.viewer.cli ...``)."""
    parser = argparse.ArgumentParser(prog="morphostyle")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["render", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except MorphoStyleError as err:
        print(f"morphostyle: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
