"""BVH reader and writer: hierarchy parsing, channel orders, units, zip members, round trips and
every malformed-input error (DataError naming the file and line)."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from morphostyle.errors import DataError
from morphostyle.motion.bvh import (
    BVH,
    UNITS,
    detect_units,
    format_bvh,
    list_bvh_members,
    motion_bvh,
    parse_bvh,
    read_bvh,
    write_bvh,
)
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.rotations import axis_angle_to_quat, qnormalize
from morphostyle.motion.skeleton import Skeleton, canonical_skeleton
from morphostyle.paths import data_root

TINY = """HIERARCHY
ROOT Root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT A
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT B
    {
      OFFSET 0 10 0
      CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
      End Site
      {
        OFFSET 0 5 0
      }
    }
  }
  JOINT C
  {
    OFFSET 10 0 0
    JOINT D
    {
      OFFSET 0 0 7
      CHANNELS 3 Xrotation Yrotation Zrotation
      End Site
      {
        OFFSET 0 0 2
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 0 0 0 90 0 0 0 10 0 0 0 0 0 0 0
0 0 0 0 0 0 0 90 0 0 12 0 0 0 0 0 0 0
"""
# Channel count: root 6 + A 3 + B 6 + C 0 + D 3 = 18.


def test_parse_hierarchy_channels_and_end_sites():
    b = parse_bvh(TINY, "tiny.bvh", units="m")
    assert b.names == ("Root", "A", "B", "C", "D")
    assert b.parents == (-1, 0, 1, 0, 3)
    assert b.channels[2] == ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
    assert b.channels[3] == ()
    assert b.num_frames == 2 and b.fps == pytest.approx(25.0)
    assert [j for j, _ in b.end_sites] == [2, 4]
    np.testing.assert_allclose(b.end_sites[0][1], [0, 5, 0])
    np.testing.assert_allclose(b.translations[:, 0], [[1, 2, 3], [0, 0, 0]])
    # B has position channels: they replace its offset (frame 1 moves it to 12 up).
    np.testing.assert_allclose(b.translations[:, 2], [[0, 10, 0], [0, 12, 0]])
    # C has no channels: identity rotation, offset translation.
    np.testing.assert_allclose(b.rotations[:, 3], [[1, 0, 0, 0]] * 2)


def test_fk_follows_the_channel_order():
    b = parse_bvh(TINY, "tiny.bvh", units="m")
    pos, _ = b.global_positions()
    # Frame 0: A rotated 90 degrees about Z: the bone A->B (0, 10, 0) turns to (-10, 0, 0).
    np.testing.assert_allclose(pos[0, 1], [1, 12, 3], atol=1e-9)
    np.testing.assert_allclose(pos[0, 2], [-9, 12, 3], atol=1e-9)
    # Frame 1: A rotated 90 about X (second of Z X Y): (0, 12, 0) -> (0, 0, 12).
    np.testing.assert_allclose(pos[1, 2], [0, 10, 12], atol=1e-9)
    np.testing.assert_allclose(pos[1, 4], [10, 0, 7], atol=1e-9)


@pytest.mark.parametrize(
    ("order", "expected"), [("Zrotation Xrotation", (0, 0, 1)), ("Xrotation Zrotation", (-1, 0, 0))]
)
def test_intrinsic_order_of_rotation_channels(order, expected):
    text = f"""HIERARCHY
ROOT R
{{
  OFFSET 0 0 0
  CHANNELS 2 {order}
  JOINT K
  {{
    OFFSET 0 1 0
  }}
}}
MOTION
Frames: 1
Frame Time: 0.1
90 90
"""
    b = parse_bvh(text, "order.bvh", units="m")
    pos, _ = b.global_positions()
    np.testing.assert_allclose(pos[0, 1], expected, atol=1e-9)


def _scaled_canonical_text(scale_per_m: float) -> str:
    sk = canonical_skeleton()
    rng = np.random.default_rng(0)
    rot = qnormalize(rng.normal(size=(3, sk.num_joints, 4)))
    bvh = BVH.from_skeleton(sk, rot, np.zeros((3, 3)) + [0, 0.9, 0], fps=30)
    return format_bvh(bvh, units=1.0 / scale_per_m)


@pytest.mark.parametrize("unit", ["m", "cm", "mm", "in", "cmu"])
def test_units_are_detected_from_the_rest_skeleton(unit):
    text = _scaled_canonical_text(1.0 / UNITS[unit])
    b = parse_bvh(text, f"canon_{unit}.bvh").reordered(canonical_skeleton().names)
    assert b.units == unit
    np.testing.assert_allclose(b.offsets, canonical_skeleton().offsets, atol=1e-5)
    # The caller can override detection: metres per unit.
    forced = parse_bvh(text, "x.bvh", units=UNITS[unit] * 2).reordered(canonical_skeleton().names)
    np.testing.assert_allclose(forced.offsets, 2 * canonical_skeleton().offsets, atol=1e-5)


def test_detect_units_boundaries():
    assert detect_units(175.0) == "cm" and detect_units(1.7) == "m" and detect_units(1700) == "mm"
    assert detect_units(68.0) == "in" and detect_units(31.0) == "cmu"


def test_end_sites_as_joints():
    b = parse_bvh(TINY, "tiny.bvh", units="m", end_sites_as_joints=True)
    assert b.names[-2:] == ("B_end", "D_end") and b.parents[-2:] == (2, 4)
    assert b.end_sites == ()
    pos, _ = b.global_positions()
    np.testing.assert_allclose(pos[0, 5], [-14, 12, 3], atol=1e-9)  # 5 further along the turned bone


def test_read_from_disk_and_from_zip_in_place(tmp_path: Path):
    (tmp_path / "a.bvh").write_text(TINY)
    with zipfile.ZipFile(tmp_path / "clips.zip", "w") as zf:
        zf.writestr("data/a.bvh", TINY)
        zf.writestr("data/readme.txt", "x")
    disk = read_bvh(tmp_path / "a.bvh", units="m")
    member = read_bvh(f"{tmp_path / 'clips.zip'}::data/a.bvh", units="m")
    pair = read_bvh((tmp_path / "clips.zip", "data/a.bvh"), units="m")
    assert member.source.endswith("clips.zip::data/a.bvh")
    for other in (member, pair):
        np.testing.assert_array_equal(other.rotations, disk.rotations)
    assert list_bvh_members(tmp_path / "clips.zip") == ["data/a.bvh"]
    with pytest.raises(DataError, match="no member 'data/b.bvh'"):
        read_bvh(f"{tmp_path / 'clips.zip'}::data/b.bvh")
    with pytest.raises(DataError, match="file not found"):
        read_bvh(tmp_path / "missing.bvh")


def _fk(b: BVH) -> np.ndarray:
    return b.global_positions()[0]


@pytest.mark.parametrize(("order", "units"), [("ZXY", "m"), ("XYZ", "cm"), ("ZYX", "cmu")])
def test_round_trip_random_rotations_on_canonical_skeleton(tmp_path: Path, order: str, units: str):
    sk = canonical_skeleton()
    rng = np.random.default_rng(1)
    t = 40
    # Random rotations including large angles (up to pi) about random axes.
    aa = rng.normal(size=(t, sk.num_joints, 3))
    aa *= rng.uniform(0, np.pi, size=(t, sk.num_joints, 1)) / np.linalg.norm(aa, axis=-1, keepdims=True)
    rot = axis_angle_to_quat(aa)
    root = rng.normal(size=(t, 3)) + [0, 1, 0]
    src = BVH.from_skeleton(sk, rot, root, fps=20, order=order)
    path = write_bvh(tmp_path / "rt.bvh", src, units=units)
    text = path.read_text()
    assert text.startswith("HIERARCHY\nROOT pelvis\n") and "\nMOTION\nFrames: 40\nFrame Time: 0.05" in text
    assert text.count("End Site") == 5  # head, both feet, both wrists
    back = read_bvh(path)
    assert sorted(back.names) == sorted(sk.names) and back.names != sk.names  # a file is depth-first
    back = back.reordered(sk.names)
    assert back.parents == sk.parents
    expected, _ = forward_kinematics(rot, root, sk.offsets, sk.parents)
    err = np.abs(_fk(back) - expected).max()
    assert err <= 1e-4, err


@pytest.fixture(scope="module")
def bandai_walk() -> str:
    archive = data_root() / "bandai-namco" / "dataset-1" / "data.zip"
    if not archive.is_file():
        pytest.skip(f"Bandai Namco data not found at {archive} (set MORPHOSTYLE_DATA)")
    return f"{archive}::data/dataset-1_walk_normal_001.bvh"


def test_round_trip_real_bandai_clip(tmp_path: Path, bandai_walk: str):
    src = read_bvh(bandai_walk)
    assert src.units == "cm" and src.num_frames == 195 and src.fps == pytest.approx(30.0, rel=1e-4)
    assert len(src.names) == 22 and all(len(c) == 6 for c in src.channels)
    path = write_bvh(tmp_path / "bandai.bvh", src, units="cm")
    back = read_bvh(path)
    assert back.channels == src.channels and back.names == src.names
    err = np.abs(_fk(back) - _fk(src)).max()
    assert err <= 1e-4, err


def test_round_trip_of_canonical_rotations_from_a_real_clip(tmp_path: Path, bandai_walk: str):
    from morphostyle.motion.convert import load_canonical

    canon = load_canonical(bandai_walk, rotations=True)
    sk = canonical_skeleton()
    out = BVH.from_skeleton(sk, canon.rotations, canon.positions[:, 0], fps=canon.fps)
    back = read_bvh(write_bvh(tmp_path / "canon.bvh", out)).reordered(sk.names)
    assert back.fps == pytest.approx(20.0) and back.num_frames == canon.num_frames
    expected, _ = forward_kinematics(canon.rotations, canon.positions[:, 0], sk.offsets, sk.parents)
    err = np.abs(_fk(back) - expected).max()
    assert err <= 1e-4, err
    # The written pelvis trajectory is the canonical one (IK keeps the root exactly).
    np.testing.assert_allclose(_fk(back)[:, 0], canon.positions[:, 0], atol=1e-5)


# ------------------------------------------------------------------------------------ errors

def _err(text: str) -> str:
    with pytest.raises(DataError) as info:
        parse_bvh(text, "bad.bvh")
    msg = str(info.value)
    assert msg.startswith("bad.bvh") and info.value.hint
    return msg


def test_truncated_file_mid_row():
    text = TINY.rstrip("\n")
    msg = _err(text[: text.rindex(" 12 ")])
    assert "line 38" in msg and "cut short" in msg and "truncated" in msg


def test_truncated_inside_hierarchy():
    msg = _err(TINY[: TINY.index("  JOINT C")])
    assert "ends inside the HIERARCHY" in msg


def test_channel_count_mismatch_in_a_frame_row():
    lines = TINY.splitlines()
    lines[36] += " 5"
    msg = _err("\n".join(lines) + "\n")
    assert "line 37" in msg and "19 values" in msg and "18 channels" in msg


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "NaN"])
def test_non_finite_values(bad: str):
    lines = TINY.splitlines()
    row = lines[37].split()
    row[4] = bad
    lines[37] = " ".join(row)
    msg = _err("\n".join(lines))
    assert "line 38" in msg and "non-finite" in msg and "channel 4" in msg


def test_non_number_in_a_row():
    msg = _err(TINY.replace("0 0 0 0 0 0 0 90", "0 0 0 abc 0 0 0 90"))
    assert "line 38" in msg and "'abc' is not a number" in msg


def test_unknown_keyword():
    msg = _err(TINY.replace("    OFFSET 0 0 7", "    OFSET 0 0 7"))
    assert "line 25" in msg and "unknown keyword 'OFSET'" in msg


def test_unknown_channel():
    msg = _err(TINY.replace("CHANNELS 3 Xrotation Yrotation Zrotation", "CHANNELS 3 Xrotation Yrotation Wrotation"))
    assert "line 26" in msg and "'Wrotation'" in msg


def test_channels_count_disagrees_with_names():
    msg = _err(TINY.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 4 Zrotation Xrotation Yrotation"))
    assert "line 9" in msg and "CHANNELS says 4" in msg


def test_missing_motion_block():
    msg = _err(TINY[: TINY.index("MOTION")])
    assert "no MOTION block" in msg


@pytest.mark.parametrize(("frames", "what"), [(3, "only 2 frame rows"), (1, "more frame rows")])
def test_frame_count_mismatch(frames: int, what: str):
    msg = _err(TINY.replace("Frames: 2", f"Frames: {frames}"))
    assert what in msg


def test_multiple_roots_are_an_error():
    second = "ROOT Other\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n}\n"
    msg = _err(TINY.replace("MOTION", second + "MOTION"))
    assert "line 34" in msg and "second ROOT" in msg


def test_bad_frame_time_and_header():
    assert "Frame Time 0.0 must be a positive" in _err(TINY.replace("Frame Time: 0.04", "Frame Time: 0"))
    assert "expected 'Frames: <number>'" in _err(TINY.replace("Frames: 2", "Frame 2"))
    assert "expected 'HIERARCHY'" in _err("hello\n")
    assert "unmatched" in _err(TINY.replace("MOTION", "}\nMOTION"))


# ------------------------------------------------------------- rest pose and name sets (writer)

def _random_canonical_motion(frames: int = 12) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    rot = qnormalize(axis_angle_to_quat(rng.normal(scale=0.6, size=(frames, 22, 3))))  # (T, 22, 4)
    root = rng.normal(size=(frames, 3))  # (T, 3)
    return rot, root


def test_motion_bvh_defaults_are_from_skeleton():
    sk = canonical_skeleton()
    rot, root = _random_canonical_motion()
    assert format_bvh(motion_bvh(sk, rot, root, fps=20.0)) == format_bvh(BVH.from_skeleton(sk, rot, root, fps=20.0))


def test_motion_bvh_tpose_names_and_pelvis_tail():
    sk = canonical_skeleton()
    rot, root = _random_canonical_motion()
    want, _ = forward_kinematics(rot, root, sk.offsets, sk.parents)
    bvh = motion_bvh(sk, rot, root, rest="tpose", names="unity", pelvis_tail=True)
    assert bvh.names[:2] == ("Hips", "LeftUpperLeg")
    text = format_bvh(bvh)
    # The pelvis End Site closes the root's block (one tab deep), after its children.
    head = text[: text.index("MOTION")]
    assert head.endswith(f"\n\tEnd Site\n\t{{\n\t\tOFFSET 0.000000 {sk.offsets[3, 1]:.6f} 0.000000\n\t}}\n}}\n")
    back = parse_bvh(text, "tail.bvh", units="m").reordered(bvh.names)
    pelvis_ends = [off for j, off in back.end_sites if j == 0]
    assert len(pelvis_ends) == 1 and len(back.end_sites) == 6  # the pelvis and the five leaves
    np.testing.assert_allclose(pelvis_ends[0], sk.offsets[3], atol=1e-6)
    got, _ = back.global_positions()
    np.testing.assert_allclose(got, want, atol=1e-4)
    with pytest.raises(ValueError, match="SMPL-named"):
        motion_bvh(Skeleton(tuple(f"j{i}" for i in range(22)), sk.parents, sk.offsets), rot, root, names="mixamo")
