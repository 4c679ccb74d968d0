"""MPSM: the gated low-rank style offset on the backbone's codes, and the strength alpha (paper Sec. 3.3).

Given the content codes c (B, T', W) and the fused style code s (B, S):

    r(s)  = W_up W_down s + b                      (W_down: S -> rank 16, W_up: 16 -> W, b = 0 at init)
    g_t   = sigmoid(f_g([c_t; s]))                  (f_g: Conv1d (W + S) -> 256 -> 128 -> 1, k3, SiLU)
    c'_t  = c_t + alpha * g_t * r(s)

**alpha is the overall stylization strength.** The paper is inconsistent here: its Eq. 6 puts alpha
on the routing residual inside the style-code fusion, but its supplementary states that alpha = 0
recovers the plain content reconstruction and its alpha sweep moves the style accuracy from 67 % to
86 %, which only a strength on the whole injected offset can do. MorphoStyle follows the
supplementary: alpha multiplies the gated offset, so alpha = 0 gives c' = c *exactly* (the code is
returned unchanged, bit for bit, and the decoder then produces the plain reconstruction), alpha = 1
is the training setting, values in (0, 1) soften and values above 1 exaggerate the style. alpha is
a float or a per-sample (B,) tensor, so windows of streams with different strengths batch
together. The Eq. 6 residual scale is the fusion's own ``residual_scale`` (lambda, ``fusion.py``).
The gate's convolutions pad like the backbone's (``"same"`` or ``"causal"``), so a low-latency
backbone gets a low-latency gate. W_down and W_up keep PyTorch's default initialisation. With
``use_gate = False`` (the paper's "w/o temporal gate" ablation) f_g is not built and g = 1.
The other ablations' injections (concatenation, AdaIN) are in ``injection.py``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from morphostyle.model.config import MPSMConfig
from morphostyle.model.nets.backbone import PadConv1d


class MPSM(nn.Module):
    def __init__(self, cfg: MPSMConfig, width: int, style_dim: int, padding: str = "same", lookahead: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.down = nn.Linear(style_dim, cfg.rank, bias=False)  # W_down
        self.up = nn.Linear(cfg.rank, width)  # W_up, b
        nn.init.zeros_(self.up.bias)
        chans = [width + style_dim, *cfg.gate_channels, 1] if cfg.use_gate else []  # 768, 256, 128, 1
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(chans[:-1], chans[1:], strict=True)):
            layers.append(PadConv1d(a, b, cfg.gate_kernel, padding=padding, lookahead=lookahead))
            if i < len(chans) - 2:
                layers.append(nn.SiLU())
        self.gate_net = nn.Sequential(*layers)  # empty without the gate

    def offset(self, s: Tensor) -> Tensor:
        """r(s): (B, S) -> (B, W)."""
        return self.up(self.down(s))

    def gate(self, c: Tensor, s: Tensor) -> Tensor:
        """g: (B, T', W), (B, S) -> (B, T', 1) in (0, 1); all ones without the gate."""
        if not self.cfg.use_gate:
            return c.new_ones(c.shape[0], c.shape[1], 1)
        h = torch.cat([c, s[:, None, :].to(c.dtype).expand(-1, c.shape[1], -1)], dim=-1)  # (B, T', W + S)
        return torch.sigmoid(self.gate_net(h.transpose(1, 2))).transpose(1, 2)  # (B, T', 1)

    def forward(self, c: Tensor, s: Tensor, alpha: float | Tensor = 1.0) -> tuple[Tensor, Tensor]:
        """c' = c + alpha * g * r(s): (B, T', W), (B, S), alpha -> c' (B, T', W), gate (B, T', 1)."""
        g = self.gate(c, s)  # (B, T', 1)
        if not torch.is_tensor(alpha) and alpha == 0:
            return c, g  # exactly the plain code
        a = torch.as_tensor(alpha, dtype=c.dtype, device=c.device)
        a = a.reshape(-1, 1, 1) if a.ndim == 1 else a  # (B, 1, 1) or scalar
        return c + a * g * self.offset(s)[:, None, :].to(c.dtype), g  # (B, T', W)
