"""Evaluation judges trained here: style classifier B leave-content-out, and a simple-statistics sanity judge.

The shipped style classifier B is trained on every train-split content, so generated motion of a
content it has seen in every style can be recognised from content-specific cues. The
**leave-content-out** judge removes that shortcut: the evaluated contents are grouped into content
families (side and hand variants together, ``content_family``: ``wave-left-hand`` -> ``wave``, so
no mirrored or one-handed twin leaks in), the families are dealt into ``folds`` (seeded), and for
each fold a classifier B of the shipped architecture and seed is trained, with the aux stage's
batches, loss and optimiser (``train_aux.aux_batch``/``aux_loss``), on the train clips of every
*other* family; a triplet is judged by the model of its content's fold. The **simple-statistics**
judge is a logistic regression (scikit-learn, standardised inputs) on per-clip statistics of joint
heights and speeds (``clip_statistics``: mean and std over time of the 22 joint heights and the 22
joint speeds, 88 numbers); it shows how easy a judge can be (it recognises Bandai dataset-2's
styles almost perfectly on a take-based split), and is fitted both on the standard split and
leave-content-out. All training is seeded and runs on the CPU threads given. ``build_judges`` fits
every judge of one evaluation run into a ``Judges`` panel (the trained leave-content-out classifiers
are kept in ``EvalConfig.judge_cache``, named by ``judge_key``, and reloaded when nothing they depend
on changed).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from morphostyle.canonical import FPS
from morphostyle.model.eval.evalset import EvalConfig, labelled
from morphostyle.model.eval.runner import Evaluators
from morphostyle.motion.data.labels import STYLES
from morphostyle.motion.features import RIC, ROOT_Y, VEL
from morphostyle.motion.skeleton import NUM_JOINTS

STREAM = 97  # step-seed stream of the judges (distinct from the aux stage's 1..4)


def content_family(content: str | None) -> str | None:
    """A content label without its side/hand variant: ``walk-turn-left`` -> ``walk-turn``,
    ``raise-up-both-hands`` -> ``raise-up``, ``wave-right-hand`` -> ``wave``."""
    if content is None:
        return None
    for tok in ("-left", "-right", "-both"):
        i = content.find(tok)
        if i > 0:
            return content[:i]
    return content


def assign_folds(families: list[str], folds: int, seed: int) -> dict[str, int]:
    """Deal the sorted distinct families into ``folds`` groups after a seeded shuffle."""
    fam = sorted(set(families))
    order = np.random.default_rng(seed).permutation(len(fam))
    return {fam[i]: int(k % folds) for k, i in enumerate(order)}


# ------------------------------------------------------------------- simple statistics judge

def clip_statistics(raw: np.ndarray) -> np.ndarray:
    """Raw features (N, 263) -> (88,): mean and std over time of the 22 joint heights (root height,
    then the RIC y of joints 1..21, metres) and of the 22 joint speeds (|local velocity| * fps, m/s)."""
    raw = np.asarray(raw, np.float64)
    heights = np.concatenate([raw[:, ROOT_Y], raw[:, RIC].reshape(len(raw), NUM_JOINTS - 1, 3)[..., 1]], axis=1)
    speeds = np.linalg.norm(raw[:, VEL].reshape(len(raw), NUM_JOINTS, 3), axis=-1) * FPS  # (N, 22)
    return np.concatenate([heights.mean(0), heights.std(0), speeds.mean(0), speeds.std(0)])


class StatsJudge:
    """Logistic regression on ``clip_statistics`` (standardised); ``logits`` gives decision scores
    over all ``num_classes`` labels (labels never seen in training get -inf)."""

    def __init__(self, num_classes: int, c: float = 1.0, max_iter: int = 3000) -> None:
        self.num_classes = num_classes
        self.c = c
        self.max_iter = max_iter
        self.model = None

    def fit(self, stats: np.ndarray, labels: np.ndarray) -> StatsJudge:
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        self.model = make_pipeline(StandardScaler(), LogisticRegression(C=self.c, max_iter=self.max_iter))
        self.model.fit(np.asarray(stats), np.asarray(labels))
        return self

    def logits(self, stats: np.ndarray) -> np.ndarray:
        scores = self.model.decision_function(np.asarray(stats))  # (N, C_seen) or (N,) for 2 classes
        classes = self.model.classes_
        if scores.ndim == 1:
            scores = np.stack([-scores, scores], axis=1)
        out = np.full((len(scores), self.num_classes), -np.inf)
        out[:, classes] = scores
        return out


# ---------------------------------------------------------------- leave-content-out classifier B

@dataclass(frozen=True)
class JudgeTraining:
    steps: int = 1500  # the aux stage's default for classifier B in the small configuration
    seed: int = 0
    lr_mult: float = 3.0  # classifiers train at 3x the aux lr (as train_aux)
    progress: bool = True


def train_style_judge(data, cfg, device: torch.device, settings: JudgeTraining = JudgeTraining(),
                      desc: str = "classifier B") -> nn.Module:
    """A fresh style classifier B (``cfg.style_clf_b``) trained on ``data`` (a ``WindowData``) with the
    aux stage's batches and loss; returns it in eval mode."""
    from tqdm import tqdm

    from morphostyle.model.checkpoint import build_module
    from morphostyle.model.train.aux import aux_batch, aux_loss
    from morphostyle.model.train.common import seed_step
    from morphostyle.model.train.data import step_rng
    from morphostyle.model.train.optim import build_optimizer, clip_gradients, set_lr

    steps = max(1, settings.steps)
    ocfg = replace(cfg.aux_optim, lr=cfg.aux_optim.lr * settings.lr_mult,
                   warmup_steps=min(cfg.aux_optim.warmup_steps, max(1, steps // 10)))
    torch.manual_seed(settings.seed)
    model = build_module("style_classifier_b", cfg).to(device)
    opt = build_optimizer({"all": model.parameters()}, ocfg)
    empty = torch.zeros(1, 384, device=device)
    for step in tqdm(range(steps), desc=desc, unit="step", disable=not settings.progress, leave=False):
        model.train()
        seed_step(settings.seed, step, STREAM)
        b = aux_batch("style_classifier_b", data, step_rng(settings.seed, step, STREAM), ocfg.batch_size)
        set_lr(opt, step, ocfg, steps)
        opt.zero_grad(set_to_none=True)
        loss, _ = aux_loss("style_classifier_b", model, b, empty, device)
        loss.backward()
        clip_gradients(model.parameters(), ocfg.grad_clip)
        opt.step()
    return model.eval()


# ------------------------------------------------------------------------ the panel of judges

@dataclass
class Judges:
    """Style judges applied to features: name -> callable(list of feats, fold per item) -> logits (N, C)."""

    evaluators: Evaluators
    lco: dict[int, torch.nn.Module]  # fold -> classifier B trained without that fold's content families
    stats_std: object  # StatsJudge on the standard split
    stats_lco: dict[int, object]  # fold -> StatsJudge without that fold's families
    folds: dict[str, int]  # content family -> fold
    info: dict

    def fold_of(self, content: str | None) -> int:
        return self.folds.get(content_family(content), -1)

    def style_logits(self, feats: list[np.ndarray], contents: list[str]) -> dict[str, np.ndarray]:
        ev = self.evaluators
        n = len(STYLES)
        out = {"B": ev.logits(ev.clf_b, feats), "A": ev.logits(ev.clf_a, feats)}
        folds = [self.fold_of(c) for c in contents]
        lco = np.full((len(feats), n), -np.inf)
        stats = np.stack([clip_statistics(f) for f in feats])
        slco = np.full((len(feats), n), -np.inf)
        for k in set(folds):
            idx = [i for i, f in enumerate(folds) if f == k]
            if k in self.lco:
                lco[idx] = ev.logits(self.lco[k], [feats[i] for i in idx])
                slco[idx] = self.stats_lco[k].logits(stats[idx])
        out["B-LCO"], out["LR"], out["LR-LCO"] = lco, self.stats_std.logits(stats), slco
        return out


def judge_key(model_cfg, cfg: EvalConfig, held: list[str], clip_ids: list[str], cache) -> str:
    """16 hex digits naming a leave-content-out judge: what shapes its weights (architecture, optimiser,
    steps, seed, held-out families, its training clips and their data)."""
    from morphostyle.model.config import to_dict

    parts = [json.dumps(to_dict(model_cfg.style_clf_b), sort_keys=True), json.dumps(to_dict(model_cfg.aux_optim),
             sort_keys=True), str(model_cfg.num_styles), str(cfg.lco_steps), str(cfg.seed), ",".join(held),
             ",".join(sorted(clip_ids)), ",".join(f"{cache.by_id[c].get('fingerprint', '')}" for c in sorted(clip_ids))]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]


def build_judges(cache, evaluators: Evaluators, stylizer, cfg: EvalConfig) -> Judges:
    """Fit the simple-statistics judges and train the leave-content-out classifiers B on the train split."""
    from tqdm import tqdm

    from morphostyle.model.checkpoint import load_module, save_checkpoint
    from morphostyle.model.train.data import PairPool, WindowData, load_clips

    t0 = time.time()
    train = sorted(labelled(cache.split("train")), key=lambda c: c["clip_id"])
    if cfg.judge_clip_limit:
        by_ds: dict[str, list[dict]] = {}
        for c in train:
            by_ds.setdefault(c["dataset"], []).append(c)
        rng = np.random.default_rng(cfg.seed)
        train = [c for v in by_ds.values() for c in
                 [v[i] for i in sorted(rng.choice(len(v), min(len(v), cfg.judge_clip_limit), replace=False))]]
    test_families = [content_family(c["content"]) for c in labelled(cache.split("test"))]
    folds = assign_folds(test_families, cfg.lco_folds, cfg.seed)
    pool = PairPool(cfg.pairs)
    clips = load_clips(cache, pool, train, progress=cfg.progress)
    data_all = WindowData(clips, evaluators.mean, evaluators.std)
    # Simple statistics of every train clip's first window on every pool body.
    rows, labels, fams = [], [], []
    for c in tqdm(clips, desc="clip statistics", unit="clip", disable=not cfg.progress, leave=False):
        for tgt in c.targets:
            rows.append(clip_statistics(tgt[: cfg.window]))
            labels.append(STYLES.index(c.clip["style"]))
            fams.append(content_family(c.clip["content"]))
    rows_a, labels_a, fams_a = np.stack(rows), np.array(labels), np.array(fams)
    stats_std = StatsJudge(len(STYLES)).fit(rows_a, labels_a)
    lco, stats_lco, sizes = {}, {}, {}
    cfg_model = stylizer.model.cfg
    for k in tqdm(range(cfg.lco_folds), desc="leave-content-out judges", unit="fold", disable=not cfg.progress):
        held = {f for f, v in folds.items() if v == k}
        keep = [c for c in clips if content_family(c.clip["content"]) not in held]
        sizes[k] = {"held_out_families": sorted(held), "train_clips": len(keep)}
        mask = ~np.isin(fams_a, list(held))
        stats_lco[k] = StatsJudge(len(STYLES)).fit(rows_a[mask], labels_a[mask])
        key = judge_key(cfg_model, cfg, sorted(held), [c.clip["clip_id"] for c in keep], cache)
        path = Path(cfg.judge_cache) / f"style_classifier_b-lco-{key}.safetensors"
        if cfg.judge_cache and path.is_file():
            lco[k] = load_module(path, "style_classifier_b")[0]
            sizes[k]["cached"] = True
            continue
        lco[k] = train_style_judge(WindowData(keep, evaluators.mean, evaluators.std), cfg_model, torch.device("cpu"),
                                   JudgeTraining(steps=cfg.lco_steps, seed=cfg.seed, progress=cfg.progress),
                                   desc=f"classifier B, fold {k}")
        if cfg.judge_cache:
            save_checkpoint(path, lco[k], cfg_model, "style_classifier_b", extra={
                "leave_content_out": sorted(held), "steps": cfg.lco_steps, "seed": cfg.seed, "key": key})
    del data_all
    info = {"folds": sizes, "train_clips": len(clips), "lco_steps": cfg.lco_steps, "stats_rows": len(rows_a),
            "seconds": round(time.time() - t0, 1)}
    return Judges(evaluators, lco, stats_std, stats_lco, folds, info)
