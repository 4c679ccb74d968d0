"""Typed protocol errors and the error-code registry (``protocol/SPEC.md``, section "Error codes").

Every way a message can be wrong has one code; the codec raises ``ProtocolError(code, message, seq)``
and the worker answers it with an ``error`` message carrying the same code, so a client can tell a
bad field from an unknown stream without parsing prose. Codes are strings on the wire.
"""

from __future__ import annotations

from enum import StrEnum

from morphostyle.errors import DataError, MorphoStyleError


class ErrorCode(StrEnum):
    """Error codes; the table in SPEC.md lists the same codes in the same order."""

    # raised by the codec (bytes -> message)
    MALFORMED = "malformed"
    BAD_VERSION = "bad_version"
    UNKNOWN_TYPE = "unknown_type"
    UNEXPECTED_TYPE = "unexpected_type"
    MISSING_FIELD = "missing_field"
    UNKNOWN_FIELD = "unknown_field"
    BAD_FIELD = "bad_field"
    BAD_ARRAY = "bad_array"
    NON_FINITE = "non_finite"
    TOO_LARGE = "too_large"
    TOO_MANY_BUFFERS = "too_many_buffers"
    BAD_SKELETON = "bad_skeleton"
    # raised by the worker (a well-formed message that cannot be served)
    UNKNOWN_STREAM = "unknown_stream"
    STREAM_EXISTS = "stream_exists"
    TOO_MANY_STREAMS = "too_many_streams"
    OUT_OF_ORDER = "out_of_order"
    HELLO_REQUIRED = "hello_required"
    HELLO_REPEATED = "hello_repeated"
    UNKNOWN_PRESET = "unknown_preset"
    UNKNOWN_STYLE_ID = "unknown_style_id"
    UNKNOWN_RIG = "unknown_rig"
    JOINT_ORDER = "joint_order"
    INPUT_MISMATCH = "input_mismatch"
    OVERLOADED = "overloaded"
    SHUTTING_DOWN = "shutting_down"
    INTERNAL = "internal"
    # raised by the broker (runtime/broker.py)
    STREAM_LOST = "stream_lost"


# The codes the codec raises (decoding one message); the others are the worker's.
CODEC_CODES: frozenset[ErrorCode] = frozenset({
    ErrorCode.MALFORMED, ErrorCode.BAD_VERSION, ErrorCode.UNKNOWN_TYPE, ErrorCode.UNEXPECTED_TYPE,
    ErrorCode.MISSING_FIELD, ErrorCode.UNKNOWN_FIELD, ErrorCode.BAD_FIELD, ErrorCode.BAD_ARRAY,
    ErrorCode.NON_FINITE, ErrorCode.TOO_LARGE, ErrorCode.TOO_MANY_BUFFERS, ErrorCode.BAD_SKELETON,
})


class ProtocolError(MorphoStyleError):
    """A message that breaks the protocol: ``code`` (an ``ErrorCode``), text, the offending ``seq``.

    ``stream`` and ``msg_id`` are filled in, as far as the header could be read, so that the reply
    can name the stream and answer the message id; each is None when unknown.
    """

    def __init__(
        self,
        code: ErrorCode,
        message: str,
        seq: int | None = None,
        *,
        stream: str | None = None,
        msg_id: str | None = None,
        hint: str = "",
    ) -> None:
        super().__init__(f"{code.value}: {message}", hint)
        self.code = ErrorCode(code)
        self.detail = message
        self.seq = seq
        self.stream = stream
        self.msg_id = msg_id


class SessionError(DataError):
    """A session file that cannot be read: not a session file, an unknown format version, corruption."""
