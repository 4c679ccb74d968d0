"""Speed-adaptive, frame-causal smoothing of joint positions: the One Euro filter.

Implements Casiez, Roussel and Vogel, "1 Euro Filter: A Simple Speed-based Low-pass Filter for Noisy Input
in Interactive Systems" (CHI 2012): an exponential low-pass whose cutoff frequency rises with the signal's
speed, ``fc = min_cutoff + beta * |dx/dt|``, the speed itself low-passed at ``d_cutoff``. A still pose is
smoothed hard (its jitter goes), a fast movement barely (it keeps its timing). Ours: speeds up to
``dead_speed`` count as still (``fc = min_cutoff + beta * max(|v| - dead_speed, 0)``), and the speeds may be
given (the performer's joints', as the finishing does; used as they are, not low-passed) instead of estimated
from the filtered signal, and with given speeds ``order`` low-passes run in cascade at each frame's cutoff (a
second-order low-pass: frame-to-frame jitter falls by 40 dB a decade above the cutoff instead of 20). One filter
keeps one mode: given speeds or its own, on every call.

Conventions: positions (T, J, 3) in metres at ``fps`` frames per second; the speed that sets each joint's
cutoff is that joint's 3-D speed (m/s), so the three coordinates of a joint share one cutoff. Frame-causal:
frame t depends only on frames <= t and the state the earlier frames left, so a clip filtered in one call
equals the same clip filtered block by block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SmoothConfig:
    # defaults: the finishing's stillness filter (driven by the performer's joint speeds), chosen on the validation
    # split (docs/feet.md): every still take's acceleration under 1.2x the input's, offline and streamed
    min_cutoff: float = 1.0  # Hz: the cutoff of a still joint (lower: smoother, and slower to follow a start; with
    # one stage it was 0.5 Hz: two stages at 1 Hz take out more jitter and less of a style's slow motion)
    beta: float = 40.0  # Hz per (m/s): how fast the cutoff rises with the speed above ``dead_speed``
    d_cutoff: float = 2.0  # Hz: the cutoff of the joints' own speed estimate
    dead_speed: float = 0.1  # m/s: speeds up to this count as still (the cutoff rises only with the speed above it)
    hold_s: float = 0.5  # s: half-life of a peak hold on given speeds (a joint that just moved still counts as
    # moving, so an output whose timing differs from the performer's is not smoothed where it still moves; 0: off)
    hold_joints: tuple[int, ...] | None = None  # the joints whose speeds are held (None: every joint)
    order: int = 2  # low-pass stages in cascade, each with the frame's cutoff (given speeds only): with 2, jitter
    # well above the cutoff falls twice as steeply (a live stream's frame-to-frame jitter on a still take: 2.5x the
    # input's acceleration with 1 stage, 1.5x with 2), a moving joint's lag stays a fraction of a frame
    fps: float = 20.0  # frame rate of the positions

    def __post_init__(self) -> None:
        if self.order < 1:
            raise ValueError(f"SmoothConfig.order {self.order} < 1: use 1 (one low-pass) or more stages")


def _alpha(cutoff: np.ndarray | float, fps: float) -> np.ndarray | float:
    """Smoothing factor of an exponential low-pass with this cutoff (Hz) at this frame rate."""
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff))
    return 1.0 / (1.0 + tau * fps)


@dataclass
class OneEuroFilter:
    """One stream's filter: ``process(positions)`` block by block."""

    cfg: SmoothConfig = field(default_factory=SmoothConfig)
    x: np.ndarray | None = None  # (J, 3) the last filtered frame
    dx: np.ndarray | None = None  # (J, 3) the last filtered velocity (m/s)
    held: np.ndarray | None = None  # (J_held,) the held given speeds of ``hold_joints`` (``hold_s``)
    stages: list | None = None  # (order - 1) x (J, 3) the cascade's later stages (``order``)

    def process(self, positions: np.ndarray, speed: np.ndarray | None = None) -> np.ndarray:
        """(T, J, 3) -> (T, J, 3) filtered. ``speed`` (T, J), m/s: the speeds that set each frame's cutoffs (e.g.
        how fast the performer's same joints move) instead of the joints' own filtered speeds."""
        out = np.array(positions, dtype=np.float64, copy=True)  # (T, J, 3)
        cfg = self.cfg
        if speed is not None:  # every frame's cutoffs are known at once: only the recursions run frame by frame
            v = np.array(speed, dtype=np.float64, copy=True)  # (T, J)
            if cfg.hold_s > 0:  # peak hold: a joint that moved a moment ago still counts as moving
                decay = 0.5 ** (1.0 / (cfg.hold_s * cfg.fps))
                cols = slice(None) if cfg.hold_joints is None else list(cfg.hold_joints)
                held, h = v[:, cols], self.held  # (T, J_held) a copy (fancy index) or a view (all joints)
                for t in range(len(held)):
                    h = held[t] if h is None else np.maximum(held[t], h * decay)
                    held[t] = h
                v[:, cols] = held
                self.held = None if h is None else h.copy()
            a = _alpha(cfg.min_cutoff + cfg.beta * np.maximum(v - cfg.dead_speed, 0.0), cfg.fps)[..., None]  # (T, J, 1)
            x = self.x
            stages = self.stages if self.stages is not None else [None] * (cfg.order - 1)
            for t in range(len(out)):
                x = out[t].copy() if x is None else x + a[t] * (out[t] - x)
                y = x
                for i, z in enumerate(stages):  # the cascade: each stage low-passes the one before
                    y = stages[i] = y.copy() if z is None else z + a[t] * (y - z)
                out[t] = y
            self.x = x if x is None else x.copy()
            self.stages = [None if z is None else z.copy() for z in stages]
            self.dx = None if x is None else np.zeros_like(x)  # (a filter keeps its mode: this is for a switch only)
            return out
        a_d = _alpha(cfg.d_cutoff, cfg.fps)
        for t in range(len(out)):
            raw = out[t]  # (J, 3)
            if self.x is None:
                self.x, self.dx = raw.copy(), np.zeros_like(raw)
                continue
            self.dx = self.dx + a_d * ((raw - self.x) * cfg.fps - self.dx)  # (J, 3)
            v = np.linalg.norm(self.dx, axis=-1, keepdims=True)  # (J, 1) the joints' own (filtered) speeds
            a = _alpha(cfg.min_cutoff + cfg.beta * np.maximum(v - cfg.dead_speed, 0.0), cfg.fps)  # (J, 1)
            self.x = self.x + a * (raw - self.x)
            out[t] = self.x
        return out
