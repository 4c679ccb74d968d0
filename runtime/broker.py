"""``morphostyle broker``: one endpoint in front of N workers (``morphostyle serve`` processes).

Clients connect to the broker's ROUTER as they would to a worker, and subscribe to its XPUB for frames.
A worker ties streams to a connection, so the broker keeps one DEALER per (client, worker) pair, made
lazily; the client's ``hello`` is replayed on each new worker connection and the extra ``welcome`` is
swallowed. ``open_stream`` places the stream on the worker with the fewest streams and every later
message of that stream goes to the same worker; messages without a stream (``heartbeat``,
``stats_request``) go to every worker the client uses and one answer comes back (``stats_reply``s are
merged). Stream ids are unique across workers (their PUB topics fan in): a duplicate is refused with
``stream_exists``. Replies keep their bytes except the header's ``seq``, renumbered per client
connection (replies of two workers interleave), and ``welcome.pub_endpoint``, set to the broker's XPUB.
Frames of every worker's PUB reach the XPUB unchanged through one XSUB; subscriptions go upstream.
Only the header is unpacked, except for ``welcome`` and a fanned ``stats_reply``; array buffers pass
as they came. No CURVE: the broker binds loopback (or ``ipc://``) unless told ``insecure``.

Failover: the broker keeps one silent connection to each worker and drains its transport events
(``protocol/monitor.py``). When a worker's connection drops (the process died), every stream placed
on it is answered with ``error`` ``stream_lost`` (fatal) and forgotten, the clients' connections to it
are closed (nothing queued for it is delivered to a restarted worker later), and new streams go to
the live workers; the Python client then re-opens each lost stream and resends its unanswered windows
(``protocol/resume.py``), so its user sees every output frame once. A worker whose connection comes
back (restarted) takes new streams again.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack
import zmq

from morphostyle.errors import ConfigError
from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client
from morphostyle.protocol.codec import decode, encode, error_from, frame_view
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.protocol.monitor import EventDrain
from morphostyle.protocol.version import PROTOCOL_VERSION
from morphostyle.runtime.auth import is_loopback
from morphostyle.runtime.loop import StepLoop

HEADER_MAX_BYTES = LIMIT_CEILINGS.max_header_bytes
FANNED_TYPES = frozenset({"heartbeat", "stats_request"})  # without a stream: to every worker the client uses
WORKER_EVENTS = zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_SUCCEEDED  # what the broker watches per worker
NO_WORKER_RETRY_MS = 1000  # ``overloaded.retry_after_ms`` when no worker is up
WATCH_HEARTBEAT_MS = 500  # ZMTP ping interval on the broker's watch connections (timeout: 3 pings)


def read_header(frame: Any) -> dict | None:
    """The msgpack header map of a message's first frame, or None when it is not one (the worker then
    answers with the codec's error; the broker does not validate)."""
    view = frame_view(frame)
    if view.nbytes > HEADER_MAX_BYTES:
        return None
    try:
        head = msgpack.unpackb(view, raw=False, strict_map_key=True, max_bin_len=0, max_ext_len=0,
                               max_str_len=HEADER_MAX_BYTES, max_array_len=16, max_map_len=16)
    except Exception:  # any unpack problem: not ours to answer
        return None
    return head if type(head) is dict else None


def _str(head: dict, key: str) -> str | None:
    value = head.get(key)
    return value if type(value) is str else None


@dataclass
class Peer:
    """One client connection of the broker: its DEALERs (worker index -> socket) and its numbering."""

    ident: bytes
    hello: list[bytes] | None = None  # the frames of its hello, replayed on new worker connections
    hello_id: str | None = None
    backends: dict[int, zmq.Socket] = field(default_factory=dict)
    swallow_welcome: set[int] = field(default_factory=set)  # workers whose replayed hello is not answered yet
    next_seq: int = 0  # seq of the next message to this client
    fanned: dict[str, list] = field(default_factory=dict)  # msg_id -> [workers yet to answer (set), replies,
    # the request's header]
    protocol: str = PROTOCOL_VERSION  # the version its welcome negotiated (what the broker's own errors use)
    last_seen: float = field(default_factory=time.monotonic)


class Broker(StepLoop):
    """The broker; ``run()`` until ``stop()``, a signal or ``duration`` seconds.

    ``workers``: the ROUTER endpoints of the workers; ``worker_pubs``: their PUB endpoints (None: asked
    from each worker's ``welcome.pub_endpoint`` at start, which needs the workers up)."""

    thread_name = "morphostyle-broker"

    def __init__(self, workers: Sequence[str], *, bind: str = "tcp://127.0.0.1:5565",
                 pub: str | None = "tcp://127.0.0.1:5566", worker_pubs: Sequence[str | None] | None = None,
                 context: zmq.Context | None = None, clock: Callable[[], float] = time.time,
                 max_clients: int = 256, insecure: bool = False, connect_timeout: float = 30.0,
                 peer_idle_s: float = 60.0) -> None:
        if not workers:
            raise ConfigError("a broker needs at least one worker", "give --worker tcp://HOST:PORT (repeatable)")
        for ep in (bind, pub):
            if ep is not None and not insecure and not is_loopback(ep):
                raise ConfigError(f"the broker would bind {ep}, not loopback, and it has no CURVE",
                                  "bind 127.0.0.1 or ipc://, or pass --insecure on a trusted network")
        self.ctx = context or zmq.Context.instance()
        self.workers = list(workers)
        self.clock = clock
        self.max_clients = max_clients
        self.peer_idle_s = peer_idle_s  # a client silent this long is forgotten (its worker connections closed)
        self.next_sweep = time.monotonic() + 1.0
        if worker_pubs is None:
            worker_pubs = [self.probe_pub(ep, connect_timeout) for ep in self.workers] if pub is not None else []
        self.worker_pubs = [p for p in worker_pubs if p]
        self.front = self._bind(zmq.ROUTER, bind)
        self.front.setsockopt(zmq.SNDHWM, 100000)
        self.front.setsockopt(zmq.RCVHWM, 100000)
        self.endpoint = self.front.getsockopt_string(zmq.LAST_ENDPOINT)
        self.xpub = self.xsub = None
        self.pub_endpoint: str | None = None
        if pub is not None:
            self.xpub = self._bind(zmq.XPUB, pub)
            self.pub_endpoint = self.xpub.getsockopt_string(zmq.LAST_ENDPOINT)
            self.xsub = self.ctx.socket(zmq.XSUB)
            self.xsub.setsockopt(zmq.LINGER, 0)
            for ep in self.worker_pubs:
                self.xsub.connect(ep)
        self.peers: dict[bytes, Peer] = {}
        self.owner: dict[str, tuple[bytes, int]] = {}  # open (or opening) stream id -> (client, worker)
        self.opening: dict[tuple[bytes, str], str] = {}  # (client, open_stream msg_id) -> stream id
        self.load = [0] * len(self.workers)  # streams placed on each worker
        self.alive = [True] * len(self.workers)  # False from a worker's disconnect until it is back
        self.watch: list[tuple[zmq.Socket, EventDrain]] = []  # a silent connection per worker, and its events
        for ep in self.workers:
            sock = self.ctx.socket(zmq.DEALER)
            sock.setsockopt(zmq.LINGER, 0)
            # ZMTP heartbeats: a worker whose host vanished (no FIN, no RST) is seen as disconnected too
            sock.setsockopt(zmq.HEARTBEAT_IVL, WATCH_HEARTBEAT_MS)
            sock.setsockopt(zmq.HEARTBEAT_TIMEOUT, 3 * WATCH_HEARTBEAT_MS)
            drain = EventDrain(sock, WORKER_EVENTS, name="broker-worker-monitor")
            sock.connect(ep)
            self.watch.append((sock, drain))
        self.poller = zmq.Poller()
        self.poller.register(self.front, zmq.POLLIN)
        self.socks: dict[zmq.Socket, tuple[Peer, int]] = {}
        for sock in (self.xpub, self.xsub):
            if sock is not None:
                self.poller.register(sock, zmq.POLLIN)
        self.forwarded = 0  # messages passed client -> worker
        self._init_loop()

    def _bind(self, kind: int, endpoint: str) -> zmq.Socket:
        sock = self.ctx.socket(kind)
        sock.setsockopt(zmq.LINGER, 1000)
        if endpoint.startswith("tcp://") and endpoint.endswith(":0"):
            sock.bind_to_random_port(endpoint[:-2])
        else:
            sock.bind(endpoint)
        return sock

    def probe_pub(self, endpoint: str, timeout: float) -> str | None:
        """The PUB endpoint a worker names in its ``welcome`` (a short hello on a connection of its own)."""
        try:
            with Client(endpoint, context=self.ctx, timeout=timeout, resume=False, linger_ms=0,
                        name="morphostyle-broker 0.1") as probe:
                assert probe.welcome is not None
                return probe.welcome.pub_endpoint
        except TimeoutError:
            raise ConfigError(f"worker {endpoint} did not answer hello within {timeout} s",
                              "start it first (morphostyle serve) or check the endpoint") from None

    # ------------------------------------------------------------------------------ client side

    def _peer(self, ident: bytes) -> Peer | None:
        peer = self.peers.get(ident)
        if peer is None and len(self.peers) < self.max_clients:
            peer = self.peers[ident] = Peer(ident)
        return peer

    def _backend(self, peer: Peer, w: int) -> zmq.Socket:
        sock = peer.backends.get(w)
        if sock is None:
            sock = self.ctx.socket(zmq.DEALER)
            sock.setsockopt(zmq.LINGER, 1000)
            sock.setsockopt(zmq.SNDHWM, 100000)
            sock.setsockopt(zmq.RCVHWM, 100000)
            sock.connect(self.workers[w])
            peer.backends[w] = sock
            self.socks[sock] = (peer, w)
            self.poller.register(sock, zmq.POLLIN)
            if peer.hello is not None:  # a later worker: say the client's hello there too
                sock.send_multipart(peer.hello)
                peer.swallow_welcome.add(w)
        return sock

    def _send(self, peer: Peer, w: int, payload: list) -> None:
        self._backend(peer, w).send_multipart(payload, copy=False)
        self.forwarded += 1

    def _home(self, peer: Peer) -> int:
        up = [w for w in range(len(self.workers)) if self.alive[w]]
        mine = [w for w in peer.backends if self.alive[w]]
        return min(mine) if mine else (up[0] if up else 0)

    def from_client(self, ident: bytes, payload: list) -> None:
        peer = self._peer(ident)
        if peer is None or not payload:
            return
        peer.last_seen = time.monotonic()
        head = read_header(payload[0])
        if not any(self.alive):  # nothing to forward to: refuse what can be answered, drop the rest
            if head is not None and _str(head, "type") != "heartbeat":
                self._refuse(peer, head, ErrorCode.OVERLOADED, "no worker behind this broker is up; retry later",
                             retry_after_ms=NO_WORKER_RETRY_MS)
            return
        if head is None:
            self._send(peer, self._home(peer), payload)
            return
        mtype, sid, msg_id = _str(head, "type"), _str(head, "stream"), _str(head, "msg_id")
        if mtype == "hello" and peer.hello is None:
            self._send(peer, self._home(peer), payload)  # before it is kept, so that it goes once
            peer.hello, peer.hello_id = [bytes(frame_view(f)) for f in payload], msg_id
        elif mtype == "open_stream" and sid is not None:
            if sid in self.owner:
                self._refuse(peer, head, ErrorCode.STREAM_EXISTS,
                             f"stream {sid!r} is already open behind this broker; choose another stream id")
                return
            up = [i for i in range(len(self.workers)) if self.alive[i]]
            if not up:
                self._refuse(peer, head, ErrorCode.OVERLOADED, "no worker behind this broker is up; retry later",
                             retry_after_ms=NO_WORKER_RETRY_MS)
                return
            w = min(up, key=lambda i: (self.load[i], i))
            self.owner[sid] = (ident, w)
            self.load[w] += 1
            if msg_id is not None:
                self.opening[(ident, msg_id)] = sid
            self._send(peer, w, payload)
        elif sid is not None and self.owner.get(sid, (None,))[0] == ident:
            self._send(peer, self.owner[sid][1], payload)
        elif sid is None and mtype in FANNED_TYPES and len(peer.backends) > 1:
            if msg_id is not None:
                peer.fanned[msg_id] = [set(peer.backends), [], head]
            frames = [bytes(frame_view(f)) for f in payload]
            for w in list(peer.backends):
                self._send(peer, w, frames)
        else:  # unknown stream, a second hello, anything else: the home worker answers
            self._send(peer, self._home(peer), payload)

    def _refuse(self, peer: Peer, head: dict, code: ErrorCode, text: str, **fields: Any) -> None:
        seq = head.get("seq") if type(head.get("seq")) is int else None
        exc = ProtocolError(code, text, seq, stream=_str(head, "stream"), msg_id=_str(head, "msg_id"))
        self._error(peer, dataclasses.replace(error_from(exc, seq=0, ts=self.clock()), **fields))

    def _error(self, peer: Peer, err: m.Error) -> None:
        """One of the broker's own errors to the client, in the version its connection negotiated."""
        self._to_client(peer, encode(m.for_version(err, peer.protocol)))

    # ------------------------------------------------------------------------------ worker side

    def _to_client(self, peer: Peer, payload: list, head: dict | None = None) -> None:
        """Send ``payload`` to the client with the next seq of its connection in the header."""
        head = read_header(payload[0]) if head is None else head
        if head is None:
            return
        head["seq"] = peer.next_seq
        peer.next_seq += 1
        self.front.send_multipart([peer.ident, msgpack.packb(head, use_bin_type=True), *payload[1:]], copy=False)

    def _release(self, sid: str | None, ident: bytes) -> None:
        if sid is not None and self.owner.get(sid, (None,))[0] == ident:
            _, w = self.owner.pop(sid)
            self.load[w] -= 1

    def from_worker(self, peer: Peer, w: int, payload: list) -> None:
        head = read_header(payload[0]) if payload else None
        if head is None:
            return
        mtype, sid, reply_to = _str(head, "type"), _str(head, "stream"), _str(head, "reply_to")
        if mtype == "welcome":
            if w in peer.swallow_welcome:
                peer.swallow_welcome.discard(w)
                return
            payload = self._welcome(peer, payload)
        elif mtype == "heartbeat" and reply_to is None:
            return  # the worker probing its connection to the broker; the client ignores these anyway
        elif mtype == "error" and w in peer.swallow_welcome and reply_to == peer.hello_id:
            peer.swallow_welcome.discard(w)  # the replayed hello was refused: the client already knows
            return
        if reply_to is not None and (peer.ident, reply_to) in self.opening:
            opened = self.opening.pop((peer.ident, reply_to))
            if mtype != "stream_opened":
                self._release(opened, peer.ident)
        if mtype == "closed":
            self._release(sid, peer.ident)
        if reply_to is not None and reply_to in peer.fanned:
            left = peer.fanned[reply_to]
            left[0].discard(w)
            left[1].append(payload)
            if left[0]:
                return
            del peer.fanned[reply_to]
            payload = self._merge(left[1])
            head = None
        self._to_client(peer, payload, head)

    def _welcome(self, peer: Peer, payload: list) -> list:
        """The worker's welcome with the broker's XPUB as ``pub_endpoint`` (none without an XPUB); notes
        the version it negotiated."""
        try:
            content = msgpack.unpackb(frame_view(payload[1]), raw=False, strict_map_key=True)
        except Exception:  # not ours to answer: the client's codec says what is wrong
            return payload
        if type(content) is dict and type(content.get("protocol")) is str:
            peer.protocol = content["protocol"]
        if type(content) is not dict or content.get("pub_endpoint") == self.pub_endpoint:
            return payload
        content.pop("pub_endpoint", None)
        if self.pub_endpoint is not None:
            content["pub_endpoint"] = self.pub_endpoint
        return [payload[0], msgpack.packb(content, use_bin_type=True), *payload[2:]]

    @staticmethod
    def _merge(replies: list[list]) -> list:
        """One answer from the answers of every worker: ``stats_reply``s merged (streams listed together,
        ``open_streams`` summed, the longest uptime); otherwise the first answer."""
        try:
            msgs = [decode(r, LIMIT_CEILINGS, accept=m.SERVER_TYPES) for r in replies]
        except ProtocolError:
            return replies[0]
        stats = [x for x in msgs if isinstance(x, m.StatsReply)]
        if len(stats) != len(msgs):
            return replies[0]
        merged = dataclasses.replace(stats[0], uptime_s=max(s.uptime_s for s in stats),
                                     open_streams=sum(s.open_streams for s in stats),
                                     streams=tuple(x for s in stats for x in s.streams))
        return encode(merged)

    # ------------------------------------------------------------------------------ loop

    def step(self, timeout_ms: int = 50) -> None:
        events = dict(self.poller.poll(timeout_ms))
        if self.front in events:
            while True:
                try:
                    frames = self.front.recv_multipart(zmq.NOBLOCK, copy=False)
                except zmq.Again:
                    break
                self.from_client(frames[0].bytes, frames[1:])
        for sock, (peer, w) in list(self.socks.items()):
            if sock in events:
                while True:
                    try:
                        payload = sock.recv_multipart(zmq.NOBLOCK, copy=False)
                    except zmq.Again:
                        break
                    self.from_worker(peer, w, payload)
        for src, dst in ((self.xsub, self.xpub), (self.xpub, self.xsub)):  # frames down, subscriptions up
            if src is not None and src in events:
                while True:
                    try:
                        frames = src.recv_multipart(zmq.NOBLOCK, copy=False)
                    except zmq.Again:
                        break
                    dst.send_multipart(frames, copy=False)
        self._check_workers()
        now = time.monotonic()
        if now >= self.next_sweep:
            self.next_sweep = now + 1.0
            self.sweep(now)

    def _check_workers(self) -> None:
        """Follow each worker's connection: a drop loses its streams, a new handshake brings it back."""
        for w, (_, drain) in enumerate(self.watch):
            for event in drain.take():
                if event == zmq.EVENT_DISCONNECTED and self.alive[w]:
                    self.lose(w)
                elif event == zmq.EVENT_HANDSHAKE_SUCCEEDED and not self.alive[w]:
                    self.alive[w] = True

    def lose(self, w: int) -> None:
        """Worker ``w`` is gone: ``stream_lost`` for each of its streams (open or opening), its
        connections closed, its share of fanned requests no longer awaited."""
        self.alive[w] = False
        for sid, (ident, ww) in list(self.owner.items()):
            if ww != w:
                continue
            self._release(sid, ident)
            peer = self.peers.get(ident)
            opening = [mid for (i, mid), s in self.opening.items() if i == ident and s == sid]
            for mid in opening:
                del self.opening[(ident, mid)]
            if peer is not None:
                self._error(peer, m.Error(
                    code=ErrorCode.STREAM_LOST.value, fatal=True, stream=sid, reply_to=opening[0] if opening else None,
                    message=f"the worker serving stream {sid!r} stopped; open it again to go on (the id is free)",
                    seq=0, ts=self.clock()))
        self.load[w] = 0
        for peer in self.peers.values():
            sock = peer.backends.pop(w, None)
            if sock is not None:
                self.poller.unregister(sock)
                del self.socks[sock]
                sock.close(linger=0)
            peer.swallow_welcome.discard(w)
            for msg_id, left in list(peer.fanned.items()):
                if w in left[0]:
                    left[0].discard(w)
                    if not left[0]:
                        del peer.fanned[msg_id]
                        if left[1]:  # the live workers' answers
                            self._to_client(peer, self._merge(left[1]))
                        else:  # every worker it went to stopped: answered here rather than left to time out
                            self._refuse(peer, left[2], ErrorCode.OVERLOADED, "every worker this request went to "
                                         "stopped before answering; retry later", retry_after_ms=NO_WORKER_RETRY_MS)

    def sweep(self, now: float) -> None:
        """Forget the clients silent for ``peer_idle_s`` (a live client heartbeats): close their worker
        connections (the workers free their streams, reason ``disconnect``) and release their stream ids."""
        for ident, peer in list(self.peers.items()):
            if now - peer.last_seen <= self.peer_idle_s:
                continue
            for sock in peer.backends.values():
                self.poller.unregister(sock)
                del self.socks[sock]
                sock.close(linger=0)
            for sid, (owner, _) in list(self.owner.items()):
                if owner == ident:
                    self._release(sid, ident)
            for key in [k for k in self.opening if k[0] == ident]:
                del self.opening[key]
            del self.peers[ident]

    def finish(self) -> None:
        self.step(0)

    def close(self) -> None:
        for sock, drain in self.watch:
            drain.close()
            sock.close(linger=0)
        for sock in [self.front, self.xpub, self.xsub, *self.socks]:
            if sock is not None and not sock.closed:
                sock.close(linger=1000)
