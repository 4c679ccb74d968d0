"""The shipped checkpoints (model/weights): they load, stylise a real Bandai clip end to end, and
``morphostyle stylize`` writes a BVH that reads back on the target body; every bad argument is a
one-line error with exit code 1."""

import numpy as np
import pytest
import torch

from morphostyle.cli import main
from morphostyle.model.checkpoint import WEIGHTS_DIR
from morphostyle.model.infer.stylizer import Stylizer
from morphostyle.motion.data.labels import STYLES

WALK = "bandai-namco/dataset-2/data.zip::data/dataset-2_walk_normal_001.bvh"


@pytest.fixture(scope="module")
def stylizer():
    torch.set_num_threads(1)
    return Stylizer.load()


@pytest.fixture(scope="module")
def walk_source(shared_data):
    return f"{shared_data}/{WALK}"


def test_shipped_checkpoints_have_provenance_and_fit_the_budget():
    from morphostyle.model.checkpoint import read_checkpoint

    total = sum(p.stat().st_size for p in WEIGHTS_DIR.glob("*.safetensors"))
    assert total <= 40 * 2**20
    for kind in ("backbone", "alignment", "style", "style_classifier_a", "style_classifier_b", "content_classifier"):
        ck = read_checkpoint(WEIGHTS_DIR / f"{kind}.safetensors")
        assert ck.kind == kind and ck.config.name == "small" and ck.data_fingerprint and ck.code_revision
        assert ck.metrics, kind


def test_presets_cover_every_style(stylizer):
    assert set(stylizer.style_presets) == set(STYLES)
    assert all(v.shape == (stylizer.model.cfg.style_dim,) for v in stylizer.presets.values())


def test_real_clip_end_to_end(stylizer, walk_source):
    from morphostyle.motion.convert import load_canonical

    walk = load_canonical(walk_source).positions[:120]
    out = stylizer.stylize(walk, "proud", "child", 1.0)
    assert out.joints.shape == walk.shape and np.isfinite(out.joints).all()
    plain = stylizer.stylize(walk, "proud", "child", 0.0)
    assert not np.allclose(out.joints, plain.joints)  # the style changes the motion


def test_cli_writes_a_bvh_on_the_target_body(tmp_path, walk_source):
    from morphostyle.motion.body.presets import preset
    from morphostyle.motion.body.shape_model import skeleton_for
    from morphostyle.motion.bvh import read_bvh
    from morphostyle.motion.names import joint_names
    from morphostyle.motion.skeleton import bone_lengths_of

    out = tmp_path / "walk_tall.bvh"
    assert main(["stylize", walk_source, "--style", "elderly", "--body", "tall", "--alpha", "0.5",
                 "--threads", "1", "-o", str(out)]) == 0
    skel = skeleton_for(preset("tall"))
    bvh = read_bvh(out, units="m").reordered(joint_names("mixamo"))  # the default name set
    pos, _ = bvh.global_positions()
    assert np.abs(bone_lengths_of(pos, bvh.parents)[:, 1:] - skel.bone_lengths[1:]).max() < 1e-3
    assert abs(pos[..., 1].min()) < 0.01
    npz = tmp_path / "walk.npz"
    assert main(["stylize", walk_source, "--style", "proud", "--body", "child", "--threads", "1", "-o", str(npz)]) == 0
    with np.load(npz, allow_pickle=False) as d:
        assert d["joints"].shape[1:] == (22, 3) and d["rotations"].shape[1:] == (22, 4)
        smoothed = d["joints"]
    raw = tmp_path / "walk_raw.npz"  # --no-still: the same clip without the stillness filter, a different output
    assert main(["stylize", walk_source, "--style", "proud", "--body", "child", "--threads", "1", "--no-still",
                 "-o", str(raw)]) == 0
    with np.load(raw, allow_pickle=False) as d:
        assert d["joints"].shape == smoothed.shape and not np.allclose(d["joints"], smoothed, atol=1e-6)


@pytest.mark.parametrize("args, message", [
    (["--style", "swaggering"], "unknown style preset"),
    (["--style", "proud", "--alpha", "3"], "--alpha must be in [0, 2]"),
    (["--style", "missing.bvh"], "style reference missing.bvh not found"),
])
def test_cli_errors_are_one_line(tmp_path, capsys, walk_source, args, message):
    rc = main(["stylize", walk_source, *args, "-o", str(tmp_path / "o.bvh")])
    err = capsys.readouterr().err
    assert rc == 1 and message in err and "Traceback" not in err


def test_cli_input_and_output_errors(tmp_path, capsys, walk_source):
    cases = [
        (["stylize", str(tmp_path / "nope.bvh"), "--style", "proud", "-o", str(tmp_path / "o.bvh")], "not found"),
        (["stylize", walk_source, "--style", "proud", "-o", str(tmp_path / "o.txt")], "must end in .bvh or .npz"),
        (["stylize", walk_source, "--style", "proud", "-o", str(tmp_path / "no" / "o.bvh")], "does not exist"),
        (["stylize", walk_source, "--style", "proud", "-o", str(tmp_path)], "must end in .bvh or .npz"),
    ]
    for argv, message in cases:
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc == 1 and message in err and "Traceback" not in err, (argv, err)


def test_a_style_branch_folder_loads_on_the_shipped_backbone(stylizer, tmp_path, walk_source):
    import shutil

    from morphostyle.errors import DataError
    from morphostyle.model.checkpoint import save_checkpoint
    from morphostyle.motion.convert import load_canonical

    for name in ("style.safetensors", "presets.safetensors"):
        shutil.copy(WEIGHTS_DIR / name, tmp_path / name)
    own = Stylizer.load(tmp_path)
    assert own.checkpoint_id == stylizer.checkpoint_id  # the same four files
    walk = load_canonical(walk_source).positions[:60]
    a, b = own.stylize(walk, "proud", "tall", 0.7), stylizer.stylize(walk, "proud", "tall", 0.7)
    assert np.array_equal(a.joints, b.joints)
    # A style branch trained on another backbone configuration does not load on this one.
    other = Stylizer.untrained("paper")
    save_checkpoint(tmp_path / "style.safetensors", other.model.style, other.model.cfg, "style")
    with pytest.raises(DataError, match="another backbone configuration"):
        Stylizer.load(tmp_path)
    (tmp_path / "presets.safetensors").unlink()
    with pytest.raises(DataError, match="missing presets.safetensors"):
        Stylizer.load(tmp_path)


# The committed ablation checkpoints (scripts/train_ablations.sh) and the one change each makes.
ABLATIONS = {
    "concat": ["mpsm.injection: 'mpsm' != 'concat'"],
    "adain": ["mpsm.injection: 'mpsm' != 'adain'"],
    "no-gate": ["mpsm.use_gate: True != False"],
    "no-routing": ["routing.enabled: True != False"],
    "k22": ["routing.k: 8 != 22"],
    "no-contrastive": ["loss.w_supcon: 0.5 != 0.0"],
    "no-shape-loss": ["loss.w_bone: 0.05 != 0.0", "loss.w_dir: 0.5 != 0.0", "loss.w_mag: 0.25 != 0.0"],
}


# The committed sweep checkpoints (same script, model/weights/v1/sweeps).
SWEEPS = {
    "rank-4": ["mpsm.rank: 16 != 4"],
    "rank-64": ["mpsm.rank: 16 != 64"],
    "k4": ["routing.k: 8 != 4"],
    "dropout-0.3": ["style_encoder.dropout_p: 0.15 != 0.3"],
}


@pytest.mark.parametrize("folder,changes", [("ablations", ABLATIONS), ("sweeps", SWEEPS)])
def test_ablation_checkpoints_differ_from_the_shipped_one_by_their_change_only(stylizer, folder, changes):
    from morphostyle.model.checkpoint import read_checkpoint
    from morphostyle.model.config import diff

    root = WEIGHTS_DIR / "v1" / folder
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == sorted(changes)
    # the ablations and sweeps are the paper's design (MPSM only, model/weights/v1/paper-design) with one change each
    reference = read_checkpoint(WEIGHTS_DIR / "v1" / "paper-design" / "style.safetensors")
    for name, expected in changes.items():
        ck = read_checkpoint(root / name / "style.safetensors")
        assert [d for d in diff(reference.config, ck.config) if not d.startswith("name:")] == expected, name
        assert ck.extra.get("steps") == reference.extra.get("steps"), name
        assert Stylizer.load(root / name).presets.keys() == stylizer.presets.keys(), name


def test_a_shipped_variant_loads_by_its_name():
    by_name = Stylizer.load("paper-design")
    by_path = Stylizer.load(WEIGHTS_DIR / "v1" / "paper-design")
    assert by_name.checkpoint_id == by_path.checkpoint_id
    assert by_name.checkpoint_id != Stylizer.load().checkpoint_id  # not the default branch


def test_variants_take_the_backbone_of_the_nearest_folder_above_them(tmp_path):
    """model/weights/v1/ holds the backbone its variants were trained on; what a variant lacks and v1/ lacks
    too (the alignment model) comes from model/weights/; a folder outside model/weights/ takes model/weights/."""
    v1 = WEIGHTS_DIR / "v1"
    resolve = Stylizer.resolve_checkpoint
    assert resolve(v1 / "ablations" / "adain", "backbone.safetensors").resolve() == v1 / "backbone.safetensors"
    assert resolve(v1 / "film", "alignment.safetensors").resolve() == WEIGHTS_DIR / "alignment.safetensors"
    assert resolve(tmp_path, "backbone.safetensors").resolve() == WEIGHTS_DIR / "backbone.safetensors"
    assert resolve(WEIGHTS_DIR, "backbone.safetensors").resolve() == WEIGHTS_DIR / "backbone.safetensors"
