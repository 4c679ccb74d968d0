"""Contrastive style encoder E_s with style dropout to a learnable null token (paper Sec. 3.2).

E_s maps a style reference (B, T, 263) of normalised features to the global style code s_g:
three strided Conv1d layers (64, 128, 256 channels in the paper configuration; kernel 5, stride 2),
each followed by GroupNorm and SiLU, an average pool over time, and a 2-layer MLP (Linear + SiLU +
Linear) to ``style_dim`` (256). It is trained with the supervised contrastive loss
(``losses.supcon``, tau = 0.1) on the L2-normalised s_g, so that references of the same style label
cluster whatever their content. Style dropout replaces a sample's *whole* style code (after the
fusion with the routed joint code, see ``style.py``) by a learnable null token with probability
p = 0.15 in training; SupCon always sees the un-dropped s_g. The null token is the "no reference"
style, usable at inference as well.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from morphostyle.model.config import FEATURE_DIM, StyleEncoderConfig
from morphostyle.model.nets.backbone import PadConv1d


class StyleEncoder(nn.Module):
    """E_s: (B, T, 263) -> s_g (B, style_dim)."""

    def __init__(self, cfg: StyleEncoderConfig, feature_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        self.cfg = cfg
        layers: list[nn.Module] = []
        c_in = feature_dim
        for c in cfg.channels:
            layers += [PadConv1d(c_in, c, cfg.kernel, stride=cfg.stride), nn.GroupNorm(cfg.groups, c), nn.SiLU()]
            c_in = c
        self.convs = nn.Sequential(*layers)
        self.mlp = nn.Sequential(nn.Linear(c_in, cfg.mlp_hidden), nn.SiLU(), nn.Linear(cfg.mlp_hidden, cfg.style_dim))

    def forward(self, x: Tensor) -> Tensor:
        h = self.convs(x.transpose(1, 2))  # (B, 256, T / 8)
        return self.mlp(h.mean(dim=-1))  # (B, style_dim)


class NullStyle(nn.Module):
    """The learnable null style token and per-sample style dropout."""

    def __init__(self, style_dim: int, p: float) -> None:
        super().__init__()
        self.p = p
        self.token = nn.Parameter(torch.randn(style_dim) * 0.02)  # (S,)

    def drop_mask(self, batch: int, device: torch.device, generator: torch.Generator | None = None) -> Tensor:
        """(B,) bool: which samples lose their style code (Bernoulli(p))."""
        if self.p <= 0.0:
            return torch.zeros(batch, dtype=torch.bool, device=device)
        if self.p >= 1.0:
            return torch.ones(batch, dtype=torch.bool, device=device)
        u = torch.rand(batch, generator=generator, device="cpu" if generator is None else generator.device)
        return (u < self.p).to(device)

    def forward(self, s: Tensor, drop: Tensor) -> Tensor:
        """s (B, S), drop (B,) bool -> s with dropped rows replaced by the null token."""
        return torch.where(drop[:, None], self.token.to(s.dtype).expand_as(s), s)
