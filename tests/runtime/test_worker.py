"""The worker over real sockets on loopback (tcp://127.0.0.1 random ports and ipc): concurrent streams,
ordering, continuity, PUB copies, live set_style, every worker-level error (each changes nothing
else), idle clean-up on an injected clock, shutdown, a bounded fuzz run, record then replay --verify,
export, the engine reference client, the VMC bridge (a real UDP receiver) and ``morphostyle stream``."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import zmq

from morphostyle.model.infer.windows import FinishConfig
from morphostyle.protocol import messages as m
from morphostyle.protocol.client import AsyncClient, Client, ClientError
from morphostyle.protocol.codec import decode_pub, encode
from morphostyle.protocol.errors import ProtocolError
from morphostyle.protocol.limits import Limits
from morphostyle.runtime.clock import ManualClock
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.export import collect
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.worker import Worker

REPO = __import__("pathlib").Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def walk():
    from tests_helpers import synthetic_walk

    return synthetic_walk(450, fps=30.0).astype(np.float32)  # 15 s at 30 fps


def start(st, tmp_path=None, transport="tcp", clock=None, **cfg):
    if transport == "ipc":
        bind, pub = f"ipc://{tmp_path}/w.sock", f"ipc://{tmp_path}/p.sock"
    else:
        bind, pub = "tcp://127.0.0.1:0", "tcp://127.0.0.1:0"
    kw = {"clock": clock} if clock is not None else {}
    return Worker(st, WorkerConfig(bind=bind, pub=pub, **cfg), log=JsonLog.null(), **kw).run_in_thread()


def play(c, sid, walk, n=15):
    for i in range(0, len(walk), n):
        c.send_window(sid, positions=walk[i : i + n])


@pytest.mark.parametrize("transport", ["tcp", "ipc"])
def test_concurrent_streams_are_ordered_continuous_and_published(st, walk, transport, tmp_path):
    w = start(st, tmp_path, transport)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"s1\x00")
    sub.connect(w.pub_endpoint)
    time.sleep(0.5)  # the subscription reaches the PUB socket
    try:
        a, b = Client(w.endpoint), Client(w.endpoint)
        a.open_stream("s1", fps=30.0, style="proud", target="tall")
        a.open_stream("s2", fps=30.0, style="elderly", target="child", mode="stream", hop=10, lookahead=6)
        b.open_stream("s3", fps=30.0, style="proud", target="tall")
        for i in range(0, len(walk), 15):  # interleaved, as live sources would send
            for c, sid in ((a, "s1"), (a, "s2"), (b, "s3")):
                c.send_window(sid, positions=walk[i : i + 15])
        for c, sid in ((a, "s1"), (a, "s2"), (b, "s3")):
            c.close_stream(sid)
        out = {sid: list(c.frames(sid, timeout=30)) for c, sid in ((a, "s1"), (a, "s2"), (b, "s3"))}
        for sid, frames in out.items():
            d = collect(frames)
            assert np.array_equal(d["frame_index"], np.arange(300)), sid  # 449 / 30 s at 20 fps, all of them
            assert d["source_frame"][-1] == 449 and np.all(np.diff(d["source_frame"]) >= 0)
            assert frames[-1].final and not any(f.final for f in frames[:-1])
        s1, s3 = collect(out["s1"]), collect(out["s3"])
        assert np.allclose(s1["positions"], s3["positions"], atol=1e-4)  # same input and parameters
        steps = np.linalg.norm(np.diff(s1["root"], axis=0), axis=-1)
        bounds = np.cumsum([len(f.frame_index) for f in out["s1"]])[:-1] - 1
        assert steps[bounds].max() <= np.delete(steps, bounds).max()
        pubbed = []
        while sub.poll(500):
            msg = decode_pub(sub.recv_multipart())
            if isinstance(msg, m.Frames):
                pubbed.append(msg)
        assert len(pubbed) == len(out["s1"])
        assert all(m.same(p.replace(seq=0), f.replace(seq=0)) for p, f in zip(pubbed, out["s1"], strict=True))
        a.close()
        b.close()
    finally:
        sub.close(0)
        w.stop()
        w.join()


def test_every_client_message_class_has_a_handler(st):
    w = Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub=None), log=JsonLog.null())
    assert set(w.handlers) == {m.MESSAGE_TYPES[t] for t in m.CLIENT_TYPES}


def test_live_set_style_is_acknowledged_and_applied_from_the_next_chunk(st, walk):
    with start(st) as w:
        c = Client(w.endpoint)
        c.open_stream("plain", fps=30.0, style="proud")
        c.open_stream("live", fps=30.0, style="proud")
        play(c, "plain", walk)
        play(c, "live", walk[:150])
        ack = c.set_style("live", "elderly", crossfade=20)
        assert ack.of == "set_style" and ack.style_id == "preset:elderly" and ack.effective_frame == 0
        play(c, "live", walk[150:])
        for sid in ("plain", "live"):
            c.close_stream(sid)
        plain, live = collect(list(c.frames("plain"))), collect(list(c.frames("live")))
        assert np.abs(plain["positions"] - live["positions"]).max() > 1e-3
        c.open_stream("late", fps=30.0, style="proud")
        play(c, "late", walk[:360])  # 240 canonical frames: window 0 (rows 0..196) is planned
        ack = c.set_style("late", "elderly")
        play(c, "late", walk[360:])
        c.close_stream("late")
        late = collect(list(c.frames("late")))
        eff = ack.effective_frame
        assert eff == 164 - FinishConfig().still_pad  # window 1's first row, less the still lead the stream began with
        assert np.allclose(late["positions"][:eff], plain["positions"][:eff], atol=1e-4)
        assert np.abs(late["positions"][eff + 40 :] - plain["positions"][eff + 40 :]).max() > 1e-3
        c.close()


def test_every_worker_error_is_typed_and_changes_nothing_else(st, walk):
    cfg = dict(limits=Limits(max_streams_per_client=2))
    with start(st, **cfg) as w:
        c = Client(w.endpoint)
        c.open_stream("ok", fps=30.0, style="proud", target="tall")
        play(c, "ok", walk[:150])

        def code(fn):
            with pytest.raises(ClientError) as e:
                fn()
            return e.value.code

        assert code(lambda: c.open_stream("ok", fps=30.0)) == "stream_exists"
        assert code(lambda: c.open_stream("x", style="sassy")) == "unknown_preset"
        assert code(lambda: c.open_stream("x", target="giant")) == "unknown_preset"
        assert code(lambda: c.open_stream("x", style=m.Style(kind="cached", style_id="ref:nope"))) == "unknown_style_id"
        assert code(lambda: c.open_stream("x", source=m.Source(kind="rig", name="nope"))) == "unknown_rig"
        with pytest.raises(ProtocolError) as bad_beta:  # Target.beta has exactly 6 values (SPEC 1.1): bad_field
            c.open_stream("x", target=[0.5] * 4)
        assert bad_beta.value.code == "bad_field"
        assert code(lambda: c.set_alpha("nope", 1.0)) == "unknown_stream"
        c.open_stream("second", fps=30.0)
        assert code(lambda: c.open_stream("third", fps=30.0)) == "too_many_streams"
        other = Client(w.endpoint)  # another connection cannot touch our stream
        assert code(lambda: other.set_alpha("ok", 1.0)) == "unknown_stream"
        # windows: out-of-order first_frame, wrong joint count, features for the wrong rate, stale seq
        errs = []
        c.send_window("ok", first_frame=3, positions=walk[:5])
        c.send_window("ok", first_frame=150, positions=walk[:5, :10])
        c.send_window("ok", first_frame=150, features=np.zeros((4, 263), np.float32))
        stale = m.Window(stream="ok", first_frame=150, positions=walk[150:155], seq=1, ts=1.0)
        c.sock.send_multipart(encode(stale))
        c.sock.send_multipart(encode(m.Hello(client="future", version="2.0", seq=10**9, ts=1.0)))
        while len(errs) < 5:
            msg = c.recv(10)
            if isinstance(msg, m.Error):
                errs.append(msg.code)
        assert errs == ["out_of_order", "input_mismatch", "input_mismatch", "out_of_order", "bad_version"]
        c.next_frame["ok"] = 150
        play(c, "ok", walk[150:])  # the stream goes on as if nothing had happened
        c.close_stream("ok")
        got = collect(list(c.frames("ok")))
        ref = Client(w.endpoint)
        ref.open_stream("ref", fps=30.0, style="proud", target="tall")
        play(ref, "ref", walk)
        ref.close_stream("ref")
        want = collect(list(ref.frames("ref")))
        assert np.allclose(got["positions"], want["positions"], atol=1e-4)
        stats = c.stats()
        assert stats.open_streams == 1 and [s.stream for s in stats.streams] == ["second"]
        for x in (c, other, ref):
            x.close()


def test_vanished_client_streams_are_closed_after_the_heartbeat_timeout(st, walk):
    clock = ManualClock()
    with start(st, clock=clock, heartbeat_s=5.0, watch_disconnects=False) as w:  # the idle path alone
        sub = zmq.Context.instance().socket(zmq.SUB)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(w.pub_endpoint)
        time.sleep(0.2)
        gone = Client(w.endpoint)
        gone.open_stream("ghost", fps=30.0)
        play(gone, "ghost", walk[:30])
        assert gone.stats().streams[0].frames_in == 30  # a round trip: the worker has taken the window
        gone.close()  # vanishes without close
        clock.advance(14.0)
        time.sleep(0.2)
        assert "ghost" in w.streams  # not yet: 14 s < 3 x 5 s
        clock.advance(2.0)
        closed = None
        deadline = time.monotonic() + 10
        while closed is None and time.monotonic() < deadline:
            if sub.poll(200):
                msg = decode_pub(sub.recv_multipart())
                if isinstance(msg, m.Closed):
                    closed = msg
        assert closed is not None and closed.reason == "idle" and closed.frames_in == 30
        again = Client(w.endpoint)
        again.open_stream("ghost", fps=30.0)  # the id is free again
        again.close()
        sub.close(0)


def test_shutdown_sends_computed_frames_and_closes_every_stream(st, walk):
    w = start(st)
    c = Client(w.endpoint)
    c.open_stream("s", fps=30.0)
    play(c, "s", walk[:330])  # one full chunk computed
    c.stats()  # a round trip: every window was taken
    w.stop()
    w.join()
    msgs = []
    while (x := c.recv(2)) is not None:
        msgs.append(x)
    frames = [x for x in msgs if isinstance(x, m.Frames)]
    assert frames and frames[0].frame_index[0] == 0
    assert isinstance(msgs[-1], m.Closed) and msgs[-1].reason == "shutdown"
    c.close()


def test_fuzz_leaves_a_concurrent_healthy_stream_unaffected():
    from morphostyle.runtime.fuzz import run_fuzz

    report = run_fuzz(count=4000, seed=1, max_seconds=20)
    assert report["healthy_ok"], report
    assert report["malformed_sent"] == report["replies"] == 4000
    assert report["healthy_frames_out"] == report["healthy_frames_sent"] > 0


def test_record_then_replay_verify_a_multi_stream_session_and_export(st, walk, tmp_path):
    from morphostyle.motion.bvh import read_bvh
    from morphostyle.runtime.cli import register
    from morphostyle.runtime.record import Recorder
    from morphostyle.runtime.replay import replay

    path = tmp_path / "s.msess"
    with start(st) as w:
        rec = Recorder(str(path), listen="tcp://127.0.0.1:0", connect=w.endpoint, pub=w.pub_endpoint).run_in_thread()
        a, b = Client(rec.endpoint), Client(rec.endpoint)
        a.open_stream("r1", fps=30.0, style="proud")
        b.open_stream("r2", fps=30.0, style="elderly", target="child", mode="stream", hop=12, lookahead=4)
        b.open_stream("r3", fps=30.0, style=m.Style(kind="reference", positions=walk[:60], fps=30.0))
        for i in range(0, len(walk), 15):
            a.send_window("r1", positions=walk[i : i + 15])
            b.send_window("r2", positions=walk[i : i + 15])
            b.send_window("r3", positions=walk[i : i + 15])
            if i == 150:
                a.set_style("r1", "elderly")
        b.send_window("r2", first_frame=0, positions=walk[:3])  # an error is recorded and replayed too
        for c, sid in ((a, "r1"), (b, "r2"), (b, "r3")):
            c.close_stream(sid)
            assert list(c.frames(sid))
        time.sleep(0.3)
        rec.stop()
        rec.join()
        a.close()
        b.close()
    with start(st) as w2:  # a fresh worker, same checkpoint and device
        report = replay(str(path), w2.endpoint, speed="max", verify=True)
    assert report.ok, report.as_dict()
    assert report.compared >= 12 and report.expected == report.received
    with start(st) as w3:  # at the recorded pace too
        paced = replay(str(path), w3.endpoint, speed=1, verify=True)
    assert paced.ok and paced.compared == report.compared, paced.as_dict()
    with start(st, overlap=16) as other:  # a worker that computes differently is caught
        bad = replay(str(path), other.endpoint, speed="max", verify=True)
    assert not bad.ok and bad.mismatches
    import argparse

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    out = tmp_path / "r1.bvh"
    args = parser.parse_args(["export", str(path), "-o", str(out), "--stream", "r1"])
    assert args.func(args) == 0
    bvh = read_bvh(str(out))
    # 300 output frames at 20 fps, written at the stream's 30 fps source rate: the same 15 s within a frame
    assert abs(bvh.num_frames - 450) <= 1 and abs(bvh.frame_time - 1 / 30) < 1e-6 and bvh.num_joints == 22


def test_engine_reference_client_speaks_the_protocol_by_hand(st):
    with start(st) as w:
        run = subprocess.run([sys.executable, str(REPO / "scripts" / "engine_client.py"), "--connect", w.endpoint,
                              "--seconds", "11"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["frames_out"] == int((11 * 30 - 1) / 30 * 20) + 1 and report["latency_frames"] == 196


def test_vmc_bridge_sends_one_osc_bundle_per_frame_to_a_udp_receiver(st, walk):
    from pythonosc.osc_bundle import OscBundle

    from morphostyle.runtime.vmc import HUMAN_BONES, VmcBridge

    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(10)
    got: list[bytes] = []

    def receive():  # a real receiver, reading while the bridge sends
        try:
            while len(got) < 100:
                got.append(udp.recvfrom(65536)[0])
        except OSError:
            pass

    import threading

    rx = threading.Thread(target=receive, daemon=True)
    rx.start()
    with start(st) as w:
        bridge = VmcBridge(w.pub_endpoint, "127.0.0.1", udp.getsockname()[1], stream="v", rate=0).run_in_thread()
        time.sleep(1.0)  # the SUB socket's subscription reaches the PUB socket
        c = Client(w.endpoint)
        c.open_stream("v", fps=30.0)
        play(c, "v", walk[:150])
        c.close_stream("v")
        frames = collect(list(c.frames("v")))
        rx.join(10)
        bundles = [OscBundle(d) for d in got]
        bridge.stop()
        bridge.join()
        c.close()
    udp.close()
    assert len(bundles) == 100
    msgs = [(x.address, x.params) for x in bundles[0]]
    bones = {p[0]: p[1:] for a, p in msgs if a == "/VMC/Ext/Bone/Pos"}
    assert set(bones) == set(HUMAN_BONES.values()) and ("/VMC/Ext/OK", [1]) in msgs
    hips = np.array(bones["Hips"][:3])
    ours = frames["positions"][0, 0]
    assert np.allclose(hips, [-ours[0], ours[1], ours[2]], atol=1e-5)  # x mirrored into Unity's frame
    assert bones["LeftUpperArm"][0] < 0 < bones["RightUpperArm"][0]  # a Unity avatar's left is -X
    for name, p in bones.items():
        assert abs(np.linalg.norm(p[3:]) - 1) < 1e-4, name


def test_stream_command_plays_a_real_bvh_and_writes_bvh_and_npz(st, shared_data, tmp_path):
    import argparse

    from morphostyle.motion.bvh import read_bvh
    from morphostyle.runtime.cli import register

    src = f"{shared_data}/bandai-namco/dataset-2/data.zip::data/dataset-2_walk_normal_001.bvh"
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    with start(st) as w:
        for out in ("out.bvh", "out.npz"):
            args = parser.parse_args(["stream", src, "--style", "proud", "--body", "tall", "-o",
                                      str(tmp_path / out), "--rate", "max", "--connect", w.endpoint])
            assert args.func(args) == 0
    from morphostyle.motion.names import joint_names

    bvh = read_bvh(str(tmp_path / "out.bvh"))
    assert abs(bvh.num_frames - 272) <= 1 and bvh.num_joints == 22  # at the source's 30 fps, the same duration
    data = np.load(tmp_path / "out.npz")
    pos, _ = bvh.reordered(joint_names("mixamo")).global_positions()  # Mixamo names, T-pose rest by default
    assert np.abs(pos - data["joints"]).max() < 1e-3  # the BVH plays the streamed positions


def test_asyncio_client(st, walk):
    async def go(endpoint):
        c = await AsyncClient.connect(endpoint)
        await c.open_stream("a", fps=30.0, style="proud")
        for i in range(0, 300, 15):
            await c.send_window("a", positions=walk[i : i + 15])
        await c.close_stream("a")
        frames = [f async for f in c.frames("a")]
        c.close()
        return frames

    with start(st) as w:
        frames = asyncio.run(go(w.endpoint))
    assert np.array_equal(collect(frames)["frame_index"], np.arange(200))


def test_serve_stops_cleanly_on_sigterm(walk, tmp_path):
    import signal

    from morphostyle.runtime.cluster_bench import free_port

    bind, pub = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "morphostyle", "serve", "--untrained", "--threads", "1",
                             "--bind", bind, "--pub", pub, "--record", str(tmp_path / "served.msess")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert json.loads(proc.stdout.readline())["event"] == "listening"
        c = Client(bind, timeout=30)
        c.open_stream("s", fps=30.0)
        play(c, "s", walk[:330])
        c.stats()  # the windows were taken
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
        msgs = []
        while (x := c.recv(2)) is not None:
            msgs.append(x)
        assert isinstance(msgs[-1], m.Closed) and msgs[-1].reason == "shutdown"
        # the computed frames were sent (window 0's 164 rows, less the still lead the stream began with)
        assert sum(len(x.frame_index) for x in msgs if isinstance(x, m.Frames)) >= 164 - FinishConfig().still_pad
        c.close()
        logs = [json.loads(line) for line in proc.stderr.read().splitlines() if line.startswith("{")]
        assert {"worker_started", "stream_opened", "stream_closed", "worker_stopped"} <= {x["event"] for x in logs}
        from morphostyle.protocol.session import read_session

        _, records, truncated = read_session(tmp_path / "served.msess")
        assert not truncated and {r.direction for r in records} == {"in", "out", "pub"}
    finally:
        if proc.poll() is None:
            proc.kill()


def test_bench_pieces_run_and_report_ratios(st):
    from morphostyle.runtime.bench import BenchReport, chunk_latency, simulate

    report = BenchReport()
    chunk_latency(st, report, reps=1)
    assert [r["unit"] for r in report.rows] == ["ms", "ms"] and all(r["ratio"] > 0 for r in report.rows)
    dt, out = simulate(st, 2, 3.0, "stream", True, True, 10, 4)
    assert dt > 0 and len(out["positions"]) == 60
    assert "| model latency per 196-frame chunk, batch 1 |" in report.table()
    from morphostyle.runtime.bench import BenchConfig, live_window

    live = BenchReport()
    live_window(st, live, BenchConfig(quick=True, capacity_seconds=2.0))
    (row,) = live.rows
    assert row["unit"] == "streams" and row["ours"] > 0 and row["naive"] > 0 and "root-aligned" in row["note"]


def test_hostile_but_well_formed_streams_fail_alone(st, walk):
    """A stream whose source makes no sense (positions of 1e8 m) fails alone (fatal input_mismatch);
    a reference motion that would resample to millions of frames is refused before allocation; a
    healthy stream beside them is untouched."""
    with start(st) as w:
        c = Client(w.endpoint)
        c.open_stream("good", fps=30.0)
        with pytest.raises(ClientError) as e:
            c.open_stream("slow", style=m.Style(kind="reference", positions=walk[:100], fps=0.001))
        assert e.value.code == "input_mismatch"
        c.open_stream("huge", fps=30.0, source=m.Source(kind="canonical", scale=1000.0))
        huge = walk * 1.0e5
        huge[::2] *= -1.0
        for i in range(0, 330, 15):
            c.send_window("good", positions=walk[i : i + 15])
            c.send_window("huge", positions=huge[i : i + 15])
        c.close_stream("good")
        good = list(c.frames("good"))
        assert np.array_equal(collect(good)["frame_index"], np.arange(220))
        with pytest.raises(ClientError) as e:
            list(c.frames("huge"))
        assert e.value.code == "input_mismatch" and e.value.error.fatal
        c.close()


def test_played_at_replays_arrivals_through_the_paced_client():
    from morphostyle.runtime.bench import played_at

    def frames(first: int, n: int) -> m.Frames:
        idx = np.arange(first, first + n, dtype=np.int64)
        rot = np.zeros((n, 22, 4), np.float32)
        rot[..., 0] = 1.0
        return m.Frames(stream="s", frame_index=idx, source_frame=idx, positions=np.zeros((n, 22, 3), np.float32),
                        rotations=rot, root=np.zeros((n, 3), np.float32), heading=np.zeros(n, np.float32),
                        timings={})

    arrivals = [(10.0 + 0.2 * k, frames(4 * k, 4)) for k in range(20)]  # hop 4 every 0.2 s
    play = played_at(arrivals)
    assert sorted(play) == list(range(80))  # every frame played once
    t = np.array([play[f] for f in range(80)])
    assert np.all(np.diff(t) >= 0)
    for at, msg in arrivals:
        assert all(play[int(f)] >= at - 1e-9 for f in msg.frame_index)  # never before it arrived
    steady = np.diff(t[8:])  # 20 fps frames played 1/20 s apart (to the 60 Hz sampling grid)
    assert np.all(np.abs(steady - 0.05) < 1 / 60 + 1e-9)


def test_the_live_row_runs_through_a_broker_and_replays_a_predicting_client(st):
    """``sockets`` in stream mode against a broker in front of two real serve processes (untrained model): every
    frame arrives in order, and the same arrivals replayed through a client predicting one frame period ahead
    play no later at the median than through the interpolating one (its initial delay is 50 ms shorter)."""
    from morphostyle.runtime.bench import BenchConfig, BenchReport, sockets
    from morphostyle.runtime.cluster_bench import cluster

    report = BenchReport()
    with cluster(2, untrained=True) as cl:
        got = sockets(st, report, BenchConfig(quick=True), "stream", 2, 0, "live", window=1, naive=False,
                      endpoint=cl.broker["endpoint"])
    assert got["intact"]
    e50, e99 = got["allin_extrapolating_ms"]
    assert 0 < e50 <= got["allin_p50_ms"] and e99 > 0
    j0, j1 = got["shown_jitter_mm"]
    assert j0 > 0 and j1 > 0
    assert any("predicting 50 ms" in r["what"] for r in report.rows)
