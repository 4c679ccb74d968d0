"""Rig maps: built-in maps, detection, user TOML/JSON maps, interpolation along the chain,
zero-length bones, and ConfigErrors for maps that do not fit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from morphostyle.errors import ConfigError
from morphostyle.motion.bvh import read_bvh
from morphostyle.motion.rigs import (
    BUILTIN_RIGS,
    builtin_rig,
    detect_rig,
    load_rig,
    load_rig_file,
    repair_zero_bones,
    rig_from_dict,
)
from morphostyle.motion.skeleton import BONE_LENGTHS, JOINT_NAMES, PARENTS
from morphostyle.paths import data_root

BANDAI = ("joint_Root Hips Spine Chest Neck Head Shoulder_L UpperArm_L LowerArm_L Hand_L Shoulder_R UpperArm_R "
          "LowerArm_R Hand_R UpperLeg_L LowerLeg_L Foot_L Toes_L UpperLeg_R LowerLeg_R Foot_R Toes_R").split()
CMU31 = ("Hips LHipJoint LeftUpLeg LeftLeg LeftFoot LeftToeBase RHipJoint RightUpLeg RightLeg RightFoot RightToeBase "
         "LowerBack Spine Spine1 Neck Neck1 Head LeftShoulder LeftArm LeftForeArm LeftHand LeftFingerBase "
         "LeftHandIndex1 LThumb RightShoulder RightArm RightForeArm RightHand RightFingerBase RightHandIndex1 "
         "RThumb").split()
MIXAMO = ["mixamorig:" + n for n in (
    "Hips Spine Spine1 Spine2 Neck Head HeadTop_End LeftShoulder LeftArm LeftForeArm LeftHand RightShoulder "
    "RightArm RightForeArm RightHand LeftUpLeg LeftLeg LeftFoot LeftToeBase RightUpLeg RightLeg RightFoot "
    "RightToeBase").split()]


def _fake_parents(names: list[str]) -> tuple[int, ...]:
    return tuple([-1] + [0] * (len(names) - 1))


@pytest.mark.parametrize("name", BUILTIN_RIGS)
def test_builtin_rigs_load_and_name_only_canonical_joints(name: str):
    rig = builtin_rig(name)
    assert rig.name == name and set(rig.joints) <= set(JOINT_NAMES)
    assert len(rig.joints) >= 19  # at most a few interpolated joints


@pytest.mark.parametrize(("names", "expected"), [(BANDAI, "bandai"), (CMU31, "cmu"), (MIXAMO, "mixamo")])
def test_detect_rig_from_joint_names(names: list[str], expected: str):
    assert detect_rig(names).name == expected
    rig = builtin_rig(expected)
    resolved = rig.resolve(names, _fake_parents(names))
    assert len(resolved.rules) == 22


def test_detect_cc_base_on_the_real_header():
    archive = data_root() / "cmu-iclone" / "bvh.zip"
    if not archive.is_file():
        pytest.skip(f"CMU iClone data not found at {archive} (set MORPHOSTYLE_DATA)")
    b = read_bvh(f"{archive}::002/002_01.bvh")
    assert len(b.names) > 90 and detect_rig(b.names).name == "cc_base"


def test_no_rig_fits_gives_a_config_error():
    with pytest.raises(ConfigError, match="no built-in rig map fits") as info:
        detect_rig(["root", "a", "b"], "x.bvh")
    assert "x.bvh" in str(info.value) and info.value.hint


def _chain_skeleton() -> tuple[list[str], tuple[int, ...], np.ndarray]:
    """A toy rig with a two-joint spine: Hips -> Spine -> Chest -> Neck -> Head, bent at Spine."""
    names = ["Hips", "Spine", "Chest", "Neck", "Head", "LUp", "LLo", "LAnk", "LToe", "RUp", "RLo", "RAnk", "RToe",
             "LCol", "LSh", "LEl", "LWr", "RCol", "RSh", "REl", "RWr"]
    parents = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 2, 13, 14, 15, 2, 17, 18, 19)
    pos = np.array([
        [0, 1, 0], [0, 1.2, 0], [0, 1.2, 0.3], [0, 1.5, 0.3], [0, 1.6, 0.3],
        [0.1, 1, 0], [0.1, 0.5, 0], [0.1, 0.1, 0], [0.1, 0, 0.1],
        [-0.1, 1, 0], [-0.1, 0.5, 0], [-0.1, 0.1, 0], [-0.1, 0, 0.1],
        [0.1, 1.45, 0.3], [0.2, 1.45, 0.3], [0.45, 1.45, 0.3], [0.7, 1.45, 0.3],
        [-0.1, 1.45, 0.3], [-0.2, 1.45, 0.3], [-0.45, 1.45, 0.3], [-0.7, 1.45, 0.3],
    ], dtype=float)
    return names, parents, pos


def _toy_map(**overrides) -> dict:
    joints = {
        "pelvis": "Hips", "neck": "Neck", "head": "Head",
        "left_hip": "LUp", "left_knee": "LLo", "left_ankle": "LAnk", "left_foot": "LToe",
        "right_hip": "RUp", "right_knee": "RLo", "right_ankle": "RAnk", "right_foot": "RToe",
        "left_collar": "LCol", "left_shoulder": "LSh", "left_elbow": "LEl", "left_wrist": "LWr",
        "right_collar": "RCol", "right_shoulder": "RSh", "right_elbow": "REl", "right_wrist": "RWr",
    }
    joints.update(overrides)
    return {"name": "toy", "joints": {k: v for k, v in joints.items() if v is not None}}


def test_three_spine_joints_interpolated_along_a_two_joint_spine():
    names, parents, pos = _chain_skeleton()
    resolved = rig_from_dict(_toy_map()).resolve(names, parents)
    assert set(resolved.interpolated) == {"spine1", "spine2", "spine3"}
    out = resolved.apply(pos[None])[0]  # (22, 3)
    # The source chain Hips -> Spine -> Chest -> Neck has arc length 0.2 + 0.3 + 0.3 = 0.8; the
    # canonical joints sit at the canonical length fractions of it.
    lengths = BONE_LENGTHS[[3, 6, 9, 12]]
    arcs = np.cumsum(lengths)[:3] / lengths.sum() * 0.8
    poly = pos[[0, 1, 2, 3]]
    for j, s in zip((3, 6, 9), arcs, strict=True):
        seg = 0 if s <= 0.2 else (1 if s <= 0.5 else 2)
        start = (0.0, 0.2, 0.5)[seg]
        seg_len = (0.2, 0.3, 0.3)[seg]
        expected = poly[seg] + (s - start) / seg_len * (poly[seg + 1] - poly[seg])
        np.testing.assert_allclose(out[j], expected, atol=1e-12)
    # The points follow the bent source chain, not the straight Hips -> Neck line.
    straight = pos[0] + arcs[1] / 0.8 * (pos[3] - pos[0])
    assert np.linalg.norm(out[6] - straight) > 0.05


def test_explicit_between_and_alternatives():
    names, parents, pos = _chain_skeleton()
    rig = rig_from_dict(_toy_map(spine1={"between": ["Hips", "Spine"], "t": 0.25}, spine3=["Missing", "Chest"]))
    resolved = rig.resolve(names, parents)
    out = resolved.apply(pos[None])[0]
    np.testing.assert_allclose(out[3], [0, 1.05, 0])
    np.testing.assert_allclose(out[9], pos[2])
    assert resolved.interpolated == ("spine2",)


def test_zero_length_bones_are_repaired_without_nan():
    names, parents, pos = _chain_skeleton()
    pos = pos.copy()
    pos[13] = pos[2]  # left collar on the chest (CMU's LeftShoulder sits on Spine1)
    pos[4] = pos[3]  # head on the neck: a leaf with a zero-length bone
    out = rig_from_dict(_toy_map(spine3="Chest")).resolve(names, parents).apply(pos[None])[0]
    assert np.isfinite(out).all()
    bones = np.linalg.norm(out[1:] - out[list(PARENTS[1:])], axis=-1)
    assert bones.min() > 1e-3
    # The collar moved between spine3 and the shoulder; the head on along the neck bone.
    w = BONE_LENGTHS[13] / (BONE_LENGTHS[13] + BONE_LENGTHS[16])
    np.testing.assert_allclose(out[13], pos[2] + w * (pos[14] - pos[2]))
    assert out[15][1] > out[12][1]
    # Everything on one point (a degenerate frame) still gives finite numbers.
    assert np.isfinite(repair_zero_bones(np.zeros((2, 22, 3)))).all()


def test_map_that_cannot_cover_the_skeleton_lists_missing_joints():
    names, parents, _ = _chain_skeleton()
    rig = rig_from_dict(_toy_map(head=None, left_wrist=None))
    with pytest.raises(ConfigError) as info:
        rig.resolve(names, parents, "toy.bvh")
    msg = info.value.args[0]
    assert msg.startswith("toy.bvh") and "joint(s) head, left_wrist (" in msg
    assert info.value.hint


def test_map_naming_absent_joints_lists_them():
    names, parents, _ = _chain_skeleton()
    with pytest.raises(ConfigError, match="'LeftFoot'") as info:
        rig_from_dict(_toy_map(left_ankle="LeftFoot")).resolve(names, parents, "toy.bvh")
    assert "left_ankle" in str(info.value)


def test_user_toml_and_json_maps(tmp_path: Path):
    names, parents, pos = _chain_skeleton()
    data = _toy_map()
    lines = ['name = "toy"', "[joints]"] + [f'{k} = "{v}"' for k, v in data["joints"].items()]
    (tmp_path / "toy.toml").write_text("\n".join(lines) + "\n")
    (tmp_path / "toy.json").write_text(json.dumps(data))
    a = load_rig(tmp_path / "toy.toml").resolve(names, parents).apply(pos[None])
    b = load_rig(str(tmp_path / "toy.json")).resolve(names, parents).apply(pos[None])
    np.testing.assert_array_equal(a, b)


def test_bad_user_maps_give_config_errors(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[joints]\npelvis = "Hips"\nleft_hip = \n')
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML.*line 3"):
        load_rig_file(bad)
    with pytest.raises(ConfigError, match="unknown canonical joint.*'hips'"):
        rig_from_dict({"joints": {"hips": "Hips"}}, "m.toml")
    with pytest.raises(ConfigError, match="'between' needs"):
        rig_from_dict({"joints": {"spine1": {"between": ["A"], "t": 0.5}}}, "m.toml")
    with pytest.raises(ConfigError, match="not a joint name"):
        rig_from_dict({"joints": {"spine1": 3}}, "m.toml")
    with pytest.raises(ConfigError, match="unknown rig 'nope'"):
        load_rig("nope")
    with pytest.raises(ConfigError, match="cannot read rig map"):
        load_rig(tmp_path / "missing.toml")
