"""Backbone stage: the shape-conditioned FSQ-VAE trained on shape-paired windows.

Every batch is ``data.WindowData.sample``: random crops (``--window`` rows, 64 by default) of every
train clip of every dataset and style (so the codebook covers stylised motion), a random pool body,
mirrored with probability 1/2; the encoder sees the canonical-body motion, the decoder gets the
body's beta and must produce the same motion on that body. Loss (T2M-GPT's, FSQ needs no commitment
term), averaged over the rows that are not edge padding:

    L = |x_hat - x*|_1 + w_ric |ric(x_hat) - ric(x*)|_1 + w_pos |J(x_hat) - J(x*)|_1

on normalised features, ``ric`` the root-relative joint-position channels (T2M-GPT's "vel" term),
``J`` the global joints in metres recovered from the de-normalised features (``recover_from_ric``,
differentiable). ``evaluate_backbone`` gives the issue's test numbers on 196-row windows:
MPJPE (mm) root-relative and global, the bone-length error against the target body (cm), the
codebook perplexity and the fraction of the FSQ codes (prod(levels)) used.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from morphostyle.model.checkpoint import load_checkpoint
from morphostyle.model.config import ModelConfig, get_config
from morphostyle.model.nets.backbone import Backbone
from morphostyle.model.seeding import seeded
from morphostyle.model.train.common import (
    Run,
    TrainSettings,
    init_distributed,
    open_data,
    seed_step,
    split_clips,
    stage_optim,
)
from morphostyle.model.train.data import EVAL_WINDOW, WindowData, load_clips, step_rng
from morphostyle.model.train.optim import build_optimizer, clip_gradients, set_lr
from morphostyle.motion.features import RIC, recover_from_ric

DEFAULT_STEPS = {"small": 3000, "paper": 100_000}


@dataclass(frozen=True)
class BackboneLoss:
    w_ric: float = 0.5  # root-relative joint positions (feature channels 4:67), T2M-GPT's weight
    w_pos: float = 2.0  # global joints, metres (ours)


def masked_mean(per_row: Tensor, valid: Tensor, rows: float | None = None) -> Tensor:
    """(B, T) values, (B, T) bool -> scalar mean over valid rows (sum / ``rows`` when given)."""
    m = valid.to(per_row.dtype)
    return (per_row * m).sum() / (m.sum().clamp_min(1.0) if rows is None else rows)


def backbone_loss(model: Backbone, x: Tensor, target: Tensor, beta: Tensor, valid: Tensor,
                  w: BackboneLoss = BackboneLoss(), forward=None,
                  rows: float | None = None) -> tuple[Tensor, dict[str, float], Tensor]:
    """x, target (B, T, 263) normalised, beta (B, 6), valid (B, T) -> loss, terms, code indices (B, T/4).

    ``forward`` (default ``model``) runs the model: the DDP-wrapped one in distributed training.
    ``rows`` (default: valid's count) divides the sums: in distributed training the global batch's
    valid rows / world size, so that the mean over ranks is the global batch's masked mean."""
    x_hat, idx = (forward or model)(x, beta)
    x_hat = x_hat.float()
    rec = masked_mean((x_hat - target).abs().mean(-1), valid, rows)
    ric = masked_mean((x_hat[..., RIC] - target[..., RIC]).abs().mean(-1), valid, rows)
    j_hat = recover_from_ric(model.denormalize(x_hat))  # (B, T, 22, 3)
    j_tgt = recover_from_ric(model.denormalize(target))
    pos = masked_mean((j_hat - j_tgt).abs().mean(dim=(-1, -2)), valid, rows)
    loss = rec + w.w_ric * ric + w.w_pos * pos
    return loss, {"rec": float(rec.detach()), "ric": float(ric.detach()), "pos": float(pos.detach())}, idx


@torch.no_grad()
def evaluate_backbone(model: Backbone, data: WindowData, device: torch.device, all_bodies: bool = True,
                      max_windows: int | None = None, batch: int = 64) -> dict[str, float]:
    """The issue's backbone numbers on 196-row windows of ``data`` (every pool body by default)."""
    from morphostyle.model.train.losses import bone_lengths

    model.eval()
    n_codes = math.prod(model.cfg.fsq.levels)
    counts = np.zeros(n_codes, np.int64)
    sums = {"mpjpe_root_mm": 0.0, "mpjpe_global_mm": 0.0, "bone_err_cm": 0.0, "rec_l1": 0.0}
    rows = 0
    windows = 0
    for b in data.eval_batches(EVAL_WINDOW, batch, all_bodies, max_windows):
        x = torch.from_numpy(b.x).to(device)
        tgt = torch.from_numpy(b.target).to(device)
        beta = torch.from_numpy(b.beta).to(device)
        valid = torch.from_numpy(b.valid).to(device)
        x_hat, idx = model(x, beta)
        x_hat = x_hat.float()
        # Codes of valid rows only (a code covers 4 rows).
        code_valid = valid.reshape(valid.shape[0], -1, model.downsample).any(-1)
        counts += np.bincount(idx[code_valid].cpu().numpy().ravel(), minlength=n_codes)
        j_hat = recover_from_ric(model.denormalize(x_hat))  # (B, T, 22, 3)
        j_tgt = recover_from_ric(model.denormalize(tgt))
        err_g = (j_hat - j_tgt).norm(dim=-1).mean(-1)  # (B, T)
        rel_hat, rel_tgt = j_hat - j_hat[..., :1, :], j_tgt - j_tgt[..., :1, :]
        err_r = (rel_hat - rel_tgt).norm(dim=-1).mean(-1)
        bones = torch.from_numpy(b.bones).to(device)  # (B, 21)
        err_b = (bone_lengths(j_hat) - bones[:, None]).abs().mean(-1)  # (B, T)
        m = valid.float()
        sums["mpjpe_global_mm"] += float((err_g * m).sum()) * 1000
        sums["mpjpe_root_mm"] += float((err_r * m).sum()) * 1000
        sums["bone_err_cm"] += float((err_b * m).sum()) * 100
        sums["rec_l1"] += float(((x_hat - tgt).abs().mean(-1) * m).sum())
        rows += int(m.sum())
        windows += len(b.x)
    out = {k: v / max(rows, 1) for k, v in sums.items()}
    p = counts / max(counts.sum(), 1)
    nz = p[p > 0]
    out["perplexity"] = float(np.exp(-(nz * np.log(nz)).sum()))
    out["codes_used_fraction"] = float((counts > 0).mean())
    out["windows"] = windows
    out["rows"] = rows
    return out


def build_backbone(cfg) -> Backbone:
    with seeded(cfg.seed + 1):  # as MorphoStyle builds it
        return Backbone(cfg.backbone)


def train_backbone(s: TrainSettings, resume: bool = False, model_config: ModelConfig | None = None) -> dict[str, float]:
    """Train (or resume) the backbone; writes ``<run>/backbone.safetensors``; returns the test metrics
    (rank 0's; under torchrun ``s.batch`` is the per-process batch, see ``common``)."""
    from tqdm import tqdm

    cfg = model_config or get_config(s.config)
    dist, device = init_distributed(s.device)
    cache, pool, fp = open_data(s)
    steps = s.steps or DEFAULT_STEPS.get(cfg.name, 3000)
    ocfg = stage_optim(cfg.backbone_optim, s, steps)
    clips = {sp: split_clips(cache, sp, s.limit_clips, s.exclude_dataset) for sp in ("train", "val")}
    train = WindowData(load_clips(cache, pool, clips["train"], s.progress), *cache.stats())
    val = WindowData(load_clips(cache, pool, clips["val"]), *cache.stats())

    model = build_backbone(cfg)
    model.set_normalization(torch.from_numpy(train.mean), torch.from_numpy(train.std))
    model.to(device)
    opt = build_optimizer({"all": model.parameters()}, ocfg)
    run = Run(s, cfg, fp, dist)
    start = 0
    state = run.load_state({"backbone": model}, {"backbone": opt}) if resume else None
    start = int(state["step"]) if state else 0
    init = None
    if s.init:  # a warm restart: the weights (and normalisation) of a finished run, a fresh optimiser and schedule
        ck = load_checkpoint(s.init, Backbone(cfg.backbone), "backbone", cfg)  # checked before anything is changed
        init = {"path": str(s.init), "sha256": hashlib.sha256(Path(s.init).read_bytes()).hexdigest()[:12]}
        if state is None:  # a resumed warm restart continues from its own state
            model.load_state_dict(ck.state, strict=True)
    if state is None and run.main:
        run.log_path.unlink(missing_ok=True)
    forward = dist.wrap(model, model.forward, device)  # the model itself alone, DDP-wrapped under torchrun
    run.log({"step": start, "event": "start", "steps": steps, "optim": {"lr": ocfg.lr, "batch": ocfg.batch_size,
             "warmup": ocfg.warmup_steps}, "device": str(device), "train_clips": len(train.clips),
             **({"init": init} if init else {}),
             **({"world_size": dist.world} if dist.active else {})})
    amp = device.type == "cuda" and ocfg.amp
    bar = tqdm(total=steps, initial=start, desc="backbone", unit="step", disable=not (s.progress and dist.main))
    metrics: dict[str, float] = {}
    for step in range(start, steps):
        model.train()
        seed_step(s.seed, step, rank=dist.rank)
        gb = train.sample(step_rng(s.seed, step), ocfg.batch_size * dist.world, s.window)  # the global batch
        rows = max(float(gb.valid.sum()), 1.0) / dist.world if dist.active else None
        b = dist.rows(gb)
        x, tgt = torch.from_numpy(b.x).to(device), torch.from_numpy(b.target).to(device)
        beta, valid = torch.from_numpy(b.beta).to(device), torch.from_numpy(b.valid).to(device)
        lr = set_lr(opt, step, ocfg, steps)
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            loss, terms, _ = backbone_loss(model, x, tgt, beta, valid, forward=forward, rows=rows)
        loss.backward()
        gn = clip_gradients(model.parameters(), ocfg.grad_clip)
        opt.step()
        bar.update(1)
        bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
        done = step + 1
        if done % s.log_every == 0 or done == steps:
            run.log(dist.mean({"step": done, "loss": float(loss.detach()), **terms, "lr": lr, "grad_norm": gn}))
        if (done % s.val_every == 0 or done == steps) and dist.main:
            metrics = evaluate_backbone(model, val, device, all_bodies=False, max_windows=256)
            run.log({"step": done, "val": metrics})
        if done % s.save_every == 0 or done == steps or done == s.stop_after:
            run.save_state(done, {"backbone": model}, {"backbone": opt})
        if done == s.stop_after and done < steps:
            bar.close()
            run.log({"step": done, "event": "stopped"})
            return {"stopped_at": done}
    bar.close()
    if not metrics and dist.main:
        metrics = evaluate_backbone(model, val, device, all_bodies=False, max_windows=256)
    run.save_final("backbone", model, {"val": metrics}, {"steps": steps, "window": s.window,
                                                          "optim": {"lr": ocfg.lr, "batch": ocfg.batch_size},
                                                          **({"init": init} if init else {})})
    run.log({"step": steps, "event": "done", "seconds": round(run.elapsed(), 1)})
    return metrics
