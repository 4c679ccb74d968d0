"""Python client of the worker: open streams, send windows, iterate frames (blocking and asyncio).

``Client(endpoint)`` connects a DEALER, says ``hello`` and keeps the ``welcome`` (limits, presets,
checkpoint). Requests that have a reply (``hello``, ``open_stream``, ``set_*``, ``stats_request``) wait
for it by message id and raise ``ClientError`` (with the protocol ``code``) on an ``error`` reply;
frames and other messages that arrive meanwhile are kept in order for ``recv`` / ``frames``.
``send_window`` numbers a stream's windows itself (``first_frame``) unless told. ``AsyncClient`` is
the same over ``zmq.asyncio`` (``await AsyncClient.connect(endpoint)``). Both share ``ClientCore``:
message building, reply matching and the sorting of a stream's messages, so the two differ only in
how they wait on the socket. Every message is built and checked by ``protocol.messages`` and goes
through ``protocol.codec``; nothing here parses bytes.
"""

from __future__ import annotations

import itertools
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Iterator
from enum import Enum
from typing import Any

import numpy as np
import zmq
import zmq.asyncio

from morphostyle.errors import MorphoStyleError
from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import Sequencer, decode, encode
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.limits import LIMIT_CEILINGS

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"


class ClientError(MorphoStyleError):
    """The worker answered with an ``error``: ``code`` (an ErrorCode value), its message, the reply."""

    def __init__(self, error: m.Error) -> None:
        super().__init__(f"{error.code}: {error.message}", "see protocol/SPEC.md section 8 for the error codes")
        self.code = error.code
        self.error = error


def style_of(style: str | m.Style) -> m.Style:
    """A ``Style``: a preset name or a ``Style`` as it is."""
    return style if isinstance(style, m.Style) else m.Style(kind="preset", name=style)


def target_of(target: str | m.Target | np.ndarray | list[float]) -> m.Target:
    """A ``Target``: a preset name, a beta vector or a ``Target`` as it is."""
    if isinstance(target, m.Target):
        return target
    if isinstance(target, str):
        return m.Target(kind="preset", name=target)
    return m.Target(kind="beta", beta=tuple(float(v) for v in target))


class Sorted(Enum):
    """What a message is to the iteration of one stream's frames (``ClientCore.sort``)."""

    FRAMES = "frames"  # this stream's frames: yield it
    CLOSED = "closed"  # this stream's closed: the iteration ends
    KEPT = "kept"  # anything else: kept for recv


class ClientCore:
    """What the blocking and asyncio clients share: building messages, matching replies, sorting a
    stream's messages, and the messages kept for ``recv``. No socket is touched here."""

    def __init__(self, clock: Callable[[], float], name: str, timeout: float, id_prefix: str = "c") -> None:
        self.seq = Sequencer(clock)
        self.name = name
        self.timeout = timeout
        self.id_prefix = id_prefix
        self.ids = itertools.count()
        self.next_frame: dict[str, int] = {}
        self.inbox: deque[m.Message] = deque()
        self.welcome: m.Welcome | None = None

    # ------------------------------------------------------------------------------ building

    def msg_id(self) -> str:
        return f"{self.id_prefix}{next(self.ids)}"

    def hello_msg(self) -> m.Hello:
        return m.Hello(client=self.name, msg_id=self.msg_id())

    def open_msg(self, stream: str, *, source: m.Source | None = None, fps: float = 20.0,
                 target: Any = "neutral", style: Any = "proud", alpha: float = 0.5, caption: str | None = None,
                 mode: str = "chunk", hop: int | None = None, lookahead: int | None = None) -> m.OpenStream:
        self.next_frame[stream] = 0
        return m.OpenStream(stream=stream, source=source or m.Source(kind="canonical"), fps=fps,
                            target=target_of(target), style=style_of(style), alpha=alpha, caption=caption,
                            mode=mode, hop=hop, lookahead=lookahead, msg_id=self.msg_id())

    def window_msg(self, stream: str, first_frame: int | None, **arrays: np.ndarray | None) -> m.Window:
        """A window of the given arrays (float32); numbered after the stream's last one unless told."""
        first = self.next_frame.get(stream, 0) if first_frame is None else first_frame
        arrs = {k: (None if v is None else np.ascontiguousarray(v, np.float32)) for k, v in arrays.items()}
        win = m.Window(stream=stream, first_frame=first, **arrs)
        self.next_frame[stream] = first + win.num_frames
        return win

    def set_style_msg(self, stream: str, style: str | m.Style, caption: str | None = None,
                      crossfade: int | None = None) -> m.SetStyle:
        return m.SetStyle(stream=stream, style=style_of(style), caption=caption, crossfade=crossfade,
                          msg_id=self.msg_id())

    def set_body_msg(self, stream: str, target: Any, crossfade: int | None = None) -> m.SetBody:
        return m.SetBody(stream=stream, target=target_of(target), crossfade=crossfade, msg_id=self.msg_id())

    def set_alpha_msg(self, stream: str, alpha: float, crossfade: int | None = None) -> m.SetAlpha:
        return m.SetAlpha(stream=stream, alpha=alpha, crossfade=crossfade, msg_id=self.msg_id())

    def stats_msg(self, stream: str | None = None) -> m.StatsRequest:
        return m.StatsRequest(stream=stream, msg_id=self.msg_id())

    # ------------------------------------------------------------------------------ receiving

    @staticmethod
    def decode_reply(frames: list[Any]) -> m.Message:
        """A message the worker sent (any size up to the protocol ceilings)."""
        return decode(frames, LIMIT_CEILINGS, accept=m.SERVER_TYPES)

    @staticmethod
    def poll_ms(timeout: float | None) -> int | None:
        return None if timeout is None else max(int(timeout * 1000), 0)

    def recv_timeout(self, timeout: float | None) -> float:
        return self.timeout if timeout is None else timeout

    def match(self, sent: m.Message, reply: type[m.Message], got: m.Message) -> m.Message | None:
        """``got`` if it is the ``reply`` answering ``sent``; raises ``ClientError`` for an ``error``
        answering it; keeps anything else for ``recv`` and returns None."""
        if got.reply_to is not None and got.reply_to == sent.msg_id:
            if isinstance(got, m.Error):
                raise ClientError(got)
            if isinstance(got, reply):
                return got
        self.inbox.append(got)
        return None

    def no_reply(self, sent: m.Message, reply: type[m.Message]) -> TimeoutError:
        return TimeoutError(f"no {reply.TYPE} answering {sent.TYPE} within {self.timeout} s")

    def no_message(self, stream: str, timeout: float | None) -> TimeoutError:
        return TimeoutError(f"no message for stream {stream!r} within {self.recv_timeout(timeout)} s")

    def sort(self, stream: str, msg: m.Message, kept: deque[m.Message]) -> Sorted:
        """Where ``msg`` goes while iterating ``stream``'s frames; a fatal error of the stream raises
        ``ClientError``; kept messages go to ``kept`` (put back in the inbox when the iteration ends)."""
        if msg.stream == stream:
            if isinstance(msg, m.Frames):
                return Sorted.FRAMES
            if isinstance(msg, m.Closed):
                return Sorted.CLOSED
            if isinstance(msg, m.Error) and msg.fatal:
                raise ClientError(msg)
        kept.append(msg)
        return Sorted.KEPT

    def restore(self, kept: deque[m.Message]) -> None:
        """Put the messages an iteration set aside back at the front of the inbox, in order."""
        self.inbox.extendleft(reversed(kept))


class Client(ClientCore):
    """Blocking client (see the module docstring)."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, context: zmq.Context | None = None,
                 clock: Callable[[], float] = time.time, name: str = "morphostyle-client 0.1",
                 timeout: float = 30.0, hello: bool = True, linger_ms: int = 1000, id_prefix: str = "c") -> None:
        super().__init__(clock, name, timeout, id_prefix)
        self.linger_ms = linger_ms
        self.ctx = context or zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, linger_ms)
        self.sock.setsockopt(zmq.RCVHWM, 100000)
        self.sock.connect(endpoint)
        if hello:
            self.hello()

    # ------------------------------------------------------------------------------ wire

    def send(self, msg: m.Message) -> m.Message:
        """Stamp (seq, ts) and send any message; returns the stamped message."""
        msg = self.seq.stamp(msg)
        self.sock.send_multipart(encode(msg), copy=False)
        return msg

    def _recv_wire(self, timeout: float | None) -> m.Message | None:
        if not self.sock.poll(self.poll_ms(timeout)):
            return None
        return self.decode_reply(self.sock.recv_multipart(copy=False))

    def recv(self, timeout: float | None = None) -> m.Message | None:
        """The next message from the worker (kept ones first); None after ``timeout`` seconds."""
        if self.inbox:
            return self.inbox.popleft()
        return self._recv_wire(self.recv_timeout(timeout))

    def drain(self) -> int:
        """Keep every message already waiting on the socket (for ``recv`` / ``frames``) without waiting;
        returns how many there were. Keeps the socket's queue short while sending."""
        n = 0
        while (msg := self._recv_wire(0)) is not None:
            self.inbox.append(msg)
            n += 1
        return n

    def request(self, msg: m.Message, reply: type[m.Message]) -> m.Message:
        """Send ``msg`` and wait for the ``reply`` (or error) answering its msg_id."""
        sent = self.send(msg)
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            got = self._recv_wire(left) if left > 0 else None
            if got is None:
                raise self.no_reply(sent, reply)
            if (answer := self.match(sent, reply, got)) is not None:
                return answer

    # ------------------------------------------------------------------------------ API

    def hello(self) -> m.Welcome:
        self.welcome = self.request(self.hello_msg(), m.Welcome)
        return self.welcome

    def open_stream(self, stream: str, **kw: Any) -> m.StreamOpened:
        """Open ``stream``; keywords as ``OpenStream`` (``target`` / ``style`` may be preset names)."""
        return self.request(self.open_msg(stream, **kw), m.StreamOpened)

    def send_window(self, stream: str, *, first_frame: int | None = None, positions: np.ndarray | None = None,
                    rotations: np.ndarray | None = None, root: np.ndarray | None = None,
                    features: np.ndarray | None = None) -> m.Window:
        return self.send(self.window_msg(stream, first_frame, positions=positions, rotations=rotations,
                                         root=root, features=features))

    def set_style(self, stream: str, style: str | m.Style, caption: str | None = None,
                  crossfade: int | None = None) -> m.Ack:
        return self.request(self.set_style_msg(stream, style, caption, crossfade), m.Ack)

    def set_body(self, stream: str, target: Any, crossfade: int | None = None) -> m.Ack:
        return self.request(self.set_body_msg(stream, target, crossfade), m.Ack)

    def set_alpha(self, stream: str, alpha: float, crossfade: int | None = None) -> m.Ack:
        return self.request(self.set_alpha_msg(stream, alpha, crossfade), m.Ack)

    def stats(self, stream: str | None = None) -> m.StatsReply:
        return self.request(self.stats_msg(stream), m.StatsReply)

    def heartbeat(self) -> None:
        self.send(m.Heartbeat())

    def close_stream(self, stream: str, flush: bool = True) -> None:
        self.send(m.Close(stream=stream, flush=flush))

    def frames(self, stream: str, timeout: float | None = None) -> Iterator[m.Frames]:
        """This stream's ``frames`` until its ``closed`` (other messages are kept for ``recv``);
        raises ``ClientError`` on a fatal error of the stream."""
        kept: deque[m.Message] = deque()
        try:
            while True:
                msg = self.recv(timeout)
                if msg is None:
                    raise self.no_message(stream, timeout)
                what = self.sort(stream, msg, kept)
                if what is Sorted.FRAMES:
                    yield msg  # type: ignore[misc]
                elif what is Sorted.CLOSED:
                    return
        finally:
            self.restore(kept)

    def close(self) -> None:
        self.sock.close(linger=self.linger_ms)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncClient(ClientCore):
    """asyncio client over ``zmq.asyncio``; ``await AsyncClient.connect(endpoint)`` (see the module docstring)."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, context: zmq.asyncio.Context | None = None,
                 clock: Callable[[], float] = time.time, name: str = "morphostyle-async-client 0.1",
                 timeout: float = 30.0, linger_ms: int = 1000, id_prefix: str = "c") -> None:
        super().__init__(clock, name, timeout, id_prefix)
        self.linger_ms = linger_ms
        self.ctx = context or zmq.asyncio.Context.instance()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, linger_ms)
        self.sock.setsockopt(zmq.RCVHWM, 100000)
        self.sock.connect(endpoint)

    @classmethod
    async def connect(cls, endpoint: str = DEFAULT_ENDPOINT, **kw: Any) -> AsyncClient:
        """A connected client that said ``hello`` (its ``welcome`` is kept)."""
        client = cls(endpoint, **kw)
        try:
            await client.hello()
        except BaseException:
            client.close()
            raise
        return client

    # ------------------------------------------------------------------------------ wire

    async def send(self, msg: m.Message) -> m.Message:
        """Stamp (seq, ts) and send any message; returns the stamped message."""
        msg = self.seq.stamp(msg)
        await self.sock.send_multipart(encode(msg), copy=False)
        return msg

    async def _recv_wire(self, timeout: float | None) -> m.Message | None:
        if not await self.sock.poll(self.poll_ms(timeout)):
            return None
        return self.decode_reply(await self.sock.recv_multipart(copy=False))

    async def recv(self, timeout: float | None = None) -> m.Message | None:
        """The next message from the worker (kept ones first); None after ``timeout`` seconds."""
        if self.inbox:
            return self.inbox.popleft()
        return await self._recv_wire(self.recv_timeout(timeout))

    async def drain(self) -> int:
        """Keep every message already waiting on the socket without waiting; returns how many."""
        n = 0
        while (msg := await self._recv_wire(0)) is not None:
            self.inbox.append(msg)
            n += 1
        return n

    async def request(self, msg: m.Message, reply: type[m.Message]) -> m.Message:
        """Send ``msg`` and wait for the ``reply`` (or error) answering its msg_id."""
        sent = await self.send(msg)
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            got = await self._recv_wire(left) if left > 0 else None
            if got is None:
                raise self.no_reply(sent, reply)
            if (answer := self.match(sent, reply, got)) is not None:
                return answer

    # ------------------------------------------------------------------------------ API

    async def hello(self) -> m.Welcome:
        self.welcome = await self.request(self.hello_msg(), m.Welcome)
        return self.welcome

    async def open_stream(self, stream: str, **kw: Any) -> m.StreamOpened:
        """Open ``stream``; keywords as ``OpenStream`` (``target`` / ``style`` may be preset names)."""
        return await self.request(self.open_msg(stream, **kw), m.StreamOpened)

    async def send_window(self, stream: str, *, first_frame: int | None = None, positions: np.ndarray | None = None,
                          rotations: np.ndarray | None = None, root: np.ndarray | None = None,
                          features: np.ndarray | None = None) -> m.Window:
        return await self.send(self.window_msg(stream, first_frame, positions=positions, rotations=rotations,
                                               root=root, features=features))

    async def set_style(self, stream: str, style: str | m.Style, caption: str | None = None,
                        crossfade: int | None = None) -> m.Ack:
        return await self.request(self.set_style_msg(stream, style, caption, crossfade), m.Ack)

    async def set_body(self, stream: str, target: Any, crossfade: int | None = None) -> m.Ack:
        return await self.request(self.set_body_msg(stream, target, crossfade), m.Ack)

    async def set_alpha(self, stream: str, alpha: float, crossfade: int | None = None) -> m.Ack:
        return await self.request(self.set_alpha_msg(stream, alpha, crossfade), m.Ack)

    async def stats(self, stream: str | None = None) -> m.StatsReply:
        return await self.request(self.stats_msg(stream), m.StatsReply)

    async def heartbeat(self) -> None:
        await self.send(m.Heartbeat())

    async def close_stream(self, stream: str, flush: bool = True) -> None:
        await self.send(m.Close(stream=stream, flush=flush))

    async def frames(self, stream: str, timeout: float | None = None) -> AsyncIterator[m.Frames]:
        """This stream's ``frames`` until its ``closed`` (other messages are kept for ``recv``);
        raises ``ClientError`` on a fatal error of the stream."""
        kept: deque[m.Message] = deque()
        try:
            while True:
                msg = await self.recv(timeout)
                if msg is None:
                    raise self.no_message(stream, timeout)
                what = self.sort(stream, msg, kept)
                if what is Sorted.FRAMES:
                    yield msg  # type: ignore[misc]
                elif what is Sorted.CLOSED:
                    return
        finally:
            self.restore(kept)

    def close(self) -> None:
        self.sock.close(linger=self.linger_ms)

    async def __aenter__(self) -> AsyncClient:
        if self.welcome is None:
            await self.hello()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()


def collect(frames: list[m.Frames]) -> dict[str, np.ndarray]:
    """Concatenate a stream's frames messages: frame_index, source_frame, positions, rotations, root, heading."""
    keys = ("frame_index", "source_frame", "positions", "rotations", "root", "heading")
    if not frames:
        return {k: np.zeros((0,)) for k in keys}
    return {k: np.concatenate([getattr(f, k) for f in frames]) for k in keys}


__all__ = ["Client", "AsyncClient", "ClientCore", "ClientError", "Sorted", "collect", "style_of", "target_of",
           "ErrorCode", "ProtocolError", "DEFAULT_ENDPOINT"]
