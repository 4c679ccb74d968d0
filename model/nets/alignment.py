"""Text-motion alignment model: motion encoder M and text projection T (paper Sec. 3.2, S1; Guo et al. 2022).

Motion side (Guo et al.'s ``MovementConvEncoder`` + ``MotionEncoderBiGRUCo``): two Conv1d(k4, s2)
layers with dropout and LeakyReLU(0.2) over the 263 normalised features (T -> T/4), a linear
layer, a bidirectional GRU with a learned initial state, and Linear + LayerNorm + LeakyReLU +
Linear over the concatenated final hidden states, to the ``embed_dim`` (512) shared space. Text side:
the frozen offline sentence encoder (``text_encoder.py``, 384-dim) followed by a trainable
Linear + LayerNorm + LeakyReLU + Linear projection. Both outputs are L2-normalised; the model is
trained with the symmetric InfoNCE loss (``losses.info_nce``) on clip captions. Once trained it is
frozen: the joint routing compares masked style motions with captions in this space, and the
evaluation uses the motion side as the FID / diversity feature space. Unlike Guo et al. we keep
the foot-contact channels (all 263) and do not pack variable lengths (windows have a fixed length).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from morphostyle.model.config import FEATURE_DIM, AlignmentConfig
from morphostyle.model.nets.backbone import PadConv1d
from morphostyle.model.seeding import seeded


class MovementEncoder(nn.Module):
    """(B, T, 263) -> (B, T/4, C): Guo et al.'s movement convolutions."""

    def __init__(self, cfg: AlignmentConfig, feature_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        c = cfg.movement_channels
        self.main = nn.Sequential(
            PadConv1d(feature_dim, c, 4, stride=2), nn.Dropout(cfg.dropout), nn.LeakyReLU(0.2),
            PadConv1d(c, c, 4, stride=2), nn.Dropout(cfg.dropout), nn.LeakyReLU(0.2),
        )
        self.out = nn.Linear(c, c)

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.main(x.transpose(1, 2)).transpose(1, 2))  # (B, T/4, C)


class MotionEncoder(nn.Module):
    """M: (B, T, 263) normalised features -> (B, E) unit vectors."""

    def __init__(self, cfg: AlignmentConfig, feature_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        h = cfg.gru_hidden
        self.movement = MovementEncoder(cfg, feature_dim)
        self.input_emb = nn.Linear(cfg.movement_channels, h)
        self.gru = nn.GRU(h, h, batch_first=True, bidirectional=True)
        self.h0 = nn.Parameter(torch.randn(2, 1, h) * 0.01)
        self.head = nn.Sequential(nn.Linear(2 * h, h), nn.LayerNorm(h), nn.LeakyReLU(0.2), nn.Linear(h, cfg.embed_dim))

    def forward(self, x: Tensor) -> Tensor:
        m = self.input_emb(self.movement(x))  # (B, T/4, H)
        _, hn = self.gru(m, self.h0.expand(-1, x.shape[0], -1).contiguous())  # hn (2, B, H)
        z = self.head(torch.cat([hn[0], hn[1]], dim=-1))  # (B, E)
        return F.normalize(z, dim=-1)


class TextProjection(nn.Module):
    """T: sentence embeddings (B, 384) -> (B, E) unit vectors."""

    def __init__(self, cfg: AlignmentConfig) -> None:
        super().__init__()
        h = cfg.text_hidden
        self.net = nn.Sequential(nn.Linear(cfg.text_dim, h), nn.LayerNorm(h), nn.LeakyReLU(0.2),
                                 nn.Linear(h, cfg.embed_dim))

    def forward(self, sent: Tensor) -> Tensor:
        return F.normalize(self.net(sent), dim=-1)  # (B, E)


class AlignmentModel(nn.Module):
    """The pair (M, T) in one module, initialised from ``cfg.seed``."""

    def __init__(self, cfg: AlignmentConfig, feature_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        self.cfg = cfg
        with seeded(cfg.seed):
            self.motion = MotionEncoder(cfg, feature_dim)
            self.text = TextProjection(cfg)

    def encode_motion(self, x: Tensor) -> Tensor:  # (B, T, 263) -> (B, E)
        return self.motion(x)

    def encode_text(self, sent: Tensor) -> Tensor:  # (B, 384) -> (B, E)
        return self.text(sent)

    def loss(self, x: Tensor, sent: Tensor, same_caption: Tensor | None = None) -> tuple[Tensor, dict[str, float]]:
        """Symmetric InfoNCE over a batch of (motion, caption embedding) pairs, and retrieval accuracy."""
        from morphostyle.model.train.losses import info_nce

        zm, zt = self.encode_motion(x), self.encode_text(sent)  # (B, E), (B, E)
        loss = info_nce(zm, zt, self.cfg.temperature, same_caption)
        with torch.no_grad():
            hit = (zm @ zt.T).argmax(dim=1) == torch.arange(len(zm), device=zm.device)
        return loss, {"loss": float(loss.detach()), "r1_batch": float(hit.float().mean())}
