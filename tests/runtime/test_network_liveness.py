"""Liveness over real processes and sockets: kill -9 of a worker under several streams and a restart
on the same endpoint (every stream resumes within 2 s, no frame lost or repeated on the client
side; the blocking and the asyncio client), and a client process killed with kill -9 whose streams
the worker frees at once (closed, reason disconnect)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
import zmq

from morphostyle.protocol import messages as m
from morphostyle.protocol.client import AsyncClient, Client
from morphostyle.protocol.codec import decode_pub
from morphostyle.runtime.cluster_bench import free_port
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.worker import Worker


def serve(bind: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "morphostyle", "serve", "--untrained", "--threads", "1",
                             "--bind", bind, "--no-pub"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = proc.stdout.readline()
    assert json.loads(line)["event"] == "listening", line
    return proc


@pytest.fixture(scope="module")
def walk():
    from tests_helpers import synthetic_walk

    return synthetic_walk(400, fps=20.0).astype(np.float32)  # 20 s at the canonical rate


class AsyncAsBlocking:
    """An ``AsyncClient`` behind the blocking client's calls (on one event loop of its own), so that one
    scenario tests both clients."""

    def __init__(self, endpoint: str, **kw) -> None:
        self.loop = asyncio.new_event_loop()
        self.client = self.loop.run_until_complete(AsyncClient.connect(endpoint, **kw))

    def __getattr__(self, name: str):
        attr = getattr(self.client, name)
        if asyncio.iscoroutinefunction(attr):
            return lambda *a, **kw: self.loop.run_until_complete(attr(*a, **kw))
        return attr

    def frames(self, stream: str, timeout: float | None = None) -> list[m.Frames]:
        async def every():
            return [f async for f in self.client.frames(stream, timeout)]
        return self.loop.run_until_complete(every())

    def close(self) -> None:
        self.client.close()
        self.loop.close()


@pytest.mark.parametrize("kind", ["blocking", "asyncio"])
def test_kill9_worker_restart_resumes_every_stream_without_loss_or_repeat(walk, kind):
    bind = f"tcp://127.0.0.1:{free_port()}"
    proc = serve(bind)
    sids = ("a", "b", "c")
    got: dict[str, list[m.Frames]] = {sid: [] for sid in sids}
    c = Client(bind, timeout=60) if kind == "blocking" else AsyncAsBlocking(bind, timeout=60)

    def take(wait: float) -> None:
        while (msg := c.recv(wait)) is not None:
            if isinstance(msg, m.Frames):
                got[msg.stream].append(msg)
            else:
                assert not isinstance(msg, m.Error), msg  # no window refused, no stream broken
            wait = 0.0

    try:
        for sid in sids:
            c.open_stream(sid, fps=20.0, mode="stream", hop=10, lookahead=4)
        for i in range(0, 200, 10):
            for sid in sids:
                c.send_window(sid, positions=walk[i : i + 10])
        deadline = time.monotonic() + 30
        while min(sum(len(f.frame_index) for f in got[s]) for s in sids) < 150 and time.monotonic() < deadline:
            take(0.2)
        before = {s: sum(len(f.frame_index) for f in got[s]) for s in sids}
        assert min(before.values()) >= 150
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        for i in range(200, 300, 10):  # sent while the worker is down: kept, sent by the resume
            for sid in sids:
                c.send_window(sid, positions=walk[i : i + 10])
            take(0.01)
        proc = serve(bind)
        restarted = time.monotonic()
        resumed: dict[str, float] = {}
        counts = dict(before)
        while len(resumed) < len(sids) and time.monotonic() < restarted + 10:
            take(0.05)
            for s in sids:
                n = sum(len(f.frame_index) for f in got[s])
                if n > counts[s] and s not in resumed and c.resumes:
                    resumed[s] = time.monotonic() - restarted
                counts[s] = n
        assert set(resumed) == set(sids) and max(resumed.values()) < 2.0, resumed
        # the resume re-sent up to ~24 windows a stream: let the worker catch up before sending more, as a
        # user within the per-connection budget (64 pending windows; beyond it windows are refused)
        deadline = time.monotonic() + 30
        while min(sum(len(f.frame_index) for f in got[s]) for s in sids) < 280 and time.monotonic() < deadline:
            take(0.2)
        for i in range(300, 400, 10):
            for sid in sids:
                c.send_window(sid, positions=walk[i : i + 10])
        for sid in sids:
            c.close_stream(sid)
        for sid in sids:
            got[sid].extend(c.frames(sid, timeout=60))
        for sid in sids:
            idx = np.concatenate([f.frame_index for f in got[sid]])
            src = np.concatenate([f.source_frame for f in got[sid]])
            assert np.array_equal(idx, np.arange(len(idx))), sid  # no frame lost, none repeated
            assert len(idx) == 400 and np.all(np.diff(src) >= 0) and src[-1] == 399, sid
        assert c.resumes == 1
    finally:
        c.close()
        proc.kill()
        proc.wait(10)


def test_kill9_client_frees_its_streams_at_once():
    torch.set_num_threads(1)
    from morphostyle.model.infer.stylizer import Stylizer

    st = Stylizer.untrained(seed=0)
    cfg = WorkerConfig(bind="tcp://127.0.0.1:0", pub="tcp://127.0.0.1:0", heartbeat_s=60.0)
    with Worker(st, cfg, log=JsonLog.null()).run_in_thread() as w:
        sub = zmq.Context.instance().socket(zmq.SUB)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(w.pub_endpoint)
        time.sleep(0.3)
        code = ("import sys, time; from morphostyle.protocol.client import Client; c = Client(sys.argv[1]); "
                "[c.open_stream(f'k{i}', fps=20.0) for i in range(3)]; print('open', flush=True); time.sleep(60)")
        child = subprocess.Popen([sys.executable, "-c", code, w.endpoint], stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().strip() == "open"
        assert len(w.streams) == 3
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
        killed = time.monotonic()
        reasons = {}
        while len(reasons) < 3 and time.monotonic() < killed + 5:
            if sub.poll(100):
                msg = decode_pub(sub.recv_multipart())
                if isinstance(msg, m.Closed):
                    reasons[msg.stream] = msg.reason
        assert reasons == {"k0": "disconnect", "k1": "disconnect", "k2": "disconnect"}
        while w.streams and time.monotonic() < killed + 2.0:  # the PUB copy goes out just before the pop
            time.sleep(0.01)
        assert time.monotonic() - killed < 2.0 and not w.streams  # not 3 x heartbeat_s = 180 s
        again = Client(w.endpoint)
        again.open_stream("k0", fps=20.0)  # the id is free at once
        again.close()
        sub.close(0)


def test_asyncio_producer_and_consumer_tasks_survive_a_worker_restart(walk):
    """The usual asyncio pattern: one task sends windows, another iterates frames. A kill -9 of the worker and
    a restart resume the stream once (the other task waits while the resume runs, so its windows are not
    sent before the re-open and the resume's replies are not taken from it): every frame comes once."""
    bind = f"tcp://127.0.0.1:{free_port()}"
    proc = serve(bind)
    state = {"proc": proc}

    async def go() -> tuple[list[m.Frames], int]:
        c = await AsyncClient.connect(bind, timeout=60)
        await c.open_stream("a", fps=20.0, mode="stream", hop=10, lookahead=4)
        got: list[m.Frames] = []

        async def produce() -> None:
            for i in range(0, 400, 10):
                if i == 150:  # the worker dies mid-stream and comes back
                    os.kill(state["proc"].pid, signal.SIGKILL)
                    state["proc"].wait(10)
                    state["proc"] = await asyncio.to_thread(serve, bind)
                await c.send_window("a", positions=walk[i : i + 10])
                await asyncio.sleep(0.1)
            await c.close_stream("a")

        async def consume() -> None:
            async for f in c.frames("a", timeout=60):
                got.append(f)

        await asyncio.gather(produce(), consume())
        resumes = c.resumes
        c.close()
        return got, resumes

    try:
        got, resumes = asyncio.run(asyncio.wait_for(go(), 120))
        idx = np.concatenate([f.frame_index for f in got])
        src = np.concatenate([f.source_frame for f in got])
        assert np.array_equal(idx, np.arange(400)), (len(idx), idx[:5], idx[-5:])  # none lost, none repeated
        assert np.all(np.diff(src) >= 0) and src[-1] == 399
        assert resumes == 1
    finally:
        state["proc"].kill()
        state["proc"].wait(10)
