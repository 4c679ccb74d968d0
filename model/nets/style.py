"""The style branch: E_s + null token, joint routing, fusion and MPSM as one module (paper Sec. 3.2-3.3).

``StyleBranch`` owns every trainable parameter of MorphoStyle's generator (the backbone and the
alignment model are frozen and live in ``morphostyle.py``). ``encode`` turns a style reference
(normalised features), the alignment-space target (the caption's T-embedding, or M(x_s) without a
caption) and the frozen motion encoder M into a ``StyleCode``: s_g = E_s(x_s), the routed joints
and s_j, s = s_g + lambda * MLP([s_g; s_j]), and, with style dropout, the null token in place of
s for the dropped samples. The code depends on the reference, the caption, lambda and the weights,
not on alpha or the content, so the runtime computes it once per reference and caches it.
``inject`` applies MPSM to content codes. ``param_groups`` splits the parameters into the base
group and the routing/fusion MLPs that train at 5x the learning rate. The paper's ablations are
configuration switches of the same branch: ``mpsm.injection`` ("concat", "adain": ``injection.py``),
``mpsm.use_gate = False`` (g = 1), ``routing.enabled = False`` (no router, no fusion: s = s_g) and
``routing.k = 22`` (all joints); a checkpoint stores its configuration, so it loads as what it is.
Beyond the paper, ``mpsm.decoder_film`` adds a FiLM head on the decoder (``film.py``) and
``mpsm.decoder_tune`` an own, fine-tuned copy of the decoder (``tuned.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor, nn

from morphostyle.model.config import ModelConfig
from morphostyle.model.nets.film import DecoderFiLM
from morphostyle.model.nets.fusion import StyleFusion
from morphostyle.model.nets.injection import build_injection
from morphostyle.model.nets.routing import JointRouter
from morphostyle.model.nets.style_encoder import NullStyle, StyleEncoder
from morphostyle.model.nets.tuned import TunedDecoder


@dataclass
class StyleCode:
    """A batch of style codes and how they were formed (cacheable; all tensors share batch dim B)."""

    s: Tensor  # (B, S) fused style code fed to MPSM (the null token where dropped)
    s_g: Tensor  # (B, S) global code, un-dropped (SupCon sees this)
    s_j: Tensor  # (B, J) routed joint code
    joints: Tensor  # (B, K) int64 routed joint indices, ascending
    scores: Tensor  # (B, 22) cosine of each masked joint with the target
    dropped: Tensor  # (B,) bool, True where s is the null token

    def detach(self) -> StyleCode:
        return StyleCode(**{f.name: getattr(self, f.name).detach() for f in fields(self)})

    def to(self, device: torch.device | str) -> StyleCode:
        return StyleCode(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def index(self, idx: Tensor | slice | list[int]) -> StyleCode:
        return StyleCode(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    @staticmethod
    def cat(codes: list[StyleCode]) -> StyleCode:
        return StyleCode(**{f.name: torch.cat([getattr(c, f.name) for c in codes]) for f in fields(StyleCode)})


class StyleBranch(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        se, rt = cfg.style_encoder, cfg.routing
        self.encoder = StyleEncoder(se, cfg.backbone.feature_dim)
        self.null = NullStyle(se.style_dim, se.dropout_p)
        # Without routing (ablation) neither the router nor the fusion exists: s = s_g.
        self.router = JointRouter(rt) if rt.enabled else None
        self.fusion = StyleFusion(cfg.fusion, se.style_dim, rt.joint_dim) if rt.enabled else None
        # MPSM, or an ablation's injection (injection.py); the attribute keeps its name for every kind.
        self.mpsm = build_injection(cfg.mpsm, cfg.backbone.width, se.style_dim, cfg.backbone.padding,
                                    cfg.backbone.lookahead)
        # Optional FiLM of the frozen decoder's residual blocks (film.py): one per block, down_t * depth.
        n_blocks = cfg.backbone.down_t * cfg.backbone.depth
        self.film = (DecoderFiLM(se.style_dim, cfg.backbone.width, n_blocks, cfg.mpsm.film_hidden)
                     if cfg.mpsm.decoder_film else None)
        # Optional own copy of the decoder, fine-tuned with the branch (tuned.py); None = the frozen one.
        self.tuned = TunedDecoder(cfg.backbone) if cfg.mpsm.decoder_tune else None

    def encode(self, x_s: Tensor, target: Tensor | None, motion_encoder: nn.Module, drop: Tensor | None = None,
               residual_scale: float | None = None, generator: torch.Generator | None = None,
               routed: tuple[Tensor, Tensor] | None = None) -> StyleCode:
        """Style reference (B, T, 263), alignment target (B, E) -> StyleCode.

        ``drop`` (B,) bool forces style dropout; when None it is sampled (Bernoulli(p)) in training
        mode and off in eval mode. ``routed`` = precomputed (scores (B, 22), joints (B, K)) skips the
        22 frozen M passes (they depend only on the reference and the caption: a trainer caches them).
        """
        b = x_s.shape[0]
        s_g = self.encoder(x_s)  # (B, S)
        if not self.cfg.routing.enabled:  # "w/o routing" ablation: s = s_g, no joints
            joints = torch.zeros(b, 0, dtype=torch.int64, device=x_s.device)  # (B, 0)
            scores = s_g.new_zeros(b, 22)  # (B, 22)
            s_j = s_g.new_zeros(b, self.cfg.routing.joint_dim)  # (B, J)
            s = s_g
        elif routed is None:
            scores = self.router.scores(x_s, target, motion_encoder)  # (B, 22)
            joints = self.router.select(scores)  # (B, K)
        else:
            scores, joints = routed
        if self.cfg.routing.enabled:
            s_j = self.router.embed(x_s, joints)  # (B, J)
            s = self.fusion(s_g, s_j, residual_scale)  # (B, S)
        if drop is None:
            drop = self.null.drop_mask(b, x_s.device, generator) if self.training else torch.zeros(
                b, dtype=torch.bool, device=x_s.device)
        s = self.null(s, drop)
        return StyleCode(s=s, s_g=s_g, s_j=s_j, joints=joints, scores=scores, dropped=drop)

    def null_code(self, batch: int) -> Tensor:
        """(B, S) the null style (no reference)."""
        return self.null.token[None].expand(batch, -1)

    def inject(self, c: Tensor, s: Tensor, alpha: float | Tensor = 1.0) -> tuple[Tensor, Tensor]:
        """MPSM: codes (B, T', W), style (B, S) -> c' (B, T', W), gate (B, T', 1)."""
        return self.mpsm(c, s, alpha)

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        """{'base': ..., 'boosted': routing f_j + identity embeddings + fusion MLP (5x lr),
        'decoder': the tuned decoder (``optim.lr_mult_decoder``; empty without ``decoder_tune``)}."""
        boosted = [p for m in (self.router, self.fusion) if m is not None for p in m.parameters()]
        decoder = list(self.tuned.parameters()) if self.tuned is not None else []
        ids = {id(p) for p in boosted + decoder}
        base = [p for p in self.parameters() if id(p) not in ids]
        return {"base": base, "boosted": boosted, "decoder": decoder}
