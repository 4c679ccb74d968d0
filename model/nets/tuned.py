"""The style stage's own decoder (ours, beyond the paper): ``mpsm.decoder_tune = True``.

The paper freezes the backbone's decoder D, so the style branch can show only what a shifted code
decodes to. With ``decoder_tune`` the style branch owns a copy D' of the decoder and its shape
embedding phi, initialised from the trained backbone and fine-tuned with the style branch (at
``optim.lr_mult_decoder`` times its learning rate). The backbone's encoder and FSQ stay frozen, so
the content codes c = E(x) are unchanged. D' decodes every output of this model, the plain
reconstruction (alpha = 0) included, so alpha = 0 is still exactly "decode the unshifted codes" (with D').
An extra loss term keeps D' an honest reconstructor: L_plain = |D'(E(x_c), beta) - x_plain|_1, the
content in its own style on body beta (``loss.w_plain``, ``train/style_step.py``).
Shapes: c (B, T', W), beta (B, beta_dim), output (B, T, 263).
"""

from __future__ import annotations

from collections.abc import Callable

from torch import Tensor, nn

from morphostyle.model.config import BackboneConfig
from morphostyle.model.nets.backbone import Backbone, Decoder, ShapeEmbedding, decode_codes


class TunedDecoder(nn.Module):
    """phi and D, trainable: ``forward(c, beta, film)`` -> (B, T, 263), as ``Backbone.decode``."""

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        self.shape_embed = ShapeEmbedding(cfg.shape)
        self.decoder = Decoder(cfg)

    def copy_from(self, backbone: Backbone) -> TunedDecoder:
        """Start from the backbone's trained phi and D (before training; a checkpoint overrides it)."""
        self.shape_embed.load_state_dict(backbone.shape_embed.state_dict())  # copies the tensors
        self.decoder.load_state_dict(backbone.decoder.state_dict())
        return self

    def forward(self, c: Tensor, beta: Tensor, film: Callable[[int, Tensor], Tensor] | None = None) -> Tensor:
        return decode_codes(self.shape_embed, self.decoder, c, beta, film)  # (B, T, 263)
