"""Optimiser, learning-rate schedule and gradient clipping of every training stage (paper S1).

AdamW over named parameter groups, each group's learning rate being the stage's ``lr`` times a
multiplier (the style stage trains the routing and fusion MLPs at 5x), a linear warm-up from 0 over
``warmup_steps`` and a cosine decay to ``lr_min`` at ``total_steps`` (the floor scales with each
group's multiplier), and clipping of the global gradient norm. Shared by the backbone, auxiliary
and style trainers so that they schedule identically.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import nn

from morphostyle.model.config import OptimConfig


def warmup_cosine(step: int, warmup: int, total: int, lr: float, lr_min: float) -> float:
    """Learning rate at ``step`` (0-based): linear 0 -> lr over ``warmup``, then cosine to lr_min at ``total``."""
    if warmup > 0 and step < warmup:
        return lr * (step + 1) / warmup
    if total <= warmup:
        return lr
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return lr_min + (lr - lr_min) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_optimizer(groups: dict[str, Iterable[nn.Parameter]], cfg: OptimConfig,
                    multipliers: dict[str, float] | None = None) -> torch.optim.AdamW:
    """AdamW over named groups; ``multipliers`` default to {'boosted': cfg.lr_mult_routing_fusion,
    'decoder': cfg.lr_mult_decoder}."""
    mult = ({"boosted": cfg.lr_mult_routing_fusion, "decoder": cfg.lr_mult_decoder} if multipliers is None
            else multipliers)
    param_groups = []
    for name, params in groups.items():
        ps = [p for p in params if p.requires_grad]
        if ps:
            m = mult.get(name, 1.0)
            param_groups.append({"params": ps, "name": name, "lr": cfg.lr * m, "lr_mult": m})
    return torch.optim.AdamW(param_groups, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay)


def set_lr(optimizer: torch.optim.Optimizer, step: int, cfg: OptimConfig, total_steps: int) -> float:
    """Set every group's lr for ``step``; returns the base (multiplier 1) lr."""
    base = warmup_cosine(step, cfg.warmup_steps, total_steps, cfg.lr, cfg.lr_min)
    for g in optimizer.param_groups:
        g["lr"] = base * g.get("lr_mult", 1.0)
    return base


def clip_gradients(params: Iterable[nn.Parameter], max_norm: float) -> float:
    """Clip the global gradient norm; returns the norm before clipping."""
    ps = [p for p in params if p.grad is not None]
    if not ps:
        return 0.0
    return float(torch.nn.utils.clip_grad_norm_(ps, max_norm))
