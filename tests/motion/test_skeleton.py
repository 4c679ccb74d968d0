"""Canonical skeleton: structure, mirror map, and its bone lengths against HumanML3D's sample."""

import numpy as np

from morphostyle.motion import skeleton as S


def test_structure_is_topological_and_consistent():
    sk = S.canonical_skeleton()
    assert sk.num_joints == 22 == len(S.JOINT_NAMES)
    assert all(p < j for j, p in enumerate(S.PARENTS) if j)
    chain_edges = {(a, b) for ch in S.KINEMATIC_CHAIN for a, b in zip(ch[:-1], ch[1:], strict=True)}
    assert chain_edges == {(p, j) for j, p in enumerate(S.PARENTS) if p >= 0}


def test_mirror_map_is_an_involution_that_swaps_sides():
    m = np.array(S.MIRROR)
    assert (m[m] == np.arange(22)).all()
    for j, name in enumerate(S.JOINT_NAMES):
        other = S.JOINT_NAMES[m[j]]
        assert other == name.replace("left", "#").replace("right", "left").replace("#", "right")


def test_mirror_positions_preserves_bone_lengths():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(5, 22, 3))
    mirrored = S.mirror_positions(pos)
    assert np.allclose(S.bone_lengths_of(pos)[:, np.array(S.MIRROR)], S.bone_lengths_of(mirrored))
    assert np.allclose(S.mirror_positions(mirrored), pos)


def test_bone_lengths_are_humanml3d_uniform_skeleton(hml_sample):
    joints = np.load(hml_sample / "new_joints" / "012314.npy")
    measured = S.bone_lengths_of(joints.astype(np.float64))
    assert measured[:, 1:].std(axis=0).max() < 1e-5  # the sample is on one skeleton
    assert np.abs(measured.mean(axis=0) - S.BONE_LENGTHS).max() < 1e-5


def test_with_bone_lengths_and_rest_positions():
    sk = S.canonical_skeleton()
    longer = sk.with_bone_lengths(sk.bone_lengths * 2)
    assert np.allclose(longer.bone_lengths, 2 * sk.bone_lengths)
    rest = sk.rest_positions()
    assert np.allclose(S.bone_lengths_of(rest), sk.bone_lengths)
