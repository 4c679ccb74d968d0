"""``morphostyle vmc``: a VMC-protocol bridge, so VMC receivers (Unity with EVMC4U, VSeeFace, Warudo,
VNyan) consume the worker's frames unchanged.

The bridge subscribes to the worker's PUB socket (one stream or all) and sends, for every output
frame, one OSC bundle over UDP (python-osc):

* ``/VMC/Ext/Root/Pos "root" px py pz qx qy qz qw``: the avatar's root, on the floor under the
  pelvis (x, 0, z of ``frames.root``) and turned by the stream's heading (``frames.heading``, a yaw
  about +Y);
* one ``/VMC/Ext/Bone/Pos name px py pz qx qy qz qw`` per canonical joint, named by the bone map
  (Unity ``HumanBodyBones`` by default; ``names``: another set of ``motion/names.py`` or a map of
  canonical joint -> bone name), with the bone's local position and rotation: ``Hips`` relative to
  the root, every other bone relative to its parent, its position the target body's real rest
  offset;
* ``/VMC/Ext/T`` (stream time, s) and ``/VMC/Ext/OK 1``.

Pacing: by default the bridge does not send a bundle per frame as frames arrive (the worker sends
them in bursts, a hop or a chunk at a time); each stream goes through a ``protocol/playout.py``
jitter buffer and the bridge sends one bundle per stream on a steady ``rate`` clock (60 Hz), the pose
interpolated between the 20 fps frames around that instant. The buffer adds a small delay, bounded
and reported (``playout_stats``). ``rate=0`` sends every frame as it comes (the old behaviour).

Rest and rotations: the worker's rotations are relative to the rest of ``frames.rest_offsets`` (the
target body's bones, section 1 of SPEC.md). VMC receivers treat identity local rotations as the
humanoid's T-pose, so rest and rotations are re-expressed exactly on the T-pose of
``motion/rest_pose.to_tpose`` (same world positions, same bone lengths): the ``Bone/Pos`` positions
are that T-pose's offsets, and FK of them with the rotations from the root rebuilds the worker's
joint positions. (A frames message without ``rest_offsets``, from a 1.0 worker, falls back to the
canonical directions at the frame's measured bone lengths, solved by inverse kinematics.)

Everything is then converted from MorphoStyle's right-handed frame (Y up, +Z forward, +X to the
body's left) to Unity's left-handed one (Y up, +Z forward, +X to the body's right): mirroring x maps a
position (x, y, z) to (-x, y, z) and a quaternion (w, x, y, z) to (w, x, -y, -z); VMC's order is
(x, y, z, w).
"""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zmq
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from morphostyle.errors import ConfigError
from morphostyle.model.infer.cache import LRU
from morphostyle.motion.kinematics import inverse_kinematics
from morphostyle.motion.names import NAME_SETS
from morphostyle.motion.rest_pose import rerest_rotations, rerest_skeleton, tpose_corrections
from morphostyle.motion.rotations import qinv, qmul, qrot
from morphostyle.motion.skeleton import JOINT_NAMES, PARENTS, RAW_OFFSETS, Skeleton, bone_lengths_of
from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import decode_pub, pub_topic
from morphostyle.protocol.errors import ProtocolError
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.protocol.playout import Playout, PlayoutConfig
from morphostyle.runtime.loop import StepLoop

TPOSE_CACHE = 64  # bodies whose T-pose conversion a bridge keeps

# Canonical joint -> Unity HumanBodyBones (the default bone map).
HUMAN_BONES: dict[str, str] = dict(zip(JOINT_NAMES, NAME_SETS["unity"], strict=True))


def bone_map(names: str | dict[str, str] | None = None) -> dict[str, str]:
    """Canonical joint -> bone name: a name set of ``motion/names.py`` ("unity", "mixamo", "smpl"), a JSON
    file of such a map (``{"pelvis": "Hips", ...}``, every canonical joint), or the map itself."""
    if names is None:
        return dict(HUMAN_BONES)
    if isinstance(names, str):
        if names in NAME_SETS:
            return dict(zip(JOINT_NAMES, NAME_SETS[names], strict=True))
        path = Path(names)
        if not path.is_file():
            raise ConfigError(f"bone map {names!r} is neither a name set nor a file",
                              f"use one of {', '.join(NAME_SETS)} or a JSON file mapping every canonical joint")
        try:
            names = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"bone map {path}: not readable JSON ({exc})") from None
    if not isinstance(names, dict) or set(names) != set(JOINT_NAMES) or \
            not all(isinstance(v, str) and v for v in names.values()) or len(set(names.values())) != len(names):
        raise ConfigError("a bone map names every canonical joint once, with distinct bone names",
                          f"the joints: {', '.join(JOINT_NAMES)}")
    return dict(names)


def to_unity_position(p: np.ndarray) -> np.ndarray:
    """(..., 3) right-handed -> Unity left-handed."""
    out = np.array(p, np.float64)
    out[..., 0] *= -1.0
    return out


def to_unity_quat(q: np.ndarray) -> np.ndarray:
    """(..., 4) w, x, y, z right-handed -> Unity left-handed (w, x, -y, -z), still w first."""
    out = np.array(q, np.float64)
    out[..., 2:] *= -1.0
    return out


def yaw_quat(heading: np.ndarray) -> np.ndarray:
    """(N,) yaw about +Y (0 faces +Z, positive toward +X) -> (N, 4) quaternions w, x, y, z."""
    h = np.asarray(heading, np.float64)
    out = np.zeros(h.shape + (4,))
    out[..., 0] = np.cos(h / 2)
    out[..., 2] = np.sin(h / 2)
    return out


def vmc_pose(frames: m.Frames) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the bundles of a frames message carry, in MorphoStyle's frame: root positions (N, 3) and
    rotations (N, 4), Hips position relative to the root (N, 3), T-pose offsets (22, 3) and local
    T-pose rotations (N, 22, 4) (joint 0: relative to the root)."""
    return pose_arrays(frames.positions, frames.rotations, frames.rest_offsets, frames.heading)


def tpose_of(rest: Skeleton, cache: LRU | None = None) -> tuple[Skeleton, np.ndarray]:
    """(T-pose skeleton, per-joint corrections) of a rest skeleton (``motion/rest_pose``); ``cache`` keeps
    them by the rest's offsets (a stream's body is fixed, and the paced bridge needs them every tick)."""
    key = rest.offsets.tobytes()
    hit = cache.get(key) if cache is not None else None
    if hit is None:
        corr = tpose_corrections(rest)
        hit = (rerest_skeleton(rest, corr), corr)
        if cache is not None:
            cache.put(key, hit)
    return hit


def pose_arrays(positions: np.ndarray, rotations: np.ndarray, rest_offsets: np.ndarray | None,
                heading: np.ndarray, cache: LRU | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``vmc_pose`` of N poses given as arrays: positions (N, 22, 3), local rotations (N, 22, 4) on
    ``rest_offsets`` (22, 3) (None: solved from the positions), heading (N,); ``cache``: ``tpose_of``'s."""
    pos = np.asarray(positions, np.float64)  # (N, 22, 3)
    if rest_offsets is not None:
        rest = Skeleton(JOINT_NAMES, PARENTS, np.asarray(rest_offsets, np.float64))
        rot = np.asarray(rotations, np.float64)  # (N, 22, 4) on rest
    else:
        lengths = np.median(bone_lengths_of(pos), axis=0)  # (22,)
        rest = Skeleton(JOINT_NAMES, PARENTS, RAW_OFFSETS * lengths[:, None])
        rot = inverse_kinematics(pos, rest)  # (N, 22, 4)
    tpose, corr = tpose_of(rest, cache)  # same world positions on a T-pose rest (motion/rest_pose.to_tpose)
    trot = rerest_rotations(rot, corr, rest.parents)
    root_pos = pos[:, 0].copy()  # (N, 3)
    root_pos[:, 1] = 0.0
    root_rot = yaw_quat(heading)  # (N, 4)
    inv = qinv(root_rot)
    hips = qrot(inv, pos[:, 0] - root_pos)  # (N, 3) in the root's frame
    trot = np.array(trot)
    trot[:, 0] = qmul(inv, trot[:, 0])  # Hips relative to the root
    offsets = np.array(tpose.offsets)
    offsets[0] = 0.0
    return root_pos, root_rot, hips, offsets, trot


def _message(address: str, name: str, p: np.ndarray, q: np.ndarray) -> bytes:
    msg = OscMessageBuilder(address)
    msg.add_arg(name)
    w, x, y, z = q
    for v in (p[0], p[1], p[2], x, y, z, w):
        msg.add_arg(float(v), "f")
    return msg.build()


def frame_bundles(frames: m.Frames, names: dict[str, str] | None = None) -> list[bytes]:
    """One OSC bundle (datagram bytes) per frame of a frames message; ``names``: the bone map."""
    return pose_bundles(vmc_pose(frames), np.asarray(frames.frame_index, np.float64) / 20.0, names)


def pose_bundles(pose: tuple[np.ndarray, ...], times: np.ndarray, names: dict[str, str] | None = None) -> list[bytes]:
    """One OSC bundle per pose of ``pose_arrays``' output; ``times``: (N,) stream seconds for /VMC/Ext/T."""
    names = names or HUMAN_BONES
    root_pos, root_rot, hips, offsets, rot = pose
    root_pos, root_rot = to_unity_position(root_pos), to_unity_quat(root_rot)
    hips, offsets, rot = to_unity_position(hips), to_unity_position(offsets), to_unity_quat(rot)
    out = []
    for i in range(len(root_pos)):
        b = OscBundleBuilder(IMMEDIATELY)
        b.add_content(_message("/VMC/Ext/Root/Pos", "root", root_pos[i], root_rot[i]))
        for j, joint in enumerate(JOINT_NAMES):
            b.add_content(_message("/VMC/Ext/Bone/Pos", names[joint], hips[i] if j == 0 else offsets[j], rot[i, j]))
        t = OscMessageBuilder("/VMC/Ext/T")
        t.add_arg(float(times[i]), "f")
        b.add_content(t.build())
        ok = OscMessageBuilder("/VMC/Ext/OK")
        ok.add_arg(1, "i")
        b.add_content(ok.build())
        out.append(b.build().dgram)
    return out


class VmcBridge(StepLoop):
    """PUB frames -> VMC bundles over UDP; ``run()`` until ``stop()``, a signal or ``duration``."""

    thread_name = "morphostyle-vmc"

    def __init__(self, pub: str, host: str = "127.0.0.1", port: int = 39539, *, stream: str | None = None,
                 context: zmq.Context | None = None, names: str | dict[str, str] | None = None,
                 rate: float = 60.0, playout: PlayoutConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (rate == 0 or 1 <= rate <= 1000):
            raise ConfigError(f"VMC rate {rate} is out of range", "give 1 to 1000 bundles per second, or 0 (unpaced)")
        self.names = bone_map(names)
        self.rate = rate
        self.playout_cfg = playout or PlayoutConfig(rate=rate or 60.0)
        self.clock = clock
        self.playouts: dict[str, Playout] = {}  # stream -> its jitter buffer (paced mode)
        self.tposes: LRU = LRU(TPOSE_CACHE)  # rest offsets -> T-pose and corrections (tpose_of)
        self.next_tick: float | None = None
        self.late_ticks = 0  # ticks the loop reached more than one period late
        self.finished: dict[str, dict] = {}  # playout stats of the streams played to their end
        self.ctx = context or zmq.Context.instance()
        self.sub = self.ctx.socket(zmq.SUB)
        self.sub.setsockopt(zmq.LINGER, 0)
        self.sub.setsockopt(zmq.SUBSCRIBE, b"" if stream is None else pub_topic(stream))
        self.sub.connect(pub)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.target = (host, port)
        self.bundles = 0
        self.frames_seen = 0
        self._init_loop()

    def step(self, timeout_ms: int = 50) -> int:
        """Take what the PUB socket has and send what is due; returns the bundles sent."""
        if not self.rate:
            return self._drain(timeout_ms)
        now = self.clock()
        if self.next_tick is None:
            self.next_tick = now
        wait_ms = max(math.ceil((self.next_tick - now) * 1000), 0)
        self._drain(min(wait_ms, timeout_ms))
        now = self.clock()
        if now < self.next_tick:
            return 0
        sent = self._tick(now)
        period = 1.0 / self.rate
        self.next_tick += period
        if self.next_tick < now:  # the loop fell a period behind: start the clock again from now
            self.late_ticks += 1
            self.next_tick = now + period
        return sent

    def _drain(self, timeout_ms: int) -> int:
        """Read every waiting PUB message (after waiting up to ``timeout_ms`` for one); unpaced, send
        their frames at once."""
        sent = 0
        if not self.sub.poll(timeout_ms):
            return 0
        while True:
            try:
                raw = self.sub.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return sent
            try:
                msg = decode_pub(raw, LIMIT_CEILINGS)
            except ProtocolError:
                continue
            if self.rate and isinstance(msg, m.StreamOpened) and msg.stream in self.playouts:
                del self.playouts[msg.stream]  # the stream id opened again (a resume): its frames start anew
            elif self.rate and (isinstance(msg, m.Closed) or (isinstance(msg, m.Error) and msg.fatal)):
                pl = self.playouts.get(msg.stream)
                if pl is not None:
                    pl.end()  # no more frames: play what is buffered, then forget the stream
            if isinstance(msg, m.Frames):
                self.frames_seen += len(msg.frame_index)
                if self.rate:
                    pl = self.playouts.get(msg.stream)
                    if pl is None:
                        pl = self.playouts[msg.stream] = Playout(self.playout_cfg)
                    pl.push(msg, self.clock())
                    continue
                for dgram in frame_bundles(msg, self.names):
                    self.udp.sendto(dgram, self.target)
                    sent += 1
                    self.bundles += 1

    def _tick(self, now: float) -> int:
        """One bundle per stream with a pose due at ``now``; finished streams are forgotten."""
        sent = 0
        for sid, pl in list(self.playouts.items()):
            pose = pl.sample(now)
            if pose is None:
                if pl.done(now):
                    self.finished[sid] = pl.stats()
                    del self.playouts[sid]
                continue
            arrays = pose_arrays(pose.positions[None], pose.rotations[None], pose.rest_offsets,
                                 np.array([pose.heading]), self.tposes)
            for dgram in pose_bundles(arrays, np.array([pose.t]), self.names):
                self.udp.sendto(dgram, self.target)
                sent += 1
                self.bundles += 1
            if pl.done(now):
                self.finished[sid] = pl.stats()
                del self.playouts[sid]
        return sent

    def playout_stats(self) -> dict[str, dict]:
        """Per stream (playing or finished): the delay the buffer adds, samples, underruns, clock jumps."""
        return {**self.finished, **{sid: pl.stats() for sid, pl in self.playouts.items()}}

    def close(self) -> None:
        self.sub.close(linger=0)
        self.udp.close()
