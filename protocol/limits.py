"""Resource limits a peer enforces on what it receives (``protocol/SPEC.md``, section "Limits").

The worker declares its ``Limits`` in ``welcome``; the codec checks every size against them before
it allocates anything (frame lengths before unpacking, msgpack string/list/map lengths while
unpacking, declared array shapes times item size against both the limit and the buffer's length
before the zero-copy array view is made). Each limit has a default and a protocol ceiling: a worker
may raise a limit up to its ceiling, never past it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

from morphostyle.canonical import ALPHA_MAX
from morphostyle.errors import ConfigError

# The largest value a worker may configure for each limit.
CEILINGS: dict[str, int] = {
    "max_message_bytes": 256 * 1024 * 1024,  # 256 MiB
    "max_header_bytes": 4096,
    "max_content_bytes": 16 * 1024 * 1024,  # 16 MiB
    "max_buffers": 64,
    "max_frames_per_window": 65536,
    "max_reference_frames": 65536,
    "max_joints": 1024,
    "max_name_len": 256,
    "max_text_len": 65536,
    "max_list_len": 65536,
    "max_map_len": 1024,
    "max_streams_per_client": 4096,
    "max_open_streams": 65536,
}


@dataclass(frozen=True)
class Limits:
    """Per-peer limits (all integers >= 1); the defaults are the protocol's defaults."""

    max_message_bytes: int = 8 * 1024 * 1024  # all frames of one message together (8 MiB)
    max_header_bytes: int = 512  # the msgpack header frame
    max_content_bytes: int = 64 * 1024  # the msgpack content frame (64 KiB)
    max_buffers: int = 8  # raw array buffers after the content frame
    max_frames_per_window: int = 1024  # frames in one window or one frames message (51 s at 20 fps)
    max_reference_frames: int = 4096  # frames of a style reference motion (205 s at 20 fps)
    max_joints: int = 128  # joints of a declared skeleton
    max_name_len: int = 64  # characters of ids, names, presets, joint names
    max_text_len: int = 1024  # characters of captions, body texts, error messages
    max_list_len: int = 256  # items of any msgpack array (>= max_joints and >= max_open_streams)
    max_map_len: int = 32  # entries of any msgpack map
    max_streams_per_client: int = 16  # streams one connection may hold open (enforced by the worker)
    max_open_streams: int = 64  # streams open on the worker in all (enforced by the worker)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            ceiling = CEILINGS[f.name]
            if type(value) is not int or value < 1:
                raise ConfigError(f"limit {f.name} must be an integer >= 1, got {value!r}")
            if value > ceiling:
                raise ConfigError(f"limit {f.name} = {value} exceeds the protocol ceiling {ceiling}")
        if self.max_list_len < max(self.max_joints, self.max_open_streams):
            raise ConfigError(
                f"max_list_len ({self.max_list_len}) must be >= max_joints ({self.max_joints}) "
                f"and >= max_open_streams ({self.max_open_streams})"
            )
        if self.max_map_len < 24:
            raise ConfigError(f"max_map_len ({self.max_map_len}) must be >= 24 (a joint map has 22 entries)")
        if self.max_header_bytes < 256:
            raise ConfigError(f"max_header_bytes ({self.max_header_bytes}) must be >= 256")
        if self.max_message_bytes < self.max_header_bytes + self.max_content_bytes:
            raise ConfigError("max_message_bytes must be >= max_header_bytes + max_content_bytes")

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def max_str_bytes(self) -> int:
        """Longest msgpack string accepted, in bytes (UTF-8 uses at most 4 bytes a character)."""
        return 4 * max(self.max_text_len, self.max_name_len)


LIMIT_CEILINGS = Limits(**CEILINGS)  # the most permissive limits a peer may declare
DEFAULT_LIMITS = Limits()


# ----------------------------------------------------------------------------------------------
# Value ranges: every number a peer chooses, by field name, checked after decoding.
# ----------------------------------------------------------------------------------------------

MIN_FPS = 1.0  # slowest source frame rate a stream or a reference motion may declare (1 fps)
MAX_FPS = 1000.0

# "owner.field" -> (lowest, highest) allowed value, both inclusive; the owner is a message TYPE or a
# struct class name, "*" any owner. The field specs of protocol/messages.py bound types and
# finiteness; these are the ranges in which the worker's arithmetic is sane (no division by a
# denormal fps, no scale that turns centimetres into overflow).
VALUE_RANGES: dict[str, tuple[float, float]] = {
    "open_stream.fps": (MIN_FPS, MAX_FPS),  # source frame rate
    "Style.fps": (1e-6, MAX_FPS),  # reference positions; a slow one is refused by its resampled length
    "Source.scale": (1e-4, 1000.0),  # metres per source unit
    "*.alpha": (0.0, ALPHA_MAX),  # stylization strength
    "*.hop": (1, 196),  # stream mode: new frames per step
    "*.lookahead": (0, 195),  # stream mode: future frames
    "*.crossfade": (0, 196),  # frames of a set_* crossfade
}


def check_values(msg: Any, path: str = "") -> None:
    """Raise ``ProtocolError(bad_field)`` when a number ``msg`` (a decoded message or struct) carries
    lies outside ``VALUE_RANGES``; structs inside it are checked too. Call after decoding."""
    from morphostyle.protocol.errors import ErrorCode, ProtocolError  # errors imports nothing of limits

    if not is_dataclass(msg):
        return
    owner = getattr(msg, "TYPE", type(msg).__name__)
    where = path or owner
    for f in fields(msg):
        value = getattr(msg, f.name, None)
        if value is None:
            continue
        rng = VALUE_RANGES.get(f"{owner}.{f.name}") or VALUE_RANGES.get(f"*.{f.name}")
        if rng is not None and isinstance(value, (int, float)) and not isinstance(value, bool):
            lo, hi = rng
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ProtocolError(ErrorCode.BAD_FIELD, f"{where}.{f.name} = {value!r} is outside [{lo:g}, {hi:g}]",
                                    getattr(msg, "seq", None), stream=getattr(msg, "stream", None),
                                    msg_id=getattr(msg, "msg_id", None))
        elif is_dataclass(value):
            check_values(value, f"{where}.{f.name}")
