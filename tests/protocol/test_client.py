"""The protocol's asyncio client against a real worker on loopback (tcp://127.0.0.1, a random port).

The same stream through ``AsyncClient`` and the blocking ``Client`` gives the same frames; requests
are matched to their replies by message id (acks, stats, typed ``error`` replies raised as
``ClientError``) while other streams' frames are kept for later; several asyncio clients share one
event loop; a worker that never answers is a ``TimeoutError``. Real sockets, the untrained model.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
import torch
import zmq

from morphostyle.protocol import messages as m
from morphostyle.protocol.client import AsyncClient, Client, ClientError, collect
from morphostyle.protocol.codec import decode
from morphostyle.protocol.limits import DEFAULT_LIMITS


@pytest.fixture(scope="module")
def worker():
    from morphostyle.model.infer.stylizer import Stylizer
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.worker import Worker

    torch.set_num_threads(1)
    w = Worker(Stylizer.untrained(seed=0), WorkerConfig(bind="tcp://127.0.0.1:0", pub=None),
               log=JsonLog.null()).run_in_thread()
    yield w
    w.stop()
    w.join()


@pytest.fixture(scope="module")
def walk():
    from tests_helpers import synthetic_walk

    return synthetic_walk(300, fps=30.0).astype(np.float32)  # 10 s at 30 fps


async def _play(c: AsyncClient, sid: str, walk: np.ndarray, n: int = 15) -> None:
    for i in range(0, len(walk), n):
        await c.send_window(sid, positions=walk[i : i + n])


def test_async_and_blocking_clients_get_the_same_frames(worker, walk):
    async def go() -> list[m.Frames]:
        c = await AsyncClient.connect(worker.endpoint)
        try:
            assert c.welcome is not None and "proud" in c.welcome.style_presets
            opened = await c.open_stream("async-1", fps=30.0, style="proud", target="tall")
            assert opened.stream == "async-1" and opened.mode == "chunk"
            await _play(c, "async-1", walk)
            await c.close_stream("async-1")
            return [f async for f in c.frames("async-1")]
        finally:
            c.close()

    got = collect(asyncio.run(go()))
    with Client(worker.endpoint) as c:
        c.open_stream("blocking-1", fps=30.0, style="proud", target="tall")
        for i in range(0, len(walk), 15):
            c.send_window("blocking-1", positions=walk[i : i + 15])
        c.close_stream("blocking-1")
        ref = collect(list(c.frames("blocking-1")))
    assert np.array_equal(got["frame_index"], np.arange(200))
    assert np.array_equal(got["frame_index"], ref["frame_index"])
    assert np.array_equal(got["source_frame"], ref["source_frame"])
    np.testing.assert_allclose(got["positions"], ref["positions"], atol=1e-5)


def test_async_requests_match_replies_and_keep_other_streams_frames(worker, walk):
    async def go() -> tuple[list[m.Frames], list[m.Frames], m.Ack, m.Ack, m.StatsReply, list[ClientError]]:
        async with AsyncClient(worker.endpoint) as c:
            await c.open_stream("a", fps=30.0, style="proud", mode="stream", hop=10, lookahead=10)
            await c.open_stream("b", fps=30.0, style="proud", mode="stream", hop=10, lookahead=10)
            errors = []
            for bad in (c.open_stream("a", fps=30.0), c.set_body("nope", "tall"),
                        c.open_stream("c", fps=30.0, style="no-such-style")):
                with pytest.raises(ClientError) as err:
                    await bad
                errors.append(err.value)
            await _play(c, "a", walk[:150])
            await _play(c, "b", walk[:150])
            # frames of both streams are on the way while these requests wait for their replies
            style_ack = await c.set_style("a", "elderly", crossfade=10)
            alpha_ack = await c.set_alpha("b", 1.0, crossfade=0)
            stats = await c.stats()
            await _play(c, "a", walk[150:])
            await _play(c, "b", walk[150:])
            await c.close_stream("a")
            await c.close_stream("b")
            b = [f async for f in c.frames("b")]  # a's frames and closed are kept meanwhile
            a = [f async for f in c.frames("a")]
            return a, b, style_ack, alpha_ack, stats, errors

    a, b, style_ack, alpha_ack, stats, errors = asyncio.run(go())
    assert style_ack.of == "set_style" and style_ack.stream == "a" and style_ack.style_id == "preset:elderly"
    assert alpha_ack.of == "set_alpha" and alpha_ack.stream == "b"
    assert stats.open_streams >= 2 and {s.stream for s in stats.streams} == {"a", "b"}
    assert [e.code for e in errors] == ["stream_exists", "unknown_stream", "unknown_preset"]
    for frames in (a, b):
        assert np.array_equal(collect(frames)["frame_index"], np.arange(200))
    assert a[-1].final and b[-1].final


def test_async_clients_share_one_event_loop(worker, walk):
    async def one(k: int) -> np.ndarray:
        c = await AsyncClient.connect(worker.endpoint, name=f"async-{k}")
        try:
            sid = f"gather-{k}"
            await c.open_stream(sid, fps=30.0, style="proud", mode="stream", hop=10, lookahead=10)
            await _play(c, sid, walk[: 150 + 30 * k])
            await c.close_stream(sid)
            return collect([f async for f in c.frames(sid, timeout=30.0)])["frame_index"]
        finally:
            c.close()

    async def go() -> list[np.ndarray]:
        return await asyncio.gather(*(one(k) for k in range(3)))

    for k, index in enumerate(asyncio.run(go())):
        assert np.array_equal(index, np.arange(int((150 + 30 * k - 1) / 30 * 20) + 1))


def test_async_request_without_an_answer_times_out():
    ctx = zmq.Context()
    silent = ctx.socket(zmq.ROUTER)  # takes the hello, never answers
    silent.setsockopt(zmq.LINGER, 0)
    port = silent.bind_to_random_port("tcp://127.0.0.1")

    async def go() -> None:
        await AsyncClient.connect(f"tcp://127.0.0.1:{port}", timeout=0.3, linger_ms=0)

    try:
        with pytest.raises(TimeoutError, match="no welcome answering hello"):
            asyncio.run(go())
        assert silent.poll(1000)  # the hello did go out
        hello = decode(silent.recv_multipart()[1:])  # after the routing id
        assert isinstance(hello, m.Hello) and hello.msg_id is not None
    finally:
        silent.close(0)
        ctx.term()


def test_a_refused_window_is_not_consumed_and_the_client_numbering_goes_back(worker, walk):
    with Client(worker.endpoint) as c:
        c.open_stream("refused", fps=30.0, mode="stream", hop=16, lookahead=16)
        c.send_window("refused", positions=walk[:15])
        c.send_window("refused", positions=walk[15:30, :10])  # 10 joints: input_mismatch, not consumed
        c.send_window("refused", positions=walk[15:30])  # numbered 30 before the refusal arrives: out_of_order
        errors = []
        while len(errors) < 2:
            msg = c.recv(10)
            if isinstance(msg, m.Error):
                errors.append(msg.code)
        assert errors == ["input_mismatch", "out_of_order"]
        assert c.next_frame["refused"] == 15
        for i in range(15, 90, 15):
            c.send_window("refused", positions=walk[i : i + 15])
        c.close_stream("refused")
        got = collect(list(c.frames("refused")))
        assert len(got["frame_index"]) == 60  # 90 source frames at 30 fps, every one taken once
        assert not [x for x in c.inbox if isinstance(x, m.Error)]


def test_hello_is_enforced_and_closed_answers_close(worker):
    with Client(worker.endpoint, hello=False) as c:
        with pytest.raises(ClientError) as e:
            c.stats()
        assert e.value.code == "hello_required"
        c.hello()
        with pytest.raises(ClientError) as e:
            c.hello()
        assert e.value.code == "hello_repeated"
        c.open_stream("short")
        closed = c.request(m.Close(stream="short", flush=False, msg_id="bye"), m.Closed)
        assert closed.reply_to == "bye" and closed.reason == "client"


def test_a_1_0_peer_gets_1_0_messages():
    welcome = m.Welcome(server="w", protocol="1.0", checkpoint="c", limits=DEFAULT_LIMITS, rig_joints={"r": ("a",)},
                        beta_dim=6)
    old = m.for_version(welcome, "1.0")
    assert old.version == "1.0" and old.rig_joints is None and old.beta_dim is None
    err = m.for_version(m.Error(code="joint_order", message="x"), "1.0")
    assert err.code == "input_mismatch"
    assert m.for_version(welcome, m.Welcome.__dataclass_fields__["version"].default) is welcome


def test_welcome_names_the_models_default_alpha_and_the_client_uses_it(walk):
    """1.2: ``welcome.alpha_default`` is the worker's model default; ``open_stream`` without ``alpha`` sends it
    (the frames equal a stream opened with that alpha, not with the protocol's 0.5); a 1.1 peer is not told."""
    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.worker import Worker

    w = Worker(Stylizer.untrained(seed=0, config=StylizerConfig(default_alpha=1.25)),
               WorkerConfig(bind="tcp://127.0.0.1:0", pub=None), log=JsonLog.null()).run_in_thread()
    try:
        out = {}
        with Client(w.endpoint, timeout=60) as c:
            assert c.welcome.alpha_default == 1.25
            for sid, kw in (("implicit", {}), ("explicit", {"alpha": 1.25}), ("half", {"alpha": 0.5})):
                c.open_stream(sid, fps=30.0, **kw)
                c.send_window(sid, positions=walk[:200])
                c.close_stream(sid)
                out[sid] = collect(list(c.frames(sid, timeout=60)))["positions"]
        np.testing.assert_array_equal(out["implicit"], out["explicit"])
        assert not np.allclose(out["implicit"], out["half"])
        with Client(w.endpoint, timeout=60, hello=False) as old:
            welcome = old.request(m.Hello(client="old", msg_id=old.msg_id(), version="1.1"), m.Welcome)
            assert welcome.protocol == "1.1" and welcome.alpha_default is None
    finally:
        w.stop()
        w.join()


def test_stale_errors_are_dropped_per_resumed_stream_only():
    """After a broker's ``stream_lost`` resumes stream "a" alone, a stale error about "a" (answering a
    message sent before the resume) is dropped, but the same error about the healthy stream "b" reaches
    the user; after a worker restart (a resume of the connection) both are dropped."""
    from morphostyle.protocol import messages as m
    from morphostyle.protocol.client import ClientCore

    core = ClientCore(lambda: 0.0, "t", 1.0)

    def err(stream: str) -> m.Error:
        return m.Error(code="out_of_order", message="x", fatal=False, stream=stream, offending_seq=3, seq=9, ts=0.0)

    core.stale_below["a"] = 10  # what _resume(["a"]) records
    assert core.note(err("a")) is None
    assert core.note(err("b")) is not None
    core.stale_below[None] = 10  # a full resume
    assert core.note(err("b")) is None
    # the entries are pruned: a stream's goes with its closed, and a full resume keeps only its own
    core.stale_below = {"a": 10, "c": 12}
    core.note(m.Closed(stream="a", reason="client", frames_in=0, frames_out=0, seq=11, ts=0.0))
    assert core.stale_below == {"c": 12}
    steps = core.resume_steps(None)
    msg, reply = next(steps)
    assert isinstance(msg, m.Hello) and reply is m.Welcome and set(core.stale_below) == {None}
    steps.close()
    assert not core.resuming
