"""HumanML3D's 263-dim motion features: extraction from joint positions and recovery.

Implements the ``motion_representation`` pipeline of Guo et al., "Generating Diverse and Natural
3D Human Motions from Text" (CVPR 2022), so that our features are interchangeable with HumanML3D's
(the sample in ``../shared/data/humanml3d-sample`` is the conformance vector, see
``tests/test_features.py``). Layout of one frame's 263 channels (22 joints, J - 1 = 21):

====================  =======  ====================================================================
channels              count    meaning
====================  =======  ====================================================================
0                     1        root yaw velocity (*half* the per-frame yaw change, radians; quirk 3)
1:3                   2        root xz velocity in the root's facing frame (metres per frame)
3                     1        root height y (metres)
4:67                  63       positions of joints 1..21 relative to the root, in its facing frame
67:193                126      6D rotations of joints 1..21 (HumanML3D's per-bone convention)
193:259               66       velocities of all 22 joints in the facing frame (metres per frame)
259:263               4        foot contacts of joints 7, 10 (left) and 8, 11 (right), 0 or 1
====================  =======  ====================================================================

Conventions: Y up, +Z forward, metres, 20 frames per second, quaternions (w, x, y, z). Features
for T frames of positions are T - 1 rows (the last frame has no velocity). HumanML3D's quirks are
reproduced on purpose, because its data and models depend on them:

1. *Swapped hip term in the IK heading.* ``Skeleton.inverse_kinematics_np`` unpacks the face
   joints (right hip, left hip, right shoulder, left shoulder) as ``l_hip, r_hip, sdr_r, sdr_l``,
   so its across vector is ``(l_hip - r_hip) + (r_sdr - l_sdr)``: the hip term points the wrong
   way and partly cancels the shoulder term. The initial facing normalisation in
   ``process_file`` uses the correct sign; only the per-frame root rotation (channels 0-2,
   193-258 and the rifke positions) sees the swapped one.
2. *Smoothed heading.* The root rotation used for channels 0-2 and 4-258 comes from the forward
   direction smoothed by a Gaussian of sigma 20 frames (``mode="nearest"``), and its first frame
   is forced to the identity.
3. *Half-angle yaw velocity.* Channel 0 is ``arcsin(y)`` of the relative root quaternion, i.e. half
   the yaw change; recovery integrates it as a half angle, so the pair is consistent.
4. *Mixed frames for velocities.* The root xz velocity of frame t is rotated by the root rotation
   of frame t + 1, the joint velocities by that of frame t.
5. *Per-bone rotations with chains restarting at the root.* The 6D rotation of joint j turns the
   raw rest direction of the bone ending at j onto its observed direction, relative to the
   accumulated rotation of the chain so far; every kinematic chain (including the arms, which
   start at spine3) starts from the root rotation. Bone twist is never observed (swing only).
6. *Foot contacts by velocity only.* A foot joint is in contact when its squared displacement to
   the next frame is below 0.002 m^2 (the height test of the original is commented out there).
7. *Uniform skeleton by leg length.* Before extraction, motion is put on the uniform skeleton:
   IK to per-bone directions, FK with the target bone lengths, root trajectory scaled by the
   ratio of (knee + shin) lengths measured as the largest absolute offset coordinate.

One deliberate deviation: HumanML3D differences root quaternions that ``qbetween`` returns with
w >= 0, so when the heading crosses 180 degrees from the initial facing the relative quaternion
lands in the other hemisphere and channel 0 gets the wrong sign for that frame; every later frame
of the recovered motion is then turned the wrong way (a clip that turns around, such as CMU
001_08, drifts by 0.16 m). We make the root quaternions continuous in time (``qfix``) before
differencing. Whenever the heading stays within (-180, 180) degrees of the initial facing, as in
the conformance sample, the result is bit-for-bit HumanML3D's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from types import SimpleNamespace
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d

from morphostyle.canonical import FEATURE_DIM, FPS
from morphostyle.motion.rotations import qbetween, qfix, qinv, qmul, qrot, quat_to_cont6d
from morphostyle.motion.skeleton import (
    BONE_LENGTHS,
    FACE_JOINTS,
    FOOT_LEFT,
    FOOT_RIGHT,
    KINEMATIC_CHAIN,
    NUM_JOINTS,
    PARENTS,
    RAW_OFFSETS,
)

FEET_THRESHOLD = 0.002  # squared metres per frame, HumanML3D's feet_thre
SMOOTH_SIGMA = 20.0  # frames, Gaussian smoothing of the forward direction

# Channel groups, as slices into the 263 channels.
ROOT_YAW = slice(0, 1)
ROOT_XZ_VEL = slice(1, 3)
ROOT_Y = slice(3, 4)
ROOT = slice(0, 4)
RIC = slice(4, 4 + (NUM_JOINTS - 1) * 3)  # 4:67
ROT6D = slice(RIC.stop, RIC.stop + (NUM_JOINTS - 1) * 6)  # 67:193
VEL = slice(ROT6D.stop, ROT6D.stop + NUM_JOINTS * 3)  # 193:259
CONTACTS = slice(VEL.stop, VEL.stop + 4)  # 259:263
GROUPS: dict[str, slice] = {
    "root_yaw": ROOT_YAW,
    "root_xz_vel": ROOT_XZ_VEL,
    "root_y": ROOT_Y,
    "positions": RIC,
    "rotations": ROT6D,
    "velocities": VEL,
    "contacts": CONTACTS,
}

Array = Any  # numpy.ndarray or torch.Tensor


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt((v**2).sum(axis=-1, keepdims=True))


def canonical_offsets() -> np.ndarray:
    """(22, 3) offsets of the uniform skeleton (HumanML3D's ``tgt_offsets``)."""
    return RAW_OFFSETS * BONE_LENGTHS[:, None]


# ------------------------------------------------------------------ HumanML3D's own IK and FK

def _ik_forward(face: np.ndarray, smooth_forward: bool) -> np.ndarray:
    """Per-frame forward direction (T, 3) as HumanML3D's IK computes it (quirk 1, 2), from the face joints
    (T, 4, 3) in ``FACE_JOINTS`` order (right hip, left hip, right shoulder, left shoulder)."""
    # The original unpacks (r_hip, l_hip, ...) as (l_hip, r_hip, ...): hip term reversed.
    across = (face[:, 1] - face[:, 0]) + (face[:, 2] - face[:, 3])
    across = _unit(across)
    forward = np.cross(np.array([[0.0, 1.0, 0.0]]), across, axis=-1)
    if smooth_forward:
        forward = gaussian_filter1d(forward, SMOOTH_SIGMA, axis=0, mode="nearest")
    return _unit(forward)


def _chain_order() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """HumanML3D's chains as arrays over the bones b = 1..21: the joint a the bone starts at (its parent),
    the bone before it in its chain (-1: the chain's first bone, whose rotation is relative to the root's
    yaw: the arm chains restart from the root), and the bones in chain order (every bone after the one
    before it)."""
    start = np.zeros(NUM_JOINTS, np.int64)
    prev = np.full(NUM_JOINTS, -1, np.int64)
    order = []
    for chain in KINEMATIC_CHAIN:
        for k, (a, b) in enumerate(zip(chain[:-1], chain[1:], strict=True)):
            start[b], prev[b] = a, (chain[k] if k > 0 else -1)
            order.append(b)
    return start, prev, np.asarray(order, np.int64)


_BONE_START, _BONE_PREV, _CHAIN_ORDER = _chain_order()
_BONES = np.arange(1, NUM_JOINTS)  # (21,) bone b ends at joint b


def _bone_rotations(joints: np.ndarray) -> np.ndarray:
    """Global rotation of every bone (T, 22, 4), entry 0 unused: the shortest arc from its raw rest
    direction to its observed direction. Walking a chain, HumanML3D's ``rot`` after bone b is exactly
    this (rot * (rot^-1 * qbetween) = qbetween), so no walk is needed."""
    v = _unit(joints[:, _BONES] - joints[:, _BONE_START[_BONES]])  # (T, 21, 3)
    g = np.empty(joints.shape[:-1] + (4,))
    g[:, 0] = (1.0, 0.0, 0.0, 0.0)
    g[:, 1:] = qbetween(np.broadcast_to(RAW_OFFSETS[_BONES], v.shape), v)  # (T, 21, 4)
    return g


def hml_inverse_kinematics(joints: np.ndarray, smooth_forward: bool = False) -> np.ndarray:
    """HumanML3D's IK: joint positions (T, 22, 3) -> per-bone quaternions (T, 22, 4) (quirk 5).

    Entry 0 is the root's yaw (identity at frame 0), entry j > 0 the rotation of bone j relative to
    the bone before it in its chain (the root's yaw for a chain's first bone). All bones at once:
    the rotation chain ``rot`` of the original walk is each bone's global rotation (``_bone_rotations``).
    """
    joints = np.asarray(joints, dtype=np.float64)
    root_quat = _root_quats(joints[:, list(FACE_JOINTS)], smooth_forward)  # (T, 4)
    return _chain_quats(joints, root_quat)


def _root_quats(face: np.ndarray, smooth_forward: bool) -> np.ndarray:
    """The root's yaw (T, 4) of HumanML3D's IK from the face joints (T, 4, 3); identity at frame 0."""
    forward = _ik_forward(face, smooth_forward)  # (T, 3)
    target = np.broadcast_to(np.array([0.0, 0.0, 1.0]), forward.shape)
    root_quat = qbetween(forward, target)  # (T, 4)
    root_quat[0] = np.array([1.0, 0.0, 0.0, 0.0])
    return root_quat


def _chain_quats(joints: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    """HumanML3D's per-bone quaternions (N, 22, 4) of joints (N, 22, 3) given their root yaw (N, 4)."""
    g = _bone_rotations(joints)  # (N, 22, 4)
    g[:, 0] = root_quat
    prev = np.where(_BONE_PREV[_BONES] < 0, 0, _BONE_PREV[_BONES])  # (21,) the rotation each bone is relative to
    quats = np.empty_like(g)
    quats[:, 0] = root_quat
    quats[:, 1:] = qmul(qinv(g[:, prev]), g[:, 1:])  # (N, 21, 4)
    return quats


def hml_forward_kinematics(quats: np.ndarray, root_pos: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """HumanML3D's FK: per-bone quaternions (T, 22, 4), root (T, 3), offsets (22, 3) -> (T, 22, 3)."""
    joints = np.zeros(quats.shape[:-1] + (3,))
    joints[:, 0] = root_pos
    for chain in KINEMATIC_CHAIN:
        rot = quats[:, 0]
        for a, b in zip(chain[:-1], chain[1:], strict=True):
            rot = qmul(rot, quats[:, b])
            joints[:, b] = qrot(rot, np.broadcast_to(offsets[b], (len(quats), 3))) + joints[:, a]
    return joints


def _place_bones(root: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """Root (T, 3) and bone vectors (T, 22, 3) (entry 0 unused) -> joints (T, 22, 3), chain by chain."""
    joints = np.empty_like(bones)
    joints[:, 0] = root
    for b in _CHAIN_ORDER:  # a bone's start joint is placed before it
        joints[:, b] = joints[:, _BONE_START[b]] + bones[:, b]
    return joints


# ------------------------------------------------------------------------- normalisation steps

def uniform_skeleton(positions: np.ndarray, target_offsets: np.ndarray | None = None,
                     bones: np.ndarray | None = None) -> np.ndarray:
    """Put joint positions (T, 22, 3) onto the uniform skeleton's bone lengths (quirk 7).

    Bone directions are kept; the root trajectory is scaled by the leg-length ratio, measured on frame 0.
    ``bones``: the frames' ``uniform_bones`` if already computed (they depend on each frame alone).
    """
    positions = np.asarray(positions, dtype=np.float64)
    tgt = canonical_offsets() if target_offsets is None else np.asarray(target_offsets, dtype=np.float64)
    par = np.asarray(PARENTS)
    src_len = np.linalg.norm(positions[0, 1:] - positions[0, par[1:]], axis=-1)
    src = np.zeros((NUM_JOINTS, 3))
    src[1:] = RAW_OFFSETS[1:] * src_len[:, None]
    knee, ankle = 5, 8  # HumanML3D's l_idx1, l_idx2 (right knee, right ankle)
    src_leg = np.abs(src[knee]).max() + np.abs(src[ankle]).max()
    tgt_leg = np.abs(tgt[knee]).max() + np.abs(tgt[ankle]).max()
    scale = tgt_leg / max(src_leg, 1e-12)
    if bones is None:
        bones = uniform_bones(positions, tgt)  # (T, 22, 3)
    return _place_bones(positions[:, 0] * scale, bones)


def uniform_bones(positions: np.ndarray, target_offsets: np.ndarray | None = None) -> np.ndarray:
    """The uniform skeleton's bone vectors (T, 22, 3) of joint positions (T, 22, 3), entry 0 zero.

    HumanML3D's FK(IK(positions)) onto the target offsets: each bone turned by the shortest arc from its
    raw rest direction onto its observed one, i.e. each bone's rotated target offset (one call for all
    bones). Each frame's bones depend on that frame alone, so a stream computes them once per frame.
    """
    positions = np.asarray(positions, dtype=np.float64)
    tgt = canonical_offsets() if target_offsets is None else np.asarray(target_offsets, dtype=np.float64)
    g = _bone_rotations(positions)  # (T, 22, 4)
    bones = np.zeros_like(positions)
    bones[:, 1:] = qrot(g[:, 1:], np.broadcast_to(tgt[1:], positions[:, 1:].shape))  # (T, 21, 3)
    return bones


def facing_rotation(pose: np.ndarray) -> np.ndarray:
    """Yaw quaternion (4,) that turns one pose (22, 3) to face +Z (correct hip sign)."""
    r_hip, l_hip, sdr_r, sdr_l = FACE_JOINTS
    across = _unit((pose[r_hip] - pose[l_hip]) + (pose[sdr_r] - pose[sdr_l]))
    forward = _unit(np.cross(np.array([0.0, 1.0, 0.0]), across))
    return qbetween(forward, np.array([0.0, 0.0, 1.0]))


def normalize_placement(positions: np.ndarray) -> np.ndarray:
    """Floor at y = 0 (lowest joint over the clip), root xz at the origin and facing +Z at frame 0."""
    positions, root_xz, q = _placement(positions)
    return qrot(np.broadcast_to(q, positions.shape[:-1] + (4,)), positions - root_xz)


def _placement(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``normalize_placement``'s parts: a copy of positions (T, 22, 3) with the floor at y = 0, the xz (3,)
    of frame 0's root to subtract, and the yaw (4,) that then turns frame 0 to face +Z."""
    positions = np.array(positions, dtype=np.float64)
    positions[..., 1] -= positions.min(axis=0).min(axis=0)[1]
    root_xz = positions[0, 0] * np.array([1.0, 0.0, 1.0])
    return positions, root_xz, facing_rotation(positions[0] - root_xz)


def foot_contacts(positions: np.ndarray, threshold: float = FEET_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """HumanML3D's velocity-only contacts (quirk 6): (T-1, 2) left and (T-1, 2) right, float."""
    left = ((positions[1:, list(FOOT_LEFT)] - positions[:-1, list(FOOT_LEFT)]) ** 2).sum(-1)
    right = ((positions[1:, list(FOOT_RIGHT)] - positions[:-1, list(FOOT_RIGHT)]) ** 2).sum(-1)
    return (left < threshold).astype(np.float64), (right < threshold).astype(np.float64)


# ----------------------------------------------------------------------------------- extraction

def extract_features(
    positions: np.ndarray,
    *,
    uniform: bool = True,
    place: bool = True,
    feet_threshold: float = FEET_THRESHOLD,
    return_positions: bool = False,
    first_row: int = 0,
    bones: np.ndarray | None = None,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Joint positions (T, 22, 3) -> features (T - 1, 263), as HumanML3D's ``process_file``.

    ``uniform`` puts the motion on the uniform skeleton first and ``place`` normalises floor,
    origin and initial facing (both on in HumanML3D; turn them off for motion already on a given
    body, e.g. after retargeting). With ``return_positions`` also returns the normalised global
    positions (T, 22, 3) the features describe (HumanML3D's ``new_joints``).

    ``first_row`` k returns only rows k.. (and positions of frames k..): the same numbers as
    ``extract_features(positions)[k:]``, while the per-joint work runs on frames k.. alone. Frames before
    k still set the floor, the placement and the smoothed heading. ``bones``: the frames'
    ``uniform_bones``, if the caller keeps them (a stream computes each frame's once).
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1:] != (NUM_JOINTS, 3) or len(positions) < 2:
        raise ValueError(f"expected positions of shape (T >= 2, 22, 3), got {positions.shape}")
    k = int(first_row)
    if not 0 <= k <= len(positions) - 2:
        raise ValueError(f"first_row {first_row} outside 0..{len(positions) - 2} for {len(positions)} frames")
    if bones is not None and (not uniform or np.shape(bones) != positions.shape):
        raise ValueError(f"bones {np.shape(bones)} need uniform=True and the positions' shape {positions.shape}")
    if uniform:
        positions = uniform_skeleton(positions, bones=bones)  # (T, 22, 3)
    if place:  # normalize_placement, applied to the frames used: floor and facing from all T frames
        positions, root_xz, q = _placement(positions)  # (T, 22, 3), (3,), (4,)

        def placed(p: np.ndarray) -> np.ndarray:
            return qrot(np.broadcast_to(q, p.shape[:-1] + (4,)), p - root_xz)
    else:
        def placed(p: np.ndarray) -> np.ndarray:
            return p
    face = placed(positions[:, list(FACE_JOINTS)])  # (T, 4, 3): the heading is smoothed over all frames
    positions = placed(positions[k:])  # (N, 22, 3), N = T - k
    global_positions = positions.copy()  # (N, 22, 3)
    feet_l, feet_r = foot_contacts(positions, feet_threshold)

    root_quat = _root_quats(face, smooth_forward=True)  # (T, 4), HumanML3D's IK with the heading smoothed
    quats = _chain_quats(positions, root_quat[k:])  # (N, 22, 4)
    cont6d = quat_to_cont6d(quats)  # (N, 22, 6)
    r_rot = qfix(root_quat)[k:]  # (N, 4), continuous in time from frame 0 (the one deviation, see above)
    velocity = qrot(r_rot[1:], positions[1:, 0] - positions[:-1, 0])  # (N-1, 3), quirk 4
    r_velocity = qmul(r_rot[1:], qinv(r_rot[:-1]))  # (N-1, 4)

    local = positions.copy()
    local[..., 0] -= local[:, 0:1, 0]
    local[..., 2] -= local[:, 0:1, 2]
    local = qrot(np.broadcast_to(r_rot[:, None], local.shape[:-1] + (4,)), local)  # (N, 22, 3)

    root_y = local[:, 0, 1:2]
    yaw_vel = np.arcsin(np.clip(r_velocity[:, 2:3], -1.0, 1.0))  # quirk 3
    root_data = np.concatenate([yaw_vel, velocity[:, [0, 2]], root_y[:-1]], axis=-1)
    rot_data = cont6d[:, 1:].reshape(len(cont6d), -1)
    ric_data = local[:, 1:].reshape(len(local), -1)
    local_vel = qrot(
        np.broadcast_to(r_rot[:-1, None], (len(r_rot) - 1, NUM_JOINTS, 4)),
        global_positions[1:] - global_positions[:-1],
    ).reshape(len(global_positions) - 1, -1)
    data = np.concatenate([root_data, ric_data[:-1], rot_data[:-1], local_vel, feet_l, feet_r], axis=-1)
    return (data, global_positions) if return_positions else data


# ------------------------------------------------------------------------------------- recovery

_NP_OPS = SimpleNamespace(stack=np.stack, cat=np.concatenate, cos=np.cos, sin=np.sin, zeros_like=np.zeros_like)


@cache
def _torch_ops() -> SimpleNamespace:
    import torch  # only reached with a tensor, so torch is installed

    return SimpleNamespace(stack=torch.stack, cat=torch.cat, cos=torch.cos, sin=torch.sin, zeros_like=torch.zeros_like)


def _ns(x: Array) -> SimpleNamespace:
    """numpy's functions for an array, torch's for a tensor (called with the axis positionally)."""
    return _NP_OPS if isinstance(x, np.ndarray) else _torch_ops()


def _cumsum(x: Array, dim: int) -> Array:
    return np.cumsum(x, axis=dim) if isinstance(x, np.ndarray) else x.cumsum(dim)


def recover_root_rot_pos(data: Array) -> tuple[Array, Array]:
    """Features (..., T, 263) -> root yaw quaternions (..., T, 4) and root positions (..., T, 3).

    Integrates the half-angle yaw velocity from 0 (the clip starts facing +Z) and the facing-frame
    xz velocity; the root height is read directly. numpy or torch.
    """
    ns = _ns(data)
    rot_vel = data[..., 0]
    zero = ns.zeros_like(rot_vel[..., :1])
    ang = ns.cat([zero, rot_vel[..., :-1]], -1)
    ang = _cumsum(ang, -1)
    r_rot = ns.stack([ns.cos(ang), ns.zeros_like(ang), ns.sin(ang), ns.zeros_like(ang)], -1)
    zero3 = ns.zeros_like(data[..., :1, :1])
    vx = ns.cat([zero3[..., 0], data[..., :-1, 1]], -1)
    vz = ns.cat([zero3[..., 0], data[..., :-1, 2]], -1)
    step = ns.stack([vx, ns.zeros_like(vx), vz], -1)
    step = qrot(qinv(r_rot), step)
    pos = _cumsum(step, -2)
    pos = ns.stack([pos[..., 0], data[..., 3], pos[..., 2]], -1)
    return r_rot, pos


def recover_from_ric(data: Array, joints_num: int = NUM_JOINTS) -> Array:
    """Features (..., T, 263) -> global joint positions (..., T, 22, 3) (HumanML3D's function)."""
    ns = _ns(data)
    r_rot, r_pos = recover_root_rot_pos(data)
    ric = data[..., 4 : 4 + (joints_num - 1) * 3]
    ric = ric.reshape(tuple(ric.shape[:-1]) + (joints_num - 1, 3))
    inv = qinv(r_rot)[..., None, :]
    glob = qrot(inv, ric)
    off = ns.stack([r_pos[..., 0], ns.zeros_like(r_pos[..., 0]), r_pos[..., 2]], -1)[..., None, :]
    glob = glob + off
    return ns.cat([r_pos[..., None, :], glob], -2)


def recover_all_frames(data: np.ndarray) -> np.ndarray:
    """Features (T, 263) -> all T + 1 frames of positions (T + 1, 22, 3) (numpy).

    ``recover_from_ric`` yields T frames; the frame after the last one, which the extraction saw
    but did not store, is recovered exactly from the last row's joint velocities (channels
    193-258, expressed in that row's facing frame).
    """
    data = np.asarray(data, dtype=np.float64)
    pos = recover_from_ric(data)  # (T, 22, 3)
    r_rot, _ = recover_root_rot_pos(data)
    vel = data[-1, VEL].reshape(NUM_JOINTS, 3)
    last = pos[-1] + qrot(np.broadcast_to(qinv(r_rot[-1]), (NUM_JOINTS, 4)), vel)
    return np.concatenate([pos, last[None]], axis=0)


@dataclass(frozen=True)
class RootState:
    """Where a recovered stream stands before its next feature row: the root's half-angle yaw
    (HumanML3D's integration variable, radians) and its xz position (metres)."""

    half_yaw: float = 0.0
    x: float = 0.0
    z: float = 0.0


def recover_continuing(rows: np.ndarray, state: RootState = RootState()) -> tuple[np.ndarray, RootState]:
    """Feature rows (n, 263) of a longer stream -> their frames' positions (n, 22, 3) and the state
    before the next row, so that block-wise recovery equals ``recover_from_ric`` of the whole
    stream (one continuous root trajectory). ``state`` is the position of the block's first frame.
    """
    rows = np.asarray(rows, dtype=np.float64)
    local = recover_from_ric(rows)  # (n, 22, 3), block starts at the origin facing its own +Z
    yaw = np.array([np.cos(state.half_yaw), 0.0, np.sin(state.half_yaw), 0.0])
    inv = np.broadcast_to(qinv(yaw), local.shape[:-1] + (4,))
    pos = qrot(inv, local) + np.array([state.x, 0.0, state.z])
    half_end = state.half_yaw + float(rows[:, 0].sum())
    yaw_end = np.array([np.cos(half_end), 0.0, np.sin(half_end), 0.0])
    step = qrot(qinv(yaw_end), np.array([rows[-1, 1], 0.0, rows[-1, 2]]))
    return pos, RootState(half_end, float(pos[-1, 0, 0] + step[0]), float(pos[-1, 0, 2] + step[2]))


def recover_rotations(data: np.ndarray) -> np.ndarray:
    """Features (T, 263) -> HumanML3D per-bone quaternions (T, 22, 4) (root = yaw, bones from 6D)."""
    from morphostyle.motion.rotations import cont6d_to_quat

    r_rot, _ = recover_root_rot_pos(data)
    bones = cont6d_to_quat(data[..., ROT6D].reshape(data.shape[:-1] + (NUM_JOINTS - 1, 6)))
    return np.concatenate([r_rot[..., None, :], bones], axis=-2)


# ------------------------------------------------------------------------ Mean / Std helpers

def compute_mean_std(features: list[np.ndarray] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (263,) and Std (263,) over frames, with HumanML3D's per-group averaged Std.

    Every channel group (root yaw, root xz, root y, positions, rotations, velocities, contacts)
    gets one Std, the mean of its channels' Stds, as HumanML3D's ``cal_mean_variance``; a zero
    Std (a constant group) is replaced by 1 so normalisation never divides by zero.
    """
    data = np.concatenate(list(features), axis=0) if isinstance(features, list) else np.asarray(features)
    data = data.reshape(-1, FEATURE_DIM).astype(np.float64)
    mean = data.mean(axis=0)
    std = data.std(axis=0)
    for sl in GROUPS.values():
        std[sl] = std[sl].mean()
    std[std < 1e-8] = 1.0
    return mean.astype(np.float32), std.astype(np.float32)


def normalize(x: Array, mean: Array, std: Array) -> Array:
    """(x - mean) / std over the last (263) axis."""
    return (x - mean) / std


def denormalize(x: Array, mean: Array, std: Array) -> Array:
    """Inverse of ``normalize``."""
    return x * std + mean


def speed_features(features: np.ndarray, speed: float) -> np.ndarray:
    """The motion of ``features`` (T-1, 263) played ``speed`` times as fast -> (about (T-1) / speed, 263).

    As ``mirror_features``: the recovered global positions are resampled linearly in time
    (``motion.resample``) and the features re-extracted from them (``uniform`` and ``place`` off), so
    velocities, root motion and contacts stay consistent (train-time augmentation).
    """
    from morphostyle.motion.resample import resample_positions

    if not np.isfinite(speed) or not 0.25 <= speed <= 4.0:
        raise ValueError(f"speed must be in [0.25, 4], got {speed}")
    positions = recover_all_frames(features)  # (T, 22, 3)
    fast = resample_positions(positions, FPS * speed, FPS)  # (about T / speed, 22, 3)
    if len(fast) < 2:
        raise ValueError(f"{len(features)} rows at speed {speed} leave fewer than 2 frames")
    return extract_features(fast, uniform=False, place=False).astype(features.dtype)


def mirror_features(features: np.ndarray) -> np.ndarray:
    """Left/right mirrored features (T-1, 263), recomputed from the mirrored recovered motion.

    Mirroring is exact in positions; features are re-extracted from the mirrored positions (with
    ``uniform`` and ``place`` off), so every channel stays consistent (train-time augmentation).
    """
    from morphostyle.motion.skeleton import mirror_positions

    mirrored = mirror_positions(recover_all_frames(features))  # (T + 1, 22, 3)
    out = extract_features(mirrored, uniform=False, place=False)
    return out.astype(features.dtype)
