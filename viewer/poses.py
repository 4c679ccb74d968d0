"""Input motion for a live stream: (22, 3) canonical poses at 20 fps, from the procedural performer
(endless or a set length) or from a motion file (``.bvh``, ``zip::member``, ``.npz``), resampled to
20 fps. What a :class:`~morphostyle.viewer.live.StreamController` feeds to the worker.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np

from morphostyle.errors import ConfigError


def performer_poses(seed: int = 0, speed: float = 1.2, actions: tuple[str, ...] | None = None,
                    seconds: float | None = None) -> Iterator[np.ndarray]:
    """(22, 3) canonical poses of the procedural performer at 20 fps, endless or ``seconds`` long."""
    from morphostyle.viewer.procedural import PerformerConfig, ProceduralPerformer

    try:
        perf = ProceduralPerformer(PerformerConfig(seed=seed, speed=speed, fps=20.0, actions=actions))
    except ValueError as err:
        raise ConfigError(str(err)) from err
    frames = perf.frames()
    return frames if seconds is None else itertools.islice(frames, max(1, int(round(seconds * 20.0))))


def bvh_poses(path: str, seconds: float | None = None) -> np.ndarray:
    """(T, 22, 3) canonical positions of a motion file (``.bvh``, ``zip::member``, ``.npz``) at 20 fps."""
    from morphostyle.viewer.source import load_positions, resample

    pos, fps = load_positions(path)
    pos = resample(pos, fps, 20.0).astype(np.float32)
    if seconds is not None:
        pos = pos[: max(1, int(round(seconds * 20.0)))]
    if len(pos) < 8:
        raise ConfigError(f"{path} has {len(pos)} frames at 20 fps; a stream needs at least 8")
    return pos
