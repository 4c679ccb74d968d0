"""Losses on known cases: SupCon, InfoNCE, bone lengths, direction/magnitude, schedule and ramp."""

from __future__ import annotations

import math

import numpy as np
import torch

from morphostyle.model.config import PAPER, LossConfig
from morphostyle.model.train import losses as L
from morphostyle.model.train.optim import warmup_cosine
from morphostyle.motion import features as F
from morphostyle.motion.skeleton import BONE_LENGTHS, PARENTS


def _supcon_reference(z: np.ndarray, y: np.ndarray, tau: float) -> float:
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    losses = []
    for i in range(len(z)):
        pos = [p for p in range(len(z)) if p != i and y[p] == y[i]]
        if not pos:
            continue
        denom = sum(math.exp(z[i] @ z[a] / tau) for a in range(len(z)) if a != i)
        losses.append(-np.mean([math.log(math.exp(z[i] @ z[p] / tau) / denom) for p in pos]))
    return float(np.mean(losses))


def test_supcon_known_case():
    e = torch.tensor([1.0, 0.0, 0.0])
    z = torch.stack([e, e, -e, -e])
    # each anchor: one positive at cosine 1, two negatives at cosine -1
    loss = L.supcon(z, torch.tensor([0, 0, 1, 1]), tau=0.5)
    assert abs(float(loss) - math.log(1 + 2 * math.exp(-4))) < 1e-6
    # labels crossing the clusters: the positive is at cosine -1, one negative at 1, one at -1
    bad = L.supcon(z, torch.tensor([0, 1, 0, 1]), tau=0.5)
    assert abs(float(bad) - (2 + math.log(math.exp(2) + 2 * math.exp(-2)))) < 1e-5


def test_supcon_matches_a_reference_loop():
    g = torch.Generator().manual_seed(3)
    z = torch.randn(9, 5, generator=g)
    y = torch.tensor([0, 1, 2, 0, 1, 0, 3, 1, 2])  # label 3 is a singleton: not an anchor
    got = float(L.supcon(z, y, 0.5))
    assert abs(got - _supcon_reference(z.numpy().astype(np.float64), y.numpy(), 0.5)) < 1e-5
    assert float(L.supcon(z[:1], y[:1], 0.1)) == 0.0


def test_info_nce_prefers_matching_pairs():
    g = torch.Generator().manual_seed(0)
    z = torch.nn.functional.normalize(torch.randn(6, 8, generator=g), dim=-1)
    good = L.info_nce(z, z, 0.07)
    shuffled = L.info_nce(z, z.roll(1, dims=0), 0.07)
    assert float(good) < float(shuffled)
    same = torch.eye(6, dtype=torch.bool)
    assert torch.allclose(L.info_nce(z, z, 0.07, same), good)


def _rest_walk(frames: int = 12) -> np.ndarray:
    off = F.canonical_offsets()
    rest = np.zeros((22, 3))
    for j in range(1, 22):
        rest[j] = rest[PARENTS[j]] + off[j]
    pos = np.repeat(rest[None], frames, 0)
    pos[:, :, 2] += np.arange(frames)[:, None] * 0.05
    pos[:, :, 1] += 1.0
    return pos


def test_bone_lengths_of_recovered_features():
    x = torch.tensor(F.extract_features(_rest_walk()), dtype=torch.float32)[None]  # (1, 11, 263)
    lengths = L.feature_bone_lengths(x)  # (1, 11, 21)
    canon = torch.tensor(BONE_LENGTHS[1:], dtype=torch.float32)
    assert torch.allclose(lengths[0], canon.expand_as(lengths[0]), atol=1e-5)
    assert float(L.bone_loss(lengths, canon[None]).max()) < 1e-6
    assert abs(float(L.bone_loss(lengths, canon[None] + 0.01)[0]) - 1.0) < 1e-3  # 1 cm off -> 1 cm^2


def test_direction_and_magnitude():
    neutral = torch.tensor(BONE_LENGTHS[1:], dtype=torch.float32)[None]
    target = neutral * 1.2
    d = target - neutral
    at_target = target[:, None].expand(1, 5, 21)
    l_dir, l_mag, valid = L.shape_direction_losses(at_target, neutral, target, 1.5, 0.002)
    assert bool(valid[0]) and float(l_dir[0]) < 1e-6 and float(l_mag[0]) < 1e-6
    overshoot = (neutral + 2 * d)[:, None].expand(1, 5, 21)
    l_dir, l_mag, _ = L.shape_direction_losses(overshoot, neutral, target, 1.5, 0.002)
    assert float(l_dir[0]) < 1e-6 and abs(float(l_mag[0]) - 1.0) < 1e-5
    backwards = (neutral - d)[:, None].expand(1, 5, 21)
    l_dir, _, _ = L.shape_direction_losses(backwards, neutral, target, 1.5, 0.002)
    assert abs(float(l_dir[0]) - 2.0) < 1e-5
    _, _, valid = L.shape_direction_losses(at_target, neutral, neutral, 1.5, 0.002)
    assert not bool(valid[0])


def test_style_ramp_and_schedule():
    lc = LossConfig()
    assert L.style_guidance_weight(lc, 0.0) == 0.0
    assert abs(L.style_guidance_weight(lc, 1.5) - 0.025) < 1e-12
    assert L.style_guidance_weight(lc, 10.0) == 0.05
    o = PAPER.style_optim
    assert abs(warmup_cosine(0, 50, 1000, o.lr, o.lr_min) - o.lr / 50) < 1e-15
    assert abs(warmup_cosine(49, 50, 1000, o.lr, o.lr_min) - o.lr) < 1e-15
    assert abs(warmup_cosine(1000, 50, 1000, o.lr, o.lr_min) - o.lr_min) < 1e-15
    mid = warmup_cosine(525, 50, 1000, o.lr, o.lr_min)
    assert abs(mid - (o.lr + o.lr_min) / 2) < 1e-12


def test_foot_slide_is_the_claimed_feet_speed_and_moves_only_the_feet() -> None:
    """L_foot: 0 for feet that stay put while claimed, the sliding speed (m/s) for a foot that slides while
    claimed, 0 when nothing is claimed; its gradient reaches the joints, never the (detached) contacts."""
    T = 11
    joints = torch.zeros(2, T, 22, 3)
    joints[1, :, 10, 0] = torch.arange(T) * 0.01  # sample 1: the left toe slides 1 cm per frame = 0.2 m/s along x
    contacts = torch.zeros(2, T, 4)
    contacts[:, :, 1] = 1.0  # both samples claim the left toe on the floor throughout
    loss = L.foot_slide(joints, contacts)
    assert float(loss[0]) == 0.0
    assert abs(float(loss[1]) - 0.2) < 1e-5
    assert float(L.foot_slide(joints, torch.zeros(2, T, 4))[1]) == 0.0  # no claim, no cost
    j = joints.clone().requires_grad_(True)
    c = contacts.clone().requires_grad_(True)
    L.foot_slide(j, c).sum().backward()
    assert c.grad is None or float(c.grad.abs().sum()) == 0.0
    assert float(j.grad[1, :, 10].abs().sum()) > 0 and float(j.grad[:, :, 0].abs().sum()) == 0.0


def test_root_motion_is_the_distance_of_the_root_velocity_and_yaw_rate() -> None:
    """L_root: 0 for the target itself; 1 cm per row of extra forward speed is 0.2 m/s; a yaw rate 0.01 rad
    per row off is 0.2 rad/s; only the root channels (0-2) count and the gradient reaches the output only."""
    target = torch.randn(3, 9, 263)
    out = target.clone()
    out[1, :, 2] += 0.01  # sample 1 walks 1 cm per row faster (z in its heading frame)
    out[2, :, 0] -= 0.01  # sample 2 turns 0.01 rad per row less
    out[:, :, 3:] += 5.0  # every other channel: no cost
    loss = L.root_motion_loss(out, target)
    assert abs(float(loss[0])) < 1e-6 and abs(float(loss[1]) - 0.2) < 1e-5 and abs(float(loss[2]) - 0.2) < 1e-5
    o = out.clone().requires_grad_(True)
    t = target.clone().requires_grad_(True)
    L.root_motion_loss(o, t.detach()).sum().backward()
    assert float(o.grad[..., :3].abs().sum()) > 0 and float(o.grad[..., 3:].abs().sum()) == 0.0
