"""BVH motion files: a reader for any hierarchy and a writer, both in metres.

The reader takes any Biovision hierarchy: one ROOT, any number of JOINTs with 0, 3 or 6 channels
(position and rotation channels in any order, e.g. ``Xposition Yposition Zposition Zrotation
Xrotation Yrotation``), End Sites (kept as offsets in ``BVH.end_sites``; turned into joints only
with ``end_sites_as_joints=True``), and a MOTION block with one frame per line, parsed in one
vectorised numpy call. Sources are a path, or a member of a zip archive read in place, written
``"path/to/archive.zip::member/inside.bvh"`` (or the tuple ``(zip_path, member)``); list the BVH
members of an archive with :func:`list_bvh_members`. Units are given (``"m"``, ``"cm"``, ``"mm"``,
``"in"``, ``"cmu"``, the CMU ASF unit of 1/0.45 inch, or a float: metres per file unit) or
detected from the rest skeleton's size (see :func:`detect_units`); everything in a :class:`BVH`
is in metres.

Conventions: the file's axes are kept as they are (most files are Y up; a Z-up file stays Z up
here and is turned upright by ``motion/convert.py``), metres, quaternions (w, x, y, z), and the
BVH kinematic convention of ``motion/kinematics.py``: joint j's local rotation is relative to its
parent and rotates its children; a joint's local translation is its OFFSET unless it has position
channels, which then *replace* the offset (the common reading of 6-channel joints, e.g. the
Bandai Namco files, whose position channels repeat their offsets). An Euler channel order
``Zrotation Xrotation Yrotation`` is the intrinsic rotation ``R = Rz @ Rx @ Ry`` (degrees in the
file). Every malformed file raises :class:`~morphostyle.errors.DataError` naming the file and line, and
so does a file over the caps (:data:`MAX_BVH_BYTES` of text, :data:`MAX_BVH_FRAME_JOINTS` frames x joints),
checked before the motion is read or allocated; raise them with ``read_bvh(..., max_bytes=,
max_frame_joints=)`` or ``MORPHOSTYLE_BVH_MAX_BYTES`` / ``MORPHOSTYLE_BVH_MAX_FRAME_JOINTS``.

The writer (:func:`write_bvh`, :func:`format_bvh`) writes standard HIERARCHY/MOTION text that
Blender's importer reads: tabs, a 6-channel root, 3 rotation channels per joint, an End Site on
every leaf; :meth:`BVH.from_skeleton` builds a writable :class:`BVH` from a
:class:`~morphostyle.motion.skeleton.Skeleton` with local rotations and root positions.
:func:`motion_bvh` / :func:`write_motion_bvh` do the same for motion on the canonical 22-joint
skeleton with a chosen rest pose (``"canonical"`` or the anatomical ``"tpose"`` of
``motion/rest_pose.py``) and joint name set (``"smpl"``, ``"mixamo"``, ``"unity"``, see
``motion/names.py``); the same world joint positions come out of either.

Size: one format, read and written, in one module (about 850 lines): the reader's diagnostics, the
size caps, the writer and the rest-pose/name options share the channel and unit conventions stated here.
"""

from __future__ import annotations

import io
import math
import os
import re
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from morphostyle.errors import DataError
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.names import joint_names
from morphostyle.motion.rest_pose import with_rest
from morphostyle.motion.rotations import euler_to_quat, qidentity, qnormalize, quat_to_euler
from morphostyle.motion.skeleton import Skeleton, children_of

Source = str | os.PathLike | tuple[str | os.PathLike, str]

#: Metres per file unit for the unit names the reader accepts.
UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "in": 0.0254,
    "cmu": 0.0254 / 0.45,  # CMU ASF/AMC "length 0.45" unit, kept by many CMU BVH conversions
}
# Units tried by detection, and the size a human rest skeleton's longest path is expected to have.
_DETECT_UNITS = ("m", "cm", "mm", "in", "cmu")
_TYPICAL_SPAN_M = 1.75

_POS_CHANNELS = {"xposition": 0, "yposition": 1, "zposition": 2}
_ROT_CHANNELS = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_CANON_CHANNEL = {
    "xposition": "Xposition", "yposition": "Yposition", "zposition": "Zposition",
    "xrotation": "Xrotation", "yrotation": "Yrotation", "zrotation": "Zrotation",
}


@dataclass
class BVH:
    """A BVH clip in metres: hierarchy, channel layout and per-frame local transforms.

    ``rotations`` (T, J, 4) are local quaternions (identity for joints without rotation
    channels); ``translations`` (T, J, 3) are local translations: the offset, or the position
    channels where the joint has them (so ``translations[:, 0]`` is the root trajectory).
    ``channels[j]`` lists joint j's channel names in file order. ``end_sites`` holds
    ``(joint index, offset)`` for every End Site. ``scale`` is the metres per file unit applied.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray = field(repr=False)  # (J, 3) rest offsets, metres
    channels: tuple[tuple[str, ...], ...] = field(repr=False)
    frame_time: float
    rotations: np.ndarray = field(repr=False)  # (T, J, 4)
    translations: np.ndarray = field(repr=False)  # (T, J, 3)
    end_sites: tuple[tuple[int, np.ndarray], ...] = field(default=(), repr=False)
    scale: float = 1.0
    units: str = "m"
    source: str = "<memory>"

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def root_positions(self) -> np.ndarray:
        """(T, 3) root trajectory in metres."""
        return self.translations[:, 0]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def reordered(self, names: tuple[str, ...] | list[str]) -> BVH:
        """The same clip with its joints in the order ``names`` (all of them, parents first), e.g.
        to read a written canonical clip back in SMPL order (a file is always depth-first)."""
        if sorted(names) != sorted(self.names):
            raise ValueError(f"reordering needs exactly the clip's joints: {sorted(set(names) ^ set(self.names))}")
        perm = [self.names.index(n) for n in names]
        where = {old: new for new, old in enumerate(perm)}
        parents = tuple(where[self.parents[o]] if self.parents[o] >= 0 else -1 for o in perm)
        if any(p >= j for j, p in enumerate(parents)):
            raise ValueError("reordering must keep every parent before its children")
        return BVH(
            names=tuple(names), parents=parents, offsets=self.offsets[perm],
            channels=tuple(self.channels[o] for o in perm), frame_time=self.frame_time,
            rotations=self.rotations[:, perm], translations=self.translations[:, perm],
            end_sites=tuple((where[j], off) for j, off in self.end_sites), scale=self.scale,
            units=self.units, source=self.source,
        )

    def skeleton(self) -> Skeleton:
        """The rest skeleton (names, parents, offsets in metres)."""
        return Skeleton(self.names, self.parents, self.offsets)

    def global_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """FK: (global positions (T, J, 3), global rotations (T, J, 4)), metres."""
        return forward_kinematics(self.rotations, self.translations[:, 0], self.translations, self.parents)

    def rest_span(self) -> float:
        """Longest path between two joints or End Sites along the tree (metres): about a
        standing height or arm span for a human rig, whatever its rest pose."""
        return _tree_span(self.parents, self.offsets, self.end_sites)

    @classmethod
    def from_skeleton(
        cls,
        skeleton: Skeleton,
        rotations: np.ndarray,  # (T, J, 4)
        root_positions: np.ndarray,  # (T, 3)
        fps: float = 20.0,
        order: str = "ZXY",
        end_site_length: float = 0.05,
    ) -> BVH:
        """A writable clip for ``skeleton``: 6 channels on the root, 3 rotation channels (``order``)
        on every other joint, and an End Site on each leaf along its bone (``end_site_length`` m)."""
        rotations = np.asarray(rotations, dtype=np.float64)
        root_positions = np.asarray(root_positions, dtype=np.float64)
        nj = skeleton.num_joints
        if rotations.ndim != 3 or rotations.shape[1:] != (nj, 4):
            raise ValueError(f"rotations {rotations.shape} do not match (T, {nj}, 4)")
        if root_positions.shape != (rotations.shape[0], 3):
            raise ValueError(f"root_positions {root_positions.shape} do not match ({rotations.shape[0]}, 3)")
        order = order.upper()
        if sorted(order) != ["X", "Y", "Z"]:
            raise ValueError(f"Euler order {order!r} must be a permutation of XYZ")
        rot_ch = tuple(f"{a}rotation" for a in order)
        channels = tuple(
            (("Xposition", "Yposition", "Zposition") + rot_ch) if j == 0 else rot_ch for j in range(nj)
        )
        kids = children_of(skeleton.parents)
        ends = []
        for j in range(nj):
            if kids[j]:
                continue
            off = skeleton.offsets[j]
            norm = float(np.linalg.norm(off))
            direction = off / norm if norm > 1e-9 else np.array([0.0, 1.0, 0.0])
            ends.append((j, direction * end_site_length))
        trans = np.broadcast_to(skeleton.offsets, rotations.shape[:2] + (3,)).copy()  # (T, J, 3)
        trans[:, 0] = root_positions
        return cls(
            names=tuple(skeleton.names), parents=tuple(skeleton.parents),
            offsets=np.array(skeleton.offsets, dtype=np.float64), channels=channels,
            frame_time=1.0 / fps, rotations=qnormalize(rotations), translations=trans,
            end_sites=tuple(ends), scale=1.0, units="m",
        )


# ----------------------------------------------------------------------------------- sources

def split_source(source: Source) -> tuple[Path, str | None]:
    """``"a.zip::m.bvh"`` or ``(zip, member)`` -> (archive path, member); a plain path -> (path, None)."""
    if isinstance(source, tuple):
        if len(source) != 2:
            raise DataError(f"source {source!r} is not (zip_path, member)", "pass 'archive.zip::member.bvh'")
        return Path(source[0]), str(source[1])
    text = os.fspath(source)
    if "::" in text:
        archive, member = text.split("::", 1)
        return Path(archive), member
    return Path(text), None


def source_name(source: Source) -> str:
    path, member = split_source(source)
    return f"{path}::{member}" if member is not None else str(path)


def read_source_text(source: Source) -> str:
    """The text of a file on disk or of a zip member (read in place, never extracted)."""
    path, member = split_source(source)
    name = source_name(source)
    try:
        if member is None:
            data = path.read_bytes()
        else:
            with zipfile.ZipFile(path) as zf:
                try:
                    data = zf.read(member)
                except KeyError:
                    raise DataError(
                        f"{name}: no member {member!r} in archive {path}",
                        "list the archive's BVH files with morphostyle.motion.bvh.list_bvh_members()",
                    ) from None
    except FileNotFoundError:
        raise DataError(f"{name}: file not found", "check the path (zip members: 'archive.zip::member')") from None
    except IsADirectoryError:
        raise DataError(f"{name}: is a directory, not a BVH file", "pass a .bvh file") from None
    except zipfile.BadZipFile:
        raise DataError(f"{path}: not a readable zip archive", "check the archive, or pass a plain .bvh path") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def list_bvh_members(archive: str | os.PathLike) -> list[str]:
    """Sorted names of the ``.bvh`` members of a zip archive (use as ``f"{archive}::{name}"``)."""
    try:
        with zipfile.ZipFile(archive) as zf:
            return sorted(n for n in zf.namelist() if n.lower().endswith(".bvh"))
    except FileNotFoundError:
        raise DataError(f"{archive}: archive not found", "check the path") from None
    except zipfile.BadZipFile:
        raise DataError(f"{archive}: not a readable zip archive", "check the archive") from None


# ----------------------------------------------------------------------------------- reading

# Caps on what one BVH may cost, checked before anything the size of the motion is allocated (parsing takes
# roughly 20 bytes of memory per byte of text and ~100 bytes per joint-frame). Raise them per call
# (read_bvh(..., max_bytes=, max_frame_joints=)) or for the process with the environment variables below.
MAX_BVH_BYTES = 128 * 2**20  # file size (text bytes)
MAX_BVH_FRAME_JOINTS = 5_000_000  # 'Frames:' x joints (e.g. 100,000 frames of 50 joints)
ENV_MAX_BYTES = "MORPHOSTYLE_BVH_MAX_BYTES"
ENV_MAX_FRAME_JOINTS = "MORPHOSTYLE_BVH_MAX_FRAME_JOINTS"


def bvh_caps(max_bytes: int | None = None, max_frame_joints: int | None = None) -> tuple[int, int]:
    """(max bytes, max frames x joints): the arguments, else the environment variables, else the defaults."""
    caps = []
    for given, env, default in ((max_bytes, ENV_MAX_BYTES, MAX_BVH_BYTES),
                                (max_frame_joints, ENV_MAX_FRAME_JOINTS, MAX_BVH_FRAME_JOINTS)):
        if given is None:
            raw = os.environ.get(env)
            try:
                given = int(float(raw)) if raw else default
            except ValueError:
                raise DataError(f"{env}={raw!r} is not a number", f"set {env} to an integer, e.g. {default}") from None
        caps.append(int(given))
    return caps[0], caps[1]


def source_size(source: Source) -> int | None:
    """Bytes of a BVH source (a file's size, a zip member's uncompressed size), None when unknown."""
    path, member = split_source(source)
    try:
        if member is None:
            return path.stat().st_size
        with zipfile.ZipFile(path) as zf:
            return zf.getinfo(member).file_size
    except (OSError, KeyError, zipfile.BadZipFile):
        return None  # read_source_text names the problem


def _too_big(name: str, what: str, value: int, cap: int, arg: str, env: str) -> DataError:
    return DataError(f"{name}: {what} {value:,} exceeds the cap of {cap:,}",
                     f"split the file, or raise the cap: read_bvh(..., {arg}=N) or the environment variable "
                     f"{env}=N")


def read_bvh(
    source: Source,
    units: str | float = "auto",
    end_sites_as_joints: bool = False,
    *,
    max_bytes: int | None = None,
    max_frame_joints: int | None = None,
) -> BVH:
    """Read a BVH file (path, ``"archive.zip::member"`` or ``(zip, member)``) into metres.

    ``units``: ``"auto"`` (detect from the rest skeleton, :func:`detect_units`), a name in
    :data:`UNITS`, or metres per file unit. ``end_sites_as_joints`` appends every End Site as a
    rotation-less joint named ``<parent>_end`` (numbered if a joint has several). A file over
    ``max_bytes`` or whose ``Frames:`` x joints is over ``max_frame_joints`` is a ``DataError`` before
    it is read or parsed (defaults :data:`MAX_BVH_BYTES`, :data:`MAX_BVH_FRAME_JOINTS`, or the
    environment variables ``MORPHOSTYLE_BVH_MAX_BYTES`` / ``MORPHOSTYLE_BVH_MAX_FRAME_JOINTS``).
    """
    cap_bytes, cap_fj = bvh_caps(max_bytes, max_frame_joints)
    size = source_size(source)
    if size is not None and size > cap_bytes:
        raise _too_big(source_name(source), "file size (bytes)", size, cap_bytes, "max_bytes", ENV_MAX_BYTES)
    return parse_bvh(read_source_text(source), source_name(source), units, end_sites_as_joints,
                     max_bytes=cap_bytes, max_frame_joints=cap_fj)


def parse_bvh(
    text: str,
    name: str = "<string>",
    units: str | float = "auto",
    end_sites_as_joints: bool = False,
    *,
    max_bytes: int | None = None,
    max_frame_joints: int | None = None,
) -> BVH:
    """Parse BVH text (see :func:`read_bvh`, also for the caps); ``name`` is used in error messages."""
    cap_bytes, cap_fj = bvh_caps(max_bytes, max_frame_joints)
    if len(text) > cap_bytes:
        raise _too_big(name, "text size (characters)", len(text), cap_bytes, "max_bytes", ENV_MAX_BYTES)
    lines = text.splitlines()
    h = _parse_hierarchy(lines, name)
    motion_line = h["motion_line"]
    nchan = sum(len(c) for c in h["channels"])
    frames, frame_time, first_data = _parse_motion_header(lines, motion_line, name)
    joints = len(h["names"]) + (len(h["end_sites"]) if end_sites_as_joints else 0)
    if frames * max(joints, 1) > cap_fj:  # checked before the frames are parsed and the motion allocated
        raise _too_big(name, f"'Frames: {frames}' x {joints} joints =", frames * max(joints, 1), cap_fj,
                       "max_frame_joints", ENV_MAX_FRAME_JOINTS)
    data = _parse_frames(lines, first_data, frames, nchan, name)  # (T, C)

    scale = _resolve_units(units, h, name)
    offsets = np.asarray(h["offsets"], dtype=np.float64) * scale  # (J, 3)
    ends = tuple((j, np.asarray(o, dtype=np.float64) * scale) for j, o in h["end_sites"])
    names, parents, channels = list(h["names"]), list(h["parents"]), list(h["channels"])
    rotations, translations = _channels_to_transforms(data, offsets, channels, scale)
    if end_sites_as_joints and ends:
        counts: dict[int, int] = {}
        for j, _ in ends:
            counts[j] = counts.get(j, 0) + 1
        seen: dict[int, int] = {}
        extra_off, extra_names = [], []
        for j, off in ends:
            seen[j] = seen.get(j, 0) + 1
            suffix = "_end" if counts[j] == 1 else f"_end{seen[j]}"
            extra_names.append(names[j] + suffix)
            parents.append(j)
            channels.append(())
            extra_off.append(off)
        names += extra_names
        extra = np.asarray(extra_off)  # (E, 3)
        offsets = np.concatenate([offsets, extra], axis=0)
        t = data.shape[0]
        rotations = np.concatenate([rotations, qidentity((t, len(extra)))], axis=1)
        translations = np.concatenate([translations, np.broadcast_to(extra, (t,) + extra.shape)], axis=1)
        ends = ()
    unit_name = units if isinstance(units, str) and units != "auto" else _unit_name(scale)
    return BVH(
        names=tuple(names), parents=tuple(parents), offsets=offsets, channels=tuple(channels),
        frame_time=frame_time, rotations=rotations, translations=translations, end_sites=ends,
        scale=scale, units=unit_name, source=name,
    )


def _tokens(line: str) -> list[str]:
    return line.replace("{", " { ").replace("}", " } ").split()


def _parse_hierarchy(lines: list[str], name: str) -> dict:
    """Walk the HIERARCHY block; returns names, parents, offsets (file units), channels,
    end sites and the index of the MOTION line."""
    hint_fmt = "the file is not valid BVH; re-export it, or fix the line named above"
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        raise DataError(f"{name}: empty file", "pass a BVH file (HIERARCHY ... MOTION ...)")
    if _tokens(lines[i])[0].upper() != "HIERARCHY":
        raise DataError(f"{name}, line {i + 1}: expected 'HIERARCHY', found {lines[i].strip()[:40]!r}",
                        "is this a BVH file?")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: list[tuple[int, list[float]]] = []
    stack: list[int] = []  # open blocks: joint index, or -2 for an End Site
    pending: tuple[str, int] | None = None  # ("joint", index) / ("end", -2) waiting for "{"
    saw_root = False
    i += 1
    while i < len(lines):
        toks = _tokens(lines[i])
        lineno = i + 1
        k = 0
        while k < len(toks):
            t = toks[k]
            key = t.upper()
            where = f"{name}, line {lineno}"
            if key in ("ROOT", "JOINT"):
                if k + 1 >= len(toks) or toks[k + 1] in "{}":
                    raise DataError(f"{where}: {t} without a joint name", hint_fmt)
                if key == "ROOT":
                    if saw_root:
                        raise DataError(
                            f"{where}: a second ROOT ({toks[k + 1]!r}); only one skeleton per file is supported",
                            "split the file into one BVH per skeleton",
                        )
                    if stack:
                        raise DataError(f"{where}: ROOT inside another joint's block", hint_fmt)
                    saw_root = True
                    parent = -1
                else:
                    if not stack or stack[-1] < 0:
                        raise DataError(f"{where}: JOINT {toks[k + 1]!r} outside a joint's block", hint_fmt)
                    parent = stack[-1]
                jname = " ".join(toks[k + 1 :]).strip()
                if jname in names:
                    raise DataError(f"{where}: joint name {jname!r} is used twice", "give every joint its own name")
                names.append(jname)
                parents.append(parent)
                offsets.append([0.0, 0.0, 0.0])
                channels.append(())
                pending = ("joint", len(names) - 1)
                k = len(toks)
                continue
            if key == "END":
                if k + 1 >= len(toks) or toks[k + 1].upper() != "SITE":
                    raise DataError(f"{where}: 'End' must be followed by 'Site'", hint_fmt)
                if not stack or stack[-1] < 0:
                    raise DataError(f"{where}: End Site outside a joint's block", hint_fmt)
                end_sites.append((stack[-1], [0.0, 0.0, 0.0]))
                pending = ("end", -2)
                k += 2
                continue
            if t == "{":
                if pending is None:
                    raise DataError(f"{where}: '{{' without a ROOT, JOINT or End Site before it", hint_fmt)
                stack.append(pending[1])
                pending = None
                k += 1
                continue
            if t == "}":
                if not stack:
                    raise DataError(f"{where}: unmatched '}}'", hint_fmt)
                stack.pop()
                k += 1
                continue
            if key == "OFFSET":
                vals = toks[k + 1 : k + 4]
                try:
                    off = [float(v) for v in vals]
                except ValueError:
                    off = []
                if len(off) != 3 or not all(math.isfinite(v) for v in off):
                    raise DataError(f"{where}: OFFSET needs three finite numbers, got {' '.join(vals)!r}", hint_fmt)
                if not stack:
                    raise DataError(f"{where}: OFFSET outside a joint's block", hint_fmt)
                if stack[-1] == -2:
                    end_sites[-1] = (end_sites[-1][0], off)
                else:
                    offsets[stack[-1]] = off
                k += 4
                continue
            if key == "CHANNELS":
                if not stack or stack[-1] < 0:
                    raise DataError(f"{where}: CHANNELS outside a joint's block", hint_fmt)
                try:
                    n = int(toks[k + 1])
                except (IndexError, ValueError):
                    raise DataError(f"{where}: CHANNELS needs a count", hint_fmt) from None
                chans = toks[k + 2 : k + 2 + n]
                if len(chans) != n or len(toks) > k + 2 + n:
                    raise DataError(
                        f"{where}: CHANNELS says {n} but lists {len(toks) - k - 2} channel names", hint_fmt
                    )
                canon = []
                for c in chans:
                    if c.lower() not in _CANON_CHANNEL:
                        raise DataError(
                            f"{where}: unknown channel {c!r} for joint {names[stack[-1]]!r}",
                            "channels are X/Y/Z position and X/Y/Z rotation",
                        )
                    canon.append(_CANON_CHANNEL[c.lower()])
                if len(set(canon)) != len(canon):
                    raise DataError(f"{where}: joint {names[stack[-1]]!r} repeats a channel", hint_fmt)
                channels[stack[-1]] = tuple(canon)
                k = len(toks)
                continue
            if key == "MOTION":
                if stack or pending is not None:
                    raise DataError(f"{where}: MOTION before the hierarchy's blocks are closed",
                                    "the HIERARCHY block is truncated or has a missing '}'")
                if not names:
                    raise DataError(f"{where}: MOTION without any ROOT joint", hint_fmt)
                return {"names": names, "parents": parents, "offsets": offsets, "channels": channels,
                        "end_sites": end_sites, "motion_line": i}
            raise DataError(f"{where}: unknown keyword {t!r}", hint_fmt)
        i += 1
    if stack or not names:
        raise DataError(f"{name}: file ends inside the HIERARCHY block (line {len(lines)})",
                        "the file is truncated; re-export or re-download it")
    raise DataError(f"{name}: no MOTION block after the hierarchy (file ends at line {len(lines)})",
                    "the file is truncated or holds only a skeleton; add a MOTION block with frames")


def _parse_motion_header(lines: list[str], motion_line: int, name: str) -> tuple[int, float, int]:
    """Returns (frame count, frame time, index of the first frame line)."""
    rest = _tokens(lines[motion_line])[1:]
    if rest:
        raise DataError(f"{name}, line {motion_line + 1}: unexpected text after MOTION", "put frames on later lines")
    i = motion_line + 1
    values: dict[str, str] = {}
    for key in ("frames", "frame time"):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise DataError(f"{name}: file ends after MOTION (line {len(lines)}) without '{key.title()}:'",
                            "the file is truncated; re-export it")
        m = re.match(r"\s*([A-Za-z ]+?)\s*:\s*(\S+)\s*$", lines[i])
        if not m or m.group(1).lower() != key:
            raise DataError(
                f"{name}, line {i + 1}: expected '{key.title()}: <number>', found {lines[i].strip()[:40]!r}",
                "the MOTION block starts with 'Frames: N' and 'Frame Time: seconds'",
            )
        values[key] = m.group(2)
        i += 1
    try:
        frames = int(values["frames"])
        frame_time = float(values["frame time"])
    except ValueError:
        raise DataError(f"{name}, lines {motion_line + 2}-{i}: Frames or Frame Time is not a number",
                        "write 'Frames: <integer>' and 'Frame Time: <seconds>'") from None
    if frames < 0:
        raise DataError(f"{name}, line {motion_line + 2}: negative frame count {frames}", "fix 'Frames:'")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise DataError(f"{name}, line {i}: Frame Time {frame_time} must be a positive number of seconds",
                        "fix 'Frame Time:' (e.g. 0.0333333 for 30 fps), or pass the frame rate explicitly")
    return frames, frame_time, i


def _parse_frames(lines: list[str], first: int, frames: int, nchan: int, name: str) -> np.ndarray:
    """Frame rows -> (T, C) float64; a fast vectorised parse, then a line-by-line diagnosis
    only when the fast path finds something wrong."""
    body = "\n".join(lines[first:])
    data = None
    if nchan > 0:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                flat = np.fromstring(body, dtype=np.float64, sep=" ")  # noqa: NPY201 (text mode is supported)
            except (ValueError, DeprecationWarning):
                flat = None
        if flat is not None and flat.size == frames * nchan and np.isfinite(flat).all():
            data = flat.reshape(frames, nchan)
    if data is not None:
        # Same count and all finite: still check rows line up (a short row plus a long one).
        rows = [ln for ln in lines[first:] if ln.strip()]
        if len(rows) == frames:
            lens = np.fromiter((len(r.split()) for r in rows), dtype=np.int64, count=len(rows))
            if (lens == nchan).all():
                return data
    return _diagnose_frames(lines, first, frames, nchan, name)


def _diagnose_frames(lines: list[str], first: int, frames: int, nchan: int, name: str) -> np.ndarray:
    rows = []
    hint_trunc = "the file is truncated or was edited; re-export it"
    last = first
    for i in range(first, len(lines)):
        toks = lines[i].split()
        if not toks:
            continue
        last = i
        lineno = i + 1
        if len(rows) == frames:
            raise DataError(
                f"{name}, line {lineno}: more frame rows than 'Frames: {frames}' says",
                "fix the 'Frames:' count, or remove the extra lines",
            )
        if len(toks) != nchan:
            cut = i == len(lines) - 1 or not any(ln.strip() for ln in lines[i + 1 :])
            raise DataError(
                f"{name}, line {lineno}: frame {len(rows)} has {len(toks)} values, the hierarchy declares "
                f"{nchan} channels" + (" (the last line is cut short)" if cut and len(toks) < nchan else ""),
                hint_trunc if cut else "every frame row must hold one value per declared channel",
            )
        try:
            vals = np.array(toks, dtype=np.float64)
        except ValueError:
            bad = next(t for t in toks if not _is_float(t))
            raise DataError(f"{name}, line {lineno}: {bad!r} is not a number (frame {len(rows)})",
                            "frame rows hold numbers only") from None
        if not np.isfinite(vals).all():
            col = int(np.flatnonzero(~np.isfinite(vals))[0])
            raise DataError(
                f"{name}, line {lineno}: frame {len(rows)} has a non-finite value ({toks[col]}) in channel {col}",
                "NaN or inf in motion data cannot be used; fix or drop the frame in the exporting tool",
            )
        rows.append(vals)
    if len(rows) < frames:
        raise DataError(
            f"{name}: 'Frames: {frames}' but only {len(rows)} frame rows (file ends at line {last + 1})",
            hint_trunc,
        )
    return np.asarray(rows, dtype=np.float64).reshape(frames, nchan)


def _is_float(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def _channels_to_transforms(
    data: np.ndarray, offsets: np.ndarray, channels: list[tuple[str, ...]], scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """(T, C) channel values -> local rotations (T, J, 4) and translations (T, J, 3), metres."""
    t = data.shape[0]
    nj = len(channels)
    rotations = qidentity((t, nj))  # (T, J, 4)
    translations = np.broadcast_to(offsets, (t, nj, 3)).copy()  # (T, J, 3)
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
    col = 0
    for j, chans in enumerate(channels):
        rot_axes, rot_cols = [], []
        for c in chans:
            low = c.lower()
            if low in _POS_CHANNELS:
                translations[:, j, _POS_CHANNELS[low]] = data[:, col] * scale
            else:
                rot_axes.append(_ROT_CHANNELS[low])
                rot_cols.append(col)
            col += 1
        if rot_axes:
            # Missing axes are identity rotations: append them (angle 0) to complete the order.
            order = "".join(rot_axes) + "".join(a for a in "XYZ" if a not in rot_axes)
            rot_cols += [-1] * (3 - len(rot_cols))
            joints, cols = by_order.setdefault(order, ([], []))
            joints.append(j)
            cols.append(rot_cols)
    padded = np.concatenate([data, np.zeros((t, 1))], axis=1)  # column -1 reads 0
    for order, (joints, cols) in by_order.items():
        angles = np.deg2rad(padded[:, np.asarray(cols)])  # (T, Jo, 3)
        rotations[:, joints] = euler_to_quat(angles, order)
    return rotations, translations


# ------------------------------------------------------------------------------------- units

def _tree_span(parents: tuple[int, ...] | list[int], offsets: np.ndarray, end_sites=()) -> float:
    """Longest path between two nodes of the tree (joints and End Sites), summing bone lengths."""
    lengths = list(np.linalg.norm(np.asarray(offsets, dtype=np.float64), axis=-1))
    par = list(parents)
    for j, off in end_sites:
        par.append(j)
        lengths.append(float(np.linalg.norm(off)))
    down = [0.0] * len(par)  # longest path from a node down into its subtree
    best = 0.0
    kids = children_of(par)
    order = _topo_order(par)
    for j in reversed(order):
        branches = sorted((down[c] + lengths[c] for c in kids[j]), reverse=True)
        down[j] = branches[0] if branches else 0.0
        best = max(best, sum(branches[:2]))
    return float(best)


def _topo_order(parents: list[int]) -> list[int]:
    kids = children_of(parents)
    roots = [j for j, p in enumerate(parents) if p < 0]
    order, stack = [], list(roots)
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(kids[j])
    return order


def detect_units(span: float) -> str:
    """Unit name whose scale puts a rest skeleton's longest path ``span`` (file units) closest
    (in log ratio) to a human's 1.75 m: m, cm, mm, in or cmu (the CMU ASF unit, 1/0.45 inch).
    Ambiguous for non-human sizes (a 1 m child in cm reads as inches): pass ``units`` then."""
    if not span > 0:
        return "m"
    return min(_DETECT_UNITS, key=lambda u: abs(math.log(span * UNITS[u] / _TYPICAL_SPAN_M)))


def _resolve_units(units: str | float, h: dict, name: str) -> float:
    if isinstance(units, (int, float)) and not isinstance(units, bool):
        if not (math.isfinite(units) and units > 0):
            raise DataError(f"{name}: units scale {units} must be a positive number of metres per unit",
                            "pass e.g. units=0.01 for centimetres")
        return float(units)
    if units == "auto":
        span = _tree_span(h["parents"], np.asarray(h["offsets"], dtype=np.float64),
                          [(j, np.asarray(o)) for j, o in h["end_sites"]])
        return UNITS[detect_units(span)]
    if units not in UNITS:
        raise DataError(f"{name}: unknown units {units!r}", f"use 'auto', one of {sorted(UNITS)} or metres per unit")
    return UNITS[units]


def _unit_name(scale: float) -> str:
    for k, v in UNITS.items():
        if abs(v - scale) < 1e-12:
            return k
    return f"{scale:g} m"


# ------------------------------------------------------------------------------------ writing

def format_bvh(bvh: BVH, units: str | float = "m", precision: int = 6) -> str:
    """BVH text for ``bvh`` in ``units`` (a name in :data:`UNITS` or metres per unit)."""
    scale = UNITS[units] if isinstance(units, str) else float(units)
    inv = 1.0 / scale
    kids = children_of(bvh.parents)
    ends: dict[int, list[np.ndarray]] = {}
    for j, off in bvh.end_sites:
        ends.setdefault(j, []).append(off)
    out = io.StringIO()
    out.write("HIERARCHY\n")

    def num(v: float) -> str:
        return f"{v * inv:.{precision}f}"

    dfs: list[int] = []  # file order of the joints: MOTION columns follow it

    def emit(j: int, depth: int) -> None:
        dfs.append(j)
        tab = "\t" * depth
        kind = "ROOT" if bvh.parents[j] < 0 else "JOINT"
        out.write(f"{tab}{kind} {bvh.names[j]}\n{tab}{{\n")
        o = bvh.offsets[j]
        out.write(f"{tab}\tOFFSET {num(o[0])} {num(o[1])} {num(o[2])}\n")
        if bvh.channels[j]:
            out.write(f"{tab}\tCHANNELS {len(bvh.channels[j])} {' '.join(bvh.channels[j])}\n")
        for c in kids[j]:
            emit(c, depth + 1)
        site_list = ends.get(j, [])
        if not kids[j] and not site_list:
            site_list = [np.zeros(3)]  # every leaf ends in an End Site
        for e in site_list:
            out.write(f"{tab}\tEnd Site\n{tab}\t{{\n{tab}\t\tOFFSET {num(e[0])} {num(e[1])} {num(e[2])}\n{tab}\t}}\n")
        out.write(f"{tab}}}\n")

    roots = [j for j, p in enumerate(bvh.parents) if p < 0]
    if len(roots) != 1:
        raise ValueError(f"a BVH needs exactly one root joint, got {len(roots)}")
    emit(roots[0], 0)
    table = _transforms_to_channels(bvh, inv, dfs)  # (T, C)
    out.write(f"MOTION\nFrames: {table.shape[0]}\nFrame Time: {bvh.frame_time:.8f}\n")
    if table.size:
        np.savetxt(out, table, fmt=f"%.{precision}f", delimiter=" ")
    return out.getvalue()


def _transforms_to_channels(bvh: BVH, inv_scale: float, order: list[int]) -> np.ndarray:
    cols = []
    euler_cache: dict[tuple[int, str], np.ndarray] = {}
    for j in order:
        chans = bvh.channels[j]
        rot_axes = "".join(_ROT_CHANNELS[c.lower()] for c in chans if c.lower() in _ROT_CHANNELS)
        if rot_axes and len(rot_axes) < 3:
            raise ValueError(f"joint {bvh.names[j]!r}: the writer needs all three rotation channels")
        for c in chans:
            low = c.lower()
            if low in _POS_CHANNELS:
                cols.append(bvh.translations[:, j, _POS_CHANNELS[low]] * inv_scale)
            else:
                key = (j, rot_axes)
                if key not in euler_cache:
                    euler_cache[key] = np.rad2deg(quat_to_euler(bvh.rotations[:, j], rot_axes))  # (T, 3)
                cols.append(euler_cache[key][:, rot_axes.index(_ROT_CHANNELS[low])])
    if not cols:
        return np.zeros((bvh.num_frames, 0))
    return np.stack(cols, axis=1)  # (T, C)


def write_bvh(path: str | os.PathLike, bvh: BVH, units: str | float = "m", precision: int = 6) -> Path:
    """Write ``bvh`` to ``path`` (see :func:`format_bvh`); returns the path."""
    path = Path(path)
    path.write_text(format_bvh(bvh, units=units, precision=precision))
    return path


def motion_bvh(
    skeleton: Skeleton,
    rotations: np.ndarray,  # (T, 22, 4)
    root_positions: np.ndarray,  # (T, 3)
    fps: float = 20.0,
    rest: str = "canonical",
    names: str = "smpl",
    order: str = "ZXY",
    end_site_length: float = 0.05,
    pelvis_tail: bool = False,
) -> BVH:
    """A writable clip of motion on the canonical skeleton (``skeleton``: SMPL names and parents, any
    rest offsets, e.g. a branch-fitted rest) with ``rest`` "canonical" (the skeleton's own rest,
    exactly :meth:`BVH.from_skeleton`) or "tpose" (arms out, head up: ``rest_pose.to_tpose``, the
    same world positions), joints named by the set ``names`` ("smpl", "mixamo", "unity"; joints
    stay in SMPL order, a file is written depth-first). ``pelvis_tail`` adds an End Site to the
    root's block at spine1's rest offset: Blender then draws the pelvis bone from the pelvis to
    spine1 instead of a 2 cm stub (the mean of its three children); positions are unchanged, but
    strict readers may reject an End Site in a joint that has children. The defaults keep today's
    output."""
    new_names = joint_names(names)
    sk, rot = with_rest(skeleton, rotations, rest)  # (T, 22, 4)
    bvh = BVH.from_skeleton(sk, rot, root_positions, fps=fps, order=order, end_site_length=end_site_length)
    if names.lower() != "smpl":
        if bvh.names != joint_names("smpl"):
            raise ValueError(f"name set {names!r} renames the canonical (SMPL-named) 22 joints, got {bvh.names}")
        bvh.names = new_names
    if pelvis_tail:
        if tuple(skeleton.names[:4]) != joint_names("smpl")[:4]:
            raise ValueError("pelvis_tail needs the canonical skeleton (spine1 is joint 3)")
        bvh.end_sites = ((0, np.array(sk.offsets[3])),) + tuple(bvh.end_sites)
    return bvh


def write_motion_bvh(
    path: str | os.PathLike,
    skeleton: Skeleton,
    rotations: np.ndarray,  # (T, 22, 4)
    root_positions: np.ndarray,  # (T, 3)
    fps: float = 20.0,
    rest: str = "canonical",
    names: str = "smpl",
    units: str | float = "m",
    precision: int = 6,
    pelvis_tail: bool = False,
) -> Path:
    """Write motion on the canonical skeleton with a chosen rest pose and name set (see
    :func:`motion_bvh`); returns the path. Read it back in SMPL order with
    ``read_bvh(path).reordered(names.joint_names(names))``."""
    bvh = motion_bvh(skeleton, rotations, root_positions, fps=fps, rest=rest, names=names, pelvis_tail=pelvis_tail)
    return write_bvh(path, bvh, units=units, precision=precision)
