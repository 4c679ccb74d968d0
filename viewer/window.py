"""The glfw window path: a window with an OpenGL 3.3 core context, the same renderer, and a draw loop.

:class:`Window` opens a glfw window (on X11 or Xvfb; ``DISPLAY`` must be set), creates the
:class:`~morphostyle.viewer.renderer.Renderer` on its context (``headless=False``) and handles the
interaction every viewer shares: left-drag orbits, scroll zooms, ``R`` resets the camera, ``F``
toggles following the actors, ``Space`` pauses, ``.`` / right arrow steps one frame while paused,
``Esc`` / ``Q`` closes. Apps add their own keys with :meth:`Window.on_key` (the live-control app
binds style, body and alpha keys there). :func:`play` is the local draw loop: a reader thread pulls
frames from any frame source (``viewer/source.py``) into a queue, and the loop draws at the display
rate whatever is newest, holding the last frame when frames are late and showing "stream stalled"
when none has come for ``stall_seconds``. :func:`play_paced` draws a paced source instead
(``viewer.live.PacedSource``: the stream through the protocol's jitter buffer), sampling the pose due
at each display tick, interpolated, at most ``rate`` times a second. Conventions: Y up, +Z forward,
metres; images read back with :meth:`Window.read` are (H, W, 3) uint8, row 0 at the top.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import replace

import numpy as np

from morphostyle.errors import MorphoStyleError
from morphostyle.viewer.camera import OrbitCamera
from morphostyle.viewer.renderer import RenderConfig, Renderer, release_current
from morphostyle.viewer.scene import Actor, Overlay, ViewFrame


class Window:
    """A glfw window drawing with :class:`Renderer`; use as a context manager."""

    def __init__(self, width: int = 960, height: int = 600, title: str = "MorphoStyle", visible: bool = True,
                 vsync: bool = True, config: RenderConfig | None = None, camera: OrbitCamera | None = None) -> None:
        import glfw

        self._glfw = glfw
        if not glfw.init():
            raise MorphoStyleError("cannot open a window: glfw failed to initialise (no display?)",
                                   hint="set DISPLAY, run under Xvfb, or use 'morphostyle render' for headless output")
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        glfw.window_hint(glfw.VISIBLE, bool(visible))
        self.handle = glfw.create_window(int(width), int(height), title, None, None)
        if not self.handle:
            glfw.terminate()
            raise MorphoStyleError("cannot open an OpenGL 3.3 window", hint="check the display's GL support")
        release_current()  # GLX cannot be made current over a headless renderer's EGL context
        glfw.make_context_current(self.handle)
        glfw.swap_interval(1 if vsync else 0)
        fw, fh = glfw.get_framebuffer_size(self.handle)
        self.renderer = Renderer(fw, fh, headless=False, config=config or RenderConfig(), camera=camera)
        self.camera = self.renderer.camera
        self.paused = False
        self.follow = True
        self.step_requested = False
        self._keys: dict[int, Callable[[], None]] = {}
        self._drag: tuple[float, float] | None = None
        glfw.set_key_callback(self.handle, self._on_key)
        glfw.set_mouse_button_callback(self.handle, self._on_button)
        glfw.set_cursor_pos_callback(self.handle, self._on_cursor)
        glfw.set_scroll_callback(self.handle, lambda _w, _dx, dy: self.camera.zoom(0.9 ** dy))
        glfw.set_framebuffer_size_callback(self.handle, lambda _w, w, h: w and h and self.renderer.resize(w, h))

    # ------------------------------------------------------------------ input
    def on_key(self, key: int, handler: Callable[[], None]) -> None:
        """Call ``handler`` when ``key`` (a ``glfw.KEY_*``) is pressed."""
        self._keys[key] = handler

    def _on_key(self, _win, key: int, _scancode: int, action: int, _mods: int) -> None:
        glfw = self._glfw
        if action != glfw.PRESS:
            return
        if key in self._keys:
            self._keys[key]()
        elif key in (glfw.KEY_ESCAPE, glfw.KEY_Q):
            glfw.set_window_should_close(self.handle, True)
        elif key == glfw.KEY_R:
            self.camera.reset()
        elif key == glfw.KEY_F:
            self.follow = not self.follow
        elif key == glfw.KEY_SPACE:
            self.paused = not self.paused
        elif key in (glfw.KEY_PERIOD, glfw.KEY_RIGHT):
            self.step_requested = True

    def _on_button(self, _win, button: int, action: int, _mods: int) -> None:
        glfw = self._glfw
        if button == glfw.MOUSE_BUTTON_LEFT:
            self._drag = glfw.get_cursor_pos(self.handle) if action == glfw.PRESS else None

    def _on_cursor(self, _win, x: float, y: float) -> None:
        if self._drag is not None:
            dx, dy = x - self._drag[0], y - self._drag[1]
            self._drag = (x, y)
            self.camera.orbit(-0.3 * dx, 0.3 * dy)

    # ------------------------------------------------------------------ drawing
    @property
    def should_close(self) -> bool:
        return bool(self._glfw.window_should_close(self.handle))

    def draw(self, actors: tuple[Actor, ...] | list[Actor], overlay: Overlay | None = None) -> None:
        """Draw a frame onto the window's back buffer (call :meth:`swap` to show it)."""
        release_current()
        self._glfw.make_context_current(self.handle)
        self.renderer.draw(actors, overlay)
        self.renderer.present()

    def read(self) -> np.ndarray:
        """The window's back buffer as (H, W, 3) uint8, row 0 at the top (after :meth:`draw`)."""
        release_current()
        self._glfw.make_context_current(self.handle)
        scr = self.renderer.ctx.screen
        w, h = self.renderer.width, self.renderer.height
        raw = scr.read(viewport=(0, 0, w, h), components=3, alignment=1)
        return np.frombuffer(raw, np.uint8).reshape(h, w, 3)[::-1].copy()

    def swap(self) -> None:
        self._glfw.swap_buffers(self.handle)

    def poll(self) -> None:
        self._glfw.poll_events()

    def close(self) -> None:
        if self.handle:
            release_current()
            self._glfw.make_context_current(self.handle)
            self.renderer.release()
            self._glfw.destroy_window(self.handle)
            self.handle = None
            self._glfw.terminate()

    def __enter__(self) -> Window:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _reader(frames: Iterable[ViewFrame], out: queue.Queue, stop: threading.Event) -> None:
    try:
        for f in frames:
            while not stop.is_set():
                try:
                    out.put(f, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if stop.is_set():
                return
    finally:
        out.put(None)  # end of the source


def play(window: Window, source: Iterable[ViewFrame], fps: float = 20.0, max_draws: int | None = None,
         stall_seconds: float = 1.0, on_draw: Callable[[int, ViewFrame], None] | None = None) -> int:
    """Draw ``source`` in ``window`` until it is closed (or ``max_draws`` draws); returns the draws.

    Frames are shown at ``fps`` (the source's rate); the loop itself runs at the display rate and
    redraws the newest frame, so a late frame never stops the camera or the overlay."""
    q: queue.Queue = queue.Queue(maxsize=int(max(4, 2 * fps)))
    stop = threading.Event()
    thread = threading.Thread(target=_reader, args=(source, q, stop), daemon=True)
    thread.start()
    current: ViewFrame | None = None
    ended = False
    last_frame_at = time.perf_counter()
    next_due = last_frame_at
    draws = 0
    try:
        while not window.should_close and (max_draws is None or draws < max_draws):
            window.poll()
            now = time.perf_counter()
            advance = (not window.paused and now >= next_due) or window.step_requested or current is None
            if advance and not ended:
                try:
                    f = q.get(timeout=0.05 if current is None else 0.0)
                except queue.Empty:
                    f = False
                if f is None:
                    ended = True
                elif f is not False:
                    current, last_frame_at = f, now
                    next_due = max(next_due + 1.0 / fps, now - 0.5)
                    window.step_requested = False
            if current is None:
                continue
            overlay = current.overlay
            if not ended and not window.paused and now - last_frame_at > stall_seconds:
                overlay = replace(overlay, message=f"stream stalled ({now - last_frame_at:.1f} s without frames)")
            elif window.paused:
                overlay = replace(overlay, message="paused")
            if window.follow and current.actors:
                root = np.mean([a.positions[0] for a in current.actors], axis=0)
                window.camera.follow(root, 1.0 / 60.0, height=window.camera.target[1])
            window.draw(current.actors, overlay)
            if on_draw is not None:
                on_draw(draws, current)
            window.swap()
            draws += 1
    finally:
        stop.set()
    return draws


def play_paced(window: Window, source, rate: float = 60.0, max_draws: int | None = None,
               stall_seconds: float = 1.0, on_draw: Callable[[int, ViewFrame], None] | None = None) -> int:
    """Draw a paced source (``sample(now) -> ViewFrame | None``, ``done(now) -> bool``; ``now`` is
    ``time.monotonic()``) in ``window``, one sample per display tick at most ``rate`` per second, until
    the window closes, the stream has played out, or ``max_draws``; returns the draws. While paused the
    shown frame holds; "stream stalled" shows when the source has had nothing new for ``stall_seconds``."""
    current: ViewFrame | None = None
    last_change = time.monotonic()
    draws = 0
    if not rate > 0:
        raise ValueError(f"play_paced needs a positive rate, got {rate}")
    period = 1.0 / rate
    next_tick = time.monotonic()
    while not window.should_close and (max_draws is None or draws < max_draws):
        window.poll()
        now = time.monotonic()
        if now < next_tick:
            time.sleep(min(next_tick - now, period))
            continue
        next_tick = max(next_tick + period, now)  # after a stall: no burst of catch-up draws
        played_out = not window.paused and source.done(now)  # before the sample, so the last frame is drawn
        if not window.paused or window.step_requested or current is None:
            f = source.sample(now)
            if f is not None:
                if current is None or f.index != current.index:
                    last_change = now
                current = f
                window.step_requested = False
        if current is None:
            if played_out:
                break
            continue
        overlay = current.overlay
        if window.paused:
            overlay = replace(overlay, message="paused")
        elif now - last_change > stall_seconds:
            overlay = replace(overlay, message=f"stream stalled ({now - last_change:.1f} s without frames)")
        if window.follow and current.actors:
            root = np.mean([a.positions[0] for a in current.actors], axis=0)
            window.camera.follow(root, period, height=window.camera.target[1])
        window.draw(current.actors, overlay)
        if on_draw is not None:
            on_draw(draws, current)
        window.swap()
        draws += 1
        if played_out:
            break
    return draws
