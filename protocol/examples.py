"""Example messages: one or more valid instances of every message type (``protocol/SPEC.md`` section 5).

Deterministic (seeded) and small; the codec tests round-trip them, the fuzz tests mutate their
encodings, the socket tests send them through ZeroMQ, and client authors can print them to see what a
well-formed message of each type looks like on the wire.
"""

from __future__ import annotations

import numpy as np

from morphostyle.protocol import constants as C
from morphostyle.protocol import messages as m
from morphostyle.protocol.limits import DEFAULT_LIMITS


def _quats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    q = rng.normal(size=(*shape, 4)).astype(np.float32)  # (..., 4) w, x, y, z
    return (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype(np.float32)


def declared_skeleton(num_joints: int = 5) -> m.Skeleton:
    """A small chain rig (as a BVH would declare it)."""
    names = tuple(f"Joint{j}" for j in range(num_joints))
    parents = (-1, *range(num_joints - 1))
    offsets = np.zeros((num_joints, 3), np.float32)  # (J, 3)
    offsets[1:, 1] = 10.0  # centimetres up the chain
    return m.Skeleton(joint_names=names, parents=parents, offsets=offsets, name="chain")


def canonical_skeleton(scale: float = 1.0) -> m.Skeleton:
    offsets = np.full((C.NUM_JOINTS, 3), 0.1 * scale, np.float32)  # (22, 3) metres (not a real body)
    offsets[0] = 0.0
    return m.Skeleton(joint_names=C.JOINT_NAMES, parents=C.PARENTS, offsets=offsets)


def example_messages(seed: int = 0, frames: int = 8) -> list[m.Message]:
    """Valid messages covering every type and every kind of source, target, style and window."""
    rng = np.random.default_rng(seed)
    f32 = np.float32
    n = frames
    sk = declared_skeleton()
    ref_feat = rng.normal(size=(40, C.FEATURE_DIM)).astype(f32)  # (R, 263)
    ref_pos = rng.normal(size=(30, C.NUM_JOINTS, 3)).astype(f32)  # (R, 22, 3)
    out: list[m.Message] = [
        m.Hello(client="morphostyle-test 0.1", capabilities=("pub",), msg_id="h1"),
        m.Welcome(server="morphostyle 0.1", protocol="1.0", checkpoint="untrained-0000", limits=DEFAULT_LIMITS,
                  capabilities=("chunk", "stream", "pub"), style_presets=("proud", "elderly"),
                  body_presets=("neutral", "tall", "child"), rigs=("bandai", "cmu"),
                  pub_endpoint="tcp://127.0.0.1:5556", reply_to="h1"),
        m.OpenStream(stream="s1", source=m.Source(kind="canonical"), fps=20.0,
                     target=m.Target(kind="preset", name="tall"), style=m.Style(kind="preset", name="proud")),
        m.OpenStream(stream="s2", source=m.Source(kind="rig", name="bandai", scale=0.01), fps=30.0,
                     target=m.Target(kind="beta", beta=(0.5, 0.2, 0.9, 0.5, 0.4, 0.6)),
                     style=m.Style(kind="reference", features=ref_feat), alpha=1.0,
                     caption="a person walks proudly", mode="stream", hop=10, lookahead=10),
        m.OpenStream(stream="s3", source=m.Source(kind="declared", skeleton=sk,
                                                  joint_map={"Joint0": "pelvis", "Joint1": "spine1"}),
                     fps=60.0, target=m.Target(kind="text", text="a 190 cm tall heavy man"),
                     style=m.Style(kind="reference", positions=ref_pos, fps=30.0), alpha=0.0),
        m.OpenStream(stream="s4", source=m.Source(kind="canonical"), fps=20.0,
                     target=m.Target(kind="skeleton", skeleton=canonical_skeleton()),
                     style=m.Style(kind="cached", style_id="style-7f3a")),
        m.StreamOpened(stream="s1", style_id="style-7f3a", body_id="body-tall", mode="chunk",
                       chunk_frames=C.CHUNK_FRAMES, fps=C.CANONICAL_FPS, latency_frames=C.CHUNK_FRAMES),
        m.StreamOpened(stream="s2", style_id="style-0001", body_id="body-beta-1", mode="stream",
                       chunk_frames=C.CHUNK_FRAMES, fps=C.CANONICAL_FPS, latency_frames=20, hop=10, lookahead=10),
        m.Window(stream="s1", first_frame=0, positions=rng.normal(size=(n, C.NUM_JOINTS, 3)).astype(f32)),
        m.Window(stream="s3", first_frame=n, rotations=_quats(rng, (n, 5)),
                 root=rng.normal(size=(n, 3)).astype(f32)),
        m.Window(stream="s1", first_frame=2 * n, features=rng.normal(size=(n, C.FEATURE_DIM)).astype(f32)),
        m.Frames(stream="s1", frame_index=np.arange(5, 5 + n, dtype=np.int64),
                 source_frame=np.arange(n, dtype=np.int64) * 3 // 2,
                 positions=rng.normal(size=(n, C.NUM_JOINTS, 3)).astype(f32),
                 rotations=_quats(rng, (n, C.NUM_JOINTS)), root=rng.normal(size=(n, 3)).astype(f32),
                 heading=rng.uniform(-np.pi, np.pi, size=n).astype(f32),
                 timings={"recv": 1.5e9, "start": 1.5e9 + 0.001, "end": 1.5e9 + 0.004}, final=True),
        m.SetStyle(stream="s1", style=m.Style(kind="preset", name="elderly"), caption="walks slowly",
                   crossfade=20, msg_id="c-12"),
        m.SetBody(stream="s1", target=m.Target(kind="preset", name="child")),
        m.SetAlpha(stream="s1", alpha=0.75, crossfade=0),
        m.Ack(stream="s1", of="set_style", effective_frame=392, style_id="style-0002", reply_to="c-12"),
        m.Close(stream="s1", flush=False),
        m.Closed(stream="s1", reason="client", frames_in=100, frames_out=98),
        m.Error(code="unknown_stream", message="no stream 's9' is open", offending_seq=41, stream="s9"),
        m.Error(code="malformed", message="header frame is not msgpack\nsecond line", fatal=True),
        m.Heartbeat(),
        m.StatsRequest(),
        m.StatsRequest(stream="s1"),
        m.StatsReply(uptime_s=12.5, open_streams=1, streams=(
            m.StreamStats(stream="s1", mode="chunk", frames_in=100, frames_out=98, queue_depth=2, dropped=0,
                          errors=1, latency_p50_s=0.012, latency_p99_s=0.03),
        )),
    ]
    for i, msg in enumerate(out):
        object.__setattr__(msg, "seq", i)
        object.__setattr__(msg, "ts", 1.7e9 + i * 0.05)
    return out
