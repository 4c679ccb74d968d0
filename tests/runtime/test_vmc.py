"""The VMC bridge, received by a real UDP socket and parsed with python-osc: FK of the ``Bone/Pos``
local positions (the target body's rest, on a T-pose) and rotations from ``Root/Pos`` rebuilds the
worker's joint positions within 1 cm; bone maps; the Unity frame is x-mirrored."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle

from morphostyle.errors import ConfigError
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.names import NAME_SETS
from morphostyle.motion.rotations import qmul, qrot
from morphostyle.motion.skeleton import JOINT_NAMES, PARENTS
from morphostyle.protocol.client import Client, collect
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.synth import synthetic_walk
from morphostyle.runtime.vmc import HUMAN_BONES, VmcBridge, bone_map, frame_bundles
from morphostyle.runtime.worker import Worker


def _unmirror_p(p):
    return np.array([-p[0], p[1], p[2]])


def _unmirror_q(xyzw):
    x, y, z, w = xyzw
    return np.array([w, x, -y, -z])


def rebuild(bundle: OscBundle, names: dict[str, str]) -> np.ndarray:
    """World joint positions (22, 3) in MorphoStyle's frame from one VMC bundle."""
    msgs = {}
    for msg in bundle:
        msgs.setdefault(msg.address, {})[msg.params[0]] = msg.params[1:]
    root = msgs["/VMC/Ext/Root/Pos"]["root"]
    bones = msgs["/VMC/Ext/Bone/Pos"]
    rp, rq = _unmirror_p(root[:3]), _unmirror_q(root[3:])
    pos, glob = np.zeros((22, 3)), np.zeros((22, 4))
    for j, joint in enumerate(JOINT_NAMES):
        b = bones[names[joint]]
        lp, lq = _unmirror_p(b[:3]), _unmirror_q(b[3:])
        parent_p, parent_q = (rp, rq) if PARENTS[j] < 0 else (pos[PARENTS[j]], glob[PARENTS[j]])
        pos[j] = parent_p + qrot(parent_q, lp)
        glob[j] = qmul(parent_q, lq)
    return pos


def test_vmc_bundles_rebuild_the_worker_frames_within_a_centimetre(st):
    walk = synthetic_walk(120, 30.0)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(10)
    got: list[bytes] = []
    names = bone_map("mixamo")

    def receive() -> None:
        try:
            while True:
                got.append(udp.recvfrom(65536)[0])
        except OSError:
            pass

    rx = threading.Thread(target=receive, daemon=True)
    rx.start()
    w = Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub="tcp://127.0.0.1:0"), log=JsonLog.null()).run_in_thread()
    try:
        bridge = VmcBridge(w.pub_endpoint, "127.0.0.1", udp.getsockname()[1], stream="v", names="mixamo", rate=0)
        bridge.run_in_thread()
        time.sleep(1.0)  # the SUB socket's subscription reaches the PUB socket
        c = Client(w.endpoint)
        c.open_stream("v", fps=30.0, target="tall", mode="stream", hop=16, lookahead=16)
        for i in range(0, len(walk), 15):
            c.send_window("v", positions=walk[i : i + 15])
        c.close_stream("v")
        frames = list(c.frames("v"))
        want = collect(frames)
        deadline = time.monotonic() + 10
        while len(got) < len(want["positions"]) and time.monotonic() < deadline:
            time.sleep(0.05)
        bridge.stop()
        bridge.join()
        c.close()
    finally:
        w.stop()
        w.join()
        udp.close()
    assert len(got) == len(want["positions"]) > 60
    assert all(f.rest_offsets is not None for f in frames)
    worst = 0.0
    for dgram, target in zip(got, want["positions"], strict=True):
        bundle = OscBundle(dgram)
        worst = max(worst, float(np.abs(rebuild(bundle, names) - target).max()))
    assert worst < 0.01, worst
    bones = {x.params[0]: x.params[1:] for x in OscBundle(got[10]) if x.address == "/VMC/Ext/Bone/Pos"}
    assert set(bones) == set(NAME_SETS["mixamo"])
    # Bone/Pos positions are the body's rest bones: their lengths are the worker's bone lengths
    rest = np.asarray(frames[0].rest_offsets, np.float64)
    for j in range(1, 22):
        assert abs(np.linalg.norm(bones[names[JOINT_NAMES[j]]][:3]) - np.linalg.norm(rest[j])) < 1e-4
    # Root/Pos is on the floor under the pelvis and turned by the heading; Hips is relative to it
    root = next(x.params for x in OscBundle(got[10]) if x.address == "/VMC/Ext/Root/Pos")
    assert root[2] == 0.0 and abs(root[1] + want["root"][10][0]) < 1e-4  # x mirrored into Unity's frame


def test_bone_maps():
    assert bone_map() == HUMAN_BONES and bone_map("unity") == HUMAN_BONES
    assert bone_map("smpl") == {j: j for j in JOINT_NAMES}
    with pytest.raises(ConfigError):
        bone_map("nope")
    with pytest.raises(ConfigError):
        bone_map({"pelvis": "Hips"})


def test_frames_without_rest_offsets_still_rebuild_the_positions():
    from morphostyle.protocol import messages as m

    pos = synthetic_walk(8, 20.0).astype(np.float32)
    f = m.Frames(stream="s", frame_index=np.arange(8), source_frame=np.arange(8), positions=pos,
                 rotations=np.tile(np.array([1, 0, 0, 0], np.float32), (8, 22, 1)), root=pos[:, 0].copy(),
                 heading=np.zeros(8, np.float32), timings={})
    for dgram, target in zip(frame_bundles(f), pos, strict=True):
        assert float(np.abs(rebuild(OscBundle(dgram), HUMAN_BONES) - target).max()) < 0.01


def test_paced_bridge_sends_sixty_interpolated_bundles_a_second_from_bursty_frames(st):
    """Default (paced) bridge: a stream-mode stream sends 20 fps frames in bursts of a hop; the bridge
    sends one bundle every 1/60 s, its pose interpolated between the frames around that instant."""
    walk = synthetic_walk(150, 30.0)  # 5 s at 30 fps
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(0.5)
    got: list[tuple[float, bytes]] = []
    running = threading.Event()
    running.set()

    def receive() -> None:
        while running.is_set():
            try:
                got.append((time.monotonic(), udp.recvfrom(65536)[0]))
            except TimeoutError:
                continue
            except OSError:
                return

    rx = threading.Thread(target=receive, daemon=True)
    rx.start()
    names = bone_map("unity")
    w = Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub="tcp://127.0.0.1:0"), log=JsonLog.null()).run_in_thread()
    try:
        bridge = VmcBridge(w.pub_endpoint, "127.0.0.1", udp.getsockname()[1], stream="p").run_in_thread()
        time.sleep(1.0)  # the SUB socket's subscription reaches the PUB socket
        c = Client(w.endpoint)
        c.open_stream("p", fps=30.0, mode="stream", hop=4, lookahead=2)
        t0 = time.monotonic()
        for i in range(0, len(walk), 3):  # at the performer's rate
            time.sleep(max(t0 + (i + 3) / 30.0 - time.monotonic(), 0.0))
            c.send_window("p", positions=walk[i : i + 3])
        c.close_stream("p")
        frames_msgs = list(c.frames("p"))
        want = collect(frames_msgs)
        deadline = time.monotonic() + 10
        while "p" not in bridge.finished and time.monotonic() < deadline:
            time.sleep(0.05)
        stats = bridge.playout_stats()["p"]
        bridge.stop()
        bridge.join()
        c.close()
    finally:
        running.clear()
        w.stop()
        w.join()
        rx.join(2)
        udp.close()
    bundles = [OscBundle(d) for _, d in got]
    stream_t = np.array([next(x.params[0] for x in b if x.address == "/VMC/Ext/T") for b in bundles])
    n_frames = len(want["positions"])
    assert abs(len(bundles) - (n_frames - 1) / 20.0 * 60.0) < 0.15 * len(bundles)  # 60 a second of motion
    assert np.all(np.diff(stream_t) >= -1e-6)  # never back in time
    steps = np.diff(stream_t)
    assert np.mean(np.abs(steps - 1 / 60) < 5e-3) > 0.8  # steady: 1/60 s of motion per bundle (thread wake-ups jitter)
    arrivals = np.array([t for t, _ in got])
    assert np.percentile(np.diff(arrivals), 95) < 0.05  # no bursts (generous: a shared machine)
    assert stats["delay_s"] <= 1.5 and stats["samples"] == len(bundles)
    # each bundle is the worker's motion at its stream time: the frame itself where the time falls on one,
    # otherwise FK of the two frames' local rotations slerped (an independent slerp, below) from the lerped
    # root on the stream's rest, within 1 cm (as unpaced)
    rest = frames_msgs[-1].rest_offsets.astype(np.float64)  # (22, 3)
    frame_t = want["frame_index"] / 20.0
    for b, t in zip(bundles, stream_t, strict=True):
        k = min(int(np.searchsorted(frame_t, t, side="right")) - 1, n_frames - 2)
        a = float(np.clip((t - frame_t[k]) * 20.0, 0.0, 1.0))
        rot = _slerp(want["rotations"][k].astype(np.float64), want["rotations"][k + 1].astype(np.float64), a)
        root = (1 - a) * want["root"][k] + a * want["root"][k + 1]
        expected, _ = forward_kinematics(rot, root, rest, PARENTS)  # (22, 3)
        err = float(np.abs(rebuild(b, names) - expected).max())
        assert err < 0.01, (t, a, err)


def _slerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (..., 4), the shorter way round."""
    dot = (q0 * q1).sum(-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    s = np.sin(theta)
    out = np.where(small, (1 - w) * q0 + w * q1,
                   (np.sin((1 - w) * theta) * q0 + np.sin(w * theta) * q1) / np.where(small, 1.0, s))
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def test_bench_vmc_row_puts_the_paced_bridge_beside_the_naive_one(st):
    from morphostyle.runtime.bench import BenchConfig, BenchReport, vmc_pacing

    report = BenchReport()
    vmc_pacing(st, report, BenchConfig(quick=True))
    rows = {r["what"]: r for r in report.rows}
    worst = rows["VMC: largest gap between bundles"]
    assert worst["unit"] == "ms" and worst["ours"] > 0 and worst["naive"] > 0
    assert worst["ours"] < worst["naive"]  # hop bursts (a gap per hop) against a steady 60 Hz
    assert "VMC: 99th-percentile gap between bundles" in rows


def test_vmc_command_refuses_bad_pacing_options_with_a_clear_error(capsys):
    from morphostyle.cli import main

    for bad in (["--extrapolate-ms", "400"], ["--delay", "-1"], ["--osc", "127.0.0.1:0"]):
        assert main(["vmc", *bad, "--duration", "0.1"]) == 1
        err = capsys.readouterr().err
        assert "Traceback" not in err and ("out of range" in err or "no valid port" in err)
