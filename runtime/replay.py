"""``morphostyle replay``: re-send a recorded session's inputs to a worker and compare the outputs.

Every client of the recording gets its own DEALER again, and its recorded inbound messages are
sent byte for byte, in the recorded order, at the recorded pace (``speed`` 1, or any factor) or back
to back (``max``). With ``verify`` the replies are compared with the recorded ones, per client and per
(stream, message type) in order, with ``messages.same`` after setting aside what a replay cannot
reproduce: send times and sequence numbers in headers (the interleaving of replies on a connection
is timing), ``frames.timings``, ``welcome.pub_endpoint``, heartbeats and stats replies. Float arrays of
``frames`` are compared within ``atol`` (default 1e-4; 0 means bitwise): a batched forward pass
rounds differently from a smaller batch (by about 1e-8), and the batches a replay forms depend on
timing. Outputs equal only on the same checkpoint and device: the welcome's checkpoint is compared.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import zmq

from morphostyle.errors import DataError
from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import decode
from morphostyle.protocol.errors import ProtocolError
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.protocol.session import read_session

SKIP_TYPES = frozenset({"heartbeat", "stats_reply"})
FLOAT_FIELDS = ("positions", "rotations", "root", "heading", "rest_offsets")


@dataclass
class ReplayReport:
    sent: int = 0
    expected: int = 0
    received: int = 0
    compared: int = 0
    max_abs_diff: float = 0.0
    mismatches: list[str] = field(default_factory=list)
    verified: bool = False
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.verified and not self.mismatches

    def as_dict(self) -> dict[str, Any]:
        return {"sent": self.sent, "expected": self.expected, "received": self.received, "compared": self.compared,
                "max_abs_diff": self.max_abs_diff, "ok": self.ok, "verified": self.verified,
                "mismatches": self.mismatches[:20], "wall_s": round(self.wall_s, 3)}


def _decode(frames: Any) -> m.Message | None:
    try:
        return decode(frames, LIMIT_CEILINGS)
    except ProtocolError:
        return None


def _normal(msg: m.Message) -> m.Message:
    out = replace(msg, seq=0, ts=0.0)
    if isinstance(out, m.Frames):
        out = replace(out, timings={})
    if isinstance(out, m.Welcome):
        out = replace(out, pub_endpoint=None)
    return out


def compare(a: m.Message, b: m.Message, atol: float) -> tuple[bool, float]:
    """(equal, largest float difference) of a recorded and a replayed message."""
    a, b = _normal(a), _normal(b)
    if isinstance(a, m.Frames) and isinstance(b, m.Frames) and atol > 0:
        diff = 0.0
        for name in FLOAT_FIELDS:
            x, y = getattr(a, name), getattr(b, name)
            if x is None or y is None:  # optional arrays (rest_offsets): both absent or both present
                if x is not y:
                    return False, float("inf")
                continue
            if x.shape != y.shape:
                return False, float("inf")
            diff = max(diff, float(np.abs(x.astype(np.float64) - y).max()))
        rest = {n: getattr(a, n) for n in FLOAT_FIELDS}
        return m.same(replace(b, **rest), a) and diff <= atol, diff
    return m.same(a, b), 0.0


def _groups(msgs: list[m.Message]) -> dict[tuple[str | None, str], list[m.Message]]:
    out: dict[tuple[str | None, str], list[m.Message]] = {}
    for msg in msgs:
        if msg.TYPE not in SKIP_TYPES:
            out.setdefault((msg.stream, msg.TYPE), []).append(msg)
    return out


def replay(path: str, endpoint: str, *, speed: str | float = "max", verify: bool = False, atol: float = 1e-4,
           timeout: float = 120.0, quiet_s: float = 3.0, context: zmq.Context | None = None) -> ReplayReport:
    header, records, truncated = read_session(path)
    inputs = [r for r in records if r.direction == "in"]
    if not inputs:
        raise DataError(f"{path}: the session has no inbound messages to replay")
    recorded: dict[bytes, list[m.Message]] = {}
    for r in records:
        if r.direction == "out":
            msg = _decode(r.frames)
            if msg is not None:
                recorded.setdefault(r.peer or b"", []).append(msg)
    factor = None if str(speed) == "max" else float(speed)
    ctx = context or zmq.Context.instance()
    socks: dict[bytes, zmq.Socket] = {}
    got: dict[bytes, list[m.Message]] = {}
    poller = zmq.Poller()
    report = ReplayReport(expected=sum(len(v) for v in recorded.values()))

    def drain(wait_ms: int) -> int:
        n = 0
        events = dict(poller.poll(wait_ms)) if socks else {}
        for owner, sock in socks.items():
            while sock in events:
                try:
                    frames = sock.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                msg = _decode(frames)
                if msg is not None:
                    got.setdefault(owner, []).append(msg)
                    n += 1
        return n

    t_start = time.monotonic()
    t_rec0 = inputs[0].t
    try:
        for rec in inputs:
            peer = rec.peer or b""
            if peer not in socks:
                s = ctx.socket(zmq.DEALER)
                s.setsockopt(zmq.LINGER, 0)
                s.setsockopt(zmq.RCVHWM, 0)
                s.connect(endpoint)
                socks[peer] = s
                poller.register(s, zmq.POLLIN)
            if factor:
                delay = t_start + (rec.t - t_rec0) / factor - time.monotonic()
                if delay > 0:
                    drain(0)
                    time.sleep(delay)
            socks[peer].send_multipart(list(rec.frames))
            report.sent += 1
            drain(0)
        deadline = time.monotonic() + timeout
        last = time.monotonic()
        while time.monotonic() < deadline:
            if all(len(got.get(p, [])) >= len(v) for p, v in recorded.items()):
                break
            if drain(50):
                last = time.monotonic()
            elif time.monotonic() - last > quiet_s:
                break
    finally:
        for s in socks.values():
            s.close(linger=0)
    report.received = sum(len(v) for v in got.values())
    report.wall_s = time.monotonic() - t_start
    if not verify:
        return report
    report.verified = True
    if truncated:
        report.mismatches.append("the session file is truncated: its last record was cut")
    for peer, msgs in recorded.items():
        want, have = _groups(msgs), _groups(got.get(peer, []))
        for key in sorted(set(want) | set(have), key=str):
            a, b = want.get(key, []), have.get(key, [])
            if len(a) != len(b):
                report.mismatches.append(f"peer {peer.hex()[:8]} {key}: {len(a)} recorded, {len(b)} replayed")
            for i, (x, y) in enumerate(zip(a, b, strict=False)):
                ok, diff = compare(x, y, atol)
                report.compared += 1
                report.max_abs_diff = max(report.max_abs_diff, diff if np.isfinite(diff) else 0.0)
                if not ok:
                    report.mismatches.append(f"peer {peer.hex()[:8]} {key} #{i}: differs (max diff {diff:.3g})")
    return report
