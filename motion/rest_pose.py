"""An anatomical T-pose rest for the canonical skeleton, and the rotations re-expressed on it.

Conventions: Y up, +Z forward, +X the body's left, metres, quaternions (w, x, y, z) as in
``motion/rotations.py``, and the BVH kinematic convention of ``motion/kinematics.py``: ``q[j]`` is
joint j's local rotation, ``G[j] = G[parent] q[j]`` its global one, and
``p[j] = p[parent] + G[parent] offset[j]``.

The canonical rest (``skeleton.py``, HumanML3D's axis-aligned directions) is not what rigs expect:
the arms hang down, the clavicle bone (collar -> shoulder) points down so the shoulder joint sits a
clavicle length below the collar, and the head bone points forward. :func:`tpose_corrections`
gives every joint j a rotation ``C[j]`` (its frame's correction), and the new rest and rotations are

* ``offset'[j] = C[parent]^-1 offset[j]`` (the root's offset is kept),
* ``q'[j] = C[parent]^-1 q[j] C[j]`` and, for the root, ``q'[0] = q[0] C[0]``.

By induction ``G'[j] = G[j] C[j]`` (the root: ``G'[0] = q[0] C[0]``; a child:
``G'[p] q'[j] = G[p] C[p] C[p]^-1 q[j] C[j] = G[j] C[j]``), hence
``p'[j] = p'[p] + G'[p] offset'[j] = p[p] + G[p] C[p] C[p]^-1 offset[j] = p[j]``: FK of the new rest and
rotations gives exactly the old world positions, for any C, and every bone keeps its length (a
rotation of an offset). The inverse is ``q[j] = C[parent] q'[j] C[j]^-1``
(:func:`rerest_rotations` with ``inverse=True``).

C only changes what "identity rotation" means. It is chosen so that the new rest offsets point
along :data:`TPOSE_DIRECTIONS` (arms out along +-X, spine, neck and head up, legs down, toes
forward): ``C[j]`` maps the target direction of j's child bone onto the old one,

* a joint with one child: the shortest arc from the target to the old direction (for the arms,
  down to sideways, that is the abduction about the forward axis, so a twist-free arm stays
  twist-free);
* a branch joint (pelvis: spine1 and the hips; spine3: neck and the collars) has one C for all its
  children, so not every child can get an arbitrary direction. C puts the spine child exactly
  along +Y and the left-minus-right difference of the two side children in the +X half of the XY
  plane; the side bones (pelvis -> hips, spine3 -> collars) keep their angle to the spine as the
  skeleton has it (on branch-fitted rests, ``kinematics.fit_branch_rest``: out and somewhat down
  for the hips, out and up for the collars, as in real rigs). If the side children are missing or
  their difference is parallel to the spine, the shortest arc of the spine child is used;
* a leaf (feet, head, wrists) or a joint whose only child has zero length: its parent's C, so
  its rotation keeps its meaning along the bone (an identity leaf stays identity).

The pelvis "stub": BVH importers that draw a joint with several children (Blender's) take the mean
of the children's rest offsets as the bone's tail. For the pelvis that mean is about 2 cm long
(spine1 up, the two hips out and a little down nearly cancel), and no choice of rest can change it
without changing world positions: all three children rotate with the one ``C[0]``, and the length
of the mean of rotated vectors is the length of the mean of the originals; the root's OFFSET does
not enter it either (the root's position channels replace it). Only an extra joint (a 23rd name)
or an End Site inside the root's block makes it a real bone. Blender reads such an End Site as the
bone's tail (checked with Blender 3.4's importer: pelvis -> spine1, 13 cm, spine1 connected), but
an End Site in a joint that has children is outside the usual BVH grammar and strict readers may
reject it, so the writer adds it only on request (``bvh.motion_bvh(..., pelvis_tail=True)``).
"""

from __future__ import annotations

import numpy as np

from morphostyle.errors import ConfigError
from morphostyle.motion.rotations import matrix_to_quat, qbetween, qidentity, qinv, qmul, qnormalize, qrot
from morphostyle.motion.skeleton import JOINT_NAMES, PARENTS, Skeleton, children_of

#: Rest poses a writer can use: the canonical axis-aligned one, or the T-pose of this module.
REST_POSES: tuple[str, ...] = ("canonical", "tpose")

#: Unit direction, in the T-pose, of the bone ending at each joint (from its parent). ``None``: the
#: root, and the side children of the branch joints, whose direction follows from the branch's C.
TPOSE_DIRECTIONS: dict[str, tuple[float, float, float] | None] = {
    "pelvis": None, "left_hip": None, "right_hip": None, "spine1": (0.0, 1.0, 0.0),
    "left_knee": (0.0, -1.0, 0.0), "right_knee": (0.0, -1.0, 0.0), "spine2": (0.0, 1.0, 0.0),
    "left_ankle": (0.0, -1.0, 0.0), "right_ankle": (0.0, -1.0, 0.0), "spine3": (0.0, 1.0, 0.0),
    "left_foot": (0.0, 0.0, 1.0), "right_foot": (0.0, 0.0, 1.0), "neck": (0.0, 1.0, 0.0),
    "left_collar": None, "right_collar": None, "head": (0.0, 1.0, 0.0),
    "left_shoulder": (1.0, 0.0, 0.0), "right_shoulder": (-1.0, 0.0, 0.0), "left_elbow": (1.0, 0.0, 0.0),
    "right_elbow": (-1.0, 0.0, 0.0), "left_wrist": (1.0, 0.0, 0.0), "right_wrist": (-1.0, 0.0, 0.0),
}

#: Branch joint -> (spine child, left side child, right side child).
BRANCHES: dict[str, tuple[str, str, str]] = {
    "pelvis": ("spine1", "left_hip", "right_hip"),
    "spine3": ("neck", "left_collar", "right_collar"),
}

_UP = np.array([0.0, 1.0, 0.0])
_LEFT = np.array([1.0, 0.0, 0.0])


def _frame(primary: np.ndarray, lateral: np.ndarray, eps: float) -> np.ndarray | None:
    """Orthonormal (3, 3) with columns (primary, lateral made orthogonal to it, their cross); None if
    lateral is (nearly) parallel to primary."""
    e1 = primary / np.linalg.norm(primary)
    lat = lateral - (lateral @ e1) * e1
    n = np.linalg.norm(lat)
    if n < eps:
        return None
    e2 = lat / n
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def _check(skeleton: Skeleton) -> None:
    if tuple(skeleton.names) != JOINT_NAMES or tuple(skeleton.parents) != PARENTS:
        raise ValueError("the T-pose rest needs the canonical 22-joint skeleton (SMPL names and parents)")


def tpose_corrections(skeleton: Skeleton, eps: float = 1e-9) -> np.ndarray:
    """Per-joint corrections C (22, 4) taking ``skeleton``'s rest to the T-pose (see module doc).

    ``skeleton`` is the canonical 22-joint skeleton with any bone lengths and rest directions
    (the axis-aligned canonical ones, a branch-fitted rest, or offsets measured on a clip).
    """
    _check(skeleton)
    off = skeleton.offsets  # (22, 3)
    lengths = np.linalg.norm(off, axis=-1)  # (22,)
    kids = children_of(skeleton.parents)
    index = {n: j for j, n in enumerate(skeleton.names)}
    corr = qidentity((skeleton.num_joints,))  # (22, 4)
    for j, name in enumerate(skeleton.names):
        p = skeleton.parents[j]
        inherited = corr[p] if p >= 0 else qidentity()
        ch = [c for c in kids[j] if lengths[c] > eps]
        if name in BRANCHES:
            spine, left, right = (index[n] for n in BRANCHES[name])
            if lengths[spine] <= eps:
                corr[j] = inherited
                continue
            old = None
            if lengths[left] > eps and lengths[right] > eps:
                old = _frame(off[spine], off[left] / lengths[left] - off[right] / lengths[right], 1e-6)
            target_up = np.asarray(TPOSE_DIRECTIONS[skeleton.names[spine]])
            if old is None:
                corr[j] = qbetween(target_up, off[spine])
            else:
                new = _frame(target_up, _LEFT, 1e-6)
                corr[j] = matrix_to_quat(old @ new.T)  # maps the target frame onto the old one
        elif len(ch) == 1 and TPOSE_DIRECTIONS[skeleton.names[ch[0]]] is not None:
            c = ch[0]
            corr[j] = qbetween(np.asarray(TPOSE_DIRECTIONS[skeleton.names[c]]), off[c])
        else:
            corr[j] = inherited
    return qnormalize(corr)


def rerest_skeleton(skeleton: Skeleton, corrections: np.ndarray) -> Skeleton:
    """The rest skeleton with offsets ``C[parent]^-1 offset[j]`` (the root's offset kept)."""
    off = np.array(skeleton.offsets)  # (J, 3)
    par = np.asarray(skeleton.parents)
    off[1:] = qrot(qinv(corrections[par[1:]]), off[1:])
    return Skeleton(skeleton.names, skeleton.parents, off)


def rerest_rotations(
    rotations: np.ndarray,  # (..., J, 4)
    corrections: np.ndarray,  # (J, 4)
    parents: tuple[int, ...] | list[int],
    inverse: bool = False,
) -> np.ndarray:
    """Local rotations re-expressed for the corrected rest: ``C[parent]^-1 q C[j]`` (the root:
    ``q C[0]``); ``inverse=True`` undoes it (``C[parent] q' C[j]^-1``). Returns (..., J, 4)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    corrections = np.asarray(corrections, dtype=np.float64)
    par = np.asarray(parents)
    parent_corr = qidentity((len(parents),))  # (J, 4) C[parent] (identity for the root)
    parent_corr[1:] = corrections[par[1:]]
    if inverse:
        left, right = parent_corr, qinv(corrections)
    else:
        left, right = qinv(parent_corr), corrections
    return qnormalize(qmul(qmul(left, rotations), right))  # (..., J, 4)


def to_tpose(skeleton: Skeleton, rotations: np.ndarray) -> tuple[Skeleton, np.ndarray]:
    """(T-pose rest skeleton, local rotations (..., 22, 4) on it) for rotations on ``skeleton``;
    FK of the result equals FK of the input (same root positions)."""
    corr = tpose_corrections(skeleton)
    return rerest_skeleton(skeleton, corr), rerest_rotations(rotations, corr, skeleton.parents)


def with_rest(skeleton: Skeleton, rotations: np.ndarray, rest: str = "canonical") -> tuple[Skeleton, np.ndarray]:
    """``rest`` "canonical": the inputs unchanged; "tpose": :func:`to_tpose`."""
    if rest == "canonical":
        return skeleton, np.asarray(rotations, dtype=np.float64)
    if rest == "tpose":
        return to_tpose(skeleton, rotations)
    raise ConfigError(f"unknown rest pose {rest!r}", f"use one of {', '.join(REST_POSES)}")

