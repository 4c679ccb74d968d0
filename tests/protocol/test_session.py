"""Session-file tests: write and read back, truncated tails at every cut, bad headers, damage, a killed writer.

The killed-writer test runs a real recorder in a subprocess, SIGKILLs it while it is writing, and
checks that the file reads back with every complete record intact and at most the last one lost.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import msgpack
import pytest

from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import encode
from morphostyle.protocol.errors import SessionError
from morphostyle.protocol.examples import example_messages
from morphostyle.protocol.session import MAGIC, SessionReader, SessionWriter, read_session
from morphostyle.protocol.version import PROTOCOL_VERSION

EXAMPLES = example_messages()


def _write(path, msgs=EXAMPLES, **kw):
    clock = iter(float(i) for i in range(10_000))
    with SessionWriter(path, meta={"checkpoint": "ck-1", "device": "cpu"}, clock=lambda: next(clock), **kw) as w:
        for i, msg in enumerate(msgs):
            w.write_message(("in", "out", "pub")[i % 3], msg, peer=b"client-1" if i % 3 != 2 else None)
    return path


def test_write_then_read(tmp_path):
    path = _write(tmp_path / "a.mss")
    header, records, truncated = read_session(path)
    assert not truncated
    assert header.protocol == PROTOCOL_VERSION and header.meta == {"checkpoint": "ck-1", "device": "cpu"}
    assert header.created == 0.0
    assert len(records) == len(EXAMPLES)
    for i, (rec, msg) in enumerate(zip(records, EXAMPLES, strict=True)):
        assert rec.direction == ("in", "out", "pub")[i % 3]
        assert rec.t == float(i + 1)
        assert rec.peer == (b"client-1" if i % 3 != 2 else None)
        assert rec.frames == tuple(bytes(f) for f in encode(msg))  # byte-exact, as on the wire
        assert m.same(rec.message(), msg)


def test_writer_refuses_to_overwrite_and_bad_input(tmp_path):
    path = _write(tmp_path / "a.mss")
    with pytest.raises(FileExistsError):
        SessionWriter(path)
    with SessionWriter(path, overwrite=True) as w:
        with pytest.raises(ValueError):
            w.write("sideways", [b"x", b"y"])
        with pytest.raises(ValueError):
            w.write("in", [b"x"], t=float("nan"))
    with pytest.raises(ValueError):
        w.write("in", [b"x"])  # closed
    assert read_session(path)[1] == []
    with pytest.raises(ValueError):
        SessionWriter(tmp_path / "b.mss", meta={"x": [1, 2]})


@pytest.mark.parametrize("last, stride", [(20, 1), (11, 37)], ids=["heartbeat-every-byte", "frames-sampled"])
def test_every_truncation_of_the_tail_loses_only_the_last_record(tmp_path, last, stride):
    path = _write(tmp_path / "full.mss", [EXAMPLES[0], EXAMPLES[8], EXAMPLES[last]])
    data = path.read_bytes()
    _, full, _ = read_session(path)
    last_len = len(data) - _offset_of_last_record(path)
    cut_path = tmp_path / "cut.mss"
    for cut in [*range(1, last_len, stride), last_len - 1]:
        cut_path.write_bytes(data[: len(data) - cut])
        _, records, truncated = read_session(cut_path)
        assert truncated, cut
        assert [r.frames for r in records] == [r.frames for r in full[:-1]], cut
    cut_path.write_bytes(data[: len(data) - last_len])  # cut exactly at a record boundary: clean
    _, records, truncated = read_session(cut_path)
    assert not truncated and len(records) == len(full) - 1


def _offset_of_last_record(path) -> int:
    with SessionReader(path) as reader:
        offset = reader._f.tell()
        for _ in reader:
            last = offset
            offset = reader._f.tell()
    return last


def test_bad_headers(tmp_path):
    good = _write(tmp_path / "g.mss").read_bytes()
    cases = {
        "empty": b"",
        "magic": b"NOTASESS" + good[8:],
        "text": b"hello world, this is not a session file",
        "short-header": good[:12],
    }
    for name, data in cases.items():
        p = tmp_path / f"{name}.mss"
        p.write_bytes(data)
        with pytest.raises(SessionError, match="session file|truncated|magic"):
            read_session(p)
    # a future format version: refused, with a hint
    head = msgpack.packb({"format": "morphostyle-session", "format_version": 99, "protocol": "1.0",
                          "created": 0.0, "meta": {}})
    import struct
    import zlib
    p = tmp_path / "future.mss"
    p.write_bytes(MAGIC + struct.pack("<II", len(head), zlib.crc32(head)) + head)
    with pytest.raises(SessionError, match="format version 99") as info:
        read_session(p)
    assert info.value.hint
    # a header that is not ours
    head = msgpack.packb({"format": "something-else"})
    p.write_bytes(MAGIC + struct.pack("<II", len(head), zlib.crc32(head)) + head)
    with pytest.raises(SessionError, match="format"):
        read_session(p)


def test_damage_before_the_last_record_is_an_error(tmp_path):
    path = _write(tmp_path / "d.mss", EXAMPLES[:5])
    data = bytearray(path.read_bytes())
    data[60] ^= 0xFF  # inside the first message record
    path.write_bytes(bytes(data))
    with pytest.raises(SessionError, match="damaged|record"):
        read_session(path)


def test_absurd_record_length_is_not_allocated(tmp_path):
    path = _write(tmp_path / "l.mss", EXAMPLES[:2])
    data = path.read_bytes()
    import struct
    path.write_bytes(data + struct.pack("<II", 0xFFFFFFF0, 0))  # a length far past the end: truncated tail
    _, records, truncated = read_session(path)
    assert truncated and len(records) == 2


_RECORDER = r"""
import sys, time
import numpy as np
from morphostyle.protocol import messages as m
from morphostyle.protocol.session import SessionWriter
w = SessionWriter(sys.argv[1])
pos = np.zeros((512, 22, 3), np.float32)
i = 0
while True:
    w.write_message("in", m.Window(stream="s1", first_frame=i * 512, positions=pos, seq=i))
    i += 1
    if i == 20:
        print("ready", flush=True)
"""


def test_recorder_killed_mid_write_loses_at_most_the_last_record(tmp_path):
    path = tmp_path / "killed.mss"
    proc = subprocess.Popen([sys.executable, "-c", _RECORDER, str(path)], stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    _, records, truncated = read_session(path)
    assert len(records) >= 20
    for i, rec in enumerate(records):
        msg = rec.message()
        assert msg.seq == i and msg.first_frame == i * 512
    size = path.stat().st_size
    record_size = len(msgpack.packb({"d": "in", "t": 0.0, "p": None, "f": [bytes(f) for f in encode(
        m.Window(stream="s1", first_frame=0, positions=records[0].message().positions))]})) + 8
    # whatever is left after the last complete record is less than one record
    assert size - _end_of_records(path) < record_size + 64
    assert truncated == (size != _end_of_records(path))


def _end_of_records(path) -> int:
    with SessionReader(path) as reader:
        end = reader._f.tell()
        for _ in reader:
            end = reader._f.tell()
    return end
