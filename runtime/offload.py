"""Slow requests off the event loop: text encoding, reference styles and body fitting in a thread pool.

Encoding a caption or a body text (the first one loads a text model), encoding a long reference
motion or fitting a body can take seconds; done in the event loop it would stall the frames of
every other stream. ``Offload`` runs that work (``slow`` says which messages need it) in a small
thread pool and hands the result back to the event loop, which then serves the message as usual,
using the precomputed result (``take``). Until then the later messages of the same connection and
stream are held, in order (``hold``), so that what a stream computes still depends only on the
order of its messages; other streams and connections go on meanwhile. The backlog of one stream
is bounded (``max_held``; more: ``overloaded``).
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from morphostyle.protocol import messages as m
from morphostyle.runtime.fairness import Overloaded

SWITCH_INTERVAL_S = 0.0005  # GIL switch interval while slow work runs beside the event loop


def slow(msg: m.Message) -> bool:
    """Whether serving ``msg`` may take long: a caption, a reference style, a body that is not a preset."""
    if isinstance(msg, (m.OpenStream, m.SetStyle)):
        if msg.caption is not None or msg.style.kind == "reference":
            return True
    if isinstance(msg, (m.OpenStream, m.SetBody)):
        return msg.target.kind != "preset"
    return False


class Offload:
    """The pool, the work in flight by (connection, stream) key, and the messages held behind it."""

    def __init__(self, threads: int = 1, max_held: int = 4096) -> None:
        self.pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="morphostyle-offload")
        self.max_held = max_held
        self.inflight: dict[Any, tuple[Future, Any]] = {}
        self.held: dict[Any, deque[Any]] = {}
        self.results: dict[int, dict[str, Any]] = {}  # id(message) -> {"style": ..., "body": ...}
        self.saved_interval = sys.getswitchinterval()

    def busy(self, key: Any) -> bool:
        return key in self.inflight

    def hold(self, key: Any, item: Any) -> None:
        """Keep ``item`` until the work of ``key`` is done (raises ``Overloaded`` past ``max_held``)."""
        q = self.held.setdefault(key, deque())
        if len(q) >= self.max_held:
            raise Overloaded(f"{len(q)} messages of this stream wait behind a slow request; retry later", 500)
        q.append(item)

    def submit(self, key: Any, msg: m.Message, item: Any, work: Callable[[], dict[str, Any]]) -> None:
        """Run ``work`` in the pool for ``msg``; ``item`` is served once it is done."""
        if not self.inflight:  # the event loop takes the GIL back within 0.5 ms while work runs
            self.saved_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self.saved_interval, SWITCH_INTERVAL_S))
        self.inflight[key] = (self.pool.submit(work), item)
        self.results.pop(id(msg), None)

    def done(self) -> list[tuple[Any, list[Any]]]:
        """(item, the items held behind it) of every finished work, its result kept for ``take``."""
        out = []
        for key, (future, item) in list(self.inflight.items()):
            if not future.done():
                continue
            del self.inflight[key]
            msg = item[1]
            exc = future.exception()
            self.results[id(msg)] = {"error": exc} if exc is not None else future.result()
            out.append((item, list(self.held.pop(key, ()))))
        if out and not self.inflight:
            sys.setswitchinterval(self.saved_interval)
        return out

    def take(self, msg: m.Message, what: str) -> Any:
        """The precomputed ``what`` ("style" or "body") of ``msg``, or None; an error of the work is raised."""
        res = self.results.get(id(msg))
        if res is None:
            return None
        if "error" in res:
            self.results.pop(id(msg), None)
            raise res["error"]
        value = res.pop(what, None)
        if not res:
            self.results.pop(id(msg), None)
        return value

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
