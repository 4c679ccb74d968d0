"""Recorded-session files: a versioned, append-only stream of messages (``protocol/SPEC.md`` section 9).

A session file is an 8-byte magic, a header record (a msgpack map: format version, protocol version,
creation time, free metadata), then one record per message the recorder saw: direction (``in``: to
the worker, ``out``: from the worker on the ROUTER socket, ``pub``: on the PUB socket), timestamp,
the peer's routing id, and the message's frames exactly as they went over the wire. Every record is
self-delimited (``u32`` little-endian payload length, ``u32`` CRC-32 of the payload, the msgpack
payload) and flushed as soon as it is written, so a recorder killed mid-write loses at most the last
record; the reader stops at a truncated or damaged last record (``truncated`` is then True) and
rejects a bad magic, header or damage before the last record with a ``SessionError``.
"""

from __future__ import annotations

import math
import os
import struct
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import msgpack

from morphostyle.protocol.codec import decode, encode, frame_view
from morphostyle.protocol.errors import SessionError
from morphostyle.protocol.limits import DEFAULT_LIMITS, Limits
from morphostyle.protocol.messages import Message
from morphostyle.protocol.version import PROTOCOL_VERSION, parse_version

MAGIC = b"\x89MSSESS\n"  # 8 bytes: a high byte (not text), "MSSESS", a newline (catches text-mode mangling)
FORMAT_NAME = "morphostyle-session"
FORMAT_VERSION = 1  # bump when the record layout changes; readers refuse versions they do not know
DIRECTIONS = ("in", "out", "pub")
_PREFIX = struct.Struct("<II")  # payload length, CRC-32 of the payload
MAX_HEADER_BYTES = 64 * 1024  # the header record
MAX_META_ENTRIES = 64


@dataclass(frozen=True)
class SessionHeader:
    """What the file header says."""

    format_version: int
    protocol: str  # protocol version of the recorded messages
    created: float  # seconds since the epoch, the recorder's clock
    meta: dict[str, Any] = field(default_factory=dict)  # e.g. checkpoint, device, worker version


@dataclass(frozen=True)
class Record:
    """One recorded message: its raw frames, as sent (no routing id, no PUB topic)."""

    direction: str  # "in", "out" or "pub"
    t: float  # seconds, the recorder's clock
    frames: tuple[bytes, ...]
    peer: bytes | None = None  # ZeroMQ routing id of the client (ROUTER side), if known

    def message(self, limits: Limits = DEFAULT_LIMITS) -> Message:
        """The decoded message (``ProtocolError`` if the recorded frames were malformed)."""
        return decode(self.frames, limits)


def _pack_meta(meta: dict[str, Any]) -> dict[str, Any]:
    if len(meta) > MAX_META_ENTRIES:
        raise ValueError(f"at most {MAX_META_ENTRIES} metadata entries")
    for k, v in meta.items():
        bad_float = isinstance(v, float) and not math.isfinite(v)
        if type(k) is not str or not isinstance(v, (str, int, float, bool)) or bad_float:
            raise ValueError(f"metadata {k!r}: keys are strings, values finite str/int/float/bool")
    return dict(meta)


class SessionWriter:
    """Appends records to a new session file; every record is flushed (and with ``fsync`` synced)."""

    def __init__(self, path: str | os.PathLike[str], *, meta: dict[str, Any] | None = None,
                 clock: Callable[[], float] = time.time, fsync: bool = False, overwrite: bool = False,
                 protocol: str = PROTOCOL_VERSION) -> None:
        self.path = Path(path)
        self.clock = clock
        self.fsync = fsync
        self.records = 0
        head = msgpack.packb({"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "protocol": protocol,
                              "created": float(clock()), "meta": _pack_meta(meta or {})}, use_bin_type=True)
        self._f: BinaryIO | None = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115
        self._f.write(MAGIC)
        self._write_payload(head)

    def _write_payload(self, payload: bytes) -> None:
        assert self._f is not None
        self._f.write(_PREFIX.pack(len(payload), zlib.crc32(payload)))
        self._f.write(payload)
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())

    def write(self, direction: str, frames: Sequence[Any], *, peer: bytes | None = None,
              t: float | None = None) -> None:
        """Record one message's frames (bytes, memoryviews or ``zmq.Frame``s) as they went over the wire."""
        if self._f is None:
            raise ValueError(f"session file {self.path} is closed")
        if direction not in DIRECTIONS:
            raise ValueError(f"direction {direction!r} is not one of {DIRECTIONS}")
        t = float(self.clock()) if t is None else float(t)
        if not math.isfinite(t):
            raise ValueError("record time must be finite")
        payload = msgpack.packb({"d": direction, "t": t, "p": None if peer is None else bytes(peer),
                                 "f": [frame_view(f) for f in frames]}, use_bin_type=True)
        self._write_payload(payload)
        self.records += 1

    def write_message(self, direction: str, msg: Message, *, peer: bytes | None = None,
                      t: float | None = None) -> None:
        self.write(direction, encode(msg), peer=peer, t=t)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SessionReader:
    """Reads a session file: ``header`` at once, records by iteration; ``truncated`` after the end."""

    def __init__(self, path: str | os.PathLike[str], *,
                 max_record_bytes: int = DEFAULT_LIMITS.max_message_bytes + 64 * 1024) -> None:
        self.path = Path(path)
        self.max_record_bytes = max_record_bytes
        self.truncated = False
        self._f = open(self.path, "rb")  # noqa: SIM115
        self._size = os.fstat(self._f.fileno()).st_size
        try:
            self.header = self._read_header()
        except BaseException:
            self._f.close()
            raise

    def _bad(self, text: str) -> SessionError:
        return SessionError(f"{self.path}: {text}", "is this a MorphoStyle session file written by "
                                                    "`morphostyle record`? It cannot be read as one.")

    def _read_header(self) -> SessionHeader:
        if self._f.read(len(MAGIC)) != MAGIC:
            raise self._bad("not a MorphoStyle session file (bad magic bytes)")
        payload = self._next_payload(MAX_HEADER_BYTES)
        if payload is None:
            raise self._bad("the file header is truncated or damaged")
        try:
            head = msgpack.unpackb(payload, raw=False, max_bin_len=0, max_ext_len=0, strict_map_key=True)
        except (ValueError, TypeError, msgpack.UnpackException) as exc:
            raise self._bad(f"the file header is not msgpack ({exc})") from None
        if type(head) is not dict or head.get("format") != FORMAT_NAME:
            raise self._bad(f"the file header does not name the format {FORMAT_NAME!r}")
        fv = head.get("format_version")
        if fv != FORMAT_VERSION:
            raise SessionError(f"{self.path}: session format version {fv!r}; this reader reads version "
                               f"{FORMAT_VERSION}", "read it with the MorphoStyle version that wrote it")
        proto, created, meta = head.get("protocol"), head.get("created"), head.get("meta")
        if parse_version(proto) is None or type(created) is not float or type(meta) is not dict:
            raise self._bad("the file header lacks protocol, created or meta")
        return SessionHeader(format_version=fv, protocol=proto, created=created, meta=meta)

    def _next_payload(self, cap: int) -> bytes | None:
        """The next record's payload; None at a clean end or at a truncated/damaged last record."""
        start = self._f.tell()
        if start == self._size:
            return None
        prefix = self._f.read(_PREFIX.size)
        if len(prefix) < _PREFIX.size:
            self.truncated = True
            return None
        n, crc = _PREFIX.unpack(prefix)
        end = start + _PREFIX.size + n
        if end > self._size:  # the tail a killed writer leaves: nothing is allocated for it
            self.truncated = True
            return None
        if n > cap:
            raise self._bad(f"record at byte {start} claims {n} bytes > {cap}")
        payload = self._f.read(n)
        if zlib.crc32(payload) != crc:
            if end == self._size:
                self.truncated = True
                return None
            raise self._bad(f"record at byte {start} is damaged (CRC mismatch) and is not the last one")
        return payload

    def _parse(self, payload: bytes, offset: int, last: bool) -> Record | None:
        try:
            rec = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_ext_len=0,
                                  max_array_len=2 + DEFAULT_LIMITS.max_buffers * 8, max_map_len=8)
            d, t, peer, frames = rec["d"], rec["t"], rec["p"], rec["f"]
            if (len(rec) != 4 or d not in DIRECTIONS or type(t) is not float or not math.isfinite(t)
                    or not (peer is None or type(peer) is bytes) or type(frames) is not list
                    or not all(type(f) is bytes for f in frames)):
                raise ValueError("bad record fields")
        except (ValueError, TypeError, KeyError, msgpack.UnpackException) as exc:
            if last:
                self.truncated = True
                return None
            raise self._bad(f"record at byte {offset} is not a session record ({exc})") from None
        return Record(direction=d, t=t, frames=tuple(frames), peer=peer)

    def __iter__(self) -> Iterator[Record]:
        while True:
            offset = self._f.tell()
            payload = self._next_payload(self.max_record_bytes)
            if payload is None:
                return
            rec = self._parse(payload, offset, last=self._f.tell() == self._size)
            if rec is None:
                return
            yield rec

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> SessionReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_session(path: str | os.PathLike[str]) -> tuple[SessionHeader, list[Record], bool]:
    """(header, records, truncated) of a whole session file."""
    with SessionReader(path) as reader:
        records = list(reader)
        return reader.header, records, reader.truncated
