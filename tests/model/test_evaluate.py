"""Evaluation protocol: the saved triplet set, the judges, and a tiny end-to-end report on an untrained
generator (independent of trained weights). The tests build what they need from the real data in a
temporary folder: the index of every clip (from the archives' listings, no conversion) and a cache and
pair pool of the test split plus a few train clips, with the splits of the full cache."""

import fcntl
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from morphostyle.model.eval import evalset as E
from morphostyle.model.eval.evaluate import run_evaluation
from morphostyle.model.eval.judges import StatsJudge, assign_folds, clip_statistics, content_family
from morphostyle.motion.data.labels import STYLES

REPO = Path(__file__).resolve().parents[2]
TRAIN_PER_DATASET = 8  # labelled train clips per Bandai dataset in the test cache (the judges' data)


@pytest.fixture(scope="module")
def index(shared_data):
    """Metadata of every clip, with the full cache's splits (no conversion)."""
    from morphostyle.motion.data.dataset import ClipIndex

    return ClipIndex.discover(shared_data)


@pytest.fixture(scope="module")
def built(shared_data, index, tmp_path_factory, request):
    """A cache and a one-body pair pool of every test clip and a few labelled train clips.

    The conversion is the slow part of this file (about a minute), so the folder is kept between runs in
    pytest's cache (``.pytest_cache/d/eval-data``; a temporary folder under ``-p no:cacheprovider``). Both
    builds are incremental and checked: a clip is converted again when its source or the cache version
    changes, and a pool of another cache is rebuilt. Everything computed from them is computed every run."""
    from morphostyle.errors import DataError
    from morphostyle.model.train.data import PoolConfig, build_pair_pool
    from morphostyle.motion.data.dataset import build_cache

    store = getattr(request.config, "cache", None)
    root = store.mkdir("eval-data") if store is not None else tmp_path_factory.mktemp("evaldata")
    ids = [c["clip_id"] for c in index.split("test")]
    for ds in ("bandai-1", "bandai-2"):
        train = sorted(c["clip_id"] for c in index.split("train") if c["dataset"] == ds and c["style"])
        ids += train[:TRAIN_PER_DATASET]
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another pytest of this checkout may be building the same folder
        build_cache(shared_data, root / "clips", jobs=2, progress=False, only=ids)
        try:
            build_pair_pool(root / "clips", root / "pairs", PoolConfig(bodies=1), jobs=2, progress=False)
        except DataError:  # a pool of an earlier cache: build it again
            shutil.rmtree(root / "pairs")
            build_pair_pool(root / "clips", root / "pairs", PoolConfig(bodies=1), jobs=2, progress=False)
    return root


@pytest.fixture(scope="module")
def cache(built):
    from morphostyle.motion.data.dataset import ClipCache

    return ClipCache(built / "clips")


def test_content_family_and_folds():
    assert content_family("wave-left-hand") == "wave" == content_family("wave-both-hands")
    assert content_family("walk-turn-right") == "walk-turn"
    assert content_family("raise-up-both-hands") == "raise-up"
    assert content_family("run") == "run" and content_family(None) is None
    fams = ["walk", "run", "wave", "raise-up", "walk-turn", "bow"]
    a, b = assign_folds(fams, 3, 0), assign_folds(list(reversed(fams)), 3, 0)
    assert a == b and sorted(set(a.values())) == [0, 1, 2]


def test_clip_statistics_known_values_and_stats_judge():
    raw = np.zeros((10, 263))
    raw[:, 3] = 0.9  # root height
    raw[:, 193:196] = [0.03, 0.0, 0.04]  # root local velocity: 0.05 m/frame = 1 m/s
    s = clip_statistics(raw)
    assert s.shape == (88,)
    assert s[0] == pytest.approx(0.9) and s[22] == pytest.approx(0.0)  # mean and std of the root height
    assert s[44] == pytest.approx(1.0)  # mean root speed in m/s
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 1, (40, 88)), rng.normal(3, 1, (40, 88))])
    y = np.repeat([2, 5], 40)
    lg = StatsJudge(16).fit(x, y).logits(x)
    assert lg.shape == (80, 16) and (lg.argmax(1) == y).all() and np.isneginf(lg[:, 0]).all()


def test_saved_eval_set_follows_its_rule(index):
    data = json.loads(E.EVAL_SET.read_text())
    assert data["split"] == "test" and len(data["triplets"]) == 300
    assert set(data["triplets"][0]) == {"content", "style", "body"}  # ids and presets only
    assert E.draw_eval_set(index, 300, data["seed"]) == data  # drawn once, reproducibly, from the data
    cache = index
    trips = E.load_eval_set(E.EVAL_SET, cache)
    for t in trips:
        c, r = cache.by_id[t.content], cache.by_id[t.style]
        assert c["split"] == r["split"] == "test"
        assert c["style"] != r["style"] and c["content"] != r["content"]
    counts = {b: sum(t.body == b for t in trips) for b in E.PRESETS}
    assert set(counts.values()) == {60}


@pytest.fixture(scope="module")
def tiny_report(cache, built, tmp_path_factory):
    from morphostyle.model.eval.report import write_report
    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig
    from morphostyle.motion.bvh import BVH, write_bvh
    from morphostyle.motion.kinematics import fit_branch_rest, inverse_kinematics
    from morphostyle.motion.skeleton import canonical_skeleton

    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("eval")
    # A cross-dataset reference: a test clip written as a BVH on the canonical rig, with a label map.
    ref = next(c for c in cache.split("test") if c.get("style") == "elderly")
    pos = cache.load(ref["clip_id"])["joints"][:60].astype(np.float64)
    rest = fit_branch_rest(pos, canonical_skeleton())
    (tmp / "refs").mkdir()
    write_bvh(tmp / "refs" / "old.bvh", BVH.from_skeleton(rest, inverse_kinematics(pos, rest), pos[:, 0]))
    (tmp / "labels.json").write_text(json.dumps({"old.bvh": "elderly"}))
    st = Stylizer.untrained(config=StylizerConfig(device="cpu"))
    # An "ablation" checkpoint folder: another seed's untrained generator with the concatenation injection,
    # saved as a shipped folder would be.
    from morphostyle.model.checkpoint import save_checkpoint
    from morphostyle.model.config import SMALL
    from morphostyle.model.train.style import save_presets

    concat = replace(SMALL, mpsm=replace(SMALL.mpsm, injection="concat"))
    other = Stylizer.untrained(seed=1, config=StylizerConfig(device="cpu"), model_config=concat)
    abl = tmp / "ablation"
    for kind, mod in (("backbone", other.model.backbone), ("alignment", other.model.alignment),
                      ("style", other.model.style)):
        save_checkpoint(abl / f"{kind}.safetensors", mod, other.model.cfg, kind)
    save_presets(abl / "presets.safetensors", {k: v.numpy() for k, v in other.presets.items()},
                 other.mean.numpy(), other.std.numpy(), {})
    cfg = replace(E.quick_config(E.EvalConfig(progress=False)), n_triplets=8, n_swap=2, alphas=(0.5,),
                  lco_folds=2, lco_steps=2, judge_clip_limit=3, judge_cache="", references=str(tmp / "refs"),
                  label_map=str(tmp / "labels.json"), ablations=(("seed-1", str(abl)),),
                  cache=str(built / "clips"), pairs=str(built / "pairs"))
    results = run_evaluation(st, cfg, REPO / "model" / "weights", untrained=True)
    from morphostyle.model.eval.efficiency import efficiency

    long = [c for c in cache.split("test") if c["frames"] > 200]
    eff = efficiency(st, cache.load(long[0]["clip_id"])["features"], cache.load(long[1]["clip_id"])["features"],
                     "a person walks", repeats=1, batch=2)
    path = write_report(results, eff, tmp / "report", "morphostyle eval --report X --quick --untrained")
    return results, path


def test_report_files_and_shared_inputs(tiny_report):
    results, path = tiny_report
    out = path.parent
    for name in ("eval_alpha_tradeoff", "eval_tsne", "eval_gate", "eval_routing"):
        assert (out / "img" / f"{name}.png").stat().st_size > 1000
    md = path.read_text()
    assert "## Methods side by side" in md and "## Rows not run" in md and "Per body preset" in md
    data = json.loads((out / "results.json").read_text())
    t = data["results"]["methods"]
    assert {"style copy", "plain reconstruction (alpha=0)", "MorphoStyle alpha=0.5"} <= set(t)
    # Every method saw the same 8 triplets (the real x* row only where the grid has one).
    assert {t[k]["n"] for k in t if not k.startswith("real")} == {8}
    assert "ablation: seed-1 (alpha=0.5)" in t and "## Ablations run" in md
    # the ablation table states its configuration change against the shipped one
    assert "`mpsm.injection: 'mpsm' != 'concat'`" in md
    # and the backbone it ran on: its own folder's (the report says which file)
    assert data["results"]["ablations"]["seed-1"]["backbone"].endswith("ablation/backbone.safetensors")
    assert "ablation/backbone.safetensors`" in md
    assert f"{t['style copy']['fid']:.3f}" in md
    assert len(data["bars"]) == 6 and all(isinstance(b["passed"], bool) for b in data["bars"])
    # Efficiency: measured FLOPs (a chunk's stylisation costs more than its plain reconstruction) and latency.
    eff = data["efficiency"]
    assert eff["flops"]["stylize_per_chunk"] > eff["flops"]["reconstruct_per_chunk"] > 0
    assert eff["latency"]["stylize_batch1"]["median_ms"] > 0 and "## Efficiency" in md


def test_report_numbers_are_measured(tiny_report):
    results, _ = tiny_report
    t = results["methods"]
    copy, plain = t["style copy"], t["plain reconstruction (alpha=0)"]
    # Style copy and the retargeted content are exact skeletons: no decoder, final bones exact.
    assert copy["bone_mae_final"] < 1e-6 and "bone_mae_decoder" not in copy
    # The untrained decoder's raw output is far from any body; its bones are then made exact.
    assert plain["bone_mae_decoder"] > 1.0 and plain["bone_mae_final"] < 1e-6
    assert 0.0 <= copy["skating_ratio"] <= 1.0 and copy["fid"] >= 0.0
    for r in (copy, plain):
        assert 0.0 <= r["sra_B"]["top1"] <= r["sra_B"]["top3"] <= 1.0
    sh = results["shape_response"]
    assert sh["beta_corr_final"] > 0.99  # exact bones follow the body by construction
    g = results["gate"]
    assert g["n_contact"] + g["n_non_contact"] > 0
    cd = results["cross_dataset"]
    assert cd["references"] == 1 and cd["morphostyle"]["foot_skate"] >= 0.0


def test_cli_registered_and_refuses_half_options(capsys, tmp_path):
    from morphostyle.cli import main

    assert main(["eval", "--report", "/nonexistent/x", "--references", "somewhere"]) == 1
    assert "--label-map" in capsys.readouterr().err
    assert main(["eval", "--report", str(tmp_path / "r"), "--ablation", "x"]) == 1
    assert "NAME=FOLDER" in capsys.readouterr().err
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    assert main(["eval", "--report", str(tmp_path / "r"), "--ablations", str(tmp_path / "empty")]) == 1
    assert "no sub-folder with a style.safetensors" in capsys.readouterr().err


def test_leave_content_out_judge_training_is_seeded(cache, built):
    from morphostyle.model.config import SMALL
    from morphostyle.model.eval.judges import JudgeTraining, train_style_judge
    from morphostyle.model.train.data import PairPool, WindowData, load_clips

    torch.set_num_threads(1)
    clips = [c for c in cache.split("train") if c.get("style") and c.get("content")][:6]
    data = WindowData(load_clips(cache, PairPool(built / "pairs"), clips), *cache.stats())
    runs = [train_style_judge(data, SMALL, torch.device("cpu"), JudgeTraining(steps=3, seed=s, progress=False))
            for s in (0, 0, 1)]
    a, b, c = (r.state_dict() for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)  # same seed: bit-identical weights
    assert not all(torch.equal(a[k], c[k]) for k in a)  # another seed: different ones


def test_report_sra_counts_one_hit_per_clip_at_alpha_zero(cache, built):
    """``morphostyle eval --parts sra`` on the shipped weights: at alpha 0 every requested style gets the same
    reconstruction, so B can name at most one requested style per clip; the decoder bone error is measured."""
    from morphostyle.model.eval.parts import report_sra
    from morphostyle.model.train.data import PairPool, WindowData, load_clips

    torch.set_num_threads(1)
    clips = [c for c in cache.split("test") if c.get("style")][:4]
    data = WindowData(load_clips(cache, PairPool(built / "pairs"), clips), *cache.stats())
    r = report_sra(REPO / "model" / "weights", data, alphas=(0.0, 1.0))
    zero, one = r["alpha=0"], r["alpha=1"]
    assert zero["pairs"] == one["pairs"] == 4 * 15 and r["clips"] == 4
    assert round(zero["sra_requested"] * zero["pairs"]) <= 4
    assert 0.0 < zero["bone_mae_decoder_cm"] < 5.0 and 0.0 < one["bone_mae_decoder_cm"] < 5.0
    assert 0.0 <= one["content_accuracy"] <= 1.0
    # The backbone part's own-style measure of the plain reconstruction (the issue's >= 90 % bar) needs no
    # style branch; through the shipped branch's own decoder it must label every clip as the Stylizer's
    # alpha-0 output is labelled.
    from morphostyle.model.checkpoint import load_module
    from morphostyle.model.eval.parts import plain_predictions, report_backbone
    from morphostyle.model.infer.stylizer import Stylizer

    weights = REPO / "model" / "weights"
    st = Stylizer.load(weights)
    model, _ = load_module(weights / "backbone.safetensors", "backbone")
    model.decoder.load_state_dict(st.model.style.tuned.decoder.state_dict())
    model.shape_embed.load_state_dict(st.model.style.tuned.shape_embed.state_dict())
    idx, pred_b, _ = plain_predictions(model, data, weights)
    clf_b, _ = load_module(weights / "style_classifier_b.safetensors", "style_classifier_b")
    outs = st.stylize_windows([data.clips[i].features[:196] for i in idx], [st.presets[STYLES[0]]] * len(idx),
                              [data.clips[i].betas[1] for i in idx], [0.0] * len(idx))
    with torch.no_grad():
        logits = [clf_b(st.normalize(o[: len(o) - len(o) % 4])[None])[0] for o in outs]
    assert pred_b.tolist() == [int(v.argmax()) for v in logits]
    b = report_backbone(weights, data)
    assert b["tuned_decoder"]["plain"]["own_style_b"] == zero["rate_own_style"]
    assert 0.0 <= b["plain"]["own_style_b"] <= 1.0 and b["plain"]["clips"] == 4


def test_parts_mode_of_the_eval_command(capsys, tmp_path, cache, built, shared_data):
    """``morphostyle eval --parts``: its options are refused with the report's, and the sra and bvh parts run
    on the small cache (sra on its few train clips; bvh writes every preset's BVH and reads it back)."""
    from morphostyle.cli import main
    from morphostyle.model.eval.cli import PART_CHOICES
    from morphostyle.model.eval.parts import PARTS

    assert PART_CHOICES == PARTS
    assert main(["eval", "--parts", "sra", "--report", str(tmp_path / "r")]) == 1
    assert "--parts does not take --report" in capsys.readouterr().err
    assert main(["eval", "--report", str(tmp_path / "r"), "--split", "val"]) == 1
    assert "only --parts takes --split" in capsys.readouterr().err
    out = tmp_path / "parts"
    assert main(["eval", "--parts", "sra", "bvh", "--split", "train", "--alphas", "0.5", "--threads", "1",
                 "--cache", str(built / "clips"), "--pairs", str(built / "pairs"), "--data", str(shared_data),
                 "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    sra, bvh = report["sra"], report["bvh"]
    assert sra["split"] == "train" and sra["clips"] == 2 * TRAIN_PER_DATASET and set(sra) >= {"alpha=0.5"}
    assert 0.0 <= sra["alpha=0.5"]["sra_requested"] <= 1.0
    assert bvh["files"] == 2 * len(STYLES) == len(list((out / "bvh").glob("walk_*.bvh")))
    assert bvh["bone_err_max_mm"] < 1.0 and abs(bvh["lowest_foot_cm_range"][0]) < 0.1


def test_lodo_part_needs_weights_trained_without_the_dataset(tmp_path, cache):
    """The leave-dataset-out part refuses weights that saw the dataset, and measures a folder whose style
    branch and classifier B say they were trained without it (here: the shipped ones re-labelled, so the
    measurement path runs; the real ones come from ``train style|aux --exclude-dataset``)."""
    import shutil

    from morphostyle.errors import DataError
    from morphostyle.model.checkpoint import WEIGHTS_DIR, load_module, read_checkpoint, save_checkpoint
    from morphostyle.model.eval.parts import report_lodo

    with pytest.raises(DataError, match="not trained without 'bandai-1'"):
        report_lodo(WEIGHTS_DIR, cache, "bandai-1")
    w = tmp_path / "lodo"
    w.mkdir()
    shutil.copy(WEIGHTS_DIR / "presets.safetensors", w)
    for kind in ("style", "style_classifier_b"):
        src = WEIGHTS_DIR / f"{kind}.safetensors"
        module, ck = load_module(src, kind)
        save_checkpoint(w / src.name, module, ck.config, kind, data_fingerprint=ck.data_fingerprint,
                        extra={**ck.extra, "exclude_dataset": "bandai-1"})
    assert read_checkpoint(w / "style.safetensors").extra["exclude_dataset"] == "bandai-1"
    r = report_lodo(w, cache, "bandai-1")
    assert r["clips"] > 0 and r["pairs"] == r["clips"] * (len(r["styles"]) - 1)
    assert set(r["styles"]) <= set(STYLES) and "happy" not in r["styles"]  # only styles the other datasets have
    assert 0.0 <= r["sra_requested"] <= 1.0 and 0.0 <= r["nearest_preset_accuracy"] <= 1.0
    assert set(r["plain"]) == {"sra_requested", "content_accuracy"}  # the same pairs at alpha 0, for scale
    assert 0.0 <= r["real_own_style_b"] <= 1.0
