"""BVH -> canonical motion: resampling, up axis, rotations, and the issue's bar on real clips (a
Bandai walk, a CC_Base walk, and a classic CMU 31-joint-rig walk written with our writer)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from morphostyle.errors import ConfigError, DataError
from morphostyle.motion.bvh import BVH, UNITS, parse_bvh, read_bvh, write_bvh
from morphostyle.motion.convert import load_canonical, motion_stats, to_canonical
from morphostyle.motion.kinematics import forward_kinematics, inverse_kinematics
from morphostyle.motion.resample import resample_local as resample
from morphostyle.motion.rotations import qmul, qrot, yaw_quat
from morphostyle.motion.skeleton import Skeleton, canonical_skeleton
from morphostyle.paths import data_root


def _archive(*parts: str) -> Path:
    path = data_root().joinpath(*parts)
    if not path.is_file():
        pytest.skip(f"real motion data not found at {path} (set MORPHOSTYLE_DATA)")
    return path


@pytest.fixture(scope="module")
def bandai_walk() -> str:
    return f"{_archive('bandai-namco', 'dataset-1', 'data.zip')}::data/dataset-1_walk_normal_001.bvh"


@pytest.fixture(scope="module")
def bandai_walk_2() -> str:
    return f"{_archive('bandai-namco', 'dataset-2', 'data.zip')}::data/dataset-2_walk_normal_001.bvh"


def _check_bar(stats: dict[str, float], what: str) -> None:
    assert 1.5 <= stats["standing_height"] <= 2.0, (what, stats)
    assert stats["foot_on_floor"] >= 0.6, (what, stats)
    assert 0.5 <= stats["forward_speed"] <= 2.5, (what, stats)


# ------------------------------------------------------------------------------- resampling

def test_resample_interpolates_rotations_and_translations():
    t, j = 31, 3
    angle = 0.1 * np.arange(t)  # radians per source frame
    rot = np.broadcast_to(yaw_quat(angle)[:, None], (t, j, 4)).copy()
    trans = np.zeros((t, j, 3))
    trans[:, :, 0] = 0.01 * np.arange(t)[:, None]
    r20, t20 = resample(rot, trans, 30.0, 20.0)
    assert r20.shape == (21, j, 4) and t20.shape == (21, j, 3)  # 1 s at 20 fps, both ends kept
    # Output frame m is source frame 1.5 m: interpolated, not a decimated source frame.
    np.testing.assert_allclose(t20[:, 0, 0], 0.015 * np.arange(21), atol=1e-12)
    expected = yaw_quat(0.15 * np.arange(21))
    dots = np.abs((r20[:, 0] * expected).sum(-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    # Upsampling works too, and equal rates pass through.
    r60, _ = resample(rot, trans, 30.0, 60.0)
    assert r60.shape[0] == 61
    same, _ = resample(rot, trans, 20.0, 20.0)
    np.testing.assert_array_equal(same, rot)


# ------------------------------------------------------------------------------ real clips

def test_bandai_walk_meets_the_bar(bandai_walk: str, bandai_walk_2: str):
    for src in (bandai_walk, bandai_walk_2):
        c = load_canonical(src)
        assert c.rig == "bandai" and c.units == "cm" and c.up_axis == "+y" and c.fps == 20.0
        assert c.source_fps == pytest.approx(30.0, rel=1e-4)
        expected_frames = int(np.floor((c.source_frames - 1) / c.source_fps * 20 + 1e-6)) + 1
        assert c.num_frames == expected_frames
        assert c.interpolated == ("spine2",)
        _check_bar(motion_stats(c.positions, c.fps), src)
        _check_bar(motion_stats(c.metric_positions, c.fps), src + " (metric)")
        # Facing +Z at frame 0: the left hip is on +X.
        assert c.positions[0, 1, 0] > c.positions[0, 2, 0]
        assert abs(c.positions[0, 0, 0]) < 1e-9 and abs(c.positions[0, 0, 2]) < 1e-9
        assert abs(c.positions[..., 1].min()) < 1e-9


def test_cc_base_walk_converts_at_its_own_60_fps():
    src = f"{_archive('cmu-iclone', 'bvh.zip')}::002/002_01.bvh"
    c = load_canonical(src)
    assert c.rig == "cc_base" and c.units == "cm" and c.source_fps == pytest.approx(60.0, rel=1e-4)
    _check_bar(motion_stats(c.positions, c.fps), src)
    _check_bar(motion_stats(c.metric_positions, c.fps), src + " (metric)")
    # Overriding the source rate rescales time: read as 120 fps the clip lasts half as long
    # and the same walk is twice as fast (too fast for a walk: the CSV's 120 is not the files').
    fast = load_canonical(src, source_fps=120.0)
    assert fast.num_frames == int(np.floor((c.source_frames - 1) / 120 * 20 + 1e-6)) + 1
    ratio = motion_stats(fast.positions, 20)["forward_speed"] / motion_stats(c.positions, 20)["forward_speed"]
    assert ratio == pytest.approx(2.0, rel=0.05)


# Classic CMU MotionBuilder rig (cgspeed's conversion of subject 01): name, parent, offset in
# CMU ASF units (1/0.45 inch).
CMU_RIG = [
    ("Hips", -1, (0, 0, 0)),
    ("LHipJoint", 0, (0, 0, 0)),
    ("LeftUpLeg", 1, (1.36306, -1.79463, 0.83929)),
    ("LeftLeg", 2, (2.44811, -6.72613, 0)),
    ("LeftFoot", 3, (2.5622, -7.03959, 0)),
    ("LeftToeBase", 4, (0.15764, -0.43311, 2.32255)),
    ("RHipJoint", 0, (0, 0, 0)),
    ("RightUpLeg", 6, (-1.30552, -1.79463, 0.83929)),
    ("RightLeg", 7, (-2.54253, -6.98555, 0)),
    ("RightFoot", 8, (-2.56826, -7.05623, 0)),
    ("RightToeBase", 9, (-0.16473, -0.45259, 2.36315)),
    ("LowerBack", 0, (0, 0, 0)),
    ("Spine", 11, (0.02827, 2.03559, -0.19338)),
    ("Spine1", 12, (0.05672, 2.04885, -0.04275)),
    ("Neck", 13, (0, 0, 0)),
    ("Neck1", 14, (-0.05417, 1.74624, 0.17202)),
    ("Head", 15, (0.10407, 1.76136, -0.12397)),
    ("LeftShoulder", 13, (0, 0, 0)),
    ("LeftArm", 17, (3.36241, 1.20089, -0.31121)),
    ("LeftForeArm", 18, (4.983, 0, 0)),
    ("LeftHand", 19, (3.48356, 0, 0)),
    ("LeftFingerBase", 20, (0, 0, 0)),
    ("LeftHandIndex1", 21, (0.71526, 0, 0)),
    ("LThumb", 20, (0, 0, 0)),
    ("RightShoulder", 13, (0, 0, 0)),
    ("RightArm", 24, (-3.1366, 1.37405, -0.40465)),
    ("RightForeArm", 25, (-5.2419, 0, 0)),
    ("RightHand", 26, (-3.44417, 0, 0)),
    ("RightFingerBase", 27, (0, 0, 0)),
    ("RightHandIndex1", 28, (-0.62253, 0, 0)),
    ("RThumb", 27, (0, 0, 0)),
]
# Where each CMU joint is taken from on the Bandai rig ("+" = 4 cm on along the hand).
FROM_BANDAI = {
    "Hips": "Hips", "LHipJoint": "Hips", "LeftUpLeg": "UpperLeg_L", "LeftLeg": "LowerLeg_L", "LeftFoot": "Foot_L",
    "LeftToeBase": "Toes_L", "RHipJoint": "Hips", "RightUpLeg": "UpperLeg_R", "RightLeg": "LowerLeg_R",
    "RightFoot": "Foot_R", "RightToeBase": "Toes_R", "LowerBack": "Hips", "Spine": "Spine", "Spine1": "Chest",
    "Neck": "Chest", "Neck1": "Neck", "Head": "Head", "LeftShoulder": "Chest", "LeftArm": "UpperArm_L",
    "LeftForeArm": "LowerArm_L", "LeftHand": "Hand_L", "LeftFingerBase": "Hand_L", "LeftHandIndex1": "+L",
    "LThumb": "Hand_L", "RightShoulder": "Chest", "RightArm": "UpperArm_R", "RightForeArm": "LowerArm_R",
    "RightHand": "Hand_R", "RightFingerBase": "Hand_R", "RightHandIndex1": "+R", "RThumb": "Hand_R",
}


def _write_cmu_walk(bandai_src: str, path: Path) -> Path:
    """Put a real Bandai walk onto the classic CMU 31-joint hierarchy (IK on the CMU rest
    skeleton, our writer, CMU's Z Y X channel order and ASF units)."""
    b = read_bvh(bandai_src)
    glob, _ = b.global_positions()  # (T, 22, 3) metres
    targets = []
    for name, _, _ in CMU_RIG:
        src = FROM_BANDAI[name]
        if src.startswith("+"):
            hand, fore = glob[:, b.index(f"Hand_{src[1]}")], glob[:, b.index(f"LowerArm_{src[1]}")]
            d = hand - fore
            targets.append(hand + 0.04 * d / np.linalg.norm(d, axis=-1, keepdims=True))
        else:
            targets.append(glob[:, b.index(src)])
    targets = np.stack(targets, axis=1)  # (T, 31, 3)
    sk = Skeleton(tuple(n for n, _, _ in CMU_RIG), tuple(p for _, p, _ in CMU_RIG),
                  np.array([o for _, _, o in CMU_RIG]) * UNITS["cmu"])
    rot = inverse_kinematics(targets, sk)
    out = BVH.from_skeleton(sk, rot, targets[:, 0], fps=b.fps, order="ZYX")
    return write_bvh(path, out, units="cmu")


def test_classic_cmu_rig_walk_meets_the_bar(tmp_path: Path, bandai_walk_2: str):
    path = _write_cmu_walk(bandai_walk_2, tmp_path / "cmu_walk.bvh")
    text = path.read_text()
    assert text.startswith("HIERARCHY\nROOT Hips\n")
    assert "CHANNELS 3 Zrotation Yrotation Xrotation" in text and text.count("\tJOINT ") == 30
    c = load_canonical(path)
    assert c.rig == "cmu" and c.units == "cmu"
    assert set(c.interpolated) == {"spine2"}
    stats = motion_stats(c.positions, c.fps)
    metric = motion_stats(c.metric_positions, c.fps)
    _check_bar(stats, "cmu")
    _check_bar(metric, "cmu (metric)")
    assert np.isfinite(c.positions).all()
    # The same walk straight from the Bandai file: once both rigs are on the canonical skeleton
    # the leg poses (root-relative) agree closely, since the bone directions are the same motion's.
    # (The root trajectories differ by the ratio of the two rigs' leg lengths, as uniform_skeleton
    # scales the root by it while the CMU file carries the Bandai hips' path.)
    ref = load_canonical(bandai_walk_2)
    assert ref.num_frames == c.num_frames
    legs = [1, 2, 4, 5, 7, 8]
    rel = c.positions[:, legs] - c.positions[:, :1]
    rel_ref = ref.positions[:, legs] - ref.positions[:, :1]
    err = np.linalg.norm(rel - rel_ref, axis=-1)
    assert np.median(err) < 0.03, np.median(err)


# ------------------------------------------------------------------------- options and errors

def test_z_up_file_is_turned_upright(bandai_walk: str):
    b = read_bvh(bandai_walk)
    q = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])  # +90 about X: +Y becomes +Z
    zup = BVH(**{**b.__dict__})
    zup.rotations = b.rotations.copy()
    zup.translations = b.translations.copy()
    zup.rotations[:, 0] = qmul(np.broadcast_to(q, b.rotations[:, 0].shape), b.rotations[:, 0])
    zup.translations[:, 0] = qrot(np.broadcast_to(q, b.rotations[:, 0].shape), b.translations[:, 0])
    ref = to_canonical(b)
    auto = to_canonical(zup)
    assert auto.up_axis == "+z"
    np.testing.assert_allclose(auto.positions, ref.positions, atol=1e-6)
    forced = to_canonical(zup, up_axis="z")
    np.testing.assert_allclose(forced.positions, ref.positions, atol=1e-6)
    wrong = to_canonical(zup, up_axis="y")
    assert np.abs(wrong.positions - ref.positions).max() > 0.1
    with pytest.raises(ConfigError, match="up_axis"):
        to_canonical(zup, up_axis="w")


def test_rotations_on_the_canonical_skeleton(bandai_walk: str):
    c = load_canonical(bandai_walk, rotations=True)
    assert c.rotations.shape == (c.num_frames, 22, 4)
    np.testing.assert_allclose(np.linalg.norm(c.rotations, axis=-1), 1.0, atol=1e-9)
    sk = canonical_skeleton()
    np.testing.assert_allclose(c.rest.bone_lengths, sk.bone_lengths, atol=1e-12)
    # On the branch-fitted rest, FK of the rotations reproduces every joint of the clip.
    pos, _ = forward_kinematics(c.rotations, c.positions[:, 0], c.rest.offsets, c.rest.parents)
    np.testing.assert_allclose(pos, c.positions, atol=1e-6)
    # Against the axis-aligned canonical rest the arms could not be matched (why the fit exists).
    plain, _ = forward_kinematics(c.rotations, c.positions[:, 0], sk.offsets, sk.parents)
    assert np.abs(plain - c.positions).max() > 0.05


def test_user_rig_map_file(tmp_path: Path, bandai_walk: str):
    lines = ["[joints]"]
    rig = {"pelvis": "Hips", "left_hip": "UpperLeg_L", "right_hip": "UpperLeg_R", "left_knee": "LowerLeg_L",
           "right_knee": "LowerLeg_R", "left_ankle": "Foot_L", "right_ankle": "Foot_R", "left_foot": "Toes_L",
           "right_foot": "Toes_R", "neck": "Neck", "head": "Head", "left_collar": "Shoulder_L",
           "right_collar": "Shoulder_R", "left_shoulder": "UpperArm_L", "right_shoulder": "UpperArm_R",
           "left_elbow": "LowerArm_L", "right_elbow": "LowerArm_R", "left_wrist": "Hand_L", "right_wrist": "Hand_R"}
    lines += [f'{k} = "{v}"' for k, v in rig.items()]
    (tmp_path / "mine.toml").write_text("\n".join(lines) + "\n")
    c = load_canonical(bandai_walk, rig=tmp_path / "mine.toml")
    assert c.rig == "mine" and set(c.interpolated) == {"spine1", "spine2", "spine3"}
    _check_bar(motion_stats(c.positions, c.fps), "user map")


TWO_FRAMES = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.04
0 0 0 0 0 0 0 0 0
"""


def test_conversion_errors():
    b = parse_bvh(TWO_FRAMES, "tiny.bvh")
    with pytest.raises(ConfigError, match="no built-in rig map fits"):
        to_canonical(b)
    with pytest.raises(ConfigError, match="does not cover"):
        to_canonical(b, rig={"joints": {"pelvis": "Hips", "spine1": "Spine"}})
    with pytest.raises(ConfigError, match="fps"):
        to_canonical(b, fps=0.0)
    rig = {"joints": {n: "Hips" for n in ("pelvis", "head", "left_foot", "right_foot", "left_wrist", "right_wrist")}}
    with pytest.raises(DataError, match="tiny.bvh: 1 frame"):
        to_canonical(b, rig=rig)
