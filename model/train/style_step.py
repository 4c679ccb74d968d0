"""The style stage's optimisation step: one batch (``StyleBatch``) and the trainer (``StyleTrainer``).

``StyleTrainer`` holds the generator (``nets.generator.MorphoStyle``), the frozen guidance classifiers
(style classifier A and the content classifier), AdamW with the 5x routing/fusion group, the warm-up +
cosine schedule, gradient clipping and bfloat16 autocast on CUDA (never on CPU); ``step(batch, epoch)``
runs one optimisation step on a ``StyleBatch`` and returns the loss dict. How a batch is formed: x* is
the content clip performed in the reference's style (the Bandai content x style grid, time-aligned to
x_c), on the target body beta; rows without such a target (``has_target`` False) train only the label
and shape terms. Rows whose style was dropped to the null token are trained towards ``x_plain`` (the
content in its own style on the target body) when given, and are excluded from the style-guidance term.
With ``mpsm.decoder_tune`` the branch's own decoder trains too, and L_plain (the alpha-0 output against
x_plain, ``loss.w_plain``) keeps it a reconstructor.
The loop around it (data, validation, checkpoints) is ``train/style.py``; in distributed training it
sets ``loss_fn`` to the DDP-wrapped ``loss_terms`` (``common.Dist.wrap``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor, nn

from morphostyle.model.config import OptimConfig
from morphostyle.model.nets.generator import MorphoStyle, freeze
from morphostyle.model.train import losses as L
from morphostyle.model.train.optim import build_optimizer, clip_gradients, set_lr
from morphostyle.motion.features import recover_from_ric
from morphostyle.motion.skeleton import BONE_LENGTHS


@dataclass
class StyleBatch:
    """One style-stage batch; all motion tensors are normalised features of the same window length T."""

    x_c: Tensor  # (B, T, 263) content on the canonical (neutral) body
    x_s: Tensor  # (B, T_s, 263) style reference
    beta: Tensor  # (B, beta_dim) target body
    style_label: Tensor  # (B,) int64 style label of x_s, -1 if unknown
    content_label: Tensor  # (B,) int64 content label of x_c, -1 if unknown
    bone_target: Tensor  # (B, 21) bone lengths of the target body (metres)
    caption_emb: Tensor | None = None  # (B, 384) sentence embedding of the reference's caption
    has_caption: Tensor | None = None  # (B,) bool; None = all rows have one
    x_target: Tensor | None = None  # (B, T, 263) x*: content in the reference's style on body beta
    has_target: Tensor | None = None  # (B,) bool; None = all rows have x* (when x_target is given)
    x_plain: Tensor | None = None  # (B, T, 263) content in its own style on body beta (null-style target)
    bone_neutral: Tensor | None = None  # (B, 21) neutral body's bone lengths; None = canonical skeleton
    routed: tuple[Tensor, Tensor] | None = None  # cached MorphoStyle.route(x_s, caption_emb): (B, 22), (B, K)

    def to(self, device: torch.device | str) -> StyleBatch:
        def move(v):
            if isinstance(v, tuple):
                return tuple(t.to(device) for t in v)
            return v.to(device) if torch.is_tensor(v) else v

        return StyleBatch(**{f.name: move(getattr(self, f.name)) for f in fields(self)})


def _all(n: int, device: torch.device) -> Tensor:
    return torch.ones(n, dtype=torch.bool, device=device)


class StyleTrainer:
    """Optimises the style branch of ``model`` with every loss term of the paper."""

    def __init__(self, model: MorphoStyle, style_classifier: nn.Module, content_classifier: nn.Module,
                 total_steps: int, steps_per_epoch: int = 1, optim: OptimConfig | None = None) -> None:
        self.model = model
        self.cfg = model.cfg
        self.style_classifier = freeze(style_classifier)
        self.content_classifier = freeze(content_classifier)
        # the run's optimiser settings: the config's style_optim unless the trainer's --lr/--warmup/--batch override it
        self.optim_cfg = optim or self.cfg.style_optim
        self.optimizer = build_optimizer(model.style.param_groups(), self.optim_cfg)
        self.total_steps = total_steps
        self.steps_per_epoch = max(1, steps_per_epoch)
        self.step_count = 0
        self.device = next(model.style.parameters()).device
        self.amp = self.optim_cfg.amp and self.device.type == "cuda"
        self.loss_fn = self.loss_terms  # what step() calls: (batch, epoch, generator) -> (total, terms)

    def loss_terms(self, batch: StyleBatch, epoch: float,
                   generator: torch.Generator | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """Weighted total loss and its (unweighted) terms for one batch."""
        m, lc = self.model, self.cfg.loss
        b, dev = batch.x_c.shape[0], batch.x_c.device
        with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=self.amp):
            sc = m.encode_style(batch.x_s, batch.caption_emb, batch.has_caption, generator=generator,
                                routed=batch.routed)
            x_hat, c_prime, gate = m.stylize(batch.x_c, sc, batch.beta, self.cfg.mpsm.alpha_train)
        x_hat, c_prime = x_hat.float(), c_prime.float()
        terms: dict[str, Tensor] = {}

        # L_rec towards x* (or towards x_plain for rows whose style was dropped).
        target, has = batch.x_target, batch.has_target
        if target is not None and has is None:
            has = _all(b, dev)
        if batch.x_plain is not None:
            target = batch.x_plain if target is None else torch.where(sc.dropped[:, None, None], batch.x_plain, target)
            has = torch.where(sc.dropped, _all(b, dev), has if has is not None else ~_all(b, dev))
        elif has is not None:
            has = has & ~sc.dropped
        if target is not None and bool(has.any()):
            c_star = m.encode_content(target).float()
            terms["rec"], terms["rec_code"] = L.reconstruction_loss(x_hat, target, c_prime, c_star, lc.w_rec_code, has)
        else:
            terms["rec"] = terms["rec_code"] = x_hat.sum() * 0.0

        terms["supcon"] = L.supcon(sc.s_g.float(), batch.style_label, lc.supcon_tau)
        with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=self.amp):
            content_logits = self.content_classifier(x_hat)
            style_logits = self.style_classifier(x_hat)
        terms["content_ce"] = L.classifier_ce(content_logits, batch.content_label)
        terms["style_ce"] = L.classifier_ce(style_logits, batch.style_label, ~sc.dropped)

        raw = m.backbone.denormalize(x_hat).float()  # (B, T, 263)
        joints = recover_from_ric(raw)  # (B, T, 22, 3)
        lengths = L.bone_lengths(joints)  # (B, T, 21)
        terms["bone"] = L.bone_loss(lengths, batch.bone_target.float()).mean()
        neutral = batch.bone_neutral
        if neutral is None:
            neutral = torch.as_tensor(BONE_LENGTHS[1:], dtype=torch.float32, device=dev).expand(b, -1)
        l_dir, l_mag, valid = L.shape_direction_losses(lengths, neutral.float(), batch.bone_target.float(),
                                                       lc.mag_gamma, lc.min_shape_delta)
        terms["dir"] = L.masked_mean(l_dir, valid) if bool(valid.any()) else l_dir.sum() * 0.0
        terms["mag"] = L.masked_mean(l_mag, valid) if bool(valid.any()) else l_mag.sum() * 0.0

        w_style = L.style_guidance_weight(lc, epoch)
        total = (terms["rec"] + terms["rec_code"] + lc.w_supcon * terms["supcon"] + lc.w_content * terms["content_ce"]
                 + w_style * terms["style_ce"] + lc.w_bone * terms["bone"] + lc.w_dir * terms["dir"]
                 + lc.w_mag * terms["mag"])
        if m.style.tuned is not None and batch.x_plain is not None:  # decoder_tune: keep alpha 0 a reconstruction
            with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=self.amp):
                x_rec = m.decode(m.encode_content(batch.x_c), batch.beta)  # (B, T, 263)
            terms["plain"] = L.masked_mean(L.l1_per_sample(x_rec.float(), batch.x_plain), None)
            total = total + lc.w_plain * terms["plain"]
        if lc.w_foot > 0:  # off by default: the total is then what it was before the term existed
            terms["foot"] = L.foot_slide(joints, raw[..., -4:]).mean()
            total = total + lc.w_foot * terms["foot"]
        if lc.w_root > 0 and target is not None and bool(has.any()):  # off by default, as L_foot
            raw_target = m.backbone.denormalize(target).float()  # (B, T, 263)
            terms["root"] = L.masked_mean(L.root_motion_loss(raw, raw_target), has)
            total = total + lc.w_root * terms["root"]
        terms["gate_mean"] = gate.detach().float().mean()
        terms["w_style"] = torch.tensor(w_style)
        return total, terms

    def step(self, batch: StyleBatch, epoch: float | None = None,
             generator: torch.Generator | None = None) -> dict[str, float]:
        """One optimisation step; returns the loss terms, the total, the lr and the gradient norm."""
        self.model.train()
        ep = self.step_count / self.steps_per_epoch if epoch is None else epoch
        lr = set_lr(self.optimizer, self.step_count, self.optim_cfg, self.total_steps)
        self.optimizer.zero_grad(set_to_none=True)
        total, terms = self.loss_fn(batch, ep, generator)
        total.backward()
        grad_norm = clip_gradients(self.model.style.parameters(), self.optim_cfg.grad_clip)
        self.optimizer.step()
        self.step_count += 1
        out = {k: float(v.detach()) for k, v in terms.items()}
        out.update(total=float(total.detach()), lr=lr, grad_norm=grad_norm, step=self.step_count, epoch=ep)
        return out
