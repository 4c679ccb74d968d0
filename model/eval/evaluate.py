"""Evaluation protocol: one saved set of content-style-body triplets, every method on it, every measure.

The **evaluation set** (``model/eval/eval_set.json``, clip ids and preset names only) is drawn once from
the test split with a fixed seed (``draw_eval_set``): a content clip uniformly among the labelled
test clips, a style reference uniformly among the labelled test clips of *another* style and
another content (so copying the reference scores low on content), and a body dealt round-robin
over the presets neutral, thin, heavy, tall, child (so each preset holds a fifth: the per-preset
table). Every method sees exactly these inputs, each cut to its first <= 196 feature rows (one
window, the paper's chunk): MorphoStyle at each alpha of the sweep (the shipped default 0.5 is
the main row; once more with the reference's code replaced by its label's shipped style preset),
plain reconstruction (alpha = 0), style copy (the reference retargeted onto the
body, ``motion.retarget``), the content clip retargeted (no model), and the real clip of the
content in the reference's style where the Bandai grid has one (x*). Generated features are
turned into joints with ``Stylizer.finish`` (exact target bones, on the floor); every method's
joints are then measured the same way, and its features for the judges re-extracted from the
joints as the training pool's were (``extract_features(uniform=False, place=True)``).
Shape measures are taken both on the decoder's own output (positions recovered from its features,
before ``finish`` replaces bone lengths: the model's real shape error) and on the final joints
(exact by construction). The beta-swap subset runs the first ``n_swap`` triplets on six bodies.
``run_evaluation`` returns one nested dict of numbers (``report.write_report`` writes it out).

The parts live beside this driver: ``evalset`` (the set and ``EvalConfig``), ``runner`` (evaluators,
methods' outputs), ``judges`` (the style judges), ``scoring`` (measures per method, per preset, shape
response), ``analysis`` (gate, routing, t-SNE) and ``crossdata`` (BVH style references).
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from morphostyle.errors import DataError
from morphostyle.model.eval import measures as M
from morphostyle.model.eval.analysis import gate_contact, routing_table, style_embeddings, tsne_of
from morphostyle.model.eval.crossdata import cross_dataset
from morphostyle.model.eval.evalset import PRESETS, REPO, EvalConfig, labelled, load_eval_set, set_digest
from morphostyle.model.eval.judges import build_judges
from morphostyle.model.eval.runner import Output, Runner, load_evaluators
from morphostyle.model.eval.scoring import group_scores, score, shape_response
from morphostyle.motion.data.labels import CONTENTS, STYLES


def _shown_path(path: Path) -> str:
    """A checkpoint path as the report shows it: relative to the repository when inside it."""
    path, repo = Path(path).resolve(), REPO.resolve()
    return str(path.relative_to(repo)) if repo in path.parents else str(path)


def backbone_of(folder: Path | str, base: Path | str | None = None) -> Path:
    """The backbone checkpoint a weights folder runs on (``Stylizer.resolve_checkpoint``)."""
    from morphostyle.model.infer.stylizer import Stylizer

    return Stylizer.resolve_checkpoint(folder, "backbone.safetensors", *([base] if base is not None else []))


def real_reference_set(cache, cfg: EvalConfig, limit: int | None = None) -> list[np.ndarray]:
    """The real motion distribution for FID: every labelled test clip's first window on each of its
    pair-pool bodies (the canonical body only if there is no pool)."""
    clips = sorted(labelled(cache.split("test")), key=lambda c: c["clip_id"])[:limit]
    try:
        from morphostyle.model.train.data import PairPool

        pool = PairPool(cfg.pairs)
        return [t[: cfg.window] for c in clips for t in pool.load(c["clip_id"])["targets"]]
    except DataError:
        return [cache.load(c["clip_id"])["features"][: cfg.window] for c in clips]


def run_evaluation(stylizer, cfg: EvalConfig, weights: Path | str, untrained: bool) -> dict:
    """Everything but efficiency: the methods table, per-preset table, shape response, analysis
    (numpy/BLAS limited to ``cfg.threads`` threads, like torch: the machine is shared)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(max(1, cfg.threads)):
        return _run_evaluation(stylizer, cfg, weights, untrained)


def _run_evaluation(stylizer, cfg: EvalConfig, weights: Path | str, untrained: bool) -> dict:
    from morphostyle.model.nets.text_encoder import encode_texts
    from morphostyle.motion.data.dataset import ClipCache
    from morphostyle.motion.data.labels import clip_captions

    t0 = time.time()
    cache = ClipCache(cfg.cache)
    trips = load_eval_set(cfg.set_path, cache)
    if cfg.n_triplets:
        trips = trips[: cfg.n_triplets]
    ev = load_evaluators(stylizer, cache, weights, untrained)
    judges = build_judges(cache, ev, stylizer, cfg)
    runner = Runner(stylizer, cache, trips, cfg)
    quick_limit = 40 if cfg.n_triplets and cfg.n_triplets <= 32 else None
    real_emb = ev.embed(real_reference_set(cache, cfg, quick_limit))
    caps = [clip_captions(cache.by_id[t.content]["content"], None)[0] for t in trips]
    uniq = sorted(set(caps))
    with torch.no_grad():
        text_emb = ev.alignment.encode_text(encode_texts(uniq)).float().numpy()
    text_keys = np.array([uniq.index(c) for c in caps])
    text_emb = text_emb[text_keys]
    targets = [stylizer.body(t.body).skeleton.bone_lengths for t in trips]

    methods: dict[str, list[Output | None]] = {}
    methods["real x* (grid clip, retargeted)"] = runner.retargeted(runner.real_targets(), "real x*")
    methods["content retargeted (no model)"] = runner.retargeted([t.content for t in trips], "content")
    methods["style copy"] = runner.retargeted([t.style for t in trips], "style copy")
    methods["plain reconstruction (alpha=0)"] = runner.morphostyle(0.0)
    for a in cfg.alphas:
        methods[f"MorphoStyle alpha={a:g}"] = runner.morphostyle(a)
    main_key = f"MorphoStyle alpha={cfg.alpha:g}"
    if main_key not in methods:
        methods[main_key] = runner.morphostyle(cfg.alpha)
    if all(STYLES[y] in stylizer.presets for y in runner.style_label):
        methods[f"MorphoStyle alpha={cfg.alpha:g}, style preset"] = runner.morphostyle(
            cfg.alpha, desc="MorphoStyle with presets", preset=True)

    ablation_info: dict = {}
    for name, folder in cfg.ablations:
        from morphostyle.model.config import diff as config_diff
        from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig

        st_a = Stylizer.load(folder, StylizerConfig(device="cpu"), base=weights)
        run_a = Runner(st_a, cache, trips, cfg)
        key = f"ablation: {name} (alpha={cfg.alpha:g})"
        methods[key] = run_a.morphostyle(cfg.alpha, desc=f"ablation {name}")
        emb_a = style_embeddings(st_a, cache, cfg, quick_limit)
        change = [d for d in config_diff(stylizer.model.cfg, st_a.model.cfg) if not d.startswith("name:")]
        backbone = backbone_of(folder, weights)
        ablation_info[name] = {"row": key, "weights": folder, "checkpoint": st_a.checkpoint_id, "change": change,
                               "backbone": _shown_path(backbone),
                               "gate": gate_contact(methods[key], st_a.model.cfg.downsample),
                               "tsne": tsne_of(emb_a, cfg.seed),
                               "offset_ratio": float(np.mean([o.offset_ratio for o in methods[key]]))}

    table, per = {}, {}
    for name, outs in methods.items():
        table[name], per[name] = score(outs, runner, judges, real_emb, text_emb, text_keys, targets, cfg)
    presets = group_scores(per[main_key], methods[main_key], runner, targets, real_emb)
    plain_presets = group_scores(per["plain reconstruction (alpha=0)"], methods["plain reconstruction (alpha=0)"],
                                  runner, targets, real_emb)
    down = stylizer.model.cfg.downsample
    gate = gate_contact(methods[main_key], down)

    # Judges on real test clips (sanity: how hard each judge's task is).
    real_clips = sorted(labelled(cache.split("test")), key=lambda c: c["clip_id"])[:quick_limit]
    real_feats, real_y, real_c, real_ds = [], [], [], []
    from morphostyle.model.train.data import PairPool

    try:
        pool = PairPool(cfg.pairs)
        for c in real_clips:
            for tgt in pool.load(c["clip_id"])["targets"]:
                real_feats.append(tgt[: cfg.window])
                real_y.append(STYLES.index(c["style"]))
                real_c.append(c["content"])
                real_ds.append(c["dataset"])
    except DataError:
        pass
    sanity = {}
    if real_feats:
        lg = judges.style_logits(real_feats, real_c)
        ds = np.array(real_ds)
        for name, v in lg.items():
            sanity[name] = {"all": M.topk_accuracy(v, np.array(real_y))}
            for d in ("bandai-1", "bandai-2"):
                sel = ds == d
                if sel.any():
                    sanity[name][d] = M.topk_accuracy(v[sel], np.array(real_y)[sel])
        c_lg = ev.logits(ev.content, real_feats)
        sanity["content classifier"] = {"all": M.content_accuracy(c_lg, np.array([CONTENTS.index(c) for c in real_c]))}
        sanity["n"] = len(real_feats)

    shape = shape_response(runner, cfg)
    emb = style_embeddings(stylizer, cache, cfg, quick_limit)
    routing = routing_table(emb)
    tsne = tsne_of(emb, cfg.seed)
    results = {
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "eval_set": {"path": str(Path(cfg.set_path).relative_to(REPO)) if Path(cfg.set_path).is_relative_to(REPO)
                     else cfg.set_path, "sha256_12": set_digest(cfg.set_path), "triplets": len(trips),
                     "bodies": {b: int(sum(t.body == b for t in trips)) for b in PRESETS},
                     "styles": {s: int(sum(STYLES[y] == s for y in runner.style_label)) for s in STYLES
                                if any(STYLES[y] == s for y in runner.style_label)}},
        "main": main_key,
        "methods": table,
        "presets": {"morphostyle": presets, "plain": plain_presets},
        "shape_response": shape,
        "gate": gate,
        "injection": {k: float(np.mean([o.offset_ratio for o in v])) for k, v in methods.items()
                      if v and v[0] is not None and v[0].offset_ratio is not None},
        "backbone_file": _shown_path(backbone_of(weights)),
        "ablations": {k: {kk: vv for kk, vv in v.items() if kk != "tsne"}
                      | {"silhouette_cosine": v["tsne"]["silhouette_cosine"]} for k, v in ablation_info.items()},
        "routing": routing,
        "tsne": {"silhouette_cosine": tsne["silhouette_cosine"], "perplexity": tsne["perplexity"],
                 "n": len(tsne["styles"])},
        "judges": judges.info | {"sanity_real_test": sanity, "evaluators": ev.source},
        "real_reference_windows": len(real_emb),
        "routing_k": stylizer.model.cfg.routing.k,
        "embed_dim": int(real_emb.shape[1]),
    }
    if cfg.references:
        results["cross_dataset"] = cross_dataset(runner, judges, cfg, real_emb)
    results["seconds"] = round(time.time() - t0, 1)
    results["_plots"] = {"tsne": tsne, "emb_styles": emb["styles"],
                         "ablation_tsne": {k: v["tsne"] for k, v in ablation_info.items()}}
    return results
