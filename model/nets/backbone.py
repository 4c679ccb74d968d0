"""The shape-conditioned FSQ-VAE backbone E / D (paper Sec. 3.1 and S1; ShapeMyMove, T2M-GPT).

Encoder E: Conv1d(263 -> W, k3) + activation, then ``down_t`` times [Conv1d(W, W, k = 2 * stride,
stride) + a ResNet1D of ``depth`` dilated residual blocks (dilations growth**i, reversed)], then
Conv1d(W, W, k3); a 1x1 projection to ``len(levels)`` dims, FSQ, and a 1x1 projection back to W give
the code c (B, T/4, W). Decoder D: the code concatenated with phi(beta) (a 2-layer MLP of the shape
vector, 32-dim, repeated over time: W + 32 = 544 channels for the paper configuration), Conv1d(k3) +
activation, ``down_t`` times [ResNet1D + nearest x2 upsampling + Conv1d(k3)], Conv1d + activation +
Conv1d to 263. All convolutions pad explicitly through ``PadConv1d``: ``padding="same"`` is T2M-GPT's
symmetric zero padding, ``"causal"`` puts the padding in the past, keeping at most ``lookahead``
future frames per convolution, so a low-latency variant is a config change, not a rewrite. Inputs and
outputs are time-major (B, T, 263) normalised features; the feature mean/std used for normalisation
are buffers of this module (set by the trainer, stored in its checkpoint). T must be a multiple of
2**down_t.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from morphostyle.errors import DataError
from morphostyle.model.config import BackboneConfig, ShapeEmbedConfig
from morphostyle.model.nets.fsq import FSQ


def activation(name: str) -> nn.Module:
    return {"relu": nn.ReLU, "silu": nn.SiLU, "gelu": nn.GELU}[name]()


class PadConv1d(nn.Conv1d):
    """Conv1d with explicit zero padding: "same" (symmetric) or "causal" (past, <= lookahead future).

    The total padding is ``dilation * (kernel - 1) + 1 - stride``, so that the output has exactly
    ``T / stride`` frames for T divisible by the stride.
    """

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int = 1, dilation: int = 1,
                 padding: str = "same", lookahead: int = 0) -> None:
        super().__init__(c_in, c_out, kernel, stride=stride, dilation=dilation, padding=0)
        total = max(dilation * (kernel - 1) + 1 - stride, 0)
        if padding == "same":
            right = total // 2
        elif padding == "causal":
            right = min(max(lookahead, 0), total // 2)
        else:
            raise ValueError(f"unknown padding {padding!r}")
        self.pad = (total - right, right)

    def forward(self, x: Tensor) -> Tensor:  # (B, C, T) -> (B, C', T / stride)
        return super().forward(F.pad(x, self.pad))


class ResBlock1D(nn.Module):
    """x + Conv1x1(act(DilatedConv3(act(x)))) (T2M-GPT's ResConv1DBlock)."""

    def __init__(self, width: int, dilation: int, act: str, padding: str, lookahead: int) -> None:
        super().__init__()
        self.act1 = activation(act)
        self.conv1 = PadConv1d(width, width, 3, dilation=dilation, padding=padding, lookahead=lookahead)
        self.act2 = activation(act)
        self.conv2 = nn.Conv1d(width, width, 1)

    def forward(self, x: Tensor) -> Tensor:  # (B, W, T)
        return x + self.conv2(self.act2(self.conv1(self.act1(x))))


def resnet1d(cfg: BackboneConfig) -> nn.Sequential:
    dilations = [cfg.dilation_growth**i for i in range(cfg.depth)][::-1]  # 9, 3, 1 (reverse_dilation)
    return nn.Sequential(*[ResBlock1D(cfg.width, d, cfg.activation, cfg.padding, cfg.lookahead) for d in dilations])


class ShapeEmbedding(nn.Module):
    """phi(beta): Linear(beta_dim, hidden) + SiLU + Linear(hidden, dim)."""

    def __init__(self, cfg: ShapeEmbedConfig) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(cfg.beta_dim, cfg.hidden), nn.SiLU(), nn.Linear(cfg.hidden, cfg.dim))

    def forward(self, beta: Tensor) -> Tensor:  # (B, beta_dim) -> (B, dim)
        return self.net(beta)


class Encoder(nn.Module):
    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        p, la, w = cfg.padding, cfg.lookahead, cfg.width
        layers: list[nn.Module] = [PadConv1d(cfg.feature_dim, w, 3, padding=p, lookahead=la),
                                   activation(cfg.activation)]
        for _ in range(cfg.down_t):
            layers += [PadConv1d(w, w, 2 * cfg.stride_t, stride=cfg.stride_t, padding=p, lookahead=la), resnet1d(cfg)]
        layers.append(PadConv1d(w, w, 3, padding=p, lookahead=la))
        self.net = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:  # (B, 263, T) -> (B, W, T')
        return self.net(x)


class Decoder(nn.Module):
    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        p, la, w = cfg.padding, cfg.lookahead, cfg.width
        c_in = w + cfg.shape.dim  # 544 for the paper configuration
        layers: list[nn.Module] = [PadConv1d(c_in, w, 3, padding=p, lookahead=la), activation(cfg.activation)]
        for _ in range(cfg.down_t):
            layers += [resnet1d(cfg), nn.Upsample(scale_factor=cfg.stride_t, mode="nearest"),
                       PadConv1d(w, w, 3, padding=p, lookahead=la)]
        layers += [PadConv1d(w, w, 3, padding=p, lookahead=la), activation(cfg.activation),
                   PadConv1d(w, cfg.feature_dim, 3, padding=p, lookahead=la)]
        self.net = nn.Sequential(*layers)

    @property
    def n_blocks(self) -> int:
        """Residual blocks in the decoder (the FiLM hook's block indices run over these)."""
        return sum(len(m) for m in self.net if isinstance(m, nn.Sequential))

    def forward(self, h: Tensor, film: Callable[[int, Tensor], Tensor] | None = None) -> Tensor:
        """(B, W + 32, T') -> (B, 263, T); ``film(i, h)`` is applied after residual block i when given."""
        if film is None:
            return self.net(h)
        i = 0
        for layer in self.net:
            if isinstance(layer, nn.Sequential):  # a ResNet1D
                for block in layer:
                    h = film(i, block(h))
                    i += 1
            else:
                h = layer(h)
        return h


def decode_codes(shape_embed: ShapeEmbedding, decoder: Decoder, c: Tensor, beta: Tensor,
                 film: Callable[[int, Tensor], Tensor] | None = None) -> Tensor:
    """D([c; phi(beta)]): code (B, T', W), beta (B, beta_dim) -> features (B, T, 263) (the backbone's
    decoder, or the style stage's tuned copy of it: ``tuned.TunedDecoder``)."""
    phi = shape_embed(beta.to(c.dtype))  # (B, 32)
    h = torch.cat([c.transpose(1, 2), phi[:, :, None].expand(-1, -1, c.shape[1])], dim=1)  # (B, W + 32, T')
    return decoder(h, film).transpose(1, 2)  # (B, T, 263)


class Backbone(nn.Module):
    """Shape-conditioned FSQ-VAE: ``encode`` -> code c (B, T', W), ``decode(c, beta)`` -> (B, T, 263)."""

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.fsq = FSQ(cfg.fsq.levels, cfg.fsq.eps)
        self.pre_quant = nn.Conv1d(cfg.width, self.fsq.dim, 1)
        self.post_quant = nn.Conv1d(self.fsq.dim, cfg.width, 1)
        self.shape_embed = ShapeEmbedding(cfg.shape)
        self.decoder = Decoder(cfg)
        # Feature normalisation statistics (HumanML3D-style Mean/Std), set by the trainer.
        self.register_buffer("feat_mean", torch.zeros(cfg.feature_dim))  # (263,)
        self.register_buffer("feat_std", torch.ones(cfg.feature_dim))  # (263,)

    @property
    def downsample(self) -> int:
        return self.cfg.stride_t**self.cfg.down_t

    def set_normalization(self, mean: Tensor, std: Tensor) -> None:
        self.feat_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.feat_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def normalize(self, x: Tensor) -> Tensor:  # raw (..., 263) -> normalised
        return (x - self.feat_mean) / self.feat_std

    def denormalize(self, x: Tensor) -> Tensor:  # normalised (..., 263) -> raw
        return x * self.feat_std + self.feat_mean

    def _check(self, x: Tensor) -> None:
        if x.ndim != 3 or x.shape[-1] != self.cfg.feature_dim:
            raise DataError(f"expected motion features (B, T, {self.cfg.feature_dim}), got {tuple(x.shape)}")
        if x.shape[1] % self.downsample or x.shape[1] == 0:
            raise DataError(
                f"window of {x.shape[1]} frames is not a positive multiple of {self.downsample}",
                hint="pad or crop the window (the Stylizer chunks motion into 196-frame windows)",
            )

    def encode_latent(self, x: Tensor) -> Tensor:
        """(B, T, 263) -> pre-quantisation latent (B, T', d)."""
        self._check(x)
        h = self.encoder(x.transpose(1, 2))  # (B, W, T')
        return self.pre_quant(h).transpose(1, 2)  # (B, T', d)

    def quantize(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """(B, T', d) latent -> code c (B, T', W) and indices (B, T')."""
        q, idx = self.fsq(z)  # (B, T', d), (B, T')
        return self.post_quant(q.transpose(1, 2)).transpose(1, 2), idx

    def encode(self, x: Tensor) -> Tensor:
        """(B, T, 263) normalised features -> code c (B, T', W)."""
        return self.quantize(self.encode_latent(x))[0]

    def encode_indices(self, x: Tensor) -> Tensor:
        """(B, T, 263) -> code indices (B, T') in [0, prod(levels))."""
        return self.fsq.codes_to_indices(self.fsq.quantize(self.encode_latent(x).float()))

    def codes_from_indices(self, idx: Tensor) -> Tensor:
        """(B, T') indices -> code c (B, T', W)."""
        q = self.fsq.indices_to_codes(idx).to(self.post_quant.weight.dtype)  # (B, T', d)
        return self.post_quant(q.transpose(1, 2)).transpose(1, 2)

    def decode(self, c: Tensor, beta: Tensor, film: Callable[[int, Tensor], Tensor] | None = None) -> Tensor:
        """Code (B, T', W) and shape vector beta (B, beta_dim) -> features (B, T, 263).

        ``film`` is an optional per-residual-block modulation (``film.DecoderFiLM.hook``)."""
        return decode_codes(self.shape_embed, self.decoder, c, beta, film)

    def forward(self, x: Tensor, beta: Tensor) -> tuple[Tensor, Tensor]:
        """Plain reconstruction: (B, T, 263), (B, beta_dim) -> x_hat (B, T, 263), indices (B, T')."""
        c, idx = self.quantize(self.encode_latent(x))
        return self.decode(c, beta), idx
