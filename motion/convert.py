"""Any BVH -> canonical 22-joint motion (HumanML3D's skeleton and placement) at 20 fps.

Pipeline of :func:`load_canonical` / :func:`to_canonical`: read the BVH (``motion/bvh.py``, metres,
units given or detected), resample the source's local rotations by slerp and its local
translations linearly to the target rate (``motion/resample.py``: interpolated, never
decimated; the output spans the source's duration, frame k at time k / fps), forward kinematics,
take the 22 mapped joint positions (``motion/rigs.py``: detected or given rig, missing spine
joints interpolated along the chain), turn the clip upright if its up axis is not +Y (detected
from the body), then HumanML3D's ``uniform_skeleton`` (canonical bone lengths, root trajectory
scaled by the leg-length ratio) and ``normalize_placement`` (lowest joint of the clip at y = 0,
root xz at the origin and facing +Z at frame 0), both from ``motion/features.py``. With
``rotations=True`` the clip's local rotations come from ``kinematics.inverse_kinematics`` on
``kinematics.fit_branch_rest`` of the canonical skeleton (canonical bone lengths, branch
directions fitted to the clip), returned as ``rest``: FK of ``rotations`` on ``rest`` reproduces
``positions`` exactly.

Conventions: Y up, +Z forward, +X to the body's left, metres, quaternions (w, x, y, z), 20 fps.

Frame rate of the CMU iClone files (``../shared/data/cmu-iclone``): their ``Frame Time`` is
0.016667 (60 fps), while ``CMU_data.csv`` lists 120 fps for every one of the 61 trials. The CSV's
rate is the *original capture* rate; its "Frames 60fps" column equals each file's frame count, so
the files were resampled to 60 fps. The motion agrees: read at 60 fps, the walk trials have a
stride period of 1.0 to 1.5 s (002_01: 64 frames = 1.07 s, 005_01 and 006_01: 1.22 s) and net
speeds of 0.6 to 1.9 m/s, and the jog 002_03 a 0.73 s stride at 3.0 m/s; read at 120 fps every
walk would take 0.5 s strides (240 steps a minute) at up to 3.7 m/s, which no walk does. So the
files' own 60 fps is right: leave ``source_fps`` unset for them. ``source_fps`` overrides a file's
frame time where it is known to be wrong.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from morphostyle.errors import ConfigError, DataError
from morphostyle.motion.bvh import BVH, Source, read_bvh
from morphostyle.motion.kinematics import fit_branch_rest, forward_kinematics, inverse_kinematics
from morphostyle.motion.resample import resample_local
from morphostyle.motion.rigs import RigMap, detect_rig, load_rig
from morphostyle.motion.rotations import qbetween, qrot
from morphostyle.motion.skeleton import FOOT_LEFT, FOOT_RIGHT, Skeleton, canonical_skeleton

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class CanonicalMotion:
    """A clip on the canonical skeleton. ``positions`` (T, 22, 3) are on HumanML3D's uniform
    skeleton and placed (floor, origin, facing +Z); ``metric_positions`` (T, 22, 3) are the mapped
    source joints in metres with the same placement but the source's own bone lengths (for
    checking units and body size); ``rotations`` (T, 22, 4) local rotations on ``rest`` (the
    canonical skeleton with its branch directions fitted to the clip) if they were asked for."""

    positions: np.ndarray = field(repr=False)  # (T, 22, 3)
    fps: float
    source: str
    rig: str
    source_fps: float
    source_frames: int
    units: str
    up_axis: str
    interpolated: tuple[str, ...] = ()
    metric_positions: np.ndarray | None = field(default=None, repr=False)  # (T, 22, 3)
    rotations: np.ndarray | None = field(default=None, repr=False)  # (T, 22, 4)
    rest: Skeleton | None = field(default=None, repr=False)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])


def detect_up_axis(positions: np.ndarray) -> str:
    """'+y', '-y', '+z', ... : the axis the body's pelvis-to-head direction follows on average,
    for canonical joint positions (T, 22, 3)."""
    v = (positions[:, 15] - positions[:, 0]).mean(axis=0)  # (3,)
    feet = positions[:, [FOOT_LEFT[0], FOOT_RIGHT[0]]].mean(axis=1)  # (T, 3)
    v = v + (positions[:, 0] - feet).mean(axis=0)
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] >= 0 else "-") + "xyz"[k]


def _make_upright(positions: np.ndarray, up: str) -> np.ndarray:
    if up == "+y":
        return positions
    axis = np.zeros(3)
    axis[_AXES[up[1]]] = 1.0 if up[0] == "+" else -1.0
    q = qbetween(axis, np.array([0.0, 1.0, 0.0]))
    return qrot(np.broadcast_to(q, positions.shape[:-1] + (4,)), positions)


def to_canonical(
    bvh: BVH,
    rig: str | os.PathLike | RigMap | dict | None = None,
    fps: float = 20.0,
    source_fps: float | None = None,
    up_axis: str = "auto",
    rotations: bool = False,
) -> CanonicalMotion:
    """Convert an already-read :class:`~morphostyle.motion.bvh.BVH` (see :func:`load_canonical`)."""
    from morphostyle.motion.features import normalize_placement, uniform_skeleton

    if not (fps > 0 and np.isfinite(fps)):
        raise ConfigError(f"target fps {fps} must be a positive number", "use e.g. fps=20.0")
    if source_fps is not None and not (source_fps > 0 and np.isfinite(source_fps)):
        raise ConfigError(f"source_fps {source_fps} must be a positive number", "leave it unset to use the file's")
    rig_map = detect_rig(bvh.names, bvh.source) if rig is None else load_rig(rig)
    resolved = rig_map.resolve(bvh.names, bvh.parents, bvh.source)
    if bvh.num_frames < 2:
        raise DataError(f"{bvh.source}: {bvh.num_frames} frame(s); a motion needs at least 2",
                        "export the clip with its frames")
    src_fps = float(source_fps) if source_fps is not None else bvh.fps
    rot, trans = resample_local(bvh.rotations, bvh.translations, src_fps, fps)
    glob, _ = forward_kinematics(rot, trans[:, 0], trans, bvh.parents)  # (T', J, 3)
    mapped = resolved.apply(glob)  # (T', 22, 3)
    up = detect_up_axis(mapped) if up_axis == "auto" else up_axis.lower()
    if up_axis != "auto" and up not in {s + a for s in "+-" for a in "xyz"}:
        if up in _AXES:
            up = "+" + up
        else:
            raise ConfigError(f"up_axis {up_axis!r} is not one of auto, x, y, z, +y, -z, ...",
                              "most BVH files are Y up ('y'); Z-up exports need 'z'")
    mapped = _make_upright(mapped, up)
    metric = normalize_placement(mapped)  # (T', 22, 3)
    positions = normalize_placement(uniform_skeleton(mapped))  # (T', 22, 3)
    if not np.isfinite(positions).all():
        raise DataError(f"{bvh.source}: conversion produced non-finite positions",
                        "the rig map may place two mapped joints on each other; check the map")
    rest = fit_branch_rest(positions, canonical_skeleton()) if rotations else None
    local = inverse_kinematics(positions, rest) if rest is not None else None
    return CanonicalMotion(
        positions=positions, fps=float(fps), source=bvh.source, rig=rig_map.name, source_fps=src_fps,
        source_frames=bvh.num_frames, units=bvh.units, up_axis=up, interpolated=resolved.interpolated,
        metric_positions=metric, rotations=local, rest=rest,
    )


def load_canonical(
    source: Source | BVH,
    rig: str | os.PathLike | RigMap | dict | None = None,
    fps: float = 20.0,
    source_fps: float | None = None,
    units: str | float = "auto",
    up_axis: str = "auto",
    rotations: bool = False,
) -> CanonicalMotion:
    """Read a BVH (path, ``"archive.zip::member"``, ``(zip, member)`` or a :class:`BVH`) and
    convert it to canonical 22-joint positions at ``fps``.

    ``rig``: a built-in rig name, a .toml/.json map file, a dict or a RigMap (None: detected
    from the joint names). ``source_fps`` overrides the file's frame time. ``units``: see
    :func:`~morphostyle.motion.bvh.read_bvh`. ``up_axis``: "auto" or the file's up axis ("y",
    "z", "-y", ...). ``rotations=True`` also returns local rotations on the canonical skeleton.
    """
    bvh = source if isinstance(source, BVH) else read_bvh(source, units=units)
    return to_canonical(bvh, rig=rig, fps=fps, source_fps=source_fps, up_axis=up_axis, rotations=rotations)


# --------------------------------------------------------------------------- plausibility

# Stature over hip-joint (pelvis) height for adults (the hip joint centre sits at about 0.53 of
# standing height); used only by :func:`motion_stats` to turn joint positions into a height.
PELVIS_HEIGHT_RATIO = 0.53


def motion_stats(positions: np.ndarray, fps: float) -> dict[str, float]:
    """Plausibility numbers for placed canonical positions (T, 22, 3):

    ``standing_height`` (m): median pelvis height over the lowest foot joint divided by
    :data:`PELVIS_HEIGHT_RATIO`; ``head_height`` (m): median height of the head joint (which sits
    below the crown); ``foot_on_floor`` : fraction of frames whose lowest foot joint is within
    2 cm of y = 0; ``forward_speed`` (m/s): net root displacement along +Z (the frame-0 facing)
    over the clip's duration; ``planar_speed`` (m/s): mean horizontal root speed.
    """
    feet = positions[:, [FOOT_LEFT[0], FOOT_LEFT[1], FOOT_RIGHT[0], FOOT_RIGHT[1]], 1]  # (T, 4)
    lowest = feet.min(axis=1)  # (T,)
    root = positions[:, 0]  # (T, 3)
    duration = (positions.shape[0] - 1) / fps
    step = np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=-1)  # (T-1,)
    return {
        "standing_height": float(np.median(root[:, 1] - lowest) / PELVIS_HEIGHT_RATIO),
        "head_height": float(np.median(positions[:, 15, 1])),
        "foot_on_floor": float(np.mean(np.abs(lowest) <= 0.02)),
        "lowest_foot_median": float(np.median(lowest)),
        "forward_speed": float((root[-1, 2] - root[0, 2]) / duration) if duration > 0 else 0.0,
        "planar_speed": float(step.sum() / duration) if duration > 0 else 0.0,
    }
