"""The one resampling module: both interpolants share one time grid, a round trip to another rate
and back is the identity on smooth motion (within the interpolation error), and the streaming
resampler gives the same frames however the source is split."""

from __future__ import annotations

import numpy as np

from morphostyle.motion.resample import Resampler, frames_within, resample_local, resample_positions
from morphostyle.motion.rotations import qmul, yaw_quat

FPS_SRC = 30.0
T = 91  # 3 s at 30 fps: 61 frames at 20 fps, and back to 91


def _smooth_positions() -> np.ndarray:
    """(T, 5, 3): each joint on a 1 Hz circle of radius 0.1 m plus a 1 m/s drift."""
    t = np.arange(T) / FPS_SRC
    phase = np.arange(5)[None, :] * 0.7
    w = 2 * np.pi * 1.0
    x = 0.1 * np.cos(w * t[:, None] + phase) + t[:, None]
    y = 0.1 * np.sin(w * t[:, None] + phase) + 1.0
    z = np.broadcast_to(0.05 * np.arange(5), (T, 5))
    return np.stack([x, y, z], -1)


def test_positions_round_trip_to_20_fps_and_back():
    pos = _smooth_positions()
    down = resample_positions(pos, FPS_SRC, 20.0)
    assert down.shape == (frames_within(T, 1.5), 5, 3) == (61, 5, 3)
    back = resample_positions(down, 20.0, FPS_SRC)
    assert back.shape == pos.shape
    # Linear interpolation error of a circle of radius r at angular speed w: r (w h)^2 / 8 per
    # resampling with h the step being interpolated (1/30 s down, 1/20 s back up).
    bound = 0.1 * (2 * np.pi) ** 2 * ((1 / 30) ** 2 + (1 / 20) ** 2) / 8
    err = np.abs(back - pos).max()
    assert err <= bound and err < 2e-3
    assert np.array_equal(back[::3], pos[::3])  # times shared by both grids come back exactly


def test_local_rotations_round_trip_to_20_fps_and_back():
    t = np.arange(T) / FPS_SRC
    yaw = 0.8 * np.sin(2 * np.pi * 0.5 * t)  # (T,) radians
    rot = np.stack([yaw_quat(yaw), yaw_quat(0.5 * yaw + 0.2)], axis=1)  # (T, 2, 4)
    trans = _smooth_positions()[:, :2]
    r20, t20 = resample_local(rot, trans, FPS_SRC, 20.0)
    assert r20.shape == (61, 2, 4) and np.allclose(np.linalg.norm(r20, axis=-1), 1.0)
    r30, t30 = resample_local(r20, t20, 20.0, FPS_SRC)
    assert r30.shape == rot.shape
    rel = qmul(r30, rot * np.array([1.0, -1.0, -1.0, -1.0]))  # r30 * rot^-1
    angle = 2 * np.arccos(np.clip(np.abs(rel[..., 0]), 0.0, 1.0))
    # About one axis slerp interpolates the angle linearly: error A (w h)^2 / 8 per resampling.
    bound = 0.8 * (2 * np.pi * 0.5) ** 2 * ((1 / 30) ** 2 + (1 / 20) ** 2) / 8  # radians
    assert 0 < angle.max() <= bound
    assert np.abs(t30 - trans).max() < 2e-3


def test_both_interpolants_share_the_time_grid():
    pos = _smooth_positions()
    rot = np.broadcast_to(yaw_quat(np.zeros(T))[:, None], (T, 5, 4)).copy()
    for fps in (20.0, 24.0, 60.0):
        _, trans = resample_local(rot, pos, FPS_SRC, fps)
        assert np.array_equal(trans, resample_positions(pos, FPS_SRC, fps))


def test_streaming_equals_one_push_for_every_split():
    pos = _smooth_positions()
    whole = Resampler(FPS_SRC).push(pos)
    for splits in ([1] * T, [7] * 13, [2, 40, 49], [T]):
        r = Resampler(FPS_SRC)
        edges = np.cumsum([0] + splits)
        parts = [r.push(pos[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)]
        assert np.array_equal(np.concatenate(parts), whole)
        assert r.n_out == len(whole) and r.pending(0) == 0
