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
        bridge = VmcBridge(w.pub_endpoint, "127.0.0.1", udp.getsockname()[1], stream="v", names="mixamo")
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
