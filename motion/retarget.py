"""Retargeting a canonical-skeleton motion onto another body (shape-paired motions).

``retarget(positions, target)`` takes joint positions (T, 22, 3) on any skeleton with the
canonical topology (floor at y = 0, as HumanML3D places them) and a target body (a preset name,
a beta (6,) or a ``Skeleton``) and returns the same motion on the target skeleton:

1. every bone keeps its direction and gets the target's length, walking the tree from the root:
   this is FK of the source's local (swing) rotations on the target skeleton, HumanML3D's own
   "uniform skeleton" operation, and exact even where the source's chains are not rigid with each
   other (HumanML3D's arm chains restart at spine3); ``kinematics.inverse_kinematics`` on the
   result gives the target's BVH-convention local rotations;
2. the root trajectory (all three axes) is scaled by the leg-length ratio
   ``s = (thigh + shin)_target / (thigh + shin)_source``, averaged over both legs;
3. feet: frames where a foot joint (ankles 7, 8 and balls 10, 11) is planted in the source (its
   squared displacement below HumanML3D's 0.002 m^2 per frame *and* its height within
   ``contact_height`` of that joint's lowest height in the clip) are contacts. The body is shifted
   vertically per frame (smoothed) so that planted joints are at ``s`` times their source height,
   then each leg is solved by two-bone IK (hip fixed, knee kept in its bend plane, foot translated
   rigidly) so that the ankle follows ``s`` times the source ankle while planted, blended in and
   out over ``blend_frames``. A pinned foot therefore slides exactly ``s`` times as much as the
   source foot: skating of the output <= ``s`` x skating of the source + ``skate_tolerance``.
4. every bone keeps the target's length exactly (FK, rigid IK); the clip floor stays at y = 0.

``retarget_features`` does the same on HumanML3D 263-dim features (recover positions, retarget,
extract again without re-uniforming), keeping the row count and the source's contact channels.
``shape_pair`` gives the paper's shape-paired motions x^(beta_n), x^(beta_t).
Conventions: Y up, +Z forward, metres, 20 fps. Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from morphostyle.errors import DataError
from morphostyle.motion.body.presets import resolve_body
from morphostyle.motion.skeleton import (
    FOOT_LEFT,
    FOOT_RIGHT,
    NUM_JOINTS,
    PARENTS,
    Skeleton,
    bone_lengths_of,
    canonical_skeleton,
)

FOOT_JOINTS = (FOOT_LEFT[0], FOOT_LEFT[1], FOOT_RIGHT[0], FOOT_RIGHT[1])  # 7, 10, 8, 11
LEGS = ((1, 4, 7, 10), (2, 5, 8, 11))  # (hip, knee, ankle, ball) left and right


@dataclass(frozen=True)
class RetargetConfig:
    """Settings of ``retarget``."""

    contact_velocity: float = 0.002  # squared metres per frame (HumanML3D's feet_thre)
    contact_height: float = 0.05  # metres above the joint's lowest height in the clip
    blend_frames: int = 3  # frames to blend the foot pinning in and out
    height_smoothing: float = 1.5  # sigma (frames) of the per-frame vertical correction
    pin_feet: bool = True  # two-bone leg IK to pin planted feet
    skate_tolerance: float = 0.002  # m/frame allowed above s x source skating (documented bar)


@dataclass(frozen=True)
class Retargeted:
    """A retargeted motion: positions (T, 22, 3), the target skeleton, the source contacts
    (T, 4) for joints 7, 10, 8, 11 and the root scale s."""

    positions: np.ndarray
    skeleton: Skeleton
    contacts: np.ndarray
    scale: float


def target_skeleton(target: str | np.ndarray | list[float] | dict | Skeleton) -> Skeleton:
    """A preset name, beta or Skeleton -> the target rest skeleton."""
    if isinstance(target, Skeleton):
        return target
    from morphostyle.motion.body.shape_model import ShapeModel

    return ShapeModel.load().skeleton(resolve_body(target))


def leg_length(lengths: np.ndarray) -> float:
    """Mean thigh + shin length of a bone-length vector (22,)."""
    return 0.5 * float(lengths[4] + lengths[7] + lengths[5] + lengths[8])


def planted(positions: np.ndarray, config: RetargetConfig = RetargetConfig()) -> np.ndarray:
    """(T, 4) bool: foot joints 7, 10, 8, 11 planted (slow and near their lowest height)."""
    feet = positions[:, list(FOOT_JOINTS)]  # (T, 4, 3)
    disp = ((feet[1:] - feet[:-1]) ** 2).sum(-1)  # (T-1, 4)
    slow = np.concatenate([disp, disp[-1:]], axis=0) < config.contact_velocity
    low = feet[..., 1] < feet[..., 1].min(axis=0) + config.contact_height
    return slow & low


def foot_skate(positions: np.ndarray, contacts: np.ndarray) -> float:
    """Mean horizontal displacement (m/frame) of planted foot joints, over planted frames."""
    feet = positions[:, list(FOOT_JOINTS)]
    step = np.linalg.norm((feet[1:] - feet[:-1])[..., [0, 2]], axis=-1)  # (T-1, 4)
    mask = contacts[:-1] & contacts[1:]
    return float(step[mask].mean()) if mask.any() else 0.0


def _blend_weights(mask: np.ndarray, frames: int) -> np.ndarray:
    """Contact mask (T,) -> weights in [0, 1]: 1 on contacts, ramping to 0 over ``frames``."""
    if frames <= 0 or not mask.any():
        return mask.astype(np.float64)
    t = np.arange(len(mask))
    idx = t[mask]
    dist = np.abs(t[:, None] - idx[None, :]).min(axis=1)  # frames to the nearest contact
    return np.clip(1.0 - dist / (frames + 1.0), 0.0, 1.0)


def _two_bone_ik(hip, knee, ankle, goal, a, b):
    """Per-frame two-bone IK (T, 3) arrays; returns new knee and ankle; bone lengths a, b kept."""
    d_vec = goal - hip
    d = np.linalg.norm(d_vec, axis=-1, keepdims=True)
    u = d_vec / np.maximum(d, 1e-9)
    d = np.clip(d, abs(a - b), a + b)
    bend = knee - hip
    v = bend - (bend * u).sum(-1, keepdims=True) * u
    vn = np.linalg.norm(v, axis=-1, keepdims=True)
    # Straight leg: bend forward (+Z) by default.
    fallback = np.array([0.0, 0.0, 1.0]) - u[..., 2:3] * u
    v = np.where(vn > 1e-6, v / np.maximum(vn, 1e-12), fallback / np.maximum(
        np.linalg.norm(fallback, axis=-1, keepdims=True), 1e-12))
    cos_a = np.clip((a * a + d * d - b * b) / np.maximum(2 * a * d, 1e-12), -1.0, 1.0)
    sin_a = np.sqrt(np.maximum(1.0 - cos_a**2, 0.0))
    new_knee = hip + a * (cos_a * u + sin_a * v)
    new_ankle = hip + d * u
    return new_knee, new_ankle


def replay_directions(positions: np.ndarray, lengths: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Every bone keeps its observed direction and gets its length: positions (T, 22, 3), bone
    lengths (22,) or per frame (T, 22) (a body changing over time), root positions (T, 3) ->
    (T, 22, 3) positions.

    This is FK of the source's swing-only local rotations (HumanML3D's convention) on the target
    skeleton; it is exact for joints with several children (pelvis, spine3) even when the source's
    chains are not rigid with each other, as in HumanML3D data.
    """
    lengths = np.asarray(lengths)
    out = np.empty_like(positions)
    out[:, 0] = root
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        bone = positions[:, j] - positions[:, p]
        norm = np.linalg.norm(bone, axis=-1, keepdims=True)
        out[:, j] = out[:, p] + bone / np.maximum(norm, 1e-12) * lengths[..., j, None]  # (T, 3)
    return out


def retarget(
    positions: np.ndarray,
    target: str | np.ndarray | list[float] | dict | Skeleton,
    source: Skeleton | None = None,
    config: RetargetConfig = RetargetConfig(),
) -> Retargeted:
    """Motion (T, 22, 3) on ``source`` (default: its own median bone lengths) -> on ``target``."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1:] != (NUM_JOINTS, 3) or len(positions) < 2:
        raise DataError(f"retargeting needs positions of shape (T >= 2, 22, 3), got {positions.shape}")
    if not np.isfinite(positions).all():
        raise DataError("retargeting input contains NaN or infinite positions")
    tgt = target_skeleton(target)
    if source is None:
        source = canonical_skeleton().with_bone_lengths(np.median(bone_lengths_of(positions), axis=0))
    s = leg_length(tgt.bone_lengths) / leg_length(source.bone_lengths)
    out = replay_directions(positions, tgt.bone_lengths, positions[:, 0] * s)  # (T, 22, 3)
    contacts = planted(positions, config)  # (T, 4)
    goal = positions[:, list(FOOT_JOINTS)] * s  # (T, 4, 3) where planted joints should be

    # Vertical: per-frame offset bringing planted joints to s x their source height.
    dy = np.full(len(out), np.nan)
    cur = out[:, list(FOOT_JOINTS), 1]
    for t in np.flatnonzero(contacts.any(axis=1)):
        dy[t] = np.mean(goal[t, contacts[t], 1] - cur[t, contacts[t]])
    if np.isfinite(dy).any():
        frames = np.arange(len(dy))
        ok = np.isfinite(dy)
        dy = np.interp(frames, frames[ok], dy[ok])
        if config.height_smoothing > 0:
            dy = gaussian_filter1d(dy, config.height_smoothing, mode="nearest")
        out[..., 1] += dy[:, None]

    if config.pin_feet:
        lengths = tgt.bone_lengths
        for side, (hip, knee, ankle, ball) in enumerate(LEGS):
            mask = contacts[:, 2 * side] | contacts[:, 2 * side + 1]
            w = _blend_weights(mask, config.blend_frames)[:, None]  # (T, 1)
            if not w.any():
                continue
            # Ankle goal: the planted joint's source position (scaled), carried to the ankle.
            ankle_goal = np.where(
                contacts[:, 2 * side, None], goal[:, 2 * side],
                goal[:, 2 * side + 1] + (out[:, ankle] - out[:, ball]),
            )
            desired = (1.0 - w) * out[:, ankle] + w * ankle_goal
            new_knee, new_ankle = _two_bone_ik(
                out[:, hip], out[:, knee], out[:, ankle], desired, lengths[knee], lengths[ankle]
            )
            # Where the goal is already met, keep the leg as is (IK near full extension is
            # ill-conditioned: a 1e-12 m change in reach moves the knee by microns).
            keep = np.linalg.norm(desired - out[:, ankle], axis=-1, keepdims=True) < 1e-7
            new_knee = np.where(keep, out[:, knee], new_knee)
            new_ankle = np.where(keep, out[:, ankle], new_ankle)
            shift = new_ankle - out[:, ankle]
            out[:, knee] = new_knee
            out[:, ankle] = new_ankle
            out[:, ball] += shift
    if not contacts.any():  # nothing planted (a jump, a swim): keep the feet's lowest point
        feet = list(FOOT_JOINTS)
        out[..., 1] -= out[:, feet, 1].min() - s * positions[:, feet, 1].min()
    return Retargeted(positions=out, skeleton=tgt, contacts=contacts, scale=float(s))


def retarget_features(
    features: np.ndarray,
    target: str | np.ndarray | list[float] | dict | Skeleton,
    config: RetargetConfig = RetargetConfig(),
) -> np.ndarray:
    """HumanML3D features (N, 263) on the canonical skeleton -> the same motion's features on
    ``target`` (N, 263), with the source's contact channels (259:263)."""
    from morphostyle.motion.features import CONTACTS, extract_features, recover_from_ric

    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2 or features.shape[1] != 263 or len(features) < 2:
        raise DataError(f"expected features of shape (N >= 2, 263), got {features.shape}")
    pos = np.asarray(recover_from_ric(features))  # (N, 22, 3)
    pos = np.concatenate([pos, 2 * pos[-1:] - pos[-2:-1]], axis=0)  # (N + 1, 22, 3)
    moved = retarget(pos, target, config=config).positions
    out = extract_features(moved, uniform=False, place=True)  # (N, 263)
    out[:, CONTACTS] = features[:, CONTACTS]
    return out


def shape_pair(
    positions: np.ndarray, beta_target: np.ndarray | str, beta_source: np.ndarray | str = "neutral",
    config: RetargetConfig = RetargetConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's shape-paired motions (x^(beta_n), x^(beta_t)): one motion on two bodies."""
    return (
        retarget(positions, beta_source, config=config).positions,
        retarget(positions, beta_target, config=config).positions,
    )


def report(clip: str | None = None, bodies: tuple[str, ...] = ("tall", "short", "child", "heavy")) -> list[dict]:
    """Bars of the issue on a real walk: bone error, contact height error, skating, time."""
    import time

    from morphostyle.motion.convert import load_canonical

    clip = clip or "../shared/data/bandai-namco/dataset-2/data.zip::data/dataset-2_walk_normal_001.bvh"
    src = load_canonical(clip).positions
    contacts = planted(src)
    src_skate = foot_skate(src, contacts)
    rows = []
    for body in bodies:
        t = time.perf_counter()
        out = retarget(src, body)
        dt = time.perf_counter() - t
        err = np.abs(bone_lengths_of(out.positions)[:, 1:] - out.skeleton.bone_lengths[1:]).max()
        got = out.positions[:, list(FOOT_JOINTS), 1][contacts]
        want = out.scale * src[:, list(FOOT_JOINTS), 1][contacts]
        free = retarget(src, body, config=RetargetConfig(pin_feet=False)).positions
        rows.append({
            "body": body, "frames": len(src), "scale": out.scale, "bone_err_max_mm": err * 1000,
            "contact_height_err_mean_mm": float(np.abs(got - want).mean() * 1000),
            "contact_height_err_max_mm": float(np.abs(got - want).max() * 1000),
            "skate_src_mm_per_frame": src_skate * 1000,
            "skate_out_mm_per_frame": foot_skate(out.positions, contacts) * 1000,
            "skate_unpinned_mm_per_frame": foot_skate(free, contacts) * 1000, "time_ms": dt * 1000,
        })
    return rows


if __name__ == "__main__":
    import sys

    for row in report(sys.argv[1] if len(sys.argv) > 1 else None):
        print("  ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
