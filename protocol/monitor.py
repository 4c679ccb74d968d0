"""Transport events of a ZeroMQ socket, drained as they come so they can never stall the context.

libzmq reports a socket's transport events (connected, disconnected, handshake...) by sending them on
an inproc PAIR socket from the context's I/O thread, and that send blocks once the PAIR's queue is
full (about two thousand unread events). A blocked I/O thread stops every socket of the context: in
one process, every client and worker sharing ``zmq.Context.instance()`` goes silent for good. Reading
the monitor only "when the owner next looks" is therefore not enough: a busy worker or a client
nobody polls lets a peer that connects and disconnects in a loop freeze them all.

``EventDrain`` gives the monitor socket to a daemon thread that reads it at once and keeps the last
``keep`` event codes in a bounded queue; the owner takes them with ``take()`` whenever it likes. The
monitored socket itself stays with its owner's thread (the drain thread touches only the PAIR).
"""

from __future__ import annotations

import itertools
import threading
from collections import deque

import zmq
from zmq.utils.monitor import recv_monitor_message

POLL_MS = 100  # poll slice of the drain thread
KEEP_EVENTS = 1024  # events kept for the owner; older ones are dropped (the owner wants the latest)
_ADDRESSES = itertools.count()  # inproc addresses of the monitors


class EventDrain:
    """Watch ``sock``'s ``events`` (a ``zmq.EVENT_*`` mask) from a daemon thread."""

    def __init__(self, sock: zmq.Socket, events: int, *, keep: int = KEEP_EVENTS, name: str = "zmq-monitor") -> None:
        self.sock = sock
        # MONITOR_STOPPED too: libzmq sends it when monitoring ends (disable_monitor or the socket's close),
        # and only then may the thread close its PAIR (an event sent to a PAIR without a peer would block)
        # the PAIR is a plain (blocking) socket on the same libzmq context, whatever ``sock`` is: an
        # asyncio socket's own get_monitor_socket would give an asyncio PAIR, which a thread cannot poll
        addr = f"inproc://morphostyle-monitor-{next(_ADDRESSES)}-{id(self):x}"
        sock.monitor(addr, events | zmq.EVENT_MONITOR_STOPPED)
        self._ctx = zmq.Context(shadow=sock.context)  # keeps a reference to the socket's context
        self._mon: zmq.Socket = self._ctx.socket(zmq.PAIR)
        self._mon.connect(addr)
        self._events: deque[int] = deque(maxlen=keep)
        self._dropped = 0  # OR of the kinds of events the full queue dropped since the last take()
        self._lock = threading.Lock()
        self._closed = False
        self.seen = 0  # events read so far (kept or dropped)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        mon = self._mon
        try:
            while True:
                if not mon.poll(POLL_MS):
                    continue
                event = int(recv_monitor_message(mon).get("event"))
                if event == zmq.EVENT_MONITOR_STOPPED:
                    break
                with self._lock:
                    if len(self._events) == self._events.maxlen:
                        self._dropped |= self._events[0]
                    self._events.append(event)
                    self.seen += 1
        except zmq.ZMQError:  # the context was terminated under us: nothing left to watch
            pass
        finally:
            mon.close(linger=0)

    def take(self) -> list[int]:
        """The event codes seen since the last call, oldest first (at most ``keep`` of them). When the
        queue overflowed, one event of each dropped kind comes first, disconnects before the rest, so
        that a dropped disconnect is never mistaken for none."""
        with self._lock:
            got = list(self._events)
            dropped, self._dropped = self._dropped, 0
            self._events.clear()
        if dropped:
            kinds = [bit for bit in (1 << i for i in range(32)) if dropped & bit]
            kinds.sort(key=lambda k: k != zmq.EVENT_DISCONNECTED)
            got = kinds + got
        return got

    def close(self) -> None:
        """Stop watching (call from the thread that owns ``sock``, before closing it): monitoring is
        disabled first, then the thread, having read MONITOR_STOPPED, closes its PAIR."""
        if self._closed:
            return
        self._closed = True
        if not self.sock.closed:
            try:
                self.sock.disable_monitor()
            except zmq.ZMQError:
                pass
        self._thread.join(timeout=2 * POLL_MS / 1000 + 1.0)
