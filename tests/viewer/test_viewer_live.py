"""The live viewer against a real worker on loopback: a stream the viewer opens and steers (its
frames come back on the worker's PUB socket, the input it sent beside the output, a style key
taking effect from the acked frame), a watch-only viewer of another connection's stream, headless
drawing of the live frames (two figures where they should be), and the window app under a real Xvfb
drawing at the display rate. Real sockets, the untrained model, EGL llvmpipe, Xvfb; no mocks."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from tests_helpers import clusters, needs_xvfb, xvfb

from morphostyle.viewer.scene import ViewFrame

pytest.importorskip("zmq")


def collect(source, limit_s: float = 60.0, on_frame=None) -> list[ViewFrame]:
    """Every frame of a live source until its stream closes (bounded by ``limit_s``)."""
    out: list[ViewFrame] = []
    timer = threading.Timer(limit_s, source.stop)
    timer.start()
    try:
        for f in source:
            out.append(f)
            if on_frame is not None:
                on_frame(f)
    finally:
        timer.cancel()
    return out


def test_viewer_owns_a_stream_and_draws_its_pub_frames(worker):
    from morphostyle.viewer.app import connect
    from morphostyle.viewer.live import INPUT_COLOR, OUTPUT_COLOR, LiveConfig
    from morphostyle.viewer.poses import performer_poses
    from morphostyle.viewer.renderer import RenderConfig, Renderer

    poses = list(performer_poses(seconds=3.0, actions=("walk",)))
    cfg = LiveConfig(pub=worker.pub_endpoint, control=worker.endpoint, style="elderly", body="child", alpha=0.8)
    controller, source = connect(cfg, poses, title="test")
    pressed: list[int] = []

    def press(f: ViewFrame) -> None:
        if not pressed:  # the first frame is on screen: press "S" (next style preset)
            pressed.append(f.index)
            controller.next_style(1)

    try:
        frames = collect(source, on_frame=press)
    finally:
        controller.stop()
        source.close()
    assert source.closed is not None and source.closed.reason == "client" and source.error is None
    # every output frame once, in order, each with the input pose it answers beside the output
    assert [f.index for f in frames] == list(range(len(poses)))
    half = np.array([cfg.spacing / 2, 0, 0], np.float32)
    for f in frames:
        assert len(f.actors) == 2
        assert f.actors[0].color == INPUT_COLOR and f.actors[1].color == OUTPUT_COLOR
        np.testing.assert_allclose(f.actors[0].positions + half, poses[f.index], atol=1e-6)
        assert np.isfinite(f.actors[1].positions).all()
    # the key's set_style took effect from the frame the worker acknowledged, and the labels say so
    styles = controller.welcome.style_presets
    nxt = styles[(styles.index("elderly") + 1) % len(styles)]
    items = [dict(f.overlay.items) for f in frames]
    assert items[0]["style"] == "elderly" and items[0]["body"] == "child" and items[0]["alpha"] == "0.80"
    changed = [i for i, it in enumerate(items) if it["style"] == nxt]
    assert changed and changed == list(range(changed[0], len(frames))) and changed[0] > pressed[0]
    assert frames[-1].actors[1].label.startswith(f"{nxt} / child")
    assert "latency" in items[-1] and source.latency_summary()["p50_ms"] > 0
    # the live frames drawn headless: the input figure on the left, the output on the right
    f = frames[len(frames) // 2]
    with Renderer(320, 240, headless=True, config=RenderConfig(labels=False)) as r:
        r.camera.yaw = 0.0
        r.camera.follow(np.mean([a.positions[0] for a in f.actors], 0), None, height=0.9)
        img = r.render_frame(f.actors, None)
    blue, orange = clusters(img, INPUT_COLOR), clusters(img, OUTPUT_COLOR)
    assert len(blue) > 100 and len(orange) > 20
    assert blue[:, 0].max() < orange[:, 0].min()  # two separated clusters


def test_watch_only_viewer_follows_another_connections_stream(worker):
    from morphostyle.protocol.client import Client
    from morphostyle.viewer.live import LiveConfig, PubSource
    from morphostyle.viewer.poses import performer_poses

    source = PubSource(LiveConfig(pub=worker.pub_endpoint))  # no stream id: the first one seen
    time.sleep(0.5)  # a SUB's subscription reaches the PUB asynchronously; a watcher cannot probe
    poses = np.stack(list(performer_poses(seconds=2.0, seed=3)))
    with Client(worker.endpoint) as c:
        c.open_stream("someone-else", style="proud", target="tall", alpha=0.5, mode="stream", hop=10, lookahead=10)
        for i in range(0, len(poses), 10):
            c.send_window("someone-else", positions=poses[i:i + 10].astype(np.float32))
        c.close_stream("someone-else")
        frames = collect(source)
        list(c.frames("someone-else", timeout=30))
    source.close()
    assert source.stream == "someone-else" and source.closed is not None
    assert [f.index for f in frames] == list(range(len(poses)))
    assert all(len(f.actors) == 1 for f in frames)  # the output only: a watcher has no input to show
    items = dict(frames[-1].overlay.items)
    assert items["style"] == "proud" and items["body"] == "tall" and "alpha" not in items


def test_controller_errors_list_the_presets(worker):
    from morphostyle.errors import ConfigError
    from morphostyle.viewer.live import LiveConfig, StreamController

    for kw, listed in (({"style": "grumpy"}, "elderly"), ({"body": "giraffe"}, "child")):
        c = StreamController(LiveConfig(pub=worker.pub_endpoint, control=worker.endpoint, **kw))
        with pytest.raises(ConfigError) as err:
            c.open()
        c.stop()
        assert listed in (err.value.hint or "")




def test_paced_source_plays_the_stream_on_a_steady_clock(worker):
    """The viewer's paced path: the frames go through the jitter buffer and are sampled at 60 Hz, the
    shown frame never goes back, poses between two frames are interpolated, the input each output
    answers stays beside it, and the buffer's delay is reported and bounded."""
    from morphostyle.protocol.playout import PlayoutConfig
    from morphostyle.viewer.app import connect
    from morphostyle.viewer.live import LiveConfig, PacedSource
    from morphostyle.viewer.poses import performer_poses

    poses = list(performer_poses(seconds=3.0, actions=("walk",)))
    cfg = LiveConfig(pub=worker.pub_endpoint, control=worker.endpoint, hop=4, lookahead=2)
    controller, source = connect(cfg, poses, title="test")
    paced = PacedSource(source, PlayoutConfig(rate=60.0, delay_s=0.15))
    shown: list[ViewFrame] = []
    t_end = time.monotonic() + 40.0
    try:
        while time.monotonic() < t_end:
            now = time.monotonic()
            played_out = paced.done(now)
            f = paced.sample(now)
            if f is not None:
                shown.append(f)
            if played_out:
                break
            time.sleep(1 / 60)
    finally:
        controller.stop()
        source.close()
    assert paced.done(time.monotonic()), "the stream did not play out"
    idx = [f.index for f in shown]
    assert idx == sorted(idx) and idx[-1] == len(poses) - 1  # never back in time, to the last frame
    assert len(shown) > 2 * len(set(idx))  # 60 Hz samples of a 20 fps stream: each frame shown ~3 times
    outs = np.stack([f.actors[-1].positions for f in shown])  # (S, 22, 3)
    steps = np.linalg.norm(np.diff(outs[:, 0], axis=0), axis=-1)  # root movement per sample
    moving = steps[steps > 1e-6]
    # interpolated: the pose moves between frame boundaries too (a busy machine may hold it now and then)
    assert len(moving) > 0.2 * len(steps) and len(moving) > len(set(idx))
    assert all(len(f.actors) == 2 for f in shown[5:])  # the input it answers, beside it
    st = paced.stats()
    assert st["samples"] >= len(shown) and 0.0 <= st["delay_s"] <= 1.5 and st["delay_max_s"] <= 1.5
    assert 0 < len(source.latencies) <= len(set(idx))  # one latency per frame shown, not per 60 Hz sample


@needs_xvfb
def test_window_app_draws_the_live_stream_at_display_rate(worker, monkeypatch):
    from morphostyle.viewer.app import connect, run_window
    from morphostyle.viewer.live import INPUT_COLOR, OUTPUT_COLOR, LiveConfig
    from morphostyle.viewer.poses import performer_poses

    with xvfb() as disp:
        monkeypatch.setenv("DISPLAY", disp)
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        cfg = LiveConfig(pub=worker.pub_endpoint, control=worker.endpoint)
        controller, source = connect(cfg, performer_poses(actions=("walk",)), title="test")  # endless
        shots: list[tuple[int, np.ndarray]] = []

        def grab(win, i, frame) -> None:
            if frame.actors and len(frame.actors) == 2 and (not shots or frame.index > shots[-1][0] + 10):
                shots.append((frame.index, win.read()))

        res = run_window(controller, source, 960, 540, exit_after=5.0, on_draw=grab)
    assert res.ended is None  # the window closed first; the endless stream was closed by the app
    assert res.pacing is not None and res.pacing["samples"] > 0  # paced through the jitter buffer by default
    # it drew at the display rate, more often than frames came (late frames are held, not waited for)
    assert res.draws > res.frames * 0.5 and res.display_fps > 5
    assert res.frames >= 20 and len(shots) >= 2
    img = shots[-1][1]
    if os.environ.get("MORPHOSTYLE_TEST_SHOTS"):
        from PIL import Image

        Image.fromarray(img).save(os.path.join(os.environ["MORPHOSTYLE_TEST_SHOTS"], "live_window.png"))
    blue, orange = clusters(img, INPUT_COLOR), clusters(img, OUTPUT_COLOR)
    assert len(blue) > 100 and len(orange) > 20
    assert np.median(blue[:, 0]) < np.median(orange[:, 0])
    assert controller.close_sent
