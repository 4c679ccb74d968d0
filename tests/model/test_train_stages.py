"""Every training stage on a handful of real clips with a tiny configuration: the loss decreases,
a resumed run continues bit-exactly, the same seed gives the same weights, style training leaves the
frozen networks bit-identical, and the style pairs follow the stated rule (x* = x_c when styles match)."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from train_tiny import TINY, losses, same, settings, state  # the tiny config and run helpers (tiny_data: conftest)

from morphostyle.model.checkpoint import read_checkpoint
from morphostyle.model.config import get_config


@pytest.fixture(scope="module")
def backbone_run(tiny_data):
    from morphostyle.model.train.backbone import train_backbone

    s = settings(tiny_data, "backbone", "bb", steps=30)
    train_backbone(s, model_config=TINY)
    return s.run_dir


def test_backbone_loss_decreases(tiny_data, backbone_run):
    from morphostyle.model.checkpoint import load_module
    from morphostyle.model.train.backbone import build_backbone, evaluate_backbone
    from morphostyle.model.train.data import PairPool, WindowData, load_clips
    from morphostyle.motion.data.dataset import ClipCache

    assert len(losses(backbone_run)) == 30
    cache = ClipCache(tiny_data / "clips")
    data = WindowData(load_clips(cache, PairPool(tiny_data / "pairs"), cache.split("train")), *cache.stats())
    untrained = build_backbone(TINY)
    untrained.set_normalization(torch.from_numpy(data.mean), torch.from_numpy(data.std))
    trained, _ = load_module(backbone_run / "backbone.safetensors", "backbone")
    cpu = torch.device("cpu")
    before, after = evaluate_backbone(untrained, data, cpu), evaluate_backbone(trained, data, cpu)
    assert after["rec_l1"] < 0.95 * before["rec_l1"]
    ck = read_checkpoint(backbone_run / "backbone.safetensors")
    assert ck.config.name == "tiny" and "mpjpe_root_mm" in ck.metrics["val"] and ck.data_fingerprint


def test_backbone_resume_is_bit_exact_and_seeded_runs_are_identical(tiny_data):
    from morphostyle.model.train.backbone import train_backbone

    full = settings(tiny_data, "backbone", "full")
    train_backbone(full, model_config=TINY)
    again = settings(tiny_data, "backbone", "again")
    train_backbone(again, model_config=TINY)
    assert same(state(full.run_dir / "backbone.safetensors"), state(again.run_dir / "backbone.safetensors"))
    cut = settings(tiny_data, "backbone", "cut", stop_after=3)
    assert train_backbone(cut, model_config=TINY) == {"stopped_at": 3}
    assert not (cut.run_dir / "backbone.safetensors").exists()
    train_backbone(replace(cut, stop_after=0), resume=True, model_config=TINY)
    assert same(state(full.run_dir / "backbone.safetensors"), state(cut.run_dir / "backbone.safetensors"))
    assert losses(full.run_dir) == losses(cut.run_dir)
    other = settings(tiny_data, "backbone", "other", seed=1)
    train_backbone(other, model_config=TINY)
    assert not same(state(full.run_dir / "backbone.safetensors"), state(other.run_dir / "backbone.safetensors"))


@pytest.fixture(scope="module")
def aux_run(tiny_data):
    from morphostyle.model.train.aux import train_aux

    s = settings(tiny_data, "aux", "aux", steps=25)
    metrics = train_aux(s, model_config=TINY)
    return s.run_dir, metrics


def test_backbone_warm_restart_starts_from_the_given_weights(tiny_data, backbone_run):
    """--init: the new run starts from the finished run's weights (one step at a negligible rate stays on them, a
    fresh model does not), a cut warm restart resumes bit-exactly, the checkpoint names its source, and a
    checkpoint of another configuration is refused before anything is written."""
    from morphostyle.errors import ConfigError
    from morphostyle.model.train.backbone import train_backbone

    src = backbone_run / "backbone.safetensors"
    base = state(src)
    dist = lambda a: sum(float((a[k].float() - base[k].float()).abs().sum()) for k in base)  # noqa: E731
    probe = settings(tiny_data, "backbone", "probe", steps=4, lr=1e-9, init=str(src))  # one step that barely moves
    train_backbone(replace(probe, stop_after=1), model_config=TINY)
    fresh = settings(tiny_data, "backbone", "fresh", steps=4, lr=1e-9)
    train_backbone(replace(fresh, stop_after=1), model_config=TINY)
    assert dist(state(probe.run_dir / "last" / "backbone.safetensors")) < 1e-3
    assert dist(state(fresh.run_dir / "last" / "backbone.safetensors")) > 1.0
    warm = settings(tiny_data, "backbone", "warm", steps=4, init=str(src))
    train_backbone(replace(warm, stop_after=2), model_config=TINY)
    train_backbone(replace(warm, stop_after=0), resume=True, model_config=TINY)  # a cut warm restart resumes
    once = settings(tiny_data, "backbone", "once", steps=4, init=str(src))
    train_backbone(once, model_config=TINY)
    assert same(state(warm.run_dir / "backbone.safetensors"), state(once.run_dir / "backbone.safetensors"))
    assert not same(state(warm.run_dir / "backbone.safetensors"), base)
    ck = read_checkpoint(warm.run_dir / "backbone.safetensors")
    assert ck.extra["init"]["path"] == str(src) and len(ck.extra["init"]["sha256"]) == 12
    with pytest.raises(ConfigError):
        train_backbone(settings(tiny_data, "backbone", "bad", init=str(src)), model_config=get_config("small"))
    assert not (tiny_data / "bad" / "backbone.safetensors").exists()


def test_init_is_refused_for_the_other_stages(capsys):
    from morphostyle.cli import main

    assert main(["train", "style", "--init", "model/weights/backbone.safetensors", "--steps", "1"]) != 0
    err = capsys.readouterr().err
    assert "--init applies to the backbone stage only" in err and "Traceback" not in err


def test_aux_models_train_and_report(aux_run):
    run_dir, metrics = aux_run
    for kind in ("alignment", "style_classifier_a", "style_classifier_b", "content_classifier"):
        ls = losses(run_dir / kind)
        assert len(ls) == 25 and np.mean(ls[-5:]) < np.mean(ls[:5]), kind
        assert (run_dir / f"{kind}.safetensors").is_file()
    assert 0.0 <= metrics["style_classifier_b"]["test"]["accuracy"] <= 1.0
    assert set(metrics["alignment"]["test"]) >= {"R@1", "R@3"}


def test_aux_resume_is_bit_exact(tiny_data, aux_run):
    from morphostyle.model.train.aux import train_aux

    run_dir, _ = aux_run
    cut = settings(tiny_data, "aux", "aux_cut", steps=25, stop_after=10)
    train_aux(cut, kinds=("style_classifier_b",), model_config=TINY)
    train_aux(replace(cut, stop_after=0), resume=True, kinds=("style_classifier_b",), model_config=TINY)
    name = "style_classifier_b.safetensors"
    assert same(state(run_dir / name), state(cut.run_dir / name))


@pytest.fixture(scope="module")
def weights_dir(tiny_data, backbone_run, aux_run):
    w = tiny_data / "weights"
    w.mkdir(exist_ok=True)
    (w / "backbone.safetensors").write_bytes((backbone_run / "backbone.safetensors").read_bytes())
    for kind in ("alignment", "style_classifier_a", "style_classifier_b", "content_classifier"):
        (w / f"{kind}.safetensors").write_bytes((aux_run[0] / f"{kind}.safetensors").read_bytes())
    return w


def style_setup(tiny_data, weights_dir):
    from morphostyle.model.train.data import PairPool, WindowData, caption_embeddings, load_clips
    from morphostyle.model.train.style import StylePairs, load_frozen, shared_captions
    from morphostyle.motion.data.dataset import ClipCache

    cache, pool = ClipCache(tiny_data / "clips"), PairPool(tiny_data / "pairs")
    data = {"train": WindowData(load_clips(cache, pool, cache.split("train")), *cache.stats())}
    caps = shared_captions(data)
    emb = torch.from_numpy(caption_embeddings(caps))
    model, clf_a, content = load_frozen(weights_dir, TINY, torch.device("cpu"))
    return StylePairs(data["train"]), emb, model, clf_a, content


def test_style_pairs_follow_the_rule(tiny_data, weights_dir):
    from morphostyle.model.train.data import step_rng

    pairs, *_ = style_setup(tiny_data, weights_dir)
    b = pairs.sample(step_rng(0, 0), 16, 32)
    assert b["x_c"].shape == (16, 32, 263) and b["x_s"].shape == (16, 32, 263)
    unlabelled = b["content_label"] < 0
    assert unlabelled.sum() == 8 and not b["has_target"][unlabelled].any()  # CMU half: no x*
    d = pairs.data
    style_names = [c.clip["style"] for c in d.clips]
    for i_c in pairs.bandai:
        y = d.style[i_c]
        assert pairs.target_clip(int(i_c), int(y), step_rng(0, 1)) == i_c  # same style -> x_c itself
        for j, name in enumerate(style_names):
            if name and d.clips[j].clip["content"] == d.clips[i_c].clip["content"] and j != i_c:
                assert pairs.match(int(i_c), j).shape == (len(d.clips[i_c].features),)


def test_style_step_leaves_frozen_networks_bit_identical(tiny_data, weights_dir):
    from morphostyle.model.train.data import step_rng
    from morphostyle.model.train.style import to_batch
    from morphostyle.model.train.style_step import StyleTrainer

    pairs, emb, model, clf_a, content = style_setup(tiny_data, weights_dir)
    frozen = {n: {k: v.clone() for k, v in m.state_dict().items()}
              for n, m in {"backbone": model.backbone, "alignment": model.alignment, "a": clf_a, "c": content}.items()}
    style_before = {k: v.clone() for k, v in model.style.state_dict().items()}
    trainer = StyleTrainer(model, clf_a, content, total_steps=4)
    for step in range(2):
        trainer.step(to_batch(pairs.sample(step_rng(0, step), 8, 32), emb, torch.device("cpu")))
    mods = {"backbone": model.backbone, "alignment": model.alignment, "a": clf_a, "c": content}
    for n, m in mods.items():
        assert same(frozen[n], m.state_dict()), n
    assert not same(style_before, model.style.state_dict())


def test_style_stage_trains_resumes_and_writes_presets(tiny_data, weights_dir):
    from safetensors.numpy import load_file

    from morphostyle.model.train.style import train_style

    s = settings(tiny_data, "style", "style", steps=12, weights=str(weights_dir), lr=2e-3)
    train_style(s, model_config=TINY)
    ls = losses(s.run_dir, "total")
    assert len(ls) == 12 and np.mean(ls[-4:]) < np.mean(ls[:4])
    # --lr reaches the optimiser (it once was ignored by this stage): the logged rates peak at it
    lrs = losses(s.run_dir, "lr")
    assert TINY.style_optim.lr != 2e-3 and max(lrs) == pytest.approx(2e-3, rel=0.05)
    presets = load_file(str(s.run_dir / "presets.safetensors"))
    assert presets["__mean__"].shape == (263,) and presets["active"].shape == (16,)
    cut = replace(s, out=str(tiny_data / "style_cut"), stop_after=5)
    train_style(cut, model_config=TINY)
    train_style(replace(cut, stop_after=0), resume=True, model_config=TINY)
    assert same(state(s.run_dir / "style.safetensors"), state(cut.run_dir / "style.safetensors"))


def test_the_paper_configuration_trains_too(tiny_data):
    """The `paper` sizes (width 512, ...) go through the same trainers: two backbone steps and two
    alignment steps on CPU with finite, logged losses and a checkpoint that loads."""
    from morphostyle.model.checkpoint import load_module
    from morphostyle.model.train.aux import train_aux
    from morphostyle.model.train.backbone import train_backbone

    paper = get_config("paper")
    s = settings(tiny_data, "backbone", "paper-backbone", config="paper", steps=2, batch=2, window=16)
    train_backbone(s, model_config=paper)
    got = losses(tiny_data / "paper-backbone")
    assert len(got) == 2 and all(np.isfinite(got))
    module, ck = load_module(tiny_data / "paper-backbone" / "backbone.safetensors", "backbone", paper)
    assert ck.config.backbone.width == 512
    a = settings(tiny_data, "aux", "paper-aux", config="paper", steps=2, batch=2, window=16)
    train_aux(a, kinds=("alignment",), model_config=paper)
    assert (tiny_data / "paper-aux" / "alignment.safetensors").is_file()


def test_leave_dataset_out_and_aux_kinds(tiny_data, weights_dir):
    """``--exclude-dataset``: the stage's clips hold none of that dataset (a name that is not in the cache is
    a clear error); ``--kinds``: the aux stage trains only the models named (an unknown name is an error)."""
    from morphostyle.errors import ConfigError, DataError
    from morphostyle.model.train.aux import train_aux
    from morphostyle.model.train.common import split_clips
    from morphostyle.motion.data.dataset import ClipCache

    cache = ClipCache(tiny_data / "clips")
    everything = split_clips(cache, "train", 0)
    datasets = {c["dataset"] for c in everything}
    assert len(datasets) > 1
    left_out = sorted(datasets)[0]
    kept = split_clips(cache, "train", 0, left_out)
    assert kept and {c["dataset"] for c in kept} == datasets - {left_out}
    with pytest.raises(DataError, match="no such dataset"):
        split_clips(cache, "train", 0, "bandai-9")
    s = settings(tiny_data, "aux", "aux-b", steps=2, exclude_dataset=left_out, kinds="style_classifier_b")
    train_aux(s, model_config=TINY)
    assert sorted(p.name for p in s.run_dir.glob("*.safetensors")) == ["style_classifier_b.safetensors"]
    assert read_checkpoint(s.run_dir / "style_classifier_b.safetensors").extra["exclude_dataset"] == left_out
    with pytest.raises(ConfigError, match="unknown model"):
        train_aux(replace(s, kinds="style_classifier_c"), model_config=TINY)


def test_style_pairs_augmentations_keep_the_style(tiny_data):
    """``augment``: a mirrored reference is a window of the clip's mirror (never when its caption names a
    side), a sped-up one is the clip replayed (``speed_features``); mirrored content rows carry the mirrored
    content label; without augmentation nothing is mirrored or resampled."""
    from morphostyle.model.config import AugmentConfig
    from morphostyle.model.train.data import PairPool, WindowData, load_clips
    from morphostyle.model.train.style import StylePairs
    from morphostyle.motion.data.dataset import ClipCache

    cache = ClipCache(tiny_data / "clips")
    data = WindowData(load_clips(cache, PairPool(tiny_data / "pairs"), list(cache.clips)), *cache.stats())
    rs = next(c for c in data.clips if c.clip.get("style"))
    L = 16

    def windows_of(arr: np.ndarray) -> set[bytes]:
        return {np.ascontiguousarray(arr[a : a + L]).tobytes() for a in range(len(arr) - L + 1)}

    plain, mirror = windows_of(rs.features), windows_of(rs.mirror)
    off = StylePairs(data)
    on = StylePairs(data, AugmentConfig(mirror_p=1.0))
    for seed in range(5):
        assert off.reference(rs, [], L, np.random.default_rng(seed))[0].tobytes() in plain
        assert on.reference(rs, [], L, np.random.default_rng(seed))[0].tobytes() in mirror
    if data.captions:  # a caption naming a side keeps the reference as it is
        on.sided[:] = True
        x, cap = on.reference(rs, [0], L, np.random.default_rng(0))
        assert cap == 0 and x.tobytes() in plain
    fast = StylePairs(data, AugmentConfig(ref_speed=0.1))
    x, _ = fast.reference(rs, [], L, np.random.default_rng(1))
    assert x.shape == (L, 263) and np.isfinite(x).all() and x.tobytes() not in plain
    # content rows: with mirror_p 1 every labelled row's content label is the mirrored one
    b = on.sample(np.random.default_rng(0), 8, L)
    mirrored_labels = set(data.mirror_content[data.content >= 0].tolist())
    assert set(b["content_label"][b["content_label"] >= 0].tolist()) <= mirrored_labels
    assert b["x_c"].shape == (8, L, 263)


def test_foot_and_root_terms_join_the_total_only_when_weighted(tiny_data, weights_dir):
    """loss.w_foot and loss.w_root = 0 (the defaults): no such term, the total as before; > 0: the total grows
    by exactly the weight x the logged term, on the same batch."""
    from dataclasses import replace

    from morphostyle.model.train.data import step_rng
    from morphostyle.model.train.style import to_batch
    from morphostyle.model.train.style_step import StyleTrainer

    pairs, emb, model, clf_a, content = style_setup(tiny_data, weights_dir)
    batch = to_batch(pairs.sample(step_rng(0, 0), 8, 32), emb, torch.device("cpu"))
    trainer = StyleTrainer(model, clf_a, content, total_steps=4)
    g = torch.Generator().manual_seed(0)
    total0, terms0 = trainer.loss_terms(batch, 1.0, g)
    assert "foot" not in terms0
    model.cfg = replace(model.cfg, loss=replace(model.cfg.loss, w_foot=2.0))
    trainer.cfg = model.cfg
    total1, terms1 = trainer.loss_terms(batch, 1.0, torch.Generator().manual_seed(0))
    foot = float(terms1["foot"].detach())
    assert foot > 0
    assert abs(float((total1 - total0).detach()) - 2.0 * foot) < 1e-4
    assert "root" not in terms1
    model.cfg = replace(model.cfg, loss=replace(model.cfg.loss, w_foot=0.0, w_root=3.0))  # the same for L_root
    trainer.cfg = model.cfg
    total2, terms2 = trainer.loss_terms(batch, 1.0, torch.Generator().manual_seed(0))
    root = float(terms2["root"].detach())
    assert root > 0 and "foot" not in terms2
    assert abs(float((total2 - total0).detach()) - 3.0 * root) < 1e-4
