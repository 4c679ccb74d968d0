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

Size: the blocking and the asyncio client over one ``ClientCore`` (about 550 lines): splitting them
would put the shared request/reply rules in a third module every reader has to open too.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Generator, Iterator
from enum import Enum
from typing import Any

import numpy as np
import zmq
import zmq.asyncio

from morphostyle.canonical import FPS
from morphostyle.errors import MorphoStyleError
from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import Sequencer, decode, encode
from morphostyle.protocol.curve import ClientKeys
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.protocol.monitor import EventDrain
from morphostyle.protocol.resume import ResumeBook

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"
MAX_TRACKED_WINDOWS = 4096  # windows whose refusal the client can still notice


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


STALE_CODES = frozenset({"unknown_stream", "out_of_order", "hello_required", "hello_repeated"})
RESUME_EVENTS = zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_SUCCEEDED
RESUME_RETRY_S = 1.0  # a full resume that did not finish (no welcome, interrupted) is tried again after this
Step = tuple[m.Message, "type[m.Message] | None"]  # a resume step: a message and the reply it waits for (None: none)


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
        self.windows: dict[str, tuple[str, int, int]] = {}  # window msg_id -> (stream, first_frame, epoch)
        self.epoch: dict[str, int] = {}  # per stream: bumped when a refused window rolls the numbering back
        self.inbox: deque[m.Message] = deque()
        self.welcome: m.Welcome | None = None
        self.book = ResumeBook()  # what resuming the streams after a worker restart needs (protocol/resume.py)
        # errors answering messages sent before a resume (a lower seq) are dropped: per stream (a broker's
        # stream_lost resumes only some streams), and under None for the connection (a worker restart)
        self.stale_below: dict[str | None, int] = {}
        self.resume_lost = False  # re-open streams a broker reports lost (``stream_lost``) by itself
        self.lost: dict[str, m.Error] = {}  # such streams waiting to be re-opened, with their stream_lost
        self.lost_retry_at = 0.0  # monotonic time before which no re-open is tried (no worker was free)
        self.mon: EventDrain | None = None  # the connection's transport events (None: no resume)
        self.down = False  # the connection dropped; windows are kept, not sent, until the resume
        self.resuming = False
        self.resumes = 0  # how many times the streams were resumed
        self.resume_calls = 0  # resumes started (requests check it: a nested one may keep their reply)
        self.resume_retry_at = 0.0  # a full resume that did not finish is tried again from then (0: none due)
        self.last_sent = time.monotonic()

    def note(self, msg: m.Message) -> m.Message | None:
        """A received message as the user sees it: None for the worker's unsolicited heartbeats, for
        errors answering what a restarted worker got before the resume and for a ``stream_lost`` this
        client resumes itself; frames renumbered (resume)."""
        if (isinstance(msg, m.Error) and msg.offending_seq is not None and msg.code in STALE_CODES
                and msg.offending_seq < max(self.stale_below.get(None, -1), self.stale_below.get(msg.stream, -1))):
            return None
        if (isinstance(msg, m.Error) and msg.code == ErrorCode.HELLO_REQUIRED and self.mon is not None
                and self.welcome is not None and not self.resuming):
            # the worker does not know this connection: it restarted, and its handshake event may come later
            # than these answers to what was queued for it. Resume now (the windows are re-sent from the book);
            # rolling the numbering back to the refused window would break it.
            self.down, self.resume_retry_at = True, time.monotonic()
            return None
        self.note_refused(msg)
        if isinstance(msg, m.Closed):  # the stream is over: its bar goes (a reused id starts clean)
            self.stale_below.pop(msg.stream, None)
        if isinstance(msg, m.Heartbeat) and msg.reply_to is None:
            return None
        if (self.resume_lost and isinstance(msg, m.Error) and msg.code == ErrorCode.STREAM_LOST
                and msg.stream in self.book.streams):
            self.lost[msg.stream] = msg
            return None
        return self.book.remap(msg)

    # ------------------------------------------------------------------------------ connection and resume

    def setup_socket(self, sock: zmq.Socket, *, linger_ms: int, resume: bool, keys: ClientKeys | None) -> None:
        """The DEALER's options (both clients): fast reconnects, a send timeout, CURVE keys, and with
        ``resume`` the transport-event watch that resuming needs."""
        sock.setsockopt(zmq.LINGER, linger_ms)
        sock.setsockopt(zmq.RCVHWM, 100000)
        sock.setsockopt(zmq.SNDTIMEO, max(int(self.timeout * 1000), 1))
        sock.setsockopt(zmq.RECONNECT_IVL, 50)
        sock.setsockopt(zmq.RECONNECT_IVL_MAX, 500)
        if keys is not None:
            keys.apply(sock)
        self.mon = EventDrain(sock, RESUME_EVENTS, name="client-monitor") if resume else None
        self.resume_lost = resume

    def outgoing(self, msg: m.Message) -> tuple[m.Message, bool, bool]:
        """``msg`` as it goes on the wire, stamped (seq, ts) -> (message, kept, hold): ``kept`` when it is a
        window or close of a resumable stream (a resume sends it again if need be), ``hold`` when it must
        not be sent now (the connection is down, or a broker lost its stream: the resume sends it)."""
        wire = self.book.sent(msg) if not self.resuming else msg
        stamped = self.seq.stamp(wire)
        kept = wire.stream in self.book.streams and isinstance(wire, (m.Window, m.Close))
        return stamped, kept, kept and (self.down or wire.stream in self.lost)

    def unreachable(self, msg: m.Message, kept: bool) -> m.Message:
        """The socket took no ``msg`` within the timeout: a kept message waits for the resume, anything
        else raises ``TimeoutError``."""
        if kept:
            self.down = True
            return msg
        raise TimeoutError(f"the worker took no {msg.TYPE} within {self.timeout} s (not reachable)")

    def opened(self, stream: str, kw: dict[str, Any]) -> None:
        if self.mon is not None:
            self.book.opened(stream, kw)

    def resume_due(self) -> tuple[bool, list[str] | None]:
        """Read the connection's transport events -> (resume now, which streams): every stream (None)
        after a new handshake that follows a disconnect, else the streams a broker lost once a retry is
        due."""
        if self.mon is None or self.resuming:
            return False, None
        up = False
        for event in self.mon.take():
            if event == zmq.EVENT_DISCONNECTED:
                self.down, up = True, False
            elif event == zmq.EVENT_HANDSHAKE_SUCCEEDED and self.down:
                up = True
        if up:
            return True, None
        if self.down and self.resume_retry_at and time.monotonic() >= self.resume_retry_at:
            return True, None
        if self.lost and not self.down and time.monotonic() >= self.lost_retry_at:
            return True, list(self.lost)
        return False, None

    def resume_steps(self, streams: list[str] | None) -> Generator[Step, Any, None]:
        """Bring open streams back (``ResumeBook.plan``): every stream after saying hello to a restarted
        worker, or (``streams``) the ones a broker reported lost, on the same connection. The steps are
        written once for both clients: each yields ``(message, reply type)`` (None: send only) and gets
        back the reply, or the exception, from the client that runs it (``Client.run_steps``)."""
        self.resuming, self.down = True, False
        self.resume_calls += 1
        self.resume_retry_at = 0.0
        done = False
        try:
            if streams is None:  # the connection's bar is above every stream's: those entries go
                self.stale_below = {None: self.seq.next_seq}
            else:
                self.stale_below.update(dict.fromkeys(streams, self.seq.next_seq))
            if streams is None:
                self.lost.clear()
                self.welcome = yield self.hello_msg(), m.Welcome
                for sid in list(self.book.streams):
                    yield from self._reopen_steps(sid)
            else:
                for sid in streams:
                    yield from self._reopen_lost_steps(sid)
            self.resumes += 1
            done = True
        finally:
            self.resuming = False
            if not done and streams is None:  # unanswered, refused or cancelled: windows wait, tried again later
                self.down = True
                self.resume_retry_at = time.monotonic() + RESUME_RETRY_S

    @staticmethod
    def advance(steps: Generator[Step, Any, None], result: Any = None, error: BaseException | None = None
                ) -> Step | None:
        """The next step of ``steps`` given the last one's reply (or exception); None when they are done."""
        try:
            return steps.throw(error) if error is not None else steps.send(result)
        except StopIteration:
            return None

    def _reopen_steps(self, sid: str) -> Generator[Step, Any, None]:
        """Open ``sid`` again with its first parameters and send its unanswered windows (and close)."""
        open_kw, windows, close = self.book.plan(sid)
        next_frame = self.next_frame.get(sid, 0)  # the user's numbering goes on
        opening = self.open_msg(sid, **open_kw)  # (open_msg restarts the numbering: put the user's back at once,
        self.next_frame[sid] = next_frame        # before another task can number a window while this one waits)
        yield opening, m.StreamOpened
        for w in windows:
            yield w, None
        if close is not None:
            yield close, None

    def _reopen_lost_steps(self, sid: str) -> Generator[Step, Any, None]:
        """``_reopen_steps`` for a stream a broker reported lost. No worker free (``overloaded``): tried
        again after ``retry_after_ms``. Refused otherwise or unanswered: the stream ends for the user with
        the broker's ``stream_lost`` (it is dropped from the book)."""
        err = self.lost.pop(sid)  # out of ``lost`` while re-opening: send() keeps a lost stream's windows
        if sid not in self.book.streams:  # closed meanwhile: nothing to bring back
            return
        try:
            yield from self._reopen_steps(sid)
        except ClientError as exc:
            if exc.error.code == ErrorCode.OVERLOADED:
                self.lost[sid] = err
                self.lost_retry_at = time.monotonic() + (exc.error.retry_after_ms or 1000) / 1000.0
                return
            self._give_up(sid, err)
        except TimeoutError:
            self._give_up(sid, err)
        except BaseException:  # interrupted (e.g. a cancelled task): the stream stays lost, tried again later
            self.lost[sid] = err
            raise

    def _give_up(self, sid: str, err: m.Error) -> None:
        self.book.streams.pop(sid, None)
        self.stale_below.pop(sid, None)
        self.inbox.append(err)

    def heartbeat_due(self) -> bool:
        """Nothing was sent for half the worker's heartbeat interval (and the connection is up)."""
        return (self.welcome is not None and not self.down and not self.resuming
                and time.monotonic() - self.last_sent > self.welcome.heartbeat_s / 2)

    def after_resume(self, sent: m.Message, got: m.Message | None, resumes: int) -> tuple[m.Message | None, int]:
        """A request's next message, once a resume ran while it waited (``resume_calls`` moved past
        ``resumes``): the resume's requests kept what was not theirs, the reply to ``sent`` among it; ``got``
        then waits in the inbox. -> (message, resumes seen)."""
        if self.resume_calls != resumes:
            kept = self.kept_reply(sent)
            if kept is not None:
                if got is not None:
                    self.inbox.append(got)
                got = kept
        return got, self.resume_calls

    def kept_reply(self, sent: m.Message) -> m.Message | None:
        """The message answering ``sent`` that a nested request (a resume) set aside in the inbox, if any."""
        for i, msg in enumerate(self.inbox):
            if msg.reply_to is not None and msg.reply_to == sent.msg_id:
                del self.inbox[i]
                return msg
        return None

    def wait_slice(self, left: float | None) -> float | None:
        """How long one socket poll may wait: slices while transport events are watched."""
        wait = 0.1 if self.mon is not None else left
        if left is not None and wait is not None:
            wait = min(wait, left)
        return wait

    # ------------------------------------------------------------------------------ building

    def msg_id(self) -> str:
        return f"{self.id_prefix}{next(self.ids)}"

    def hello_msg(self) -> m.Hello:
        return m.Hello(client=self.name, msg_id=self.msg_id())

    def open_msg(self, stream: str, *, source: m.Source | None = None, fps: float = FPS,
                 target: Any = "neutral", style: Any = "proud", alpha: float | None = None, caption: str | None = None,
                 mode: str = "chunk", hop: int | None = None, lookahead: int | None = None) -> m.OpenStream:
        self.next_frame[stream] = 0
        if alpha is None:  # the worker's model default (welcome.alpha_default, 1.2), else the protocol's 0.5
            alpha = self.welcome.alpha_default if self.welcome is not None and self.welcome.alpha_default is not None \
                else 0.5
        return m.OpenStream(stream=stream, source=source or m.Source(kind="canonical"), fps=fps,
                            target=target_of(target), style=style_of(style), alpha=alpha, caption=caption,
                            mode=mode, hop=hop, lookahead=lookahead, msg_id=self.msg_id())

    def window_msg(self, stream: str, first_frame: int | None, **arrays: np.ndarray | None) -> m.Window:
        """A window of the given arrays (float32); numbered after the stream's last one unless told."""
        first = self.next_frame.get(stream, 0) if first_frame is None else first_frame
        arrs = {k: (None if v is None else np.ascontiguousarray(v, np.float32)) for k, v in arrays.items()}
        win = m.Window(stream=stream, first_frame=first, msg_id=self.msg_id(), **arrs)
        self.next_frame[stream] = first + win.num_frames
        self.windows[win.msg_id] = (stream, first, self.epoch.get(stream, 0))  # type: ignore[index]
        while len(self.windows) > MAX_TRACKED_WINDOWS:
            del self.windows[next(iter(self.windows))]
        return win

    def note_refused(self, msg: m.Message) -> m.Message:
        """An ``error`` refusing one of our windows means the worker did not consume it: the stream's
        numbering goes back to that window's ``first_frame``, once (the later windows it then refuses
        as ``out_of_order`` belong to the old numbering and change nothing)."""
        if isinstance(msg, m.Error) and msg.reply_to is not None and msg.reply_to in self.windows:
            stream, first, epoch = self.windows.pop(msg.reply_to)
            if epoch == self.epoch.get(stream, 0) and not msg.fatal:
                self.next_frame[stream] = min(self.next_frame.get(stream, first), first)
                self.epoch[stream] = epoch + 1
        return msg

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
    """Blocking client (see the module docstring). With ``resume`` (the default) it watches its
    connection and, when the worker comes back after a restart, says hello again and resumes every
    open stream (``protocol/resume.py``); ``keys`` makes it a CURVE client (``protocol/curve.py``)."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, context: zmq.Context | None = None,
                 clock: Callable[[], float] = time.time, name: str = "morphostyle-client 0.1",
                 timeout: float = 30.0, hello: bool = True, linger_ms: int = 1000, id_prefix: str = "c",
                 resume: bool = True, keys: ClientKeys | None = None) -> None:
        super().__init__(clock, name, timeout, id_prefix)
        self.linger_ms = linger_ms
        self.ctx = context or zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.setup_socket(self.sock, linger_ms=linger_ms, resume=resume, keys=keys)
        self.sock.connect(endpoint)
        if hello:
            self.hello()

    # ------------------------------------------------------------------------------ wire

    def send(self, msg: m.Message) -> m.Message:
        """Stamp (seq, ts) and send any message; returns the stamped message. While the connection is
        down a window or close of a resumable stream is only kept (it is sent by the resume)."""
        self._watch()
        msg, kept, hold = self.outgoing(msg)
        if hold:
            return msg
        try:
            self.sock.send_multipart(encode(msg), copy=False)
        except zmq.Again:
            return self.unreachable(msg, kept)
        self.last_sent = time.monotonic()
        return msg

    def _watch(self) -> None:
        """Handle the connection's transport events: down after a disconnect, resume after a new handshake."""
        due, streams = self.resume_due()
        if due:
            self.run_steps(self.resume_steps(streams))

    def run_steps(self, steps: Generator[Step, Any, None]) -> None:
        """Run ``ClientCore`` steps: send each message (waiting for its reply when it has one) and hand the
        reply, or the exception, back to them (``ClientCore.advance``)."""
        step = self.advance(steps)
        while step is not None:
            msg, reply = step
            try:
                got = self.send(msg) if reply is None else self.request(msg, reply)
            except BaseException as exc:  # the steps decide (a refused re-open); unhandled, it propagates
                step = self.advance(steps, error=exc)
            else:
                step = self.advance(steps, got)

    def _recv_wire(self, timeout: float | None) -> m.Message | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._watch()
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            if self.sock.poll(self.poll_ms(self.wait_slice(left))):
                msg = self.note(self.decode_reply(self.sock.recv_multipart(copy=False)))
                if msg is not None:
                    return msg
                continue
            if self.heartbeat_due():
                self.send(m.Heartbeat())
            if left is not None and left <= 0:
                return None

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
        resumes = self.resume_calls
        while True:
            left = deadline - time.monotonic()
            got = self._recv_wire(left) if left > 0 else None
            got, resumes = self.after_resume(sent, got, resumes)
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
        opened = self.request(self.open_msg(stream, **kw), m.StreamOpened)
        self.opened(stream, kw)
        return opened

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
        if self.mon is not None:
            self.mon.close()
            self.mon = None
        self.sock.close(linger=self.linger_ms)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncClient(ClientCore):
    """asyncio client over ``zmq.asyncio``; ``await AsyncClient.connect(endpoint)`` (see the module
    docstring). Resumes its streams after a worker restart as ``Client`` does (the same ``ClientCore``
    steps), and takes CURVE ``keys`` as it does. One task at a time drives a client."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, context: zmq.asyncio.Context | None = None,
                 clock: Callable[[], float] = time.time, name: str = "morphostyle-async-client 0.1",
                 timeout: float = 30.0, linger_ms: int = 1000, id_prefix: str = "c", resume: bool = True,
                 keys: ClientKeys | None = None) -> None:
        super().__init__(clock, name, timeout, id_prefix)
        self.linger_ms = linger_ms
        self.ctx = context or zmq.asyncio.Context.instance()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.setup_socket(self.sock, linger_ms=linger_ms, resume=resume, keys=keys)
        self.sock.connect(endpoint)
        self._resume_task: asyncio.Task | None = None  # the task running a resume; other tasks wait for it
        self._resume_idle = asyncio.Event()
        self._resume_idle.set()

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

    async def _await_resume(self) -> bool:
        """Wait while another task runs a resume (its replies and its sends come first); True if it waited."""
        waited = False
        while self.resuming and self._resume_task is not asyncio.current_task():
            waited = True
            await self._resume_idle.wait()
        return waited

    async def send(self, msg: m.Message) -> m.Message:
        """Stamp (seq, ts) and send any message; returns the stamped message (kept while the connection
        is down, as ``Client.send``). While another task resumes the streams it waits for the resume."""
        await self._await_resume()
        await self._watch()
        msg, kept, hold = self.outgoing(msg)
        if hold:
            return msg
        try:
            await self.sock.send_multipart(encode(msg), copy=False)
        except zmq.Again:
            return self.unreachable(msg, kept)
        self.last_sent = time.monotonic()
        return msg

    async def _watch(self) -> None:
        due, streams = self.resume_due()
        if due:
            await self.run_steps(self.resume_steps(streams))

    async def run_steps(self, steps: Generator[Step, Any, None]) -> None:
        """``Client.run_steps``, awaiting each send and request; other tasks wait until it is done."""
        self._resume_task = asyncio.current_task()
        self._resume_idle.clear()
        try:
            step = self.advance(steps)
            while step is not None:
                msg, reply = step
                try:
                    got = await (self.send(msg) if reply is None else self.request(msg, reply))
                except BaseException as exc:  # the steps decide (a refused re-open); unhandled, it propagates
                    step = self.advance(steps, error=exc)
                else:
                    step = self.advance(steps, got)
        finally:
            steps.close()
            self._resume_task = None
            self._resume_idle.set()

    async def _recv_wire(self, timeout: float | None, kept_first: bool = False,
                         want: m.Message | None = None) -> m.Message | None:
        """The next message off the socket (``kept_first``: or the inbox's first, after waiting for another
        task's resume; ``want``: or the reply to that message, if another task set it aside)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if await self._await_resume() and kept_first and self.inbox:  # what the resume set aside comes first
                return self.inbox.popleft()
            if want is not None and (kept := self.kept_reply(want)) is not None:
                return kept
            await self._watch()
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            if await self.sock.poll(self.poll_ms(self.wait_slice(left))):
                try:  # without waiting: another task's poll may have seen the same message and taken it
                    frames = await self.sock.recv_multipart(flags=zmq.NOBLOCK, copy=False)
                except zmq.Again:
                    continue
                msg = self.note(self.decode_reply(frames))
                if msg is not None and self.resuming and self._resume_task is not asyncio.current_task():
                    self.inbox.append(msg)  # read while another task resumes: it may be that resume's reply
                    continue
                if msg is not None:
                    return msg
                continue
            if self.heartbeat_due():
                await self.send(m.Heartbeat())
            if left is not None and left <= 0:
                return None

    async def recv(self, timeout: float | None = None) -> m.Message | None:
        """The next message from the worker (kept ones first); None after ``timeout`` seconds."""
        if self.inbox:
            return self.inbox.popleft()
        return await self._recv_wire(self.recv_timeout(timeout), kept_first=True)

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
        resumes = self.resume_calls
        while True:
            left = deadline - time.monotonic()
            got = await self._recv_wire(left, want=sent) if left > 0 else None
            got, resumes = self.after_resume(sent, got, resumes)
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
        opened = await self.request(self.open_msg(stream, **kw), m.StreamOpened)
        self.opened(stream, kw)
        return opened

    async def send_window(self, stream: str, *, first_frame: int | None = None, positions: np.ndarray | None = None,
                          rotations: np.ndarray | None = None, root: np.ndarray | None = None,
                          features: np.ndarray | None = None) -> m.Window:
        await self._await_resume()  # numbered after another task's resume, which may renumber the stream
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
        if self.mon is not None:
            self.mon.close()
            self.mon = None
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
