"""Slow requests do not stall other streams: a text body (the first loads a text model) and a 4,096-frame
reference style with a caption opened beside a running stream, over real loopback sockets; the slow work
runs in the worker's offload process (runtime/offload.py). The running stream's frames are measured from
input arrival to send (``frames.timings``): while the slow work runs, 95 % of them wait at most 50 ms longer
than the slowest frame of the same stream just before it (its own model windows take 40-100 ms on this
shared 2-core machine, so the bar is on the added delay, not on the absolute wait), and the worst one at most
``WORST_ADDED_S`` longer (CPU contention on a loaded machine, measured below)."""

from __future__ import annotations

import time

import numpy as np
import torch

from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.worker import Worker

ADDED_DELAY_S = 0.05  # the bar: added wait of a running stream's frame while slow work runs (95 % of frames)
# the worst frame: measured 0.10-0.27 s above the stream's own slowest frame at a load average of 7 on this 2-core
# machine (CPU time, not the GIL: the thread pool this replaces stalled frames ~1 s); bounded with margin
WORST_ADDED_S = 0.4


def run_windows(run: Client, slow: Client, walk: np.ndarray, i: int, n: int, opened: list[str],
                frames: list[m.Frames]) -> int:
    """Send ``n`` windows of 10 frames at 10 Hz from row ``i``, collecting frames and slow replies."""
    for _ in range(n):
        run.send_window("run", positions=walk[i : i + 10])
        i += 10
        time.sleep(0.1)
        while (msg := run.recv(0)) is not None:
            if isinstance(msg, m.Frames):
                frames.append(msg)
        while (msg := slow.recv(0)) is not None:
            if isinstance(msg, m.StreamOpened):
                opened.append(msg.stream)
            assert not isinstance(msg, m.Error), msg
    return i


def waits(frames: list[m.Frames]) -> list[float]:
    return [f.timings["send"] - f.timings["recv"] for f in frames]


def test_a_text_body_and_a_long_reference_delay_no_running_stream_frame(tmp_path):
    from tests_helpers import synthetic_walk

    from morphostyle.model.infer.stylizer import Stylizer

    torch.set_num_threads(1)
    st = Stylizer.untrained(seed=0)
    walk = synthetic_walk(8000, fps=20.0).astype(np.float32)
    cfg = WorkerConfig(bind="tcp://127.0.0.1:0", pub=None)
    with Worker(st, cfg, log=JsonLog.null()).run_in_thread() as w:
        run = Client(w.endpoint)
        run.open_stream("run", fps=20.0, mode="stream", hop=10, lookahead=0)
        w.offload.warm().result(timeout=120)  # the process starts once (its one-time cost is not measured)
        slow = Client(w.endpoint)
        opened: list[str] = []
        before: list[m.Frames] = []
        i = run_windows(run, slow, walk, 0, 40, opened, before)  # the stream alone, warmed up
        base = sorted(waits(before[10:]))
        # the slow requests go out without waiting for their replies
        slow.send(slow.open_msg("texty", fps=20.0, target=m.Target(kind="text", text="a 190 cm tall heavy man")))
        slow.send(slow.open_msg("refy", fps=20.0, style=m.Style(kind="reference", positions=walk[:4096], fps=20.0),
                                caption="a proud walk"))
        during: list[m.Frames] = []
        t_end = time.monotonic() + 60.0
        while len(opened) < 2 and time.monotonic() < t_end and i < len(walk) - 200:
            i = run_windows(run, slow, walk, i, 1, opened, during)
        run_windows(run, slow, walk, i, 10, opened, during)  # and the frames served right after the opens
        assert sorted(opened) == ["refy", "texty"]
        slowed = sorted(waits(during))
        print(f"running stream wait ms: alone max {1000 * base[-1]:.0f} median {1000 * base[len(base) // 2]:.0f}; "
              f"beside the slow work max {1000 * slowed[-1]:.0f} median {1000 * slowed[len(slowed) // 2]:.0f} "
              f"({len(slowed)} frames)")
        assert len(slowed) > 20
        assert slowed[int(0.95 * len(slowed))] < base[-1] + ADDED_DELAY_S, (base[-5:], slowed[-8:])
        assert slowed[-1] < base[-1] + WORST_ADDED_S, (base[-5:], slowed[-5:])
