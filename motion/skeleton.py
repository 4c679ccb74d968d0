"""The canonical 22-joint skeleton (SMPL joint order, HumanML3D's uniform skeleton).

Every motion in MorphoStyle lives on this skeleton before it becomes features: the 22 SMPL joints
in SMPL order, with HumanML3D's rest offsets, so that our 263-dim features are interchangeable with
HumanML3D's. HumanML3D's "uniform skeleton" is ``raw_offset_direction * bone_length``: the unit
directions are ``t2m_raw_offsets`` of HumanML3D's ``paramUtil.py`` (axis-aligned: legs and arms
pointing down, hips and collars sideways, feet and head forward) and the lengths are those of its
example subject; they are readable from any HumanML3D ``new_joints`` file (the conformance sample in
``../shared/data/humanml3d-sample`` checks them in ``tests/test_skeleton.py``).

Conventions: Y up, +Z forward, +X to the body's left, metres. ``offsets[j]`` is joint j's rest
position relative to its parent. Bone b (b = 1..21) is the segment from ``parents[b]`` to joint b.
The rest pose is HumanML3D's axis-aligned one, not a T-pose; only bone lengths matter for the
features, the directions define what "identity rotation" means for our BVH output.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from morphostyle.canonical import NUM_JOINTS  # noqa: F401  (the canonical joint count, re-exported here)

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)

PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)

# HumanML3D's kinematic chains (t2m_kinematic_chain): right leg, left leg, spine to head,
# right arm, left arm. Its IK and FK walk these; the arm chains start at spine3 (joint 9).
KINEMATIC_CHAIN: tuple[tuple[int, ...], ...] = (
    (0, 2, 5, 8, 11),
    (0, 1, 4, 7, 10),
    (0, 3, 6, 9, 12, 15),
    (9, 14, 17, 19, 21),
    (9, 13, 16, 18, 20),
)

# Left/right mirror map: MIRROR[j] is the joint that j becomes when the body is reflected in x.
MIRROR: tuple[int, ...] = (0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20)

# HumanML3D t2m_raw_offsets: unit rest direction of bone j (from its parent), (22, 3).
RAW_OFFSETS = np.array(
    [
        [0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 1, 0],
        [0, -1, 0], [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0],
        [-1, 0, 0], [0, 0, 1], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0],
        [0, -1, 0],
    ],
    dtype=np.float64,
)

# Bone lengths of HumanML3D's uniform skeleton in metres, bone j for j = 1..21 (index 0 unused).
BONE_LENGTHS = np.array(
    [
        0.0, 0.10307395, 0.10988335, 0.13156825, 0.39362317, 0.39018813, 0.14319026,
        0.432433, 0.42564332, 0.057364702, 0.14338176, 0.14941867, 0.21936, 0.13748683,
        0.14338283, 0.103039265, 0.13161398, 0.12298431, 0.25683984, 0.26309186, 0.26601186,
        0.2698763,
    ],
    dtype=np.float64,
)

# Foot joints used by HumanML3D for contacts: (left ankle, left foot), (right ankle, right foot).
FOOT_LEFT: tuple[int, int] = (7, 10)
FOOT_RIGHT: tuple[int, int] = (8, 11)
# HumanML3D's face_joint_indx: right hip, left hip, right shoulder, left shoulder.
FACE_JOINTS: tuple[int, int, int, int] = (2, 1, 17, 16)


def children_of(parents: tuple[int, ...] | list[int] | np.ndarray) -> list[list[int]]:
    """Children lists for a parent array (parents[root] = -1)."""
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[int(p)].append(j)
    return kids


@dataclass(frozen=True)
class Skeleton:
    """A rest skeleton: joint names, parent indices and rest offsets (J, 3) in metres.

    ``offsets[0]`` is the root's rest position (usually zero). Joints are in topological order
    (every parent index is smaller than its child's), which FK and IK rely on.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray = field(repr=False)  # (J, 3)

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, dtype=np.float64)
        if off.shape != (len(self.names), 3) or len(self.parents) != len(self.names):
            raise ValueError(
                f"skeleton needs one name, parent and 3-vector offset per joint: got "
                f"{len(self.names)} names, {len(self.parents)} parents, offsets {off.shape}"
            )
        for j, p in enumerate(self.parents):
            if (j == 0) != (p < 0) or p >= j:
                raise ValueError(f"joint {j} ({self.names[j]}): parent {p} breaks topological order")
        off.setflags(write=False)
        object.__setattr__(self, "offsets", off)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def bone_lengths(self) -> np.ndarray:
        """(J,) length of the bone ending at each joint (0 for the root)."""
        lengths = np.linalg.norm(self.offsets, axis=-1)
        lengths[0] = 0.0
        return lengths

    def children(self) -> list[list[int]]:
        return children_of(self.parents)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def with_bone_lengths(self, lengths: np.ndarray) -> Skeleton:
        """Same directions, new bone lengths (J,) (entry 0 ignored)."""
        lengths = np.asarray(lengths, dtype=np.float64)
        unit = self.offsets / np.maximum(self.bone_lengths, 1e-12)[:, None]
        off = unit * lengths[:, None]
        off[0] = self.offsets[0]
        return Skeleton(self.names, self.parents, off)

    def rest_positions(self) -> np.ndarray:
        """(J, 3) global rest positions (offsets accumulated along the tree)."""
        pos = np.zeros_like(self.offsets)
        for j, p in enumerate(self.parents):
            pos[j] = self.offsets[j] + (pos[p] if p >= 0 else 0.0)
        return pos


def canonical_skeleton() -> Skeleton:
    """HumanML3D's uniform skeleton: raw directions times bone lengths, root at the origin."""
    return Skeleton(JOINT_NAMES, PARENTS, RAW_OFFSETS * BONE_LENGTHS[:, None])


def bone_lengths_of(positions: np.ndarray, parents: tuple[int, ...] = PARENTS) -> np.ndarray:
    """Bone lengths measured on joint positions (..., J, 3) -> (..., J); entry 0 is 0."""
    positions = np.asarray(positions)
    par = np.asarray(parents)
    lengths = np.zeros(positions.shape[:-1], dtype=positions.dtype)
    lengths[..., 1:] = np.linalg.norm(positions[..., 1:, :] - positions[..., par[1:], :], axis=-1)
    return lengths


def mirror_positions(positions: np.ndarray) -> np.ndarray:
    """Reflect joint positions (..., 22, 3) in the YZ plane and swap left/right joints."""
    out = np.asarray(positions)[..., list(MIRROR), :].copy()
    out[..., 0] *= -1.0
    return out
