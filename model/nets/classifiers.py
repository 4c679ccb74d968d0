"""Motion classifiers: style classifier A (guidance), B (evaluation), content classifier (paper Sec. 3.4, 4).

Style classifier A follows SMooDi's style classifier: Linear(263 -> d), learned class tokens
prepended to the frame tokens, sinusoidal positions, a ``layers``-deep Transformer encoder with
``heads`` heads (6 and 4 in the paper), LayerNorm and a linear head on the mean of the class tokens'
outputs. It is trained on the labelled data, frozen, and provides the style-guidance
cross-entropy. Style classifier B is **independent** by construction, another architecture and
another seed: three Conv1d(k5, s2) + GroupNorm + SiLU blocks, attention pooling over time and a
linear head; it is never used in training the generator, so the style recognition accuracy (SRA)
is not measured with the network the generator was optimised against. The content (action)
classifier has B's architecture with its own seed and label set. All take (B, T, 263) normalised
features of any length and return logits (B, num_classes); ``embed`` gives the pooled features.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from morphostyle.model.config import FEATURE_DIM, ConvClassifierConfig, TransformerClassifierConfig
from morphostyle.model.nets.backbone import PadConv1d
from morphostyle.model.seeding import seeded


def sinusoidal_positions(t: int, d: int, device: torch.device | None = None) -> Tensor:
    """(t, d) sinusoidal position encodings (Vaswani et al.)."""
    pos = torch.arange(t, device=device, dtype=torch.float32)[:, None]  # (t, 1)
    div = torch.exp(torch.arange(0, d, 2, device=device, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(t, d, device=device)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div[: d // 2])
    return pe


class TransformerClassifier(nn.Module):
    """Style classifier A (SMooDi's architecture)."""

    def __init__(self, cfg: TransformerClassifierConfig, num_classes: int, feature_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        self.cfg = cfg
        with seeded(cfg.seed):
            self.proj = nn.Linear(feature_dim, cfg.d_model)
            self.tokens = nn.Parameter(torch.randn(cfg.num_tokens, cfg.d_model) * 0.02)
            layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.heads, cfg.ff, cfg.dropout, batch_first=True)
            self.encoder = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
            self.norm = nn.LayerNorm(cfg.d_model)
            self.head = nn.Linear(cfg.d_model, num_classes)

    def embed(self, x: Tensor) -> Tensor:  # (B, T, 263) -> (B, d)
        b, t, _ = x.shape
        h = self.proj(x) + sinusoidal_positions(t, self.cfg.d_model, x.device).to(x.dtype)  # (B, T, d)
        tok = self.tokens[None].expand(b, -1, -1).to(h.dtype)  # (B, n_tok, d)
        h = self.encoder(torch.cat([tok, h], dim=1))  # (B, n_tok + T, d)
        return self.norm(h[:, : self.cfg.num_tokens].mean(dim=1))

    def forward(self, x: Tensor) -> Tensor:  # (B, T, 263) -> (B, num_classes)
        return self.head(self.embed(x))


class ConvAttentionClassifier(nn.Module):
    """Style classifier B and the content classifier: strided conv blocks + attention pooling."""

    def __init__(self, cfg: ConvClassifierConfig, num_classes: int, feature_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        self.cfg = cfg
        with seeded(cfg.seed):
            blocks: list[nn.Module] = []
            c_in = feature_dim
            for c in cfg.channels:
                blocks += [PadConv1d(c_in, c, cfg.kernel, stride=2), nn.GroupNorm(8, c), nn.SiLU()]
                c_in = c
            self.blocks = nn.Sequential(*blocks)
            self.score = nn.Linear(c_in, 1)
            self.dropout = nn.Dropout(cfg.dropout)
            self.head = nn.Linear(c_in, num_classes)

    def embed(self, x: Tensor) -> Tensor:  # (B, T, 263) -> (B, C)
        h = self.blocks(x.transpose(1, 2)).transpose(1, 2)  # (B, T', C)
        w = torch.softmax(self.score(h), dim=1)  # (B, T', 1)
        return (w * h).sum(dim=1)

    def forward(self, x: Tensor) -> Tensor:  # (B, T, 263) -> (B, num_classes)
        return self.head(self.dropout(self.embed(x)))
