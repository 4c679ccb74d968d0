"""Windowing, cross-fade and finishing of stylised motion: the one implementation, used by the offline
``Stylizer`` (``model/infer/stylizer.py``) and by every runtime stream (``runtime/pipeline.py``).

Conventions. Motion is canonical: HumanML3D's 22-joint skeleton (``motion/skeleton.py``), Y up,
+Z forward, metres, 20 frames per second, quaternions (w, x, y, z). T frames have T - 1 feature
rows (263 raw, de-normalised HumanML3D features, ``motion/features.py``); row r holds the step
from frame r to frame r + 1, so a clip's (or stream's) last frame comes from its last row's joint
velocities. Spans are half-open row ranges [start, stop) counted from the clip's (stream's) first
row. Shapes: rows (N, 263); positions (N, 22, 3); local rotations (N, 22, 4) on a rest
``Skeleton`` in the BVH convention (``motion/kinematics.py``); bone lengths (22,) or one set per
frame (N, 22); yaw as HumanML3D's half angle (radians, integrated from channel 0).

The steps, each its own function or class, in the order the motion goes through them:

1. Plan (``WindowPlan``, ``Span``): the model windows of a clip or stream and, for each, the rows
   it is the first to output. Chunk mode: windows of ``chunk`` rows every ``chunk - overlap``
   rows; stream mode: a sliding window that ends ``lookahead`` rows after the ``hop`` rows it
   emits. The last window of a finished clip is aligned to its end (``WindowPlan.final_span``).
2. Cross-fade (``TailCrossFade``): the rows a window computed beyond the ones it emitted (its
   ``overlap`` or ``lookahead`` rows) are faded linearly into the next window's first rows.
   A parameter change is the other fade (``fade_weights``, ``mix``): the outputs of the old and the
   new parameters are mixed row by row, and so are the bone lengths.
3. Finish (``Finisher``), block by block, in order:
   a. root: one continuous root trajectory across blocks (``recover_block``); a clip's last
      frame from its last row's velocities (``extra_frame``);
   b. exact bones: every bone keeps its recovered direction and gets the target body's length
      (``motion.retarget.replay_directions``; per-frame lengths during a body fade);
   c. rest: the target skeleton with its branch directions fitted to the first block
      (``kinematics.fit_branch_rest``), then kept;
   d. IK on that rest gives the local rotations (``solve_rotations``) and FK of them the output
      positions (``pose``), so the two always agree (branch joints rigid, as in training clips);
   e. floor: the lowest joint of the first block, before FK, is put at y = 0, then kept.
   Between b and c, when ``FinishConfig`` asks for them (``motion/footlock.py``, frame-causal, so
   block by block equals one call): root tracking (``root="source"``: the body follows the
   performer's root path, ``reference``, at a bounded correction speed), the stillness filter (``still``,
   given the input's rows ``source``; ``motion/smoothing.py``: each joint low-passed with a cutoff that
   rises with the speed of the performer's same joint, so a still performer's avatar stands still and a
   moving one's is not delayed) and then contact-aware foot
   locking on that floor (contacts from the decoded rows, or from the input's, ``contacts``), with
   two-bone IK of the legs that keeps the bone lengths; after d, the toes' rotations are levelled so
   the feet's End Sites point forward along the floor (``level_toes``).
   Many streams' blocks finish in one call (``finish_blocks``, what the worker does with a batch): each
   stream's stateful steps (floor, root tracking, stillness filter, rest fit, foot locking) run per
   stream, the stateless ones (exact bones, the rigid body, IK, toes, FK) on all their frames at once
   with a rest per frame,
   so a block's frames do not depend on the other streams'; ``Finisher.block`` is a call of one.
4. Offline only (``place_on_floor``): a whole clip is moved so that its lowest joint over all its
   frames is at y = 0, which a live stream cannot know in advance.

Offline is a chunk-mode stream of the whole clip: ``Stylizer.stylize`` runs the spans, cross-fade
and finishing that a chunk-mode ``StreamPipeline`` runs for the same rows (``finish_clip``), so the
worker's output for a stream of a clip's features equals the offline result up to float rounding
and the floor of step 4 (one vertical offset). A stream of *positions* has its features extracted
per window (with some frames of past context, ``StreamPipeline.prepare``), which differs from a
whole clip's features near window edges: HumanML3D features are not local in time (the heading is
smoothed over +-80 frames; floor and facing are those of the extracted frames).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from morphostyle.canonical import FPS
from morphostyle.errors import ConfigError
from morphostyle.motion import features as F
from morphostyle.motion.footlock import LEG_JOINTS, TOES, FootLockConfig, FootLocker, RootTrackConfig, RootTracker
from morphostyle.motion.kinematics import fit_branch_rest, forward_kinematics, inverse_kinematics, rigid_positions
from morphostyle.motion.retarget import replay_directions
from morphostyle.motion.rotations import qbetween, qinv, qmul, qnormalize, qrot
from morphostyle.motion.skeleton import NUM_JOINTS, PARENTS, Skeleton
from morphostyle.motion.smoothing import OneEuroFilter, SmoothConfig

# ------------------------------------------------------------------------------------ 1. plan


@dataclass(frozen=True)
class Span:
    """One model window: rows [start, stop) go in, rows [emit_from, emit_to) are its output.

    ``final``: the last window of a clip or stream (its output ends with the frame after its last
    row). ``start == stop``: no window at all, only that last frame is left to output."""

    start: int
    stop: int
    emit_from: int
    emit_to: int
    final: bool = False

    @property
    def empty(self) -> bool:
        return self.start == self.stop


@dataclass(frozen=True)
class WindowPlan:
    """Where the windows of a clip or stream lie (see the module docstring, step 1).

    Window k emits rows [k hop, (k + 1) hop) and ends ``lookahead`` rows after them, starting at
    most ``chunk`` rows before its end. Chunk mode is ``hop = chunk - overlap``, ``lookahead =
    overlap``: every full window is exactly ``chunk`` rows and starts at its first emitted row.
    """

    chunk: int  # rows of a full window (the model's T)
    hop: int  # rows each window emits
    lookahead: int  # rows after the emitted ones a window sees; cross-faded into the next window

    @classmethod
    def chunked(cls, overlap: int, chunk: int) -> WindowPlan:
        return cls(chunk, chunk - overlap, overlap)

    @classmethod
    def streaming(cls, hop: int, lookahead: int, chunk: int) -> WindowPlan:
        return cls(chunk, hop, lookahead)

    @property
    def latency_frames(self) -> int:
        """Frames from a row's arrival to the window that emits it (the last one) being complete."""
        return self.hop + self.lookahead

    def span(self, k: int) -> Span:
        """Window k at full length."""
        e = k * self.hop
        stop = e + self.hop + self.lookahead
        return Span(max(0, stop - self.chunk), stop, e, e + self.hop)

    def final_span(self, k: int, rows: int) -> Span:
        """The last window when the clip ends with ``rows`` rows and windows 0..k-1 went out: aligned
        to the end and cut to what arrived; empty if every row went out already."""
        a = k * self.hop
        if rows <= a:
            return Span(rows, rows, rows, rows, True)
        return Span(max(0, rows - self.chunk), rows, a, rows, True)

    def clip_spans(self, rows: int) -> list[Span]:
        """Every window of a whole clip of ``rows`` rows, in order, as a stream of it plans them."""
        spans, k = [], 0
        while self.span(k).stop <= rows:
            spans.append(self.span(k))
            k += 1
        last = self.final_span(k, rows)
        if not last.empty or (spans and rows > 0):
            spans.append(last)
        return spans


# ------------------------------------------------------------------------------- 2. cross-fade


class TailCrossFade:
    """The rows a window predicted beyond its emitted ones, faded linearly into the next window's."""

    def __init__(self) -> None:
        self.tail: np.ndarray | None = None  # (L, 263) raw rows computed beyond the last emitted row
        self.tail_start = 0  # row index of tail[0]

    def rows(self, span: Span, out: np.ndarray) -> np.ndarray:
        """A window's output (W, 263) over ``span`` -> its emitted rows (emit_to - emit_from, 263)."""
        a, b = span.emit_from, span.emit_to
        rows = out[a - span.start : b - span.start].copy()  # (N, 263)
        if self.tail is not None and len(self.tail):
            t0 = self.tail_start
            k = min(len(self.tail) - (a - t0), len(rows))
            if k > 0:
                w_new = np.linspace(0.0, 1.0, k + 2)[1:-1][:, None]  # (k, 1)
                prev = self.tail[a - t0 : a - t0 + k]  # (k, 263)
                rows[:k] = (1 - w_new) * prev + w_new * rows[:k]
        self.tail = out[b - span.start :].copy() if b < span.stop else None
        self.tail_start = b
        return rows


def fade_weights(start: int, length: int, a: int, b: int) -> np.ndarray:
    """Weight (b - a,) of the new parameters for rows a..b-1 of a change fading in over rows
    [start, start + length): 0 before, 1 after, linear inside."""
    r = np.arange(a, b, dtype=np.float64)
    return np.clip((r - start + 1) / (length + 1), 0.0, 1.0)


def mix(old: np.ndarray, new: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Row-wise ``(1 - w) old + w new`` for arrays (N, ...) (one of them may be a single row) and
    weights (N,)."""
    wb = w.reshape((-1,) + (1,) * (max(np.ndim(old), np.ndim(new)) - 1))  # (N, 1, ...)
    return (1 - wb) * old + wb * new


# ---------------------------------------------------------------------------------- 3. finish


def half_yaw_quat(half: np.ndarray | float) -> np.ndarray:
    """HumanML3D's root yaw quaternion (..., 4) of half angles (...)."""
    half = np.asarray(half, np.float64)
    z = np.zeros_like(half)
    return np.stack([np.cos(half), z, np.sin(half), z], -1)


def recover_block(rows: np.ndarray, state: F.RootState) -> tuple[np.ndarray, np.ndarray, F.RootState]:
    """Rows (N, 263) of a longer stream -> their frames' positions (N, 22, 3), half yaws (N,) and the
    root state before the next row (one continuous root trajectory, ``features.recover_continuing``)."""
    pos, after = F.recover_continuing(rows, state)  # (N, 22, 3)
    half = state.half_yaw + np.concatenate([[0.0], np.cumsum(rows[:-1, 0])])  # (N,)
    return pos, half, after


def extra_frame(last_pos: np.ndarray, last_row: np.ndarray, last_half: float) -> tuple[np.ndarray, float]:
    """The frame after a clip's last row: its position (22, 3) from the row's joint velocities (given
    in the row's facing frame), and its half yaw."""
    vel = last_row[F.VEL].reshape(NUM_JOINTS, 3)
    pos = last_pos + qrot(np.broadcast_to(qinv(half_yaw_quat(last_half)), (NUM_JOINTS, 4)), vel)
    return pos, float(last_half + last_row[0])


def exact_bones(positions: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Positions (N, 22, 3) with every bone's direction and the lengths (N, 22) -> (N, 22, 3)."""
    return replay_directions(positions, lengths, positions[:, 0])


def solve_rotations(positions: np.ndarray, rest: Skeleton, offsets: np.ndarray | None = None) -> np.ndarray:
    """Local rotations (N, 22, 4), unit quaternions, of positions (N, 22, 3) on ``rest`` (or on a rest per
    frame, ``offsets`` (N, 22, 3), of ``rest``'s tree)."""
    return qnormalize(inverse_kinematics(positions, rest, offsets=offsets))


def unit_directions(rest: Skeleton) -> np.ndarray:
    """(22, 3) unit rest direction of every bone (zero for a zero-length bone)."""
    return rest.offsets / np.maximum(rest.bone_lengths, 1e-12)[:, None]


def pose(rotations: np.ndarray, root: np.ndarray, rest_dirs: Skeleton | np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """FK of rotations (N, 22, 4) from root positions (N, 3) on ``rest_dirs``'s bone directions (a
    ``Skeleton``, or unit directions per frame (N, 22, 3)) with per-frame lengths (N, 22) -> joint
    positions (N, 22, 3)."""
    unit = unit_directions(rest_dirs) if isinstance(rest_dirs, Skeleton) else rest_dirs  # (22, 3) or (N, 22, 3)
    offsets = unit * lengths[:, :, None]  # (N, 22, 3) per-frame rest offsets
    offsets[:, 0] = 0.0
    joints, _ = forward_kinematics(rotations, root, offsets, PARENTS)
    return joints


ROOT_MODES = ("model", "source")  # where the output root goes (FinishConfig.root)
ABOVE_LEGS = tuple(j for j in range(NUM_JOINTS) if j not in LEG_JOINTS)  # the pelvis, spine, arms and head
CONTACT_SOURCES = ("output", "input")  # which contacts the foot locker reads (FinishConfig.contacts)


@dataclass(frozen=True)
class FinishConfig:
    """How frames are finished beyond exact bones and IK (the same for offline and streaming)."""

    foot_lock: bool = True  # contact-aware foot locking and the floor (motion/footlock.py)
    contacts: str = "output"  # "output": the decoded rows' own contact channels (measured better with the model
    # shipped on 2026-12-21: docs/feet.md); "input": the content rows' (better with the earlier branches)
    root: str = "model"  # "model": the root the model's velocities integrate to; "source": follow the performer
    root_scale: str = "body"  # "body": the performer's path scaled to the avatar's legs (its own stride keeps its
    # feet planted); "none": the performer's path as it is (a small avatar then drags its feet to keep up)
    level_toes: bool = True  # the toes' End Sites point forward along the floor, not through it
    still: bool = True  # each joint is smoothed hard while the performer's same joint is still (motion/smoothing.py;
    # needs the input's rows, ``source``): a standing performer gives a standing avatar, a moving one is not delayed
    still_pad: int = 10  # frames of the performer standing still (the first and the last frame repeated) added
    # before a positions clip or stream and after it: the model's first and last windows, and the finishing's
    # start, fall on them, and they are not output (0: none). A model window's first frames are unsettled, and a
    # stream's last window has no lookahead; measured in docs/feet.md
    lock: FootLockConfig = field(default_factory=FootLockConfig)
    smooth: SmoothConfig = field(default_factory=lambda: SmoothConfig(hold_joints=ABOVE_LEGS))  # the stillness
    # filter's settings (``still``); the peak hold on the joints above the legs (the legs' own stillness is the feet's)
    track: RootTrackConfig = field(default_factory=RootTrackConfig)

    def __post_init__(self) -> None:
        if self.root not in ROOT_MODES:
            raise ConfigError(f"unknown root mode {self.root!r}", hint=f"use one of {', '.join(ROOT_MODES)}")
        if self.root_scale not in ("body", "none"):
            raise ConfigError(f"unknown root scale {self.root_scale!r}", hint="use body or none")
        if self.still_pad < 0:
            raise ConfigError(f"still_pad {self.still_pad} < 0", hint="use 0 (none) or a number of frames")
        if self.contacts not in CONTACT_SOURCES:
            raise ConfigError(f"unknown contact source {self.contacts!r}",
                              hint=f"use one of {', '.join(CONTACT_SOURCES)}")


@dataclass(frozen=True)
class PerformerFrame:
    """The output's world seen from the performer's: HumanML3D's placement of the first source frame
    (root xz at 0, facing +Z) and the scale of the performer's path for the avatar."""

    origin: np.ndarray  # (3,) the first frame's root on the floor plane (y = 0)
    yaw: np.ndarray  # (4,) quaternion turning the first frame to face +Z
    scale: float  # horizontal scale of the path: the avatar's leg length / the performer's (or 1)


def still_padded(content: np.ndarray, pad: int, head: bool = True, tail: bool = True) -> np.ndarray:
    """(T, 22, 3) positions -> (pad + T + pad, 22, 3): the first frame held for ``pad`` frames before the clip
    (``head``) and the last after it (``tail``) (``FinishConfig.still_pad``; the offline path pads a clip so, a
    stream's pipeline pads its first frames and, at its flush, its buffer's end with the same function)."""
    if pad <= 0 or len(content) == 0:
        return content
    parts = [np.repeat(content[:1], pad, axis=0)] if head else []
    return np.concatenate([*parts, content, *([np.repeat(content[-1:], pad, axis=0)] if tail else [])])


def leg_length(pose: np.ndarray) -> float:
    """Mean hip-knee-ankle length (metres) of the two legs of one pose (22, 3)."""
    legs = [np.linalg.norm(pose[h] - pose[k]) + np.linalg.norm(pose[k] - pose[a])
            for h, k, a in ((1, 4, 7), (2, 5, 8))]
    return float(np.mean(legs))


def performer_frame(first_pose: np.ndarray, avatar: Skeleton | None = None, scale: str = "body") -> PerformerFrame:
    """The ``PerformerFrame`` of a stream or clip from its first source pose (22, 3); with ``scale`` "body"
    the path is scaled by ``avatar``'s leg length over the performer's (``FinishConfig.root_scale``)."""
    origin = first_pose[0] * np.array([1.0, 0.0, 1.0])
    s = 1.0
    if scale == "body" and avatar is not None:
        legs = avatar.bone_lengths
        s = float(np.mean([legs[4] + legs[7], legs[5] + legs[8]])) / max(leg_length(first_pose), 1e-6)
    return PerformerFrame(origin, F.facing_rotation(first_pose - origin), s)


def reference_root(source_root: np.ndarray, frame: PerformerFrame) -> np.ndarray:
    """Source root positions (N, 3) in the performer's world -> the output's world (N, 3), y kept."""
    d = (np.asarray(source_root, np.float64) - frame.origin) * [frame.scale, 1.0, frame.scale]  # (N, 3)
    return qrot(np.broadcast_to(frame.yaw, (len(d), 4)), d)


def level_toes(rotations: np.ndarray, root: np.ndarray, rest: Skeleton,
               offsets: np.ndarray | None = None) -> np.ndarray:
    """Local rotations (N, 22, 4) with each toe turned (about its own joint, so no position moves) until
    the direction its End Site continues (its bone's rest direction) is horizontal. ``offsets`` (N, 22, 3):
    a rest per frame (default ``rest.offsets``)."""
    off = np.broadcast_to(rest.offsets if offsets is None else offsets, rotations.shape[:-1] + (3,))  # (N, 22, 3)
    _, glob = forward_kinematics(rotations, root, off, PARENTS)  # (N, 22, 4)
    out = rotations.copy()
    for toe in TOES:
        e = off[:, toe] / np.maximum(np.linalg.norm(off[:, toe], axis=-1, keepdims=True), 1e-12)  # (N, 3) rest dir
        u = qrot(glob[:, toe], e)  # (N, 3) world End Site direction
        h = u * [1.0, 0.0, 1.0]
        ok = np.linalg.norm(h, axis=-1) > 1e-6
        h[ok] /= np.linalg.norm(h[ok], axis=-1, keepdims=True)
        h[~ok] = u[~ok]
        g_new = qmul(qbetween(u, h), glob[:, toe])  # (N, 4)
        out[:, toe] = qnormalize(qmul(qinv(glob[:, PARENTS[toe]]), g_new))
    return out


@dataclass
class Finished:
    """Output frames of one block (N frames)."""

    positions: np.ndarray  # (N, 22, 3) global joint positions, FK of ``rotations``
    rotations: np.ndarray  # (N, 22, 4) local rotations on ``rest``
    root: np.ndarray  # (N, 3) root positions (the floor applied)
    half_yaw: np.ndarray  # (N,) HumanML3D's half-angle root yaw
    rest: Skeleton  # the target skeleton with the stream's fitted branch directions

    @property
    def heading(self) -> np.ndarray:
        """(N,) yaw about +Y in radians, 0 facing +Z, positive toward +X, in (-pi, pi]."""
        return np.angle(np.exp(-2j * self.half_yaw))


@dataclass
class PendingBlock:
    """One block of one stream between its own steps and the steps many streams' blocks run in one call
    (``finish_blocks``): recovered joints (N, 22, 3), half yaw (N,), bone lengths (N, 22), contacts (N, 4)."""

    finisher: Finisher
    pos: np.ndarray
    half: np.ndarray
    lengths: np.ndarray
    skeleton: Skeleton
    contacts: np.ndarray
    reference: np.ndarray | None
    speed: np.ndarray | None = None  # (N [+1 if final], 22) the performer's joint speeds (m/s), stillness filter


class Finisher:
    """One clip's or stream's finishing state (see the module docstring, step 3): the root, the
    fitted rest and the floor carry from block to block."""

    def __init__(self, config: FinishConfig | None = None) -> None:
        self.cfg = config or FinishConfig()
        self.root_state = F.RootState()
        self.rest_dirs: Skeleton | None = None  # fitted to the first block, then kept
        self.floor: float | None = None  # y of the first block's lowest joint, then kept
        self.last: tuple[np.ndarray, np.ndarray, float, np.ndarray] | None = None  # last frame, row, yaw, lengths
        self.last_contacts: np.ndarray | None = None  # (4,) the contacts of the last row
        self.last_speed: np.ndarray | None = None  # (22,) the performer's joint speeds at the last row (m/s)
        self.smoother = OneEuroFilter(replace(self.cfg.smooth, fps=FPS))
        self.locker: FootLocker | None = None  # made once the floor is known
        self.tracker = RootTracker(FPS, self.cfg.track)

    def block(self, rows: np.ndarray, lengths: np.ndarray, skeleton: Skeleton, final: bool,
              reference: np.ndarray | None = None, source: np.ndarray | None = None) -> Finished:
        """The next rows (N, 263) with their bone lengths (N, 22) on the target ``skeleton`` -> N frames,
        N + 1 if ``final`` (the frame after the last row too).

        ``reference`` (frames, 3): the performer's root for these frames in the output's world
        (``reference_root``), used when the config's ``root`` is "source"; ``source`` (N, 263): the input's
        rows for the same frames: their foot contacts, used when its ``contacts`` is "input" (else the rows' own
        are used), and their joint speeds, which drive the stillness filter (``still``; none without them)."""
        return finish_blocks([self.prepare(rows, lengths, skeleton, final, reference, source)])[0]

    def last_frame(self, skeleton: Skeleton, reference: np.ndarray | None = None) -> Finished:
        """Only the frame after the last row (every row went out already in earlier blocks)."""
        return finish_blocks([self.prepare_last(skeleton, reference)])[0]

    def prepare(self, rows: np.ndarray, lengths: np.ndarray, skeleton: Skeleton, final: bool,
                reference: np.ndarray | None = None, source: np.ndarray | None = None) -> PendingBlock:
        """``block`` up to the steps ``finish_blocks`` runs: the root (step a), the block's frames and the
        performer's joint speeds the stillness filter reads (it runs in ``finish_blocks``, after root tracking)."""
        pos, half, self.root_state = recover_block(rows, self.root_state)  # (N, 22, 3), (N,)
        self.last = (pos[-1].copy(), rows[-1].copy(), float(half[-1]), lengths[-1].copy())
        src = None if source is None else np.asarray(source)  # (N, 263): only the channels read below are converted
        if src is not None and src.shape != rows.shape:
            raise ValueError(f"source rows {src.shape} do not match the rows {rows.shape}: one input row per row")
        c = np.asarray(rows[:, -4:] if src is None or self.cfg.contacts == "output" else src[:, -4:], np.float64)
        self.last_contacts = c[-1].copy()
        speed = None
        if src is not None and self.cfg.still:
            vel = np.asarray(src[:, F.VEL], np.float64).reshape(len(src), NUM_JOINTS, 3)  # (N, 22, 3) m/frame
            speed = np.linalg.norm(vel, axis=-1) * FPS  # (N, 22) m/s
            self.last_speed = speed[-1].copy()
        if final:
            extra, h = extra_frame(pos[-1], rows[-1], half[-1])
            pos = np.concatenate([pos, extra[None]])
            half = np.concatenate([half, [h]])
            lengths = np.concatenate([lengths, lengths[-1:]])
            c = np.concatenate([c, c[-1:]])
            speed = None if speed is None else np.concatenate([speed, speed[-1:]])
        return PendingBlock(self, pos, half, np.asarray(lengths, np.float64), skeleton, c, reference, speed)

    def prepare_last(self, skeleton: Skeleton, reference: np.ndarray | None = None) -> PendingBlock:
        """``last_frame`` up to the steps ``finish_blocks`` runs."""
        assert self.last is not None, "last_frame needs an earlier block"
        pos, row, half, lengths = self.last
        extra, h = extra_frame(pos, row, half)
        speed = self.last_speed[None] if self.cfg.still and self.last_speed is not None else None  # (1, 22)
        return PendingBlock(self, extra[None], np.array([h]), np.asarray(lengths, np.float64)[None], skeleton,
                            self.last_contacts[None], reference, speed)

    def _track(self, pos: np.ndarray, b: PendingBlock) -> tuple[np.ndarray, Skeleton]:
        """This stream's steps after exact bones: the floor, root tracking, the stillness filter and the fitted
        rest."""
        if self.floor is None:
            self.floor = float(pos[..., 1].min())
        if self.cfg.root == "source" and b.reference is not None:
            pos = self.tracker.process(pos, b.reference[: len(pos)])  # (N, 22, 3), horizontal only
        if b.speed is not None:  # the stillness filter, on the avatar where it will stand
            pos = self.smoother.process(pos, b.speed)  # (N, 22, 3)
        if self.rest_dirs is None:
            self.rest_dirs = fit_branch_rest(pos, b.skeleton)
        return pos, self.rest_dirs.with_bone_lengths(b.skeleton.bone_lengths)

    def _lock(self, pos: np.ndarray, b: PendingBlock) -> np.ndarray:
        """This stream's foot locking of its rigid body (``pos``, FK(IK) already)."""
        if self.locker is None:
            self.locker = FootLocker(b.skeleton.bone_lengths, replace(self.cfg.lock, floor=self.floor, fps=FPS))
        return self.locker.process(pos, b.contacts, b.lengths)  # (N, 22, 3), leg bones exact


class FinishError(ValueError):
    """A stream's block could not be finished (its motion is not finite): that stream alone fails."""


def _finite(pos: np.ndarray) -> np.ndarray:
    if not np.isfinite(pos).all():
        raise FinishError("the stylised motion is not finite (check the input's units, scale and rig)")
    return pos


def finish_blocks(blocks: Sequence[PendingBlock], return_exceptions: bool = False) -> list:
    """Finish many streams' blocks (``Finisher.prepare``) at once -> one ``Finished`` per block, in order.

    Each stream's own steps (floor, root tracking, stillness filter, rest fit, foot locking) run per stream, in block
    order; the stateless ones (exact bones, the rigid body before locking, IK, toe levelling, FK) run on
    every block's frames in one call, each frame on its own rest (``offsets`` per frame), so a block's
    result does not depend on the others. Blocks of one stream finish in order: the k-th block of every
    stream goes in the k-th call. With ``return_exceptions`` a stream whose block fails gets its exception
    in its place (and so do its later blocks); the others finish. Else the first failure is raised."""
    out: list = [None] * len(blocks)
    waves: list[list[int]] = []
    seen: dict[int, int] = {}
    for i, b in enumerate(blocks):
        k = seen.get(id(b.finisher), 0)
        seen[id(b.finisher)] = k + 1
        if k == len(waves):
            waves.append([])
        waves[k].append(i)
    failed: dict[int, BaseException] = {}
    for wave in waves:
        todo = []
        for i in wave:
            if id(blocks[i].finisher) in failed:
                out[i] = failed[id(blocks[i].finisher)]
            else:
                todo.append(i)
        for i, res in zip(todo, _finish_wave([blocks[i] for i in todo]), strict=True):
            out[i] = res
            if isinstance(res, BaseException):
                failed[id(blocks[i].finisher)] = res
    if not return_exceptions:
        for res in out:
            if isinstance(res, BaseException):
                raise res
    return out


def _cat(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _split(a: np.ndarray, sizes: list[int]) -> list[np.ndarray]:
    return [a] if len(sizes) == 1 else np.split(a, np.cumsum(sizes)[:-1])


def _per_frame(parts: list[np.ndarray], sizes: list[int]) -> np.ndarray:
    """One (22, 3) array per block -> (sum of sizes, 22, 3), each repeated over its block's frames."""
    return _cat([np.broadcast_to(p, (n,) + p.shape) for p, n in zip(parts, sizes, strict=True)])


def _finish_wave(bs: list[PendingBlock]) -> list:
    """At most one block per stream: ``finish_blocks``'s steps, in order (the module docstring, step 3)."""
    res: list = [None] * len(bs)
    if not bs:
        return res
    sizes = [len(b.pos) for b in bs]
    pos = _split(exact_bones(_cat([b.pos for b in bs]), _cat([b.lengths for b in bs])), sizes)  # b: (N_i, 22, 3)
    rests: list[Skeleton | None] = [None] * len(bs)
    for i, b in enumerate(bs):  # each stream's floor, root tracking, stillness filter, fitted rest
        try:
            pos[i], rests[i] = b.finisher._track(_finite(pos[i]), b)
            _finite(pos[i])
            _finite(rests[i].offsets)
        except Exception as exc:
            res[i] = exc
    # frames of streams whose rests share a tree and its zero-length bones run together
    groups: dict[bytes, list[int]] = {}
    for i, r in enumerate(rests):
        if res[i] is None:
            key = np.packbits(r.bone_lengths > 1e-9).tobytes() + np.asarray(r.parents, np.int16).tobytes()
            groups.setdefault(key, []).append(i)
    for idx in groups.values():
        _finish_group(bs, idx, pos, rests, res)
    return res


def _run_group(idx: list[int], res: list, fn) -> None:
    """``fn(ids)`` for blocks ``idx`` together; if that fails, for each block alone, so that only the block
    whose data fails it gets the exception (the steps run here are stateless: a retry changes nothing else)."""
    try:
        fn(idx)
        return
    except Exception as exc:
        if len(idx) == 1:
            res[idx[0]] = exc
            return
    for i in idx:
        try:
            fn([i])
        except Exception as exc:
            res[i] = exc


def _finish_group(bs: list[PendingBlock], idx: list[int], pos: list, rests: list, res: list) -> None:
    """The rigid body and foot locking (streams that lock), then IK, toes and FK, for blocks ``idx``."""
    lock = [i for i in idx if bs[i].finisher.cfg.foot_lock]
    if lock:
        def rigid(ids: list[int]) -> None:
            sizes = [len(pos[i]) for i in ids]
            got = rigid_positions(_cat([pos[i] for i in ids]), rests[ids[0]], _cat([bs[i].lengths for i in ids]),
                                  offsets=_per_frame([rests[i].offsets for i in ids], sizes))  # (M, 22, 3)
            for i, p in zip(ids, _split(got, sizes), strict=True):
                pos[i] = p
        _run_group(lock, res, rigid)
        for i in lock:  # foot locking: each stream's own state, frame by frame
            if res[i] is None:
                try:
                    pos[i] = _finite(bs[i].finisher._lock(pos[i], bs[i]))
                except Exception as exc:
                    res[i] = exc
    idx = [i for i in idx if res[i] is None]
    if not idx:
        return

    def solve(ids: list[int]) -> None:
        sizes = [len(pos[i]) for i in ids]
        off = _per_frame([rests[i].offsets for i in ids], sizes)  # (M, 22, 3)
        p = _cat([pos[i] for i in ids])  # (M, 22, 3)
        rot = solve_rotations(p, rests[ids[0]], off)  # (M, 22, 4)
        root = p[:, 0].copy()  # (M, 3)
        root[:, 1] -= np.repeat([bs[i].finisher.floor for i in ids], sizes)
        toes = np.repeat([bs[i].finisher.cfg.level_toes for i in ids], sizes)  # (M,)
        if toes.any():
            rot[toes] = level_toes(rot[toes], root[toes], rests[ids[0]], offsets=off[toes])
        unit = _per_frame([unit_directions(bs[i].finisher.rest_dirs) for i in ids], sizes)  # (M, 22, 3)
        joints = pose(rot, root, unit, _cat([bs[i].lengths for i in ids]))  # (M, 22, 3)
        for i, j, r, rt in zip(ids, _split(joints, sizes), _split(rot, sizes), _split(root, sizes), strict=True):
            res[i] = Finished(j, r, rt, bs[i].half, rests[i])
    _run_group(idx, res, solve)


# ----------------------------------------------------------------------------- 4. whole clips


def place_on_floor(done: Finished) -> Finished:
    """A whole clip moved vertically so that its lowest joint over all frames is at y = 0."""
    dy = float(done.positions[..., 1].min())
    positions, root = done.positions.copy(), done.root.copy()
    positions[..., 1] -= dy
    root[:, 1] -= dy
    return Finished(positions, done.rotations, root, done.half_yaw, done.rest)


def concat(blocks: Sequence[Finished]) -> Finished:
    """Consecutive blocks of one clip -> one ``Finished`` (the rest of the last block)."""
    return Finished(np.concatenate([b.positions for b in blocks]), np.concatenate([b.rotations for b in blocks]),
                    np.concatenate([b.root for b in blocks]), np.concatenate([b.half_yaw for b in blocks]),
                    blocks[-1].rest)


def stitch(spans: Sequence[Span], outs: Sequence[np.ndarray]) -> np.ndarray:
    """Window outputs (W_i, 263) over a clip's spans -> the clip's cross-faded rows (N, 263), float64."""
    fade = TailCrossFade()
    rows = [fade.rows(s, np.asarray(o, np.float64)) for s, o in zip(spans, outs, strict=True) if not s.empty]
    return np.concatenate(rows) if rows else np.zeros((0, F.FEATURE_DIM))


def finish_clip(spans: Sequence[Span], outs: Sequence[np.ndarray], skeleton: Skeleton,
                config: FinishConfig | None = None, reference: np.ndarray | None = None,
                source: np.ndarray | None = None, pad: int = 0) -> tuple[np.ndarray, Finished]:
    """Window outputs over a whole clip's spans (``WindowPlan.clip_spans``) on the target ``skeleton``
    -> the cross-faded rows (N, 263) and the finished clip (N + 1 frames), on the floor: what a
    chunk-mode stream of the clip sends, block by block, then ``place_on_floor``. ``reference``
    (N + 1, 3) and ``source`` (N, 263), the input's rows, are the whole clip's (``Finisher.block``). ``pad``: the
    clip was ``still_padded``; its first and last ``pad`` frames (and rows) are cut before the floor."""
    fade, fin = TailCrossFade(), Finisher(config)
    rows, blocks = [], []
    at = 0  # first frame of the next block
    for span, out in zip(spans, outs, strict=True):
        ref = None if reference is None else reference[at:]
        if span.empty:
            blocks.append(fin.last_frame(skeleton, ref))
            continue
        r = fade.rows(span, np.asarray(out, np.float64))  # (n, 263)
        lengths = np.broadcast_to(skeleton.bone_lengths, (len(r), NUM_JOINTS))  # (n, 22)
        rows.append(r)
        src = None if source is None else source[at : at + len(r)]
        blocks.append(fin.block(r, lengths, skeleton, span.final, ref, src))
        at += len(r)
    rows_all, done = np.concatenate(rows), concat(blocks)
    if pad > 0:
        n = len(done.positions) - 2 * pad  # the clip's own frames
        keep = slice(pad, pad + n)
        done = Finished(done.positions[keep], done.rotations[keep], done.root[keep], done.half_yaw[keep], done.rest)
        rows_all = rows_all[pad : pad + n - 1]
    return rows_all, place_on_floor(done)
