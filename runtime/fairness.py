"""Fair sharing of the worker between connections: budgets, round-robin model windows, retry-after.

A worker on a network serves peers that do not cooperate, so no shared resource may be taken by one
connection alone. ``Budgets`` holds the per-connection and worker-wide bounds (stream slots,
pending model windows, buffered input bytes); ``FairQueue`` keeps the model windows waiting to run
in one queue per connection and hands them out round-robin, so a connection with sixteen busy
streams gets the same share of a batch as one with a single stream. ``Overloaded`` is the
``overloaded`` refusal with the ``retry_after_ms`` a client should wait before sending again (an
estimate from the recent batch time); a refused window is not consumed: the stream expects the
same ``first_frame`` again. ``stream_slot_error`` says whether a connection may open one more
stream: the last ``reserve`` slots of the worker go only to connections holding fewer than
``reserved_share`` streams, so a few greedy connections cannot lock every newcomer out.
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from morphostyle.protocol.errors import ErrorCode, ProtocolError

E = ErrorCode


class Overloaded(ProtocolError):
    """``overloaded``, with the milliseconds a client should wait before retrying (``retry_after_ms``)."""

    def __init__(self, message: str, retry_after_ms: int) -> None:
        super().__init__(E.OVERLOADED, message, hint=f"retry after {retry_after_ms} ms")
        self.retry_after_ms = int(retry_after_ms)


@dataclass(frozen=True)
class Budgets:
    """Bounds on what one connection, and all together, may make the worker hold."""

    pending_windows: int = 256  # model windows waiting across all connections
    pending_windows_per_conn: int = 64  # model windows waiting for one connection
    queue_bytes_per_conn: int = 64 * 1024 * 1024  # input array bytes one connection's streams may buffer
    reserve_streams: int = 8  # the last stream slots of the worker ...
    reserved_share: int = 2  # ... go only to connections holding fewer streams than this


class FairQueue:
    """Model windows waiting to run, one FIFO per connection key, served round-robin.

    ``extend(key, jobs)`` appends; ``popleft()`` takes the next job of the next connection in turn;
    ``peek()`` shows it without taking it. A connection whose queue runs empty keeps its place in the
    rotation (an empty placeholder at the end, dropped when it reaches the front), so a window it sends
    within one round waits for that round: refilling after every turn cannot jump the queue. A connection
    that was not in the rotation at all (nothing waiting for a whole round) takes the next turn, so a light
    connection's window is not queued behind a round of the busy ones. Iteration visits every waiting job
    (in no fair order)."""

    def __init__(self) -> None:
        self.queues: OrderedDict[Any, deque[Any]] = OrderedDict()
        self.size = 0

    def extend(self, key: Any, jobs: list[Any]) -> None:
        if not jobs:
            return
        q = self.queues.get(key)
        if q is None:  # not in the rotation: the others have all been served since its last turn
            q = self.queues[key] = deque()
            self.queues.move_to_end(key, last=False)
        q.extend(jobs)
        self.size += len(jobs)

    def count(self, key: Any) -> int:
        q = self.queues.get(key)
        return 0 if q is None else len(q)

    def _front(self) -> tuple[Any, deque[Any]]:
        while True:
            key, q = next(iter(self.queues.items()))
            if q:
                return key, q
            del self.queues[key]  # a placeholder whose round is over

    def peek(self) -> Any:
        return self._front()[1][0]

    def popleft(self) -> Any:
        key, q = self._front()
        job = q.popleft()
        self.size -= 1
        self.queues.move_to_end(key)  # the next connection's turn (an empty queue stays as a placeholder)
        return job

    def __len__(self) -> int:
        return self.size

    def __bool__(self) -> bool:
        return self.size > 0

    def __iter__(self) -> Iterator[Any]:
        for q in self.queues.values():
            yield from q


class RunCost:
    """The seconds a batch of model runs of one stream mode costs the event loop (its forward pass plus its
    features and finishing), as ``fixed_s + per_run_s * runs``.

    A batch cannot be interrupted, so its length is what a window of another connection arriving meanwhile
    waits: the worker keeps one per stream mode and fills a batch while the estimate fits its time budget
    (at least one run). Both terms are an exponentially weighted least-squares fit of the batches seen
    (``weight`` per new batch). A forward pass costs much the same for 2 windows as for 1, so a cost per run
    alone, learnt from small batches, would be too high and keep the batches small (a loop that falls behind
    at short hops). While the recent batches were all of one size the fixed part learnt before is kept (0 at
    first) and the rest is per run; when bigger batches cost less in all (a negative slope) it is 0. The
    worker lets a budget-bound batch take one run more now and then, so that the sizes spread."""

    def __init__(self, initial_s: float = 0.01, weight: float = 0.2) -> None:
        self.per_run_s = initial_s
        self.fixed_s = 0.0
        self.weight = weight
        self._m = [0.0] * 5  # weighted means of 1, runs, seconds, runs^2, runs * seconds

    def add(self, seconds: float, runs: int) -> None:
        if not (runs > 0 and math.isfinite(seconds) and seconds >= 0):
            return
        w = self.weight
        self._m = [(1 - w) * m + w * v for m, v in zip(self._m, (1.0, runs, seconds, runs * runs, runs * seconds),
                                                        strict=True)]
        n, x, y, xx, xy = self._m
        mx, my = x / n, y / n
        var = xx / n - mx * mx
        slope = (xy / n - mx * my) / var if var > 0.05 else -1.0
        if slope > 0 and my - slope * mx >= 0:  # a sensible affine fit
            self.fixed_s, self.per_run_s = my - slope * mx, slope
        elif var > 0.05:  # batch sizes spread, but bigger ones cost less: seconds per run (through the origin)
            self.fixed_s, self.per_run_s = 0.0, xy / xx
        else:  # one batch size lately: keep the fixed part learnt before, the rest per run
            rest = (my - self.fixed_s) / mx
            if rest <= 0:  # the fixed part alone is more than what is measured now: drop it
                self.fixed_s, rest = 0.0, my / mx
            self.per_run_s = rest

    def estimate(self, runs: int) -> float:
        """Seconds of a batch of ``runs`` runs (0 for none)."""
        return self.fixed_s + self.per_run_s * runs if runs > 0 else 0.0


class BatchTimer:
    """A running mean of seconds per batch (the worker feeds it the loop's wall seconds per window, with
    ``max_batch`` 1), for ``retry_after_ms``."""

    def __init__(self, initial_s: float = 0.05, weight: float = 0.2) -> None:
        self.mean_s = initial_s
        self.weight = weight

    def add(self, seconds: float) -> None:
        if math.isfinite(seconds) and seconds >= 0:
            self.mean_s += self.weight * (seconds - self.mean_s)

    def retry_after_ms(self, windows_ahead: int, max_batch: int) -> int:
        """Milliseconds until ``windows_ahead`` waiting windows have run, at least 5, at most 10 s."""
        batches = max(1, math.ceil(windows_ahead / max(max_batch, 1)))
        return int(min(max(batches * self.mean_s * 1000.0, 5.0), 10_000.0))


def check_window_budget(budgets: Budgets, queue: FairQueue, key: Any, queued_bytes: int, incoming_bytes: int,
                        timer: BatchTimer, max_batch: int) -> None:
    """Raise ``Overloaded`` when one more window of this connection would exceed a budget."""
    mine = queue.count(key)
    if mine >= budgets.pending_windows_per_conn:
        raise Overloaded(f"{mine} model windows of this connection are waiting (per-connection budget "
                         f"{budgets.pending_windows_per_conn}); retry later",
                         timer.retry_after_ms(mine, max_batch))
    if len(queue) >= budgets.pending_windows:
        raise Overloaded(f"{len(queue)} model windows are waiting on the worker (budget {budgets.pending_windows});"
                         " retry later", timer.retry_after_ms(len(queue), max_batch))
    if queued_bytes + incoming_bytes > budgets.queue_bytes_per_conn:
        raise Overloaded(f"this connection's streams buffer {queued_bytes} input bytes (budget "
                         f"{budgets.queue_bytes_per_conn}); retry later", timer.retry_after_ms(mine, max_batch))


def stream_slot_error(budgets: Budgets, held: int, open_total: int, max_open: int, max_per_conn: int) -> str | None:
    """Why a connection holding ``held`` streams may not open another (None: it may)."""
    if held >= max_per_conn:
        return f"max_streams_per_client = {max_per_conn}"
    if open_total >= max_open:
        return f"max_open_streams = {max_open}"
    free = max_open - open_total
    if free <= budgets.reserve_streams and held >= budgets.reserved_share:
        return (f"the last {budgets.reserve_streams} of max_open_streams = {max_open} are kept for connections "
                f"holding fewer than {budgets.reserved_share} streams")
    return None


def evictable(conns: dict[bytes, Any], has_streams: Callable[[Any], bool]) -> bytes | None:
    """The routing id of the least recently seen connection without streams, or None."""
    best, best_t = None, math.inf
    for ident, conn in conns.items():
        if not has_streams(conn) and conn.last_seen < best_t:
            best, best_t = ident, conn.last_seen
    return best
