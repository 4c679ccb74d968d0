"""Source skeletons to canonical motion: a stream's windows become canonical 22-joint frames at 20 fps.

A stream's ``Source`` is the canonical skeleton, a named rig the worker knows (``welcome.rigs``:
the built-in rig maps of ``motion/rigs.py``) or a declared rig (joint names, parents, rest offsets,
optional joint map). ``SourceConverter`` binds it once at ``open_stream`` (an unmappable rig is
``unknown_rig``) and turns each window (positions, or local rotations plus root through forward
kinematics on the declared offsets) into canonical joint positions in metres; the stream's
``motion.resample.Resampler`` then brings them from the source rate to 20 fps by linear
interpolation of the positions, streaming (output frame k lies at source time k / 20 s, as
``protocol/SPEC.md`` section 1 defines), so any split of the same source frames into windows gives
the same canonical frames.

Named rigs carry no skeleton, so the joint order of their windows is fixed here: ``rig_joint_names``
lists the rig map's source joints in canonical joint order (the first alternative of each entry,
both ends of a ``between``); windows of a named rig are positions only.
"""

from __future__ import annotations

import numpy as np

from morphostyle.canonical import FPS
from morphostyle.errors import ConfigError
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.rigs import BUILTIN_RIGS, ResolvedMap, builtin_rig, detect_rig, rig_from_dict
from morphostyle.motion.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, canonical_skeleton
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.messages import Source, Window

E = ErrorCode
CANONICAL_FPS = FPS


def rig_joint_names(name: str) -> tuple[str, ...]:
    """The joints (in order) that a window of the named rig ``name`` carries."""
    rig = builtin_rig(name)
    out: list[str] = []
    for joint in JOINT_NAMES:
        spec = rig.joints.get(joint)
        if spec is None:
            continue
        for n in (spec.between if spec.between else spec.names[:1]):
            if n not in out:
                out.append(n)
    return tuple(out)


class SourceConverter:
    """One stream's source skeleton, bound to the canonical joints (see the module docstring)."""

    def __init__(self, source: Source) -> None:
        self.kind = source.kind
        self.scale = float(source.scale)
        self.resolved: ResolvedMap | None = None
        self.offsets: np.ndarray | None = None  # (J, 3) metres, for rotation windows
        self.parents: tuple[int, ...] = PARENTS
        try:
            if source.kind == "canonical":
                self.names = JOINT_NAMES
                self.offsets = canonical_skeleton().offsets
            elif source.kind == "rig":
                if source.name not in BUILTIN_RIGS:
                    raise ProtocolError(E.UNKNOWN_RIG, f"no rig named {source.name!r}; this worker knows "
                                                       f"{', '.join(BUILTIN_RIGS)}")
                self.names = rig_joint_names(source.name)
                fake = (-1,) + (0,) * (len(self.names) - 1)  # a named rig's windows give positions only
                self.resolved = builtin_rig(source.name).resolve(self.names, fake, source.name)
                self.parents = fake
            else:
                sk = source.skeleton
                assert sk is not None
                self.names, self.parents = tuple(sk.joint_names), tuple(sk.parents)
                self.offsets = np.asarray(sk.offsets, np.float64) * self.scale
                if source.joint_map is not None:
                    rig = rig_from_dict({"name": sk.name or "declared",
                                         "joints": {c: n for n, c in source.joint_map.items()}}, "joint_map")
                else:
                    rig = detect_rig(self.names, sk.name or "declared")
                self.resolved = rig.resolve(self.names, self.parents, sk.name or "declared")
        except ConfigError as exc:
            raise ProtocolError(E.UNKNOWN_RIG, f"the source rig cannot be mapped to the 22 joints: "
                                               f"{str(exc).splitlines()[0][:300]}") from None

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def check(self, window: Window) -> None:
        """``input_mismatch`` for a window that does not fit this source."""
        arr = window.positions if window.positions is not None else window.rotations
        if arr is not None and arr.shape[1] != self.num_joints:
            raise ProtocolError(E.INPUT_MISMATCH, f"the window has {arr.shape[1]} joints, the stream's source "
                                                  f"skeleton {self.num_joints}")
        if window.features is not None and self.kind != "canonical":
            raise ProtocolError(E.INPUT_MISMATCH, "feature windows are for canonical sources only")
        if window.rotations is not None and self.offsets is None:
            raise ProtocolError(E.INPUT_MISMATCH, "a named rig has no rest offsets here: send positions")

    def to_canonical(self, window: Window) -> np.ndarray:
        """Positions or rotations + root of a checked window -> canonical positions (F, 22, 3), metres."""
        if window.positions is not None:
            glob = np.asarray(window.positions, np.float64) * self.scale  # (F, J, 3)
        else:
            rot = np.asarray(window.rotations, np.float64)
            rot = rot / np.linalg.norm(rot, axis=-1, keepdims=True)  # (F, J, 4)
            root = np.asarray(window.root, np.float64) * self.scale  # (F, 3)
            glob, _ = forward_kinematics(rot, root, self.offsets, self.parents)
        if self.resolved is None:
            return glob
        return self.resolved.apply(glob)  # (F, 22, 3)


assert NUM_JOINTS == len(JOINT_NAMES)
