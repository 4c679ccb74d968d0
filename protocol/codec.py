"""The only place bytes become protocol messages and back (``protocol/SPEC.md`` sections 3-4).

A message travels as one ZeroMQ multipart message: a msgpack header frame, a msgpack content frame
and zero or more raw array buffers that the content's array descriptors reference by index
(little-endian, dtype and shape declared, never pickled). ``encode`` hands the arrays' own memory
to the socket (no copy); ``decode`` checks every size against the receiver's ``Limits`` before it
unpacks or allocates anything, unpacks msgpack with strict length limits (no bin, no ext types, str
keys, no duplicate keys), validates every field, and returns arrays that are read-only views on the
received buffers. Anything wrong raises ``ProtocolError(code, message, seq)``; ``error_from`` turns
it into the ``error`` reply. On the PUB socket a topic frame (the stream id and a NUL byte) goes
first. ``Sequencer`` stamps outgoing messages with sequence numbers and an injected clock.
"""

from __future__ import annotations

import copy
import re
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import msgpack

from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.fields import ID_RE, INT64_MAX, TS_MAX, DecodeContext, EncodeContext, specs_of
from morphostyle.protocol.limits import DEFAULT_LIMITS, Limits
from morphostyle.protocol.messages import MESSAGE_TYPES, Error, Message
from morphostyle.protocol.version import PROTOCOL_MAJOR, PROTOCOL_MINOR, accepts, parse_version

E = ErrorCode
Frame = bytes | bytearray | memoryview
HEADER_REQUIRED = ("version", "type", "seq", "ts")
HEADER_OPTIONAL = ("stream", "msg_id", "reply_to")
HEADER_KEYS = frozenset(HEADER_REQUIRED + HEADER_OPTIONAL)
PUB_TYPES = frozenset({"stream_opened", "frames", "ack", "closed", "error"})  # what the PUB socket carries
_UNPACK_ERRORS = (ValueError, TypeError, OverflowError, msgpack.UnpackException, msgpack.UnpackValueError)


def _no_ext(code: int, data: bytes) -> Any:
    raise ValueError("msgpack ext types are not allowed")


def _pairs(pairs: list[tuple[Any, Any]]) -> dict:
    out = dict(pairs)
    if len(out) != len(pairs):
        raise ValueError("duplicate map key")
    return out


def frame_view(frame: Any) -> memoryview:
    """A flat byte view of one received frame (bytes, bytearray, memoryview or ``zmq.Frame``)."""
    if isinstance(frame, memoryview):
        mv = frame
    else:
        buf = getattr(frame, "buffer", None)  # zmq.Frame from recv_multipart(copy=False)
        mv = buf if isinstance(buf, memoryview) else memoryview(frame)
    if mv.ndim != 1 or mv.format != "B":
        mv = mv.cast("B")
    return mv


def _unpack(view: memoryview, limits: Limits, what: str) -> Any:
    try:
        return msgpack.unpackb(
            view,
            raw=False,
            use_list=True,
            strict_map_key=True,
            object_pairs_hook=_pairs,
            ext_hook=_no_ext,
            max_str_len=limits.max_str_bytes,
            max_bin_len=0,
            max_array_len=limits.max_list_len,
            max_map_len=limits.max_map_len,
            max_ext_len=0,
        )
    except _UNPACK_ERRORS as exc:
        code, reason = unpack_problem(exc, view.nbytes, limits)
        raise ProtocolError(code, f"{what} frame: {reason}") from None


def unpack_problem(exc: BaseException, nbytes: int, limits: Limits) -> tuple[ErrorCode, str]:
    """The error code and a message for people (no exception text of the msgpack library) for a frame
    of ``nbytes`` bytes that msgpack refused with ``exc``.

    bin and ext values are not allowed at all (limit 0): malformed; a declared length longer than the
    frame (every item takes a byte at least): malformed; other length limits: too large."""
    text = str(exc)
    declared = re.match(r"^(\d+) exceeds max_(str|bin|array|map|ext)_len", text)
    if declared is not None:
        n, kind = int(declared.group(1)), declared.group(2)
        if kind == "bin":
            return E.MALFORMED, "bin values are not allowed (send binary data as an array buffer)"
        if kind == "ext":
            return E.MALFORMED, "msgpack ext types are not allowed (timestamps included)"
        if n > nbytes:
            return E.MALFORMED, f"a {kind} declares {n} items, more than the frame holds (truncated frame?)"
        what = {"str": ("string of", "bytes", limits.max_str_bytes, "4 x max(max_text_len, max_name_len)"),
                "array": ("list of", "items", limits.max_list_len, "max_list_len"),
                "map": ("map of", "entries", limits.max_map_len, "max_map_len")}[kind]
        return E.TOO_LARGE, f"a {what[0]} {n} {what[1]} > {what[3]} = {what[2]}"
    if isinstance(exc, msgpack.ExtraData):
        return E.MALFORMED, "trailing bytes after the msgpack object (a frame is exactly one object)"
    if isinstance(exc, UnicodeDecodeError):
        return E.MALFORMED, "a string that is not valid UTF-8"
    if "ext types" in text:
        return E.MALFORMED, "msgpack ext types are not allowed (timestamps included)"
    if "duplicate map key" in text:
        return E.MALFORMED, "a map has the same key twice"
    if "map key" in text:
        return E.MALFORMED, "map keys must be strings"
    if isinstance(exc, msgpack.OutOfData) or "incomplete" in text:
        return E.MALFORMED, "the msgpack object is incomplete (truncated frame?)"
    return E.MALFORMED, "not one valid msgpack object"


def _check_sizes(views: Sequence[memoryview], limits: Limits) -> None:
    n = len(views)
    if n < 2:
        raise ProtocolError(E.MALFORMED, f"{n} frame(s): a message is a header frame, a content frame and "
                                         f"0-{limits.max_buffers} array buffers")
    if n - 2 > limits.max_buffers:
        raise ProtocolError(E.TOO_MANY_BUFFERS, f"{n - 2} array buffers > max_buffers = {limits.max_buffers}")
    total = sum(v.nbytes for v in views)
    if total > limits.max_message_bytes:
        raise ProtocolError(E.TOO_LARGE, f"{total} bytes > max_message_bytes = {limits.max_message_bytes}")
    if views[0].nbytes > limits.max_header_bytes:
        raise ProtocolError(E.TOO_LARGE, f"header frame of {views[0].nbytes} bytes > max_header_bytes = "
                                         f"{limits.max_header_bytes}")
    if views[1].nbytes > limits.max_content_bytes:
        raise ProtocolError(E.TOO_LARGE, f"content frame of {views[1].nbytes} bytes > max_content_bytes = "
                                         f"{limits.max_content_bytes}")


def _best_effort(head: dict, key: str, limits: Limits) -> Any:
    """A header value for the error reply, if it is well-formed; else None."""
    value = head.get(key)
    if key == "seq":
        return value if type(value) is int and 0 <= value <= INT64_MAX else None
    if type(value) is str and len(value) <= limits.max_name_len and ID_RE.match(value):
        return value
    return None


def decode(frames: Sequence[Any], limits: Limits = DEFAULT_LIMITS, *,
           accept: Iterable[str] | None = None) -> Message:
    """Validate and decode one multipart message (without ZeroMQ routing frames or PUB topic).

    ``accept``: the message types this peer takes (e.g. ``CLIENT_TYPES`` on the worker); another
    known type raises ``unexpected_type``. Raises ``ProtocolError`` for anything else that is wrong.
    """
    views = [frame_view(f) for f in frames]
    try:
        _check_sizes(views, limits)
    except ProtocolError as exc:  # answer what the header names, if it can be read
        if views and views[0].nbytes <= limits.max_header_bytes:
            try:
                first = _unpack(views[0], limits, "header")
            except ProtocolError:
                first = None
            if type(first) is dict:
                exc.seq = _best_effort(first, "seq", limits)
                exc.stream = _best_effort(first, "stream", limits)
                exc.msg_id = _best_effort(first, "msg_id", limits)
        raise
    head = _unpack(views[0], limits, "header")
    if type(head) is not dict:
        raise ProtocolError(E.MALFORMED, f"header is a {type(head).__name__}, not a map")
    seq = _best_effort(head, "seq", limits)
    try:
        return _decode_body(head, views, limits, accept)
    except ProtocolError as exc:
        exc.seq = seq
        exc.stream = _best_effort(head, "stream", limits)
        exc.msg_id = _best_effort(head, "msg_id", limits)
        raise


def _decode_body(head: dict, views: list[memoryview], limits: Limits, accept: Iterable[str] | None) -> Message:
    raw_version = head.get("version")
    version = parse_version(raw_version)
    if version is None:
        raise ProtocolError(E.BAD_VERSION, f"header version {str(raw_version)[:16]!r} is not MAJOR.MINOR; "
                                           f"this peer speaks {PROTOCOL_MAJOR}.{PROTOCOL_MINOR}")
    mtype = head.get("type")
    if mtype is None:
        raise ProtocolError(E.MISSING_FIELD, "header: required field 'type' missing")
    if type(mtype) is not str:
        raise ProtocolError(E.BAD_FIELD, f"header.type: expected a string, got {type(mtype).__name__}")
    if not accepts(version, negotiating=mtype == "hello"):
        raise ProtocolError(E.BAD_VERSION, f"message of protocol {raw_version}; this peer speaks "
                                           f"{PROTOCOL_MAJOR}.{PROTOCOL_MINOR} (same major, minor <= "
                                           f"{PROTOCOL_MINOR})")
    cls = MESSAGE_TYPES.get(mtype)
    if cls is None:
        raise ProtocolError(E.UNKNOWN_TYPE, f"unknown message type {mtype[:64]!r}")
    if accept is not None and mtype not in accept:
        raise ProtocolError(E.UNEXPECTED_TYPE, f"{mtype!r} is not a message this peer receives")
    for key in head:
        if key not in HEADER_KEYS:
            raise ProtocolError(E.UNKNOWN_FIELD, f"header: unknown field {str(key)[:64]!r}")
    for key in HEADER_REQUIRED:
        if key not in head:
            raise ProtocolError(E.MISSING_FIELD, f"header: required field {key!r} missing")
    ctx = DecodeContext(limits, views[2:])
    given = {}
    for name, s, _, default in specs_of(cls)[0]:
        given[name] = s.from_wire(head.get(name, default), ctx, f"header.{name}")
    content = _unpack(views[1], limits, "content")
    msg = cls.from_wire_content(content, ctx, mtype, given)
    for i, used in enumerate(ctx.used):
        if not used:
            raise ProtocolError(E.BAD_ARRAY, f"buffer {i} is not referenced by any array field")
    return msg


def encode(msg: Message, limits: Limits | None = None) -> list[bytes | memoryview]:
    """``[header, content, *buffers]``; the buffers are the message's arrays' own memory (no copy).

    With ``limits`` (the peer's, from ``welcome``) a message the peer would reject as too large is
    refused here with the same ``ProtocolError``.
    """
    if not isinstance(msg, Message):
        raise TypeError(f"encode takes a Message, not {type(msg).__name__}")
    ctx = EncodeContext()
    head: dict[str, Any] = {"version": msg.version, "type": msg.TYPE, "seq": msg.seq, "ts": msg.ts}
    for key in HEADER_OPTIONAL:
        value = getattr(msg, key)
        if value is not None:
            head[key] = value
    content = msg.to_wire_content(ctx)
    frames: list[bytes | memoryview] = [
        msgpack.packb(head, use_bin_type=True),
        msgpack.packb(content, use_bin_type=True),
        *ctx.buffers,
    ]
    if limits is not None:
        _check_sizes([frame_view(f) for f in frames], limits)
    return frames


def pub_topic(stream: str) -> bytes:
    """The PUB topic of a stream: its id in UTF-8 and a NUL, so that ``s1`` does not match ``s10``."""
    return stream.encode() + b"\x00"


def encode_pub(msg: Message, limits: Limits | None = None) -> list[bytes | memoryview]:
    """``[topic, header, content, *buffers]`` for the PUB socket (``PUB_TYPES`` with a stream id)."""
    if msg.TYPE not in PUB_TYPES or msg.stream is None:
        raise ValueError(f"{msg.TYPE} messages without a stream id do not go on the PUB socket")
    return [pub_topic(msg.stream), *encode(msg, limits)]


def decode_pub(frames: Sequence[Any], limits: Limits = DEFAULT_LIMITS) -> Message:
    """Decode ``[topic, header, content, *buffers]`` from a SUB socket; the topic must match."""
    if len(frames) < 1:
        raise ProtocolError(E.MALFORMED, "no topic frame")
    msg = decode(frames[1:], limits, accept=PUB_TYPES)
    topic = bytes(frame_view(frames[0]))
    if msg.stream is None or topic != pub_topic(msg.stream):
        raise ProtocolError(E.MALFORMED, f"topic {topic[:70]!r} does not match stream {msg.stream!r}",
                            msg.seq, stream=msg.stream)
    return msg


def error_from(exc: ProtocolError, *, fatal: bool = False, max_text_len: int = DEFAULT_LIMITS.max_text_len,
               **header: Any) -> Error:
    """The ``error`` reply to ``exc``: its code, text (cut to ``max_text_len``), offending seq, stream
    and the message id it answers. ``header`` sets seq/ts (or use a ``Sequencer``)."""
    text = exc.detail if len(exc.detail) <= max_text_len else exc.detail[: max_text_len - 3] + "..."
    text = "".join(ch if ch >= " " or ch in "\t\n" else "?" for ch in text)
    return Error(code=exc.code.value, message=text, offending_seq=exc.seq, fatal=fatal,
                 stream=header.pop("stream", exc.stream), reply_to=header.pop("reply_to", exc.msg_id), **header)


def error_reply(code: ErrorCode, message: str, *, to: Message | None = None, fatal: bool = False,
                **header: Any) -> Error:
    """An ``error`` answering the well-formed message ``to`` (e.g. ``unknown_stream`` from the worker)."""
    exc = ProtocolError(code, message, to.seq if to is not None else None,
                        stream=to.stream if to is not None else None, msg_id=to.msg_id if to is not None else None)
    return error_from(exc, fatal=fatal, **header)


class Sequencer:
    """Stamps outgoing messages of one sender with consecutive ``seq`` numbers and ``ts = clock()``."""

    def __init__(self, clock: Callable[[], float] = time.time, start: int = 0) -> None:
        self.clock = clock
        self.next_seq = start

    def stamp(self, msg: Message, ts: float | None = None) -> Message:
        """A copy of ``msg`` with the next seq and the current time, or the send time ``ts`` when given
        (e.g. a PUB copy keeps the time of the reply it copies); the body is not validated again."""
        source = "clock() returned" if ts is None else "ts is"
        ts = float(self.clock()) if ts is None else float(ts)
        if not 0.0 <= ts <= TS_MAX:  # also false for NaN
            raise ValueError(f"{source} {ts}, not a time in [0, {TS_MAX:g}] seconds")
        if self.next_seq > INT64_MAX:
            raise OverflowError("sequence numbers exhausted")
        out = copy.copy(msg)
        object.__setattr__(out, "seq", self.next_seq)
        object.__setattr__(out, "ts", ts)
        self.next_seq += 1
        return out
