"""Style stage: the MorphoStyle style branch on style pairs, frozen backbone and auxiliaries.

How a batch is formed (``StylePairs``; ``data.py`` states the rule): half the rows take their
content from the labelled Bandai clips, half from CMU (the paper mixes its labelled style data and
its unlabelled content data 1:1); every row's reference is a labelled train clip whose style y is
drawn uniformly over the styles, then the clip uniformly among that style's clips, with one of its
captions. For a Bandai content clip (dataset d, content c, style a): x* is a clip of (d, c, y), the
same take number preferred, time-aligned to the whole content clip by DTW on phase-invariant
features and cropped with it; x* = the content clip itself when y == a; the body is one of the pool
bodies the two clips share (same body group), else the neutral one. x_plain is the content clip on
that body (target of rows whose style was dropped to the null token). CMU rows (and Bandai rows
with no (d, c, y) clip) have no x* and train only the label and shape terms. The content clip, the
target and the reference are windows of ``--window`` rows (64 by default; evaluation uses 196).
Augmentations (``augment`` in the config, off by default): the content clip with its targets is
mirrored with probability ``mirror_p`` (its content label mirrored, the style kept), the reference
independently (not when its caption names a side), and the reference plays at a random speed within
``1 +- ref_speed``. The frozen models come from ``--weights`` (default
``model/weights``): backbone, alignment, style classifier A (guidance) and the content classifier.
After training, ``compute_presets`` writes one style code per style label (the mean fused code of
that label's train references with their captions) and the feature Mean/Std to presets.safetensors.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch

from morphostyle.errors import DataError
from morphostyle.model.checkpoint import WEIGHTS_DIR, load_module, save_checkpoint
from morphostyle.model.config import AugmentConfig, ModelConfig, get_config
from morphostyle.model.nets.generator import MorphoStyle
from morphostyle.model.train.common import (
    CAPTIONS_CACHE,
    Run,
    TrainSettings,
    init_distributed,
    open_data,
    seed_step,
    split_clips,
    stage_optim,
)
from morphostyle.model.train.data import (
    EVAL_WINDOW,
    ClipArrays,
    WindowData,
    body_group,
    caption_embeddings,
    crop,
    dtw_path,
    load_clips,
    phase_features,
    step_rng,
    style_grid,
    take_number,
)
from morphostyle.model.train.style_step import StyleBatch, StyleTrainer
from morphostyle.motion.data.labels import STYLES
from morphostyle.motion.features import speed_features

DEFAULT_STEPS = {"small": 1500, "paper": 30_000}
WEIGHTS = WEIGHTS_DIR


class StylePairs:
    """Style-stage batches over one split's clips (see the module docstring)."""

    def __init__(self, data: WindowData, augment: AugmentConfig | None = None) -> None:
        self.data = data
        self.augment = augment or AugmentConfig()  # off unless given (validation batches never augment)
        # a reference whose caption names a side is never mirrored (the caption would then be wrong)
        self.sided = np.array([bool(re.search(r"\b(left|right)\b", t, re.I)) for t in data.captions], bool)
        clips = [c.clip for c in data.clips]
        self.grid = style_grid(clips)
        self.refs_by_style = {y: [i for i, c in enumerate(clips) if c.get("style") == STYLES[y]]
                              for y in range(len(STYLES))}
        self.ref_styles = [y for y, v in self.refs_by_style.items() if v]
        self.bandai = np.array([i for i, c in enumerate(clips) if c.get("content") and c.get("style")])
        self.unlabelled = np.array([i for i, c in enumerate(clips) if c["dataset"] == "cmu"])
        self._phase: dict[int, np.ndarray] = {}
        self._dtw: dict[tuple[int, int], np.ndarray] = {}

    def match(self, i: int, j: int) -> np.ndarray:
        """Rows of clip j aligned to each row of clip i (DTW, cached)."""
        if (i, j) not in self._dtw:
            for k in (i, j):
                if k not in self._phase:
                    self._phase[k] = phase_features(self.data.clips[k].features)
            self._dtw[(i, j)] = dtw_path(self._phase[i], self._phase[j])
        return self._dtw[(i, j)]

    def target_clip(self, i_c: int, y: int, rng: np.random.Generator) -> int | None:
        c = self.data.clips[i_c].clip
        if c.get("style") == STYLES[y]:
            return i_c
        cands = self.grid.get((c["dataset"], c["content"], STYLES[y]), [])
        if not cands:
            return None
        same = [j for j in cands if take_number(self.data.clips[j].clip) == take_number(c)]
        pick = same or cands
        return int(pick[int(rng.integers(0, len(pick)))])

    def _weights(self, idx: np.ndarray) -> np.ndarray:
        w = self.data.lengths[idx].astype(np.float64)
        return w / w.sum()

    def reference(self, rs: ClipArrays, caps: list[int], length: int, rng: np.random.Generator
                  ) -> tuple[np.ndarray, int]:
        """A reference window (length, 263) of clip ``rs`` and one of its captions (-1: none): played at a
        speed in [1 - ``ref_speed``, 1 + ``ref_speed``] and mirrored with ``augment.mirror_p`` unless the
        caption names a side. Without augmentation the draws are the ones the stage always made."""
        aug = self.augment
        speed = float(rng.uniform(1.0 - aug.ref_speed, 1.0 + aug.ref_speed)) if aug.ref_speed > 0 else 1.0
        need = length if speed == 1.0 else int(np.ceil(length * speed)) + 2  # source rows for ``length`` at speed
        s0 = int(rng.integers(0, max(len(rs.features) - need, 0) + 1))
        cap = int(caps[int(rng.integers(0, len(caps)))]) if caps else -1
        mirrored = aug.mirror_p > 0 and bool(rng.random() < aug.mirror_p) and not (cap >= 0 and self.sided[cap])
        win = (rs.mirror if mirrored else rs.features)[s0 : s0 + need]  # (<= need, 263)
        if speed != 1.0 and len(win) >= 3:
            win = speed_features(win, speed)
        return crop(win, 0, length)[0], cap

    def sample(self, rng: np.random.Generator, batch: int, length: int, ref_length: int | None = None) -> dict:
        d = self.data
        aug = self.augment
        ref_length = ref_length or length
        n_unl = batch // 2 if len(self.unlabelled) else 0
        content = np.concatenate([rng.choice(self.bandai, batch - n_unl, p=self._weights(self.bandai)),
                                  rng.choice(self.unlabelled, n_unl, p=self._weights(self.unlabelled))
                                  if n_unl else np.zeros(0, np.int64)])
        rows = {k: [] for k in ("x_c", "x_s", "x_target", "x_plain", "beta", "bone_target", "bone_neutral",
                                "has_target", "style_label", "content_label", "caption")}
        for i_c in content:
            i_c = int(i_c)
            y = self.ref_styles[int(rng.integers(0, len(self.ref_styles)))]
            refs = self.refs_by_style[y]
            i_s = refs[int(rng.integers(0, len(refs)))]
            cc = d.clips[i_c]
            j = self.target_clip(i_c, y, rng) if d.content[i_c] >= 0 else None
            shared = j is not None and body_group(d.clips[j].clip) == body_group(cc.clip)
            k = int(rng.integers(0, len(cc.betas))) if (j is None or shared) else 0
            start = int(rng.integers(0, max(len(cc.features) - length, 0) + 1))
            mc = aug.mirror_p > 0 and bool(rng.random() < aug.mirror_p)  # no draw when off: same batches as before
            targets = cc.mirror_targets if mc else cc.targets
            rows["x_c"].append(crop(cc.mirror if mc else cc.features, start, length)[0])
            rows["x_plain"].append(crop(targets[k], start, length)[0])
            if j is None:
                rows["x_target"].append(rows["x_plain"][-1])
                rows["has_target"].append(False)
            else:  # mirroring is per frame: the DTW rows of the unmirrored clips hold
                tc = d.clips[j]
                tgt = (tc.mirror_targets if mc else tc.targets)[k] if j != i_c else targets[k]
                warped = tgt if j == i_c else tgt[self.match(i_c, j)]
                rows["x_target"].append(crop(warped, start, length)[0])
                rows["has_target"].append(True)
            x_s, cap = self.reference(d.clips[i_s], d.clip_captions[i_s], ref_length, rng)
            rows["x_s"].append(x_s)
            rows["beta"].append(cc.betas[k])
            rows["bone_target"].append(cc.bones[k, 1:])
            rows["bone_neutral"].append(cc.bones[0, 1:])
            rows["style_label"].append(y)
            rows["content_label"].append(int(d.mirror_content[i_c] if mc else d.content[i_c]))
            rows["caption"].append(cap)
        out = {k: np.stack(v) if k not in ("has_target", "style_label", "content_label", "caption") else np.array(v)
               for k, v in rows.items()}
        for k in ("x_c", "x_s", "x_target", "x_plain"):
            out[k] = d.normalize(out[k])
        return out


def to_batch(arrs: dict, cap_emb: torch.Tensor, device: torch.device) -> StyleBatch:
    t = {k: torch.from_numpy(np.asarray(v)) for k, v in arrs.items()}
    cap = t["caption"]
    has_cap = cap >= 0
    emb = cap_emb[cap.clamp_min(0)].clone()
    return StyleBatch(
        x_c=t["x_c"], x_s=t["x_s"], beta=t["beta"].float(), style_label=t["style_label"].long(),
        content_label=t["content_label"].long(), bone_target=t["bone_target"].float(), caption_emb=emb,
        has_caption=has_cap, x_target=t["x_target"], has_target=t["has_target"].bool(), x_plain=t["x_plain"],
        bone_neutral=t["bone_neutral"].float(),
    ).to(device)


def load_frozen(weights: Path, cfg, device: torch.device):
    """(MorphoStyle with the trained backbone and alignment, style classifier A, content classifier)."""
    need = ["backbone", "alignment", "style_classifier_a", "content_classifier"]
    missing = [k for k in need if not (weights / f"{k}.safetensors").is_file()]
    if missing:
        raise DataError(f"{weights} lacks {', '.join(missing)} checkpoints",
                        "train them first: morphostyle train backbone, morphostyle train aux")
    backbone, _ = load_module(weights / "backbone.safetensors", "backbone", cfg)
    alignment, _ = load_module(weights / "alignment.safetensors", "alignment", cfg)
    clf_a, _ = load_module(weights / "style_classifier_a.safetensors", "style_classifier_a", cfg)
    content, _ = load_module(weights / "content_classifier.safetensors", "content_classifier", cfg)
    model = MorphoStyle(cfg, backbone=backbone, alignment=alignment).to(device)
    return model, clf_a.to(device), content.to(device)


def shared_captions(data: dict[str, WindowData]) -> list[str]:
    captions = sorted({t for d in data.values() for t in d.captions})
    pos = {t: i for i, t in enumerate(captions)}
    for d in data.values():
        d.clip_captions = [[pos[d.captions[j]] for j in cc] for cc in d.clip_captions]
        d.captions = captions
    return captions


@torch.no_grad()
def validate(trainer: StyleTrainer, pairs: StylePairs, cap_emb: torch.Tensor, device, batch: int, length: int,
             n: int = 4, seed: int = 12345) -> dict[str, float]:
    trainer.model.eval()
    sums: dict[str, float] = {}
    hits = total = 0
    for i in range(n):
        b = to_batch(pairs.sample(step_rng(seed, i, 99), batch, length), cap_emb, device)
        sc = trainer.model.encode_style(b.x_s, b.caption_emb, b.has_caption,
                                        drop=torch.zeros(len(b.x_c), dtype=torch.bool, device=device))
        _, terms = trainer.loss_terms(b, 100.0)
        x_hat = trainer.model.stylize(b.x_c, sc, b.beta)[0]
        pred = trainer.style_classifier(x_hat).argmax(1)
        hits += int((pred == b.style_label).sum())
        total += len(pred)
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + float(v) / n
    sums["style_acc_a"] = hits / max(total, 1)
    return sums


@torch.no_grad()
def compute_presets(model: MorphoStyle, data: WindowData, cap_emb: torch.Tensor, device, seed: int = 0
                    ) -> dict[str, np.ndarray]:
    """One code per style label: the mean fused code of that label's references (first <= 196 rows,
    one caption each, no dropout)."""
    model.eval()
    rng = np.random.default_rng(seed)
    acc: dict[int, list[np.ndarray]] = {}
    for i, c in enumerate(data.clips):
        y = int(data.style[i])
        if y < 0:
            continue
        n = min(len(c.features), EVAL_WINDOW)
        x = torch.from_numpy(data.normalize(c.features[:n]))[None].to(device)
        caps = data.clip_captions[i]
        emb = cap_emb[caps[int(rng.integers(0, len(caps)))]][None] if caps else None
        code = model.encode_style(x, emb, drop=torch.zeros(1, dtype=torch.bool, device=device))
        acc.setdefault(y, []).append(code.s[0].cpu().numpy())
    return {STYLES[y]: np.mean(v, axis=0).astype(np.float32) for y, v in sorted(acc.items())}


def save_presets(path: Path, presets: dict[str, np.ndarray], mean: np.ndarray, std: np.ndarray,
                 metadata: dict[str, str]) -> Path:
    from safetensors.numpy import save_file

    arrays = {k: np.ascontiguousarray(v, np.float32) for k, v in presets.items()}
    arrays["__mean__"] = np.asarray(mean, np.float32)
    arrays["__std__"] = np.asarray(std, np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(arrays, str(path), metadata=metadata)
    return path


def write_presets(folder: Path, model: MorphoStyle, data: WindowData, cap_emb: torch.Tensor, device,
                  mean: np.ndarray, std: np.ndarray, fingerprint: str) -> Path:
    """``folder/presets.safetensors`` from the current style branch (one code per style label)."""
    import json

    presets = compute_presets(model, data, cap_emb, device)
    meta = {"format": "morphostyle-presets/1", "config_name": model.cfg.name, "data_fingerprint": fingerprint,
            "styles": json.dumps(sorted(presets)), "method": "mean fused code of the label's train references"}
    return save_presets(folder / "presets.safetensors", presets, mean, std, meta)


def save_snapshot(run: Run, step: int, model: MorphoStyle, data: WindowData, cap_emb: torch.Tensor, device,
                  mean: np.ndarray, std: np.ndarray, fingerprint: str) -> Path:
    """A style-branch folder (style + presets) of this step, loadable as ``--weights`` by the report."""
    folder = run.dir / "snapshots" / f"{step:06d}"
    folder.mkdir(parents=True, exist_ok=True)
    save_checkpoint(folder / "style.safetensors", model.style, model.cfg, "style", data_fingerprint=fingerprint,
                    extra={"step": step})
    write_presets(folder, model, data, cap_emb, device, mean, std, fingerprint)
    model.style.train()
    return folder


def train_style(s: TrainSettings, resume: bool = False, model_config: ModelConfig | None = None) -> dict[str, float]:
    """Train (or resume) the style branch; writes ``<run>/style.safetensors`` and ``<run>/presets.safetensors``
    (validation is rank 0's; under torchrun ``s.batch`` is the per-process batch, see ``common``)."""

    from tqdm import tqdm

    cfg = model_config or get_config(s.config)
    dist, device = init_distributed(s.device)
    cache, pool, fp = open_data(s)
    mean, std = cache.stats()
    data = {sp: WindowData(load_clips(cache, pool, split_clips(cache, sp, s.limit_clips, s.exclude_dataset),
                                      s.progress and sp == "train"),
                           mean, std) for sp in ("train", "val")}
    captions = shared_captions(data)
    with dist.main_first():  # rank 0 fills the embedding cache, the others read it
        cap_emb = torch.from_numpy(caption_embeddings(captions, CAPTIONS_CACHE)).to(device)
    weights = Path(s.weights) if s.weights else WEIGHTS
    model, clf_a, content = load_frozen(weights, cfg, device)
    steps = s.steps or DEFAULT_STEPS.get(cfg.name, 1500)
    ocfg = stage_optim(cfg.style_optim, s, steps)  # --lr, --warmup and --batch override the config's
    batch = ocfg.batch_size * dist.world  # the global batch (one process: --batch)
    pairs = {sp: StylePairs(d, cfg.augment if sp == "train" else None) for sp, d in data.items()}
    steps_per_epoch = max(1, int(np.ceil(len(pairs["train"].bandai) / max(1, batch - batch // 2))))
    trainer = StyleTrainer(model, clf_a, content, steps, steps_per_epoch, optim=ocfg)
    run = Run(s, cfg, fp, dist)
    start = 0
    state = run.load_state({"style": model.style}, {"style": trainer.optimizer}) if resume else None
    start = int(state["step"]) if state else 0
    if state is None and run.main:
        run.log_path.unlink(missing_ok=True)
    trainer.loss_fn = dist.wrap(model.style, trainer.loss_terms, device)
    trainer.step_count = start
    run.log({"step": start, "event": "start", "steps": steps, "batch": batch, "steps_per_epoch": steps_per_epoch,
             "optim": {"lr": ocfg.lr, "warmup": ocfg.warmup_steps, "batch": ocfg.batch_size},
             "device": str(device), "weights": str(weights), **({"world_size": dist.world} if dist.active else {}),
             **({"exclude_dataset": s.exclude_dataset} if s.exclude_dataset else {})})
    bar = tqdm(total=steps, initial=start, desc="style", unit="step", disable=not (s.progress and dist.main))
    val: dict[str, float] = {}
    for step in range(start, steps):
        g = seed_step(s.seed, step, 7, rank=dist.rank)
        b = to_batch(dist.rows(pairs["train"].sample(step_rng(s.seed, step, 7), batch, s.window)), cap_emb, device)
        out = trainer.step(b, generator=g)
        bar.update(1)
        done = step + 1
        if done % s.log_every == 0 or done == steps:
            out = dist.mean(out)
            run.log({"step": done, **{k: v for k, v in out.items() if k != "step"}})
            bar.set_postfix(loss=f"{out['total']:.3f}")
        if (done % s.val_every == 0 or done == steps) and dist.main:
            val = validate(trainer, pairs["val"], cap_emb, device, batch, s.window)
            run.log({"step": done, "val": val})
        if s.snapshot_every and done % s.snapshot_every == 0 and dist.main:
            save_snapshot(run, done, model, data["train"], cap_emb, device, mean, std, fp)
        if done % s.save_every == 0 or done == steps or done == s.stop_after:
            run.save_state(done, {"style": model.style}, {"style": trainer.optimizer})
        if done == s.stop_after and done < steps:
            bar.close()
            run.log({"step": done, "event": "stopped"})
            return {"stopped_at": done}
    bar.close()
    if not val and dist.main:
        val = validate(trainer, pairs["val"], cap_emb, device, batch, s.window)
    run.save_final("style", model.style, {"val": val}, {"steps": steps, "batch": batch, "window": s.window,
                                                             "optim": {"lr": ocfg.lr, "warmup": ocfg.warmup_steps},
                                                             "exclude_dataset": s.exclude_dataset})
    if dist.main:
        write_presets(run.dir, model, data["train"], cap_emb, device, mean, std, fp)
    dist.barrier()
    run.log({"step": steps, "event": "done", "seconds": round(run.elapsed(), 1)})
    return val
