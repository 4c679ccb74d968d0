"""morphostyle.protocol: the MorphoStyle wire protocol (``SPEC.md`` in this folder).

Messages are typed, validated dataclasses (``messages``, built on the field specs of ``fields``);
``codec`` is the only place bytes become messages and back; ``session`` reads and writes
recorded-session files; ``client`` is the Python client of a worker (blocking and asyncio; import it
from ``morphostyle.protocol.client``, it needs pyzmq). This package imports nothing of MorphoStyle but
the leaf modules ``morphostyle.errors``, ``morphostyle.canonical`` and ``morphostyle.paths``.
"""

from morphostyle.protocol.codec import (
    PUB_TYPES,
    Sequencer,
    decode,
    decode_pub,
    encode,
    encode_pub,
    error_from,
    error_reply,
    pub_topic,
)
from morphostyle.protocol.errors import ErrorCode, ProtocolError, SessionError
from morphostyle.protocol.limits import DEFAULT_LIMITS, LIMIT_CEILINGS, Limits
from morphostyle.protocol.messages import (
    CLIENT_TYPES,
    MESSAGE_TYPES,
    SERVER_TYPES,
    Ack,
    Close,
    Closed,
    Error,
    Frames,
    Heartbeat,
    Hello,
    Message,
    OpenStream,
    SetAlpha,
    SetBody,
    SetStyle,
    Skeleton,
    Source,
    StatsReply,
    StatsRequest,
    StreamOpened,
    StreamStats,
    Style,
    Target,
    Welcome,
    Window,
    same,
)
from morphostyle.protocol.session import Record, SessionHeader, SessionReader, SessionWriter, read_session
from morphostyle.protocol.version import PROTOCOL_VERSION

__all__ = [
    "PROTOCOL_VERSION", "DEFAULT_LIMITS", "LIMIT_CEILINGS", "Limits", "ErrorCode", "ProtocolError",
    "SessionError", "encode", "decode", "encode_pub", "decode_pub", "pub_topic", "error_from", "error_reply",
    "Sequencer", "PUB_TYPES", "MESSAGE_TYPES", "CLIENT_TYPES", "SERVER_TYPES", "Message", "Hello", "Welcome",
    "OpenStream", "StreamOpened", "Window", "Frames", "SetStyle", "SetBody", "SetAlpha", "Ack", "Close",
    "Closed", "Error", "Heartbeat", "StatsRequest", "StatsReply", "Skeleton", "Source", "Target", "Style",
    "StreamStats", "same", "SessionWriter", "SessionReader", "SessionHeader", "Record", "read_session",
]
