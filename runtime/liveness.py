"""Liveness of the worker's peers: transport events and probes, so a dead peer's streams go at once.

A client killed with ``kill -9`` says nothing; without help its streams would stay reserved until
the idle timeout. ``PeerWatch`` listens to the ROUTER socket's ZeroMQ monitor: when the transport
reports a lost connection (``EVENT_DISCONNECTED``) the worker probes its connections, and it also
probes any connection it has sent nothing to for ``probe_s`` (the worker's half of the two-way
heartbeat). A probe is an unsolicited ``heartbeat`` sent with ``ZMQ_ROUTER_MANDATORY`` set, which
makes ZeroMQ raise ``EHOSTUNREACH`` for a routing id it no longer has a connection for; such a
peer is gone and its streams are closed with reason ``disconnect``. A full send queue (``EAGAIN``)
means a slow peer, not a dead one.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import zmq

from morphostyle.protocol.monitor import EventDrain

RECHECK_S = 0.5  # after a transport disconnect, connections are probed again for this long
RECHECK_EVERY_S = 0.05  # ... this often


class PeerWatch:
    """The ROUTER's monitor socket: ``lost()`` says whether a connection dropped since the last call."""

    def __init__(self, router: zmq.Socket, recheck_s: float = RECHECK_S) -> None:
        # drained by its own thread: unread events would block the context's I/O thread (protocol/monitor.py)
        self.monitor: EventDrain | None = EventDrain(router, zmq.EVENT_DISCONNECTED, name="worker-monitor")
        self.recheck_s = recheck_s
        self.until = 0.0  # monotonic time until which the connections are probed again
        self.next_probe = 0.0  # ... every RECHECK_EVERY_S

    def lost(self) -> bool:
        """True when the connections should be probed: a lost connection was reported in the last
        ``recheck_s`` seconds (at most every ``RECHECK_EVERY_S``; the event can come before the ROUTER has
        dropped the peer's route, so one probe right away is not enough)."""
        if self.monitor is None:
            return False
        now = time.monotonic()
        if zmq.EVENT_DISCONNECTED in self.monitor.take():
            self.until, self.next_probe = now + self.recheck_s, now
        if now < self.until and now >= self.next_probe:
            self.next_probe = now + RECHECK_EVERY_S
            return True
        return False

    def close(self) -> None:
        if self.monitor is not None:
            self.monitor.close()
            self.monitor = None


def reachable(router: zmq.Socket, ident: bytes, frames: Sequence[Any]) -> bool:
    """Send ``frames`` to ``ident`` without blocking; False when ZeroMQ has no connection for it."""
    router.setsockopt(zmq.ROUTER_MANDATORY, 1)
    try:
        router.send_multipart([ident, *frames], zmq.NOBLOCK, copy=False)
    except zmq.Again:
        return True  # its queue is full: slow, not gone
    except zmq.ZMQError as exc:
        if exc.errno == zmq.EHOSTUNREACH:
            return False
        raise
    finally:
        router.setsockopt(zmq.ROUTER_MANDATORY, 0)
    return True
