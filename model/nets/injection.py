"""Ablation injections: how else the style code could enter the content codes (paper Sec. 4.4, Table 4).

The paper compares its MPSM (``mpsm.py``: c' = c + alpha * g * r(s)) with two simpler ways of
putting the fused style code s (B, S) into the content codes c (B, T', W); both are built here so
that the ablations train through the same trainer, checkpoint format and evaluation:

* ``ConcatInjection`` ("w/o MPSM", concatenation): the style code is concatenated to every code
  frame and a per-frame 2-layer MLP maps [c_t; s] back to W channels, used as a residual:
  c'_t = c_t + alpha * MLP([c_t; s]). The MLP's last layer starts at zero, so at initialisation the
  injection is the identity, as MPSM's is (its offset is gated and its bias zero, but W_up is not).
* ``AdaINInjection`` (AdaIN-style): the codes are normalised per channel over time (instance norm
  over T', eps 1e-5) and re-scaled and re-shifted with statistics predicted from s, relative to the
  content's own: AdaIN(c, s) = sigma_c * exp(gamma(s)) * c_hat + mu_c + beta(s), and
  c' = c + alpha * (AdaIN(c, s) - c). gamma and beta are linear heads S -> W initialised at zero
  (AdaIN(c, s) = c at the start). The statistics span the whole window, so this variant is not
  causal: a streaming lookahead backbone should not use it.

Both have no temporal gate: they return g = 1 (B, T', 1) in the gate slot, as MPSM does with
``use_gate = False``. alpha has the meaning it has for MPSM (0 returns c unchanged, bit for bit;
a float or a per-sample (B,) tensor). ``build_injection`` picks the module named by
``MPSMConfig.injection``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from morphostyle.model.config import MPSMConfig
from morphostyle.model.nets.mpsm import MPSM


def _alpha(alpha: float | Tensor, like: Tensor) -> Tensor:
    a = torch.as_tensor(alpha, dtype=like.dtype, device=like.device)
    return a.reshape(-1, 1, 1) if a.ndim == 1 else a  # (B, 1, 1) or scalar


def _is_zero(alpha: float | Tensor) -> bool:
    return not torch.is_tensor(alpha) and alpha == 0


class ConcatInjection(nn.Module):
    """c'_t = c_t + alpha * MLP([c_t; s]): (B, T', W), (B, S) -> (B, T', W)."""

    def __init__(self, cfg: MPSMConfig, width: int, style_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        hidden = cfg.gate_channels[0]
        self.mlp = nn.Sequential(nn.Linear(width + style_dim, hidden), nn.SiLU(), nn.Linear(hidden, width))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, c: Tensor, s: Tensor, alpha: float | Tensor = 1.0) -> tuple[Tensor, Tensor]:
        g = c.new_ones(c.shape[0], c.shape[1], 1)  # (B, T', 1): no gate
        if _is_zero(alpha):
            return c, g
        h = torch.cat([c, s[:, None, :].to(c.dtype).expand(-1, c.shape[1], -1)], dim=-1)  # (B, T', W + S)
        return c + _alpha(alpha, c) * self.mlp(h), g  # (B, T', W)


class AdaINInjection(nn.Module):
    """c' = c + alpha * (sigma_c exp(gamma(s)) c_hat + mu_c + beta(s) - c): (B, T', W), (B, S) -> (B, T', W)."""

    eps = 1e-5

    def __init__(self, cfg: MPSMConfig, width: int, style_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.gamma = nn.Linear(style_dim, width)
        self.beta = nn.Linear(style_dim, width)
        for lin in (self.gamma, self.beta):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(self, c: Tensor, s: Tensor, alpha: float | Tensor = 1.0) -> tuple[Tensor, Tensor]:
        g = c.new_ones(c.shape[0], c.shape[1], 1)  # (B, T', 1): no gate
        if _is_zero(alpha):
            return c, g
        mu = c.mean(dim=1, keepdim=True)  # (B, 1, W)
        sigma = (c.var(dim=1, keepdim=True, unbiased=False) + self.eps).sqrt()  # (B, 1, W)
        c_hat = (c - mu) / sigma  # (B, T', W)
        s = s.to(c.dtype)
        styled = sigma * torch.exp(self.gamma(s))[:, None, :] * c_hat + mu + self.beta(s)[:, None, :]  # (B, T', W)
        return c + _alpha(alpha, c) * (styled - c), g


def build_injection(cfg: MPSMConfig, width: int, style_dim: int, padding: str = "same",
                    lookahead: int = 0) -> nn.Module:
    """The injection module named by ``cfg.injection`` ("mpsm", "concat" or "adain")."""
    if cfg.injection == "mpsm":
        return MPSM(cfg, width, style_dim, padding, lookahead)
    if cfg.injection == "concat":
        return ConcatInjection(cfg, width, style_dim)
    if cfg.injection == "adain":
        return AdaINInjection(cfg, width, style_dim)
    raise ValueError(f"unknown injection {cfg.injection!r}")
