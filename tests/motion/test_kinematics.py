"""FK and IK: FK(IK(FK(q))) == FK(q) on the canonical skeleton, batched == unbatched, no NaN."""

import numpy as np
import torch

from morphostyle.motion.kinematics import forward_kinematics, inverse_kinematics
from morphostyle.motion.rotations import qnormalize
from morphostyle.motion.skeleton import Skeleton, bone_lengths_of, canonical_skeleton


def _random_motion(t=12, seed=0):
    rng = np.random.default_rng(seed)
    return qnormalize(rng.normal(size=(t, 22, 4))), rng.normal(size=(t, 3))


def test_fk_keeps_bone_lengths_and_ik_recovers_positions():
    sk = canonical_skeleton()
    q, root = _random_motion()
    pos, _ = forward_kinematics(q, root, sk.offsets, sk.parents)  # (T, 22, 3)
    assert np.allclose(bone_lengths_of(pos), sk.bone_lengths[None], atol=1e-12)
    q2 = inverse_kinematics(pos, sk)
    pos2, _ = forward_kinematics(q2, root, sk.offsets, sk.parents)
    assert np.abs(pos2 - pos).max() < 1e-9


def test_ik_twist_choice_is_zero_twist_for_single_child_joints():
    sk = canonical_skeleton()
    pos = sk.rest_positions()[None]
    q = inverse_kinematics(pos, sk)
    assert np.allclose(np.abs(q[..., 0]), 1.0)  # rest pose -> identity everywhere


def test_batched_equals_unbatched():
    sk = canonical_skeleton()
    q, root = _random_motion(6, 1)
    pos, _ = forward_kinematics(q, root, sk.offsets, sk.parents)
    batched = inverse_kinematics(pos.reshape(2, 3, 22, 3), sk).reshape(6, 22, 4)
    single = np.stack([inverse_kinematics(p[None], sk)[0] for p in pos])
    assert np.allclose(batched, single)


def test_torch_fk_matches_numpy():
    sk = canonical_skeleton()
    q, root = _random_motion(4, 2)
    pos, rot = forward_kinematics(q, root, sk.offsets, sk.parents)
    pt, rt = forward_kinematics(torch.tensor(q), torch.tensor(root), torch.tensor(sk.offsets), sk.parents)
    assert np.allclose(pt.numpy(), pos) and np.allclose(rt.numpy(), rot)


def test_zero_length_bone_gives_no_nan():
    names = ("root", "a", "b", "c")
    sk = Skeleton(names, (-1, 0, 1, 2), np.array([[0, 0, 0], [0, 1.0, 0], [0, 0, 0], [0, 1.0, 0]]))
    pos = np.array([[[0, 0, 0], [0, 1, 0], [0, 1, 0], [1, 1, 0]]], dtype=float)
    q = inverse_kinematics(pos, sk)
    assert np.isfinite(q).all()
    out, _ = forward_kinematics(q, pos[:, 0], sk.offsets, sk.parents)
    assert np.isfinite(out).all()


def test_fit_branch_rest_makes_ik_exact_for_rigid_branches_on_another_rest_shape():
    """A clip whose collars sit at another angle to the neck than the canonical rest."""
    from morphostyle.motion.kinematics import fit_branch_rest

    sk = canonical_skeleton()
    other = sk.offsets.copy()
    for j, tilt in ((13, 0.6), (14, 0.6), (1, -0.4), (2, -0.4)):  # collars up, hips down
        d = other[j] / np.linalg.norm(other[j]) + np.array([0.0, tilt, 0.1])
        other[j] = d / np.linalg.norm(d) * np.linalg.norm(other[j])
    src = Skeleton(sk.names, sk.parents, other)
    q, root = _random_motion(20, 3)
    pos, _ = forward_kinematics(q, root, src.offsets, src.parents)
    plain = inverse_kinematics(pos, sk)
    plain_pos, _ = forward_kinematics(plain, root, sk.offsets, sk.parents)
    assert np.abs(plain_pos - pos).max() > 0.02
    fitted = fit_branch_rest(pos, sk)
    assert np.allclose(fitted.bone_lengths, sk.bone_lengths)
    assert np.allclose(fitted.offsets[[3, 12]], sk.offsets[[3, 12]])  # primary children unchanged
    q2 = inverse_kinematics(pos, fitted)
    pos2, _ = forward_kinematics(q2, root, fitted.offsets, fitted.parents)
    assert np.abs(pos2 - pos).max() < 1e-9
