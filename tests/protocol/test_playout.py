"""Paced playout (protocol/playout.py): bursts in, a steady clock out; exact interpolation; a bounded delay.

Everything runs on an injected clock, so the checks are exact."""

from __future__ import annotations

import numpy as np
import pytest

from morphostyle.protocol import messages as m
from morphostyle.protocol.playout import Playout, PlayoutConfig, slerp


def quat_y(angle: np.ndarray) -> np.ndarray:
    a = np.asarray(angle, np.float64)
    return np.stack([np.cos(a / 2), np.zeros_like(a), np.sin(a / 2), np.zeros_like(a)], -1)


def frames(first: int, n: int, final: bool = False) -> m.Frames:
    """n frames of a body walking along +z at 1 m/s, turning slowly, every joint rotating about +y."""
    f = np.arange(first, first + n)
    t = f / 20.0
    pos = np.zeros((n, 22, 3), np.float32)
    pos[:, :, 2] = t[:, None]
    pos[:, :, 1] = np.linspace(0, 1.7, 22)[None]
    rot = np.repeat(quat_y(0.3 * t)[:, None], 22, axis=1).astype(np.float32)  # (n, 22, 4)
    root = pos[:, 0].copy()
    heading = (0.3 * t + np.pi - 0.1).astype(np.float32)  # crosses +pi: the wrap must not show
    heading = (heading + np.pi) % (2 * np.pi) - np.pi
    return m.Frames(stream="s", frame_index=f.astype(np.int64), source_frame=f.astype(np.int64), positions=pos,
                    rotations=rot, root=root.astype(np.float32), heading=heading, timings={}, final=final)


def test_bursts_of_ten_frames_play_at_a_steady_sixty_hertz_and_a_late_burst_only_holds():
    p = Playout(PlayoutConfig(rate=60.0, delay_s=0.1, grow_s=0.05))
    rng = np.random.default_rng(0)
    arrivals = [(0.5 * k + rng.uniform(0, 0.08) + (0.3 if k == 4 else 0.0), frames(10 * k, 10))
                for k in range(40)]  # 20 s, jittered; the fifth burst 0.3 s late
    out, held = [], []
    t, a = 0.0, 0
    while t < 19.0:
        while a < len(arrivals) and arrivals[a][0] <= t:
            p.push(arrivals[a][1], arrivals[a][0])
            a += 1
        pose = p.sample(t)
        if pose is not None:
            out.append((t, pose.frame))
            held.append(pose.held)
        t += 1 / 60
    times, fr = np.array(out).T
    assert np.all(np.diff(fr) >= 0)  # never back in time
    late = times > 3.5  # after the late burst
    steps = np.diff(fr)[late[1:]]
    # one third of a 20 fps frame per 60 Hz sample, or up to 3 % more while the clock sheds surplus delay
    assert np.all(steps >= 20 / 60 - 1e-9) and np.all(steps <= 20 / 60 * 1.03 + 1e-9)
    assert np.any(steps > 20 / 60 * 1.01)  # it did catch up
    assert not any(np.array(held)[late])
    # the late burst taught the buffer about 0.1 + 0.3 + 0.05 s of delay; catching up shed it again, down
    # to the margin the latest recent burst needs
    assert 0.0 < p.delay_s < 0.2
    assert p.underruns > 0 and any(held)  # the late burst ran the buffer dry: the pose held, then went on


def test_samples_interpolate_positions_linearly_rotations_by_slerp_and_heading_across_the_wrap():
    p = Playout(PlayoutConfig(delay_s=0.0))
    msg = frames(0, 40)
    p.push(msg, 0.0)
    for k in (5, 19, 30):
        exact = p.sample(k / 20.0)
        np.testing.assert_allclose(exact.positions, msg.positions[k], atol=1e-6)
        np.testing.assert_allclose(exact.rotations, msg.rotations[k], atol=1e-6)
    mid = p.sample(31.5 / 20.0)
    np.testing.assert_allclose(mid.positions, (msg.positions[31] + msg.positions[32]) / 2, atol=1e-6)
    np.testing.assert_allclose(mid.rotations[0], quat_y(0.3 * 31.5 / 20.0), atol=1e-6)  # slerp about one axis
    want = (0.3 * 31.5 / 20.0 + np.pi - 0.1 + np.pi) % (2 * np.pi) - np.pi
    assert np.isclose((mid.heading - want + np.pi) % (2 * np.pi) - np.pi, 0.0, atol=1e-6)


def test_slerp_takes_the_short_way_and_keeps_unit_length():
    q0 = quat_y(np.array([0.0, 0.2]))
    q1 = -quat_y(np.array([0.4, 0.2]))  # the same rotations with the other sign
    mid = slerp(q0, q1, 0.5)
    np.testing.assert_allclose(np.abs(mid), np.abs(quat_y(np.array([0.2, 0.2]))), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(mid, axis=-1), 1.0)


def test_frames_faster_than_real_time_make_the_clock_jump_and_keep_the_delay_bounded():
    p = Playout(PlayoutConfig(delay_s=0.1, max_delay_s=0.5))
    p.push(frames(0, 20), 0.0)
    p.sample(0.2)
    p.push(frames(20, 200), 0.9)  # 10 s of motion at once; its first frame plays at 1.1 s
    assert p.skips == 0 and abs(p.delay_s - 0.2) < 1e-9
    p.push(frames(220, 200), 1.0)  # and again: its first frame would wait 10.1 s
    assert p.skips == 1 and abs(p.delay_s - 0.5) < 1e-9
    pose = p.sample(1.05)
    assert pose.frame >= 210  # the clock jumped


def test_the_final_frame_ends_the_stream_without_underruns():
    p = Playout(PlayoutConfig(delay_s=0.0))
    p.push(frames(0, 10, final=True), 0.0)
    t = 0.0
    while not p.done(t):
        assert p.sample(t) is not None
        t += 1 / 60
    assert p.underruns == 0 and abs(t - 9 / 20) < 2 / 60
    assert p.sample(t + 1).frame == 9  # holds the last pose


def test_bad_config_is_refused():
    with pytest.raises(ValueError):
        PlayoutConfig(rate=0)
    with pytest.raises(ValueError):
        PlayoutConfig(delay_s=2.0, max_delay_s=1.0)


def test_the_steady_state_buffer_is_the_recent_jitter_one_frame_and_the_margin():
    """Hop-sized bursts (2 frames every 0.1 s) with 20 ms of jitter: catch-up sheds the initial delay until the
    least-waiting message of the last seconds waits one frame period plus ``margin_s``, and nothing runs dry."""
    cfg = PlayoutConfig(rate=60.0, delay_s=0.1, margin_s=0.025)
    p = Playout(cfg)
    rng = np.random.default_rng(1)
    arrivals = [(0.1 * k + 0.07 + rng.uniform(0, 0.02), frames(2 * k, 2)) for k in range(200)]  # 20 s
    waits, t, a = [], 0.0, 0
    while t < 20.0:
        while a < len(arrivals) and arrivals[a][0] <= t:
            p.push(arrivals[a][1], arrivals[a][0])
            waits.append((arrivals[a][0], p.delay_s))
            a += 1
        p.sample(t)
        t += 1 / 60
    late = [w for at, w in waits if at > 14.0]
    assert p.underruns == 0
    assert 1 / 20 + cfg.margin_s - 0.005 <= min(late) <= 1 / 20 + cfg.margin_s + 0.005
    assert max(late) <= 1 / 20 + cfg.margin_s + 0.02 + 0.005  # plus the jitter, not the initial 0.1 s
    with pytest.raises(ValueError, match="margin_s"):
        PlayoutConfig(margin_s=-0.01)


def run_clock(cfg: PlayoutConfig, arrivals, until: float):
    """Sample ``cfg``'s playout at its rate over ``arrivals`` up to ``until``: (times, poses, playout)."""
    p = Playout(cfg)
    out, t, a = [], 0.0, 0
    while t < until:
        while a < len(arrivals) and arrivals[a][0] <= t:
            p.push(arrivals[a][1], arrivals[a][0])
            a += 1
        pose = p.sample(t)
        if pose is not None:
            out.append((t, pose))
        t += 1 / cfg.rate
    return out, p


def first_played(out) -> dict[int, float]:
    """Frame -> the first sample whose pose reached it from frames that were there (not a prediction)."""
    played, nxt = {}, 0
    for t, pose in out:
        while nxt <= min(pose.frame, pose.newest) + 1e-9:
            played[nxt] = t
            nxt += 1
    return played


def test_extrapolation_plays_each_message_one_frame_period_sooner_and_predicts_steady_motion_exactly():
    """Hop-2 bursts every 0.1 s with 20 ms of jitter: with extrapolate_s one frame period the buffer settles at
    the margin instead of a frame period plus the margin, so every frame plays about 50 ms sooner; the body moves
    at a constant velocity and turn rate, so the predictions are the real poses (nothing to correct)."""
    rng = np.random.default_rng(1)
    arrivals = [(0.1 * k + 0.07 + rng.uniform(0, 0.02), frames(2 * k, 2)) for k in range(200)]  # 20 s
    plain, p0 = run_clock(PlayoutConfig(rate=60.0), arrivals, 20.0)
    ahead, p1 = run_clock(PlayoutConfig(rate=60.0, extrapolate_s=0.05), arrivals, 20.0)
    a, b = first_played(plain), first_played(ahead)
    late = [f for f in a if f in b and a[f] > 14.0]
    saved = np.array([a[f] - b[f] for f in late])
    assert abs(np.median(saved) - 0.05) < 1 / 60 + 1e-9
    assert p1.underruns == 0 and p0.underruns == 0
    assert any(pose.predicted for _, pose in ahead)
    assert p1.correction < 1e-5  # constant motion: the prediction was right
    for _, pose in ahead:  # predicted poses are the steady walk's own
        want = frames(0, 400).positions[0, :, :].astype(np.float64) + [0, 0, pose.frame / 20.0]
        np.testing.assert_allclose(pose.positions, want, atol=1e-5)
    fr = np.array([pose.frame for _, pose in ahead])
    assert np.all(np.diff(fr) >= 0)  # never back in time


def test_a_wrong_prediction_is_faded_out_not_jumped():
    """The body stops dead: the predictions overshoot, and when the real frames come the pose eases back over
    blend_s instead of jumping there in one sample (blend_s 0 jumps)."""
    def stop_at(msg: m.Frames, at: int) -> m.Frames:
        pos = msg.positions.copy()
        pos[:, :, 2] = np.minimum(pos[:, :, 2], at / 20.0)
        return m.Frames(**{**msg.__dict__, "positions": pos, "root": pos[:, 0].copy()})

    arrivals = [(0.1 * k + 0.07, stop_at(frames(2 * k, 2), 141)) for k in range(90)]  # stops at 7 s, after catch-up
    steps = {}
    for blend in (0.0, 0.05):
        out, p = run_clock(PlayoutConfig(rate=60.0, extrapolate_s=0.05, blend_s=blend), arrivals, 9.0)
        z = np.array([pose.positions[0, 2] for _, pose in out])
        steps[blend] = max(-np.diff(z).min(), 0.0)  # the largest step backwards
        assert p.correction > 0.01  # it did overshoot
    assert steps[0.0] > 0.01  # the jump back, in one sample
    assert steps[0.05] < steps[0.0] / 2  # faded out over three samples
    with pytest.raises(ValueError, match="extrapolate_s"):
        PlayoutConfig(extrapolate_s=0.5)
