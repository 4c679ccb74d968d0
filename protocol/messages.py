"""The message catalogue of the MorphoStyle wire protocol (``SPEC.md`` 4-6).

Every message type of SPEC.md section 5 is a frozen dataclass here, and so is every nested struct of
section 6 (``Skeleton``, ``Source``, ``Target``, ``Style``, ``StreamStats``); each field's ``Spec``
(``protocol/fields.py``) says its wire type and range, and each type's ``validate`` adds its
cross-field rules. ``MESSAGE_TYPES`` / ``STRUCT_TYPES`` are the registries, ``CLIENT_TYPES`` /
``SERVER_TYPES`` what each side receives; ``same`` is deep equality. Every violation raises
``ProtocolError`` with its error code.
"""

from __future__ import annotations

import copy
from dataclasses import fields
from typing import Any

import numpy as np

from morphostyle.canonical import BETA_DIM
from morphostyle.protocol import constants as C
from morphostyle.protocol.errors import ErrorCode
from morphostyle.protocol.fields import (
    INT64_MAX,
    TS_MAX,
    Array,
    Bool,
    Float,
    Int,
    LimitsSpec,
    Map,
    Message,
    Opt,
    Seq,
    Str,
    Struct,
    WireStruct,
    fail,
    kind_rule,
    spec,
    wire_dataclass,
)
from morphostyle.protocol.limits import LIMIT_CEILINGS, Limits

E = ErrorCode
MAX_RIGS = 64  # named rigs a welcome lists


# ----------------------------------------------------------------------------------------------
# Structs
# ----------------------------------------------------------------------------------------------


@wire_dataclass
class Skeleton(WireStruct):
    """A skeleton: joint names, parents in topological order (root first, parent -1), rest offsets."""

    joint_names: tuple[str, ...] = spec(Seq(Str("name"), max_attr="max_joints", min_len=1))
    parents: tuple[int, ...] = spec(Seq(Int(-1, LIMIT_CEILINGS.max_joints - 1), max_attr="max_joints", min_len=1))
    offsets: np.ndarray = spec(Array("<f4", ("J", 3)))  # (J, 3) offset from the parent, source units
    name: str | None = spec(Opt(Str("name")), None)

    def validate(self) -> None:
        n = len(self.joint_names)
        if len(self.parents) != n or self.offsets.shape[0] != n:
            fail(E.BAD_SKELETON, "Skeleton", f"{n} joint names, {len(self.parents)} parents, "
                  f"{self.offsets.shape[0]} offsets: one of each per joint")
        for j, p in enumerate(self.parents):
            if (j == 0) != (p == -1) or p >= j:
                fail(E.BAD_SKELETON, "Skeleton", f"joint {j} has parent {p}: parents must be -1 for the "
                      "root (joint 0) and an earlier joint for every other")
        if len(set(self.joint_names)) != n:
            fail(E.BAD_SKELETON, "Skeleton", "joint names are not unique")


SOURCE_KINDS = ("canonical", "rig", "declared")


@wire_dataclass
class Source(WireStruct):
    """The skeleton the stream's windows are on."""

    kind: str = spec(Str(choices=SOURCE_KINDS))
    name: str | None = spec(Opt(Str("id")), None)  # kind rig: one of welcome.rigs
    skeleton: Skeleton | None = spec(Opt(Struct(Skeleton)), None)  # kind declared
    joint_map: dict[str, str] | None = spec(
        Opt(Map(Str("name"), Str(choices=C.JOINT_NAMES, alias="joint"), C.NUM_JOINTS)), None
    )  # kind declared, optional: declared joint name -> canonical joint name
    scale: float = spec(Float(0.0, 1000.0, lo_open=True), 1.0)  # metres per source unit

    def validate(self) -> None:
        kind_rule(self, "Source", {"canonical": (), "rig": ("name",), "declared": ("skeleton",)},
                   {"declared": ("joint_map",)})
        if self.joint_map is not None:
            names = set(self.skeleton.joint_names)  # type: ignore[union-attr]
            for k in self.joint_map:
                if k not in names:
                    fail(E.BAD_SKELETON, "Source.joint_map", f"{k[:64]!r} is not a joint of the skeleton")
            if len(set(self.joint_map.values())) != len(self.joint_map):
                fail(E.BAD_SKELETON, "Source.joint_map", "two joints map to the same canonical joint")


TARGET_KINDS = ("preset", "beta", "text", "skeleton")


@wire_dataclass
class Target(WireStruct):
    """The body to refit the motion to."""

    kind: str = spec(Str(choices=TARGET_KINDS))
    name: str | None = spec(Opt(Str("id")), None)  # kind preset: one of welcome.body_presets
    beta: tuple[float, ...] | None = spec(Opt(Seq(Float(0.0, 1.0), max_n=C.MAX_BETA, min_len=1)), None)
    text: str | None = spec(Opt(Str("text")), None)  # kind text: "a 190 cm tall heavy man"
    skeleton: Skeleton | None = spec(Opt(Struct(Skeleton)), None)  # kind skeleton: canonical joints, metres

    def validate(self) -> None:
        kind_rule(self, "Target", {"preset": ("name",), "beta": ("beta",), "text": ("text",),
                                    "skeleton": ("skeleton",)})
        if self.text is not None and not self.text.strip():
            fail(E.BAD_FIELD, "Target.text", "empty text")
        if self.beta is not None and len(self.beta) != BETA_DIM:
            fail(E.BAD_FIELD, "Target.beta", f"{len(self.beta)} values; a beta vector has exactly {BETA_DIM} "
                  "(welcome.beta_dim), each in [0, 1]")
        sk = self.skeleton
        if sk is not None and (sk.joint_names != C.JOINT_NAMES or sk.parents != C.PARENTS):
            fail(E.BAD_SKELETON, "Target.skeleton", "a target skeleton has the 22 canonical joints, in SMPL "
                  "order, with the canonical parents")


STYLE_KINDS = ("preset", "reference", "cached")


@wire_dataclass
class Style(WireStruct):
    """The style to transfer: a preset, a reference motion, or a style id the worker returned before."""

    kind: str = spec(Str(choices=STYLE_KINDS))
    name: str | None = spec(Opt(Str("id")), None)  # kind preset: one of welcome.style_presets
    style_id: str | None = spec(Opt(Str("id")), None)  # kind cached: from stream_opened / ack
    features: np.ndarray | None = spec(Opt(Array("<f4", ("R", C.FEATURE_DIM))), None)  # (R, 263) at 20 fps
    positions: np.ndarray | None = spec(Opt(Array("<f4", ("R", C.NUM_JOINTS, 3))), None)  # (R, 22, 3) metres
    fps: float | None = spec(Opt(Float(0.0, C.MAX_FPS, lo_open=True)), None)  # frame rate of positions

    def validate(self) -> None:
        kind_rule(self, "Style", {"preset": ("name",), "cached": ("style_id",), "reference": ()},
                   {"reference": ("features", "positions", "fps")})
        if self.kind == "reference":
            if (self.features is None) == (self.positions is None):
                fail(E.MISSING_FIELD if self.features is None else E.BAD_FIELD, "Style",
                      "a reference style has exactly one of features and positions")
            if (self.fps is None) != (self.positions is None):
                fail(E.BAD_FIELD, "Style", "fps is required with positions and not allowed with features")


MODES = ("chunk", "stream")


@wire_dataclass
class StreamStats(WireStruct):
    """Counters of one stream in a stats reply."""

    stream: str = spec(Str("id"))
    mode: str = spec(Str(choices=MODES))
    frames_in: int = spec(Int(0, INT64_MAX))
    frames_out: int = spec(Int(0, INT64_MAX))
    queue_depth: int = spec(Int(0, INT64_MAX))  # input frames buffered, not yet answered
    dropped: int = spec(Int(0, INT64_MAX))  # frames dropped (must stay 0)
    errors: int = spec(Int(0, INT64_MAX))  # error replies sent on this stream
    latency_p50_s: float = spec(Float(0.0, TS_MAX))  # input arrival to output send, seconds
    latency_p99_s: float = spec(Float(0.0, TS_MAX))


# ----------------------------------------------------------------------------------------------
# Messages
# ----------------------------------------------------------------------------------------------


@wire_dataclass
class Hello(Message):
    TYPE = "hello"
    DIRECTION = "c2s"
    client: str = spec(Str("name"))  # client software and version, e.g. "unity-client 0.3"
    capabilities: tuple[str, ...] = spec(Seq(Str("id")), ())


@wire_dataclass
class Welcome(Message):
    TYPE = "welcome"
    DIRECTION = "s2c"
    server: str = spec(Str("name"))
    protocol: str = spec(Str("version"))  # the negotiated version both peers speak from now on
    checkpoint: str = spec(Str("name"))  # id of the model weights (outputs replay equal only on the same)
    limits: Limits = spec(LimitsSpec())
    capabilities: tuple[str, ...] = spec(Seq(Str("id")), ())
    style_presets: tuple[str, ...] = spec(Seq(Str("id")), ())
    body_presets: tuple[str, ...] = spec(Seq(Str("id")), ())
    rigs: tuple[str, ...] = spec(Seq(Str("id")), ())  # named source rigs the worker can map
    rig_joints: dict[str, tuple[str, ...]] | None = spec(
        Opt(Map(Str("id"), Seq(Str("name"), max_attr="max_joints", min_len=1), MAX_RIGS)), None
    )  # named rig -> the joints its windows carry, in order
    beta_dim: int | None = spec(Opt(Int(1, C.MAX_BETA)), None)  # values of a Target(kind=beta) vector (6)
    chunk_frames: int = spec(Int(1, 65536), C.CHUNK_FRAMES)
    fps: float = spec(Float(0.0, C.MAX_FPS, lo_open=True), C.CANONICAL_FPS)  # output frame rate
    heartbeat_s: float = spec(Float(0.0, 3600.0, lo_open=True), 5.0)  # send a heartbeat at least this often
    pub_endpoint: str | None = spec(Opt(Str("text")), None)  # where the PUB socket is bound
    alpha_default: float | None = spec(Opt(Float(0.0, C.ALPHA_MAX)), None)  # the model's default strength (1.2)


@wire_dataclass
class OpenStream(Message):
    TYPE = "open_stream"
    DIRECTION = "c2s"
    STREAM = "required"
    source: Source = spec(Struct(Source))
    fps: float = spec(Float(0.0, C.MAX_FPS, lo_open=True))  # source frame rate
    target: Target = spec(Struct(Target))
    style: Style = spec(Struct(Style))
    alpha: float = spec(Float(0.0, C.ALPHA_MAX), 0.5)  # stylization strength, 0 = reconstruction
    caption: str | None = spec(Opt(Str("text")), None)  # text guiding joint routing, e.g. "walks proudly"
    mode: str = spec(Str(choices=MODES), "chunk")
    hop: int | None = spec(Opt(Int(1, C.CHUNK_FRAMES)), None)  # stream mode: new frames per step
    lookahead: int | None = spec(Opt(Int(0, C.CHUNK_FRAMES - 1)), None)  # stream mode: future frames

    def validate(self) -> None:
        super().validate()
        if self.mode == "stream":
            if self.hop is None or self.lookahead is None:
                fail(E.MISSING_FIELD, self.TYPE, "stream mode requires hop and lookahead")
            if self.hop + self.lookahead > C.CHUNK_FRAMES:  # type: ignore[operator]
                fail(E.BAD_FIELD, self.TYPE, f"hop + lookahead must be <= {C.CHUNK_FRAMES}")
        elif self.hop is not None or self.lookahead is not None:
            fail(E.BAD_FIELD, self.TYPE, "hop and lookahead are for stream mode only")


@wire_dataclass
class StreamOpened(Message):
    TYPE = "stream_opened"
    DIRECTION = "s2c"
    STREAM = "required"
    style_id: str = spec(Str("id"))  # reusable as Style(kind="cached")
    body_id: str = spec(Str("id"))
    mode: str = spec(Str(choices=MODES))
    chunk_frames: int = spec(Int(1, 65536))
    fps: float = spec(Float(0.0, C.MAX_FPS, lo_open=True))  # output frame rate
    latency_frames: int = spec(Int(0, INT64_MAX))  # output frames of delay the mode implies
    hop: int | None = spec(Opt(Int(1, C.CHUNK_FRAMES)), None)
    lookahead: int | None = spec(Opt(Int(0, C.CHUNK_FRAMES - 1)), None)
    pub_topic: str | None = spec(Opt(Str("id")), None)  # CURVE workers: the stream's secret PUB topic
    rest_offsets: np.ndarray | None = spec(Opt(Array("<f4", (C.NUM_JOINTS, 3))), None)  # (22, 3) target rest, m
    parents: tuple[int, ...] | None = spec(Opt(Seq(Int(-1, C.NUM_JOINTS - 1), max_n=C.NUM_JOINTS)), None)

    def validate(self) -> None:
        super().validate()
        if self.parents is not None and self.parents != C.PARENTS:
            fail(E.BAD_SKELETON, f"{self.TYPE}.parents", "the target skeleton has the canonical parents")


@wire_dataclass
class Window(Message):
    """Source frames; exactly one of positions, rotations + root, features."""

    TYPE = "window"
    DIRECTION = "c2s"
    STREAM = "required"
    first_frame: int = spec(Int(0, INT64_MAX))  # source index of the first frame; windows are contiguous
    positions: np.ndarray | None = spec(Opt(Array("<f4", ("F", "J", 3))), None)  # (F, J, 3) source units
    rotations: np.ndarray | None = spec(Opt(Array("<f4", ("F", "J", 4), unit_quat=True)), None)  # (F, J, 4)
    root: np.ndarray | None = spec(Opt(Array("<f4", ("F", 3))), None)  # (F, 3) root position, source units
    features: np.ndarray | None = spec(Opt(Array("<f4", ("F", C.FEATURE_DIM))), None)  # (F, 263)

    def validate(self) -> None:
        super().validate()
        pos, rot, root, feat = self.positions, self.rotations, self.root, self.features
        reps = (pos is not None) + (rot is not None) + (feat is not None)
        if reps != 1 or (rot is None) != (root is None):
            fail(E.BAD_FIELD, self.TYPE, "a window carries exactly one of: positions; rotations and root; "
                  "features")
        if rot is not None and rot.shape[0] != root.shape[0]:  # type: ignore[union-attr]
            fail(E.BAD_ARRAY, self.TYPE, f"rotations have {rot.shape[0]} frames, root "
                  f"{root.shape[0]}")  # type: ignore[union-attr]

    @property
    def num_frames(self) -> int:
        arr = next(a for a in (self.positions, self.rotations, self.features) if a is not None)
        return int(arr.shape[0])


@wire_dataclass
class Frames(Message):
    """Output frames, N consecutive frame indices."""

    TYPE = "frames"
    DIRECTION = "s2c"
    STREAM = "required"
    frame_index: np.ndarray = spec(Array("<i8", ("N",)))  # (N,) output frame index, consecutive
    source_frame: np.ndarray = spec(Array("<i8", ("N",)))  # (N,) source frame each output frame answers
    positions: np.ndarray = spec(Array("<f4", ("N", C.NUM_JOINTS, 3)))  # (N, 22, 3) metres, Y up
    rotations: np.ndarray = spec(Array("<f4", ("N", C.NUM_JOINTS, 4), unit_quat=True))  # (N, 22, 4) wxyz
    root: np.ndarray = spec(Array("<f4", ("N", 3)))  # (N, 3) root position, metres
    heading: np.ndarray = spec(Array("<f4", ("N",)))  # (N,) root yaw about +Y, radians
    timings: dict[str, float] = spec(Map(Str("id"), Float(0.0, TS_MAX), C.MAX_TIMINGS))  # seconds
    final: bool = spec(Bool(), False)  # the last frames of the stream
    rest_offsets: np.ndarray | None = spec(Opt(Array("<f4", (C.NUM_JOINTS, 3))), None)  # (22, 3) rest of rotations

    def validate(self) -> None:
        super().validate()
        n = self.frame_index.shape[0]
        for name in ("source_frame", "positions", "rotations", "root", "heading"):
            if getattr(self, name).shape[0] != n:
                fail(E.BAD_ARRAY, self.TYPE, f"{name} has {getattr(self, name).shape[0]} frames, frame_index {n}")
        if n > 1 and not bool(np.all(np.diff(self.frame_index) == 1)):
            fail(E.BAD_FIELD, f"{self.TYPE}.frame_index", "output frame indices must be consecutive")


@wire_dataclass
class SetStyle(Message):
    TYPE = "set_style"
    DIRECTION = "c2s"
    STREAM = "required"
    style: Style = spec(Struct(Style))
    caption: str | None = spec(Opt(Str("text")), None)
    crossfade: int | None = spec(Opt(Int(0, C.CHUNK_FRAMES)), None)  # frames; None: the worker's default


@wire_dataclass
class SetBody(Message):
    TYPE = "set_body"
    DIRECTION = "c2s"
    STREAM = "required"
    target: Target = spec(Struct(Target))
    crossfade: int | None = spec(Opt(Int(0, C.CHUNK_FRAMES)), None)


@wire_dataclass
class SetAlpha(Message):
    TYPE = "set_alpha"
    DIRECTION = "c2s"
    STREAM = "required"
    alpha: float = spec(Float(0.0, C.ALPHA_MAX))
    crossfade: int | None = spec(Opt(Int(0, C.CHUNK_FRAMES)), None)


@wire_dataclass
class Ack(Message):
    TYPE = "ack"
    DIRECTION = "s2c"
    STREAM = "required"
    of: str = spec(Str(choices=("set_style", "set_body", "set_alpha")))
    effective_frame: int = spec(Int(0, INT64_MAX))  # first output frame the change reaches
    style_id: str | None = spec(Opt(Str("id")), None)
    body_id: str | None = spec(Opt(Str("id")), None)
    rest_offsets: np.ndarray | None = spec(Opt(Array("<f4", (C.NUM_JOINTS, 3))), None)  # (22, 3) set_body: new rest


@wire_dataclass
class Close(Message):
    TYPE = "close"
    DIRECTION = "c2s"
    STREAM = "required"
    flush: bool = spec(Bool(), True)  # stylize and send the frames still buffered before closing


CLOSE_REASONS = ("client", "error", "idle", "disconnect", "shutdown")


@wire_dataclass
class Closed(Message):
    TYPE = "closed"
    DIRECTION = "s2c"
    STREAM = "required"
    reason: str = spec(Str(choices=CLOSE_REASONS))
    frames_in: int = spec(Int(0, INT64_MAX))
    frames_out: int = spec(Int(0, INT64_MAX))


@wire_dataclass
class Error(Message):
    TYPE = "error"
    DIRECTION = "both"
    STREAM = "optional"
    code: str = spec(Str(choices=tuple(c.value for c in ErrorCode), alias="code"))
    message: str = spec(Str("text"))
    offending_seq: int | None = spec(Opt(Int(0, INT64_MAX)), None)  # seq of the message at fault
    fatal: bool = spec(Bool(), False)  # the stream was closed because of it
    retry_after_ms: int | None = spec(Opt(Int(0, 3_600_000)), None)  # overloaded: wait this long, then resend


@wire_dataclass
class Heartbeat(Message):
    TYPE = "heartbeat"
    DIRECTION = "both"


@wire_dataclass
class StatsRequest(Message):
    TYPE = "stats_request"
    DIRECTION = "c2s"
    STREAM = "optional"  # a stream id asks for that stream only


@wire_dataclass
class StatsReply(Message):
    TYPE = "stats_reply"
    DIRECTION = "s2c"
    STREAM = "optional"
    uptime_s: float = spec(Float(0.0, TS_MAX))
    open_streams: int = spec(Int(0, INT64_MAX))
    streams: tuple[StreamStats, ...] = spec(Seq(Struct(StreamStats), max_attr="max_open_streams"))


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (Hello, Welcome, OpenStream, StreamOpened, Window, Frames, SetStyle, SetBody, SetAlpha, Ack,
                Close, Closed, Error, Heartbeat, StatsRequest, StatsReply)
}
STRUCT_TYPES: dict[str, type[WireStruct]] = {
    cls.__name__: cls for cls in (Skeleton, Source, Target, Style, StreamStats)
}
CLIENT_TYPES = frozenset(t for t, cls in MESSAGE_TYPES.items() if cls.DIRECTION in ("c2s", "both"))
SERVER_TYPES = frozenset(t for t, cls in MESSAGE_TYPES.items() if cls.DIRECTION in ("s2c", "both"))


def same(a: Any, b: Any) -> bool:
    """Deep equality of messages, structs, arrays (dtype, shape and bytes), tuples and maps."""
    if isinstance(a, WireStruct) or isinstance(b, WireStruct):
        if type(a) is not type(b):
            return False
        return all(same(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))  # type: ignore[arg-type]
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and a.tobytes() == b.tobytes())
    if isinstance(a, (tuple, list)):
        return isinstance(b, (tuple, list)) and len(a) == len(b) and all(map(same, a, b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


# Fields and error codes each minor version added, so that a peer that negotiated an older minor
# gets only what it knows (``for_version``).
ADDED_IN: dict[tuple[int, int], dict[str, tuple[str, ...]]] = {
    (1, 1): {"welcome": ("rig_joints", "beta_dim"), "stream_opened": ("rest_offsets", "parents"),
             "frames": ("rest_offsets",), "ack": ("rest_offsets",)},
    (1, 2): {"welcome": ("alpha_default",)},
}
CODES_ADDED_IN: dict[tuple[int, int], dict[str, str]] = {  # new code -> the older code that says the most
    (1, 1): {"hello_required": "unexpected_type", "hello_repeated": "unexpected_type", "joint_order": "input_mismatch"},
    (1, 2): {"stream_lost": "shutting_down"},
}


def for_version(msg: Message, version: str) -> Message:
    """``msg`` as a peer speaking ``version`` (same major, a minor <= ours) may receive it: the header
    version set to it, fields and error codes of later minors left out (codes: the nearest older one)."""
    major, minor = (int(x) for x in version.split("."))
    changes: dict[str, Any] = {}
    for (ma, mi), added in ADDED_IN.items():
        if ma == major and mi > minor:
            changes.update({name: None for name in added.get(msg.TYPE, ())})
    code = getattr(msg, "code", None) if isinstance(msg, Error) else None
    for (ma, mi), codes in CODES_ADDED_IN.items():
        if ma == major and mi > minor and code in codes:
            changes["code"] = codes[code]
    changes = {k: v for k, v in changes.items()  # only the fields actually set and the codes that change
               if (getattr(msg, k) is not None if v is None else getattr(msg, k) != v)}
    if msg.version == version and not changes:
        return msg
    out = copy.copy(msg)
    object.__setattr__(out, "version", version)
    for name, value in changes.items():
        object.__setattr__(out, name, value)
    return out
