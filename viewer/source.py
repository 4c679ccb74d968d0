"""Frame sources: what the renderer, ``morphostyle render`` and the window loop consume.

A frame source is an iterable of :class:`~morphostyle.viewer.scene.ViewFrame` (per-actor joint
positions (22, 3) in metres, labels, colours, overlay text) with a frame rate ``fps`` and, if it is
finite, ``num_frames`` (None for a live or endless source). Three kinds live here: a
:class:`ClipSource` (one or more clips of (T, 22, 3) positions played side by side, resampled to
an output rate), a :class:`ProceduralSource` (the procedural performer, endless) and, through
:func:`open_source`, any file a registered opener understands: ``.bvh`` and ``archive.zip::member``
(converted to the canonical skeleton) and ``.npz`` (a ``joints`` or ``positions`` (T, 22, 3)
array, as the clip cache writes, with an optional ``fps``). The runtime's recorded sessions (and
a live worker subscription) plug in by registering an opener for their suffix with
:func:`register_opener` or by implementing :class:`FrameSource`. Conventions: Y up, +Z forward,
metres; actors are laid out along X (first actor on the left of the default camera).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from morphostyle.errors import ConfigError, DataError
from morphostyle.motion.resample import resample_positions
from morphostyle.motion.skeleton import NUM_JOINTS
from morphostyle.viewer.scene import Actor, Overlay, ViewFrame, side_offsets


@runtime_checkable
class FrameSource(Protocol):
    """An iterable of ViewFrames at ``fps``; ``num_frames`` is None when it is live or endless."""

    fps: float
    num_frames: int | None

    def __iter__(self) -> Iterator[ViewFrame]: ...


@dataclass(frozen=True)
class Clip:
    """One actor's motion: positions (T, 22, 3) metres at ``fps``, its label and colour."""

    positions: np.ndarray
    fps: float = 20.0
    label: str | None = None
    color: tuple[float, float, float] | None = None


class ClipSource:
    """Clips played side by side (``spacing`` metres apart along X), resampled to ``fps``; a
    shorter clip holds its last pose. ``overlay`` is one Overlay or a function of the frame index."""

    def __init__(self, clips: Sequence[Clip], fps: float | None = None, spacing: float = 1.2,
                 overlay: Overlay | Callable[[int], Overlay] | None = None, max_frames: int | None = None) -> None:
        if not clips:
            raise ConfigError("a clip source needs at least one clip")
        self.fps = float(fps or clips[0].fps)
        self.clips = list(clips)
        self._pos = [resample_positions(np.asarray(c.positions, np.float64), c.fps, self.fps) for c in clips]
        n = max(p.shape[0] for p in self._pos)
        self.num_frames: int | None = n if max_frames is None else min(n, max_frames)
        self._offsets = side_offsets(len(clips), spacing) if len(clips) > 1 else np.zeros((1, 3), np.float32)
        self._overlay = overlay

    def positions(self) -> list[np.ndarray]:
        """Each actor's (T_i, 22, 3) positions as drawn (resampled and laid out)."""
        return [p + o for p, o in zip(self._pos, self._offsets, strict=True)]

    def overlay_at(self, index: int) -> Overlay:
        ov = self._overlay
        return ov(index) if callable(ov) else (ov or Overlay())

    def frame(self, index: int) -> ViewFrame:
        actors = tuple(
            Actor(p[min(index, p.shape[0] - 1)] + o, c.label, c.color)
            for p, o, c in zip(self._pos, self._offsets, self.clips, strict=True)
        )
        return ViewFrame(actors, self.overlay_at(index), index, index / self.fps)

    def __iter__(self) -> Iterator[ViewFrame]:
        for i in range(self.num_frames or 0):
            yield self.frame(i)


class ProceduralSource:
    """The procedural performer as an endless (or ``seconds``-long) source, one labelled actor."""

    def __init__(self, seed: int = 0, speed: float = 1.2, fps: float = 20.0, seconds: float | None = None,
                 actions: tuple[str, ...] | None = None, label: str | None = "procedural",
                 color: tuple[float, float, float] | None = None) -> None:
        from morphostyle.viewer.procedural import PerformerConfig, ProceduralPerformer

        try:
            self.performer = ProceduralPerformer(PerformerConfig(seed=seed, speed=speed, fps=fps, actions=actions))
        except ValueError as err:
            raise ConfigError(str(err), hint="see morphostyle render --help") from err
        self.fps = float(fps)
        self.num_frames = None if seconds is None else int(round(seconds * fps))
        self.label, self.color, self.seed, self.speed = label, color, seed, speed

    def __iter__(self) -> Iterator[ViewFrame]:
        for i, pose in enumerate(self.performer.frames()):
            if self.num_frames is not None and i >= self.num_frames:
                return
            t = i / self.fps
            ov = Overlay.status(title="procedural performer", action=self.performer.action_at(t),
                                speed=f"{self.speed:.2f} m/s", seed=str(self.seed))
            yield ViewFrame((Actor(pose, self.label, self.color),), ov, i, t)


# ---------------------------------------------------------------------------- files

Opener = Callable[[str, float | None], FrameSource]
_OPENERS: dict[str, Opener] = {}


def register_opener(suffix: str, opener: Opener) -> None:
    """Teach :func:`open_source` a file kind: ``opener(path, fps) -> FrameSource`` for ``suffix``
    (lower case, with the dot, e.g. ``".msess"``). The runtime registers its session recordings here."""
    _OPENERS[suffix.lower()] = opener


def registered_suffixes() -> tuple[str, ...]:
    return tuple(sorted(_OPENERS))


def _member_suffix(spec: str) -> str:
    name = spec.split("::", 1)[1] if "::" in spec else spec
    return Path(name).suffix.lower()


def load_positions(spec: str) -> tuple[np.ndarray, float]:
    """(positions (T, 22, 3), fps) from a ``.bvh``, ``archive.zip::member.bvh`` or ``.npz`` file."""
    suffix = _member_suffix(spec)
    archive = spec.split("::", 1)[0]
    if not os.path.exists(archive):
        raise DataError(f"input {archive} does not exist", hint="give a .bvh, archive.zip::member.bvh or .npz file")
    if suffix == ".npz":
        try:
            with np.load(spec, allow_pickle=False) as data:
                key = next((k for k in ("joints", "positions") if k in data.files), None)
                if key is None:
                    raise DataError(f"{spec} has no 'joints' or 'positions' array (it has: {', '.join(data.files)})",
                                    hint="save the clip as np.savez(path, joints=positions) with positions (T, 22, 3)")
                pos = np.asarray(data[key], dtype=np.float64)
                fps = float(data["fps"]) if "fps" in data.files else 20.0
        except (OSError, ValueError) as err:
            raise DataError(f"cannot read {spec} as .npz: {err}") from err
        if pos.ndim != 3 or pos.shape[1:] != (NUM_JOINTS, 3) or pos.shape[0] == 0:
            raise DataError(f"{spec}: '{key}' has shape {pos.shape}, expected (T, {NUM_JOINTS}, 3) with T >= 1")
        if not np.all(np.isfinite(pos)):
            raise DataError(f"{spec}: '{key}' has NaN or infinite values")
        return pos, fps
    if suffix == ".bvh":
        from morphostyle.motion.convert import load_canonical

        motion = load_canonical(spec)
        return np.asarray(motion.positions, dtype=np.float64), float(motion.fps)
    raise DataError(f"cannot read {spec}: unknown input kind {suffix or '(no suffix)'}",
                    hint="inputs: .bvh, archive.zip::member.bvh, .npz"
                    + "".join(f", {s}" for s in registered_suffixes()))


def open_source(spec: str, fps: float | None = None, label: str | None = None,
                overlay: Overlay | None = None, max_frames: int | None = None) -> FrameSource:
    """A frame source for a file: a registered opener for its suffix, else a one-clip ClipSource."""
    suffix = _member_suffix(spec)
    if suffix in _OPENERS:
        return _OPENERS[suffix](spec, fps)
    pos, src_fps = load_positions(spec)
    name = label if label is not None else Path(spec.split("::")[-1]).stem
    ov = overlay if overlay is not None else Overlay.status(title=name)
    return ClipSource([Clip(pos, src_fps, name)], fps=fps, overlay=ov, max_frames=max_frames)
