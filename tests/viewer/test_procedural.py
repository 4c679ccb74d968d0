"""Procedural performer: deterministic per seed, rigid canonical bones, feet on the floor and
planted, plausible walking speed, every action reachable, no NaN."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from morphostyle.motion.skeleton import BONE_LENGTHS, bone_lengths_of
from morphostyle.viewer.procedural import ACTIONS, PerformerConfig, ProceduralPerformer, procedural_clip

FPS = 20.0


def _root_speed(clip: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(clip[:, 0, [0, 2]], axis=0), axis=-1) * FPS  # (T-1,)


def test_deterministic_per_seed_and_iterator_matches_clip():
    a = procedural_clip(12.0, seed=7)
    b = procedural_clip(12.0, seed=7)
    c = procedural_clip(12.0, seed=8)
    assert a.shape == (240, 22, 3)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1  # another seed is another performance
    it = ProceduralPerformer(PerformerConfig(seed=7)).frames(block=7)  # other block size, same motion
    streamed = np.stack(list(itertools.islice(it, 240)))
    np.testing.assert_allclose(streamed, a, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_rigid_bones_no_nan_feet_on_floor(seed):
    clip = procedural_clip(20.0, seed=seed)
    assert np.all(np.isfinite(clip))
    lengths = bone_lengths_of(clip)  # (T, 22)
    np.testing.assert_allclose(lengths[:, 1:], np.broadcast_to(BONE_LENGTHS[1:], lengths[:, 1:].shape), atol=1e-6)
    feet = clip[:, [7, 8, 10, 11], 1]  # ankles and toes, (T, 4)
    assert feet.min() >= -1e-6  # nothing goes through the floor
    assert feet.min() < 0.03  # and the feet do reach it
    # walking has no flight phase: some foot is on the floor in every frame
    assert np.all(np.minimum(clip[:, 10, 1], clip[:, 11, 1]) < 0.04)
    assert 0.8 < clip[:, 0, 1].min() and clip[:, 0, 1].max() < 0.97  # pelvis height of a standing adult


@pytest.mark.parametrize("speed", [0.6, 1.2, 1.7])
def test_walking_speed_follows_the_setting(speed):
    clip = procedural_clip(12.0, seed=0, speed=speed, actions=("walk",))
    v = _root_speed(clip)[int(3 * FPS):]  # after the start from standing
    assert 0.5 <= v.mean() <= 2.0
    assert v.mean() == pytest.approx(speed, rel=0.15)
    # steps get longer with speed: the feet move, the pelvis does not just glide
    assert np.ptp(clip[:, 10, 2] - clip[:, 0, 2]) > 0.3 * speed


def test_planted_feet_slide_little():
    clip = procedural_clip(15.0, seed=2, actions=("walk", "turn_left", "walk", "turn_right"))
    for toe in (10, 11):
        y = clip[:-1, toe, 1]
        v = np.linalg.norm(np.diff(clip[:, toe, [0, 2]], axis=0), axis=-1) * FPS
        planted = y < 0.02
        assert planted.mean() > 0.4  # a foot is down most of a stride
        assert np.median(v[planted]) < 0.03  # planted toes stay put
        assert v[planted].mean() < 0.12  # landing roll included, far below the 1.1 m/s walk


def test_stop_stands_still_and_wave_raises_right_hand():
    stand = procedural_clip(4.0, seed=0, actions=("stop",))
    assert _root_speed(stand).max() < 1e-6
    wave = procedural_clip(5.0, seed=0, actions=("wave",))
    late = wave[int(2 * FPS):]
    assert np.all(late[:, 21, 1] > late[:, 15, 1])  # right wrist above the head
    assert np.all(late[:, 20, 1] < late[:, 0, 1])  # left hand still hangs by the hip
    sway = late[:, 21, 0] - late[:, 19, 0]  # the forearm swings side to side
    assert np.ptp(sway) > 0.1


def test_turns_change_heading_the_right_way():
    for action, sign in (("turn_left", 1.0), ("turn_right", -1.0)):
        clip = procedural_clip(6.0, seed=0, actions=(action,))
        pelvis = clip[:, 0]
        left = clip[:, 1] - clip[:, 2]  # the body's left, (cos h, 0, -sin h) for heading h
        heading = np.unwrap(np.arctan2(-left[:, 2], left[:, 0]))  # radians, positive toward +X
        turned = heading[-1] - heading[0]
        assert sign * turned > np.radians(150)
        assert np.all(sign * np.diff(heading[int(2 * FPS):]) > 0)  # it keeps turning one way
        assert sign * pelvis[-1, 0] > 0.5  # a left turn curves toward +X (the performer's left)


def test_random_script_uses_every_action():
    perf = ProceduralPerformer(PerformerConfig(seed=3))
    perf.clip(120.0)
    kinds = {a.kind for a in perf.actions}
    assert kinds == set(ACTIONS)
    assert perf.action_at(0.1) == "stop"  # starts standing


def test_bad_settings_are_refused():
    with pytest.raises(ValueError):
        ProceduralPerformer(PerformerConfig(speed=5.0))
    with pytest.raises(ValueError):
        ProceduralPerformer(PerformerConfig(actions=("moonwalk",)))
