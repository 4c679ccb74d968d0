"""A viewer that falls behind keeps the latest frames: a PubSource (real SUB on a real worker's PUB) that
does not read while a stream sends dozens of frames messages keeps its last ``sub_buffer`` of them, drops the
older ones (counted), and still sees the stream's ``closed``; one that keeps up drops nothing."""

from __future__ import annotations

import threading
import time

import numpy as np

from morphostyle.protocol.client import Client
from morphostyle.viewer.live import LiveConfig, PubSource


def drain(source: PubSource, limit_s: float = 60.0) -> list[int]:
    timer = threading.Timer(limit_s, source.stop)
    timer.start()
    try:
        return [f.index for f in source]
    finally:
        timer.cancel()


def test_a_stalled_viewer_keeps_the_latest_frames_and_drops_the_oldest(worker):
    from tests_helpers import synthetic_walk

    walk = synthetic_walk(2000, fps=20.0).astype(np.float32)
    source = PubSource(LiveConfig(pub=worker.pub_endpoint, stream="behind", sub_buffer=4))
    time.sleep(0.5)  # the subscription reaches the PUB asynchronously
    with Client(worker.endpoint) as c:
        c.open_stream("behind", fps=20.0, mode="stream", hop=10, lookahead=0)
        for i in range(0, len(walk), 10):
            c.send_window("behind", positions=walk[i : i + 10])
        c.close_stream("behind")
        n_out = sum(len(f.frame_index) for f in c.frames("behind", timeout=60))
    time.sleep(0.5)  # every PUB copy has reached the SUB; the viewer has read nothing yet
    got = drain(source)
    source.close()
    assert source.closed is not None
    assert len(got) == 4 * 10 and got == list(range(n_out - 40, n_out))  # the latest four messages
    assert source.frames_dropped == n_out - 40 > 200


def test_a_viewer_that_keeps_up_drops_nothing(worker):
    from tests_helpers import synthetic_walk

    walk = synthetic_walk(400, fps=20.0).astype(np.float32)
    source = PubSource(LiveConfig(pub=worker.pub_endpoint, stream="live", sub_buffer=4))
    time.sleep(0.5)
    got: list[int] = []
    reader = threading.Thread(target=lambda: got.extend(drain(source)))
    reader.start()
    with Client(worker.endpoint) as c:
        c.open_stream("live", fps=20.0, mode="stream", hop=10, lookahead=0)
        for i in range(0, len(walk), 10):
            c.send_window("live", positions=walk[i : i + 10])
            time.sleep(0.02)
        c.close_stream("live")
        n_out = sum(len(f.frame_index) for f in c.frames("live", timeout=60))
    reader.join(60)
    source.close()
    assert got == list(range(n_out)) and source.frames_dropped == 0
