"""The broker over real processes and sockets: two ``morphostyle serve`` workers and a ``morphostyle
broker`` in front of them on loopback. Two streams through the broker land on different workers and
give the frames the same streams give on one worker directly; the broker's XPUB fans in the frames of
both workers; a duplicate stream id is refused with ``stream_exists``; replies come with increasing seq."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
import zmq

from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client, ClientCore, ClientError, collect
from morphostyle.protocol.codec import decode, decode_pub, encode
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.runtime.broker import Broker
from morphostyle.runtime.cluster_bench import broker_overhead, free_port, start_process, stop_processes

SIDS = ("walk-a", "walk-b")


def start(args: list[str]) -> tuple[subprocess.Popen, dict]:
    proc, info = start_process(args)
    assert info["event"] == "listening", info
    return proc, info


@pytest.fixture(scope="module")
def cluster():
    procs, workers = [], []
    try:
        for _ in range(2):
            bind, pub = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
            proc, info = start(["serve", "--untrained", "--threads", "1", "--device", "cpu", "--bind", bind,
                                "--pub", pub])
            procs.append(proc)
            workers.append(info)
        proc, broker = start(["broker", "--bind", f"tcp://127.0.0.1:{free_port()}",
                              "--pub", f"tcp://127.0.0.1:{free_port()}",
                              *[a for w in workers for a in ("--worker", w["endpoint"])]])
        procs.append(proc)
        yield workers, broker
    finally:
        stop_processes(procs)


@pytest.fixture(scope="module")
def walk():
    from tests_helpers import synthetic_walk

    return synthetic_walk(196, fps=20.0).astype(np.float32)  # (196, 22, 3): one chunk


def run_streams(endpoint: str, walk: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    """Both streams on one connection to ``endpoint``; each stream's collected frames."""
    with Client(endpoint, timeout=60, resume=False) as c:
        for sid in SIDS:
            c.open_stream(sid, fps=20.0, style="proud" if sid == SIDS[0] else "elderly")
        for sid in SIDS:
            for i in range(0, len(walk), 49):
                c.send_window(sid, positions=walk[i : i + 49])
            c.close_stream(sid)
        return {sid: collect(list(c.frames(sid, timeout=60))) for sid in SIDS}


def subscriber(ctx: zmq.Context, endpoint: str) -> zmq.Socket:
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoint)
    return sub


def pub_streams(sub: zmq.Socket, wait: float = 1.0) -> dict[str, int]:
    """Stream id -> frames received on ``sub`` until it is quiet for ``wait`` seconds."""
    got: dict[str, int] = {}
    while sub.poll(int(wait * 1000)):
        msg = decode_pub(sub.recv_multipart(), LIMIT_CEILINGS)
        if isinstance(msg, m.Frames):
            got[msg.stream] = got.get(msg.stream, 0) + len(msg.frame_index)
    return got


def test_broker_places_streams_on_two_workers_with_the_frames_of_one_worker(cluster, walk):
    workers, broker = cluster
    ctx = zmq.Context.instance()
    direct_subs = [subscriber(ctx, w["pub"]) for w in workers]
    fan_in = subscriber(ctx, broker["pub"])
    try:
        time.sleep(0.5)  # subscriptions reach the workers (through the broker's XSUB for fan_in)
        via = run_streams(broker["endpoint"], walk)
        landed = [pub_streams(s) for s in direct_subs]
        fanned = pub_streams(fan_in, 0.2)
    finally:
        for s in (*direct_subs, fan_in):
            s.close()
    assert [sorted(x) for x in landed] == [[SIDS[0]], [SIDS[1]]]  # least loaded: one stream each
    assert fanned == {SIDS[0]: len(via[SIDS[0]]["frame_index"]), SIDS[1]: len(via[SIDS[1]]["frame_index"])}
    direct = run_streams(workers[0]["endpoint"], walk)  # both on one worker
    for sid in SIDS:
        assert len(via[sid]["frame_index"]) >= 196
        np.testing.assert_array_equal(via[sid]["frame_index"], direct[sid]["frame_index"])
        np.testing.assert_allclose(via[sid]["positions"], direct[sid]["positions"], atol=1e-5)
    assert not np.allclose(via[SIDS[0]]["positions"], via[SIDS[1]]["positions"])  # two styles


def test_broker_refuses_a_duplicate_stream_id_and_numbers_replies_per_connection(cluster, walk):
    _, broker = cluster
    with Client(broker["endpoint"], timeout=60, resume=False) as a, \
            Client(broker["endpoint"], timeout=60, resume=False) as b:
        assert a.welcome.pub_endpoint == broker["pub"]
        a.open_stream("dup")
        a.open_stream("other")  # the second worker: a's hello replayed there, its welcome swallowed
        with pytest.raises(ClientError) as err:
            b.open_stream("dup")
        assert err.value.error.code == "stream_exists"
        with pytest.raises(ClientError) as err:
            a.open_stream("other")
        assert err.value.error.code == "stream_exists"
        stats = a.stats()  # fanned to both workers, one merged answer
        assert sorted(s.stream for s in stats.streams) == ["dup", "other"]
        b.open_stream("fresh")
        for c, sid in ((a, "dup"), (a, "other"), (b, "fresh")):
            c.send_window(sid, positions=walk)
            c.close_stream(sid)
        assert len(collect(list(b.frames("fresh", timeout=60)))["frame_index"]) >= 196

    # raw DEALER: every reply's seq increases by one per connection, although two workers answer
    ctx = zmq.Context.instance()
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(broker["endpoint"])
    try:
        c = ClientCore(time.time, "seq-check", 60.0)  # message builders and a sequencer, no socket

        def send(msg: m.Message) -> None:
            dealer.send_multipart(encode(c.seq.stamp(msg)))

        send(c.hello_msg())
        for sid in ("s1", "s2"):
            send(c.open_msg(sid))
            send(c.window_msg(sid, None, positions=walk))
            send(m.Close(stream=sid, flush=True))
        seqs, closed = [], 0
        deadline = time.monotonic() + 60
        while closed < 2 and time.monotonic() < deadline:
            if dealer.poll(1000):
                msg = decode(dealer.recv_multipart(), LIMIT_CEILINGS, accept=m.SERVER_TYPES)
                seqs.append(msg.seq)
                closed += isinstance(msg, m.Closed)
        assert closed == 2
        assert seqs == list(range(len(seqs)))
    finally:
        dealer.close()


def test_broker_forgets_a_silent_client_and_frees_its_stream_ids(cluster):
    workers, _ = cluster
    broker = Broker([w["endpoint"] for w in workers], bind="tcp://127.0.0.1:0", pub=None,
                    peer_idle_s=1.0).run_in_thread()
    try:
        with Client(broker.endpoint, timeout=30, resume=False) as a:
            assert a.welcome.pub_endpoint is None  # no XPUB: no worker's PUB named either
            a.open_stream("silent")
            a.open_stream("silent-2")
            assert sorted(broker.owner) == ["silent", "silent-2"] and broker.load == [1, 1]
            deadline = time.monotonic() + 10
            while broker.peers and time.monotonic() < deadline:
                time.sleep(0.2)
            assert not broker.peers and not broker.owner and broker.load == [0, 0]
        with Client(broker.endpoint, timeout=30, resume=False) as b:
            b.open_stream("silent")  # the id is free again, on the workers too (disconnect)
    finally:
        broker.stop()
        broker.join()


def test_broker_overhead_measures_round_trips_both_ways(cluster):
    workers, broker = cluster
    out = broker_overhead(workers[0]["endpoint"], broker["endpoint"], n=40)
    assert len(out["cases"]) == 3
    for row in out["cases"].values():
        assert 0 < row["direct_p50_ms"] <= row["direct_p99_ms"] and 0 < row["broker_p50_ms"] <= row["broker_p99_ms"]
