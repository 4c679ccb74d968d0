"""Style-code fusion: s = s_g + lambda * MLP([s_g; s_j]) (paper Sec. 3.2, Eq. 6).

The global code s_g (B, 256) and the routed joint code s_j (B, 128) are concatenated and passed
through Linear(384, hidden) + SiLU + Linear(hidden, 256) whose last layer is initialised
N(0, 0.01) with zero bias, so that at the start of training s is s_g plus a small residual. The
residual scale lambda is the fusion's own parameter (``FusionConfig.residual_scale``, 1 in
training, overridable per call for ablations). The paper's Eq. 6 calls this scale alpha; in
MorphoStyle alpha is the overall stylization strength of ``mpsm.py`` instead (see there), so the two
are kept apart.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from morphostyle.model.config import FusionConfig


class StyleFusion(nn.Module):
    def __init__(self, cfg: FusionConfig, style_dim: int, joint_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.mlp = nn.Sequential(nn.Linear(style_dim + joint_dim, cfg.hidden), nn.SiLU(),
                                 nn.Linear(cfg.hidden, style_dim))
        nn.init.normal_(self.mlp[-1].weight, 0.0, cfg.init_std)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, s_g: Tensor, s_j: Tensor, residual_scale: float | None = None) -> Tensor:
        """(B, S), (B, J) -> s (B, S)."""
        lam = self.cfg.residual_scale if residual_scale is None else residual_scale
        return s_g + lam * self.mlp(torch.cat([s_g, s_j.to(s_g.dtype)], dim=-1))  # (B, S)

