"""``morphostyle demo``: the live demo, from a fresh machine, in one command.

It loads the shipped model (``model/weights/``; when the trained checkpoints are not all there it
stops with an error that says which are missing; ``--untrained`` runs the untrained model of the same
size, labelled as such, whose output is not stylised), starts a
worker in a thread on free loopback ports (``tcp://127.0.0.1:0``, ROUTER and PUB), and streams the
procedural performer (``viewer/procedural.py``; or ``--bvh``) through it as canonical 20 fps
positions with the style, body and alpha asked for, in stream mode (hop 10, lookahead 10: 1 s of
latency by construction) unless ``--mode chunk``. The frames are drawn from the worker's PUB socket
by the live viewer (``viewer/live.py``, ``viewer/app.py``): the input on the left, the stylised output
on the target body on the right, each labelled, with style, body, alpha, frame rate and latency in the
overlay. With a display the window is live and its keys steer the stream (the demo owns it: the
protocol lets only the opening connection change a stream); with no display (no ``DISPLAY``) or
``--headless`` it streams ``--seconds`` of motion in real time and writes a clip (default
``.cache/demo.mp4`` under the current folder, or ``.gif`` when no ffmpeg is found) with a progress
bar, and prints its absolute path. Bad options (an unknown preset lists the valid ones) are
:class:`~morphostyle.errors.MorphoStyleError`\\ s. Heavy imports stay inside the handler.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path

from morphostyle.errors import ConfigError, DataError


@dataclass(frozen=True)
class DemoConfig:
    """Defaults of the demo (the command's options override them)."""

    style: str = "elderly"
    body: str = "child"
    alpha: float | None = None  # None: the shipped model's default strength (its checkpoint's alpha_default)
    seconds: float = 8.0  # headless clip length
    width: int = 640  # headless clip size
    height: int = 360
    window_width: int = 1280
    window_height: int = 720
    out_dir: str = ".cache"  # headless default output folder, under the current folder


DEFAULTS = DemoConfig()


def register(subparsers: argparse._SubParsersAction) -> None:
    from morphostyle.viewer.app import add_live_options

    p = subparsers.add_parser(
        "demo", help="the live demo: a worker, the procedural performer, input and stylised output side by side",
        description="Start a worker, stream the procedural performer (or --bvh) through it with a style and body "
                    "preset, and show input and stylised output side by side: in a window (keys: S/A style, B/V "
                    "body, +/- alpha, space pause, R camera, Q quit), or with no display / --headless, as a clip "
                    "written to a file.")
    add_live_options(p, style=DEFAULTS.style, body=DEFAULTS.body, alpha=DEFAULTS.alpha)
    p.add_argument("--seconds", type=float, default=None,
                   help=f"seconds of motion (default: {DEFAULTS.seconds:g} headless, endless in a window)")
    p.add_argument("--out", default=None,
                   help="headless output: .mp4, .gif, .png or a folder/ (default .cache/demo.mp4, or .gif without "
                        "ffmpeg)")
    p.add_argument("--camera", choices=("auto", "follow", "fixed"), default="auto",
                   help="headless camera: follow the figures, or fixed on the whole input path (default auto: "
                        "fixed for a .gif, which stays small only when the background is still; follow otherwise)")
    p.add_argument("--still", default=None, help="headless: also save the middle frame as this PNG")
    p.add_argument("--headless", action="store_true", help="render a clip even when a display is available")
    p.add_argument("--width", type=int, default=None, help="image width (default 640 headless, 1280 window)")
    p.add_argument("--height", type=int, default=None, help="image height (default 360 headless, 720 window)")
    p.add_argument("--untrained", action="store_true", help="use the untrained model even if weights are there")
    p.add_argument("--device", default="cpu", help="model device: cpu, cuda, auto (default cpu)")
    p.add_argument("--exit-after", type=float, default=None, help="window: close after this many seconds")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_demo)


def default_output() -> Path:
    from morphostyle.viewer.writers import ffmpeg_exe

    return Path.cwd() / DEFAULTS.out_dir / ("demo.mp4" if ffmpeg_exe() else "demo.gif")


def load_stylizer(untrained: bool, device: str):
    """(Stylizer, description): the trained weights; the untrained model only when asked for (``--untrained``).

    Missing weights are an error that says what is missing: the demo never passes the untrained model off
    as the product."""
    from morphostyle.model.checkpoint import WEIGHTS_DIR
    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig

    cfg = StylizerConfig(device=device)
    if untrained:
        st = Stylizer.untrained(config=cfg)
        return st, f"UNTRAINED model {st.checkpoint_id} (--untrained: the pipeline is real, the motion is not stylised)"
    try:
        st = Stylizer.load(config=cfg)
    except DataError as err:
        raise DataError(f"the demo needs the trained model: {str(err).splitlines()[0]}",
                        "reinstall MorphoStyle (the weights ship in the package), or pass --untrained to see the "
                        "pipeline run on the untrained model") from None
    return st, f"trained model {st.checkpoint_id} ({WEIGHTS_DIR})"


def _check(args: argparse.Namespace, stylizer) -> None:
    from morphostyle.motion.body.presets import PRESETS
    from morphostyle.viewer.live import target_of

    if args.style not in stylizer.style_presets:
        raise ConfigError(f"unknown style preset {args.style!r}",
                          hint=f"style presets: {', '.join(stylizer.style_presets)}")
    target_of(args.body, tuple(PRESETS))  # an unknown single word lists the body presets


def _demo(args: argparse.Namespace) -> int:
    from morphostyle.viewer.app import check_live_options
    from morphostyle.viewer.writers import output_kind

    check_live_options(args)
    headless = args.headless or not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    out = Path(args.out) if args.out else default_output()
    if headless:
        output_kind(str(out))  # a bad output kind fails before any work
        if args.out is None:
            out.parent.mkdir(parents=True, exist_ok=True)
    if args.still is not None and Path(args.still).suffix.lower() != ".png":
        raise ConfigError(f"--still {args.still}: a still is a .png")
    for flag in ("width", "height"):
        v = getattr(args, flag)
        if v is not None and not 16 <= v <= 4096:
            raise ConfigError(f"--{flag} {v} is out of range 16..4096")

    t_start = time.perf_counter()
    import torch

    torch.set_num_threads(1)  # one intra-op thread: 2 made a batch-1 forward 8x slower on the 2-core test machine
    stylizer, what = load_stylizer(args.untrained, args.device)
    if args.alpha is None:
        args.alpha = stylizer.default_alpha
    _check(args, stylizer)

    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.worker import Worker

    worker = Worker(stylizer, WorkerConfig(bind="tcp://127.0.0.1:0", pub="tcp://127.0.0.1:0"),
                    log=JsonLog(level="warning")).run_in_thread()
    print(f"demo: worker on {worker.endpoint} (PUB {worker.pub_endpoint}), {what}")
    try:
        if headless:
            return _headless(args, worker, out, t_start)
        return _window(args, worker)
    finally:
        worker.stop()
        worker.join()


def _source_label(args: argparse.Namespace) -> str:
    return "input (procedural)" if args.bvh is None else f"input ({Path(args.bvh.split('::')[-1]).stem})"


def _window(args: argparse.Namespace, worker) -> int:
    from morphostyle.viewer.app import connect, live_config, poses_of, run_window

    cfg = live_config(args, worker.pub_endpoint, worker.endpoint)
    controller, source = connect(cfg, poses_of(args), title="MorphoStyle demo", input_label=_source_label(args))
    print("demo: window open; keys: S/A style, B/V body, +/- alpha, 0/1 alpha, space pause, . step, "
          "R camera, F follow, Q quit")
    res = run_window(controller, source, args.width or DEFAULTS.window_width,
                     args.height or DEFAULTS.window_height, exit_after=args.exit_after, title="MorphoStyle demo")
    lat = f", end-to-end latency p50 {res.latency['p50_ms']:.0f} ms" if res.latency else ""
    print(f"demo: drew {res.draws} frames in {res.seconds:.1f} s ({res.display_fps or 0:.1f} fps), "
          f"{res.frames} stream frames{lat}")
    return 0


def _headless(args: argparse.Namespace, worker, out: Path, t_start: float) -> int:
    import numpy as np

    from morphostyle.viewer.app import connect, live_config, poses_of, record

    seconds = DEFAULTS.seconds if args.seconds is None else args.seconds
    args.seconds = seconds
    poses = list(poses_of(args))
    cfg = live_config(args, worker.pub_endpoint, worker.endpoint)
    why = "--headless" if args.headless else "no display (DISPLAY is not set)"
    print(f"demo: {why}: streaming {len(poses) / 20.0:.1f} s of motion in real time, rendering to {out.resolve()}")
    controller, source = connect(cfg, poses, title="MorphoStyle demo", input_label=_source_label(args), compact=True)
    try:
        fixed = args.camera == "fixed" or (args.camera == "auto" and out.suffix.lower() == ".gif")
        pts = None
        if fixed:  # the input's path, both figures (input left, output right), and the start
            pos = np.stack(poses).reshape(-1, 3)[::7]
            half = np.array([cfg.spacing / 2.0, 0.0, 0.0])
            pts = np.concatenate([pos - half, pos + half, np.zeros((1, 3))])
        res = record(source, str(out), args.width or DEFAULTS.width, args.height or DEFAULTS.height,
                     expected=len(poses), still=args.still, progress=not args.quiet, frame_points=pts)
    finally:
        source.close()
        controller.stop(close=True)
    if res.ended != "closed":
        raise DataError(f"the stream did not finish: {res.ended or 'no frames for 60 s'}")
    lat = (f"; end-to-end latency p50 {res.latency['p50_ms']:.0f} ms, p99 {res.latency['p99_ms']:.0f} ms "
           f"(stream mode's {args.hop + args.lookahead} frames of lookahead included)"
           if res.latency and args.mode == "stream" else "")
    total = time.perf_counter() - t_start
    print(f"demo: wrote {out.resolve()} ({res.frames} frames, {args.width or DEFAULTS.width}x"
          f"{args.height or DEFAULTS.height}, 20 fps) in {total:.1f} s{lat}")
    if args.still:
        print(f"demo: wrote {Path(args.still).resolve()} (the middle frame)")
    return 0
