"""The streaming worker: ROUTER + PUB sockets, connections, streams, batched model runs.

``Worker`` binds a ROUTER socket (clients connect a DEALER; replies and their own frames go back on
the same connection) and a PUB socket (``stream_opened``, ``frames``, ``ack``, ``closed`` and stream
errors of every stream, under the stream id as topic), on 127.0.0.1 unless told otherwise. One
thread runs the event loop: drain inbound messages (at most ``max_messages_per_tick``), decode each
with the peer limits the worker declared (``protocol.codec``, the only place bytes become messages),
check the connection's sequence numbers, serve it (``handlers``: one per client message class), then
run one batch of the model windows that became ready (round-robin over connections; while a
stream-mode stream is open, as many as fit ``batch_budget_s`` at the measured cost per window, or
``batch_budget_live_s`` for stream-mode windows; one ``Stylizer.stylize_windows`` call), send its frames,
and go back to the sockets. A batch cannot be interrupted, so bounding it bounds what one connection's
work adds to a live stream's latency.
Anything a peer gets wrong is answered with a typed ``error`` and changes nothing else; a failure
inside one stream's computation closes that stream (``internal``, fatal) and no other. Connections
silent for ``idle_factor * heartbeat_s`` lose their streams (``closed``, reason ``idle``). ``stop()``
(also SIGINT/SIGTERM in ``morphostyle serve``) ends the loop; frames already computed are sent,
every open stream gets ``closed`` (reason ``shutdown``) and sockets close with a bounded linger.
The clock is injected (``runtime/clock.py``) so that tests of timing are exact.

Size: the event loop and its handler table (about 700 lines) are one class whose handlers share the
connection and stream tables; the policies it applies live in their own modules (``fairness``,
``liveness``, ``offload``, ``auth``, ``rigcheck``, ``pipeline``).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zmq

from morphostyle.canonical import BETA_DIM, FPS
from morphostyle.model.infer.stylizer import Stylizer
from morphostyle.model.infer.windows import FinishConfig, FinishError, finish_blocks
from morphostyle.motion.rigs import BUILTIN_RIGS
from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import Sequencer, decode, encode, encode_pub, error_from, error_reply
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.limits import check_values
from morphostyle.protocol.session import SessionWriter
from morphostyle.protocol.version import PROTOCOL_VERSION, negotiate, parse_version
from morphostyle.runtime.auth import ServerAuth, SubscriptionGate, check_bind, new_topic
from morphostyle.runtime.banks import BodyBank, StyleBank
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.fairness import (
    BatchTimer,
    Budgets,
    FairQueue,
    Overloaded,
    RunCost,
    check_window_budget,
    evictable,
    stream_slot_error,
)
from morphostyle.runtime.liveness import PeerWatch, reachable
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.offload import Offload, slow
from morphostyle.runtime.pipeline import CHUNK, Block, Job, Params, StreamPipeline
from morphostyle.runtime.restinfo import body_rest, frames_rest
from morphostyle.runtime.rigcheck import check_window
from morphostyle.runtime.source import SourceConverter, rig_joint_names
from morphostyle.runtime.stats import StreamCounters

E = ErrorCode
MAX_CONNECTIONS = 4096  # the default of WorkerConfig.max_connections
FRAME_BYTES = 22 * 3 * 4  # bytes of one buffered canonical frame (22 joints x 3 float32)
EXPLORE_EVERY = 4  # a batch cut short by the time budget takes one run more every this many times (RunCost)


def pub_hwm(frames: int) -> int:
    """PUB high-water mark in messages for about ``frames`` output frames per subscriber (10 a message)."""
    return max(16, frames // 10)


def runs_needed(job: Job) -> int:
    """Forward-pass rows a job takes in a batch: two while its stream cross-fades parameters, else one."""
    return 1 if job.weights is None else 2


def window_bytes(msg: m.Window) -> int:
    """Array bytes a window carries."""
    return sum(a.nbytes for a in (msg.positions, msg.rotations, msg.root, msg.features) if a is not None)


@dataclass
class Connection:
    """One DEALER peer: its routing id, sequence state and streams."""

    ident: bytes
    out: Sequencer
    last_seen: float
    last_seq: int | None = None
    streams: set[str] = field(default_factory=set)
    client: str = ""
    welcomed: bool = False  # hello answered: the connection may send anything else, and no second hello
    version: str = PROTOCOL_VERSION  # negotiated in hello; what the worker sends it (messages.for_version)
    last_sent: float = 0.0  # clock time of the last message sent to it (liveness probes)


@dataclass
class Stream:
    """An open stream: its owner, pipeline, counters and PUB sequence."""

    sid: str
    conn: Connection
    pipe: StreamPipeline
    counters: StreamCounters
    pub: Sequencer
    closing: str | None = None  # the close reason once close(flush) was asked; closed after the last job
    topic: bytes | None = None  # CURVE workers: the secret PUB topic frame (runtime/auth.py)
    close_reply: str | None = None  # the msg_id of the client's close, answered by closed's reply_to


class Worker:
    """See the module docstring. ``start()`` binds; ``serve_forever()`` or ``run_in_thread()`` run."""

    def __init__(self, stylizer: Stylizer, config: WorkerConfig | None = None, *,
                 clock: Callable[[], float] = time.time, log: JsonLog | None = None,
                 context: zmq.Context | None = None, session: SessionWriter | None = None) -> None:
        config = config or WorkerConfig()
        self.stylizer = stylizer
        self.config = config
        self.clock = clock
        self.log = log or JsonLog(clock=clock)
        self.ctx = context or zmq.Context.instance()
        self.session = session
        self.styles = StyleBank(stylizer, config.style_ids, cache=config.cache_styles,
                                max_frames=config.limits.max_reference_frames)
        self.bodies = BodyBank(stylizer, config.body_ids)
        self.conns: dict[bytes, Connection] = {}
        self.streams: dict[str, Stream] = {}
        self.pending = FairQueue()  # model windows waiting, one queue per connection, served round-robin
        self.budgets = Budgets(config.max_pending_windows, config.max_pending_windows_per_conn,
                               config.max_queue_bytes_per_conn, config.reserve_streams, config.reserved_share)
        self.window_timer = BatchTimer(initial_s=0.03)  # the loop's wall seconds per window (retry_after_ms)
        # seconds per model run by stream mode (a chunk window finishes 164 frames, a live one a hop), for
        # batches of about batch_budget_s
        self.run_cost = {"chunk": RunCost(0.03), "stream": RunCost(0.01)}
        self.budget_breaks = 0  # batches cut short by the time budget (every EXPLORE_EVERY-th takes one run more)
        # text / reference / body work off the event loop, in a process pool started on first use
        self.offload = Offload(config.offload_threads, styles=self.styles, bodies=self.bodies)
        self.started = clock()
        self.endpoint = ""
        self.pub_endpoint: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._router: zmq.Socket | None = None
        self._pubsock: zmq.Socket | None = None
        self.watch: PeerWatch | None = None  # transport events of the ROUTER (runtime/liveness.py)
        self.auth: ServerAuth | None = None  # CURVE and the ZAP allow-list (runtime/auth.py)
        self.gate: SubscriptionGate | None = None  # CURVE: which PUB subscriptions are honoured
        self.batches = 0
        self.windows_run = 0
        # the handler of each message class a client sends: handler(conn, msg, now)
        self.handlers: dict[type[m.Message], Callable[[Connection, Any, float], None]] = {
            m.Window: self._on_window,
            m.Hello: self._on_hello,
            m.OpenStream: self._on_open,
            m.SetStyle: self._on_change,
            m.SetBody: self._on_change,
            m.SetAlpha: self._on_change,
            m.Close: self._on_close,
            m.Heartbeat: self._on_heartbeat,
            m.StatsRequest: self._on_stats,
            m.Error: self._on_client_error,
        }

    # ------------------------------------------------------------------------------ sockets

    def start(self) -> Worker:
        """Bind the sockets (``tcp://127.0.0.1:0`` binds a free port; see ``endpoint``)."""
        cfg = self.config
        check_bind([cfg.bind] + ([cfg.pub] if cfg.pub is not None else []), cfg.curve_secret is not None,
                   cfg.insecure)
        if cfg.curve_secret is not None:
            self.auth = ServerAuth(self.ctx, cfg.curve_secret, cfg.curve_allow)
        self._router = self._bind(zmq.ROUTER, cfg.bind)
        self.endpoint = self._router.getsockopt_string(zmq.LAST_ENDPOINT)
        self.watch = PeerWatch(self._router) if cfg.watch_disconnects else None
        if cfg.pub is not None:
            self._pubsock = self._bind(zmq.PUB if self.auth is None else zmq.XPUB, cfg.pub)
            if self.auth is not None:
                self.gate = SubscriptionGate(self._pubsock)
            self.pub_endpoint = self._pubsock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.log.info("worker_started", endpoint=self.endpoint, pub=self.pub_endpoint,
                      checkpoint=self.stylizer.checkpoint_id, device=str(self.stylizer.device))
        return self

    def _bind(self, kind: int, endpoint: str) -> zmq.Socket:
        sock = self.ctx.socket(kind)
        sock.setsockopt(zmq.LINGER, self.config.linger_ms)
        if self.auth is not None:
            self.auth.apply(sock)
        if kind == zmq.XPUB:
            sock.setsockopt(zmq.XPUB_MANUAL, 1)  # subscriptions are honoured by SubscriptionGate only
            kind = zmq.PUB
        sock.setsockopt(zmq.SNDHWM, self.config.sndhwm if kind != zmq.PUB else pub_hwm(self.config.pub_hwm_frames))
        if kind == zmq.ROUTER:
            sock.setsockopt(zmq.RCVHWM, self.config.sndhwm)
            sock.setsockopt(zmq.MAXMSGSIZE, self.config.hard_max_message_bytes)  # below: too_large answered
        if endpoint.startswith("tcp://") and endpoint.endswith(":0"):
            sock.bind_to_random_port(endpoint[: -2])
        else:
            sock.bind(endpoint)
        return sock

    def run_in_thread(self) -> Worker:
        """Start (if needed) and serve in a daemon thread; ``stop()`` and ``join()`` end it."""
        if self._router is None:
            self.start()
        self._thread = threading.Thread(target=self.serve_forever, name="morphostyle-worker", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask the loop to end (thread- and signal-safe)."""
        self._stop.set()

    def join(self, timeout: float | None = 10.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> Worker:
        return self if self._thread is not None else self.run_in_thread()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.join()

    # ------------------------------------------------------------------------------ loop

    def serve_forever(self) -> None:
        if self._router is None:
            self.start()
        poller = zmq.Poller()
        poller.register(self._router, zmq.POLLIN)
        if self.gate is not None:
            poller.register(self._pubsock, zmq.POLLIN)
        try:
            while not self._stop.is_set():
                wait_ms = 0 if self.pending else max(int(self.config.tick_s * 1000), 1)
                if poller.poll(wait_ms):
                    self._drain()
                    if self.gate is not None:
                        self.gate.drain()
                self._run_batches()
                self._check_idle()
                self._check_liveness()
                self._finish_offloaded()
        finally:
            self._shutdown()

    def _drain(self) -> None:
        """Read and serve inbound messages: at most ``max_messages_per_tick`` and ``drain_budget_s`` (the
        ROUTER fair-queues its peers, so a flooding peer's messages do not come first)."""
        router = self._router
        end = time.perf_counter() + self.config.drain_budget_s
        for i in range(self.config.max_messages_per_tick):
            try:
                frames = router.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            self._on_frames(frames)
            if i % 8 == 7 and time.perf_counter() > end:
                return

    def _shutdown(self) -> None:
        self._run_batches(all_waiting=True)  # frames whose inputs are complete are computed and sent
        for s in list(self.streams.values()):
            self._close_stream(s, "shutdown")
        self.log.info("worker_stopped", uptime_s=round(self.clock() - self.started, 3), batches=self.batches,
                      windows=self.windows_run)
        if self.watch is not None:
            self.watch.close()
        self.offload.close()
        for sock in (self._router, self._pubsock):
            if sock is not None:
                sock.close(linger=self.config.linger_ms)
        self._router = self._pubsock = None
        if self.auth is not None:
            self.auth.stop()

    # ------------------------------------------------------------------------------ sending

    def _send(self, conn: Connection, msg: m.Message, *, stamped: bool = False) -> m.Message:
        msg = msg if stamped else conn.out.stamp(m.for_version(msg, conn.version))
        frames = encode(msg)
        if self.session is not None:
            self.session.write("out", frames, peer=conn.ident, t=self.clock())
        self._router.send_multipart([conn.ident, *frames], copy=False)
        conn.last_sent = self.clock()
        return msg

    def _publish(self, stream: Stream, msg: m.Message, ts: float | None = None) -> None:
        """The PUB copy: the same message and send time, with the stream's own sequence number."""
        if self._pubsock is None:
            return
        msg = stream.pub.stamp(msg, ts)  # a new message: the stream's seq, the given send time (or now)
        frames = encode_pub(msg)
        if stream.topic is not None:
            frames[0] = stream.topic  # CURVE: only subscribers given the secret topic get it
        if self.session is not None:
            self.session.write("pub", frames[1:], t=self.clock())
        self._pubsock.send_multipart(frames, copy=False)

    def _both(self, stream: Stream, msg: m.Message) -> None:
        sent = self._send(stream.conn, msg)
        self._publish(stream, sent, ts=sent.ts)

    def _error(self, conn: Connection, exc: ProtocolError, *, fatal: bool = False) -> None:
        err = error_from(exc, fatal=fatal, max_text_len=self.config.limits.max_text_len)
        if isinstance(exc, Overloaded):
            err = dataclasses.replace(err, retry_after_ms=exc.retry_after_ms)
        stream = self.streams.get(err.stream) if err.stream else None
        owned = stream is not None and stream.conn is conn
        sent = self._send(conn, err)
        if owned:
            stream.counters.errors += 1
            self._publish(stream, sent, ts=sent.ts)
        self.log.info("error_reply", code=exc.code.value, stream=err.stream, seq=exc.seq, detail=exc.detail[:200])

    # ------------------------------------------------------------------------------ inbound

    def _on_frames(self, frames: list[Any]) -> None:
        if len(frames) < 1:
            return
        ident = frames[0].bytes
        payload = frames[1:]
        now = self.clock()
        if self.session is not None:
            self.session.write("in", payload, peer=ident, t=now)
        conn = self.conns.get(ident)
        if conn is None:
            if len(self.conns) >= self.config.max_connections and not self._evict_one():
                self.log.warning("connection_refused", reason="too many connections")
                self._refuse(ident, payload)
                return
            conn = self.conns[ident] = Connection(ident, Sequencer(self.clock), now)
        conn.last_seen = now
        try:
            msg = decode(payload, self.config.limits, accept=m.CLIENT_TYPES)
        except ProtocolError as exc:
            self._error(conn, exc)
            return
        if conn.last_seq is not None and msg.seq <= conn.last_seq:
            self._error(conn, ProtocolError(E.OUT_OF_ORDER, f"seq {msg.seq} does not increase (last was "
                                                            f"{conn.last_seq})", msg.seq, stream=msg.stream,
                                            msg_id=msg.msg_id))
            return
        conn.last_seq = msg.seq
        try:
            if not conn.welcomed and not isinstance(msg, m.Hello):
                raise ProtocolError(E.HELLO_REQUIRED, f"{msg.TYPE} before hello: send hello first")
            if conn.welcomed and isinstance(msg, m.Hello):
                raise ProtocolError(E.HELLO_REPEATED, "this connection said hello already")
            check_values(msg)
            if self._offloaded(conn, msg, now):
                return  # served when the slow work is done (runtime/offload.py)
            self._dispatch(conn, msg, now)
        except ProtocolError as exc:
            exc.seq, exc.stream, exc.msg_id = msg.seq, msg.stream, msg.msg_id
            self._error(conn, exc)
        except Exception as exc:  # a bug: answer it, keep serving
            self.log.error("internal", type=msg.TYPE, error=repr(exc)[:300])
            self._error(conn, ProtocolError(E.INTERNAL, f"{msg.TYPE}: the worker failed serving it (its log has "
                                                        "the details)", msg.seq, stream=msg.stream,
                                            msg_id=msg.msg_id))

    def _offloaded(self, conn: Connection, msg: m.Message, now: float) -> bool:
        """Hold ``msg`` behind its stream's slow request, or start the slow work ``msg`` needs; True if so."""
        key = (conn.ident, msg.stream)
        if msg.stream is not None and self.offload.busy(key):
            self.offload.hold(key, (conn, msg, now))
            return True
        if slow(msg) and id(msg) not in self.offload.results:
            self.offload.submit(key, msg, (conn, msg, now), lambda: self._precompute(msg))
            return True
        return False

    def _precompute(self, msg: Any) -> dict[str, Any]:
        """The slow part of an open_stream / set_style / set_body, in the offload thread."""
        out: dict[str, Any] = {}
        if isinstance(msg, (m.OpenStream, m.SetStyle)):
            out["style"] = self.styles.resolve(msg.style, msg.caption)
        if isinstance(msg, (m.OpenStream, m.SetBody)):
            out["body"] = self.bodies.resolve(msg.target)
        return out

    def _style(self, msg: Any) -> Any:
        pre = self.offload.take(msg, "style")
        return pre if pre is not None else self.styles.resolve(msg.style, msg.caption)

    def _body(self, msg: Any) -> Any:
        pre = self.offload.take(msg, "body")
        return pre if pre is not None else self.bodies.resolve(msg.target)

    def _finish_offloaded(self) -> None:
        """Serve the messages whose slow work is done, then those held behind them, in order."""
        for item, held in self.offload.done():
            queue = [item, *held]
            for i, (conn, msg, now) in enumerate(queue):
                key = (conn.ident, msg.stream)
                if i and self.offload.busy(key):  # a held message started slow work again: keep the rest
                    for rest in queue[i:]:
                        self.offload.hold(key, rest)
                    break
                if i and self._offloaded(conn, msg, now):
                    continue
                try:
                    self._dispatch(conn, msg, now)
                except ProtocolError as exc:
                    exc.seq, exc.stream, exc.msg_id = msg.seq, msg.stream, msg.msg_id
                    self._error(conn, exc)
                except Exception as exc:  # a bug: answer it, keep serving
                    self.log.error("internal", type=msg.TYPE, error=repr(exc)[:300])
                    self._error(conn, ProtocolError(E.INTERNAL, f"{msg.TYPE}: the worker failed serving it",
                                                    msg.seq, stream=msg.stream, msg_id=msg.msg_id))
            self.offload.results.pop(id(item[1]), None)

    def _own(self, conn: Connection, msg: m.Message) -> Stream:
        s = self.streams.get(msg.stream)
        if s is None or s.conn is not conn or s.closing is not None:
            raise ProtocolError(E.UNKNOWN_STREAM, f"no open stream {msg.stream!r} on this connection")
        return s

    def _dispatch(self, conn: Connection, msg: m.Message, now: float) -> None:
        handler = self.handlers.get(type(msg))
        if handler is not None:  # the codec accepts only CLIENT_TYPES; each has a handler
            handler(conn, msg, now)

    def _on_close(self, conn: Connection, msg: m.Close, now: float) -> None:
        s = self._own(conn, msg)
        if msg.flush:
            jobs = s.pipe.flush(now)
            self._queue(jobs)
            s.closing = "client"
            s.close_reply = msg.msg_id
            if not jobs:
                self._maybe_closed(s)
        else:
            s.pipe.flushed = True
            s.close_reply = msg.msg_id
            self._close_stream(s, "client")

    def _on_heartbeat(self, conn: Connection, msg: m.Heartbeat, now: float) -> None:
        self._send(conn, m.Heartbeat(reply_to=msg.msg_id))

    def _on_client_error(self, conn: Connection, msg: m.Error, now: float) -> None:
        self.log.info("client_error", code=msg.code, message=msg.message[:200])

    def _on_hello(self, conn: Connection, msg: m.Hello, now: float) -> None:
        conn.client = msg.client
        conn.welcomed = True
        version = conn.version = negotiate(parse_version(msg.version))  # the codec accepted our major
        caps = ["chunk", "stream"] + (["pub"] if self._pubsock is not None else [])
        if self.stylizer.device.type == "cuda":
            caps.append("cuda")
        self._send(conn, m.Welcome(
            version=version, server=self.config.server_name, protocol=version,
            checkpoint=self.stylizer.checkpoint_id, limits=self.config.limits, capabilities=tuple(caps),
            style_presets=self.stylizer.style_presets, body_presets=self.stylizer.body_presets, rigs=BUILTIN_RIGS,
            rig_joints={r: rig_joint_names(r) for r in BUILTIN_RIGS}, beta_dim=BETA_DIM, chunk_frames=CHUNK, fps=FPS,
            heartbeat_s=self.config.heartbeat_s, pub_endpoint=self.pub_endpoint,
            alpha_default=self.stylizer.default_alpha, reply_to=msg.msg_id))
        self.log.info("hello", client=msg.client, protocol=version)

    def _on_open(self, conn: Connection, msg: m.OpenStream, now: float) -> None:
        lim = self.config.limits
        if self._stop.is_set():
            raise ProtocolError(E.SHUTTING_DOWN, "the worker is stopping")
        if msg.stream in self.streams:
            raise ProtocolError(E.STREAM_EXISTS, f"stream {msg.stream!r} is already open")
        why = stream_slot_error(self.budgets, len(conn.streams), len(self.streams), lim.max_open_streams,
                                lim.max_streams_per_client)
        if why is not None:
            raise ProtocolError(E.TOO_MANY_STREAMS, why)
        converter = SourceConverter(msg.source)
        style = self._style(msg)
        body_id, body = self._body(msg)
        cfg = self.config
        pipe = StreamPipeline(msg.stream, converter, msg.fps, Params(style, body_id, body, float(msg.alpha)),
                              mode=msg.mode, hop=msg.hop, lookahead=msg.lookahead, overlap=cfg.overlap,
                              past_context=cfg.past_context, max_queue_frames=cfg.max_queue_frames,
                              finish=FinishConfig(root=cfg.root, foot_lock=cfg.foot_lock, still=cfg.still),
                              stream_window=cfg.stream_window)
        s = Stream(msg.stream, conn, pipe, StreamCounters(msg.stream, msg.mode, cfg.latency_samples),
                   Sequencer(self.clock), topic=new_topic() if self.gate is not None else None)
        self.streams[msg.stream] = s
        if s.topic is not None:
            self.gate.topics.add(s.topic)
        conn.streams.add(msg.stream)
        self._both(s, m.StreamOpened(stream=msg.stream, style_id=style.style_id, body_id=body_id, mode=msg.mode,
                                     chunk_frames=pipe.plan.chunk, fps=FPS, latency_frames=pipe.latency_frames,
                                     hop=msg.hop, lookahead=msg.lookahead, reply_to=msg.msg_id,
                                     rest_offsets=body_rest(body), parents=m.C.PARENTS,
                                     pub_topic=None if s.topic is None else s.topic[:-1].decode()))
        self.log.info("stream_opened", stream=msg.stream, mode=msg.mode, style=style.style_id, body=body_id,
                      source=msg.source.kind, fps=msg.fps)

    def _on_window(self, conn: Connection, msg: m.Window, now: float) -> None:
        s = self._own(conn, msg)
        check_window(s.pipe, msg)  # the pipeline's checks, features on a rig, a rig's joint order
        # a refused window is not consumed: the stream expects the same first_frame again
        check_window_budget(self.budgets, self.pending, conn.ident, self._queued_bytes(conn), window_bytes(msg),
                            self.window_timer, 1)
        s.counters.frames_in += msg.num_frames
        self._queue(s.pipe.feed(msg, now))

    def _on_change(self, conn: Connection, msg: m.SetStyle | m.SetBody | m.SetAlpha, now: float) -> None:
        s = self._own(conn, msg)
        crossfade = self.config.default_crossfade if msg.crossfade is None else msg.crossfade
        extra: dict[str, str] = {}
        rest = None
        if isinstance(msg, m.SetStyle):
            ref = self._style(msg)
            eff = s.pipe.change(style=ref, crossfade=crossfade)
            extra["style_id"] = ref.style_id
        elif isinstance(msg, m.SetBody):
            body = self._body(msg)
            eff = s.pipe.change(body=body, crossfade=crossfade)
            extra["body_id"] = body[0]
            rest = body_rest(body[1])
        else:
            eff = s.pipe.change(alpha=msg.alpha, crossfade=crossfade)
        self._both(s, m.Ack(stream=s.sid, of=msg.TYPE, effective_frame=eff, reply_to=msg.msg_id, rest_offsets=rest,
                            **extra))
        self.log.info("change", stream=s.sid, of=msg.TYPE, effective_frame=eff, **extra)

    def _on_stats(self, conn: Connection, msg: m.StatsRequest, now: float) -> None:
        if msg.stream is not None:
            own = [self._own(conn, msg)]
        else:
            own = [self.streams[sid] for sid in sorted(conn.streams) if sid in self.streams]
        self._send(conn, m.StatsReply(  # only about this connection's own streams
            stream=msg.stream, uptime_s=max(self.clock() - self.started, 0.0), open_streams=len(conn.streams),
            streams=tuple(s.counters.as_message(s.pipe.queue_depth) for s in own), reply_to=msg.msg_id))

    # ------------------------------------------------------------------------------ compute

    def _queue(self, jobs: list[Job]) -> None:
        if jobs:
            s = self.streams.get(jobs[0].pipe.stream)
            self.pending.extend(s.conn.ident if s is not None else b"", jobs)

    def _queued_bytes(self, conn: Connection) -> int:
        """Input bytes this connection's streams buffer (canonical frames, float32 positions)."""
        return sum(self.streams[sid].pipe.queue_depth for sid in conn.streams if sid in self.streams) * FRAME_BYTES

    def _evict_one(self) -> bool:
        """Make room in a full connection table: drop the idlest connection without streams."""
        ident = evictable(self.conns, lambda c: bool(c.streams))
        if ident is None:
            return False
        del self.conns[ident]
        self.log.info("connection_evicted", reason="connection table full")
        return True

    def _refuse(self, ident: bytes, payload: list[Any]) -> None:
        """Answer a peer the full connection table cannot take (it is not registered)."""
        try:
            msg = decode(payload, self.config.limits, accept=m.CLIENT_TYPES)
            to = msg.msg_id
        except ProtocolError:
            to = None
        exc = Overloaded(f"the worker serves {len(self.conns)} connections with open streams (max_connections = "
                         f"{self.config.max_connections}); retry later", 1000)
        err = error_from(exc, reply_to=to)
        err = dataclasses.replace(err, retry_after_ms=exc.retry_after_ms)
        self._router.send_multipart([ident, *encode(Sequencer(self.clock).stamp(err))], copy=False)

    def _run_batches(self, all_waiting: bool = False) -> None:
        """Run one batch of waiting windows (round-robin over connections; while a stream-mode stream is open
        about ``batch_budget_s`` long, or ``batch_budget_live_s`` as stream-mode windows fill it, else up to
        ``max_batch``); every waiting window with ``all_waiting``."""
        cfg = self.config
        budget = cfg.batch_budget_s if self._live_streams() else 0.0  # chunk streams only: whole batches
        limit = {"chunk": budget, "stream": cfg.batch_budget_live_s if budget > 0 else 0.0}  # by the job's mode
        while self.pending:
            batch: list[Job] = []
            runs, explored = 0, False
            by_mode = dict.fromkeys(self.run_cost, 0)  # runs of each stream mode in the batch
            while self.pending and runs < cfg.max_batch:
                job = self.pending.peek()  # the next connection's turn (round-robin)
                if job.cancelled:  # its stream closed: costs nothing, takes no budget
                    self.pending.popleft()
                    continue
                need = runs_needed(job)
                by_mode[job.pipe.mode] += need
                est = sum(self.run_cost[k].estimate(n) for k, n in by_mode.items())  # the batch with this job
                if batch and (runs + need > cfg.max_batch or (not all_waiting and 0 < limit[job.pipe.mode] < est)):
                    if runs + need > cfg.max_batch or explored:
                        break
                    self.budget_breaks += 1
                    if self.budget_breaks % EXPLORE_EVERY:
                        break
                    explored = True  # one run past the budget, now and then: batch sizes spread (RunCost)
                self.pending.popleft()
                batch.append(job)
                runs += need
            if batch:
                t = time.perf_counter()
                self._run(batch)
                dt = time.perf_counter() - t
                self._charge(batch, dt)
                self.window_timer.add(dt / len(batch))
                if not all_waiting:
                    return  # back to the sockets: windows that arrived meanwhile join the round-robin

    def _charge(self, batch: list[Job], seconds: float) -> None:
        """Update the per-mode cost estimates from one batch's seconds, shared by the modes' estimated parts."""
        runs = dict.fromkeys(self.run_cost, 0)
        for job in batch:
            runs[job.pipe.mode] += runs_needed(job)
        est = {k: self.run_cost[k].estimate(n) for k, n in runs.items()}
        total = sum(est.values()) or 1.0
        for k, n in runs.items():
            if n:
                self.run_cost[k].add(seconds * est[k] / total, n)

    def _run(self, batch: list[Job]) -> None:
        inputs, owners, ok = [], [], []
        for job in batch:
            try:
                job.pipe.prepare(job)
                for feats, p in job.runs():
                    inputs.append((feats, p.style.code(), p.body.beta, p.alpha, job.width))
                    owners.append(job)
                ok.append(job)
            except Exception as exc:  # one stream's bad data must not stop the others
                self._fail(job, exc)
        start = self.clock()
        try:
            outs = self.stylizer.stylize_windows(*[list(x) for x in zip(*inputs, strict=True)]) if inputs else []
        except Exception as exc:  # the batch failed as a whole: fail its streams, keep serving the rest
            for job in ok:
                self._fail(job, exc)
            return
        end = self.clock()
        self.batches += 1
        self.windows_run += len(inputs)
        by_job: dict[int, list[np.ndarray]] = {}
        for job, out in zip(owners, outs, strict=True):
            by_job.setdefault(id(job), []).append(out)
        todo = []  # (stream, job, its block or None), light connections' first (stable: a stream's in order)
        for job in sorted(ok, key=self._backlog):
            if job.cancelled:
                continue
            s = self.streams.get(job.pipe.stream)
            if s is None or s.pipe is not job.pipe:
                continue
            try:
                todo.append((s, job, job.pipe.complete_begin(job, by_job.get(id(job), []))))
            except Exception as exc:  # one stream's bad data must not stop the others
                self._fail(job, exc)
        pending = [p for _, _, p in todo if p is not None]
        try:
            finished = iter(finish_blocks(pending, return_exceptions=True))  # every stream's block in one call
        except Exception as exc:  # outside any one stream's steps (e.g. memory): fail the batch's streams
            for _, job, _ in todo:
                self._fail(job, exc)
            return
        failed: set[int] = set()
        for s, job, p in todo:
            done = next(finished) if p is not None else None
            if id(job.pipe) in failed or s.pipe is not job.pipe or self.streams.get(s.sid) is not s:
                continue  # the stream failed on an earlier block of this batch
            try:
                if isinstance(done, Exception):
                    raise done  # e.g. a hostile source whose output is not finite
                block = None if done is None else job.pipe.complete_end(job, done)
                if block is not None:  # (None: the block was the stream's still padding only)
                    self._send_block(s, block, start, end)
            except Exception as exc:
                failed.add(id(job.pipe))
                self._fail(job, exc)
                continue
            if job.final:
                self._maybe_closed(s)

    def _live_streams(self) -> bool:
        """Whether a stream-mode stream is open: then batches keep to ``batch_budget_s``. Chunk-mode streams
        answer seconds after their input anyway, so with only those open a batch is ``max_batch`` windows."""
        return any(s.pipe.mode == "stream" for s in self.streams.values())

    def _backlog(self, job: Job) -> int:
        """Windows still waiting for the connection of ``job``'s stream (finishing order in a batch)."""
        s = self.streams.get(job.pipe.stream)
        return self.pending.count(s.conn.ident) if s is not None else 0

    def _send_block(self, s: Stream, block: Block, start: float, end: float) -> None:
        send = self.clock()
        msg = m.Frames(stream=s.sid, frame_index=block.frame_index, source_frame=block.source_frame,
                       positions=block.positions, rotations=block.rotations, root=block.root,
                       heading=block.heading, final=block.final, rest_offsets=frames_rest(s.pipe, block.positions),
                       timings={"recv": block.ready_t, "start": start, "end": end, "send": send})
        self._both(s, msg)
        s.counters.frames_out += len(block.frame_index)
        s.counters.latency(send - block.ready_t)

    def _fail(self, job: Job, exc: Exception) -> None:
        s = self.streams.get(job.pipe.stream)
        self.log.error("stream_failed", stream=job.pipe.stream, error=repr(exc)[:300])
        if s is None or s.pipe is not job.pipe:
            return
        if isinstance(exc, ProtocolError):
            err = error_reply(exc.code, exc.detail[:300], fatal=True, stream=s.sid)
        elif isinstance(exc, FinishError):  # the stream's own motion (not the worker) is at fault
            err = error_reply(E.INPUT_MISMATCH, f"stream {s.sid!r}: {exc}"[:300], fatal=True, stream=s.sid)
        else:
            err = error_reply(E.INTERNAL, f"stream {s.sid!r} failed computing its frames (the worker's log has the "
                              "details)",
                              fatal=True, stream=s.sid)
        self._both(s, err)
        s.counters.errors += 1
        self._close_stream(s, "error")

    def _maybe_closed(self, s: Stream) -> None:
        if s.closing is not None and s.pipe.jobs_done >= s.pipe.jobs_made:
            self._close_stream(s, s.closing)

    def _close_stream(self, s: Stream, reason: str, reach: bool = True) -> None:
        for job in self.pending:
            if job.pipe is s.pipe:
                job.cancelled = True
        closed = m.Closed(stream=s.sid, reason=reason, frames_in=s.counters.frames_in,
                          frames_out=s.counters.frames_out, reply_to=s.close_reply)
        if reach:
            self._both(s, closed)
        else:  # the peer is gone: only the PUB copy goes out
            self._publish(s, closed)
        self.streams.pop(s.sid, None)
        if s.topic is not None and self.gate is not None:
            self.gate.topics.discard(s.topic)  # later subscriptions to it are refused
        s.conn.streams.discard(s.sid)
        self.log.info("stream_closed", stream=s.sid, reason=reason, frames_in=s.counters.frames_in,
                      frames_out=s.counters.frames_out, errors=s.counters.errors, dropped=s.counters.dropped,
                      latency_p50_s=round(s.counters.percentile(50), 4),
                      latency_p99_s=round(s.counters.percentile(99), 4))

    def _check_idle(self) -> None:
        now = self.clock()
        limit = self.config.idle_factor * self.config.heartbeat_s
        for ident, conn in list(self.conns.items()):
            if now - conn.last_seen > limit:
                for sid in sorted(conn.streams):
                    s = self.streams.get(sid)
                    if s is not None:
                        self._close_stream(s, "idle")
                del self.conns[ident]
                self.log.info("connection_idle", client=conn.client, silent_s=round(now - conn.last_seen, 3))

    def _check_liveness(self) -> None:
        """Probe connections after a transport disconnect, and those with streams the worker has been
        silent to for ``probe_s``; an unreachable one loses its streams (``closed``, ``disconnect``)."""
        if self.watch is None:
            return
        lost = self.watch.lost()
        now = self.clock()
        for ident, conn in list(self.conns.items()):
            if not lost and not (conn.streams and now - conn.last_sent >= self.config.probe_s):
                continue
            conn.last_sent = now
            if reachable(self._router, ident, encode(conn.out.stamp(m.Heartbeat()))):
                continue
            for sid in sorted(conn.streams):
                s = self.streams.get(sid)
                if s is not None:
                    self._close_stream(s, "disconnect", reach=False)
            del self.conns[ident]
            self.log.info("connection_lost", client=conn.client)

    # ------------------------------------------------------------------------------ helpers

    @property
    def version(self) -> str:
        return PROTOCOL_VERSION
