"""``morphostyle fuzz``: malformed and hostile messages at a live worker beside a healthy stream.

A seeded generator makes every kind of bad message the worker must survive: random frames, cut or
bit-flipped encodings of valid messages, headers that are not maps, wrong versions, unknown types,
extra or missing frames, buffers that disagree with their declared shape, NaN arrays, oversize
frames, stale sequence numbers, windows and changes for streams that are not the sender's. They go
through a DEALER of their own while another client streams a walk in chunk mode; the run passes
when the healthy stream got every frame, in order, and no error, and the worker answered the bad
messages (each with a typed error, or dropped with a log line).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator

import msgpack
import numpy as np
import zmq

from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import decode, encode
from morphostyle.protocol.examples import example_messages
from morphostyle.protocol.limits import LIMIT_CEILINGS


def malformed_messages(seed: int = 0) -> Iterator[list[bytes]]:
    """An endless, seeded stream of bad multipart messages."""
    rng = np.random.default_rng(seed)
    valid = [[bytes(f) for f in encode(x)] for x in example_messages(seed=seed, frames=4)
             if x.TYPE in m.CLIENT_TYPES]
    head = {"version": "1.0", "type": "window", "seq": 0, "ts": 1.0, "stream": "healthy"}
    i = 0
    while True:
        i += 1
        kind = i % 12
        base = [bytearray(f) for f in valid[int(rng.integers(len(valid)))]]
        if kind == 0:
            yield [rng.bytes(int(rng.integers(0, 64))) for _ in range(int(rng.integers(1, 5)))]
        elif kind == 1:  # cut a frame
            j = int(rng.integers(len(base)))
            base[j] = base[j][: int(rng.integers(0, max(len(base[j]), 1)))]
            yield [bytes(f) for f in base]
        elif kind == 2:  # flip bytes
            j = int(rng.integers(min(2, len(base))))
            for _ in range(int(rng.integers(1, 4))):
                if base[j]:
                    base[j][int(rng.integers(len(base[j])))] ^= int(rng.integers(1, 256))
            yield [bytes(f) for f in base]
        elif kind == 3:
            yield [msgpack.packb([1, 2, 3]), b"\x80"]  # header not a map
        elif kind == 4:
            yield [msgpack.packb({**head, "version": f"{int(rng.integers(2, 9))}.0"}), b"\x80"]
        elif kind == 5:
            yield [msgpack.packb({**head, "type": "teleport"}), b"\x80"]
        elif kind == 6:  # an extra, unreferenced buffer
            yield [bytes(f) for f in base] + [rng.bytes(16)]
        elif kind == 7:  # a window whose buffer is shorter than its shape
            c = {"first_frame": 0, "positions": {"buffer": 0, "dtype": "<f4", "shape": [4, 22, 3]}}
            yield [msgpack.packb({**head, "seq": int(rng.integers(1 << 40))}), msgpack.packb(c), rng.bytes(100)]
        elif kind == 8:  # NaN positions
            c = {"first_frame": 0, "positions": {"buffer": 0, "dtype": "<f4", "shape": [2, 22, 3]}}
            yield [msgpack.packb({**head, "seq": int(rng.integers(1 << 40))}), msgpack.packb(c),
                   np.full((2, 22, 3), np.nan, np.float32).tobytes()]
        elif kind == 9:  # oversize content frame
            yield [msgpack.packb(head), b"\x80" + bytes(70_000)]
        elif kind == 10:  # a well-formed window for a stream this connection does not own
            w = m.Window(stream="healthy", first_frame=0, seq=int(rng.integers(1 << 40)),
                         positions=rng.normal(size=(2, 22, 3)).astype(np.float32))
            yield [bytes(f) for f in encode(w)]
        else:  # declared sizes far beyond the limits
            c = {"first_frame": 0, "positions": {"buffer": 0, "dtype": "<f4", "shape": [1 << 30, 22, 3]}}
            yield [msgpack.packb({**head, "seq": 1}), msgpack.packb(c), b"\x00" * 12]


def run_fuzz(count: int = 100_000, seed: int = 0, max_seconds: float = 600.0, endpoint: str | None = None,
             healthy_every: int = 250, context: zmq.Context | None = None) -> dict:
    """Send ``count`` bad messages (or for ``max_seconds``) beside a healthy stream; the report."""
    from morphostyle.protocol.client import Client
    from morphostyle.runtime.synth import synthetic_walk

    worker = None
    ctx = context or zmq.Context.instance()
    if endpoint is None:
        import torch

        from morphostyle.model.infer.stylizer import Stylizer
        from morphostyle.runtime.config import WorkerConfig
        from morphostyle.runtime.log import JsonLog
        from morphostyle.runtime.worker import Worker

        torch.set_num_threads(1)
        worker = Worker(Stylizer.untrained(seed=0), WorkerConfig(bind="tcp://127.0.0.1:0", pub=None),
                        log=JsonLog(stream=None), context=ctx).run_in_thread()
        endpoint = worker.endpoint
    healthy = Client(endpoint, context=ctx, name="fuzz-healthy")
    walk = synthetic_walk(max(count // healthy_every * 4, 8) + 8)
    healthy.open_stream("healthy", style="proud", target="tall")
    bad = ctx.socket(zmq.DEALER)
    bad.setsockopt(zmq.LINGER, 0)
    bad.connect(endpoint)
    codes: Counter[str] = Counter()
    replies = 0
    sent = 0
    frames_sent = 0
    t0 = time.monotonic()

    def drain_bad() -> None:
        nonlocal replies
        while bad.poll(0):
            msg = decode(bad.recv_multipart(), LIMIT_CEILINGS)
            replies += 1
            if isinstance(msg, m.Error):
                codes[msg.code] += 1

    gen = malformed_messages(seed)
    while sent < count and time.monotonic() - t0 < max_seconds:
        bad.send_multipart(next(gen))
        sent += 1
        if sent % healthy_every == 0 and frames_sent + 4 <= len(walk):
            healthy.send_window("healthy", positions=walk[frames_sent : frames_sent + 4])
            frames_sent += 4
        if sent % 64 == 0:
            drain_bad()
            while sent - replies > 5000 and time.monotonic() - t0 < max_seconds:  # stay within the HWMs
                bad.poll(100)
                drain_bad()
    deadline = time.monotonic() + 30
    while replies < sent and time.monotonic() < deadline:
        bad.poll(100)
        drain_bad()
    healthy.close_stream("healthy")
    frames, errors = [], []
    for msg in healthy.frames("healthy", timeout=60):
        frames.append(msg)
    errors = [x for x in healthy.inbox if isinstance(x, m.Error)]
    idx = np.concatenate([f.frame_index for f in frames]) if frames else np.zeros(0, np.int64)
    expected = frames_sent  # 20 fps canonical input: one output frame per input frame
    ordered = bool(len(idx) == expected and np.array_equal(idx, np.arange(expected)))
    bad.close(linger=0)
    healthy.close()
    if worker is not None:
        worker.stop()
        worker.join()
    return {"malformed_sent": sent, "replies": replies, "codes": dict(codes),
            "seconds": round(time.monotonic() - t0, 2),
            "healthy_frames_sent": frames_sent, "healthy_frames_out": int(len(idx)), "healthy_errors": len(errors),
            "healthy_ok": ordered and not errors and replies == sent}
