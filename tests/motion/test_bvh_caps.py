"""BVH input caps: a header declaring 10^8 frames, a file over the byte cap (the cap lowered, no large file
written) and the environment variables are refused with a DataError naming the cap and how to raise it,
fast and before the motion is allocated; a file within the caps reads as before."""

from __future__ import annotations

import time
import tracemalloc

import pytest

from morphostyle.errors import DataError
from morphostyle.motion.bvh import ENV_MAX_BYTES, ENV_MAX_FRAME_JOINTS, MAX_BVH_FRAME_JOINTS, read_bvh

HEADER = """HIERARCHY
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
Frames: {frames}
Frame Time: 0.0333333
"""


def bvh_file(tmp_path, frames_declared: int, rows: int):
    path = tmp_path / "x.bvh"
    path.write_text(HEADER.replace("{frames}", str(frames_declared)) + "0 90 0 0 0 0 0 0 0\n" * rows)
    return path


def test_a_header_declaring_1e8_frames_is_refused_before_allocating(tmp_path):
    path = bvh_file(tmp_path, 10**8, 3)
    tracemalloc.start()
    t = time.perf_counter()
    with pytest.raises(DataError) as e:
        read_bvh(path)
    elapsed = time.perf_counter() - t
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    msg = str(e.value)
    assert "Frames: 100000000" in msg and f"{MAX_BVH_FRAME_JOINTS:,}" in msg, msg
    assert "max_frame_joints" in msg and ENV_MAX_FRAME_JOINTS in msg, msg
    assert elapsed < 1.0 and peak < 10 * 2**20, (elapsed, peak)


def test_the_byte_cap_and_the_environment_variables(tmp_path, monkeypatch):
    path = bvh_file(tmp_path, 200, 200)
    assert read_bvh(path).num_frames == 200  # within the default caps
    size = path.stat().st_size
    with pytest.raises(DataError) as e:
        read_bvh(path, max_bytes=size - 1)
    msg = str(e.value)
    assert f"{size:,}" in msg and "max_bytes" in msg and ENV_MAX_BYTES in msg, msg
    with pytest.raises(DataError, match="Frames: 200"):
        read_bvh(path, max_frame_joints=399)  # 200 frames x 2 joints
    assert read_bvh(path, max_frame_joints=400).num_frames == 200
    monkeypatch.setenv(ENV_MAX_BYTES, str(size - 1))
    with pytest.raises(DataError, match="exceeds the cap"):
        read_bvh(path)
    assert read_bvh(path, max_bytes=size).num_frames == 200  # an argument wins over the environment
    monkeypatch.setenv(ENV_MAX_BYTES, "lots")
    with pytest.raises(DataError, match=ENV_MAX_BYTES):
        read_bvh(path)
    monkeypatch.delenv(ENV_MAX_BYTES)
    monkeypatch.setenv(ENV_MAX_FRAME_JOINTS, "100")
    with pytest.raises(DataError, match=ENV_MAX_FRAME_JOINTS):
        read_bvh(path)
