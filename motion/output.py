"""Motion files for users: the one writer of output BVH and ``.npz``, at the rate the user asks for.

Every command that writes motion (``stylize``, ``data convert``, ``stream -o``, ``export``) calls
``write_motion``: the frames (canonical joint order, local rotations on a rest skeleton, root
positions; Y up, metres, quaternions (w, x, y, z)) are resampled from their rate (20 fps for model
output) to ``fps`` (slerp of the local rotations, lerp of the root: ``motion.resample``; positions
are FK of the resampled rotations, so the two agree), then written as

* **BVH**: with a rest pose (``"tpose"``: arms out along +-X, head up, ``motion.rest_pose``; or
  ``"canonical"``: the skeleton's own rest) and a joint name set (``"mixamo"``, ``"unity"``,
  ``"smpl"``, ``motion.names``); the defaults are the T-pose with Mixamo names, which Blender
  imports and retargets as a humanoid;
* **.npz** (``NPZ_SCHEMA``): one schema with fixed dtypes, whatever command wrote it.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from morphostyle.errors import ConfigError, DataError
from morphostyle.motion.bvh import write_motion_bvh
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.resample import resample_local
from morphostyle.motion.skeleton import Skeleton

NPZ_SCHEMA: dict[str, tuple[str, str]] = {  # key -> (dtype, shape and meaning)
    "joints": ("float32", "(T, 22, 3) global joint positions, metres, Y up"),
    "rotations": ("float32", "(T, 22, 4) local rotations (w, x, y, z) on the rest offsets"),
    "root": ("float32", "(T, 3) root (pelvis) positions"),
    "offsets": ("float32", "(22, 3) rest offsets of each joint from its parent (the root's is 0)"),
    "parents": ("int32", "(22,) parent index of each joint, -1 for the root"),
    "names": ("<U", "(22,) joint names (SMPL order)"),
    "fps": ("float32", "() frames per second"),
    # optional, where the writer has them
    "features": ("float32", "(T20 - 1, 263) HumanML3D features at 20 fps (model input/output)"),
    "beta": ("float32", "(6,) the target body's phenotype"),
    "alpha": ("float32", "() stylisation strength"),
    "frame_index": ("int64", "(T20,) output frame indices at 20 fps (streams)"),
    "source_frame": ("int64", "(T20,) source frame each 20 fps output frame answers (streams)"),
}
OUTPUT_SUFFIXES = (".bvh", ".npz")
MAX_FPS = 1000.0


def check_output(path: str | os.PathLike) -> Path:
    """An output path that can be written (.bvh or .npz in an existing, writable folder)."""
    path = Path(path)
    if path.suffix.lower() not in OUTPUT_SUFFIXES:
        raise ConfigError(f"output {path} must end in .bvh or .npz")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise DataError(f"cannot write {path}: folder {parent} does not exist", "create it first")
    if not os.access(parent, os.W_OK) or (path.exists() and (path.is_dir() or not os.access(path, os.W_OK))):
        raise DataError(f"cannot write {path}: permission denied or not a file")
    return path


def resample_motion(skeleton: Skeleton, rotations: np.ndarray, root: np.ndarray, fps_in: float,
                    fps_out: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, 22, 4) rotations and (T, 3) root at ``fps_in`` -> (T', 22, 4), (T', 3) and FK joints
    (T', 22, 3) at ``fps_out``, covering the same duration (T' = frames of fps_out within it)."""
    if not (np.isfinite(fps_out) and 0 < fps_out <= MAX_FPS):
        raise ConfigError(f"--fps must be in (0, {MAX_FPS:g}], got {fps_out}")
    trans = np.zeros(rotations.shape[:-1] + (3,))  # (T, 22, 3): only the root translates
    trans[:, 0] = root
    rot, tr = resample_local(np.asarray(rotations, np.float64), trans, fps_in, fps_out)
    rot = rot / np.linalg.norm(rot, axis=-1, keepdims=True)
    root_out = tr[:, 0].copy()  # (T', 3)
    joints, _ = forward_kinematics(rot, root_out, skeleton.offsets, skeleton.parents)
    if len(rot) != len(rotations):  # an interpolated pose may dip below the floor the input's frames kept
        floor = min(float(np.min(forward_kinematics(np.asarray(rotations, np.float64), np.asarray(root, np.float64),
                                                    skeleton.offsets, skeleton.parents)[0][..., 1])), 0.0)
        lift = np.maximum(floor - joints[..., 1].min(axis=1), 0.0)  # (T',)
        root_out[:, 1] += lift
        joints[..., 1] += lift[:, None]
    return rot, root_out, joints


def write_motion(path: str | os.PathLike, skeleton: Skeleton, rotations: np.ndarray, root: np.ndarray,
                 fps_in: float, fps: float | None = None, rest: str = "tpose", names: str = "mixamo",
                 extra: dict[str, np.ndarray] | None = None) -> tuple[Path, int, float]:
    """Write frames (see the module docstring) at ``fps`` (None: ``fps_in``); returns (path, frames, fps)."""
    path = check_output(path)
    fps_out = float(fps_in if fps is None else fps)
    rot, root_out, joints = resample_motion(skeleton, rotations, root, float(fps_in), fps_out)
    try:
        if path.suffix.lower() == ".bvh":
            write_motion_bvh(path, skeleton, rot, root_out, fps=fps_out, rest=rest, names=names)
        else:
            arrays = {"joints": joints, "rotations": rot, "root": root_out, "offsets": skeleton.offsets,
                      "parents": np.asarray(skeleton.parents), "names": np.asarray(skeleton.names, dtype=str),
                      "fps": np.asarray(fps_out)}
            for k, v in (extra or {}).items():
                if k not in NPZ_SCHEMA:
                    raise ValueError(f"{k!r} is not in the .npz schema")
                arrays[k] = v
            typed = {k: np.asarray(v, dtype=NPZ_SCHEMA[k][0] if NPZ_SCHEMA[k][0] != "<U" else str)
                     for k, v in arrays.items()}
            buf = io.BytesIO()
            np.savez(buf, **typed)
            path.write_bytes(buf.getvalue())
    except OSError as err:
        raise DataError(f"cannot write {path}: {err.strerror or err}") from err
    return path, len(rot), fps_out


def add_output_options(p, fps_default: str = "the source's") -> None:
    """--fps, --rest and --names for every command that writes motion (motion/output.py)."""
    p.add_argument("--fps", type=float, default=None,
                   help=f"output frame rate (default: {fps_default}; frames are slerped from 20 fps)")
    p.add_argument("--rest", choices=["tpose", "canonical"], default="tpose",
                   help="BVH rest pose: 'tpose' (arms out along +-X, head up; default) or 'canonical' (HumanML3D's)")
    p.add_argument("--names", choices=["mixamo", "unity", "smpl"], default="mixamo",
                   help="BVH joint names (default mixamo: Blender and engines map them to a humanoid)")
