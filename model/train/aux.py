"""Auxiliary stage: the alignment model, style classifiers A and B and the content classifier.

Four models trained one after the other in one run folder (``<run>/<kind>/`` holds each one's log
and resume state; ``<run>/<kind>.safetensors`` the final checkpoint with its test metrics). All see
windows of the pool's target motions (random body, so they work on any body the generator outputs)
of a per-step random length in [40, 128] rows (clips shorter are edge-padded).

* alignment (M, T): symmetric InfoNCE between the window and one of its clip's captions (sentence
  embeddings precomputed once); no mirroring (captions name sides); identical captions in a batch
  are positives. Reported: R@1 / R@3 of caption retrieval on the test split, Guo et al.'s protocol
  (batches of 32 test clips, each motion ranks the 32 captions; a hit is a caption identical to the
  clip's own, since Bandai captions repeat across takes).
* style classifier A (Transformer) and B (conv + attention pooling, another seed): cross-entropy on
  the labelled clips' style labels, mirroring with probability 1/2. B is never used in training the
  generator; it is the evaluation classifier.
* content classifier: cross-entropy on content labels (mirrored clips get the mirrored label).

Accuracies are over every test clip on every pool body, the clip's first <= 196 rows, unmirrored.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from morphostyle.errors import ConfigError
from morphostyle.model.checkpoint import build_module
from morphostyle.model.config import ModelConfig, get_config
from morphostyle.model.train.common import (
    CAPTIONS_CACHE,
    Dist,
    Run,
    TrainSettings,
    init_distributed,
    open_data,
    seed_step,
    split_clips,
    stage_optim,
)
from morphostyle.model.train.data import EVAL_WINDOW, WindowData, caption_embeddings, load_clips, step_rng
from morphostyle.model.train.optim import build_optimizer, clip_gradients, set_lr

KINDS = ("alignment", "style_classifier_a", "style_classifier_b", "content_classifier")
DEFAULT_STEPS = {"small": {"alignment": 1000, "style_classifier_a": 250, "style_classifier_b": 1500,
                           "content_classifier": 1500},
                 "paper": {k: 20_000 for k in KINDS}}
MIN_LEN, MAX_LEN = 40, 128


def window_length(rng: np.random.Generator) -> int:
    return int(rng.integers(MIN_LEN // 4, MAX_LEN // 4 + 1)) * 4


def aux_batch(kind: str, data: WindowData, rng: np.random.Generator, batch: int):
    length = window_length(rng)
    if kind == "alignment":
        return data.sample(rng, batch, length, mirror_p=0.0)
    labelled = "content" if kind == "content_classifier" else "style"
    return data.sample(rng, batch, length, mirror_p=0.5, labelled=labelled)


def aux_loss(kind: str, model: nn.Module, b, cap_emb: torch.Tensor, device: torch.device):
    """(loss, logged terms) of one batch ``b`` for the model of ``kind``."""
    x = torch.from_numpy(b.target).to(device)
    if kind == "alignment":
        ci = torch.from_numpy(b.caption_index).to(device)
        same = ci[:, None] == ci[None, :]
        loss, terms = model.loss(x, cap_emb[ci], same)
        return loss, terms
    labels = torch.from_numpy(b.content if kind == "content_classifier" else b.style).to(device)
    logits = model(x)
    loss = F.cross_entropy(logits, labels)
    return loss, {"loss": float(loss.detach()), "acc_batch": float((logits.argmax(1) == labels).float().mean())}


def clip_windows(data: WindowData, all_bodies: bool = True):
    """(clip index, body, normalised window (L, 263) with L = min(N, 196) rounded down to 4)."""
    for i, c in enumerate(data.clips):
        n = min(len(c.features), EVAL_WINDOW)
        n = max(4, n - n % 4)
        for k in (range(len(c.betas)) if all_bodies else [0]):
            yield i, k, data.normalize(c.targets[k][:n])  # n <= the clip's rows


@torch.no_grad()
def classifier_accuracy(model: nn.Module, data: WindowData, labels: np.ndarray, device: torch.device,
                        all_bodies: bool = True) -> dict[str, float]:
    model.eval()
    hits, total = 0, 0
    for i, _, w in clip_windows(data, all_bodies):
        if labels[i] < 0:
            continue
        pred = int(model(torch.from_numpy(w)[None].to(device)).argmax(1))
        hits += int(pred == labels[i])
        total += 1
    return {"accuracy": float(hits / max(total, 1)), "n": int(total)}


@torch.no_grad()
def retrieval(model: nn.Module, data: WindowData, cap_emb: torch.Tensor, device: torch.device,
              group: int = 32, seed: int = 0) -> dict[str, float]:
    """R@1 / R@3 of motion -> caption retrieval in shuffled groups of ``group`` clips (Guo et al.)."""
    model.eval()
    rng = np.random.default_rng(seed)
    zm, caps = [], []
    for i, _, w in clip_windows(data, all_bodies=False):
        cc = data.clip_captions[i]
        if not cc:
            continue
        zm.append(model.encode_motion(torch.from_numpy(w)[None].to(device))[0])
        caps.append(cc[int(rng.integers(0, len(cc)))])
    zm_t = torch.stack(zm)  # (N, E)
    caps_a = np.array(caps)
    zt = model.encode_text(cap_emb[torch.from_numpy(caps_a).to(device)])  # (N, E)
    order = rng.permutation(len(caps_a))
    hits = {1: 0, 3: 0}
    n = 0
    for a in range(0, len(order) - group + 1, group):
        idx = order[a:a + group]
        sim = zm_t[idx] @ zt[idx].T  # (g, g)
        ranks = sim.argsort(dim=1, descending=True).cpu().numpy()
        for r, row in enumerate(ranks):
            same = caps_a[idx][row] == caps_a[idx][r]
            for k in hits:
                hits[k] += bool(same[:k].any())
            n += 1
    return {"R@1": hits[1] / max(n, 1), "R@3": hits[3] / max(n, 1), "n": n, "group": group}


def evaluate_aux(kind: str, model: nn.Module, data: WindowData, cap_emb: torch.Tensor, device: torch.device,
                 all_bodies: bool = True) -> dict[str, float]:
    if kind == "alignment":
        return retrieval(model, data, cap_emb, device)
    labels = data.content if kind == "content_classifier" else data.style
    return classifier_accuracy(model, data, labels, device, all_bodies)


def train_one(kind: str, s: TrainSettings, cfg, data: dict[str, WindowData], cap_emb: torch.Tensor,
              fp: str, device: torch.device, resume: bool,
              dist: Dist | None = None) -> dict[str, dict[str, float]] | None:
    from dataclasses import replace

    dist = dist or Dist()
    from tqdm import tqdm

    steps = s.steps or DEFAULT_STEPS.get(cfg.name, DEFAULT_STEPS["small"])[kind]
    ocfg = stage_optim(cfg.aux_optim, s, steps)
    if kind != "alignment" and not s.lr:
        ocfg = replace(ocfg, lr=ocfg.lr * 3)  # classifiers: 3e-4 (ours)
    sub = replace(s, out=str(s.run_dir / kind))
    run = Run(sub, cfg, fp, dist)
    model = build_module(kind, cfg).to(device)
    opt = build_optimizer({"all": model.parameters()}, ocfg)
    start = 0
    state = run.load_state({kind: model}, {kind: opt}) if resume else None
    start = int(state["step"]) if state else 0
    if state is None and run.main:
        run.log_path.unlink(missing_ok=True)
    loss_fn = dist.wrap(model, lambda b: aux_loss(kind, model, b, cap_emb, device), device)
    run.log({"step": start, "event": "start", "kind": kind, "steps": steps, "lr": ocfg.lr})
    stream = KINDS.index(kind) + 1
    amp = device.type == "cuda" and ocfg.amp
    bar = tqdm(total=steps, initial=start, desc=kind, unit="step", disable=not (s.progress and dist.main))
    val: dict[str, float] = {}
    for step in range(start, steps):
        model.train()
        seed_step(s.seed, step, stream, rank=dist.rank)
        b = dist.rows(aux_batch(kind, data["train"], step_rng(s.seed, step, stream), ocfg.batch_size * dist.world))
        lr = set_lr(opt, step, ocfg, steps)
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            loss, terms = loss_fn(b)
        loss.backward()
        gn = clip_gradients(model.parameters(), ocfg.grad_clip)
        opt.step()
        bar.update(1)
        done = step + 1
        if done % s.log_every == 0 or done == steps:
            terms = dist.mean(terms)
            run.log({"step": done, **terms, "lr": lr, "grad_norm": gn})
            bar.set_postfix(loss=f"{terms['loss']:.3f}")
        if (done % s.val_every == 0 or done == steps) and dist.main:
            val = evaluate_aux(kind, model, data["val"], cap_emb, device, all_bodies=False)
            run.log({"step": done, "val": val})
        if done % s.save_every == 0 or done == steps or done == s.stop_after:
            run.save_state(done, {kind: model}, {kind: opt})
        if done == s.stop_after and done < steps:
            bar.close()
            run.log({"step": done, "event": "stopped"})
            return None
    bar.close()
    test = evaluate_aux(kind, model, data["test"], cap_emb, device) if dist.main else {}
    run.log({"step": steps, "test": test, "event": "done", "seconds": round(run.elapsed(), 1)})
    metrics = {"val": val, "test": test}
    run.save_final(kind, model, metrics, {"steps": steps, "lr": ocfg.lr, "batch": ocfg.batch_size,
                                          "exclude_dataset": s.exclude_dataset})
    if dist.main:
        (s.run_dir / f"{kind}.safetensors").write_bytes((run.dir / f"{kind}.safetensors").read_bytes())
    dist.barrier()
    return metrics


def train_aux(s: TrainSettings, resume: bool = False, kinds: tuple[str, ...] = KINDS,
              model_config: ModelConfig | None = None) -> dict[str, dict]:
    """Train the four auxiliary models (skipping, on resume, those already finished); metrics are rank 0's."""
    cfg = model_config or get_config(s.config)
    dist, device = init_distributed(s.device)
    cache, pool, fp = open_data(s)
    mean, std = cache.stats()
    data = {sp: WindowData(load_clips(cache, pool, split_clips(cache, sp, s.limit_clips, s.exclude_dataset),
                                      s.progress and sp == "train"),
                           mean, std) for sp in ("train", "val", "test")}
    # One caption list shared by the splits: index every split's captions into the train list's order.
    captions = sorted({t for d in data.values() for t in d.captions})
    for d in data.values():
        pos = {t: i for i, t in enumerate(captions)}
        d.clip_captions = [[pos[d.captions[j]] for j in cc] for cc in d.clip_captions]
        d.captions = captions
    with dist.main_first():  # rank 0 fills the embedding cache, the others read it
        cap_emb = torch.from_numpy(caption_embeddings(captions, CAPTIONS_CACHE)).to(device)
    if s.kinds:
        asked = {k.strip() for k in s.kinds.split(",") if k.strip()}
        unknown = sorted(asked - set(KINDS))
        if unknown or not asked:
            raise ConfigError(f"--kinds: unknown model(s) {', '.join(unknown) or '(none named)'}",
                              f"choose from {', '.join(KINDS)}")
        kinds = tuple(k for k in kinds if k in asked)
    out = {}
    for kind in kinds:
        if resume and (s.run_dir / f"{kind}.safetensors").is_file():
            from morphostyle.model.checkpoint import read_checkpoint

            out[kind] = read_checkpoint(s.run_dir / f"{kind}.safetensors").metrics
            continue
        metrics = train_one(kind, s, cfg, data, cap_emb, fp, device, resume, dist)
        if metrics is None:  # stopped early (stop_after)
            out[kind] = {"stopped": True}
            break
        out[kind] = metrics
    return out
