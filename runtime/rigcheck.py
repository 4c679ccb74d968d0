"""Checks of a window against its stream's source that the wire spec promises before anything is consumed.

``check_window`` runs the stream pipeline's own checks (``StreamPipeline.check``) and adds two:

* features on a non-canonical source are ``input_mismatch`` naming the source kind (whatever the
  stream's rate);
* the first window of a named rig (``Source(kind=rig)``, positions, ``first_frame`` 0) must fit the
  rig: its joints, mapped onto the canonical ones by the rig map, must have limb proportions like a
  human's (bone lengths against the canonical rest, scale-free, left against right) and the feet
  must point the way the hips and shoulders face. A window whose joints are evidently in another
  order (a BVH's hierarchy order, say) or mirrored left/right is refused with ``joint_order`` and is
  not consumed.

``joint_order_problem`` is the test itself on canonical positions (F, 22, 3); it returns a message
for people or None.
"""

from __future__ import annotations

import numpy as np

from morphostyle.motion.skeleton import BONE_LENGTHS, JOINT_NAMES, bone_lengths_of
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.messages import Window
from morphostyle.runtime.pipeline import StreamPipeline

E = ErrorCode
CHECK_FRAMES = 8  # frames of the first window the joint-order test looks at
LIMBS = (4, 5, 7, 8, 18, 19, 20, 21)  # thighs, shins, upper arms, forearms (canonical joint of the bone's end)
PAIRS = ((4, 5), (7, 8), (18, 19), (20, 21), (10, 11))  # left / right bones
MAX_RATIO = 1.8  # a limb more than this far from the body's median proportion is implausible
MAX_SIDE_RATIO = 1.5  # a left bone this much longer or shorter than its right one is implausible
MIN_FOOT_COS = -0.5  # feet pointing backwards of the facing direction: mirrored


def joint_order_problem(canonical: np.ndarray) -> str | None:
    """Why canonical joint positions (F, 22, 3) cannot be a human in the canonical joint order, or None."""
    pos = np.asarray(canonical, np.float64)[:CHECK_FRAMES]  # (F, 22, 3)
    lengths = np.median(bone_lengths_of(pos), axis=0)  # (22,)
    ratio = lengths[list(LIMBS)] / BONE_LENGTHS[list(LIMBS)]  # (8,)
    scale = float(np.median(ratio))
    if not np.isfinite(scale) or scale <= 1e-9:
        return "the limbs have no length"
    off = np.abs(np.log(np.maximum(ratio, 1e-9) / scale))
    bad = [JOINT_NAMES[j] for j, d in zip(LIMBS, off, strict=True) if d > np.log(MAX_RATIO)]
    if bad:
        return (f"the bones ending at {', '.join(bad)} are more than {MAX_RATIO}x off the body's "
                "proportions")
    for a, b in PAIRS:
        la, lb = lengths[a], lengths[b]
        if min(la, lb) <= 1e-9 or max(la, lb) / min(la, lb) > MAX_SIDE_RATIO:
            return f"{JOINT_NAMES[a]} and {JOINT_NAMES[b]} bones differ by more than {MAX_SIDE_RATIO}x"
    across = (pos[:, 1] - pos[:, 2]) + (pos[:, 16] - pos[:, 17])  # (F, 3) toward the body's left
    forward = np.cross(across, np.array([0.0, 1.0, 0.0]))  # (F, 3)
    feet = (pos[:, 10] - pos[:, 7]) + (pos[:, 11] - pos[:, 8])  # (F, 3) ankles to toes
    forward[:, 1] = 0.0
    feet[:, 1] = 0.0
    norm = np.linalg.norm(forward, axis=-1) * np.linalg.norm(feet, axis=-1)  # (F,)
    ok = norm > 1e-12
    if ok.any():
        cos = float(np.mean(np.sum(forward[ok] * feet[ok], axis=-1) / norm[ok]))
        if cos < MIN_FOOT_COS:
            return "the feet point backwards of the way the hips and shoulders face (left and right swapped?)"
    return None


def check_window(pipe: StreamPipeline, window: Window) -> None:
    """The stream pipeline's checks plus the two of the module docstring; raises ``ProtocolError``."""
    kind = pipe.converter.kind
    if window.features is not None and kind != "canonical":
        raise ProtocolError(E.INPUT_MISMATCH, f"feature windows are for canonical sources only; this stream's "
                                              f"source is kind {kind!r}: send positions")
    pipe.check(window)
    if kind == "rig" and window.positions is not None and window.first_frame == 0:
        problem = joint_order_problem(pipe.converter.to_canonical(window))
        if problem is not None:
            raise ProtocolError(E.JOINT_ORDER, f"window: the joints do not fit the rig ({problem}); send them in "
                                               "the order of welcome.rig_joints")
