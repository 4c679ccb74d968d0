"""Settings of the streaming worker (``morphostyle serve``), as one frozen dataclass.

``WorkerConfig`` gathers every knob of the worker: where it binds (127.0.0.1 only by default), the
protocol ``Limits`` it declares in ``welcome`` and enforces before allocating, the worker's own
bounds on what a peer may make it hold (buffered frames, pending model windows, cached style and
body ids), the batching and caching switches the benchmark's naive baseline turns off, the chunk
mode's overlap and the default crossfade of ``set_style`` / ``set_body`` / ``set_alpha``, and the
liveness timing. Every default is commented; ``docs/runtime.md`` lists them with their reasons.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from morphostyle.canonical import CHUNK, STREAM_WINDOW
from morphostyle.errors import ConfigError
from morphostyle.protocol.limits import Limits

DEFAULT_BIND = "tcp://127.0.0.1:5555"
DEFAULT_PUB = "tcp://127.0.0.1:5556"


@dataclass(frozen=True)
class WorkerConfig:
    """Everything the worker needs to know besides its model and its clock."""

    bind: str = DEFAULT_BIND  # ROUTER endpoint (clients connect a DEALER)
    pub: str | None = DEFAULT_PUB  # PUB endpoint (viewers, recorders, VMC bridge); None: no PUB socket
    limits: Limits = field(default_factory=Limits)  # declared in welcome, enforced by the codec
    heartbeat_s: float = 5.0  # clients send a heartbeat at least this often; silent 3x this long: closed
    idle_factor: float = 3.0  # a connection silent for idle_factor * heartbeat_s loses its streams
    max_queue_frames: int = 4096  # canonical frames a stream may buffer unanswered (about 200 s); more: overloaded
    max_pending_windows: int = 256  # model windows waiting across all streams; more: overloaded
    max_batch: int = 32  # windows in one forward pass (1: no batching, the naive baseline)
    cache_styles: bool = True  # False: recompute a reference style code for every window (naive baseline)
    overlap: int = 32  # chunk mode: rows shared by consecutive 196-row windows, cross-faded (a multiple of 4)
    past_context: int = 64  # canonical frames before a window used for its feature extraction (not stylised)
    stream_window: int = STREAM_WINDOW  # stream mode: feature rows a window spans (at least hop + lookahead);
    #                                     the forward pass, the features and a live stream's cost per hop scale with it
    root: str = "source"  # where a stream's output root goes: "source" follows the performer, "model" integrates
    foot_lock: bool = True  # contact-aware foot locking and the floor (model/infer/windows.FinishConfig)
    still: bool = True  # the stillness filter: a joint the performer holds still is smoothed hard (FinishConfig.still)
    default_crossfade: int = 32  # output frames of a set_* crossfade when the client gives none
    max_messages_per_tick: int = 2000  # inbound messages drained before the model runs again (fairness)
    drain_budget_s: float = 0.005  # ... and at most this long (a flood of small messages cannot hold the loop)
    batch_budget_s: float = 0.04  # while a stream-mode stream is open: one batch's estimated seconds (model +
    #                               finishing), the sockets read between batches, so a live window waits about
    #                               one batch, not every waiting window (0, or chunk streams only: max_batch)
    batch_budget_live_s: float = 0.08  # ... while stream-mode windows fill the batch: a wave of live windows that
    #                                    arrived together runs as one batch up to this (splitting it only delays its
    #                                    last windows by a second forward pass); chunk windows keep to batch_budget_s
    tick_s: float = 0.002  # longest idle wait of the event loop between polls, seconds
    linger_ms: int = 1000  # socket linger at shutdown (bounded)
    sndhwm: int = 10000  # ZeroMQ send high-water mark per peer (messages)
    style_ids: int = 256  # style ids kept for Style(kind=cached) (LRU)
    body_ids: int = 64  # body ids kept (LRU)
    latency_samples: int = 1024  # latencies kept per stream for p50/p99
    server_name: str = "morphostyle-worker 0.1"
    # --- on a network (runtime/fairness.py, runtime/liveness.py, runtime/auth.py; docs/runtime.md "Security")
    max_pending_windows_per_conn: int = 64  # model windows waiting for one connection; more: overloaded
    max_queue_bytes_per_conn: int = 64 * 1024 * 1024  # input bytes one connection's streams may buffer
    reserve_streams: int = 8  # the last stream slots of max_open_streams ...
    reserved_share: int = 2  # ... are kept for connections holding fewer streams than this
    max_connections: int = 4096  # connections tracked; full: the idlest one without streams is evicted
    pub_hwm_frames: int = 4096  # output frames queued per PUB subscriber; beyond, its messages are dropped
    hard_max_message_bytes: int = 32 * 1024 * 1024  # larger frames: ZeroMQ drops the peer (too_large below)
    probe_s: float = 1.0  # worker -> client heartbeat at least this often to a silent connection (liveness)
    watch_disconnects: bool = True  # a transport disconnect frees the peer's streams at once (closed: disconnect)
    offload_threads: int = 1  # threads for text / reference encoding and body fitting (off the event loop)
    curve_secret: str | None = None  # the server's secret key file (``morphostyle keys``); None: no CURVE
    curve_allow: str | None = None  # folder of allowed client public key files (None with CURVE: any client)
    insecure: bool = False  # allow a non-loopback bind without CURVE (a warning is printed)

    def __post_init__(self) -> None:
        if self.overlap % 4 or not 0 <= self.overlap < 196:
            raise ConfigError(f"overlap {self.overlap} must be a multiple of 4 in [0, 196)")
        if self.max_batch < 1 or self.max_queue_frames < 196 or self.max_pending_windows < 1:
            raise ConfigError("max_batch >= 1, max_queue_frames >= 196 and max_pending_windows >= 1 are needed")
        if not 0 < self.heartbeat_s <= 3600 or self.idle_factor < 1:
            raise ConfigError("heartbeat_s must be in (0, 3600] and idle_factor >= 1")
        if not 8 <= self.stream_window <= CHUNK:
            raise ConfigError(f"stream_window must be in [8, {CHUNK}] feature rows, got {self.stream_window}")
        if not 0 <= self.default_crossfade <= CHUNK or self.past_context < 0:
            raise ConfigError("default_crossfade must be in [0, 196] and past_context >= 0")
        if self.max_pending_windows_per_conn < 1 or self.max_connections < 1 or self.pub_hwm_frames < 1:
            raise ConfigError("max_pending_windows_per_conn, max_connections and pub_hwm_frames must be >= 1")
        if self.hard_max_message_bytes < self.limits.max_message_bytes:
            raise ConfigError("hard_max_message_bytes must be >= limits.max_message_bytes")
        if not 0 < self.probe_s <= 3600 or self.offload_threads < 1:
            raise ConfigError("probe_s must be in (0, 3600] and offload_threads >= 1")
        if not (0 <= self.batch_budget_s <= 60 and 0 < self.drain_budget_s <= 60
                and self.batch_budget_s <= self.batch_budget_live_s <= 60):
            raise ConfigError("batch_budget_s must be in [0, 60], batch_budget_live_s in [batch_budget_s, 60] and "
                              "drain_budget_s in (0, 60] seconds")
