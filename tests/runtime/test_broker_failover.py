"""Failover behind the broker, with real processes: two ``morphostyle serve`` workers and a broker on
loopback, ten streams pushed through it, and one worker killed with SIGKILL half-way. Every stream
must still give each output frame exactly once and in order (the broker answers the dead worker's
streams with ``stream_lost``; the client re-opens them on the other worker and resends what was not
answered); the broker then serves new streams on the surviving worker only, and a 1.1 client gets
the code it knows."""

from __future__ import annotations

import numpy as np
import pytest

from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client
from morphostyle.protocol.errors import ErrorCode
from morphostyle.runtime.broker import Broker
from morphostyle.runtime.cluster_bench import cluster, failover


def test_killing_a_worker_under_ten_streams_loses_and_repeats_no_frame():
    with cluster(2, untrained=True) as cl:
        r = failover(cl, streams=10, seconds=20.0)
        assert cl.procs[0].poll() is not None  # the worker really died
        with Client(cl.broker["endpoint"], timeout=60) as c:  # new streams go to the live worker
            for i in range(3):
                c.open_stream(f"after-{i}")
            stats = c.stats()
            assert {s.stream for s in stats.streams} == {f"after-{i}" for i in range(3)}
    assert r["closed"] == 10 and r["intact"], r
    assert r["frames_per_stream"] == [400]  # 20 s at 30 fps -> 400 output frames at 20 fps, for every stream
    assert r["client_resumes"] >= 1  # the lost streams were re-opened, not merely finished elsewhere
    assert np.isfinite(r["resume_s"])


@pytest.mark.parametrize("version", ["1.2", "1.1"])
def test_the_dead_workers_streams_get_stream_lost_in_the_peers_version(version):
    with cluster(2, untrained=True) as cl:
        broker = Broker([w["endpoint"] for w in cl.workers], bind="tcp://127.0.0.1:0", pub=None).run_in_thread()
        try:
            with Client(broker.endpoint, timeout=60, resume=False, hello=False) as c:
                c.welcome = c.request(m.Hello(client="old", msg_id=c.msg_id(), version=version), m.Welcome)
                assert c.welcome.protocol == version
                c.open_stream("a")
                c.open_stream("b")  # least loaded: one stream per worker
                on0 = next(sid for sid, (_, w) in broker.owner.items() if w == 0)
                cl.procs[0].kill()
                got = c.recv(10.0)
                assert isinstance(got, m.Error) and got.stream == on0 and got.fatal and got.version == version
                assert got.code == (ErrorCode.STREAM_LOST if version == "1.2" else ErrorCode.SHUTTING_DOWN)
                assert on0 not in broker.owner and broker.alive == [False, True]
                c.open_stream(on0)  # the id is free; placed on the live worker
                assert broker.owner[on0][1] == 1
        finally:
            broker.stop()
            broker.join()


def test_bench_workers_command_reports_capacity_overhead_and_failover(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "cluster.json"
    run = subprocess.run([sys.executable, "-m", "morphostyle", "bench", "--workers", "2", "--quick", "--untrained",
                          "--streams", "4", "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "scale-out" in run.stdout and "failover" in run.stdout
    r = json.loads(out.read_text())
    assert r["ok"] and r["one_worker"]["intact"] and r["broker"]["intact"] and r["failover"]["intact"]
    assert r["one_worker"]["streams_real_time"] > 0 and r["scale_out"] > 0
    assert set(r["broker_overhead"]["cases"]) == {"heartbeat, no stream", "stats of a stream",
                                                  "heartbeat, streams on 2 workers"}


def test_the_only_worker_restarting_behind_the_broker_resumes_every_stream():
    """One worker behind the broker, killed and started again on the same endpoints: while it is down the
    client's re-opens are refused with ``overloaded`` and tried again; once it is back every stream goes on,
    each output frame once and in order."""
    from morphostyle.runtime.cluster_bench import intact, push_streams, start_process

    with cluster(1, untrained=True) as cl:
        w = cl.workers[0]

        def restart() -> None:
            cl.procs[0].kill()
            cl.procs[0].wait(10)
            proc, info = start_process(["serve", "--untrained", "--threads", "1", "--device", "cpu",
                                        "--bind", w["endpoint"], "--pub", w["pub"]])
            cl.procs.append(proc)
            assert info["event"] == "listening", info

        run = push_streams(cl.broker["endpoint"], 4, 20.0, tag="rs", kill=(300, restart))
    assert intact(run), {k: len(v) for k, v in run["index"].items()}
    assert run["resumes"] >= 1


def test_a_fanned_request_whose_workers_all_die_is_answered():
    """A ``stats_request`` fanned to two workers that both stop before answering (frozen with SIGSTOP,
    then killed) gets the broker's own ``overloaded`` with a retry hint, not silence until the client's
    timeout."""
    import signal
    import time

    from morphostyle.protocol.client import ClientError

    with cluster(2, untrained=True) as cl:
        broker = Broker([w["endpoint"] for w in cl.workers], bind="tcp://127.0.0.1:0", pub=None).run_in_thread()
        try:
            with Client(broker.endpoint, timeout=30, resume=False) as c:
                c.open_stream("a")
                c.open_stream("b")  # one stream per worker: the request fans out to both
                assert sorted(w for _, w in broker.owner.values()) == [0, 1]
                for p in cl.procs:
                    p.send_signal(signal.SIGSTOP)
                msg = c.stats_msg()
                c.send(msg)
                time.sleep(0.3)  # the request reached both (frozen) workers
                for p in cl.procs:
                    p.kill()
                t0 = time.monotonic()
                with pytest.raises(ClientError) as err:
                    while True:  # the two streams' stream_lost come first
                        got = c.recv(10.0)
                        assert got is not None, "no answer to the fanned request"
                        if isinstance(got, m.Error) and got.reply_to == msg.msg_id:
                            raise ClientError(got)
                assert err.value.code == ErrorCode.OVERLOADED.value
                assert err.value.error.retry_after_ms and time.monotonic() - t0 < 10
        finally:
            broker.stop()
            broker.join()
