"""The anatomical T-pose rest and the joint name sets: FK unchanged on real and generated motion,
arms along +-X and neck up in the written BVH, bone lengths kept, BVH round trips in every name set,
and a Mixamo-named file read back by the mixamo rig map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tests_helpers import synthetic_walk

from morphostyle.errors import ConfigError
from morphostyle.motion.bvh import BVH, format_bvh, motion_bvh, read_bvh, write_motion_bvh
from morphostyle.motion.convert import load_canonical
from morphostyle.motion.kinematics import fit_branch_rest, forward_kinematics, inverse_kinematics
from morphostyle.motion.names import NAME_SETS, joint_names, name_map
from morphostyle.motion.rest_pose import (
    rerest_rotations,
    rerest_skeleton,
    to_tpose,
    tpose_corrections,
    with_rest,
)
from morphostyle.motion.rotations import axis_angle_to_quat, qidentity, qmul, qrot
from morphostyle.motion.skeleton import JOINT_NAMES, Skeleton, canonical_skeleton
from morphostyle.paths import data_root

LEFT_ARM = ("left_shoulder", "left_elbow", "left_wrist")  # bones ending there: clavicle, upper arm, forearm
RIGHT_ARM = ("right_shoulder", "right_elbow", "right_wrist")


def _archive(*parts: str) -> Path:
    path = data_root().joinpath(*parts)
    if not path.is_file():
        pytest.skip(f"real motion data not found at {path} (set MORPHOSTYLE_DATA)")
    return path


@pytest.fixture(scope="module")
def real_clips():
    """(name, rest skeleton, rotations (T, 22, 4), positions (T, 22, 3)) for two real clips."""
    srcs = [
        f"{_archive('bandai-namco', 'dataset-1', 'data.zip')}::data/dataset-1_walk_normal_001.bvh",
        f"{_archive('cmu-iclone', 'bvh.zip')}::002/002_01.bvh",
    ]
    out = []
    for src in srcs:
        c = load_canonical(src, rotations=True)
        out.append((src, c.rest, c.rotations, c.positions))
    return out


def _generated(seed: int = 0, frames: int = 40) -> tuple[Skeleton, np.ndarray, np.ndarray]:
    """Random bone lengths, rest directions tilted off the axes, random rotations and root path."""
    rng = np.random.default_rng(seed)
    sk = canonical_skeleton()
    sk = sk.with_bone_lengths(sk.bone_lengths * rng.uniform(0.7, 1.4, size=22))
    tilt = axis_angle_to_quat(rng.normal(scale=0.25, size=(22, 3)))  # (22, 4)
    off = qrot(tilt, sk.offsets)
    sk = Skeleton(sk.names, sk.parents, off)
    rot = axis_angle_to_quat(rng.normal(scale=0.8, size=(frames, 22, 3)))  # (T, 22, 4)
    root = rng.normal(size=(frames, 3))  # (T, 3)
    return sk, rot, root


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _check_tpose_offsets(offsets: dict[str, np.ndarray], names: dict[str, str]) -> None:
    """Rest directions of the bones ending at each joint (``names``: smpl -> file name)."""
    for j in LEFT_ARM:
        assert _angle_deg(offsets[names[j]], np.array([1.0, 0, 0])) < 10.0, j
    for j in RIGHT_ARM:
        assert _angle_deg(offsets[names[j]], np.array([-1.0, 0, 0])) < 10.0, j
    for j in ("spine1", "spine2", "spine3", "neck", "head"):
        assert _angle_deg(offsets[names[j]], np.array([0, 1.0, 0])) < 10.0, j
    for j in ("left_knee", "right_knee", "left_ankle", "right_ankle"):
        assert _angle_deg(offsets[names[j]], np.array([0, -1.0, 0])) < 10.0, j
    for j in ("left_foot", "right_foot"):
        assert _angle_deg(offsets[names[j]], np.array([0, 0, 1.0])) < 10.0, j
    # The collars (spine3 -> clavicle) sit on their side, above or level with spine3.
    assert offsets[names["left_collar"]][0] > 0 and offsets[names["right_collar"]][0] < 0
    assert offsets[names["left_hip"]][0] > 0 and offsets[names["right_hip"]][0] < 0


# ------------------------------------------------------------------------------- exactness

def test_fk_unchanged_on_real_clips(real_clips):
    for src, rest, rot, pos in real_clips:
        new_sk, new_rot = to_tpose(rest, rot)
        old, _ = forward_kinematics(rot, pos[:, 0], rest.offsets, rest.parents)
        new, _ = forward_kinematics(new_rot, pos[:, 0], new_sk.offsets, new_sk.parents)
        np.testing.assert_allclose(new, old, atol=1e-5, err_msg=src)
        np.testing.assert_allclose(new, pos, atol=1e-5, err_msg=src)
        np.testing.assert_allclose(new_sk.bone_lengths, rest.bone_lengths, atol=1e-12, err_msg=src)
        _check_tpose_offsets(dict(zip(JOINT_NAMES, new_sk.offsets, strict=True)), name_map("smpl"))


def test_fk_unchanged_on_generated_motion():
    for seed in range(3):
        sk, rot, root = _generated(seed)
        new_sk, new_rot = to_tpose(sk, rot)
        old, old_g = forward_kinematics(rot, root, sk.offsets, sk.parents)
        new, new_g = forward_kinematics(new_rot, root, new_sk.offsets, new_sk.parents)
        np.testing.assert_allclose(new, old, atol=1e-9)
        np.testing.assert_allclose(new_sk.bone_lengths, sk.bone_lengths, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(new_rot, axis=-1), 1.0, atol=1e-12)
        # Global rotations differ by the per-joint correction only: G' = G C.
        corr = tpose_corrections(sk)
        dots = np.abs((qmul(old_g, corr) * new_g).sum(-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-9)
        # The inverse brings the original rotations back (up to sign).
        back = rerest_rotations(new_rot, corr, sk.parents, inverse=True)
        np.testing.assert_allclose(np.abs((back * rot).sum(-1)), 1.0, atol=1e-9)
        _check_tpose_offsets(dict(zip(JOINT_NAMES, new_sk.offsets, strict=True)), name_map("smpl"))


def test_generated_walk_through_branch_fitted_ik():
    pos = synthetic_walk(60)  # (T, 22, 3)
    rest = fit_branch_rest(pos, canonical_skeleton())
    rot = inverse_kinematics(pos, rest)
    new_sk, new_rot = to_tpose(rest, rot)
    new, _ = forward_kinematics(new_rot, pos[:, 0], new_sk.offsets, new_sk.parents)
    old, _ = forward_kinematics(rot, pos[:, 0], rest.offsets, rest.parents)
    np.testing.assert_allclose(new, old, atol=1e-9)


def test_corrections_on_the_canonical_skeleton():
    sk = canonical_skeleton()
    corr = tpose_corrections(sk)
    ident = qidentity()
    # Already anatomical: pelvis, legs, spine, spine3 -> no correction.
    for name in ("pelvis", "left_hip", "right_knee", "left_ankle", "spine1", "spine2", "spine3"):
        assert abs(abs(corr[JOINT_NAMES.index(name)] @ ident) - 1.0) < 1e-12, name
    new = rerest_skeleton(sk, corr)
    # The arms turn from hanging down to sideways; the head bone from forward to up.
    np.testing.assert_allclose(new.offsets[JOINT_NAMES.index("left_elbow")], [sk.bone_lengths[18], 0, 0], atol=1e-12)
    np.testing.assert_allclose(new.offsets[JOINT_NAMES.index("right_shoulder")], [-sk.bone_lengths[17], 0, 0],
                               atol=1e-12)
    np.testing.assert_allclose(new.offsets[JOINT_NAMES.index("head")], [0, sk.bone_lengths[15], 0], atol=1e-12)
    # Identity motion on the old rest is the old (arms-down) pose, so on the new rest the arms rotate down.
    rot = qidentity((1, 22))
    _, new_rot = to_tpose(sk, rot)
    old, _ = forward_kinematics(rot, np.zeros((1, 3)), sk.offsets, sk.parents)
    pos, _ = forward_kinematics(new_rot, np.zeros((1, 3)), new.offsets, new.parents)
    np.testing.assert_allclose(pos, old, atol=1e-12)


def test_with_rest_and_errors():
    sk, rot, _ = _generated()
    same_sk, same_rot = with_rest(sk, rot, "canonical")
    assert same_sk is sk and np.array_equal(same_rot, rot)
    with pytest.raises(ConfigError, match="rest pose"):
        with_rest(sk, rot, "apose")
    other = Skeleton(("a", "b"), (-1, 0), np.array([[0, 0, 0], [0, 1.0, 0]]))
    with pytest.raises(ValueError, match="canonical 22-joint"):
        tpose_corrections(other)


# -------------------------------------------------------------------------------- name sets

def test_name_sets():
    assert set(NAME_SETS) == {"smpl", "mixamo", "unity"}
    for key, names in NAME_SETS.items():
        assert len(names) == 22 and len(set(names)) == 22, key
        assert all(" " not in n for n in names), key
    assert joint_names("smpl") == JOINT_NAMES
    mix, uni = name_map("mixamo"), name_map("unity")
    # The semantic shift: SMPL names a joint by where its bone starts one bone earlier on arms and feet.
    assert mix["pelvis"] == "mixamorig:Hips" and uni["pelvis"] == "Hips"
    assert mix["left_collar"] == "mixamorig:LeftShoulder" and uni["left_collar"] == "LeftShoulder"
    assert mix["left_shoulder"] == "mixamorig:LeftArm" and uni["left_shoulder"] == "LeftUpperArm"
    assert mix["left_elbow"] == "mixamorig:LeftForeArm" and uni["left_elbow"] == "LeftLowerArm"
    assert mix["left_ankle"] == "mixamorig:LeftFoot" and uni["left_ankle"] == "LeftFoot"
    assert mix["left_foot"] == "mixamorig:LeftToeBase" and uni["left_foot"] == "LeftToes"
    assert (mix["spine1"], mix["spine2"], mix["spine3"]) == tuple(f"mixamorig:Spine{s}" for s in ("", "1", "2"))
    assert (uni["spine1"], uni["spine2"], uni["spine3"]) == ("Spine", "Chest", "UpperChest")
    assert joint_names("MIXAMO") == NAME_SETS["mixamo"]
    with pytest.raises(ConfigError, match="name set"):
        joint_names("bip01")


# ---------------------------------------------------------------------------- written BVH

@pytest.mark.parametrize("names", ["smpl", "mixamo", "unity"])
def test_tpose_bvh_round_trip(tmp_path: Path, real_clips, names: str):
    _, rest, rot, pos = real_clips[0]
    path = write_motion_bvh(tmp_path / f"{names}.bvh", rest, rot, pos[:, 0], fps=20.0, rest="tpose", names=names)
    back = read_bvh(path, units="m")
    assert set(back.names) == set(joint_names(names)) and back.fps == pytest.approx(20.0)
    back = back.reordered(joint_names(names))
    # Rest offsets as written: T-pose directions, bone lengths unchanged (6 decimals in metres).
    _check_tpose_offsets(dict(zip(back.names, back.offsets, strict=True)), name_map(names))
    np.testing.assert_allclose(np.linalg.norm(back.offsets[1:], axis=-1), rest.bone_lengths[1:], atol=2e-6)
    # End Sites continue the leaves' bones: the head's points up, the hands' out, the toes' forward.
    ends = {back.names[j]: off for j, off in back.end_sites}
    nm = name_map(names)
    assert _angle_deg(ends[nm["head"]], np.array([0, 1.0, 0])) < 1.0
    assert _angle_deg(ends[nm["left_wrist"]], np.array([1.0, 0, 0])) < 1.0
    assert _angle_deg(ends[nm["right_foot"]], np.array([0, 0, 1.0])) < 1.0
    got, _ = back.global_positions()
    np.testing.assert_allclose(got, pos, atol=1e-4)


def test_generated_tpose_bvh_round_trip(tmp_path: Path):
    sk, rot, root = _generated(seed=5)
    old, _ = forward_kinematics(rot, root, sk.offsets, sk.parents)
    path = write_motion_bvh(tmp_path / "gen.bvh", sk, rot, root, rest="tpose", names="mixamo", units="cm")
    back = read_bvh(path).reordered(joint_names("mixamo"))
    assert back.units == "cm"
    got, _ = back.global_positions()
    np.testing.assert_allclose(got, old, atol=1e-4)


def test_default_is_todays_writer(real_clips):
    _, rest, rot, pos = real_clips[0]
    today = format_bvh(BVH.from_skeleton(rest, rot, pos[:, 0], fps=20.0))
    assert format_bvh(motion_bvh(rest, rot, pos[:, 0], fps=20.0)) == today


def test_mixamo_named_tpose_reads_back_with_the_mixamo_map(tmp_path: Path, real_clips):
    _, rest, rot, pos = real_clips[0]
    canon = write_motion_bvh(tmp_path / "canon.bvh", rest, rot, pos[:, 0])
    mixamo = write_motion_bvh(tmp_path / "mixamo.bvh", rest, rot, pos[:, 0], rest="tpose", names="mixamo")
    ref = load_canonical(canon)
    got = load_canonical(mixamo)
    assert ref.rig == "canonical" and got.rig == "mixamo" and not got.interpolated
    np.testing.assert_allclose(got.positions, ref.positions, atol=1e-4)
    # Unity names have no built-in map; a map from the name table reads them.
    unity = write_motion_bvh(tmp_path / "unity.bvh", rest, rot, pos[:, 0], rest="tpose", names="unity")
    got_u = load_canonical(unity, rig={"name": "unity", "joints": name_map("unity")})
    np.testing.assert_allclose(got_u.positions, ref.positions, atol=1e-4)
