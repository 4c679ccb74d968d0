"""HumanML3D features: conformance with the dataset's sample, invariants of extraction and recovery."""

import numpy as np
import pytest
import torch

from morphostyle.motion import features as F
from morphostyle.motion.conformance import conformance_report
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.rotations import axis_angle_to_quat, qnormalize
from morphostyle.motion.skeleton import bone_lengths_of, canonical_skeleton, mirror_positions


def test_layout():
    assert F.CONTACTS.stop == F.FEATURE_DIM == 263
    assert [F.RIC.start, F.ROT6D.start, F.VEL.start, F.CONTACTS.start] == [4, 67, 193, 259]


def test_conformance_with_humanml3d_sample(hml_sample, capsys):
    report = conformance_report(hml_sample)
    with capsys.disabled():
        print("\nHumanML3D conformance (max abs error):")
        for name, errs in report.items():
            print(f"  {name}: " + ", ".join(f"{k}={v:.2g}" for k, v in errs.items()))
    assert report["recover_from_ric"]["positions_m"] <= 1e-5
    exact = report["extract_T_plus_1_frames"]
    assert max(exact.values()) <= 1e-4, exact
    # Without the frame that new_joints lacks, the smoothed heading drifts in the tail only.
    assert report["extract_T_frames_only"]["rotations"] < 0.05


def test_recover_torch_matches_numpy(hml_sample):
    vecs = np.load(hml_sample / "new_joint_vecs" / "012314.npy")
    a = F.recover_from_ric(vecs.astype(np.float64))
    b = F.recover_from_ric(torch.tensor(vecs, dtype=torch.float64)[None])[0].numpy()
    assert np.abs(a - b).max() < 1e-9


def _walk(t=60, seed=0):
    """A synthetic, rigid motion on a skeleton with longer legs than the canonical one."""
    rng = np.random.default_rng(seed)
    sk = canonical_skeleton()
    sk = sk.with_bone_lengths(sk.bone_lengths * rng.uniform(0.9, 1.2, size=22))
    phase = np.linspace(0, 4 * np.pi, t)
    aa = np.zeros((t, 22, 3))
    aa[:, 1, 0] = 0.5 * np.sin(phase)
    aa[:, 2, 0] = -0.5 * np.sin(phase)
    aa[:, 4, 0] = 0.4 * (1 + np.sin(phase))
    aa[:, 0, 1] = np.linspace(0.3, 1.5, t)  # turning
    q = qnormalize(axis_angle_to_quat(aa))
    root = np.stack([0.02 * np.arange(t), np.full(t, 1.0), 0.03 * np.arange(t)], -1)
    pos, _ = forward_kinematics(q, root, sk.offsets, sk.parents)
    return pos


def test_extract_recover_round_trip_on_synthetic_motion():
    pos = _walk()
    feats, placed = F.extract_features(pos, return_positions=True)
    assert feats.shape == (59, 263) and np.isfinite(feats).all()
    assert np.allclose(bone_lengths_of(placed)[:, 1:], canonical_skeleton().bone_lengths[1:], atol=1e-9)
    assert abs(placed[..., 1].min()) < 1e-12  # floor
    assert np.allclose(placed[0, 0, [0, 2]], 0)  # origin
    rec = F.recover_all_frames(feats)
    assert np.abs(rec - placed).max() < 1e-9


def test_features_are_invariant_to_placement_and_heading():
    pos = _walk(seed=1)
    q = axis_angle_to_quat(np.array([0.0, 2.0, 0.0]))
    moved = np.einsum("ij,tkj->tki", _mat(q), pos) + np.array([3.0, 0.5, -2.0])
    assert np.abs(F.extract_features(moved) - F.extract_features(pos)).max() < 1e-9


def _mat(q):
    from morphostyle.motion.rotations import quat_to_matrix

    return quat_to_matrix(q)


def test_mirror_features_is_an_involution_and_mirrors_positions():
    feats, placed = F.extract_features(_walk(seed=2), return_positions=True)
    mirrored = F.mirror_features(feats)
    assert np.abs(F.mirror_features(mirrored) - feats).max() < 1e-8
    assert np.abs(F.recover_all_frames(mirrored) - mirror_positions(placed)).max() < 1e-9


def test_speed_features_plays_the_same_motion_faster_or_slower():
    feats, placed = F.extract_features(_walk(seed=2), return_positions=True)
    assert np.abs(F.speed_features(feats, 1.0) - feats).max() < 1e-8  # speed 1 is the identity
    for speed in (0.9, 1.1):
        fast = F.speed_features(feats, speed)
        assert abs(len(fast) - len(feats) / speed) <= 2
        # the root covers the same path in 1 / speed of the time: per-frame root velocity x speed
        ratio = np.linalg.norm(fast[:, 1:3].sum(0)) / np.linalg.norm(feats[:, 1:3].sum(0))
        assert abs(ratio - 1.0) < 0.03
        assert abs(np.abs(fast[:, 2]).mean() / np.abs(feats[:, 2]).mean() - speed) < 0.03
        assert np.abs(F.recover_all_frames(fast)[-1] - placed[-1]).max() < 0.1  # it ends where it ended (a frame)
    with pytest.raises(ValueError):
        F.speed_features(feats, 0.0)


def test_foot_contacts_follow_velocity_threshold():
    pos = np.zeros((4, 22, 3))
    pos[:, 7, 0] = [0.0, 0.01, 0.2, 0.21]  # left ankle: slow, fast, slow
    left, right = F.foot_contacts(pos)
    assert left[:, 0].tolist() == [1.0, 0.0, 1.0] and right.all()


def test_mean_std_groups_and_normalisation():
    rng = np.random.default_rng(3)
    feats = [rng.normal(size=(30, 263)) * rng.uniform(0.1, 3, 263), np.ones((5, 263))]
    mean, std = F.compute_mean_std(feats)
    for sl in F.GROUPS.values():
        assert np.allclose(std[sl], std[sl][0])
    x = feats[0].astype(np.float32)
    assert np.allclose(F.denormalize(F.normalize(x, mean, std), mean, std), x, atol=1e-5)
    const_mean, const_std = F.compute_mean_std(np.ones((4, 263)))
    assert (const_std == 1).all()


def test_hml_sample_std_is_group_constant(hml_sample):
    std = np.load(hml_sample / "Std.npy")
    for sl in F.GROUPS.values():
        assert np.allclose(std[sl], std[sl][0])


def test_turning_past_180_degrees_recovers_exactly():
    """HumanML3D's sign error at a heading crossing 180 degrees is fixed (module docstring)."""
    sk = canonical_skeleton()
    t = 80
    aa = np.zeros((t, 22, 3))
    aa[:, 0, 1] = np.linspace(0.0, 2.5 * np.pi, t)  # one and a quarter turns
    q = qnormalize(axis_angle_to_quat(aa))
    root = np.stack([np.zeros(t), np.ones(t), 0.01 * np.arange(t)], -1)
    pos, _ = forward_kinematics(q, root, sk.offsets, sk.parents)
    feats, placed = F.extract_features(pos, return_positions=True)
    assert np.abs(F.recover_all_frames(feats) - placed).max() < 1e-9


def test_blockwise_recovery_equals_whole_recovery():
    feats = F.extract_features(_walk(t=90, seed=4))  # (89, 263)
    whole = F.recover_from_ric(feats)
    state, parts = F.RootState(), []
    for a, b in ((0, 30), (30, 31), (31, 70), (70, 89)):
        pos, state = F.recover_continuing(feats[a:b], state)
        parts.append(pos)
    assert np.abs(np.concatenate(parts) - whole).max() < 1e-9
    assert np.allclose([state.x, state.z], F.recover_all_frames(feats)[-1, 0, [0, 2]])


def _turning(t=80):
    """One and a quarter turns on the spot (the heading crosses 180 degrees: the root yaw's sign fix)."""
    sk = canonical_skeleton()
    aa = np.zeros((t, 22, 3))
    aa[:, 0, 1] = np.linspace(0.0, 2.5 * np.pi, t)
    aa[:, 1, 0] = 0.4 * np.sin(np.linspace(0, 6 * np.pi, t))
    q = qnormalize(axis_angle_to_quat(aa))
    root = np.stack([np.zeros(t), np.ones(t), 0.01 * np.arange(t)], -1)
    return forward_kinematics(q, root, sk.offsets, sk.parents)[0]


@pytest.mark.parametrize("motion", ["walk", "turning"])
@pytest.mark.parametrize("k", [1, 17, 58])
def test_rows_from_first_row_are_the_whole_windows_rows(motion, k):
    """A stream window's rows (``first_row``, bones computed piecewise as a stream does) are exactly the rows
    extraction over the whole window gives: the floor, facing and smoothed heading still come from every frame."""
    pos = _walk(t=60, seed=2) if motion == "walk" else _turning(60)
    whole, placed = F.extract_features(pos, return_positions=True)
    bones = np.concatenate([F.uniform_bones(pos[i : i + 7]) for i in range(0, len(pos), 7)])  # (60, 22, 3)
    assert np.array_equal(bones, F.uniform_bones(pos))
    assert np.array_equal(F.extract_features(pos, first_row=k), whole[k:])
    rows, rows_placed = F.extract_features(pos, first_row=k, bones=bones, return_positions=True)
    assert np.array_equal(rows, whole[k:]) and np.array_equal(rows_placed, placed[k:])
    # the frames before k matter: dropping them changes the rows (floor, facing, heading)
    assert not np.allclose(F.extract_features(pos[k:]), whole[k:], atol=1e-6)


def test_first_row_and_bones_out_of_range_are_errors():
    pos = _walk(t=10)
    for k in (-1, 9):
        with pytest.raises(ValueError, match="first_row"):
            F.extract_features(pos, first_row=k)
    with pytest.raises(ValueError, match="bones"):
        F.extract_features(pos, bones=np.zeros((9, 22, 3)))
    with pytest.raises(ValueError, match="bones"):
        F.extract_features(pos, uniform=False, bones=F.uniform_bones(pos))
