"""Live frames from a worker: a PUB-fed frame source, and a controller that owns a stream and feeds it.

:class:`PubSource` is a :class:`~morphostyle.viewer.source.FrameSource` fed by the worker's PUB
socket: a SUB connection (one stream's topic, or all streams, locking onto the first stream seen)
whose ``frames`` messages (``protocol.codec.decode_pub``) become one :class:`ViewFrame` per output
frame, ended by the stream's ``closed`` or a fatal ``error``. Streams belong to the connection that
opened them (``protocol/SPEC.md`` section 2): only it may send ``window``, ``set_*`` or ``close``, so a
viewer can only *control* a stream it opened itself. :class:`StreamController` is that owner: a DEALER
connection that says ``hello``, opens a stream of canonical 20 fps positions (the procedural performer
or a converted BVH), sends its windows on the source clock from a feeder thread (or as fast as
possible), and turns key actions into ``set_style`` / ``set_body`` / ``set_alpha`` on the same
connection. When a controller is attached, the source draws the input pose each output frame answers
(``source_frame``) beside the stylised output, and measures end-to-end latency from the send time of
that input frame. A watch-only viewer (no controller) draws the output alone. :class:`Timeline` keeps
the style, body and alpha in force per output frame (from acks' ``effective_frame``) for the labels and
the overlay (``viewer/timeline.py``). The controller's connection is the protocol's ``Client``
(``protocol/client.py``); only ``protocol`` and ``motion`` are used: no runtime, no model.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
import zmq

from morphostyle.errors import ConfigError, MorphoStyleError
from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client, ClientError
from morphostyle.protocol.codec import decode_pub, pub_topic
from morphostyle.protocol.constants import ALPHA_MAX
from morphostyle.protocol.errors import ProtocolError
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.protocol.playout import Playout, PlayoutConfig
from morphostyle.viewer.scene import PALETTE, Actor, Overlay, ViewFrame
from morphostyle.viewer.timeline import InputLog, Timeline

INPUT_COLOR = PALETTE[0]  # blue
OUTPUT_COLOR = PALETTE[1]  # orange
KEY_HELP = "S/A style  B/V body  +/- alpha  space pause  R camera"


@dataclass(frozen=True)
class LiveConfig:
    """A live session: where the worker is, the stream to open (when controlling) and how to lay it out."""

    pub: str = "tcp://127.0.0.1:5556"  # the worker's PUB endpoint
    control: str | None = None  # the worker's ROUTER endpoint; None: watch only (no stream of our own)
    stream: str | None = None  # stream id to open (control) or to watch (None: the first one seen)
    style: str = "elderly"  # style preset
    body: str = "child"  # body preset, or a description ("a 190 cm tall heavy man")
    alpha: float = 0.8  # stylisation strength in [0, 2]
    mode: str = "stream"  # stream (low latency) | chunk (the paper's 196-frame chunks, 9.8 s latency)
    hop: int = 10  # stream mode: output frames per model window
    lookahead: int = 10  # stream mode: future frames each window sees
    window: int = 5  # source frames per window message
    rate: str = "native"  # native: windows on the source clock | max: back to back
    spacing: float = 1.4  # metres between the input and the output figure
    crossfade: int = 16  # output frames over which a key's change is blended in
    timeout: float = 30.0  # seconds to wait for replies and for the subscription
    sub_buffer: int = 64  # frames messages kept when the viewer falls behind; older ones are dropped


def _sid() -> str:
    return f"live-{os.getpid()}-{int(time.time() * 1000) % 100000}"


def _name(ident: str | None) -> str:
    """``preset:elderly`` -> ``elderly``; other ids are cut short."""
    if not ident:
        return "?"
    return ident.split(":", 1)[1] if ident.startswith("preset:") else ident[:16]


class StreamController:
    """Owns one stream on the worker's ROUTER (see the module docstring); the feeder runs in a thread.

    ``open()`` says hello and opens the stream (errors such as ``unknown_preset`` raise
    :class:`~morphostyle.errors.MorphoStyleError` with the worker's presets); ``start(poses)`` feeds
    the poses (an iterable of (22, 3) canonical positions at 20 fps, endless or not; a finite one is
    closed with a flush at its end); ``set_style`` / ``set_body`` / ``set_alpha`` / ``next_style`` ...
    queue a change for the feeder thread to send (sockets stay on one thread); ``stop()`` closes.
    The connection is a :class:`~morphostyle.protocol.client.Client`."""

    FPS = 20.0

    def __init__(self, config: LiveConfig, timeline: Timeline | None = None, inputs: InputLog | None = None,
                 context: zmq.Context | None = None) -> None:
        if config.control is None:
            raise ConfigError("a stream controller needs the worker's ROUTER endpoint (--control)")
        self.config = config
        self.stream = config.stream or _sid()
        self.timeline = timeline or Timeline(config.style, config.body, config.alpha)
        self.inputs = inputs or InputLog()
        self.style, self.body, self.alpha = config.style, config.body, float(config.alpha)
        self.paused = False
        self.message: str | None = None  # the last error reply, for the overlay
        self.welcome: m.Welcome | None = None
        self.opened: m.StreamOpened | None = None
        self.sent_frames = 0
        self.finished = threading.Event()  # the feeder thread ended
        self.close_sent = False
        self._pending: dict[str, tuple[str, object]] = {}
        self._commands: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.client = Client(config.control, context=context, name="morphostyle-view 0.1", timeout=config.timeout,
                             hello=False, linger_ms=500, id_prefix="v")

    # ------------------------------------------------------------------ set-up (caller's thread)
    def _request(self, msg: m.Message, reply: type[m.Message]) -> m.Message:
        try:
            return self.client.request(msg, reply)
        except TimeoutError:
            raise MorphoStyleError(f"the worker at {self.config.control} did not answer {msg.TYPE} within "
                                   f"{self.config.timeout:g} s", hint="is 'morphostyle serve' running there?") from None

    def open(self) -> m.StreamOpened:
        """Hello, then open the stream with the config's style, body and alpha."""
        c, client = self.config, self.client
        try:
            welcome = self._request(client.hello_msg(), m.Welcome)
        except ClientError as err:
            raise MorphoStyleError(f"the worker refused hello: {err.error.message}") from None
        self.welcome = client.welcome = welcome
        if c.style not in welcome.style_presets:
            raise ConfigError(f"unknown style preset {c.style!r}",
                              hint=f"style presets: {', '.join(welcome.style_presets)}")
        if not 0.0 <= c.alpha <= ALPHA_MAX:
            raise ConfigError(f"alpha {c.alpha} is outside [0, {ALPHA_MAX:g}]")
        stream_kw = {"hop": c.hop, "lookahead": c.lookahead} if c.mode == "stream" else {}
        msg = client.open_msg(self.stream, fps=self.FPS, target=target_of(c.body, welcome.body_presets),
                              style=c.style, alpha=float(c.alpha), mode=c.mode, **stream_kw)
        try:
            reply = self._request(msg, m.StreamOpened)
        except ClientError as err:
            hint = None
            if err.code == "unknown_preset":
                hint = (f"style presets: {', '.join(welcome.style_presets)}; "
                        f"body presets: {', '.join(welcome.body_presets)}")
            raise ConfigError(f"the worker refused the stream: {err.code}: {err.error.message}", hint=hint) from None
        self.opened = reply
        self.timeline.set(0, style=_name(reply.style_id), body=c.body, alpha=float(c.alpha))
        return reply

    def probe(self) -> None:
        """Send a no-op ``set_alpha`` (the same alpha, no crossfade) whose ack also goes out on PUB:
        a subscriber that sees it knows its subscription is live (ZeroMQ drops PUB messages sent
        before a SUB's subscription arrives). Call before ``start``."""
        try:
            self._request(self.client.set_alpha_msg(self.stream, self.alpha, crossfade=0), m.Ack)
        except ClientError as err:
            raise MorphoStyleError(f"probe failed: {err.code}: {err.error.message}") from None

    # ------------------------------------------------------------------ key actions (any thread)
    def set_style(self, name: str) -> None:
        self._commands.put(("style", name))

    def set_body(self, name: str) -> None:
        self._commands.put(("body", name))

    def set_alpha(self, alpha: float) -> None:
        self._commands.put(("alpha", float(np.clip(alpha, 0.0, ALPHA_MAX))))

    def _cycle(self, options: tuple[str, ...], current: str, step: int) -> str:
        if not options:
            return current
        i = options.index(current) if current in options else -1
        return options[(i + step) % len(options)]

    def next_style(self, step: int = 1) -> str:
        self.style = self._cycle(self.welcome.style_presets if self.welcome else (), self.style, step)
        self.set_style(self.style)
        return self.style

    def next_body(self, step: int = 1) -> str:
        self.body = self._cycle(self.welcome.body_presets if self.welcome else (), self.body, step)
        self.set_body(self.body)
        return self.body

    def add_alpha(self, delta: float) -> float:
        self.alpha = float(np.clip(round(self.alpha + delta, 2), 0.0, ALPHA_MAX))
        self.set_alpha(self.alpha)
        return self.alpha

    # ------------------------------------------------------------------ the feeder thread
    def start(self, poses: Iterable[np.ndarray]) -> StreamController:
        self._thread = threading.Thread(target=self._feed, args=(iter(poses),), name="morphostyle-feed", daemon=True)
        self._thread.start()
        return self

    def _command(self, kind: str, value: object) -> None:
        fade, client = self.config.crossfade, self.client
        if kind == "style":
            msg: m.Message = client.set_style_msg(self.stream, str(value), crossfade=fade)
        elif kind == "body":
            presets = self.welcome.body_presets if self.welcome else ()
            msg = client.set_body_msg(self.stream, target_of(str(value), presets), crossfade=fade)
        else:
            msg = client.set_alpha_msg(self.stream, float(value), crossfade=fade)
        self._pending[msg.msg_id] = (kind, value)  # type: ignore[index]
        client.send(msg)

    def _drain(self) -> None:
        while True:
            try:
                got = self.client.recv(0)
            except ProtocolError as exc:  # never expected from our worker; shown, not fatal
                self.message = f"bad reply: {exc.code.value}"
                continue
            if got is None:
                return
            if isinstance(got, m.Ack) and got.reply_to in self._pending:
                kind, value = self._pending.pop(got.reply_to)
                self.timeline.set(got.effective_frame, **{kind: value})
                self.message = None
            elif isinstance(got, m.Error):
                self._pending.pop(got.reply_to or "", None)
                self.message = f"{got.code}: {got.message}"[:90]

    def _feed(self, poses: Iterator[np.ndarray]) -> None:
        c = self.config
        hb = (self.welcome.heartbeat_s if self.welcome else 5.0) / 2.0
        last_sent = time.monotonic()
        clock0 = time.monotonic()
        try:
            while not self._stop.is_set():
                while not self._commands.empty():
                    self._command(*self._commands.get_nowait())
                    last_sent = time.monotonic()
                self._drain()
                if self.paused:
                    if time.monotonic() - last_sent > hb:
                        self.client.heartbeat()
                        last_sent = time.monotonic()
                    time.sleep(0.02)
                    clock0 = time.monotonic() - self.sent_frames / self.FPS  # resume on the clock, no burst
                    continue
                block = list(itertools.islice(poses, c.window))
                if not block:
                    self.client.close_stream(self.stream, flush=True)
                    self.close_sent = True
                    break
                if c.rate == "native":
                    due = clock0 + (self.sent_frames + len(block) - 1) / self.FPS
                    while (wait := due - time.monotonic()) > 0 and not self._stop.is_set():
                        time.sleep(min(wait, 0.02))
                        while not self._commands.empty():
                            self._command(*self._commands.get_nowait())
                    if self._stop.is_set():
                        break
                arr = np.ascontiguousarray(np.stack(block), np.float32)
                self.inputs.add(self.sent_frames, arr, time.time())
                self.client.send_window(self.stream, first_frame=self.sent_frames, positions=arr)
                self.sent_frames += len(block)
                last_sent = time.monotonic()
            # keep answering (acks of late key presses) until told to stop
            while not self._stop.is_set():
                self._drain()
                time.sleep(0.02)
        finally:
            self.finished.set()

    def stop(self, close: bool = True) -> None:
        """Stop the feeder; close the stream (without flush) if it is still open; close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if close and not self.close_sent and self.opened is not None:
            try:
                self.client.close_stream(self.stream, flush=False)
                self.close_sent = True
            except zmq.ZMQError:
                pass
        self.client.close()


def target_of(body: str, presets: tuple[str, ...]) -> m.Target:
    """A body preset, or a free-text description (it has a space); a single unknown word is an error."""
    if body in presets:
        return m.Target(kind="preset", name=body)
    if " " in body.strip():
        return m.Target(kind="text", text=body)
    raise ConfigError(f"unknown body preset {body!r}", hint=f"body presets: {', '.join(presets)}; "
                      "or describe a body in words, e.g. 'a 190 cm tall heavy man'")


class PubSource:
    """Frames of one stream from the worker's PUB socket (see the module docstring); live: ``num_frames`` None.

    With ``inputs`` (the controller's :class:`InputLog`), each frame shows the input pose the output
    answers on the left and the output on the right; without, the output alone. ``display_fps`` is
    set by the drawing loop and shown in the overlay (``compact``: only style, body, alpha, fps and
    latency, for small clips); ``stop()`` ends the iteration from any thread. A viewer that falls
    behind keeps the latest ``config.sub_buffer`` frames messages and drops older ones (counted in
    ``frames_dropped``; ``closed``, errors and acks are always kept): ZMQ_CONFLATE does not work with
    multipart messages, so the SUB is drained into a bounded buffer on every receive."""

    num_frames: int | None = None

    def __init__(self, config: LiveConfig, stream: str | None = None, inputs: InputLog | None = None,
                 timeline: Timeline | None = None, controller: StreamController | None = None,
                 context: zmq.Context | None = None, title: str = "MorphoStyle live",
                 input_label: str = "input", compact: bool = False) -> None:
        self.config = config
        self.compact = compact  # a short overlay (style, body, alpha, fps, latency) for small clips
        self.fps = 20.0
        self.stream = stream if stream is not None else config.stream
        self.inputs = inputs
        self.timeline = timeline or Timeline()
        self.controller = controller
        self.title = title
        self.input_label = input_label
        self.display_fps: float | None = None
        self.frames_seen = 0
        self.latencies: deque[float] = deque(maxlen=400)
        self.closed: m.Closed | None = None
        self.error: m.Error | None = None
        self._arrivals: deque[tuple[float, int]] = deque(maxlen=64)
        self._stop = threading.Event()
        self._sock_lock = threading.Lock()
        self.sock = (context or zmq.Context.instance()).socket(zmq.SUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.RCVHWM, self.rcvhwm)
        self.sock.setsockopt(zmq.SUBSCRIBE, pub_topic(self.stream) if self.stream else b"")
        self.sock.connect(config.pub)
        self._early: deque[m.Message] = deque()
        self._latest: deque[m.Message] = deque()  # received, not yet iterated: at most sub_buffer frames
        self._latest_frames = 0  # frames messages in _latest
        self.frames_dropped = 0  # output frames dropped because the viewer fell behind (oldest first)

    # ------------------------------------------------------------------ receiving
    @property
    def rcvhwm(self) -> int:
        """Messages ZeroMQ queues for this SUB while nobody reads (the PUB drops the newest beyond)."""
        return max(256, 4 * self.config.sub_buffer)

    def _keep(self, msg: m.Message) -> None:
        """Queue ``msg``; past ``sub_buffer`` frames messages the oldest one is dropped (meta messages stay)."""
        buf = self._latest
        if isinstance(msg, m.Frames):
            if self._latest_frames >= max(1, self.config.sub_buffer):
                for i, old in enumerate(buf):
                    if isinstance(old, m.Frames):
                        del buf[i]
                        self._latest_frames -= 1
                        self.frames_dropped += len(old.frame_index)
                        break
            self._latest_frames += 1
        buf.append(msg)

    def _pull(self) -> None:
        """Everything ZeroMQ holds now (at most ``rcvhwm`` messages), decoded into the bounded buffer."""
        for _ in range(self.rcvhwm):
            try:
                raw = self.sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            try:
                self._keep(decode_pub(raw, LIMIT_CEILINGS))
            except ProtocolError:
                continue  # not ours to answer (a SUB cannot reply); a malformed copy is skipped

    def _recv(self, timeout: float) -> m.Message | None:
        if self._early:
            return self._early.popleft()
        with self._sock_lock:  # close() from another thread waits for a poll in progress
            if self.sock.closed:
                return None
            self._pull()
            if not self._latest and self.sock.poll(int(timeout * 1000)):
                self._pull()
        if not self._latest:
            return None
        msg = self._latest.popleft()
        if isinstance(msg, m.Frames):
            self._latest_frames -= 1
        return msg

    def sync(self, controller: StreamController, timeout: float | None = None) -> None:
        """Wait until this subscription is live: probe until the probe's ack comes in on PUB."""
        deadline = time.monotonic() + (timeout or self.config.timeout)
        early: list[m.Message] = []
        try:
            while time.monotonic() < deadline:
                controller.probe()
                t_end = time.monotonic() + 0.25
                while (left := t_end - time.monotonic()) > 0:
                    msg = self._recv(left)
                    if msg is None:
                        continue
                    if isinstance(msg, m.Ack) and msg.stream == controller.stream:
                        return
                    early.append(msg)  # e.g. stream_opened: kept for the iteration
        finally:
            self._early.extend(early)
        raise MorphoStyleError(f"no message on {self.config.pub} within {timeout or self.config.timeout:g} s",
                               hint="is the worker's PUB socket bound there (welcome.pub_endpoint)?")

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Stop and close the socket (safe while another thread iterates: it ends at its next poll)."""
        self._stop.set()
        with self._sock_lock:
            self.sock.close(linger=0)

    # ------------------------------------------------------------------ frames
    def rate(self) -> float | None:
        """Output frames per second received over the last few seconds."""
        a = self._arrivals
        if len(a) < 2 or a[-1][0] - a[0][0] < 0.5:
            return None
        return (a[-1][1] - a[0][1]) / (a[-1][0] - a[0][0])

    def _on_meta(self, msg: m.Message) -> None:
        if isinstance(msg, m.StreamOpened):
            self.fps = float(msg.fps)
            if self.controller is None:
                self.timeline.set(0, style=_name(msg.style_id), body=_name(msg.body_id))
        elif isinstance(msg, m.Ack) and self.controller is None:
            fields = {}
            if msg.style_id:
                fields["style"] = _name(msg.style_id)
            if msg.body_id:
                fields["body"] = _name(msg.body_id)
            if fields:
                self.timeline.set(msg.effective_frame, **fields)

    def overlay(self, frame: int, latency: float | None, model_ms: float | None) -> Overlay:
        p = self.timeline.at(frame)
        alpha = p.get("alpha")
        extra: dict[str, str] = {}
        if not self.compact:
            rate = self.rate()
            if rate is not None:
                extra["frames/s in"] = f"{rate:.1f}"
            if model_ms is not None:
                extra["model"] = f"{model_ms:.0f} ms/batch"
            extra["stream"] = f"{self.stream} frame {frame}"
            if self.controller is not None:
                extra["keys"] = KEY_HELP
        message = self.controller.message if self.controller is not None else None
        return Overlay.status(style=str(p.get("style", "?")), body=str(p.get("body", "?")),
                              alpha=float(alpha) if isinstance(alpha, float | int) else None,
                              fps=self.display_fps, latency_ms=None if latency is None else latency * 1000.0,
                              title=self.title, message=message, **extra)

    @staticmethod
    def wire_latency(msg: m.Frames, now: float) -> float | None:
        """A frames message's latency from its timings (worker receive -> send, then the wire to ``now``)."""
        t = msg.timings
        return (t["send"] - t["recv"]) + max(now - msg.ts, 0.0) if "send" in t and "recv" in t else None

    def _view(self, msg: m.Frames, k: int, now: float) -> ViewFrame:
        t = msg.timings
        sent = self.wire_latency(msg, now)
        model_ms = (t["end"] - t["start"]) * 1000.0 if "end" in t and "start" in t else None
        return self._frame(msg.positions[k], int(msg.frame_index[k]), int(msg.source_frame[k]), now, sent, model_ms)

    def _frame(self, positions: np.ndarray, f: int, source_frame: int | None, now: float,
               latency: float | None = None, model_ms: float | None = None) -> ViewFrame:
        """The ViewFrame of output frame ``f`` (positions (22, 3)), beside the input frame it answers.
        With the controller's input log the latency is from that input frame's send time to ``now``
        (wall clock); ``latency`` is the fallback for a watch-only viewer."""
        half = np.array([self.config.spacing / 2.0, 0.0, 0.0], np.float32)
        p = self.timeline.at(f)
        out_label = f"{p.get('style', '?')} / {p.get('body', '?')}"
        if isinstance(p.get("alpha"), float | int):
            out_label += f" / alpha {float(p['alpha']):.2f}"
        actors = [Actor(np.asarray(positions, np.float32) + half, out_label, OUTPUT_COLOR)]
        if self.inputs is not None:
            got = self.inputs.get(source_frame) if source_frame is not None else None
            latency = None
            if got is not None:
                actors.insert(0, Actor(got[0] - half, self.input_label, INPUT_COLOR))
                latency = now - got[1]
        if latency is not None:
            self.latencies.append(latency)
        return ViewFrame(tuple(actors), self.overlay(f, latency, model_ms), f, f / self.fps)

    def messages(self) -> Iterator[m.Frames]:
        """This stream's ``frames`` messages as they arrive (meta messages are taken in on the way); ends
        with the stream's ``closed``, a fatal error, or ``stop()``."""
        while not self._stop.is_set():
            msg = self._recv(0.1)
            if msg is None or self._stop.is_set():
                continue
            if self.stream is None:
                self.stream = msg.stream  # lock onto the first stream seen
                self.sock.setsockopt(zmq.UNSUBSCRIBE, b"")
                self.sock.setsockopt(zmq.SUBSCRIBE, pub_topic(msg.stream))
            if msg.stream != self.stream:
                continue
            if isinstance(msg, m.Frames):
                self.frames_seen += len(msg.frame_index)
                self._arrivals.append((time.monotonic(), self.frames_seen))
                yield msg
            elif isinstance(msg, m.Closed):
                self.closed = msg
                return
            elif isinstance(msg, m.Error):
                if self.controller is not None and self.controller.message is None:
                    self.controller.message = f"{msg.code}: {msg.message}"[:90]
                if msg.fatal:
                    self.error = msg
                    return
            else:
                self._on_meta(msg)

    def __iter__(self) -> Iterator[ViewFrame]:
        """One ViewFrame per output frame, as they arrive (unpaced: ``PacedSource`` plays them on a clock)."""
        for msg in self.messages():
            now = time.time()
            for k in range(len(msg.frame_index)):
                yield self._view(msg, k, now)
                if self._stop.is_set():
                    return

    def latency_summary(self) -> dict[str, float]:
        lat = np.asarray(self.latencies, np.float64)
        if lat.size == 0:
            return {}
        return {"p50_ms": float(np.percentile(lat, 50) * 1000), "p99_ms": float(np.percentile(lat, 99) * 1000)}


class PacedSource:
    """A :class:`PubSource` played on a steady clock: the stream's frames go through the protocol's jitter
    buffer (``protocol.playout.Playout``, the one the VMC bridge uses), and ``sample(now)`` gives the pose
    due at display time ``now`` (``time.monotonic``), interpolated between the two frames around it,
    never in bursts. A reader thread receives; the display loop samples (``viewer.window.play_paced``).
    ``stats()`` reports the delay the buffer adds (median, largest), underruns and clock jumps."""

    def __init__(self, source: PubSource, config: PlayoutConfig | None = None) -> None:
        self.source = source
        self.playout = Playout(config or PlayoutConfig(rate=60.0))
        self._answers: dict[int, tuple[int, float | None]] = {}  # output frame -> (source frame it answers,
        # its wire latency from the frames message's timings: what a watch-only viewer shows)
        self._shown = -1  # the output frame last sampled: a frame's latency is recorded once
        self._lock = threading.Lock()
        self.finished = threading.Event()  # the reader ended (closed, fatal error, stop)
        self._thread = threading.Thread(target=self._read, name="morphostyle-paced", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for msg in self.source.messages():
                wire = self.source.wire_latency(msg, time.time())
                with self._lock:
                    if self.playout.anchor is None and self.playout.cfg.fps != self.source.fps:
                        self.playout = Playout(dataclasses.replace(self.playout.cfg, fps=self.source.fps))
                    self.playout.push(msg, time.monotonic())
                    idx, src = np.asarray(msg.frame_index).tolist(), np.asarray(msg.source_frame).tolist()
                    self._answers.update((f, (sf, wire)) for f, sf in zip(idx, src, strict=True))
                    while len(self._answers) > 4 * self.playout.cfg.max_frames:
                        self._answers.pop(next(iter(self._answers)))
        finally:
            with self._lock:
                self.playout.end()
            self.finished.set()

    def sample(self, now: float) -> ViewFrame | None:
        """The frame due at ``now`` (None before the first one is due)."""
        with self._lock:
            pose = self.playout.sample(now)
            if pose is None:
                return None
            f = int(np.floor(pose.frame + 1e-9))
            source_frame, wire = self._answers.get(f, (None, None))
            new = f != self._shown
            self._shown = f
        before = len(self.source.latencies)
        frame = self.source._frame(pose.positions, f, source_frame, time.time(), wire)
        if not new and len(self.source.latencies) > before:  # shown again: counted when it first was
            self.source.latencies.pop()
        return frame

    def done(self, now: float) -> bool:
        """Every frame of an ended stream has been played (or nothing will ever come)."""
        with self._lock:
            return self.finished.is_set() and (self.playout.done(now) or self.playout.anchor is None)

    def stats(self) -> dict:
        with self._lock:
            return self.playout.stats()
