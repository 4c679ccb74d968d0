"""Paced playout: a stream's frames played on a steady clock at the receiver's rate, never in bursts.

The worker sends a stream's output frames (20 fps) in bursts: a hop or a chunk at a time. A receiver
that shows each frame when it arrives shows bursts and pauses. ``Playout`` is a small jitter buffer
for one stream: ``push`` the ``frames`` messages as they come, ``sample(now)`` at the receiver's rate
(60 fps for VMC by default) and get the pose at that instant, interpolated between the two frames
around it.

Clock: the frame with index ``f`` plays at ``anchor + f / fps``; the anchor is set at the first push
so that the first frame plays ``delay_s`` after it arrived. The delay a message gets (from its arrival
to the playout of its first frame; its later frames follow at the stream's rate) is the latency the
buffer adds; ``delay_s`` reports the last message's.
When the stream runs dry (the next frame is late), the pose holds on the newest frame and the clock
waits for it, plus ``grow_s`` of margin for the next burst; the pose never goes back in time. When
frames come faster than they play, so that a message would wait more than ``max_delay_s``, the clock
jumps forward (``skips``): the added latency stays bounded. A message's *slack* is its wait less one frame
period: the clock starts interpolating toward a message's first frame once the frame before it has played, so
that is when the message is needed. When every message of the last four seconds had more than ``margin_s``
(25 ms) of slack, the clock runs 3 % fast until the least of them has ``margin_s``, so neither the initial
delay nor a delay learnt from one late burst stays for good: in the steady state the buffer holds the arrival
jitter of the last four seconds, one frame period and ``margin_s``. ``underruns`` counts the samples that
found the buffer dry.

**Extrapolation** (``extrapolate_s`` > 0, off by default): the clock may run up to ``extrapolate_s`` past the
newest frame, and the pose there continues the newest two frames (positions, root and heading linearly, rotations
along their great circle). A message is then needed ``1 / fps - extrapolate_s`` before its first frame plays
instead of a whole frame period, so with ``extrapolate_s`` = one frame period a message plays as it arrives
(plus the margin and the jitter): one frame period (50 ms at 20 fps) less latency. When the real frames come,
the prediction's error is faded out over ``blend_s`` instead of jumping (``correction`` in the stats: the
largest such error, metres); the pose never goes back in time.

Conventions (those of the wire, SPEC.md section 1): positions and root in metres, Y up; rotations are
unit quaternions (w, x, y, z), local to the parent; heading is a yaw about +Y in radians. Positions,
root and heading (unwrapped) are interpolated linearly, rotations by slerp per joint. Times are
seconds of an injected clock (``time.monotonic`` by default in the callers); nothing here sleeps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from morphostyle.canonical import FPS
from morphostyle.protocol import messages as m


@dataclass(frozen=True)
class PlayoutConfig:
    rate: float = 60.0  # samples per second the receiver wants (VMC: 60)
    delay_s: float = 0.1  # delay of the first frame after its arrival (the added latency at the start)
    max_delay_s: float = 1.5  # no message waits longer than this: frames further ahead make the clock jump
    grow_s: float = 0.05  # after running dry the clock waits this much longer than the late frame
    catch_up: float = 0.03  # when every message of the last ``catch_up_window_s`` had more slack than margin_s,
    # the clock runs this much faster (3 %: not visible) until the surplus is gone
    catch_up_window_s: float = 4.0
    margin_s: float = 0.025  # the least slack catch-up keeps: room for a message later than any recent one
    fps: float = float(FPS)  # rate of the frames' frame_index (the worker's output rate)
    max_frames: int = 4096  # frames kept at most (the oldest go first)
    extrapolate_s: float = 0.0  # how far the clock may run past the newest frame, predicting the pose (0 = only
    # interpolate; one frame period, 0.05 s at 20 fps, saves that much latency); at most 0.25 s
    blend_s: float = 0.05  # a prediction's error is faded out over this long once the real frames are in

    def __post_init__(self) -> None:
        if not (0 < self.rate <= 1000 and 0 <= self.delay_s <= self.max_delay_s <= 60 and self.fps > 0
                and self.grow_s >= 0 and self.max_frames >= 2 and 0 <= self.margin_s <= self.max_delay_s
                and 0 <= self.extrapolate_s <= 0.25 and 0 <= self.blend_s <= 1.0):
            raise ValueError(f"bad playout config {self}: need 0 < rate <= 1000, 0 <= delay_s <= max_delay_s <= 60, "
                             "0 <= margin_s <= max_delay_s, 0 <= extrapolate_s <= 0.25, 0 <= blend_s <= 1")


@dataclass(frozen=True)
class Pose:
    """One sampled instant of a stream."""

    t: float  # stream time, seconds (frame / fps)
    frame: float  # fractional output frame index
    positions: np.ndarray  # (22, 3) metres
    rotations: np.ndarray  # (22, 4) wxyz, local
    root: np.ndarray  # (3,) metres
    heading: float  # radians about +Y
    rest_offsets: np.ndarray | None  # (22, 3) the rest the rotations are relative to
    held: bool  # no newer frame was there: the newest frame, held
    predicted: bool = False  # past the newest frame: extrapolated (PlayoutConfig.extrapolate_s)
    newest: int = -1  # the newest frame index in the buffer when this pose was made


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(J, 4) x (J, 4) -> (J, 4): the Hamilton product a * b per row (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def qconj(q: np.ndarray) -> np.ndarray:
    """(J, 4) -> (J, 4): the inverse of unit quaternions."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qscale(q: np.ndarray, w: float) -> np.ndarray:
    """(J, 4) -> (J, 4): the share ``w`` of each rotation (slerp from the identity)."""
    ident = np.zeros_like(q)
    ident[..., 0] = 1.0
    return slerp(ident, q, w)


def slerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    """(J, 4) x (J, 4) -> (J, 4): spherical interpolation per row at weight ``w`` in [0, 1] (shortest arc);
    a weight above 1 continues along the same great circle (extrapolation)."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)  # (J, 1)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))  # (J, 1)
    sin = np.sin(theta)
    near = sin < 1e-6
    a = np.where(near, 1.0 - w, np.sin((1.0 - w) * theta) / np.where(near, 1.0, sin))
    b = np.where(near, w, np.sin(w * theta) / np.where(near, 1.0, sin))
    out = a * q0 + b * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


class Playout:
    """Jitter buffer and pacer of one stream (see the module docstring)."""

    def __init__(self, config: PlayoutConfig = PlayoutConfig()) -> None:
        self.cfg = config
        self.delay_s = config.delay_s
        self.anchor: float | None = None  # clock time of frame index 0
        self.index = np.zeros(0, np.int64)  # (F,) buffered frame indices, increasing
        self.positions = np.zeros((0, 22, 3), np.float64)  # (F, 22, 3)
        self.rotations = np.zeros((0, 22, 4), np.float64)  # (F, 22, 4)
        self.root = np.zeros((0, 3), np.float64)  # (F, 3)
        self.heading = np.zeros(0, np.float64)  # (F,) unwrapped
        self.rest_offsets: np.ndarray | None = None
        self.final = False  # the stream's last frames are in: no underrun after them
        self.last_frame = -np.inf  # the frame last sampled: the pose never goes back
        self.lags: deque[tuple[float, float]] = deque()  # (arrival, wait + shed before it) of recent messages
        self.surplus = 0.0  # seconds of delay the clock may still shed (catch-up)
        self.shed = 0.0  # seconds shed so far (a message's wait shrinks by what is shed after it)
        self.waits: deque[float] = deque(maxlen=4096)  # every recent message's wait, for stats()
        self.last_sample: float | None = None
        self.underruns = 0
        self.skips = 0
        self.samples = 0
        self.ahead = config.extrapolate_s * config.fps  # frames the clock may run past the newest one
        self._pred: tuple[float, int, Pose] | None = None  # (frame, newest index, base pose) of a predicted sample
        self._corr: tuple[float, np.ndarray, np.ndarray, np.ndarray, float] | None = None  # (start, d positions,
        # d root, d rotations (J, 4) left-multiplied, d heading): a prediction's error being faded out
        self.correction = 0.0  # the largest prediction error faded out (metres, any joint)

    def push(self, frames: m.Frames, now: float) -> None:
        """Take a ``frames`` message that arrived at ``now``; frames older than the buffer are dropped."""
        idx = np.asarray(frames.frame_index, np.int64)
        if idx.size == 0:
            return
        keep = idx > (self.index[-1] if self.index.size else -1)
        if not keep.any():
            return
        idx = idx[keep]
        head = np.asarray(frames.heading, np.float64)[keep]
        if self.heading.size:  # continue the unwrapped heading
            head = np.unwrap(np.concatenate([self.heading[-1:], head]))[1:]
        else:
            head = np.unwrap(head)
        self.index = np.concatenate([self.index, idx])[-self.cfg.max_frames:]
        self.positions = np.concatenate([self.positions, np.asarray(frames.positions, np.float64)[keep]])[
            -self.cfg.max_frames:]
        self.rotations = np.concatenate([self.rotations, np.asarray(frames.rotations, np.float64)[keep]])[
            -self.cfg.max_frames:]
        self.root = np.concatenate([self.root, np.asarray(frames.root, np.float64)[keep]])[-self.cfg.max_frames:]
        self.heading = np.concatenate([self.heading, head])[-self.cfg.max_frames:]
        if frames.rest_offsets is not None:
            self.rest_offsets = np.asarray(frames.rest_offsets, np.float64)
        self.final = self.final or bool(frames.final)
        if self.anchor is None:
            self.anchor = now + self.cfg.delay_s - idx[0] / self.cfg.fps
        lag = self.anchor + idx[0] / self.cfg.fps - now  # how long this message waits before it plays
        if lag > self.cfg.max_delay_s:  # frames come faster than they play: jump forward
            self.anchor -= lag - self.cfg.max_delay_s
            lag = self.cfg.max_delay_s
            self.skips += 1
        self.delay_s = max(lag, 0.0)
        self.waits.append(self.delay_s)
        self.lags.append((now, lag + self.shed))
        while self.lags and self.lags[0][0] < now - self.cfg.catch_up_window_s:
            self.lags.popleft()
        if self.lags[0][0] <= now - self.cfg.catch_up_window_s / 2:  # a window's worth of messages seen
            need = 1.0 / self.cfg.fps - self.cfg.extrapolate_s  # how long before it plays a message is needed
            slack = min(w for _, w in self.lags) - self.shed - max(need, 0.0)  # the least recent slack
            self.surplus = max(slack - self.cfg.margin_s, 0.0)

    def end(self) -> None:
        """The stream ended (closed, or a fatal error) without a final frames message: no more frames."""
        self.final = True

    def done(self, now: float) -> bool:
        """The stream's final frame has been played."""
        if self.final and self.index.size == 0:
            return True
        return self.final and self.anchor is not None and (now - self.anchor) * self.cfg.fps >= self.index[-1]

    def sample(self, now: float) -> Pose | None:
        """The pose at clock time ``now`` (None before the first frame's playout time)."""
        if self.anchor is None or self.index.size == 0:
            return None
        f = (now - self.anchor) * self.cfg.fps  # fractional frame index due now
        if f < self.index[0] and self.samples == 0:
            return None
        self.samples += 1
        if self.last_sample is not None and self.surplus > 0:  # run a little fast to shed surplus delay
            shift = min(self.surplus, self.cfg.catch_up * (now - self.last_sample))
            self.anchor -= shift
            self.surplus -= shift
            self.shed += shift
            f = (now - self.anchor) * self.cfg.fps
        self.last_sample = now
        last = self.index[-1]
        ahead = 0.0 if self.final or self.index.size < 2 else self.ahead
        if f > last + ahead and not self.final:  # dry: hold (the prediction); the clock waits for the next frame
            self.anchor = now - (last + ahead) / self.cfg.fps + self.cfg.grow_s
            self.underruns += 1
        f = min(max(f, self.last_frame, float(self.index[0])), float(last) + ahead)  # never back in time
        if self._pred is not None and last > self._pred[1]:  # the frames a prediction stood in for came
            self._start_correction(self._pred, now)
        self.last_frame = f
        pose = self._base(f, held=bool(f >= last + ahead and not self.final))
        self._pred = (f, int(last), pose) if f > last else None
        if self._corr is not None:
            pose = self._corrected(pose, now)
        k = int(np.searchsorted(self.index, f, side="right")) - 1
        if k > 2:  # frames well behind the clock are not needed again
            self._drop(k - 1)
        return pose

    def _base(self, f: float, held: bool) -> Pose:
        """The pose at fractional frame ``f`` from the buffered frames alone: between the two around it, or
        past the newest along the newest two (``f`` > newest: a prediction)."""
        k = int(np.searchsorted(self.index, f, side="right")) - 1  # index[k] <= f < index[k + 1]
        k = min(max(k, 0), self.index.size - 1)
        if f > self.index[-1] and self.index.size >= 2:
            k = self.index.size - 2
        k1 = min(k + 1, self.index.size - 1)
        span = self.index[k1] - self.index[k]
        w = 0.0 if span == 0 else float((f - self.index[k]) / span)
        return self._pose(k, k1, w, held=held)

    def _start_correction(self, pred: tuple[float, int, Pose], now: float) -> None:
        """The real frames replaced a prediction: fade the jump from what was shown to what they give out."""
        f, _, shown = pred
        true = self._base(f, held=False)
        d_pos, d_root = shown.positions - true.positions, shown.root - true.root  # (J, 3), (3,)
        d_rot = qmul(shown.rotations, qconj(true.rotations))  # (J, 4): shown = d_rot * true
        d_head = shown.heading - true.heading
        if self._corr is not None:  # a correction still being faded: what is left of it adds up
            s, p0, r0, q0, h0 = self._corr
            left = self._left(now, s)
            d_pos, d_root, d_head = d_pos + left * p0, d_root + left * r0, d_head + left * h0
            d_rot = qmul(qscale(q0, left), d_rot)
        self.correction = max(self.correction, float(np.abs(d_pos).max(initial=0.0)))
        self._corr = (now, d_pos, d_root, d_rot, float(d_head))
        self._pred = None

    def _left(self, now: float, start: float) -> float:
        """The share of a correction begun at ``start`` still shown at ``now`` (1 -> 0 over blend_s)."""
        if self.cfg.blend_s <= 0:
            return 0.0
        return min(max(1.0 - (now - start) / self.cfg.blend_s, 0.0), 1.0)

    def _corrected(self, pose: Pose, now: float) -> Pose:
        s, d_pos, d_root, d_rot, d_head = self._corr
        left = self._left(now, s)
        if left <= 0.0:
            self._corr = None
            return pose
        rot = qmul(qscale(d_rot, left), pose.rotations)
        return Pose(t=pose.t, frame=pose.frame, positions=pose.positions + left * d_pos, rotations=rot,
                    root=pose.root + left * d_root, heading=pose.heading + left * d_head,
                    rest_offsets=pose.rest_offsets, held=pose.held, predicted=pose.predicted, newest=pose.newest)

    def _pose(self, k: int, k1: int, w: float, held: bool) -> Pose:
        frame = float(self.index[k] + w * (self.index[k1] - self.index[k]))
        return Pose(t=frame / self.cfg.fps, frame=frame,
                    positions=(1 - w) * self.positions[k] + w * self.positions[k1],
                    rotations=slerp(self.rotations[k], self.rotations[k1], w),
                    root=(1 - w) * self.root[k] + w * self.root[k1],
                    heading=float((1 - w) * self.heading[k] + w * self.heading[k1]),
                    rest_offsets=self.rest_offsets, held=held, predicted=bool(frame > self.index[-1]),
                    newest=int(self.index[-1]))

    def _drop(self, n: int) -> None:
        self.index, self.positions, self.rotations = self.index[n:], self.positions[n:], self.rotations[n:]
        self.root, self.heading = self.root[n:], self.heading[n:]

    def stats(self) -> dict:
        """The delay added (median and largest wait of a message before its first frame played, and the
        last one's; seconds), samples, underruns (samples that found the buffer dry), clock jumps, frames
        buffered."""
        waits = np.asarray(self.waits) if self.waits else np.zeros(1)
        return {"delay_s": round(float(np.median(waits)), 4), "delay_max_s": round(float(waits.max()), 4),
                "delay_last_s": round(self.delay_s, 4), "samples": self.samples, "underruns": self.underruns,
                "skips": self.skips, "buffered": int(self.index.size), "correction_m": round(self.correction, 4)}
