"""The stillness filter (motion/smoothing.py): frame-causal (block by block equals one call), it takes the jitter
out of a pose held still, and it leaves a fast movement where it was."""

from __future__ import annotations

import numpy as np

from morphostyle.motion.smoothing import OneEuroFilter, SmoothConfig


def _accel(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).mean()) * 400.0  # m/s^2 at 20 fps


def test_blockwise_equals_one_call_with_and_without_driving_speeds() -> None:
    rng = np.random.default_rng(0)
    p = np.cumsum(rng.normal(0.0, 0.01, (90, 22, 3)), axis=0)  # (T, 22, 3)
    speed = np.abs(rng.normal(0.0, 0.3, (90, 22)))  # (T, 22) m/s
    for sp in (None, speed):
        whole = OneEuroFilter().process(p, sp)
        f = OneEuroFilter()
        parts = [f.process(p[a:b], None if sp is None else sp[a:b]) for a, b in ((0, 1), (1, 17), (17, 90))]
        assert np.array_equal(np.concatenate(parts), whole)
        assert np.array_equal(whole[0], p[0])  # the first frame passes as it is


def test_a_still_performer_gives_a_still_pose_and_a_moving_one_is_not_delayed() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(120) / 20.0
    still = np.ones((120, 22, 3)) + rng.normal(0.0, 0.002, (120, 22, 3))  # a held pose with 2 mm of jitter
    out = OneEuroFilter().process(still, np.full((120, 22), 0.02))  # the performer barely moves
    assert _accel(out) < 0.2 * _accel(still)
    swing = np.zeros((120, 22, 3))
    swing[..., 0] = 0.3 * np.sin(2 * np.pi * 1.5 * t)[:, None]  # 0.3 m at 1.5 Hz: up to 2.8 m/s
    speed = np.abs(0.3 * 2 * np.pi * 1.5 * np.cos(2 * np.pi * 1.5 * t))[:, None].repeat(22, 1)  # the performer's
    out = OneEuroFilter().process(swing, speed)
    assert np.abs(out - swing).max() < 0.05 * 0.3 + 0.02  # no visible lag while it moves
    slow = OneEuroFilter(SmoothConfig(beta=0.0)).process(swing, speed)  # the cutoff held at its still value
    assert np.abs(slow - swing).max() > 0.15  # which would lag a lot: the speeds are what lift it


def test_a_joint_that_just_moved_still_counts_as_moving_for_hold_s():
    """The performer's joint stops at frame 20; the output's joint (its timing differs: a style) moves 20 cm at
    frame 24. With the peak hold it follows within a few frames; without it, it lags as a still joint does."""
    speed = np.zeros((60, 1))
    speed[:20] = 1.0  # m/s, then still
    p = np.zeros((60, 1, 3))
    p[24:, 0, 0] = 0.2  # (T, 1, 3) a step
    held = OneEuroFilter(SmoothConfig(hold_s=0.5)).process(p, speed)
    plain = OneEuroFilter(SmoothConfig(hold_s=0.0)).process(p, speed)
    assert held[27, 0, 0] > 0.19  # caught up within 3 frames
    assert plain[27, 0, 0] < 0.12  # a still joint's 0.5 Hz cutoff: far behind
    assert np.abs(held[-1] - p[-1]).max() < 1e-3  # and both settle where the joint went
    f = OneEuroFilter(SmoothConfig(hold_s=0.5))  # the hold carries from block to block
    parts = np.concatenate([f.process(p[:22], speed[:22]), f.process(p[22:], speed[22:])])
    assert np.array_equal(parts, held)


def test_hold_joints_holds_only_the_named_joints():
    speed = np.zeros((60, 2))
    speed[:20] = 1.0  # both joints' performer stops at frame 20
    p = np.zeros((60, 2, 3))
    p[24:, :, 0] = 0.2  # both output joints step at frame 24
    out = OneEuroFilter(SmoothConfig(hold_s=0.5, hold_joints=(0,))).process(p, speed)
    assert out[27, 0, 0] > 0.19 and out[27, 1, 0] < 0.12  # joint 0 held as moving, joint 1 smoothed as still


def test_a_second_stage_takes_more_jitter_out_of_a_still_pose_and_keeps_a_movement_and_blocks_equal():
    """``order`` 2: two low-passes in cascade at each frame's cutoff. Frame-to-frame jitter on a pose held still
    falls much further than with one stage (its power is far above the still cutoff); a 1.5 Hz swing the performer
    makes still passes without visible lag; block by block equals one call."""
    from dataclasses import replace

    import pytest

    rng = np.random.default_rng(2)
    t = np.arange(200) / 20.0
    still = np.ones((200, 22, 3)) + rng.normal(0.0, 0.002, (200, 22, 3))
    slow = np.full((200, 22), 0.02)
    one = OneEuroFilter(replace(SmoothConfig(), order=1)).process(still, slow)
    two_cfg = replace(SmoothConfig(), order=2)
    two = OneEuroFilter(two_cfg).process(still, slow)
    assert _accel(two[40:]) < 0.5 * _accel(one[40:])
    f = OneEuroFilter(two_cfg)
    assert np.array_equal(np.concatenate([f.process(still[a:b], slow[a:b]) for a, b in ((0, 3), (3, 77), (77, 200))]),
                          two)
    swing = np.zeros((200, 22, 3))
    swing[..., 0] = 0.3 * np.sin(2 * np.pi * 1.5 * t)[:, None]
    speed = np.abs(0.3 * 2 * np.pi * 1.5 * np.cos(2 * np.pi * 1.5 * t))[:, None].repeat(22, 1)
    out = OneEuroFilter(two_cfg).process(swing, speed)
    assert np.abs(out - swing).max() < 0.05 * 0.3 + 0.03
    with pytest.raises(ValueError, match="order"):
        SmoothConfig(order=0)
