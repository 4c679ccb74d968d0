"""Fairness and hard edges of the worker over real loopback sockets: one greedy connection cannot
starve another (per-connection budgets, overloaded with retry_after_ms, a refused window is not
consumed), stream slots are reserved for newcomers, a full connection table answers instead of
staying silent, an oversized message is answered too_large on a connection that stays usable, and
numbers outside their sane range are refused (fps = 5e-324)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zmq

from morphostyle.model.infer.windows import FinishConfig
from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client, ClientError
from morphostyle.protocol.codec import Sequencer, decode, encode
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.worker import Worker


@pytest.fixture(scope="module")
def walk():
    from tests_helpers import synthetic_walk

    return synthetic_walk(400, fps=20.0).astype(np.float32)


def start(st, **cfg):
    return Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub=None, **cfg), log=JsonLog.null()).run_in_thread()


def test_a_greedy_connection_does_not_starve_a_healthy_one(st, walk):
    with start(st) as w:
        greedy, healthy = Client(w.endpoint), Client(w.endpoint)
        sids = [f"g{i}" for i in range(16)]
        for sid in sids:
            greedy.open_stream(sid, fps=20.0, mode="stream", hop=1, lookahead=0)
        healthy.open_stream("h", fps=20.0, mode="stream", hop=10, lookahead=4)
        for i in range(0, 200, 5):
            for sid in sids:  # 16 streams fed as fast as the socket takes it
                for k in range(i, i + 5):
                    greedy.send_window(sid, first_frame=k, positions=walk[k : k + 1])
            healthy.send_window("h", positions=walk[i : i + 5])
        healthy.close_stream("h")
        frames = list(healthy.frames("h", timeout=120))
        idx = np.concatenate([f.frame_index for f in frames])
        assert np.array_equal(idx, np.arange(200))  # every window taken, in order
        assert not [x for x in healthy.inbox if isinstance(x, m.Error)]
        greedy.drain()
        errors = [x for x in greedy.inbox if isinstance(x, m.Error)]
        over = [e for e in errors if e.code == "overloaded"]
        assert over and all(e.retry_after_ms is not None and e.retry_after_ms >= 1 for e in over)
        assert {e.code for e in errors} <= {"overloaded", "out_of_order"}
        # a refused window is not consumed: the same first_frame is taken once there is room
        first = min(over, key=lambda e: e.offending_seq)
        sid = first.stream
        taken = greedy.stats(sid).streams[0].frames_in
        time.sleep(first.retry_after_ms / 1000 + 0.5)
        greedy.inbox.clear()
        greedy.send_window(sid, first_frame=taken, positions=walk[taken : taken + 1])
        assert greedy.stats(sid).streams[0].frames_in == taken + 1
        assert not [x for x in greedy.inbox if isinstance(x, m.Error)]
        for c in (greedy, healthy):  # closed, so no backlog of this test outlives it into the next test's worker
            c.close()


def test_a_window_arriving_during_another_connections_backlog_is_served_before_the_backlog_ends(st, walk):
    """Batches are bounded in time (``batch_budget_s``, a live stream being open) and the loop reads its sockets
    between them: a live window that arrives while another connection has a backlog of 32 model windows
    running is sent before the backlog's last frames (worker send times, ``timings["send"]``). The loop before
    ran every waiting window before it read again, and the late window came after the whole backlog (this
    test failed so)."""
    source = np.resize(walk, (360, 22, 3))  # chunk mode: 360 frames = 2 model windows per stream
    with start(st, batch_budget_s=0.02) as w:
        greedy, late = Client(w.endpoint), Client(w.endpoint)
        sids = [f"g{i}" for i in range(16)]
        for sid in sids:
            greedy.open_stream(sid, fps=20.0)
        late.open_stream("late", fps=20.0, mode="stream", hop=4, lookahead=0)
        for sid in sids:
            greedy.send_window(sid, positions=source)
        sends = []
        while not sends:  # the backlog is running
            msg = greedy.recv(60)
            assert msg is not None
            if isinstance(msg, m.Frames):
                sends.append(msg.timings["send"])
        late.send_window("late", positions=walk[:20])
        got = late.recv(60)
        assert isinstance(got, m.Frames) and got.stream == "late", got
        while (msg := greedy.recv(3.0)) is not None:  # the rest of the backlog (no close: no final windows)
            if isinstance(msg, m.Frames):
                sends.append(msg.timings["send"])
        assert len(sends) >= len(sids)
        assert got.timings["send"] < max(sends), (got.timings["send"], sorted(sends))
        for c in (greedy, late):
            c.close()


def test_chunk_streams_alone_are_batched_whole_and_a_live_stream_bounds_the_batches(st, walk):
    """With only chunk-mode streams open a batch is up to max_batch windows (their answers take seconds
    anyway, so throughput wins); once a stream-mode stream is open, batches keep to batch_budget_s."""
    source = np.resize(walk, (360, 22, 3))  # 2 model windows per chunk stream
    for live, few in ((False, True), (True, False)):
        with start(st, batch_budget_s=0.001) as w:
            c = Client(w.endpoint)
            sids = [f"c{i}" for i in range(8)]
            for sid in sids:
                c.open_stream(sid, fps=20.0)
            if live:
                c.open_stream("live", fps=20.0, mode="stream", hop=4, lookahead=0)
            for sid in sids:
                c.send_window(sid, positions=source)
            n = 0
            while n < len(sids) and (msg := c.recv(60)) is not None:
                n += isinstance(msg, m.Frames)
            time.sleep(0.5)
            assert w.windows_run >= 8
            # chunk windows cost more than 1 ms each: with the budget, one window a batch
            assert (w.windows_run / w.batches >= 2) == few, (live, w.batches, w.windows_run)
            c.close()


def test_live_windows_fill_a_batch_up_to_the_live_budget_and_chunk_windows_keep_to_the_batch_budget(st, walk):
    """Stream-mode windows waiting together run as one batch while it fits ``batch_budget_live_s`` (splitting
    them only delays the last); with that budget as small as ``batch_budget_s`` they run one a batch."""
    for live_budget, many in ((1.0, True), (0.001, False)):
        with start(st, batch_budget_s=0.001, batch_budget_live_s=live_budget) as w:
            c = Client(w.endpoint)
            sids = [f"l{i}" for i in range(6)]
            for sid in sids:
                c.open_stream(sid, fps=20.0, mode="stream", hop=2, lookahead=0)
            pad = FinishConfig().still_pad  # the still frames a positions stream begins with (not sent)
            for sid in sids:  # 34 rows with the pad: 17 hops a stream, of which the first pad / 2 emit padding
                c.send_window(sid, positions=walk[:25])  # only and are not run: 12 windows a stream, 72 in all
            sent = 6 * (17 - pad // 2)
            n = 0
            while n < sent and (msg := c.recv(60)) is not None:
                n += isinstance(msg, m.Frames)
            assert sent == 72 and n == sent and w.windows_run == 72
            assert (w.windows_run / w.batches >= 3) == many and (w.windows_run / w.batches < 2) == (not many), (
                live_budget, w.batches)
            c.close()


def test_stream_slots_are_reserved_for_newcomers(st):
    with start(st) as w:
        hogs = [Client(w.endpoint) for _ in range(4)]
        opened = 0
        for n, c in enumerate(hogs):
            for i in range(16):
                try:
                    c.open_stream(f"h{n}-{i}", fps=20.0)
                    opened += 1
                except ClientError as exc:
                    assert exc.code == "too_many_streams"
        assert opened == 64 - 8  # the last 8 slots are kept
        newcomers = [Client(w.endpoint) for _ in range(4)]  # (kept: a closed client loses its streams)
        for k, c in enumerate(newcomers):  # four newcomers get two streams each
            c.open_stream(f"n{k}-0", fps=20.0)
            c.open_stream(f"n{k}-1", fps=20.0)
        with pytest.raises(ClientError) as e:
            Client(w.endpoint).open_stream("late", fps=20.0)
        assert e.value.code == "too_many_streams"


def test_a_full_connection_table_evicts_idle_peers_and_answers_instead_of_silence(st):
    with start(st, max_connections=4) as w:
        idle = [Client(w.endpoint) for _ in range(6)]  # no streams: evicted as newcomers arrive
        assert len(w.conns) <= 4
        busy = [Client(w.endpoint) for _ in range(4)]
        for i, c in enumerate(busy):
            c.open_stream(f"b{i}", fps=20.0)
        with pytest.raises(ClientError) as e:
            Client(w.endpoint, timeout=5)  # its hello is answered, not dropped
        assert e.value.code == "overloaded" and e.value.error.retry_after_ms >= 1
        busy[0].stats()  # the served connections are untouched
        for c in idle + busy:
            c.close()


def test_an_oversized_message_is_answered_too_large_and_the_connection_stays(st):
    with start(st) as w:
        sock = zmq.Context.instance().socket(zmq.DEALER)
        sock.connect(w.endpoint)
        seq = Sequencer()
        hello = encode(seq.stamp(m.Hello(client="t", msg_id="h0")))
        sock.send_multipart(hello)
        assert isinstance(decode(sock.recv_multipart(), LIMIT_CEILINGS), m.Welcome)
        big = encode(seq.stamp(m.StatsRequest(msg_id="big")))
        sock.send_multipart([*big, b"\0" * (9 * 1024 * 1024)])  # over max_message_bytes (8 MiB)
        assert sock.poll(10000)
        reply = decode(sock.recv_multipart(), LIMIT_CEILINGS)
        assert isinstance(reply, m.Error) and reply.code == "too_large"
        sock.send_multipart(encode(seq.stamp(m.StatsRequest(msg_id="s1"))))
        assert sock.poll(10000)
        assert isinstance(decode(sock.recv_multipart(), LIMIT_CEILINGS), m.StatsReply)
        sock.close(0)


@pytest.mark.parametrize("kw", [{"fps": 5e-324}, {"fps": 0.5},
                                {"source": m.Source(kind="canonical", scale=1e-300)}])
def test_numbers_outside_their_range_are_refused(st, walk, kw):
    with start(st) as w:
        c = Client(w.endpoint)
        with pytest.raises(ClientError) as e:
            c.open_stream("x", **({"fps": 20.0} | kw))
        assert e.value.code == "bad_field"
        c.open_stream("ok", fps=20.0)
        for i in range(0, 200, 20):
            c.send_window("ok", positions=walk[i : i + 20])
        c.close_stream("ok")
        assert sum(len(f.frame_index) for f in c.frames("ok", timeout=60)) == 200


def test_fair_queue_serves_round_robin_and_a_newly_waiting_connection_next():
    from morphostyle.runtime.fairness import FairQueue

    q = FairQueue()
    q.extend("busy", ["b1", "b2", "b3", "b4", "b5"])
    q.extend("other", ["o1"])
    assert [q.popleft(), q.popleft()] == ["o1", "b1"]  # "other" went first: it had nothing waiting before
    q.extend("light", ["l1"])  # not in the rotation: takes the next turn
    assert q.popleft() == "l1"
    # a connection that refills right after each of its turns keeps its place: the busy one is not starved
    got = []
    for i in range(3):
        q.extend("light", [f"l{i + 2}"])
        got += [q.popleft(), q.popleft()]
    assert got == ["b2", "l2", "b3", "l3", "b4", "l4"]
    assert [q.popleft() for _ in range(len(q))] == ["b5"]
    assert not q and q.count("busy") == 0


def test_run_cost_fits_a_fixed_and_a_per_run_part_and_ignores_bad_samples():
    from morphostyle.runtime.fairness import RunCost

    cost = RunCost(initial_s=0.01, weight=0.5)
    assert cost.estimate(3) == pytest.approx(0.03) and cost.estimate(0) == 0.0
    for _ in range(3):
        cost.add(0.2, 4)  # one batch size only: 50 ms a run, no fixed part
    assert cost.fixed_s == 0.0 and cost.per_run_s == pytest.approx(0.05)
    for i in range(60):  # batches of 1-8 runs costing 10 ms + 2 ms a run (a forward pass's fixed cost)
        n = 1 + i % 8
        cost.add(0.010 + 0.002 * n, n)
    assert cost.fixed_s == pytest.approx(0.010, abs=1e-6) and cost.per_run_s == pytest.approx(0.002, abs=1e-6)
    assert cost.estimate(5) == pytest.approx(0.020, abs=1e-5)  # a per-run mean of small batches would say 0.05+
    for _ in range(20):  # then a steady load of one batch size that fits: the fixed part is kept
        cost.add(0.010 + 0.002 * 2, 2)
    assert cost.fixed_s == pytest.approx(0.010, abs=1e-4) and cost.estimate(10) == pytest.approx(0.030, abs=1e-3)
    gpu = RunCost(weight=0.5)  # mostly fixed (20 ms a batch, 0.5 ms a run), then one size for a while
    for i in range(40):
        gpu.add(0.020 + 0.0005 * (1 + i % 8), 1 + i % 8)
    for _ in range(20):
        gpu.add(0.020 + 0.0005 * 2, 2)
    assert gpu.fixed_s == pytest.approx(0.020, abs=1e-4) and gpu.estimate(32) < 0.04
    for bad in ((float("nan"), 3), (1.0, 0), (-1.0, 2)):  # ignored
        cost.add(*bad)
    assert cost.per_run_s == pytest.approx(0.002, abs=1e-6)
    for i in range(60):  # bigger batches cheaper in all (a slope < 0): no affine fit, seconds per run
        n = 1 + i % 4
        cost.add(0.05 - 0.01 * n, n)
    assert cost.fixed_s == 0.0 and 0 < cost.per_run_s < 0.05


def test_budgets_out_of_range_are_config_errors():
    from morphostyle.errors import ConfigError

    for bad in ({"batch_budget_s": -0.01}, {"batch_budget_s": 1e9}, {"drain_budget_s": 0.0},
                {"batch_budget_s": 0.05, "batch_budget_live_s": 0.04}, {"batch_budget_live_s": 1e9},
                {"stream_window": 4}, {"stream_window": 197}):
        with pytest.raises(ConfigError):
            WorkerConfig(**bad)
