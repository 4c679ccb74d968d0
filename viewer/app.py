"""``morphostyle view``: the live window app, its key bindings, and the headless recording of a live stream.

``morphostyle view --connect tcp://127.0.0.1:5556 [--stream ID]`` watches a worker's PUB frames
(:class:`~morphostyle.viewer.live.PubSource`) in a glfw window through :func:`viewer.window.play`,
which draws at the display rate, holds the last frame when frames are late and says on screen when
the stream stalls. The protocol gives a stream to the connection that opened it (``protocol/SPEC.md``
section 2), so a viewer cannot steer a stream someone else opened: with ``--control
tcp://127.0.0.1:5555`` the viewer opens its *own* stream on that ROUTER (the procedural performer, or
``--bvh``), draws the input beside the stylised output, and its keys send ``set_style`` /
``set_body`` / ``set_alpha`` on that connection (``morphostyle demo`` does the same after starting a
worker). Keys: ``S`` / ``A`` next / previous style preset, ``B`` / ``V`` next / previous body preset,
``+`` / ``-`` alpha by 0.1, ``0`` / ``1`` alpha 0 / 1, ``Space`` pause (the feed pauses too),
``.`` / right arrow step, ``R`` reset camera, ``F`` follow, ``Q`` / ``Esc`` quit. Without
``--control`` the style keys only say so on screen. :func:`record` is the headless path: the same
frames drawn by the EGL renderer into a video or GIF with a progress bar.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from morphostyle.canonical import ALPHA_MAX, CHUNK
from morphostyle.errors import ConfigError, MorphoStyleError
from morphostyle.protocol.playout import PlayoutConfig
from morphostyle.viewer.live import LiveConfig, PacedSource, PubSource, StreamController
from morphostyle.viewer.poses import bvh_poses, performer_poses
from morphostyle.viewer.timeline import Timeline
from morphostyle.viewer.writers import open_writer, output_kind

PACED = PlayoutConfig(rate=60.0)  # the window's default: paced through the jitter buffer at 60 poses/s
DEMO_ACTIONS = ("walk", "wave", "turn_left", "walk", "stop", "turn_right", "walk", "wave")


@dataclass(frozen=True)
class ViewResult:
    """What a live run did: draws (window) or frames written (headless), rates, latency, where."""

    draws: int
    frames: int
    seconds: float
    display_fps: float | None
    latency: dict[str, float]
    output: str | None = None
    ended: str | None = None  # "closed", "error: ..." or None (the window was closed first)
    pacing: dict | None = None  # the jitter buffer's stats (Playout.stats) when the window was paced


def bind_keys(window, controller: StreamController | None, source: PubSource) -> None:
    """The live-control keys on a :class:`~morphostyle.viewer.window.Window`."""
    import glfw

    def need(action: Callable[[], object]) -> Callable[[], None]:
        def run() -> None:
            if controller is None:
                source.title = "read-only: this stream belongs to another connection (use --control)"
                return
            action()
        return run

    if controller is not None:
        def pause() -> None:
            window.paused = not window.paused
            controller.paused = window.paused
        window.on_key(glfw.KEY_SPACE, pause)
    window.on_key(glfw.KEY_S, need(lambda: controller.next_style(1)))
    window.on_key(glfw.KEY_A, need(lambda: controller.next_style(-1)))
    window.on_key(glfw.KEY_B, need(lambda: controller.next_body(1)))
    window.on_key(glfw.KEY_V, need(lambda: controller.next_body(-1)))
    for key in (glfw.KEY_EQUAL, glfw.KEY_KP_ADD):
        window.on_key(key, need(lambda: controller.add_alpha(0.1)))
    for key in (glfw.KEY_MINUS, glfw.KEY_KP_SUBTRACT):
        window.on_key(key, need(lambda: controller.add_alpha(-0.1)))
    window.on_key(glfw.KEY_0, need(lambda: controller.set_alpha(0.0) or setattr(controller, "alpha", 0.0)))
    window.on_key(glfw.KEY_1, need(lambda: controller.set_alpha(1.0) or setattr(controller, "alpha", 1.0)))


def connect(config: LiveConfig, poses: Iterable[np.ndarray] | None, title: str,
            input_label: str = "input", compact: bool = False) -> tuple[StreamController | None, PubSource]:
    """Subscribe; with ``config.control``, open our own stream, make sure the subscription is live,
    and start feeding ``poses``. Returns (controller or None, source)."""
    if config.control is None:
        return None, PubSource(config, title=title, compact=compact)
    timeline = Timeline(config.style, config.body, config.alpha)
    controller = StreamController(config, timeline=timeline)
    source = PubSource(config, stream=controller.stream, inputs=controller.inputs, timeline=timeline,
                       controller=controller, title=title, input_label=input_label, compact=compact)
    try:
        controller.open()
        source.sync(controller)
    except BaseException:
        controller.stop(close=True)
        source.close()
        raise
    controller.start(poses if poses is not None else performer_poses(actions=DEMO_ACTIONS))
    return controller, source


def _ended(source: PubSource) -> str | None:
    if source.error is not None:
        return f"error: {source.error.code}: {source.error.message}"
    return "closed" if source.closed is not None else None


def run_window(controller: StreamController | None, source: PubSource, width: int = 1280, height: int = 720,
               exit_after: float | None = None, on_draw: Callable[[object, int, object], None] | None = None,
               title: str = "MorphoStyle", playout: PlayoutConfig | None = PACED) -> ViewResult:
    """Draw ``source`` in a window until it is closed (or ``exit_after`` seconds); keys as the module says.
    ``on_draw(window, draw_index, frame)`` runs after each draw, before the buffers swap. ``playout``: the
    frames are paced through the jitter buffer (``PacedSource``) and drawn at its rate, interpolated;
    None draws each frame as it comes, at 20 fps."""
    from morphostyle.viewer.camera import CameraConfig, OrbitCamera
    from morphostyle.viewer.window import Window, play, play_paced

    camera = OrbitCamera(CameraConfig(distance=5.0, pitch=14.0, yaw=10.0))
    t0 = time.perf_counter()
    stamps: list[float] = []
    pacing: dict | None = None

    def tick(i: int, frame) -> None:
        now = time.perf_counter()
        stamps.append(now)
        while stamps and now - stamps[0] > 2.0:
            stamps.pop(0)
        if len(stamps) > 1:
            source.display_fps = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        if exit_after is not None and now - t0 > exit_after:
            win._glfw.set_window_should_close(win.handle, True)
        if on_draw is not None:
            on_draw(win, i, frame)

    import threading

    timer: threading.Timer | None = None
    try:
        with Window(width, height, title=title, camera=camera) as win:
            bind_keys(win, controller, source)
            if exit_after is not None:  # also when no frame ever comes (play draws nothing until one does)
                timer = threading.Timer(exit_after + 1.0, win._glfw.set_window_should_close, (win.handle, True))
                timer.start()
            if playout is None:
                draws = play(win, source, fps=20.0, on_draw=tick)
            else:
                paced = PacedSource(source, playout)
                draws = play_paced(win, paced, rate=playout.rate, on_draw=tick)
                pacing = paced.stats()
    finally:
        if timer is not None:
            timer.cancel()
        source.stop()
        if controller is not None:
            controller.stop(close=True)
        source.close()
    dt = time.perf_counter() - t0
    return ViewResult(draws, source.frames_seen, dt, draws / dt if dt > 0 else None, source.latency_summary(),
                      ended=_ended(source), pacing=pacing)


class GifWriter:
    """A GIF with one palette for every frame (taken from the first frames) and no dithering, so that
    pixels that do not change keep their index and each frame stores only the region that changed
    (a still camera makes a small file; a per-frame palette changes every pixel)."""

    def __init__(self, path: str, fps: float, colors: int = 96, sample: int = 12) -> None:
        self.path, self.fps, self.colors, self.sample = path, fps, colors, sample
        self.images: list[np.ndarray] = []

    def add(self, image: np.ndarray) -> None:
        self.images.append(image)

    def close(self) -> None:
        from PIL import Image

        if not self.images:
            return
        picks = self.images[:: max(1, len(self.images) // self.sample)][: self.sample]
        strip = Image.fromarray(np.concatenate(picks, axis=0))
        pal = strip.quantize(colors=self.colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        frames = [Image.fromarray(im).quantize(palette=pal, dither=Image.Dither.NONE) for im in self.images]
        ms = max(20, int(round(1000.0 / self.fps / 10.0)) * 10)  # GIF delays are in 10 ms steps
        frames[0].save(self.path, save_all=True, append_images=frames[1:], duration=ms, loop=0, optimize=False,
                       disposal=1)


def record(source: PubSource, output: str, width: int = 640, height: int = 360, expected: int | None = None,
           still: str | None = None, progress: bool = True, supersample: int = 2,
           max_wait: float = 60.0, frame_points: np.ndarray | None = None) -> ViewResult:
    """Draw every frame of ``source`` headless (EGL) into ``output`` (.mp4, .gif, .png or a folder), as
    the frames arrive, until the stream closes; ``still`` also saves the middle frame as a PNG. The
    camera follows the figures, or, given ``frame_points`` (N, 3), stays still framing them."""
    from tqdm import tqdm

    from morphostyle.viewer.camera import CameraConfig, OrbitCamera
    from morphostyle.viewer.renderer import RenderConfig, Renderer

    kind = output_kind(output)
    writer = open_writer(output, width, height, 20.0) if kind != "png" else None
    if kind == "gif":
        writer = GifWriter(output, 20.0)
    camera = OrbitCamera(CameraConfig(distance=4.4, pitch=12.0, yaw=10.0))
    if frame_points is not None:
        camera.frame_points(frame_points, width / height, margin=1.0)
    frames, cameras, stamps = [], [], []
    t0 = time.perf_counter()
    n = 0
    bar = tqdm(total=expected, desc="demo", unit="frame", disable=not progress, file=sys.stderr,
               dynamic_ncols=True, mininterval=0.5)
    try:
        with Renderer(width, height, headless=True, config=RenderConfig(supersample=supersample),
                      camera=camera) as renderer:
            for f in _bounded(source, max_wait):
                frames.append(f)
                if f.actors and frame_points is None:
                    root = np.mean([a.positions[0] for a in f.actors], axis=0)
                    camera.follow(root, None if n == 0 else 1.0 / 20.0, height=camera.target[1])
                cameras.append(copy.deepcopy(camera))
                if writer is not None:
                    writer.add(renderer.render_frame(f.actors, f.overlay))
                n += 1
                stamps.append(time.perf_counter())
                if len(stamps) > 20:
                    stamps.pop(0)
                if len(stamps) > 1:
                    source.display_fps = (len(stamps) - 1) / (stamps[-1] - stamps[0])  # drawn frames per second
                bar.update(1)
            if not frames:
                raise MorphoStyleError("the worker sent no frames", hint=_ended(source) or "is the worker running?")
            for path in [p for p in (still, output if kind == "png" else None) if p]:
                from PIL import Image

                mid = len(frames) // 2
                renderer.camera = cameras[mid]  # the camera as it was when that frame was drawn
                Image.fromarray(renderer.render_frame(frames[mid].actors, frames[mid].overlay)).save(path)
                renderer.camera = camera
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    dt = time.perf_counter() - t0
    return ViewResult(0, n, dt, None, source.latency_summary(), output=output, ended=_ended(source))


def _bounded(source: PubSource, max_wait: float):
    """The source's frames, received in a thread (so that drawing never delays reception and the
    latency measured is the worker's and the wire's); stops when nothing came for ``max_wait`` s."""
    import queue
    import threading

    q: queue.Queue = queue.Queue()

    def pull() -> None:
        try:
            for f in source:
                q.put(f)
        finally:
            q.put(None)

    threading.Thread(target=pull, name="morphostyle-pub", daemon=True).start()
    while True:
        try:
            f = q.get(timeout=max_wait)
        except queue.Empty:
            source.stop()
            return
        if f is None:
            return
        yield f


# ---------------------------------------------------------------------------- the command


def add_live_options(p: argparse.ArgumentParser, *, style: str = "elderly", body: str = "child",
                     alpha: float | None = 0.8) -> None:
    """Options shared by ``view --control`` and ``demo``."""
    p.add_argument("--style", default=style, help=f"style preset (default {style})")
    p.add_argument("--body", default=body,
                   help=f"body preset, or a description in quotes (default {body}; 'morphostyle body presets')")
    shown = "the model's own" if alpha is None else f"{alpha}"
    p.add_argument("--alpha", type=float, default=alpha, help=f"stylisation strength 0..2 (default {shown})")
    p.add_argument("--bvh", default=None, help="stream this motion file (.bvh, archive.zip::member.bvh, .npz) "
                   "instead of the procedural performer")
    p.add_argument("--seed", type=int, default=0, help="procedural performer seed (default 0)")
    p.add_argument("--speed", type=float, default=1.2, help="procedural walking speed, m/s (default 1.2)")
    p.add_argument("--mode", choices=("stream", "chunk"), default="stream",
                   help="stream: low latency (hop 10, lookahead 10: 1 s); chunk: the paper's 196-frame chunks "
                        "(9.8 s before the first frame) (default stream)")
    p.add_argument("--hop", type=int, default=10, help="stream mode: output frames per step (default 10)")
    p.add_argument("--lookahead", type=int, default=10, help="stream mode: future frames per step (default 10)")


def check_live_options(args: argparse.Namespace) -> None:
    if args.alpha is not None and not 0.0 <= args.alpha <= ALPHA_MAX:
        raise ConfigError(f"--alpha must be in [0, {ALPHA_MAX:g}], got {args.alpha}")
    if args.bvh is not None and not Path(args.bvh.split("::", 1)[0]).exists():
        raise ConfigError(f"--bvh {args.bvh}: no such file")
    if not 0.0 <= args.speed <= 2.5:
        raise ConfigError(f"--speed must be in [0, 2.5] m/s, got {args.speed}")
    if args.mode == "stream" and not (1 <= args.hop and 0 <= args.lookahead and args.hop + args.lookahead <= CHUNK):
        raise ConfigError(f"--hop >= 1, --lookahead >= 0 and hop + lookahead <= {CHUNK} are needed")
    if getattr(args, "seconds", None) is not None and args.seconds <= 0:
        raise ConfigError(f"--seconds must be positive, got {args.seconds}")


def poses_of(args: argparse.Namespace) -> Iterable[np.ndarray]:
    seconds = getattr(args, "seconds", None)
    if args.bvh is not None:
        return list(bvh_poses(args.bvh, seconds))
    return performer_poses(seed=args.seed, speed=args.speed, actions=DEMO_ACTIONS if args.seed == 0 else None,
                           seconds=seconds)


def live_config(args: argparse.Namespace, pub: str, control: str | None, stream: str | None = None) -> LiveConfig:
    return LiveConfig(pub=pub, control=control, stream=stream, style=args.style, body=args.body,
                      alpha=float(args.alpha), mode=args.mode, hop=args.hop, lookahead=args.lookahead)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "view", help="live viewer of a worker's frames (PUB); with --control it opens its own stream and keys steer it",
        description="Draw a worker's live frames in a window. Keys: S/A style, B/V body, +/- alpha, 0/1 alpha, "
                    "space pause, . step, R reset camera, F follow, Q quit. Style keys need --control: the "
                    "protocol lets only the connection that opened a stream change it.")
    p.add_argument("--connect", default="tcp://127.0.0.1:5556", help="the worker's PUB endpoint (default :5556)")
    p.add_argument("--stream", default=None, help="stream id to watch (default: the first one seen) or to open")
    p.add_argument("--control", default=None, metavar="ROUTER",
                   help="the worker's ROUTER endpoint (e.g. tcp://127.0.0.1:5555): open our own stream there "
                        "(procedural performer or --bvh) and steer it with the keys")
    add_live_options(p)
    p.add_argument("--seconds", type=float, default=None, help="with --control: seconds to stream (default endless)")
    p.add_argument("--width", type=int, default=1280, help="window width (default 1280)")
    p.add_argument("--height", type=int, default=720, help="window height (default 720)")
    p.add_argument("--exit-after", type=float, default=None, help="close the window after this many seconds")
    p.add_argument("--rate", type=float, default=60.0,
                   help="draw the stream paced through a jitter buffer at this many poses per second, "
                        "interpolated (default 60; 0 = each frame as it arrives, at 20 fps)")
    p.add_argument("--delay", type=float, default=0.1,
                   help="with --rate: seconds the first frame waits in the jitter buffer (default 0.1; it "
                        "adapts to late bursts and sheds the surplus slowly)")
    p.add_argument("--extrapolate-ms", dest="extrapolate_ms", type=float, default=0.0,
                   help="with --rate: predict up to this far past the newest frame (0-250 ms; 50 plays each "
                        "message as it arrives: 50 ms less latency, a small faded correction when it was wrong)")
    p.set_defaults(func=_view)


def _view(args: argparse.Namespace) -> int:
    import os

    check_live_options(args)
    if not (args.rate == 0 or 1 <= args.rate <= 1000) or not 0 <= args.delay <= 1.5:
        raise ConfigError(f"--rate must be 0 or in [1, 1000] and --delay in [0, 1.5] s (got {args.rate:g}, "
                          f"{args.delay:g})")
    try:  # the jitter buffer checks its own settings
        playout = None if args.rate == 0 else PlayoutConfig(rate=args.rate, delay_s=args.delay,
                                                            extrapolate_s=args.extrapolate_ms / 1000.0)
    except ValueError:
        raise ConfigError(f"--extrapolate-ms {args.extrapolate_ms:g} is out of range", "give 0 to 250") from None
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise ConfigError("'morphostyle view' needs a display (DISPLAY is not set)",
                          hint="run it on a desktop or under Xvfb; 'morphostyle demo' renders a clip headless")
    cfg = live_config(args, args.connect, args.control, args.stream)
    label = "input (procedural)" if args.bvh is None else f"input ({Path(args.bvh).stem})"
    controller, source = connect(cfg, poses_of(args) if args.control else None, title="MorphoStyle live",
                                 input_label=label)
    if controller is None:
        print(f"view: watching {args.connect} ({'stream ' + args.stream if args.stream else 'first stream seen'}); "
              "read-only: pass --control to open a stream the keys can steer")
    else:
        print(f"view: streaming {controller.stream} to {args.control}, drawing it from {args.connect}")
    res = run_window(controller, source, args.width, args.height, exit_after=args.exit_after, playout=playout)
    lat = f", latency p50 {res.latency['p50_ms']:.0f} ms" if res.latency else ""
    pace = (f"; jitter buffer delay median {res.pacing['delay_s'] * 1000:.0f} ms, largest "
            f"{res.pacing['delay_max_s'] * 1000:.0f} ms, {res.pacing['underruns']} dry samples" if res.pacing else "")
    print(f"view: drew {res.draws} frames in {res.seconds:.1f} s ({res.display_fps or 0:.1f} fps), "
          f"{res.frames} stream frames{lat}" + (f"; stream {res.ended}" if res.ended else "") + pace)
    return 0


__all__ = ["ViewResult", "bind_keys", "connect", "record", "register", "run_window"]
