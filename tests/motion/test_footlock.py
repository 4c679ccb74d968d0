"""Foot locking, floor and root tracking (motion/footlock.py): frame-causal (block by block equals one call),
exact bones, nothing below the floor, planted feet held, the root follows a reference path at bounded speed."""

from __future__ import annotations

import numpy as np
from tests_helpers import synthetic_walk

from morphostyle.motion.footlock import (
    ANKLES,
    TOES,
    FootLocker,
    RootTracker,
    knee_above_floor,
    toe_skate,
    two_bone_ik,
)
from morphostyle.motion.skeleton import PARENTS


def _bones(p: np.ndarray) -> np.ndarray:  # (T, 22, 3) -> (T, 21)
    return np.linalg.norm(p[:, 1:] - p[:, list(PARENTS[1:])], axis=-1)


def _sliding_walk(frames: int = 160, slide: float = 0.008) -> tuple[np.ndarray, np.ndarray]:
    """A walk (1 m/s along +Z) whose stance feet slide forward ``slide`` m per frame and float 2 cm, as a
    decoder's do, with exact leg bones (built by two-bone IK); contacts = the stance phases. (T,22,3), (T,4)."""
    p = synthetic_walk(frames)
    t = np.arange(frames) / 20.0
    p[:, :, 2] += t[:, None] * 1.0 - p[:, :1, 2]  # the pelvis walks along +Z at 1 m/s
    p[:, :, 0] -= p[:, :1, 0]
    p[:, :, 1] += 0.92 - p[:, :1, 1]
    l1, l2, lf = 0.40, 0.40, 0.12
    contacts = np.zeros((frames, 4))
    period = 20  # frames per stride
    for side, (hip, knee, ankle, toe) in enumerate(((1, 4, 7, 10), (2, 5, 8, 11))):
        p[:, hip] = p[:, 0] + [0.09 if side == 0 else -0.09, -0.05, 0.0]
        plant = None
        for f in range(frames):
            phase = ((f + side * period // 2) % period) / period
            if phase < 0.6:  # stance: the foot stays (and slides a little)
                if plant is None:
                    plant = np.array([p[f, hip, 0], 0.1, p[f, 0, 2] + 0.15])
                plant = plant + [0.0, 0.0, slide]
                goal = plant + [0.0, 0.02, 0.0]
                contacts[f, 2 * side:2 * side + 2] = 1.0
            else:  # swing: forward with a lift
                plant = None
                s_ = (phase - 0.6) / 0.4
                goal = np.array([p[f, hip, 0], 0.1 + 0.08 * np.sin(np.pi * s_), p[f, 0, 2] - 0.15 + 0.3 * s_])
            bend = p[f, hip] + [0.0, -0.2, 0.2]
            k, a_ = two_bone_ik(p[f, hip], bend, bend, goal, l1, l2)
            p[f, knee], p[f, ankle] = k, a_
            p[f, toe] = a_ + [0.0, -0.08, np.sqrt(lf * lf - 0.08 * 0.08)]
    return p, contacts


def test_blockwise_equals_one_call() -> None:
    p, c = _sliding_walk()
    bones = np.r_[0.0, _bones(p[:1])[0]]
    whole = FootLocker(bones).process(p, c)
    fl = FootLocker(bones)
    blocks = [fl.process(p[a:a + n], c[a:a + n]) for a, n in ((0, 7), (7, 1), (8, 50), (58, 102))]
    assert np.array_equal(np.concatenate(blocks), whole)
    ref = p[:, 0] + [0.3, 0.0, -0.2]
    whole_r = RootTracker(20.0).process(p, ref)
    rt = RootTracker(20.0)
    assert np.array_equal(np.concatenate([rt.process(p[:33], ref[:33]), rt.process(p[33:], ref[33:])]), whole_r)


def test_bones_exact_floor_respected_and_planted_feet_held() -> None:
    p, c = _sliding_walk()
    bones = np.r_[0.0, _bones(p[:1])[0]]
    out = FootLocker(bones).process(p, c)
    legs = [j - 1 for j in (4, 5, 7, 8, 10, 11)]  # the bones the locker moves get the given lengths exactly
    assert np.abs(_bones(out)[:, legs] - bones[1:][legs]).max() < 1e-9
    assert out[:, [*ANKLES, *TOES], 1].min() >= -1e-9
    assert toe_skate(out, 20.0) < 0.5 * toe_skate(p, 20.0)
    # during a held toe contact the toe is on the floor and does not move
    locked = c[:, 1] > 0.5
    assert np.median(out[locked, TOES[0], 1]) < 0.005
    # joints other than the legs only move down together, as much as the legs need to reach planted feet
    others = [j for j in range(22) if j not in (4, 5, 7, 8, 10, 11)]
    assert np.array_equal(out[:, others][..., [0, 2]], p[:, others][..., [0, 2]])
    dy = p[:, others, 1] - out[:, others, 1]  # (T, 16)
    assert np.allclose(dy, dy[:, :1]) and dy.min() >= -1e-12 and np.diff(dy[:, 0]).min() >= -0.01 - 1e-12


def test_two_bone_ik_reaches_keeps_lengths_and_swing_plane() -> None:
    hip, knee, ankle = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.55, 0.08]), np.array([0.0, 0.1, 0.0])
    l1, l2 = np.linalg.norm(knee - hip), np.linalg.norm(ankle - knee)
    goal = np.array([0.05, 0.15, 0.1])
    k, a = two_bone_ik(hip, knee, ankle, goal, l1, l2)
    assert np.allclose(a, goal) and np.isclose(np.linalg.norm(k - hip), l1) and np.isclose(np.linalg.norm(a - k), l2)
    assert (k - hip)[2] > 0  # the knee still bends forward
    far = np.array([0.0, -2.0, 0.0])  # out of reach: the leg stretches towards it, lengths kept
    k, a = two_bone_ik(hip, knee, ankle, far, l1, l2)
    assert np.isclose(np.linalg.norm(k - hip), l1) and np.isclose(np.linalg.norm(a - k), l2) and a[1] < hip[1]


def test_root_tracker_follows_at_bounded_speed() -> None:
    from morphostyle.motion.footlock import RootTrackConfig

    p, _ = _sliding_walk(200)
    ref = p[:, 0] + [0.5, 0.0, 0.0]  # the performer stands 0.5 m to the side
    ref[60:] += [0.0, 0.0, 2.0]  # and jumps 2 m ahead at frame 60 (a capture's reset frame)
    out = RootTracker(20.0, RootTrackConfig(snap_speed=0.0)).process(p, ref)  # (not jumping with it: a glide)
    step = np.linalg.norm(np.diff(out[:, 0] - p[:, 0], axis=0), axis=-1)
    assert step.max() <= RootTrackConfig().max_speed / 20.0 + 1e-12  # at most max_speed of correction
    assert step.max() > 0.9 * RootTrackConfig().max_speed / 20.0  # which the jump needs
    assert np.linalg.norm((out[-1, 0] - ref[-1])[[0, 2]]) < 1e-3
    assert np.allclose(out[:, :, 1], p[:, :, 1])  # horizontal only


def test_two_bone_ik_batched_equals_one_by_one() -> None:
    """The IK the locker runs on a whole block at once gives each frame what a call for that frame gives."""
    rng = np.random.default_rng(4)
    hip, knee, ankle, goal = (rng.normal(0, 0.3, (16, 3)) for _ in range(4))
    l1, l2 = rng.uniform(0.3, 0.5, 16), rng.uniform(0.3, 0.5, 16)
    k, a = two_bone_ik(hip, knee, ankle, goal, l1, l2)
    for i in range(16):
        ki, ai = two_bone_ik(hip[i], knee[i], ankle[i], goal[i], l1[i], l2[i])
        np.testing.assert_allclose(k[i], ki, atol=1e-12)
        np.testing.assert_allclose(a[i], ai, atol=1e-12)


def test_a_knee_bent_under_the_floor_turns_up_with_exact_bones_and_the_ankle_kept() -> None:
    """A crouch with the hip low: knees bent below the floor come up to it on the circle the two bones
    allow (lengths exact, ankle fixed, same side of the hip-ankle line); knees above it do not move."""
    rng = np.random.default_rng(0)
    n = 500
    hip = np.c_[rng.uniform(-0.3, 0.3, n), rng.uniform(0.15, 0.6, n), rng.uniform(-0.3, 0.3, n)]  # (n, 3)
    ankle = np.c_[rng.uniform(-0.3, 0.3, n), np.full(n, 0.08), rng.uniform(-0.3, 0.3, n)]
    bend = rng.normal(size=(n, 3))
    knee, ankle = two_bone_ik(hip, hip + bend, ankle, ankle, 0.42, 0.40)  # a leg of exact lengths, any bend
    out = knee_above_floor(hip, knee, ankle, 0.0)
    u = (ankle - hip) / np.linalg.norm(ankle - hip, axis=-1, keepdims=True)
    was_below = knee[:, 1] < 0.0
    assert was_below.sum() > 20 and (~was_below).sum() > 20  # the fixture has both kinds
    np.testing.assert_allclose(np.linalg.norm(out - hip, axis=-1), 0.42, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(ankle - out, axis=-1), 0.40, atol=1e-9)
    np.testing.assert_array_equal(out[~was_below], knee[~was_below])
    top = knee_above_floor(hip, knee, ankle, 10.0)  # an unreachable floor: the circle's highest point
    # each knee that was under it is now on the floor, or as high as its circle goes
    reach = np.isclose(out[:, 1], 0.0, atol=1e-9) | (out[:, 1] >= top[:, 1] - 1e-9)
    assert reach[was_below].all()
    side = np.sign(np.sum(np.cross(u, knee - hip) * [0, 1, 0], axis=-1))  # which side of the line it bent to
    side_out = np.sign(np.sum(np.cross(u, out - hip) * [0, 1, 0], axis=-1))
    keep = was_below & (np.abs(out[:, 1] - top[:, 1]) > 1e-6)  # at the very top the side is undefined
    assert (side[keep] == side_out[keep]).all()


def test_a_moving_free_foot_keeps_its_clearance_and_blocks_still_equal_one_call() -> None:
    """With ``clearance`` a foot that is not held and moves at ``clearance_speed`` or faster keeps its lowest joint
    that far above the floor (the walk's swing feet start and end 2 cm above it); held feet stay on the floor;
    with ``free_drop`` off a free foot keeps its height when the body is lowered. Block by block equals one call."""
    from dataclasses import replace

    from morphostyle.motion.footlock import FootLockConfig

    p, c = _sliding_walk()
    bones = np.r_[0.0, _bones(p[:1])[0]]
    cfg = replace(FootLockConfig(), clearance=0.04, clearance_speed=1.0, free_drop=False)
    plain = FootLocker(bones, replace(FootLockConfig(), clearance=0.0, free_drop=True)).process(p, c)  # the old way
    out = FootLocker(bones, cfg).process(p, c)
    fl = FootLocker(bones, cfg)
    assert np.array_equal(np.concatenate([fl.process(p[a:a + n], c[a:a + n]) for a, n in ((0, 9), (9, 151))]), out)
    settle = FootLockConfig().min_off + FootLockConfig().blend_out  # frames after a contact before a foot is free
    checked = 0
    for side in (0, 1):
        low = out[:, [ANKLES[side], TOES[side]], 1].min(axis=1)  # (T,)
        speed = np.linalg.norm(np.diff(out[:, TOES[side]][:, [0, 2]], axis=0), axis=-1) * 20.0  # (T - 1,)
        free = np.array([not c[max(0, t - settle):t + 1, 2 * side].any() for t in range(len(p))])
        fast = np.r_[False, speed >= 1.0] & free
        assert fast.sum() > 5
        checked += int(fast.sum())
        assert low[fast].min() >= 0.04 - 1e-6
        assert plain[fast][:, [ANKLES[side], TOES[side]], 1].min() < 0.04  # without it those frames were lower
        held = c[:, 2 * side + 1] > 0.5
        assert np.median(out[held, TOES[side], 1]) < 0.005  # held feet are still on the floor
    assert checked > 10
    legs = [j - 1 for j in (4, 5, 7, 8, 10, 11)]
    assert np.abs(_bones(out)[:, legs] - bones[1:][legs]).max() < 1e-9


def test_root_tracker_feed_forward_follows_a_performer_who_keeps_walking_faster() -> None:
    """A performer 2 m/s faster than the avatar: the proportional correction alone, bounded at 1 m/s, falls behind
    for good; with ``feed_forward`` (the default) and a bound above the gap the avatar stays on the path."""
    from morphostyle.motion.footlock import RootTrackConfig

    t = np.arange(100) / 20.0
    p = np.zeros((100, 22, 3))
    p[:, :, 2] = (1.0 * t)[:, None]  # the avatar walks at 1 m/s
    ref = np.zeros((100, 3))
    ref[:, 2] = 3.0 * t  # the performer at 3 m/s
    lag = RootTracker(20.0, RootTrackConfig(feed_forward=False, max_speed=1.0)).process(p, ref)[:, 0] - ref
    ff_cfg = RootTrackConfig(max_speed=3.0, feed_forward=True, ff_cutoff=1.0, gain=0.1)
    ff = RootTracker(20.0, ff_cfg).process(p, ref)[:, 0] - ref
    assert np.abs(lag[-1]).max() > 3.0  # 5 s at a 1 m/s shortfall
    assert np.abs(ff[-20:]).max() < 0.02
    rt = RootTracker(20.0, ff_cfg)
    parts = np.concatenate([rt.process(p[:31], ref[:31]), rt.process(p[31:], ref[31:])])
    assert np.array_equal(parts, RootTracker(20.0, ff_cfg).process(p, ref))


def _frames(fl: FootLocker, p: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Process frame by frame: the output (T, 22, 3) and each foot joint's lock state after each frame (T, 4)."""
    out, active = [], []
    for t in range(len(p)):
        out.append(fl.process(p[t:t + 1], c[t:t + 1]))
        active.append(fl.contact_state())
    return np.concatenate(out), np.array(active)


def test_a_lock_starts_only_once_its_joint_is_slow_with_onset_speed() -> None:
    """Contacts that begin 3 frames early, while the swinging foot still moves fast: by default a lock starts on
    the contact's first frame at any speed; with ``onset_speed`` it waits for a frame where the joint's free
    horizontal speed is at most that. Block by block still equals one call."""
    from dataclasses import replace

    from morphostyle.motion.footlock import FootLockConfig

    p, c = _sliding_walk()
    c = np.roll(c, -3, axis=0)  # each contact now begins in the swing's last frames
    bones = np.r_[0.0, _bones(p[:1])[0]]
    free_speed = np.r_[0.0, np.linalg.norm(np.diff(p[:, TOES[0]][:, [0, 2]], axis=0), axis=-1) * 20.0]  # (T,)
    onsets = {}
    for v in (0.0, 0.8):
        cfg = replace(FootLockConfig(), onset_speed=v)
        _, active = _frames(FootLocker(bones, cfg), p, c)
        starts = np.where(np.diff(active[:, 1].astype(int)) == 1)[0] + 1  # frames where the left toe's lock starts
        onsets[v] = free_speed[starts]
        fl = FootLocker(bones, cfg)
        whole = FootLocker(bones, cfg).process(p, c)
        assert np.array_equal(np.concatenate([fl.process(p[a:a + n], c[a:a + n]) for a, n in ((0, 13), (13, 147))]),
                              whole)
    assert len(onsets[0.0]) >= 4 and onsets[0.0].max() > 0.8  # the fixture's contacts begin on fast frames
    assert len(onsets[0.8]) >= 4 and onsets[0.8].max() <= 0.8


def test_a_released_foot_lifts_before_it_travels_with_peel() -> None:
    """With ``peel`` the first frame after a lock lets go keeps the held ankle's horizontal place (the foot lifts,
    the model's foot having swung away); without it the foot already travels a third of the way back."""
    from dataclasses import replace

    from morphostyle.motion.footlock import FootLockConfig

    p, c = _sliding_walk(slide=0.02)
    bones = np.r_[0.0, _bones(p[:1])[0]]
    moved = {}
    for peel in (0, 1):
        cfg = replace(FootLockConfig(), peel=peel)
        out, active = _frames(FootLocker(bones, cfg), p, c)
        ends = np.where(np.diff(active[:, 1].astype(int)) == -1)[0] + 1  # the first frame of each release
        ends = ends[ends < len(p) - 1]
        assert len(ends) >= 4
        moved[peel] = [np.linalg.norm((out[ends, j] - out[ends - 1, j])[:, [0, 2]], axis=-1) for j in (7, 10)]
        if peel:
            assert (out[ends, TOES[0], 1] >= out[ends - 1, TOES[0], 1] - 1e-9).all()  # it goes up, not down
    assert moved[0][0].min() > 0.02 and moved[0][1].min() > 0.02  # without it: a third of the way back
    assert moved[1][0].max() < 1e-6  # with it the ankle stays over its place and the toe only turns up about it
    assert moved[1][1].max() < 0.01


def test_a_heel_that_comes_down_under_a_held_toe_does_not_pull_the_toe_with_rigid_pin() -> None:
    """A toe held while the model's foot drifts away, then the ankle's contact begins: pinned where the model has
    it, the foot's length pulls the held toe over to it (a pop); with ``rigid_pin`` the toe does not move."""
    from dataclasses import replace

    from morphostyle.motion.footlock import FootLockConfig

    p, c = _sliding_walk(slide=0.02)
    c[:, 0] = 0.0  # the left ankle's contact: none ...
    stance = np.flatnonzero(c[:, 1] > 0.5)
    later = stance[np.r_[True, np.diff(stance) > 1]] + 4  # ... until 4 frames into each toe contact
    for t in later:
        c[t:t + 5, 0] = np.where(c[t:t + 5, 1] > 0.5, 1.0, 0.0)
    bones = np.r_[0.0, _bones(p[:1])[0]]
    jumps = {}
    for rigid in (False, True):
        out, active = _frames(FootLocker(bones, replace(FootLockConfig(), rigid_pin=rigid)), p, c)
        held = active[1:, 1] & active[:-1, 1]  # frames t where the toe was held at t-1 and t
        jumps[rigid] = np.linalg.norm(np.diff(out[:, TOES[0]], axis=0), axis=-1)[held].max()
    assert jumps[False] > 0.005
    assert jumps[True] < 1e-9


def test_a_low_slow_foot_is_held_without_contact_values_with_kin_speed() -> None:
    """Contact values all 0 (a decoder that missed them): the walk's stance toes float 4 cm and slide at 0.16 m/s;
    with ``kin_speed`` a joint that slow on a foot that low (``kin_height``) is in contact and held."""
    from dataclasses import replace

    from morphostyle.motion.footlock import FootLockConfig

    p, _ = _sliding_walk()
    none = np.zeros((len(p), 4))
    bones = np.r_[0.0, _bones(p[:1])[0]]
    off = FootLocker(bones).process(p, none)
    on = FootLocker(bones, replace(FootLockConfig(), kin_speed=0.5, kin_height=0.05)).process(p, none)
    assert toe_skate(off, 20.0) > 0.8 * toe_skate(p, 20.0)
    assert toe_skate(on, 20.0) < 0.25 * toe_skate(p, 20.0)


def test_root_tracker_jumps_with_a_performer_who_jumps_with_snap_speed() -> None:
    """A performer's root that jumps 2 m in a frame (a capture's reset): with ``snap_speed`` below that the avatar
    jumps with it in the same frame and stays on the path; block by block equals one call."""
    from morphostyle.motion.footlock import RootTrackConfig

    p, _ = _sliding_walk(200)
    ref = p[:, 0] + [0.5, 0.0, 0.0]
    ref[60:] += [0.0, 0.0, 2.0]
    cfg = RootTrackConfig(snap_speed=10.0)
    out = RootTracker(20.0, cfg).process(p, ref)
    err = np.linalg.norm((out[:, 0] - ref)[:, [0, 2]], axis=-1)
    assert err[60:].max() < 1e-3 and err[40:60].max() < 1e-3
    glide = RootTracker(20.0, RootTrackConfig(snap_speed=0.0)).process(p, ref)
    assert np.linalg.norm((glide[60:70, 0] - ref[60:70])[:, [0, 2]], axis=-1).min() > 0.4  # without it: a glide
    rt = RootTracker(20.0, cfg)
    assert np.array_equal(np.concatenate([rt.process(p[:60], ref[:60]), rt.process(p[60:], ref[60:])]), out)


def test_a_body_lowered_to_reach_its_feet_does_not_bob_with_rise_gain() -> None:
    """A still stance whose body the model holds 10 cm too high, its hip joints jittering by up to 6 mm from frame to
    frame: the locked feet need the body lowered, by an amount that changes with the jitter, so with a constant
    ``max_rise`` the whole body bobs with it (down at once, back up at 1 cm a frame); with ``rise_gain`` it rises
    back in proportion to its excess and stays still. Bones exact, feet held either way."""
    from dataclasses import replace

    from morphostyle.motion.footlock import FootLockConfig

    p0, _ = _sliding_walk(1)
    rng = np.random.default_rng(3)
    n = 120
    p = np.repeat(p0, n, axis=0)  # (T, 22, 3)
    upper = [j for j in range(22) if j not in (4, 5, 7, 8, 10, 11)]
    p[:, upper, 1] += 0.10
    p[:, [1, 2], 1] += rng.uniform(0.0, 0.006, n)[:, None]  # the hips' jitter
    c = np.ones((n, 4))
    bones = np.r_[0.0, _bones(p0)[0]]
    acc = {}
    for gain in (0.0, 0.1):
        out = FootLocker(bones, replace(FootLockConfig(), rise_gain=gain)).process(p, c)
        acc[gain] = np.abs(np.diff(out[20:, 0, 1], 2)).mean()  # (the pelvis's vertical second difference)
        legs = [j - 1 for j in (4, 5, 7, 8, 10, 11)]
        assert np.abs(_bones(out)[:, legs] - bones[1:][legs]).max() < 1e-9
        assert np.abs(out[:, TOES, :] - out[:1, TOES, :]).max() < 1e-9  # the feet do not move
    assert acc[0.0] > 0.002  # the jitter's millimetres
    assert acc[0.1] < 0.25 * acc[0.0]
