"""'morphostyle render': writes readable PNG, GIF, MP4 and frame folders (read back here), from the
procedural performer, a .npz clip and a real BVH; bad inputs and outputs give a clean error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from morphostyle.cli import main
from morphostyle.viewer.procedural import procedural_clip

BANDAI_WALK = "bandai-namco/dataset-2/data.zip::data/dataset-2_walk_elderly_001.bvh"


def _render(*args: str) -> int:
    return main(["render", "--quiet", "--width", "160", "--height", "120", *args])


@pytest.fixture(scope="module")
def npz(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("clips") / "walk.npz"
    np.savez(path, joints=procedural_clip(2.0, seed=4, actions=("walk",)).astype(np.float32))
    return path


def test_procedural_gif_is_readable_and_moves(tmp_path):
    out = tmp_path / "walk.gif"
    assert _render("--procedural", "--seconds", "1.5", "--actions", "walk", "-o", str(out)) == 0
    with Image.open(out) as gif:
        assert gif.size == (160, 120)
        frames, total_ms = [], 0
        for i in range(gif.n_frames):  # Pillow merges identical frames (standing still) into longer ones
            gif.seek(i)
            total_ms += gif.info["duration"]
            if i in (0, gif.n_frames - 1):
                frames.append(np.asarray(gif.convert("RGB"), dtype=np.int32))
        assert gif.n_frames > 20
        assert total_ms == 1500  # 30 frames at 20 fps
    assert frames[0].std() > 10  # not a blank image
    assert np.abs(frames[0] - frames[1]).sum(-1).max() > 100  # the performer moved


def test_npz_mp4_is_readable(tmp_path, npz):
    import imageio_ffmpeg

    out = tmp_path / "walk.mp4"
    assert _render(str(npz), "-o", str(out), "--supersample", "1") == 0
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(120, 160, 3) for f in reader]
    assert tuple(meta["size"]) == (160, 120)
    assert meta["fps"] == pytest.approx(20.0)
    assert len(frames) == 40
    assert frames[0].std() > 10


def test_png_and_frame_folder(tmp_path, npz):
    png = tmp_path / "still.png"
    assert _render(str(npz), "-o", str(png), "--camera", "fixed", "--frame", "5") == 0
    with Image.open(png) as im:
        assert im.size == (160, 120) and np.asarray(im).std() > 10
    folder = tmp_path / "frames"
    assert _render(str(npz), "-o", f"{folder}/", "--seconds", "0.5", "--fps", "30", "--no-overlay") == 0
    files = sorted(folder.glob("frame_*.png"))
    assert len(files) == 15  # 0.5 s resampled to 30 fps
    with Image.open(files[-1]) as im:
        assert im.size == (160, 120)


def test_npz_with_positions_key_and_fps(tmp_path):
    path = tmp_path / "p.npz"
    np.savez(path, positions=procedural_clip(1.0, seed=1), fps=np.float64(10.0))
    out = tmp_path / "p"
    assert _render(str(path), "-o", f"{out}/", "--fps", "10") == 0
    assert len(list(out.glob("*.png"))) == 20


def test_real_bvh_renders(tmp_path, shared_data):
    out = tmp_path / "bandai.png"
    assert _render(f"{shared_data / BANDAI_WALK.split('::')[0]}::{BANDAI_WALK.split('::')[1]}", "-o", str(out)) == 0
    with Image.open(out) as im:
        assert np.asarray(im).std() > 10


def test_a_real_process_prints_no_traceback(tmp_path):
    res = subprocess.run([sys.executable, "-m", "morphostyle", "render", str(tmp_path / "missing.bvh"), "-o",
                          str(tmp_path / "o.gif")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1
    assert res.stderr.startswith("morphostyle: error: input") and "Traceback" not in res.stderr
    assert "hint:" in res.stderr


@pytest.mark.parametrize(
    "make_args, message",
    [
        (lambda d: [str(d / "missing.bvh"), "-o", str(d / "o.gif")], "does not exist"),
        (lambda d: [str(d / "empty.npz"), "-o", str(d / "o.gif")], "no 'joints' or 'positions'"),
        (lambda d: [str(d / "shape.npz"), "-o", str(d / "o.gif")], "expected (T, 22, 3)"),
        (lambda d: [str(d / "garbage.npz"), "-o", str(d / "o.gif")], "cannot read"),
        (lambda d: [str(d / "bad.bvh"), "-o", str(d / "o.gif")], "bad.bvh"),
        (lambda d: ["--procedural", "-o", str(d / "o.avi")], "unknown output kind"),
        (lambda d: ["--procedural", "-o", str(d / "no" / "such" / "o.gif")], "does not exist"),
        (lambda d: ["--procedural", "-o", str(d / "o.mp4"), "--width", "161"], "even width"),
        (lambda d: [str(d / "shape.npz"), "--procedural", "-o", str(d / "o.gif")], "either an input file"),
        (lambda d: ["-o", str(d / "o.gif")], "either an input file"),
        (lambda d: ["--procedural", "--actions", "moonwalk", "-o", str(d / "o.gif")], "unknown action"),
        (lambda d: ["--procedural", "--seconds", "-1", "-o", str(d / "o.gif")], "--seconds"),
    ],
)
def test_bad_inputs_and_outputs_give_clean_errors(tmp_path, capsys, make_args, message):
    np.savez(tmp_path / "empty.npz", other=np.zeros(3))
    np.savez(tmp_path / "shape.npz", joints=np.zeros((10, 21, 3)))
    (tmp_path / "garbage.npz").write_bytes(b"not a zip file at all")
    (tmp_path / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    rc = main(["render", "--quiet", *make_args(tmp_path)])  # the CLI's own error handling, in process
    err = capsys.readouterr().err
    assert rc == 1, err
    assert err.startswith("morphostyle: error:")
    assert message in err
    assert not (tmp_path / "o.gif").exists()
