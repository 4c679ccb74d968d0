"""The canonical facts the wire protocol depends on (``protocol/SPEC.md``, section "Skeletons"), and its bounds.

The protocol imports nothing of ``morphostyle.motion``, so the canonical skeleton it names on the wire
is restated here: the 22 SMPL joints in SMPL order with their parents (``tests/protocol/test_spec.py``
checks they agree with ``morphostyle.motion``). The joint count, the 20 fps canonical rate, the 263-dim
HumanML3D feature vector, the 196-frame chunk and the alpha range come from ``morphostyle.canonical``,
under the names protocol code uses. The other values bound what a message may carry.
"""

from __future__ import annotations

from morphostyle.canonical import ALPHA_MAX, FEATURE_DIM, NUM_JOINTS
from morphostyle.canonical import CHUNK as CHUNK_FRAMES  # the paper's window T, in canonical frames
from morphostyle.canonical import FPS as CANONICAL_FPS  # frames per second of canonical motion and output

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)

MAX_FPS = 1000.0  # largest source frame rate a stream may declare
MAX_BETA = 32  # longest shape (phenotype) vector
MAX_COORD = 1.0e6  # bound on every float in an array (positions in source units, features)
QUAT_NORM_TOL = 0.01  # | |q| - 1 | allowed for rotation quaternions (w, x, y, z)
MAX_TIMINGS = 16  # entries of a frames message's timings map

__all__ = [
    "JOINT_NAMES", "NUM_JOINTS", "PARENTS", "CANONICAL_FPS", "FEATURE_DIM", "CHUNK_FRAMES", "MAX_FPS", "MAX_BETA",
    "MAX_COORD", "QUAT_NORM_TOL", "ALPHA_MAX", "MAX_TIMINGS",
]
