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

import threading
from collections import deque

import zmq
from zmq.utils.monitor import recv_monitor_message

POLL_MS = 100  # how often the drain thread looks at its stop flag while no event comes
KEEP_EVENTS = 1024  # events kept for the owner; older ones are dropped (the owner wants the latest)


class EventDrain:
    """Watch ``sock``'s ``events`` (a ``zmq.EVENT_*`` mask) from a daemon thread."""

    def __init__(self, sock: zmq.Socket, events: int, *, keep: int = KEEP_EVENTS, name: str = "zmq-monitor") -> None:
        self.sock = sock
        self._mon: zmq.Socket = sock.get_monitor_socket(events)
        self._events: deque[int] = deque(maxlen=keep)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.seen = 0  # events read so far (kept or dropped)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        mon = self._mon
        try:
            while not self._stop.is_set():
                if not mon.poll(POLL_MS):
                    continue
                event = recv_monitor_message(mon).get("event")
                if event == zmq.EVENT_MONITOR_STOPPED:
                    break
                with self._lock:
                    self._events.append(int(event))
                    self.seen += 1
        except zmq.ZMQError:  # the context was terminated under us: nothing left to watch
            pass
        finally:
            mon.close(linger=0)

    def take(self) -> list[int]:
        """The event codes seen since the last call, oldest first (at most ``keep`` of them)."""
        with self._lock:
            got = list(self._events)
            self._events.clear()
        return got

    def close(self) -> None:
        """Stop watching (call from the thread that owns ``sock``, before closing it)."""
        if self._stop.is_set():
            return
        self._stop.set()
        if not self.sock.closed:
            try:
                self.sock.disable_monitor()
            except zmq.ZMQError:
                pass
        self._thread.join(timeout=2 * POLL_MS / 1000 + 1.0)
