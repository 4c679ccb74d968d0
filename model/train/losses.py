"""Every training loss of MorphoStyle and of its auxiliary models (paper Sec. 3.4, S1).

Notation: x* the target (the content clip in the reference's style, on the target body), x_hat the
output, c' the stylised codes, E(x*) the frozen backbone's code of the target, all features
normalised; ``raw(.)`` de-normalises with the backbone's Mean/Std; ``len(x)`` (B, T, 21) are the 21
bone lengths of ``recover_from_ric(raw(x))`` (bone b from joint PARENTS[b] to b), ``mean_t`` the
time average; l_n, l_t (B, 21) the bone lengths of the neutral and the target body (metres).

    L_rec   = mean |x_hat - x*| + w_code * mean |c' - E(x*)|                  (w_code = 0.5)
    L_cl    = SupCon(normalize(s_g), style labels, tau)                         (w = 0.15, tau = 0.1)
              = mean_i -1/|P(i)| sum_{p in P(i)} log( exp(z_i.z_p / tau) / sum_{a != i} exp(z_i.z_a / tau) )
              over anchors i with at least one positive P(i) = {p != i : y_p = y_i}
    L_cont  = CE(content_classifier(x_hat), content label of x_c)              (w = 0.05)
    L_sty   = CE(style_classifier_A(x_hat), style label of x_s)                (w = 0.05 * min(1, epoch / 3))
    L_bone  = mean_{t, b} (100 * (len(x_hat)_{t,b} - l_t,b))^2                  (cm^2; w = 0.05, ours)
    d_hat   = mean_t len(x_hat) - l_n,   d = l_t - l_n                          (bone-length space)
    L_dir   = 1 - cos(d_hat, d)                                                 (w = 0.5)
    L_mag   = | |d_hat| / |d| - 1 | ** gamma                                    (w = 0.25, gamma = 1.5)
    L_foot  = sum_{t,f} c_{t,f} |v_xz(x_hat)_{t,f}| / sum_{t,f} c_{t,f}        (m/s; w = 0: ours, off by default)
              c = the output's own decoded foot contacts (detached, clipped to [0, 1]), f = left/right ankle
              and toe, v_xz the horizontal speed of that joint of recover_from_ric(raw(x_hat)) at 20 fps
    L_root  = mean_t |v_r(x_hat) - v_r(x*)| + |w_r(x_hat) - w_r(x*)|          (m/s + rad/s; w = 0: ours, off)
              v_r the root's linear velocity in its heading frame, w_r its yaw rate (feature channels 1-2, 0)

L_dir and L_mag (the "neutral-to-target direction" terms) are computed only for bodies with
|d| > ``min_shape_delta`` (2 mm): for a body at the neutral shape the direction is undefined. The
paper states these losses in words only; working in bone-length space makes them independent of
the style (which changes poses, not bones) and scale-free (L_mag is a ratio). Per-sample masks let
a batch mix samples that have a target x* with samples that only have labels. The alignment model
uses ``info_nce``: symmetric cross-entropy of the cosine logits / tau, with identical captions in
a batch counted as positives (soft targets) rather than as negatives.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from morphostyle.model.config import LossConfig
from morphostyle.motion.features import recover_from_ric
from morphostyle.motion.skeleton import PARENTS

_CHILD = torch.arange(1, len(PARENTS))  # (21,)
_PARENT = torch.tensor(PARENTS[1:])  # (21,)


def masked_mean(per_sample: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of (B,) values over mask (B,) bool; 0 (keeping the graph) if the mask is empty."""
    if mask is None:
        return per_sample.mean()
    m = mask.to(per_sample.dtype)
    return (per_sample * m).sum() / m.sum().clamp_min(1.0)


def l1_per_sample(a: Tensor, b: Tensor) -> Tensor:
    """(B, ...) -> (B,) mean absolute difference."""
    return (a - b).abs().flatten(1).mean(dim=1)


def reconstruction_loss(x_hat: Tensor, x_star: Tensor, c_prime: Tensor, c_star: Tensor, w_code: float,
                        mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """L_rec terms: feature L1 and code L1, each averaged over samples with ``mask``."""
    return masked_mean(l1_per_sample(x_hat, x_star), mask), w_code * masked_mean(l1_per_sample(c_prime, c_star), mask)


def supcon(z: Tensor, labels: Tensor, tau: float, valid: Tensor | None = None) -> Tensor:
    """Supervised contrastive loss (Khosla et al. 2020, L_out): z (B, D), labels (B,) int -> scalar.

    Rows with ``valid`` False (or label < 0) are neither anchors nor contrasted against.
    """
    keep = labels >= 0 if valid is None else valid & (labels >= 0)
    z, labels = F.normalize(z[keep].float(), dim=-1), labels[keep]
    n = z.shape[0]
    if n < 2:
        return z.sum() * 0.0
    logits = z @ z.T / tau  # (n, n)
    eye = torch.eye(n, dtype=torch.bool, device=z.device)
    logits = logits.masked_fill(eye, float("-inf"))
    log_prob = logits - torch.logsumexp(logits, dim=1, keepdim=True)  # (n, n)
    pos = (labels[:, None] == labels[None, :]) & ~eye  # (n, n)
    n_pos = pos.sum(dim=1)
    anchors = n_pos > 0
    if not anchors.any():
        return z.sum() * 0.0
    per_anchor = -(log_prob.masked_fill(~pos, 0.0)).sum(dim=1)[anchors] / n_pos[anchors]
    return per_anchor.mean()


def info_nce(zm: Tensor, zt: Tensor, tau: float, same: Tensor | None = None) -> Tensor:
    """Symmetric InfoNCE: unit motion (B, E) and text (B, E) embeddings -> scalar.

    ``same`` (B, B) bool marks pairs with identical captions; they are positives (soft targets).
    """
    logits = zm.float() @ zt.float().T / tau  # (B, B)
    b = logits.shape[0]
    target = torch.eye(b, device=logits.device)
    if same is not None:
        target = (same.to(logits.device) | target.bool()).float()
    target = target / target.sum(dim=1, keepdim=True)
    loss_m = -(target * F.log_softmax(logits, dim=1)).sum(dim=1).mean()
    loss_t = -(target.T * F.log_softmax(logits.T, dim=1)).sum(dim=1).mean()
    return 0.5 * (loss_m + loss_t)


def classifier_ce(logits: Tensor, labels: Tensor, mask: Tensor | None = None) -> Tensor:
    """Cross-entropy over rows with label >= 0 (and ``mask``); 0 if there are none."""
    keep = labels >= 0 if mask is None else mask & (labels >= 0)
    if not keep.any():
        return logits.sum() * 0.0
    return F.cross_entropy(logits[keep].float(), labels[keep])


def style_guidance_weight(cfg: LossConfig, epoch: float) -> float:
    """w_style ramped linearly from 0 at epoch 0 to its full value at ``style_ramp_epochs``."""
    if cfg.style_ramp_epochs <= 0:
        return cfg.w_style
    return cfg.w_style * min(1.0, max(0.0, epoch / cfg.style_ramp_epochs))


def bone_lengths(joints: Tensor) -> Tensor:
    """Joint positions (..., 22, 3) -> the 21 bone lengths (..., 21)."""
    child, parent = _CHILD.to(joints.device), _PARENT.to(joints.device)
    return (joints[..., child, :] - joints[..., parent, :]).norm(dim=-1)


def feature_bone_lengths(x_raw: Tensor) -> Tensor:
    """De-normalised features (B, T, 263) -> bone lengths (B, T, 21) of the recovered joints (metres)."""
    return bone_lengths(recover_from_ric(x_raw.float()))


FOOT_JOINTS = (7, 10, 8, 11)  # left ankle, left toe, right ankle, right toe: the contact channels' order
FPS = 20.0  # feature rows per second


def foot_slide(joints: Tensor, contacts: Tensor) -> Tensor:
    """L_foot per sample: global joints (B, T, 22, 3) metres and decoded contacts (B, T, 4) -> (B,) the mean
    horizontal speed (m/s) of each foot joint over the frames its contact claims, weighted by the claim.

    The contacts are detached, so the term moves the feet, never the claims; a sample claiming no
    contact costs 0."""
    feet = joints[:, :, list(FOOT_JOINTS)][..., [0, 2]]  # (B, T, 4, 2)
    v = (feet[:, 1:] - feet[:, :-1]).norm(dim=-1) * FPS  # (B, T-1, 4)
    w = contacts[:, :-1].detach().clamp(0.0, 1.0)  # (B, T-1, 4)
    return (w * v).sum(dim=(1, 2)) / w.sum(dim=(1, 2)).clamp_min(1.0)


def root_motion_loss(raw_hat: Tensor, raw_target: Tensor) -> Tensor:
    """L_root per sample: de-normalised features (B, T, 263) of the output and of its target -> (B,) the mean
    distance of the root's velocity, |v_xz(x_hat) - v_xz(x*)| in m/s plus |w(x_hat) - w(x*)| in rad/s.

    HumanML3D's channels 1-2 are the root's linear velocity in its own heading frame (m per row) and
    channel 0 its yaw rate (rad per row), so the term holds the output's travel to the target's: a
    foot term can then not be met by slowing the whole body."""
    dv = (raw_hat[..., 1:3] - raw_target[..., 1:3]).norm(dim=-1) * FPS  # (B, T) m/s
    dw = (raw_hat[..., 0] - raw_target[..., 0]).abs() * FPS  # (B, T) rad/s
    return (dv + dw).mean(dim=1)


def bone_loss(lengths: Tensor, target: Tensor) -> Tensor:
    """L_bone per sample: lengths (B, T, 21), target body (B, 21) metres -> (B,) MSE in cm^2."""
    return ((100.0 * (lengths - target[:, None, :])) ** 2).mean(dim=(1, 2))


def shape_direction_losses(lengths: Tensor, neutral: Tensor, target: Tensor, gamma: float,
                           min_delta: float) -> tuple[Tensor, Tensor, Tensor]:
    """L_dir and L_mag per sample, and which samples they apply to.

    lengths (B, T, 21) of the output, neutral (B, 21), target (B, 21) -> (B,), (B,), valid (B,) bool.
    """
    d_hat = lengths.mean(dim=1) - neutral  # (B, 21)
    d = target - neutral  # (B, 21)
    d_norm = d.norm(dim=-1)  # (B,)
    valid = d_norm > min_delta
    l_dir = 1.0 - F.cosine_similarity(d_hat, d, dim=-1, eps=1e-8)
    ratio = d_hat.norm(dim=-1) / d_norm.clamp_min(min_delta)
    l_mag = (ratio - 1.0).abs().clamp_min(1e-12) ** gamma
    return l_dir, l_mag, valid
