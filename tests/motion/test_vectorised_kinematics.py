"""The vectorised kinematics equal the walks they replace: HumanML3D's IK over all bones at once equals
its chain walk (rot = rot * (rot^-1 * qbetween)), uniform_skeleton's one-call bone placement equals FK of
that IK, and FK/IK one tree depth at a time equal the joint-by-joint walk (torch's FK path) on a real-ish
clip, one frame and batched leading dimensions."""

from __future__ import annotations

import numpy as np
import torch

from morphostyle.motion import features as F
from morphostyle.motion.kinematics import depth_levels, fit_branch_rest, forward_kinematics, inverse_kinematics
from morphostyle.motion.rotations import qbetween, qinv, qmul
from morphostyle.motion.skeleton import FACE_JOINTS, KINEMATIC_CHAIN, PARENTS, RAW_OFFSETS, canonical_skeleton
from morphostyle.runtime.synth import synthetic_walk


def _clip(n: int = 120, noise: float = 0.01) -> np.ndarray:
    pos = np.asarray(synthetic_walk(n, fps=20.0), np.float64)  # (T, 22, 3)
    return pos + np.random.default_rng(0).normal(0.0, noise, pos.shape)


def _hml_ik_walk(joints: np.ndarray) -> np.ndarray:
    """HumanML3D's own chain walk (the reference the vectorised IK replaces), smooth_forward False."""
    forward = F._ik_forward(joints[:, list(FACE_JOINTS)], False)  # the face joints (T, 4, 3)
    root = qbetween(forward, np.broadcast_to(np.array([0.0, 0.0, 1.0]), forward.shape))
    root[0] = (1.0, 0.0, 0.0, 0.0)
    quats = np.zeros(joints.shape[:-1] + (4,))
    quats[:, 0] = root
    for chain in KINEMATIC_CHAIN:
        rot = root
        for a, b in zip(chain[:-1], chain[1:], strict=True):
            u = np.broadcast_to(RAW_OFFSETS[b], (len(joints), 3))
            v = F._unit(joints[:, b] - joints[:, a])
            r_loc = qmul(qinv(rot), qbetween(u, v))
            quats[:, b] = r_loc
            rot = qmul(rot, r_loc)
    return quats


def test_hml_ik_and_uniform_skeleton_equal_the_chain_walk() -> None:
    joints = _clip()
    np.testing.assert_allclose(F.hml_inverse_kinematics(joints), _hml_ik_walk(joints), atol=1e-12)
    walk = F.hml_forward_kinematics(_hml_ik_walk(joints), joints[:, 0], F.canonical_offsets())
    uni = F.uniform_skeleton(joints)
    # the same bones as FK of the walk's IK on the uniform offsets; the root path scaled by one factor
    assert np.abs((uni - uni[:, :1]) - (walk - walk[:, :1])).max() < 1e-12
    s = uni[:, 0] / joints[:, 0]  # (T, 3)
    assert np.abs(s - s.flat[0]).max() < 1e-9 and s.flat[0] > 0


def test_levelwise_fk_and_ik_equal_the_joint_walk() -> None:
    joints = _clip()
    sk = fit_branch_rest(joints, canonical_skeleton())
    levels = depth_levels(sk.parents)
    assert sorted(np.concatenate(levels).tolist()) == list(range(22))
    assert all(PARENTS[j] in levels[k - 1] for k in range(1, len(levels)) for j in levels[k])
    q = inverse_kinematics(joints, sk)  # (T, 22, 4)
    pos, rot = forward_kinematics(q, joints[:, 0], sk.offsets, sk.parents)
    tp, tr = forward_kinematics(torch.tensor(q), torch.tensor(joints[:, 0]), torch.tensor(sk.offsets), sk.parents)
    np.testing.assert_allclose(pos, tp.numpy(), atol=1e-12)  # the walk (torch rounds its products its own way)
    np.testing.assert_allclose(rot, tr.numpy(), atol=1e-12)
    clean = _clip(noise=0.0)  # a rigid clip: FK(IK) reproduces it
    rigid = fit_branch_rest(clean, canonical_skeleton())
    again, _ = forward_kinematics(inverse_kinematics(clean, rigid), clean[:, 0], rigid.offsets, rigid.parents)
    assert np.abs(again - clean).max() < 1e-5
    # one frame and a (B, T) batch give what the (T,) call gives
    assert np.array_equal(inverse_kinematics(joints[7], sk), q[7])
    assert np.array_equal(inverse_kinematics(joints.reshape(2, 60, 22, 3), sk).reshape(q.shape), q)


def test_rigid_positions_equal_the_ik_fk_round_trip() -> None:
    """``rigid_positions`` (what the finishing runs before foot locking) equals FK(IK(p)) on the rest's
    directions with per-frame lengths, for a noisy clip whose branches are not rigid."""
    from morphostyle.model.infer.windows import exact_bones, pose, solve_rotations
    from morphostyle.motion.kinematics import rigid_positions

    sk = canonical_skeleton()
    lengths = np.broadcast_to(sk.bone_lengths * 1.1, (120, 22)).copy()
    lengths[:, 5] *= np.linspace(1.0, 1.05, 120)  # a body fade: lengths change over the frames
    pos = exact_bones(_clip(noise=0.02), lengths)
    rest_dirs = fit_branch_rest(pos, sk)
    rest = rest_dirs.with_bone_lengths(sk.bone_lengths)
    want = pose(solve_rotations(pos, rest), pos[:, 0], rest_dirs, lengths)
    got = rigid_positions(pos, rest, lengths)
    assert np.abs(got - want).max() < 1e-12
    assert np.abs(got - pos).max() > 1e-3  # the branches really moved
