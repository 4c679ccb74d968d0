"""``morphostyle stream``: play a BVH into a worker at its native rate (or as fast as possible) and
write the stylised output.

By default the BVH's own skeleton goes over the wire as a declared rig (joint names, parents, rest
offsets in metres) with its global joint positions at the file's frame rate, and the worker maps it
to the canonical joints by name (``motion/rigs.py``); ``--source canonical`` converts the file here
instead (``motion.convert.load_canonical``: any rig, units and up axis detected) and sends canonical
positions at 20 fps. Windows of ``--window`` frames are sent on the source clock (``--rate native``)
or back to back (``--rate max``); the output is written as BVH or .npz (``runtime/export.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client
from morphostyle.runtime.export import collect, write_outputs


@dataclass(frozen=True)
class PlayConfig:
    endpoint: str = "tcp://127.0.0.1:5555"  # the worker's ROUTER
    style: str = "proud"  # a style preset
    body: str = "neutral"  # a body preset or a description
    alpha: float | None = None  # stylisation strength (None: the worker's model default, welcome.alpha_default)
    caption: str | None = None  # routing caption
    mode: str = "chunk"  # chunk | stream
    hop: int | None = None  # stream mode
    lookahead: int | None = None  # stream mode
    window: int = 3  # source frames per window message
    rate: str = "native"  # native | max
    source: str = "declared"  # declared (the BVH's rig, mapped by the worker) | canonical (converted here)
    stream: str = "play-1"  # stream id
    timeout: float = 60.0  # seconds to wait for the last frames
    fps: float | None = None  # output frame rate (None: the source's)
    rest: str = "tpose"  # BVH rest pose: tpose | canonical
    names: str = "mixamo"  # BVH joint names: mixamo | unity | smpl


def source_of(path: str, how: str) -> tuple[m.Source, np.ndarray, float]:
    """(Source, positions (T, J, 3) metres, fps) of a BVH file for the wire."""
    from morphostyle.motion.bvh import read_bvh

    if how == "canonical":
        from morphostyle.motion.convert import load_canonical

        cm = load_canonical(path)
        return m.Source(kind="canonical"), cm.positions.astype(np.float32), cm.fps
    bvh = read_bvh(path)
    pos, _ = bvh.global_positions()  # (T, J, 3) metres
    sk = m.Skeleton(joint_names=tuple(bvh.names), parents=tuple(bvh.parents),
                    offsets=np.asarray(bvh.offsets, np.float32), name=bvh.names[0][:64])
    return m.Source(kind="declared", skeleton=sk), pos.astype(np.float32), bvh.fps


def target_of(body: str) -> m.Target:
    from morphostyle.motion.body.presets import PRESETS

    return m.Target(kind="preset", name=body) if body in PRESETS else m.Target(kind="text", text=body)


def play(path: str, out: str, cfg: PlayConfig = PlayConfig()) -> dict[str, float]:
    source, pos, fps = source_of(path, cfg.source)
    with Client(cfg.endpoint, timeout=cfg.timeout, name="morphostyle-stream 0.1") as c:
        c.open_stream(cfg.stream, source=source, fps=fps, target=target_of(cfg.body),
                      style=m.Style(kind="preset", name=cfg.style), alpha=cfg.alpha, caption=cfg.caption,
                      mode=cfg.mode, hop=cfg.hop, lookahead=cfg.lookahead)
        t0 = time.monotonic()
        got: list[m.Frames] = []
        for i in range(0, len(pos), cfg.window):
            if cfg.rate == "native":
                delay = t0 + (i + cfg.window - 1) / fps - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            c.send_window(cfg.stream, positions=pos[i : i + cfg.window])
            c.drain()  # keep the socket drained while playing
        c.close_stream(cfg.stream)
        got = list(c.frames(cfg.stream, timeout=cfg.timeout))
    data = collect(got)
    write_outputs(data, out, cfg.fps if cfg.fps is not None else fps, cfg.rest, cfg.names)  # the source's rate
    lat = [f.timings["send"] - f.timings["recv"] for f in got]
    return {"source_frames": float(len(pos)), "frames": float(len(data["frame_index"])),
            "messages": float(len(got)), "wall_s": time.monotonic() - t0, "max_latency_s": float(max(lat))}
