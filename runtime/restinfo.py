"""The target body's rest offsets as the wire carries them (``stream_opened``, ``ack``, ``frames``).

A rig driven by the worker's rotations needs the rest they are relative to. ``body_rest`` is the
target body's own rest skeleton (its bone lengths; the branch side bones as the body has them),
sent in ``stream_opened`` and in the ``ack`` of a ``set_body``. The rotations of ``frames`` are
relative to the stream's finishing rest (``model.infer.windows.Finisher``): the body's bone
directions with the side bones of the pelvis and spine3 fitted once to the stream's first frames,
at the bone lengths of each frame. ``frames_rest`` gives that rest at the lengths of a block's last
frame, so that FK of the rotations on it from ``root`` reproduces the positions. Offsets are
(22, 3) float32 metres in the spec's frame, row 0 (the root) zero.
"""

from __future__ import annotations

import numpy as np

from morphostyle.model.infer.stylizer import Body
from morphostyle.motion.skeleton import bone_lengths_of
from morphostyle.runtime.pipeline import StreamPipeline


def body_rest(body: Body) -> np.ndarray:
    """The rest offsets (22, 3) float32 of a target body's skeleton, root row zero."""
    off = np.array(body.skeleton.offsets, np.float32)  # (22, 3)
    off[0] = 0.0
    return off


def frames_rest(pipe: StreamPipeline, positions: np.ndarray) -> np.ndarray | None:
    """The rest (22, 3) float32 the rotations of a block with joint ``positions`` (N, 22, 3) are relative
    to, at the bone lengths of its last frame; None before the stream's rest is fitted."""
    dirs = pipe.finisher.rest_dirs
    if dirs is None or len(positions) == 0:
        return None
    unit = dirs.offsets / np.maximum(dirs.bone_lengths, 1e-12)[:, None]  # (22, 3)
    lengths = bone_lengths_of(np.asarray(positions[-1], np.float64))  # (22,)
    off = (unit * lengths[:, None]).astype(np.float32)  # (22, 3)
    off[0] = 0.0
    return off
