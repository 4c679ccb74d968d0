"""Text-guided joint routing: the K joints whose motion the caption explains least (paper Sec. 3.2).

For each of the 22 joints j, the style motion is masked to that joint's own channels (all other
channels set to 0, which in normalised features is the dataset mean), embedded with the frozen
alignment motion encoder M, and compared by cosine with the caption's text embedding T(caption).
The K = 8 joints with the *lowest* cosine, those whose movement the content description does not
account for and which therefore carry the style, are kept (ties broken by joint index, the kept
indices returned in ascending order). When there is no caption (or ``use_text`` is False) the
full style motion's own embedding M(x_s) stands in for T(caption). Selection is discrete and runs
without gradients; M stays frozen.

Per-joint kinematics ``k_j`` (12 channels, time-averaged over the window, normalised features):

=======  ===========================================  ======================================
slot     joint j = 1..21                              root (j = 0)
=======  ===========================================  ======================================
0:3      root-relative position, channels 4+3(j-1)..  (0, root height ch. 3, 0)
3:9      6D rotation, channels 67+6(j-1)..            (yaw vel. ch. 0, xz vel. ch. 1, 2, 0, 0, 0)
9:12     velocity, channels 193+3j..                  velocity, channels 193..195
=======  ===========================================  ======================================

(0 marks a slot the root does not have.) The routed joint code is
``s_j = mean_{j in K} f_j(k_j + e_j)`` with a learnable identity embedding e_j (22 x 12) and
f_j = Linear(12, hidden) + SiLU + Linear(hidden, joint_dim) (128).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from morphostyle.model.config import FEATURE_DIM, NUM_JOINTS, RoutingConfig

ABSENT = FEATURE_DIM  # index of an appended all-zero channel


def joint_channel_table() -> Tensor:
    """(22, 12) int64 feature-channel indices of each joint's kinematics (ABSENT = 263 for none)."""
    rows = [[ABSENT, 3, ABSENT, 0, 1, 2, ABSENT, ABSENT, ABSENT, 193, 194, 195]]
    for j in range(1, NUM_JOINTS):
        pos = [4 + 3 * (j - 1) + i for i in range(3)]
        rot = [67 + 6 * (j - 1) + i for i in range(6)]
        vel = [193 + 3 * j + i for i in range(3)]
        rows.append(pos + rot + vel)
    return torch.tensor(rows, dtype=torch.int64)


def joint_masks() -> Tensor:
    """(22, 263) float 0/1: the channels that belong to each joint."""
    table = joint_channel_table()
    mask = torch.zeros(NUM_JOINTS, FEATURE_DIM + 1)
    mask.scatter_(1, table, 1.0)
    return mask[:, :FEATURE_DIM]


def joint_kinematics(x: Tensor, table: Tensor) -> Tensor:
    """(B, T, 263) normalised features -> (B, 22, 12) time-averaged per-joint kinematics."""
    mean = x.mean(dim=1)  # (B, 263)
    padded = torch.cat([mean, mean.new_zeros(mean.shape[0], 1)], dim=1)  # (B, 264)
    return padded[:, table]  # (B, 22, 12)


class JointRouter(nn.Module):
    """Scores joints with (M, T), keeps K, and embeds their kinematics into s_j (B, joint_dim)."""

    def __init__(self, cfg: RoutingConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.register_buffer("table", joint_channel_table(), persistent=False)  # (22, 12)
        self.register_buffer("masks", joint_masks(), persistent=False)  # (22, 263)
        self.identity = nn.Parameter(torch.randn(NUM_JOINTS, cfg.kin_dim) * 0.02)  # e_j (22, 12)
        self.f_j = nn.Sequential(nn.Linear(cfg.kin_dim, cfg.hidden), nn.SiLU(), nn.Linear(cfg.hidden, cfg.joint_dim))

    @torch.no_grad()
    def scores(self, x_s: Tensor, target: Tensor, motion_encoder: nn.Module, chunk: int = 256) -> Tensor:
        """Cosine of each masked joint's M-embedding with ``target`` (B, E) unit vectors -> (B, 22)."""
        b, t, d = x_s.shape
        masked = (x_s[:, None] * self.masks[None, :, None, :].to(x_s.dtype)).reshape(b * NUM_JOINTS, t, d)
        z = torch.cat([motion_encoder(part) for part in masked.split(chunk)])  # (B * 22, E)
        z = z.reshape(b, NUM_JOINTS, -1)  # (B, 22, E)
        return (z * target[:, None, :].to(z.dtype)).sum(dim=-1)  # (B, 22)

    def select(self, scores: Tensor) -> Tensor:
        """(B, 22) scores -> (B, K) ascending joint indices of the K lowest (ties: lower index)."""
        order = torch.sort(scores.float(), dim=1, stable=True).indices  # ascending score
        return torch.sort(order[:, : self.cfg.k], dim=1).values

    def embed(self, x_s: Tensor, joints: Tensor) -> Tensor:
        """(B, T, 263), (B, K) joint indices -> s_j (B, joint_dim)."""
        kin = joint_kinematics(x_s, self.table)  # (B, 22, 12)
        kin = kin + self.identity.to(kin.dtype)  # (B, 22, 12)
        picked = torch.gather(kin, 1, joints[:, :, None].expand(-1, -1, kin.shape[-1]))  # (B, K, 12)
        return self.f_j(picked).mean(dim=1)  # (B, joint_dim)
