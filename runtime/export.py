"""Output frames to files: BVH (through the motion core's writer) and .npz, from a stream or a session.

Frames carry global positions and local rotations on the stream's rest skeleton; the rest offsets
are recovered from them exactly (``offset_j = R_parent^-1 (p_j - p_parent)``, averaged over the
frames, since the worker's positions are forward kinematics of its rotations), so a BVH written
here plays back the stylised motion with the target body's bones. ``frames_from_session`` picks a
stream's ``frames`` out of a recorded session (its ROUTER copies, else its PUB copies). A damaged
session (a record before the last one that fails its CRC, a torn tail) is refused by the session
reader, naming the byte offset; ``salvage_session`` (``morphostyle export --salvage``) instead keeps
every record that reads, resynchronising on the next record whose length and CRC check out, and
says what it dropped (``SalvageReport``).
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np

from morphostyle.canonical import FPS
from morphostyle.errors import DataError
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.output import write_motion
from morphostyle.motion.rotations import qinv, qrot
from morphostyle.motion.skeleton import JOINT_NAMES, PARENTS, Skeleton
from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import decode
from morphostyle.protocol.errors import ProtocolError, SessionError
from morphostyle.protocol.limits import DEFAULT_LIMITS, LIMIT_CEILINGS
from morphostyle.protocol.session import DIRECTIONS, MAGIC, Record, SessionReader, read_session

RECORD_PREFIX = struct.Struct("<II")  # a session record's payload length and CRC-32 (protocol/SPEC.md section 9)
MAX_SALVAGE_RECORD = DEFAULT_LIMITS.max_message_bytes + 64 * 1024  # the reader's record cap


def collect(frames: list[m.Frames], gaps: list[tuple[int, int]] | None = None) -> dict[str, np.ndarray]:
    """Concatenate frames messages in frame order (duplicates dropped); a gap is a DataError, or, with a
    ``gaps`` list (salvaged sessions), appended to it as (first missing, next present) frame indices."""
    if not frames:
        raise DataError("no frames to write", "did the stream produce output? a chunk needs 196 frames")
    frames = sorted(frames, key=lambda f: int(f.frame_index[0]))
    keys = ("frame_index", "source_frame", "positions", "rotations", "root", "heading")
    out = {k: np.concatenate([getattr(f, k) for f in frames]) for k in keys}
    idx = out["frame_index"]
    keep = np.concatenate([[True], np.diff(idx) > 0])
    out = {k: v[keep] for k, v in out.items()}
    jumps = np.flatnonzero(np.diff(out["frame_index"]) != 1)
    if len(jumps) and gaps is None:
        raise DataError("the frames have gaps (frame_index is not consecutive)",
                        "a damaged session: 'morphostyle export --salvage' writes what is there and lists the gaps")
    if gaps is not None:
        gaps.extend((int(out["frame_index"][j]) + 1, int(out["frame_index"][j + 1])) for j in jumps)
    return out


def rest_offsets(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Rest offsets (22, 3) of the skeleton that positions (N, 22, 3) are FK of rotations (N, 22, 4) on."""
    _, grot = forward_kinematics(rotations.astype(np.float64), positions[:, 0].astype(np.float64),
                                 np.zeros((len(JOINT_NAMES), 3)), PARENTS)
    off = np.zeros((len(JOINT_NAMES), 3))
    for j in range(1, len(JOINT_NAMES)):
        p = PARENTS[j]
        off[j] = qrot(qinv(grot[:, p]), positions[:, j] - positions[:, p]).mean(0)
    return off


def write_outputs(data: dict[str, np.ndarray], path: str | os.PathLike, fps: float | None = None,
                  rest: str = "tpose", names: str = "mixamo") -> Path:
    """Write collected frames (20 fps) through the one motion writer (``motion.output``): .bvh or .npz, at
    ``fps`` (None: 20) with the chosen BVH rest pose and joint names; the .npz has the one schema."""
    off = rest_offsets(data["positions"], data["rotations"])
    extra = {k: data[k] for k in ("frame_index", "source_frame") if k in data}
    out, _, _ = write_motion(path, Skeleton(JOINT_NAMES, PARENTS, off), data["rotations"].astype(np.float64),
                             data["root"].astype(np.float64), FPS, fps, rest, names, extra=extra)
    return out


def stream_fps(path: str | os.PathLike, stream: str, records: list[Record] | None = None) -> float | None:
    """The source frame rate the recorded stream was opened with (its ``open_stream``), or None."""
    if records is None:
        _, records, _ = read_session(path)
    for rec in records:
        if rec.direction != "in":
            continue
        try:
            msg = decode(rec.frames, LIMIT_CEILINGS)
        except ProtocolError:
            continue
        if isinstance(msg, m.OpenStream) and msg.stream == stream:
            return float(msg.fps)
    return None


@dataclass
class SalvageReport:
    """What ``salvage_session`` kept and dropped: ``dropped`` lists (byte offset, bytes, reason)."""

    path: str
    records: int = 0
    dropped: list[tuple[int, int, str]] = field(default_factory=list)

    @property
    def dropped_bytes(self) -> int:
        return sum(n for _, n, _ in self.dropped)

    def as_dict(self) -> dict:
        return {"records": self.records, "dropped_bytes": self.dropped_bytes,
                "dropped": [{"offset": o, "bytes": n, "reason": r} for o, n, r in self.dropped]}

    def summary(self) -> str:
        if not self.dropped:
            return f"{self.path}: all {self.records} records read, nothing dropped"
        spans = "; ".join(f"{n} bytes at byte {o} ({r})" for o, n, r in self.dropped)
        return f"{self.path}: kept {self.records} records, dropped {self.dropped_bytes} bytes: {spans}"


def record_of(payload: bytes) -> Record | None:
    """A session record from its payload, None if it is not one."""
    try:
        rec = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_ext_len=0,
                              max_array_len=2 + DEFAULT_LIMITS.max_buffers * 8, max_map_len=8)
        d, t, peer, frames = rec["d"], rec["t"], rec["p"], rec["f"]
    except (ValueError, TypeError, KeyError, msgpack.UnpackException):
        return None
    if (len(rec) != 4 or d not in DIRECTIONS or type(t) is not float or not np.isfinite(t)
            or not (peer is None or type(peer) is bytes) or type(frames) is not list
            or not all(type(f) is bytes for f in frames)):
        return None
    return Record(direction=d, t=t, frames=tuple(frames), peer=peer)


def salvage_session(path: str | os.PathLike) -> tuple[list[Record], SalvageReport]:
    """Every readable record of a session file, in order, and what was dropped; a damaged record (or
    bytes that are no record) is skipped up to the next offset where a whole record with a matching CRC
    starts. The magic and the header must be readable (else there is no session: ``SessionError``)."""
    with SessionReader(path):
        pass  # the magic and the header check out
    data = Path(path).read_bytes()
    report = SalvageReport(str(path))
    n_head = RECORD_PREFIX.unpack_from(data, len(MAGIC))[0]
    pos, size = len(MAGIC) + RECORD_PREFIX.size + n_head, len(data)
    records: list[Record] = []
    bad_from: int | None = None  # start of the bytes being skipped
    reason = ""

    def whole(at: int) -> Record | None:
        if at + RECORD_PREFIX.size > size:
            return None
        n, crc = RECORD_PREFIX.unpack_from(data, at)
        end = at + RECORD_PREFIX.size + n
        if n > MAX_SALVAGE_RECORD or end > size:
            return None
        payload = data[at + RECORD_PREFIX.size : end]
        return record_of(payload) if zlib.crc32(payload) == crc else None

    while pos < size:
        rec = whole(pos)
        if rec is not None:
            if bad_from is not None:
                report.dropped.append((bad_from, pos - bad_from, reason))
                bad_from = None
            records.append(rec)
            pos += RECORD_PREFIX.size + RECORD_PREFIX.unpack_from(data, pos)[0]
            continue
        if bad_from is None:
            bad_from = pos
            if pos + RECORD_PREFIX.size > size:
                reason = "a truncated record prefix at the end"
            else:
                n, crc = RECORD_PREFIX.unpack_from(data, pos)
                end = pos + RECORD_PREFIX.size + n
                reason = ("a truncated last record" if end > size else "a record over the size cap"
                          if n > MAX_SALVAGE_RECORD else "CRC mismatch"
                          if zlib.crc32(data[pos + RECORD_PREFIX.size : end]) != crc else "not a session record")
        pos += 1  # resynchronise: the next offset where a whole record starts
    if bad_from is not None:
        report.dropped.append((bad_from, size - bad_from, reason))
    report.records = len(records)
    return records, report


def frames_from_session(path: str | os.PathLike, stream: str | None = None, *,
                        records: list[Record] | None = None) -> tuple[str, list[m.Frames]]:
    """(stream id, its frames messages) from a session file (or its ``records``, e.g. salvaged);
    ``stream`` None: the first stream with frames."""
    if records is None:
        try:
            _, records, _ = read_session(path)
        except SessionError as exc:
            raise SessionError(str(exc).split("\n  hint:")[0], "recover its readable records with "
                               "'morphostyle export --salvage' (it says what it drops)") from None
    by_dir: dict[str, dict[str, list[m.Frames]]] = {"out": {}, "pub": {}}
    for rec in records:
        if rec.direction == "in":
            continue
        try:
            msg = decode(rec.frames, LIMIT_CEILINGS)
        except ProtocolError:
            continue
        if isinstance(msg, m.Frames):
            by_dir[rec.direction].setdefault(msg.stream, []).append(msg)
    for d in ("out", "pub"):
        streams = by_dir[d]
        if stream is None and streams:
            sid = next(iter(streams))
            return sid, streams[sid]
        if stream in streams:
            return stream, streams[stream]
    have = sorted(set(by_dir["out"]) | set(by_dir["pub"]))
    raise DataError(f"{path}: no frames of stream {stream!r} recorded" if stream else f"{path}: no frames recorded",
                    f"streams with frames: {', '.join(have) or 'none'}")
