"""The one motion writer (motion/output.py): the source's rate out (same duration within a frame), one .npz schema
with fixed dtypes, BVH in the chosen rest pose and names that reads back to the same joints, nothing below the floor."""

from __future__ import annotations

import numpy as np
import pytest
from tests_helpers import synthetic_walk

from morphostyle.errors import ConfigError
from morphostyle.motion.bvh import read_bvh
from morphostyle.motion.kinematics import fit_branch_rest, inverse_kinematics
from morphostyle.motion.names import joint_names
from morphostyle.motion.output import NPZ_SCHEMA, write_motion
from morphostyle.motion.skeleton import canonical_skeleton


def _motion(frames: int = 81):
    pos = synthetic_walk(frames)
    pos[..., 1] -= pos[..., 1].min()
    rest = fit_branch_rest(pos, canonical_skeleton())
    rot = inverse_kinematics(pos, rest)
    return rest, rot, pos[:, 0]


@pytest.mark.parametrize("fps", [20.0, 30.0, 60.0, 24.0])
def test_rate_and_duration(tmp_path, fps):
    rest, rot, root = _motion()
    path, frames, got = write_motion(tmp_path / "o.npz", rest, rot, root, 20.0, fps)
    assert got == fps
    duration_in, duration_out = (len(rot) - 1) / 20.0, (frames - 1) / fps
    assert abs(duration_in - duration_out) <= 1.0 / fps + 1e-9
    with np.load(path, allow_pickle=False) as d:
        for k in d.files:
            want = NPZ_SCHEMA[k][0]
            assert d[k].dtype.kind == "U" if want == "<U" else d[k].dtype == np.dtype(want), k
        assert d["joints"].shape == (frames, 22, 3) and float(d["fps"]) == fps
        assert d["joints"][..., 1].min() >= -1e-6  # interpolated poses do not dip below the floor


def test_bvh_names_rest_and_round_trip(tmp_path):
    rest, rot, root = _motion()
    path, frames, _ = write_motion(tmp_path / "o.bvh", rest, rot, root, 20.0, None)
    bvh = read_bvh(path, units="m")
    assert bvh.names[0] == "mixamorig:Hips" and frames == len(rot)
    pos, _ = bvh.reordered(joint_names("mixamo")).global_positions()
    write_motion(tmp_path / "o.npz", rest, rot, root, 20.0, None)
    with np.load(tmp_path / "o.npz") as d:
        assert np.abs(pos - d["joints"]).max() < 1e-4


def test_bad_rate_is_a_clear_error(tmp_path):
    rest, rot, root = _motion()
    with pytest.raises(ConfigError, match="--fps"):
        write_motion(tmp_path / "o.bvh", rest, rot, root, 20.0, 0.0)
    with pytest.raises(ConfigError, match="must end in"):
        write_motion(tmp_path / "o.txt", rest, rot, root, 20.0, None)
