"""`morphostyle data convert|labels|info` end to end, and their errors (no tracebacks)."""

import numpy as np
import pytest

from morphostyle.cli import main
from morphostyle.motion.convert import load_canonical

WALK = "bandai-namco/dataset-2/data.zip::data/dataset-2_walk_elderly_001.bvh"


def test_convert_to_bvh_and_back_to_npz(shared_data, tmp_path, capsys):
    src = f"{shared_data / WALK.split('::')[0]}::{WALK.split('::')[1]}"
    assert main(["data", "convert", src, "-o", str(tmp_path / "w.bvh")]) == 0
    assert main(["data", "convert", str(tmp_path / "w.bvh"), "-o", str(tmp_path / "w.npz")]) == 0
    out = capsys.readouterr().out
    assert "rig bandai" in out and "rig mixamo" in out  # written with Mixamo names by default, read back by them
    direct = load_canonical(src).positions
    with np.load(tmp_path / "w.npz", allow_pickle=False) as data:
        joints, feats = data["joints"], data["features"]
    assert joints.shape == direct.shape and feats.shape == (len(direct) - 1, 263)
    assert np.abs(joints - direct).max() < 1e-4


@pytest.mark.parametrize(
    "argv, message",
    [
        (["data", "convert", "/nonexistent.bvh", "-o", "x.npz"], "not found"),
        (["data", "convert", "a.bvh", "-o", "x.txt"], "must end in .bvh or .npz"),
        (["data", "convert", "a.bvh", "-o", "/nonexistent/dir/x.npz"], "does not exist"),
        (["data", "info", "/nonexistent"], "not a clip cache"),
        (["data", "build", "--root", "/nonexistent", "--out", "/tmp/x"], "does not exist"),
    ],
)
def test_user_errors_are_one_clear_line(argv, message, capsys):
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_labels_table(capsys):
    assert main(["data", "labels"]) == 0
    assert "| style | elderly | old | elderly |" in capsys.readouterr().out
