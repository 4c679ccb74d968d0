"""The glfw window path under a real Xvfb: open a window on a fresh virtual display, draw frames of
the procedural performer through the local draw loop, read the window back, close. The window's
pixels must be where the camera projects the joints, the frames must move, and the image must be
the one the headless renderer draws for the same frame."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from tests_helpers import xvfb

from morphostyle.viewer.renderer import RenderConfig, Renderer
from morphostyle.viewer.scene import Overlay
from morphostyle.viewer.source import ProceduralSource

pytestmark = pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb is not installed (scripts/setup.sh does)")

W, H = 320, 240


@pytest.fixture()
def display(monkeypatch):
    """A fresh Xvfb on a free display number (Xvfb picks it and reports it through -displayfd)."""
    with xvfb("640x480x24") as disp:
        monkeypatch.setenv("DISPLAY", disp)
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        yield disp


def test_window_draws_the_performer_like_the_headless_renderer(display):
    from morphostyle.viewer.window import Window, play

    config = RenderConfig(shadows=True, labels=True)
    shots, shown = [], []
    with Window(W, H, title="test", vsync=False, config=config) as win:
        assert (win.renderer.width, win.renderer.height) == (W, H)
        assert not win.renderer.headless
        win.follow = False  # keep the camera still so images can be compared

        def grab(i, frame):
            shots.append(win.read())
            shown.append(frame)

        source = ProceduralSource(seed=0, seconds=3.0, actions=("walk",))
        draws = play(win, source, fps=1000.0, max_draws=12, on_draw=grab)  # a fast rate: a new frame per draw
        assert draws == 12
        camera = win.camera
        win.draw([], None)
        empty = win.read()
    assert len({f.index for f in shown}) >= 8  # frames advanced
    last, frame = shots[-1], shown[-1]
    # drawn pixels where the joints project, and the background elsewhere far from them
    xy, depth = camera.project(frame.actors[0].positions, W, H)
    diff = np.abs(last.astype(int) - empty.astype(int)).sum(-1)
    hits = [diff[int(y), int(x)] > 60 for x, y in xy if 0 <= x < W and 0 <= y < H]
    assert len(hits) == 22 and all(hits)
    assert (diff[H // 2:, :10] == 0).all()  # lower left edge, below the overlay panel: nothing drawn there
    assert np.abs(shots[0].astype(int) - last.astype(int)).sum() > 1000  # it moved
    # the window shows exactly what the headless renderer draws for that frame and camera
    with Renderer(W, H, headless=True, config=config, camera=camera) as r:
        headless = r.render_frame(frame.actors, frame.overlay)
    assert np.array_equal(headless, last)


def test_window_shows_a_stall_message_when_frames_stop(display):
    import time

    from morphostyle.viewer.window import Window, play

    def slow_source():
        yield from ProceduralSource(seed=1, seconds=0.2)
        time.sleep(5.0)  # a worker that stopped sending

    class Enough(Exception):
        pass

    def grab(_i, _f):  # keep drawing (at whatever rate this machine draws) until 1 s has passed
        if time.perf_counter() - t0 > 1.0:
            images.append(win.read())
            if len(images) >= 3:
                raise Enough

    with Window(W, H, vsync=False, config=RenderConfig(labels=False)) as win:
        t0 = time.perf_counter()
        images = []
        try:
            play(win, slow_source(), fps=20.0, max_draws=100_000, stall_seconds=0.3, on_draw=grab)
        except Enough:
            pass
        assert images, "the loop kept drawing while no frames came"
        with Renderer(W, H, config=RenderConfig(labels=False), camera=win.camera) as r:
            plain = r.render_frame([], Overlay())
    top = images[-1][5:35, W // 2]  # the red warning plate at the top centre
    assert (top[:, 0] > 150).any() and (top[:, 1] < 100).any()
    assert not np.array_equal(images[-1][:40], plain[:40])
