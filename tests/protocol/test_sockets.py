"""Loopback tests with real ZeroMQ sockets: every message type through DEALER/ROUTER and PUB/SUB.

DEALER -> ROUTER and back on tcp://127.0.0.1 (a random port) and on ipc, received with
``copy=False`` so that decoded arrays are views on ZeroMQ's own frame buffers; malformed frames sent
through a socket get an ``error`` reply built by the codec helpers; PUB topics filter per stream.
"""

from __future__ import annotations

import numpy as np
import pytest
import zmq

from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import Sequencer, decode, decode_pub, encode, encode_pub, error_from, pub_topic
from morphostyle.protocol.errors import ProtocolError
from morphostyle.protocol.examples import example_messages

EXAMPLES = example_messages(seed=3, frames=64)
TIMEOUT_MS = 5000


@pytest.fixture
def ctx():
    context = zmq.Context()
    yield context
    context.destroy(linger=0)


def _recv(sock: zmq.Socket) -> list[zmq.Frame]:
    assert sock.poll(TIMEOUT_MS), "nothing arrived"
    return sock.recv_multipart(copy=False)


def _pair(ctx: zmq.Context, transport: str, tmp_path) -> tuple[zmq.Socket, zmq.Socket]:
    router = ctx.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    if transport == "tcp":
        port = router.bind_to_random_port("tcp://127.0.0.1")
        endpoint = f"tcp://127.0.0.1:{port}"
    else:
        endpoint = f"ipc://{tmp_path}/worker.sock"
        router.bind(endpoint)
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(endpoint)
    return router, dealer


@pytest.mark.parametrize("transport", ["tcp", "ipc"])
def test_every_message_type_both_ways(ctx, transport, tmp_path):
    router, dealer = _pair(ctx, transport, tmp_path)
    clock = iter(1.7e9 + i for i in range(1000))
    out = Sequencer(clock=lambda: next(clock))
    identity = None
    for msg in EXAMPLES:
        sent = out.stamp(msg)
        dealer.send_multipart(encode(sent), copy=False)
        frames = _recv(router)
        identity, payload = frames[0].bytes, frames[1:]
        got = decode(payload)
        assert m.same(got, sent), msg.TYPE
        for name in ("positions", "rotations", "features", "root"):
            arr = getattr(got, name, None)
            if arr is not None:  # zero copy: a read-only view on the frame ZeroMQ received
                assert not arr.flags.writeable
                assert any(np.shares_memory(arr, np.frombuffer(f.buffer, np.uint8)) for f in payload[2:])
        # and back to the same client, on the same connection
        router.send_multipart([identity, *encode(sent)], copy=False)
        back = decode(_recv(dealer))
        assert m.same(back, sent)
    assert identity is not None


def test_malformed_frames_through_a_socket_get_an_error_reply(ctx, tmp_path):
    router, dealer = _pair(ctx, "tcp", tmp_path)
    bad = [b"\x84\xa7version\xa31.0\xa4type\xa6window\xa3seq\x05\xa2ts\xcb" + b"\x00" * 8, b"\xc1"]
    healthy = EXAMPLES[8]
    for frames in (bad, [b"garbage"], encode(healthy)):
        dealer.send_multipart(frames, copy=False)
        ident, *payload = _recv(router)
        try:
            decode(payload, accept=m.CLIENT_TYPES)
            reply = m.Heartbeat()
        except ProtocolError as exc:
            reply = error_from(exc, seq=0, ts=1.0)
        router.send_multipart([ident, *encode(reply)])
        answer = decode(_recv(dealer), accept=m.SERVER_TYPES)
        if frames is bad:
            assert answer.TYPE == "error" and answer.code == "malformed" and answer.offending_seq == 5
        elif frames[0] == b"garbage":
            assert answer.TYPE == "error" and answer.code == "malformed" and answer.offending_seq is None
        else:
            assert answer.TYPE == "heartbeat"


def test_pub_sub_topics_per_stream(ctx):
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    sub_one, sub_all = ctx.socket(zmq.SUB), ctx.socket(zmq.SUB)
    for s, topic in ((sub_one, pub_topic("s1")), (sub_all, b"")):
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.SUBSCRIBE, topic)
        s.connect(f"tcp://127.0.0.1:{port}")
    frames_msg = next(x for x in EXAMPLES if x.TYPE == "frames")
    # the slow-joiner problem: publish a probe until both subscribers see it
    probe = frames_msg.replace(stream="s1", seq=0)
    for _ in range(200):
        pub.send_multipart(encode_pub(probe))
        if sub_one.poll(20) and sub_all.poll(20):
            break
    else:
        pytest.fail("subscribers never connected")
    for s in (sub_one, sub_all):
        while s.poll(50):
            s.recv_multipart()
    sent = [frames_msg.replace(stream=sid, seq=i) for i, sid in enumerate(["s10", "s1", "s2", "s1"])]
    for msg in sent:
        pub.send_multipart(encode_pub(msg), copy=False)
    got_all = [decode_pub(_recv(sub_all)) for _ in sent]
    assert [g.stream for g in got_all] == ["s10", "s1", "s2", "s1"]
    got_one = [decode_pub(_recv(sub_one)) for _ in range(2)]
    assert [(g.stream, g.seq) for g in got_one] == [("s1", 1), ("s1", 3)]
    assert not sub_one.poll(100), "s10 must not match a subscription to s1"
    assert all(m.same(a, b) for a, b in zip(got_all, sent, strict=True))
