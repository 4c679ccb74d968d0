"""The MorphoStyle generator (paper Sec. 3, Fig. 2, S1).

``MorphoStyle`` wires the frozen backbone (E, FSQ, D with phi(beta)), the frozen alignment model
(M, T) and the trainable ``StyleBranch``:

    c  = E(x_c)                                  (B, T/4, W)    frozen, no gradient
    sc = encode_style(x_s, caption)              StyleCode      cacheable per reference and caption
    c' = c + alpha * g(c, s) * r(s)               (B, T/4, W)    MPSM
    x_hat = D([c'; phi(beta)])                    (B, T, 263)    frozen weights, gradient flows through
                                                                 (mpsm.decoder_tune: the branch's own D', trained)

All motion tensors are normalised features (the backbone's Mean/Std); ``caption_emb`` is the raw
384-dim sentence embedding (``text_encoder.py``), projected here by the frozen T. ``alpha = 0``
returns exactly ``reconstruct(x_c, beta)``. Frozen sub-modules stay in eval mode whatever
``train()`` is called with, and have ``requires_grad = False``.

The style stage's optimisation step (``StyleTrainer``, ``StyleBatch``) is ``model/train/style_step.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from morphostyle.model.config import ModelConfig
from morphostyle.model.nets.alignment import AlignmentModel
from morphostyle.model.nets.backbone import Backbone
from morphostyle.model.nets.style import StyleBranch, StyleCode
from morphostyle.model.seeding import seeded


def freeze(module: nn.Module) -> nn.Module:
    """requires_grad False on every parameter, and eval mode."""
    for p in module.parameters():
        p.requires_grad_(False)
    return module.eval()


class MorphoStyle(nn.Module):
    """The full generator: frozen backbone + frozen alignment model + trainable style branch."""

    def __init__(self, cfg: ModelConfig, backbone: Backbone | None = None,
                 alignment: AlignmentModel | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        with seeded(cfg.seed + 1):
            self.backbone = backbone if backbone is not None else Backbone(cfg.backbone)
        self.alignment = alignment if alignment is not None else AlignmentModel(cfg.alignment, cfg.backbone.feature_dim)
        with seeded(cfg.seed):
            self.style = StyleBranch(cfg)
        freeze(self.backbone)
        freeze(self.alignment)
        if self.style.tuned is not None:  # decoder_tune: start from the trained decoder (a checkpoint overrides it)
            self.style.tuned.copy_from(self.backbone)

    def train(self, mode: bool = True) -> MorphoStyle:
        super().train(mode)
        self.backbone.eval()
        self.alignment.eval()
        return self

    def frozen_modules(self) -> dict[str, nn.Module]:
        return {"backbone": self.backbone, "alignment": self.alignment}

    # ------------------------------------------------------------------------------ style side

    @torch.no_grad()
    def routing_target(self, x_s: Tensor, caption_emb: Tensor | None = None,
                       has_caption: Tensor | None = None) -> Tensor:
        """Alignment-space target (B, E): T(caption), or M(x_s) where there is no caption."""
        use_text = self.cfg.routing.use_text and caption_emb is not None
        if not use_text:
            return self.alignment.encode_motion(x_s)
        zt = self.alignment.encode_text(caption_emb.to(x_s.dtype))  # (B, E)
        if has_caption is None or bool(has_caption.all()):
            return zt
        zm = self.alignment.encode_motion(x_s)  # (B, E)
        return torch.where(has_caption[:, None], zt, zm)

    def encode_style(self, x_s: Tensor, caption_emb: Tensor | None = None, has_caption: Tensor | None = None,
                     drop: Tensor | None = None, residual_scale: float | None = None,
                     generator: torch.Generator | None = None,
                     routed: tuple[Tensor, Tensor] | None = None) -> StyleCode:
        """Style reference (B, T_s, 263) + caption embedding (B, 384) -> StyleCode (cache it).

        ``routed`` = ``route(x_s, caption_emb)`` computed earlier (the routing is frozen and costs 22
        passes of M, most of a small-config training step).
        """
        skip = routed is not None or not self.cfg.routing.enabled
        target = None if skip else self.routing_target(x_s, caption_emb, has_caption)  # (B, E)
        return self.style.encode(x_s, target, self.alignment.encode_motion, drop, residual_scale, generator, routed)

    @torch.no_grad()
    def route(self, x_s: Tensor, caption_emb: Tensor | None = None,
              has_caption: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Routing only: scores (B, 22) and the K kept joints (B, K) for a reference and caption."""
        if self.style.router is None:
            raise ValueError("this model was trained without routing (routing.enabled = False)")
        scores = self.style.router.scores(x_s, self.routing_target(x_s, caption_emb, has_caption),
                                          self.alignment.encode_motion)
        return scores, self.style.router.select(scores)

    # ---------------------------------------------------------------------------- content side

    @torch.no_grad()
    def encode_content(self, x_c: Tensor) -> Tensor:
        """(B, T, 263) -> codes c (B, T/4, W) of the frozen backbone."""
        return self.backbone.encode(x_c)

    def decode(self, c: Tensor, beta: Tensor, film: Callable[[int, Tensor], Tensor] | None = None) -> Tensor:
        """(B, T/4, W), (B, beta_dim) -> (B, T, 263) by this model's decoder (the backbone's, or the tuned
        copy with ``mpsm.decoder_tune``); gradients flow to c."""
        if self.style.tuned is not None:
            return self.style.tuned(c, beta, film)
        return self.backbone.decode(c, beta, film)

    @torch.no_grad()
    def reconstruct(self, x_c: Tensor, beta: Tensor) -> Tensor:
        """The plain (un-stylised) reconstruction on body beta: (B, T, 263)."""
        return self.decode(self.backbone.encode(x_c), beta)

    def stylize(self, x_c: Tensor, style: StyleCode | Tensor, beta: Tensor,
                alpha: float | Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Content (B, T, 263), style code (B, S) or StyleCode, beta (B, beta_dim), alpha ->
        x_hat (B, T, 263), c' (B, T/4, W), gate (B, T/4, 1). alpha None = the config's training alpha."""
        s = style.s if isinstance(style, StyleCode) else style  # (B, S)
        a = self.cfg.mpsm.alpha_train if alpha is None else alpha
        c = self.encode_content(x_c)  # (B, T/4, W)
        c_prime, gate = self.style.inject(c, s, a)
        film = self.style.film.hook(s, gate, a) if self.style.film is not None else None
        return self.decode(c_prime, beta, film), c_prime, gate

    def forward(self, x_c: Tensor, x_s: Tensor, caption_emb: Tensor | None, beta: Tensor,
                alpha: float | Tensor | None = None) -> Tensor:
        """x_c (B, T, 263), x_s (B, T_s, 263), caption_emb (B, 384) or None, beta (B, beta_dim) -> (B, T, 263)."""
        return self.stylize(x_c, self.encode_style(x_s, caption_emb), beta, alpha)[0]
