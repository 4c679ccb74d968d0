"""A stalled subscriber does not grow the worker: a ``morphostyle serve`` process streams three chunk-mode
streams as fast as the model runs for ~20 s while two SUB sockets (all topics, small TCP buffers) never
read. The worker's resident memory (``/proc/<pid>/status`` VmRSS) grows by less than 10 % between warm-up
and the end: its PUB queue per subscriber is bounded (``--pub-hwm-frames``) and drops beyond.

The bound is in messages (``runtime/worker.pub_hwm``: frames / 10, sized for stream-mode messages of ~10
frames); a chunk-mode message holds up to 196 frames (~120 KB), so at the default 4,096 frames a stalled
subscriber of chunk-mode streams pins up to ~409 such messages (~50 MB) before drops start (measured: +16 %
RSS at 20 s with two stalled subscribers, still filling). The test uses 1,024 frames (102 messages) so that
the queues fill during warm-up and the plateau is what is measured."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import zmq

from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client
from morphostyle.runtime.bench import rss_mib
from morphostyle.runtime.cluster_bench import free_port

RUN_S = 24.0
WARM_S = 10.0
PUB_HWM_FRAMES = 1024
LEAD_FRAMES = 3 * 196  # source frames a stream may be ahead of its output


def test_two_stalled_subscribers_do_not_grow_the_worker():
    from tests_helpers import synthetic_walk

    bind, pub = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "morphostyle", "serve", "--untrained", "--threads", "1",
                             "--bind", bind, "--pub", pub, "--pub-hwm-frames", str(PUB_HWM_FRAMES)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    ctx = zmq.Context.instance()
    subs = []
    try:
        assert json.loads(proc.stdout.readline())["event"] == "listening"
        for _ in range(2):
            s = ctx.socket(zmq.SUB)
            s.setsockopt(zmq.LINGER, 0)
            s.setsockopt(zmq.RCVBUF, 4096)
            s.setsockopt(zmq.RCVHWM, 16)
            s.setsockopt(zmq.SUBSCRIBE, b"")
            s.connect(pub)
            subs.append(s)
        walk = synthetic_walk(2000, fps=20.0).astype(np.float32)
        c = Client(bind, timeout=60)
        frames_out = 0
        errors: list[str] = []
        opened = 0
        streams: dict[str, int] = {}

        def open_one() -> None:
            nonlocal opened
            sid = f"s{opened}"
            opened += 1
            c.open_stream(sid, fps=20.0, mode="chunk")
            streams[sid] = 0

        for _ in range(3):
            open_one()
        t0 = time.monotonic()
        rss_warm = None
        got: dict[str, int] = {}  # output frames per stream (flow control: the worker's own input queues
        # must not grow with a slow machine, or RSS growth would measure them instead of the PUB queues)
        while time.monotonic() - t0 < RUN_S:
            for sid in list(streams):
                i = streams[sid]
                if i >= len(walk):
                    c.close_stream(sid)
                    del streams[sid]
                    open_one()
                    continue
                if i - got.get(sid, 0) > LEAD_FRAMES:
                    continue
                c.send_window(sid, positions=walk[i : i + 98])
                streams[sid] = i + 98
            while (msg := c.recv(0.02)) is not None:
                if isinstance(msg, m.Frames):
                    frames_out += len(msg.frame_index)
                    got[msg.stream] = got.get(msg.stream, 0) + len(msg.frame_index)
                elif isinstance(msg, m.Error):
                    errors.append(msg.code)
            if rss_warm is None and time.monotonic() - t0 > WARM_S:
                rss_warm = rss_mib(proc.pid)
        rss_end = rss_mib(proc.pid)
        assert all(s.poll(0) for s in subs)  # the subscribers were sent frames they did not read
        growth = (rss_end - rss_warm) / rss_warm
        print(f"worker RSS warm {rss_warm:.0f} MiB, end {rss_end:.0f} MiB ({100 * growth:+.1f} %), "
              f"{frames_out} frames out in {RUN_S:.0f} s, errors {sorted(set(errors))}")
        assert frames_out > 20 * PUB_HWM_FRAMES  # more than the PUB queues hold, even counted in 196-frame messages
        assert set(errors) <= {"overloaded"}, errors
        assert growth < 0.10, (rss_warm, rss_end)
        c.close()
    finally:
        for s in subs:
            s.close(0)
        proc.terminate()
        proc.wait(10)
