"""Decoder FiLM: the style code also modulates the frozen decoder's residual blocks (ours, beyond the paper).

The paper's style enters only the content codes (MPSM, ``mpsm.py``), so the frozen decoder can draw
only what a shifted code decodes to. With ``mpsm.decoder_film = True`` the style branch also owns a
small head that maps the fused style code s (B, S) to a per-channel scale and shift for every
residual block of the decoder (FiLM, Perez et al. 2018, "FiLM: Visual Reasoning with a General
Conditioning Layer"), applied after the block:

    h <- h * (1 + k * gamma_i(s)) + k * delta_i(s),     k = alpha * g_t   (g upsampled to the block's rate)

The decoder's own weights stay frozen. The head's last layer starts at zero, so at initialisation
and at alpha = 0 the decoder is exactly the plain one (bit for bit: the hook is not called at all
when alpha is the float 0). Shapes: h (B, W, T_block), gamma/delta (B, W), g (B, T', 1).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn


class DecoderFiLM(nn.Module):
    """s (B, S) -> per-block (scale, shift) (B, n_blocks, 2, W); ``hook`` builds the decoder callback."""

    def __init__(self, style_dim: int, width: int, n_blocks: int, hidden: int) -> None:
        super().__init__()
        self.width, self.n_blocks = width, n_blocks
        self.net = nn.Sequential(nn.Linear(style_dim, hidden), nn.SiLU(), nn.Linear(hidden, n_blocks * 2 * width))
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, s: Tensor) -> Tensor:  # (B, S) -> (B, n_blocks, 2, W)
        return self.net(s).view(s.shape[0], self.n_blocks, 2, self.width)

    def hook(self, s: Tensor, gate: Tensor, alpha: float | Tensor) -> Callable[[int, Tensor], Tensor] | None:
        """The per-block callback ``f(i, h) -> h'`` for ``Backbone.decode``; None at alpha == 0 (plain decoder)."""
        if not torch.is_tensor(alpha) and alpha == 0:
            return None
        p = self(s.to(gate.dtype))  # (B, n, 2, W)
        a = torch.as_tensor(alpha, dtype=gate.dtype, device=gate.device)
        a = a.reshape(-1, 1, 1) if a.ndim == 1 else a  # (B, 1, 1) or scalar
        k_code = (a * gate).transpose(1, 2)  # (B, 1, T')

        def apply(i: int, h: Tensor) -> Tensor:  # h (B, W, T_block)
            k = k_code.repeat_interleave(h.shape[-1] // k_code.shape[-1], dim=-1)  # (B, 1, T_block)
            return h * (1 + k * p[:, i, 0, :, None]) + k * p[:, i, 1, :, None]

        return apply
