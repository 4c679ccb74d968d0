"""Damaged session files: a session recorded from a real worker over loopback sockets, then damaged (a
flipped byte in a frames record and in a window record, garbage between two records, a torn tail). The
reader refuses it naming the damaged record's byte offset; ``morphostyle export`` says so and points to
``--salvage``, which recovers every other record, byte for byte, and says what it dropped."""

from __future__ import annotations

import argparse
import json
import struct
import time

import numpy as np
import pytest
import torch

from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client
from morphostyle.protocol.codec import decode
from morphostyle.protocol.errors import SessionError
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.protocol.session import MAGIC, read_session
from morphostyle.runtime.cli import register
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.export import salvage_session
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.record import Recorder
from morphostyle.runtime.worker import Worker

PREFIX = struct.Struct("<II")


def record_spans(data: bytes) -> list[tuple[int, int]]:
    """(offset, length) of every record after the header."""
    pos = len(MAGIC) + PREFIX.size + PREFIX.unpack_from(data, len(MAGIC))[0]
    spans = []
    while pos < len(data):
        n = PREFIX.size + PREFIX.unpack_from(data, pos)[0]
        spans.append((pos, n))
        pos += n
    return spans


def export(args: list[str], capsys) -> dict:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    ns = parser.parse_args(["export", *args])
    assert ns.func(ns) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from tests_helpers import synthetic_walk

    from morphostyle.model.infer.stylizer import Stylizer

    torch.set_num_threads(1)
    walk = synthetic_walk(450, fps=30.0).astype(np.float32)
    path = tmp_path_factory.mktemp("sess") / "s.msess"
    cfg = WorkerConfig(bind="tcp://127.0.0.1:0", pub="tcp://127.0.0.1:0")
    with Worker(Stylizer.untrained(seed=0), cfg, log=JsonLog.null()).run_in_thread() as w:
        rec = Recorder(str(path), listen="tcp://127.0.0.1:0", connect=w.endpoint, pub=w.pub_endpoint).run_in_thread()
        c = Client(rec.endpoint)
        c.open_stream("r1", fps=30.0, style="proud", mode="stream", hop=15, lookahead=0)
        for i in range(0, len(walk), 15):
            c.send_window("r1", positions=walk[i : i + 15])
        c.close_stream("r1")
        assert list(c.frames("r1"))
        time.sleep(0.3)
        rec.stop()
        rec.join()
        c.close()
    return path


def test_a_damaged_session_is_refused_naming_the_byte_and_salvaged(session, tmp_path, capsys):
    data = session.read_bytes()
    _, records, truncated = read_session(session)
    assert not truncated and len(records) > 20
    spans = record_spans(data)
    assert len(spans) == len(records)
    kinds = []
    for r in records:
        msg = decode(r.frames, LIMIT_CEILINGS)
        kinds.append((r.direction, type(msg)))
    frames_at = [i for i, k in enumerate(kinds) if k == ("out", m.Frames)]
    windows_at = [i for i, k in enumerate(kinds) if k == ("in", m.Window)]
    hit_frames, hit_window = frames_at[len(frames_at) // 2], windows_at[len(windows_at) // 3]
    junk_after = frames_at[3 * len(frames_at) // 4]  # garbage bytes inserted after this record
    bad = bytearray(data)
    for i in (hit_frames, hit_window):
        off, n = spans[i]
        bad[off + n // 2] ^= 0xFF  # inside the payload: its CRC no longer matches
    junk = bytes(range(7, 7 + 37))
    cut = spans[junk_after][0] + spans[junk_after][1]
    damaged = bytes(bad[:cut]) + junk + bytes(bad[cut:]) + b"\x05\x00"  # and a torn tail
    path = tmp_path / "damaged.msess"
    path.write_bytes(damaged)
    shift = lambda off: off + (len(junk) if off >= cut else 0)  # noqa: E731

    first = min(spans[hit_frames][0], spans[hit_window][0])
    assert first < cut
    with pytest.raises(SessionError) as e:  # the reader stops at the first damage, naming its byte offset
        read_session(path)
    assert f"record at byte {first} is damaged" in str(e.value) and "not the last one" in str(e.value), str(e.value)
    out = tmp_path / "r1.npz"
    with pytest.raises(SessionError) as e:  # export says so, and what to do
        export([str(path), "-o", str(out)], capsys)
    assert f"byte {first}" in str(e.value) and "--salvage" in e.value.hint

    kept, report = salvage_session(path)
    lost = {hit_frames, hit_window}
    assert [r.frames for r in kept] == [r.frames for i, r in enumerate(records) if i not in lost]
    expected = sorted([(cut, len(junk)), (shift(spans[hit_frames][0]), spans[hit_frames][1]),
                       (shift(spans[hit_window][0]), spans[hit_window][1]), (len(damaged) - 2, 2)])
    assert sorted((o, n) for o, n, _ in report.dropped) == expected, report.dropped
    reasons = dict(((o, r) for o, _, r in report.dropped))
    assert reasons[shift(spans[hit_frames][0])] == "CRC mismatch"
    assert "truncated" in reasons[len(damaged) - 2]

    res = export([str(path), "-o", str(out), "--salvage"], capsys)
    lost_frames = decode(records[hit_frames].frames, LIMIT_CEILINGS)
    n_all = len({int(x) for i in frames_at for x in decode(records[i].frames, LIMIT_CEILINGS).frame_index})
    assert res["frames"] == n_all - len(lost_frames.frame_index)
    assert res["salvage"]["records"] == len(records) - 2
    assert res["salvage"]["frame_gaps"] == [[int(lost_frames.frame_index[0]), int(lost_frames.frame_index[-1]) + 1]]
    assert {d["offset"] for d in res["salvage"]["dropped"]} == {o for o, _ in expected}
    assert np.load(out)["joints"].shape[0] == res["frames"]  # the one .npz schema (motion/output.py)
    clean = export([str(session), "-o", str(tmp_path / "clean.npz"), "--salvage"], capsys)
    assert clean["salvage"]["dropped"] == [] and clean["frames"] == n_all
