"""EventDrain: unread transport events must never stall the ZeroMQ context (protocol/monitor.py).

Without the drain thread, a ROUTER whose monitor nobody reads blocks the context's I/O thread after
about two thousand disconnects, and every other socket of that context goes silent. The test uses a
private context so a failure cannot reach the rest of the suite.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import zmq

from morphostyle.protocol.monitor import EventDrain

CHURN = 3000  # more connect/disconnect cycles than an unread monitor queue holds (about 2000)


def _pair_talks(ctx: zmq.Context) -> bool:
    r = ctx.socket(zmq.ROUTER)
    d = ctx.socket(zmq.DEALER)
    try:
        for s in (r, d):
            s.setsockopt(zmq.LINGER, 0)
        port = r.bind_to_random_port("tcp://127.0.0.1")
        d.connect(f"tcp://127.0.0.1:{port}")
        d.send(b"hi")
        return bool(r.poll(5000))
    finally:
        r.close()
        d.close()


def _churn(ctx: zmq.Context, router: zmq.Socket, port: int, n: int) -> None:
    """``n`` peers that each connect, send one message (read by ``router``) and disconnect."""
    for _ in range(n):
        d = ctx.socket(zmq.DEALER)
        d.setsockopt(zmq.LINGER, 0)
        d.connect(f"tcp://127.0.0.1:{port}")
        d.send(b"x")
        assert router.poll(5000), "the context stopped moving messages"
        router.recv_multipart()
        d.close()


@contextmanager
def watched_router(events: int, keep: int):
    """A ROUTER on a private context with an EventDrain on it -> (context, router, port, drain)."""
    ctx = zmq.Context()
    router = ctx.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    drain = EventDrain(router, events, keep=keep)
    try:
        yield ctx, router, port, drain
    finally:
        drain.close()
        router.close()
    ctx.term()


def test_a_router_churned_by_thousands_of_peers_leaves_its_context_working():
    with watched_router(zmq.EVENT_DISCONNECTED, 16) as (ctx, router, port, drain):
        _churn(ctx, router, port, CHURN)  # the owner never calls take() meanwhile
        assert _pair_talks(ctx)
        got = drain.take()
        # bounded (16 kept + one of each dropped kind first), and only what was asked
        assert len(got) <= 17 and set(got) <= {zmq.EVENT_DISCONNECTED}
        assert drain.seen > 0


def test_close_stops_the_thread_and_take_still_answers():
    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    drain = EventDrain(s, zmq.EVENT_ALL)
    drain.close()
    assert not drain._thread.is_alive()
    assert isinstance(drain.take(), list)
    drain.close()  # twice is harmless
    s.close()
    ctx.term()


def test_an_overflowing_queue_still_reports_the_dropped_disconnect_first():
    with watched_router(zmq.EVENT_DISCONNECTED | zmq.EVENT_ACCEPTED, 3) as (ctx, router, port, drain):
        _churn(ctx, router, port, 6)  # accepted, disconnected, ... : more than 3 kept
        deadline = time.monotonic() + 5
        while drain.seen < 12 and time.monotonic() < deadline:
            time.sleep(0.01)
        got = drain.take()
        assert got[0] == zmq.EVENT_DISCONNECTED and len(got) <= 3 + 2
        assert drain.take() == []
