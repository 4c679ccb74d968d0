"""Motion to another frame rate: the one time grid and its two interpolants (local rotations, positions).

Time grid (both functions): output frame k lies at source time ``k * ratio`` source frames, with
``ratio = source_fps / fps``, for every k whose time lies within the source's duration
``(T - 1) / source_fps`` (a 1e-6 frame tolerance), so a clip keeps its duration, frame 0 stays frame
0, and nothing is ever decimated: each output frame is interpolated between the two source frames
around its time (:func:`bracket`).

Two interpolants, because the two callers hold different data, and each is the right one for it:

* :func:`resample_local` (``motion/convert.py``, BVH import): local joint rotations by slerp and
  local translations (offsets, the root's position) linearly. The BVH has rotations, and slerp of
  them keeps every bone's length and follows each joint's arc.
* :class:`Resampler` (``runtime/source.py``, live streams): global joint positions, linearly, and
  streaming. A stream may carry positions only (a named rig's windows have no skeleton to put
  rotations on), so positions are what every stream has; a linear blend of two poses shortens a
  bone by at most ``1 - cos(theta / 2)`` for a bone turning by theta in one source frame (0.1 % at
  5 degrees a frame), which the feature extraction's uniform skeleton undoes. Streaming: the frames
  of any split of the same source frames into pushes are the same (split invariance), and equal to
  those of one push of the whole clip.

Conventions: frames along axis 0; positions and translations in the caller's units (metres in
this project); quaternions (w, x, y, z). Numpy only.
"""

from __future__ import annotations

import numpy as np

from morphostyle.canonical import FPS
from morphostyle.motion.rotations import qslerp

_EPS_FRAMES = 1e-6  # tolerance (source frames) when deciding whether the last output time is inside the clip


def frames_within(n_src: int, ratio: float) -> int:
    """How many output frames the first ``n_src`` source frames span (0 for none)."""
    if n_src <= 0:
        return 0
    return int(np.floor((n_src - 1) / ratio + _EPS_FRAMES)) + 1


def bracket(t: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fractional indices t (K,) into n frames -> (i0 (K,), i1 (K,), w (K,)): frame t is
    ``(1 - w) * x[i0] + w * x[i1]``; times outside [0, n - 1] are clamped to the ends."""
    i0 = np.clip(np.floor(t + 1e-9).astype(np.int64), 0, max(n - 2, 0))  # (K,)
    w = np.clip(t - i0, 0.0, 1.0)  # (K,)
    i1 = np.minimum(i0 + 1, n - 1)  # (K,)
    return i0, i1, w


def lerp(frames: np.ndarray, i0: np.ndarray, i1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Frames (N, ...) at the bracketed times -> (K, ...), linearly."""
    wb = w.reshape((-1,) + (1,) * (frames.ndim - 1))  # (K, 1, ...)
    return (1.0 - wb) * frames[i0] + wb * frames[i1]


def resample_local(
    rotations: np.ndarray,  # (T, J, 4)
    translations: np.ndarray,  # (T, J, 3)
    source_fps: float,
    fps: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T, J, 4) by slerp and translations (T, J, 3) linearly, from ``source_fps``
    to ``fps`` -> (T', J, 4), (T', J, 3). A one-frame clip, or the same rate, is returned as a copy."""
    n_src = rotations.shape[0]
    if n_src <= 1 or abs(source_fps - fps) < 1e-9 * fps:
        return rotations.copy(), translations.copy()
    ratio = source_fps / fps
    t = np.arange(frames_within(n_src, ratio)) * ratio  # (T',) fractional source frame
    i0, i1, w = bracket(t, n_src)
    wj = np.broadcast_to(w[:, None], (len(t), rotations.shape[1]))  # (T', J)
    rot = qslerp(rotations[i0], rotations[i1], wj)  # (T', J, 4)
    return rot, lerp(translations, i0, i1, w)


class Resampler:
    """Streaming linear resampling of frames (F, ...) from ``fps`` to ``out_fps`` (see the module
    docstring): ``push`` returns the output frames the pushed source frames complete."""

    def __init__(self, fps: float, out_fps: float = FPS) -> None:
        self.ratio = float(fps) / out_fps  # source frames per output frame
        self.same = abs(self.ratio - 1.0) < 1e-9
        self.n_src = 0  # source frames pushed
        self.n_out = 0  # output frames made
        self._last: np.ndarray | None = None  # (...) the last source frame

    def source_time(self, k: int) -> float:
        """Fractional source frame of output frame k."""
        return k * self.ratio

    def pending(self, extra_src: int) -> int:
        """How many output frames ``extra_src`` more source frames would complete."""
        return max(frames_within(self.n_src + extra_src, self.ratio) - self.n_out, 0)

    def push(self, frames: np.ndarray) -> np.ndarray:
        """Source frames (F, ...) -> the output frames (K, ...) they complete."""
        f = len(frames)
        if self.same:
            self.n_src += f
            self.n_out += f
            return frames
        base = self.n_src - 1 if self._last is not None else self.n_src  # source index of buf[0]
        buf = frames if self._last is None else np.concatenate([self._last[None], frames])
        self.n_src += f
        k_end = self.n_out + self.pending(0)
        t = np.arange(self.n_out, k_end) * self.ratio - base  # (K,) fractional index into buf
        out = lerp(buf, *bracket(t, len(buf)))  # (K, ...)
        self.n_out = k_end
        if f:
            self._last = np.array(frames[-1])
        return out

    def source_frame(self, k: np.ndarray) -> np.ndarray:
        """The source frame each output frame k answers: round(k * fps / out_fps), within what arrived."""
        return np.minimum(np.floor(np.asarray(k) * self.ratio + 0.5).astype(np.int64), max(self.n_src - 1, 0))


def resample_positions(frames: np.ndarray, source_fps: float, fps: float = FPS) -> np.ndarray:
    """A whole clip of frames (T, ...) from ``source_fps`` to ``fps``, linearly: one ``Resampler`` push."""
    return Resampler(source_fps, fps).push(np.asarray(frames))
