"""Forward and inverse kinematics on any rest skeleton (BVH convention).

Convention (the BVH one): joint j's local rotation ``q[j]`` is relative to its parent's frame and
moves j's *children*; ``R[j] = R[parent] * q[j]`` and ``p[j] = p[parent] + R[parent] * offset[j]``;
the root's local rotation is its global one and its position is given. Y up, +Z forward, metres,
quaternions (w, x, y, z). HumanML3D's own rotation convention (rotation stored at the child,
chains restarting from the root) lives in ``features.py`` and is used only for the 263 features.

Inverse kinematics recovers local rotations from joint positions on a given skeleton with a
defined twist choice:

* a joint with one child gets the shortest-arc (swing-only, zero-twist) rotation that turns its
  child's rest offset, seen in the parent's frame, onto the observed bone direction;
* a joint with several children (pelvis, spine3) gets the least-squares rotation (Kabsch, weighted
  by rest bone length) that best aligns all its children's rest offsets with the observed bones;
  this makes FK(IK(p)) exact whenever p comes from a rigid skeleton with the same rest shape;
* a leaf joint gets the identity (its rotation moves nothing).

Zero-length bones (a joint placed on its parent) carry no direction: they get the identity too and
never produce NaN.

Real clips are not all on one rest shape at the branch joints: the angle between the neck and
the collars (and between the spine and the hips) depends on the capture rig and the performer,
so no single rotation at spine3 fits all three children of a clip against the canonical
axis-aligned rest (the arms would be off by up to 16 cm). ``fit_branch_rest`` therefore adapts a
skeleton's rest directions at branch joints to a clip (bone lengths unchanged, the primary child's
rest direction unchanged): with it, FK(IK(p)) reproduces any clip whose branches are rigid, as
every clip converted from a BVH is.
"""

from __future__ import annotations

import numpy as np

from morphostyle.motion.rotations import matrix_to_quat, qbetween, qidentity, qinv, qmul, qrot
from morphostyle.motion.skeleton import Skeleton, children_of


def depth_levels(parents: tuple[int, ...] | list[int]) -> list[np.ndarray]:
    """Joints grouped by depth in the tree (level 0: the roots), each level's joints ascending; every
    joint's parent is in an earlier level, so a level's joints can be computed together."""
    depth: list[int] = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    d = np.asarray(depth)
    return [np.flatnonzero(d == k) for k in range(int(d.max()) + 1)] if len(d) else []


def forward_kinematics(
    local_quats: np.ndarray,  # (..., J, 4)
    root_pos: np.ndarray,  # (..., 3)
    offsets: np.ndarray,  # (J, 3) or (..., J, 3)
    parents: tuple[int, ...] | list[int],
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations + root position -> (global positions (..., J, 3), global rotations (..., J, 4)).

    Works on numpy arrays and torch tensors alike (torch keeps gradients). Numpy computes one tree
    depth at a time (the same arithmetic per joint as a joint-by-joint walk).
    """
    try:
        import torch

        if isinstance(local_quats, torch.Tensor):
            return _forward_kinematics_walk(local_quats, root_pos, offsets, parents)
    except ImportError:  # pragma: no cover
        pass
    local_quats = np.asarray(local_quats)
    offsets = np.asarray(offsets)
    root_pos = np.asarray(root_pos)
    lead = np.broadcast_shapes(local_quats.shape[:-2], root_pos.shape[:-1], offsets.shape[:-2])
    nj = len(parents)
    dtype = np.result_type(local_quats, root_pos, offsets)
    gpos = np.empty(lead + (nj, 3), dtype)
    grot = np.empty(lead + (nj, 4), local_quats.dtype)
    par = np.asarray(parents)
    off = np.broadcast_to(offsets, lead + (nj, 3))
    q = np.broadcast_to(local_quats, lead + (nj, 4))
    for level in depth_levels(parents):
        roots = level[par[level] < 0]
        for j in roots:
            grot[..., j, :] = q[..., j, :]
            gpos[..., j, :] = root_pos + 0.0 * off[..., j, :]
        kids = level[par[level] >= 0]
        if kids.size:
            pk = par[kids]
            bone = off[..., kids, :] + 0.0 * root_pos[..., None, :]  # (..., n, 3)
            gpos[..., kids, :] = gpos[..., pk, :] + qrot(grot[..., pk, :], bone)
            grot[..., kids, :] = qmul(grot[..., pk, :], q[..., kids, :])
    return gpos, grot


def _forward_kinematics_walk(local_quats, root_pos, offsets, parents):
    """``forward_kinematics`` joint by joint (the torch path: differentiable, no in-place writes)."""
    import torch

    gpos = [None] * len(parents)
    grot = [None] * len(parents)
    for j, p in enumerate(parents):
        off = offsets[..., j, :]
        if p < 0:
            grot[j] = local_quats[..., j, :]
            gpos[j] = root_pos + 0.0 * off
        else:
            gpos[j] = gpos[p] + qrot(grot[p], off + 0.0 * root_pos)
            grot[j] = qmul(grot[p], local_quats[..., j, :])
    return torch.stack(gpos, dim=-2), torch.stack(grot, dim=-2)


def _kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) minimising sum w |R src_k - dst_k|^2; src/dst (..., K, 3), weights (..., K)."""
    h = np.einsum("...ki,...kj,...k->...ij", dst, src, weights)  # (..., 3, 3)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    diag = np.ones(h.shape[:-1])
    diag[..., 2] = d
    return (u * diag[..., None, :]) @ vt


def inverse_kinematics(positions: np.ndarray, skeleton: Skeleton, eps: float = 1e-9,
                       offsets: np.ndarray | None = None) -> np.ndarray:
    """Joint positions (..., J, 3) -> local rotations (..., J, 4) on ``skeleton`` (see module doc).

    The root position is ``positions[..., 0, :]``. Numpy only (data preparation and BVH export).
    ``offsets`` (..., J, 3), broadcastable to the positions' frames: a rest per frame (frames of
    several skeletons of ``skeleton``'s tree solved in one call; which bones have a direction is
    ``skeleton``'s); default ``skeleton.offsets``. A frame's result does not depend on the others.
    One tree depth at a time: the one-child joints of a level in one call (the same arithmetic per
    joint as a joint-by-joint walk), branch joints (Kabsch) one by one.
    """
    positions = np.asarray(positions, dtype=np.float64)
    lead = positions.shape[:-2]
    nj = skeleton.num_joints
    if positions.shape[-2:] != (nj, 3):
        raise ValueError(f"positions {positions.shape} do not match a {nj}-joint skeleton")
    kids = children_of(skeleton.parents)
    off = np.broadcast_to(skeleton.offsets if offsets is None else np.asarray(offsets, np.float64),
                          lead + (nj, 3))  # (..., J, 3)
    par = np.asarray(skeleton.parents)
    local = qidentity(lead + (nj,))
    glob = qidentity(lead + (nj,))
    nonzero = np.linalg.norm(skeleton.offsets, axis=-1) > eps  # (J,) bones with a direction
    live = [[c for c in kids[j] if nonzero[c]] for j in range(nj)]
    for level in depth_levels(skeleton.parents):
        single = np.asarray([j for j in level if len(live[j]) == 1 and par[j] >= 0], np.int64)
        if single.size:  # (..., n, ...) for the n one-child joints of this level
            child = np.asarray([live[j][0] for j in single], np.int64)
            parent_rot = glob[..., par[single], :]  # (..., n, 4)
            bone = positions[..., child, :] - positions[..., single, :]  # (..., n, 3)
            d = qrot(qinv(parent_rot), bone)
            ok = np.linalg.norm(bone, axis=-1, keepdims=True) > eps
            rest = off[..., child, :]  # (..., n, 3)
            q_loc = qbetween(rest, np.where(ok, d, rest))
            local[..., single, :] = q_loc
            glob[..., single, :] = qmul(parent_rot, q_loc)
        done = set(single.tolist())
        for j in level:
            if j in done:
                continue
            p = par[j]
            ch = live[j]
            if not ch:  # a leaf (or only zero-length children): identity, it moves nothing
                if p >= 0:
                    glob[..., j, :] = glob[..., p, :]
                continue
            parent_rot = glob[..., p, :] if p >= 0 else qidentity(lead)
            inv_parent = qinv(parent_rot)
            if len(ch) == 1:
                c = ch[0]
                bone = positions[..., c, :] - positions[..., j, :]
                d = qrot(inv_parent, bone)
                ok = np.linalg.norm(bone, axis=-1, keepdims=True) > eps
                q_loc = qbetween(off[..., c, :], np.where(ok, d, off[..., c, :]))
            else:
                src = off[..., ch, :]  # (..., K, 3)
                bones = np.stack([positions[..., c, :] - positions[..., j, :] for c in ch], axis=-2)
                norms = np.linalg.norm(bones, axis=-1, keepdims=True)
                dirs = np.where(norms > eps, bones / np.maximum(norms, eps), 0.0)
                lengths = np.linalg.norm(src, axis=-1)  # (..., K)
                unit_src = src / lengths[..., None]
                d = qrot(inv_parent[..., None, :], dirs)  # (..., K, 3) in the parent's frame
                q_loc = matrix_to_quat(_kabsch(unit_src, d, lengths))
            local[..., j, :] = q_loc
            glob[..., j, :] = qmul(parent_rot, q_loc)
    return local


def rigid_positions(positions: np.ndarray, rest: Skeleton, lengths: np.ndarray, eps: float = 1e-9,
                    offsets: np.ndarray | None = None) -> np.ndarray:
    """``forward_kinematics(inverse_kinematics(positions, rest), ...)`` with ``rest``'s directions and the
    per-frame bone ``lengths`` (T, J), computed directly: positions (T, J, 3) whose bones already have those
    lengths keep every one-child bone (IK's shortest arc turns the rest direction exactly onto it), and
    each branch joint's children move onto the branch's best-fit (Kabsch) rotation of their rest
    directions, carrying their subtrees along. Equal to the IK/FK round trip up to rounding, at a fraction
    of its cost. ``offsets`` (T, J, 3): a rest per frame, as in ``inverse_kinematics`` (default
    ``rest.offsets``)."""
    out = np.array(positions, dtype=np.float64, copy=True)  # (T, J, 3)
    kids = children_of(rest.parents)
    off = np.broadcast_to(rest.offsets if offsets is None else np.asarray(offsets, np.float64),
                          out.shape)  # (T, J, 3)
    nonzero = rest.bone_lengths > eps
    subtree = [[c] for c in range(rest.num_joints)]  # each joint's subtree, itself first
    for j in reversed(range(rest.num_joints)):
        p = rest.parents[j]
        if p >= 0:
            subtree[p] = subtree[p] + subtree[j]
    for j in range(rest.num_joints):
        ch = [c for c in kids[j] if nonzero[c]]
        if len(ch) < 2:
            continue
        src = off[:, ch]  # (T, K, 3)
        src_len = np.linalg.norm(src, axis=-1)  # (T, K)
        unit_src = src / src_len[..., None]  # (T, K, 3)
        bones = out[:, ch] - out[:, j : j + 1]  # (T, K, 3)
        norms = np.linalg.norm(bones, axis=-1, keepdims=True)
        dirs = np.where(norms > eps, bones / np.maximum(norms, eps), 0.0)
        rot = _kabsch(unit_src, dirs, src_len)  # (T, 3, 3)
        for k, c in enumerate(ch):
            new = out[:, j] + np.einsum("tij,tj->ti", rot, unit_src[:, k]) * lengths[:, c : c + 1]  # (T, 3)
            out[:, subtree[c]] += (new - out[:, c])[:, None]
    return out


def _branch_frame(primary: np.ndarray, lateral: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """Orthonormal frames (..., 3, 3) with columns (primary, lateral part orthogonal to it, cross)."""
    e1 = primary / np.maximum(np.linalg.norm(primary, axis=-1, keepdims=True), eps)
    lat = lateral - (lateral * e1).sum(-1, keepdims=True) * e1
    e2 = lat / np.maximum(np.linalg.norm(lat, axis=-1, keepdims=True), eps)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def fit_branch_rest(positions: np.ndarray, skeleton: Skeleton, eps: float = 1e-9) -> Skeleton:
    """Rest skeleton whose branch joints match a clip's (T, J, 3) mean child configuration.

    For every joint with three or more children, the children's directions are expressed in a frame
    built from the first child (the primary: spine1 for the pelvis, neck for spine3) and the
    difference of the first two others (left minus right), averaged over the clip, and mapped
    back into the same frame built from the skeleton's own rest offsets. The primary child's rest
    direction and every bone length are unchanged; joints with one child are untouched.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, skeleton.num_joints, 3)
    offsets = skeleton.offsets.copy()
    lengths = skeleton.bone_lengths
    for j, kids in enumerate(children_of(skeleton.parents)):
        kids = [c for c in kids if lengths[c] > eps]
        if len(kids) < 3:
            continue
        # Primary child: the one continuing the spine (largest rest y component).
        primary = max(kids, key=lambda c: offsets[c][1] / lengths[c])
        others = [c for c in kids if c != primary]
        a, b = others[0], others[1]
        bones = positions[:, kids] - positions[:, j : j + 1]  # (T, K, 3)
        dirs = bones / np.maximum(np.linalg.norm(bones, axis=-1, keepdims=True), eps)
        k = {c: i for i, c in enumerate(kids)}
        frame = _branch_frame(dirs[:, k[primary]], dirs[:, k[a]] - dirs[:, k[b]])  # (T, 3, 3)
        local = np.einsum("tji,tkj->tki", frame, dirs).mean(axis=0)  # (K, 3) in the data frame
        rest_frame = _branch_frame(offsets[primary], offsets[a] - offsets[b])  # (3, 3)
        for c in others:
            d = rest_frame @ local[k[c]]
            offsets[c] = d / max(np.linalg.norm(d), eps) * lengths[c]
    return Skeleton(skeleton.names, skeleton.parents, offsets)
