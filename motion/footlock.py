"""Contact-aware foot locking, a floor, and root tracking on finished joint positions.

Conventions: positions are world joint positions (T, 22, 3) on the canonical joint order
(``motion/skeleton.py``), metres, Y up; the floor is the plane y = ``floor``. Contacts are per foot
joint, in HumanML3D's feature order: (T, 4) = left ankle, left toe, right ankle, right toe, each a
value in [0, 1] (the 263 features' last four channels, decoded or from the input).

Every step here is **frame-causal**: frame t depends only on frames <= t and on the state the
previous frames left. So a clip processed in one call and the same clip processed block by block
(the streaming worker's hops) give the same frames, bit for bit, and a stream needs no future frames.

* ``ContactGate``: hysteresis on a joint's contact value (on above ``on``, off once it stayed below
  ``off`` for ``min_off`` frames), so a contact does not flicker.
* ``FootLocker``: while a foot joint is in contact it is held where the contact began, pulled to the
  floor (the foot's lowest joint on the floor); the lock's weight ramps in over ``blend_in`` frames
  and out over ``blend_out`` frames after release, so no pop is visible. The leg reaches the goal by a
  two-bone IK of hip-knee-ankle that keeps the bone lengths exactly and the knee in the plane it bent
  in (its swing plane); the toe follows the ankle at its exact distance. No joint of the legs goes
  below the floor: a knee a low hip bends under it turns up about the hip-ankle line
  (``knee_above_floor``).
* ``RootTracker``: moves the whole body horizontally towards a reference root path (the performer's)
  with a bounded correction speed. It runs before the foot locker, which keeps planted feet planted,
  so following the performer never makes a stance foot slide: the correction shows up in the swing
  phases and in the planted leg's joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# joints of the canonical skeleton (SMPL order)
HIPS = (1, 2)  # left, right
KNEES = (4, 5)
ANKLES = (7, 8)
TOES = (10, 11)
LEG_JOINTS = (1, 2, 4, 5, 7, 8, 10, 11)


@dataclass(frozen=True)
class FootLockConfig:
    on: float = 0.5  # contact value at or above which a contact starts
    off: float = 0.4  # contact value below which a contact may end
    min_off: int = 2  # frames below ``off`` before the contact ends (hysteresis)
    blend_in: int = 1  # frames over which a new lock's weight ramps from 0 to 1 (1: at once; the lock starts
    # where the joint is, so only the pull to the floor moves it, and later ramps let the foot slide first)
    blend_out: int = 3  # frames over which a released lock's weight ramps back to 0
    peel: int = 1  # frames a released lock's horizontal weight stays ahead of its height's: a foot leaving the
    # floor lifts before it travels (0: both blend out together)
    max_drift: float = 0.30  # metres: a lock whose free position moved further away is released
    max_reach: float = 0.99  # fraction of the leg's length the IK may stretch it to
    max_rise: float = 0.01  # metres per frame the body may rise back after it was lowered to reach a locked foot
    rise_gain: float = 0.1  # fraction of the excess drop (lowered further than the legs now need) the body rises back
    # each frame, at most ``max_rise`` (0: always ``max_rise``); a body lowered a little rises back slowly, so the
    # few millimetres a still avatar's legs need from frame to frame do not bob it up and down
    free_drop: bool = False  # a foot that is not locked moves down with a lowered body (False: it keeps its height,
    # the knee bends; True put swinging feet on the floor of a lowered runner, where they slid)
    clearance: float = 0.04  # metres: a foot not held, moving at ``clearance_speed`` or faster, keeps its lowest
    # joint this far above the floor (slower: proportionally less), so a foot that catches up with the body after a
    # lock, or swings low, steps over the floor instead of sliding along it (0: off)
    clearance_speed: float = 1.0  # m/s: the horizontal toe speed at which the full clearance applies
    rigid_pin: bool = True  # an ankle whose contact begins while its toe is held is pinned where it was shown the
    # frame before, hanging from the toe (False: where the model has it, and the foot's length then pulls the held
    # toe over to it: a pop). A toe whose contact begins while its ankle is held is pulled to the floor either way.
    kin_speed: float = 0.5  # m/s: a joint this slow (horizontally) on a foot whose lowest joint is within
    # ``kin_height`` of the floor is in contact even where the contact value says not (0: off; the contact values only)
    kin_height: float = 0.03  # metres: that foot's height
    onset_speed: float = 1.5  # m/s: a new lock starts only once its joint's free horizontal speed is at most this
    # (0: off, a lock starts on the contact's first frame wherever the joint is going)
    floor: float = 0.0  # height of the floor plane (metres)
    fps: float = 20.0  # frame rate of the positions (for the feet's speeds)


@dataclass(frozen=True)
class RootTrackConfig:
    max_speed: float = 3.0  # metres per second: the largest horizontal correction speed (below ``snap_speed``, a
    # gap that opens faster than the avatar can follow is closed in a glide)
    gain: float = 0.25  # fraction of the remaining offset corrected per frame (below the speed bound)
    feed_forward: bool = True  # also apply the wanted offset's rate of change (low-passed at ``ff_cutoff``), so
    # a performer who keeps moving faster (or slower) than the model's avatar is followed without a lag that grows
    ff_cutoff: float = 0.0  # Hz: the low-pass of that rate (0: none; lower keeps more of the style's own sway)
    snap_speed: float = 10.0  # m/s: a performer's root that moves faster than this in one frame jumped (a capture's
    # reset, a teleport): the avatar jumps with it at once instead of gliding after it at ``max_speed`` (0: off)


class ContactGate:
    """Hysteresis of one joint's contact value: ``step(c) -> bool``."""

    def __init__(self, cfg: FootLockConfig) -> None:
        self.cfg = cfg
        self.on = False
        self.below = 0

    def step(self, c: float) -> bool:
        if not self.on:
            if c >= self.cfg.on:
                self.on, self.below = True, 0
        elif c < self.cfg.off:
            self.below += 1
            if self.below >= self.cfg.min_off:
                self.on = False
        else:
            self.below = 0
        return self.on


@dataclass
class _Lock:
    target: tuple[float, float, float] | None = None  # where the joint is held
    weight: float = 0.0  # current blend weight in [0, 1] (below 0 while a released lock's horizontal blend lags, peel)
    active: bool = False  # the contact is on (ramping in or held) rather than releasing


def _normalize(v: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def two_bone_ik(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, goal: np.ndarray, l1, l2,
                max_reach: float = 0.999) -> tuple[np.ndarray, np.ndarray]:
    """Knees and ankles (..., 3) that put the ankle at ``goal`` (or as near as the leg reaches) from a fixed
    hip; every argument (..., 3) (``l1``, ``l2``: thigh and shin lengths, scalars or (...,)).

    The thigh keeps length ``l1`` and the shin ``l2`` exactly; the knee stays in the plane spanned by
    the hip-to-goal line and the knee's current bend direction (its swing plane).
    """
    hip, knee, ankle, goal = (np.asarray(v, np.float64) for v in (hip, knee, ankle, goal))
    l1, l2 = np.asarray(l1, np.float64)[..., None], np.asarray(l2, np.float64)[..., None]  # (..., 1)
    d_vec = goal - hip  # (..., 3)
    d = np.linalg.norm(d_vec, axis=-1, keepdims=True)  # (..., 1)
    lo, hi = np.abs(l1 - l2) + 1e-6, (l1 + l2) * max_reach
    u = np.where(d > 1e-9, d_vec / np.where(d > 1e-9, d, 1.0), _normalize(ankle - hip))
    d = np.minimum(np.maximum(d, lo), hi)
    goal = hip + u * d
    bend = knee - hip  # the current bend direction, made orthogonal to u
    n = bend - u * np.sum(bend * u, axis=-1, keepdims=True)
    straight = np.linalg.norm(n, axis=-1, keepdims=True) < 1e-9  # a straight leg: bend forward (+Z) as a knee does
    n = np.where(straight, np.array([0.0, 0.0, 1.0]) - u * u[..., 2:3], n)
    n = _normalize(n)
    cos_t = np.clip((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d), -1.0, 1.0)
    new_knee = hip + l1 * (cos_t * u + np.sqrt(1.0 - cos_t * cos_t) * n)
    return new_knee, goal


def knee_above_floor(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, floor: float) -> np.ndarray:
    """Knees (..., 3) turned about the hip-ankle line until they are at or above ``floor`` (or as high as
    that circle goes); every argument (..., 3). Both leg bones keep their lengths exactly (the knee moves on
    the circle of positions they allow), the ankle does not move, and the knee stays on the side of the
    hip-ankle line it bent to. A knee already above the floor is returned unchanged."""
    hip, knee, ankle = (np.asarray(v, np.float64) for v in (hip, knee, ankle))
    if not (knee[..., 1] < floor).any():  # the usual case, on every block: nothing to do
        return knee
    u = _normalize(ankle - hip)  # (..., 3) the circle's axis
    c = hip + u * np.sum((knee - hip) * u, axis=-1, keepdims=True)  # (..., 3) its centre
    rv = knee - c  # (..., 3)
    r = np.linalg.norm(rv, axis=-1, keepdims=True)  # (..., 1) its radius
    m = np.array([0.0, 1.0, 0.0]) - u * u[..., 1:2]  # the circle's highest direction, unnormalised
    m_y = np.linalg.norm(m, axis=-1, keepdims=True)  # (..., 1) = sin of the axis' angle to the vertical
    below = (knee[..., 1:2] < floor) & (r > 1e-9) & (m_y > 1e-9)  # (..., 1)
    if not below.any():
        return knee
    m = m / np.maximum(m_y, 1e-12)
    v = np.cross(u, m)  # horizontal, completes the circle's basis
    n = rv / np.maximum(r, 1e-12)
    a, b = np.sum(n * m, axis=-1, keepdims=True), np.sum(n * v, axis=-1, keepdims=True)  # (..., 1)
    a_new = np.clip((floor - c[..., 1:2]) / np.maximum(r * m_y, 1e-12), a, 1.0)
    b_new = np.where(b < 0, -1.0, 1.0) * np.sqrt(np.maximum(1.0 - a_new * a_new, 0.0))
    return np.where(below, c + r * (a_new * m + b_new * v), knee)


@dataclass
class FootLocker:
    """Frame-causal foot locking and floor for one stream (or one clip): ``process(positions, contacts)``.

    Two passes over a block: the contact gates, the locks, the feet's goals and how far the body is
    lowered are sequential (each frame's state follows the last one's) and run on plain floats, frame by
    frame; the legs' IK and the floor then run on every frame of the block at once."""

    bones: np.ndarray  # (22,) bone lengths of the skeleton the positions are on (bones[j] = |j - parent(j)|)
    cfg: FootLockConfig = field(default_factory=FootLockConfig)

    def __post_init__(self) -> None:
        self.gates = [ContactGate(self.cfg) for _ in range(4)]  # l ankle, l toe, r ankle, r toe
        self.locks = [_Lock() for _ in range(4)]
        self.drop = 0.0  # how far the body is lowered now so that the legs reach their locked feet
        self.last_toes: np.ndarray | None = None  # (2, 3) the toes' goals in the previous frame (their speed)
        self.last_free: list[tuple | None] = [None] * 4  # each foot joint's free position in the previous frame
        self.last_goals: list[tuple | None] = [None] * 4  # each foot joint's goal in the previous frame

    def process(self, positions: np.ndarray, contacts: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
        """(T, 22, 3) positions, (T, 4) contacts -> (T, 22, 3) with feet locked and above the floor.

        ``lengths`` (T, 22) gives per-frame bone lengths (a body fade); default the locker's ``bones``."""
        out = np.array(positions, dtype=np.float64, copy=True)  # (T, 22, 3)
        n = len(out)
        if n == 0:
            return out
        bones = np.broadcast_to(self.bones if lengths is None else lengths, (n, len(self.bones)))  # (T, 22)
        lf = self.last_free  # (the previous block's last free toes, copied before _plan moves them on)
        prev_toes = None if lf[1] is None else np.array([lf[1], lf[3]], np.float64)  # (2, 3)
        goals, locked, drops = self._plan(out, np.asarray(contacts, np.float64), bones)
        self._reach(out, goals, locked, drops, bones, prev_toes)
        return out

    def contact_state(self) -> list[bool]:
        """Whether each of the four foot joints is locked now (for tests and the root tracker)."""
        return [lk.active for lk in self.locks]

    def _update_lock(self, k: int, on: bool, free: tuple, pinned: tuple, speed: float | None) -> None:
        lk, cfg = self.locks[k], self.cfg
        if on and lk.target is not None and math.hypot(free[0] - lk.target[0], free[2] - lk.target[2]) > cfg.max_drift:
            on = False  # the model walked away from the lock: let go rather than stretch the leg
            self.gates[k].on = False
        if on and not lk.active and cfg.onset_speed > 0 and speed is not None and speed > cfg.onset_speed:
            on = False  # in contact but still moving fast: the lock starts on a later, slower frame
        if on and not lk.active:  # a new contact: hold it where it begins, on the floor
            lk.target, lk.active = pinned, True
        elif not on and lk.active:
            lk.active = False
        if lk.active:
            lk.weight = min(1.0, max(lk.weight, 0.0) + 1.0 / max(cfg.blend_in, 1))
        else:  # the weight runs on below 0 for the ``peel`` steps the horizontal blend lags behind (_weights)
            end = -cfg.peel / max(cfg.blend_out, 1)
            lk.weight = max(end, lk.weight - 1.0 / max(cfg.blend_out, 1))
            if lk.weight <= end + 1e-9:
                lk.target = None

    def _weights(self, lk: _Lock) -> tuple[float, float, float]:
        """A lock's blend weight per axis (x, y, z): a releasing lock's horizontal weight runs ``peel`` steps
        behind its height's, so the foot lifts before it travels."""
        w = lk.weight
        if lk.active or self.cfg.peel <= 0:
            return w, w, w
        wh = min(1.0, w + self.cfg.peel / max(self.cfg.blend_out, 1))
        return wh, max(w, 0.0), wh

    def _plan(self, p: np.ndarray, c: np.ndarray, bones: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sequential pass over (T, 22, 3) positions: each foot's ankle and toe goals (T, 2, 2, 3), whether
        each foot is locked (T, 2) and how far the body is lowered (T,), frame by frame on plain floats."""
        cfg = self.cfg
        n = len(p)
        feet = p[:, [ANKLES[0], TOES[0], ANKLES[1], TOES[1]]].tolist()  # (T, 4, 3) as lists
        hips = p[:, list(HIPS)].tolist()  # (T, 2, 3)
        cl = c.tolist()
        bl = bones[:, [TOES[0], TOES[1], KNEES[0], KNEES[1], ANKLES[0], ANKLES[1]]].tolist()
        rows: list[tuple] = []  # per frame and side: the ankle's goal, the toe's goal -> (T, 2, 2, 3)
        weights: list[float] = []  # each foot's lock weight (0: free) -> (T, 2)
        drop_list: list[float] = []  # -> (T,)
        for t in range(n):
            f, ct, b = feet[t], cl[t], bl[t]
            need = 0.0
            for side in (0, 1):
                a, tt = f[2 * side], f[2 * side + 1]
                l_foot = b[side]
                # where the foot would be planted now: shifted down so its lowest joint is on the floor
                drop = min(a[1], tt[1]) - cfg.floor
                for k, free in enumerate((a, tt)):
                    c_k, last = ct[2 * side + k], self.last_free[2 * side + k]
                    self.last_free[2 * side + k] = free
                    # the joint's free horizontal speed (m/s; None on the first frame)
                    speed = None if last is None else math.hypot(free[0] - last[0], free[2] - last[2]) * cfg.fps
                    if cfg.kin_speed > 0 and speed is not None and drop <= cfg.kin_height and speed <= cfg.kin_speed:
                        c_k = 1.0  # the foot is low and this joint slow: in contact whatever the contact value says
                    on = self.gates[2 * side + k].step(c_k)
                    held, shown = self.locks[2 * side + 1 - k], self.last_goals[2 * side + k]
                    if cfg.rigid_pin and k == 0 and held.active and held.target is not None and shown is not None:
                        # the toe is held and the ankle hangs from it at the foot's length: a heel that comes down
                        # now is pinned where it was shown (where the model has it would pull the held toe over)
                        pinned = shown
                    else:
                        pinned = (free[0], free[1] - drop, free[2])
                    self._update_lock(2 * side + k, on, free, pinned, speed)
                la, lt = self.locks[2 * side], self.locks[2 * side + 1]
                a0, a1, a2 = a
                if la.target is None:
                    ag0, ag1, ag2 = a0, a1, a2
                else:
                    w0, w1, w2 = self._weights(la)
                    g = la.target
                    ag0, ag1, ag2 = (1 - w0) * a0 + w0 * g[0], (1 - w1) * a1 + w1 * g[1], (1 - w2) * a2 + w2 * g[2]
                # the toe moves rigidly with the ankle
                tf0, tf1, tf2 = ag0 + (tt[0] - a0), ag1 + (tt[1] - a1), ag2 + (tt[2] - a2)
                if lt.target is None:
                    tg0, tg1, tg2 = tf0, tf1, tf2
                else:
                    w0, w1, w2 = self._weights(lt)
                    g = lt.target
                    tg0, tg1, tg2 = ((1 - w0) * tf0 + w0 * g[0], (1 - w1) * tf1 + w1 * g[1],
                                     (1 - w2) * tf2 + w2 * g[2])
                # keep the foot's length exact: the less locked end gives way
                wa, wt = max(la.weight, 0.0), max(lt.weight, 0.0)  # how far each joint is still held down
                if wt > wa:
                    dx, dy, dz = ag0 - tg0, ag1 - tg1, ag2 - tg2
                    nrm = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
                    ag0, ag1, ag2 = tg0 + l_foot * (dx / nrm), tg1 + l_foot * (dy / nrm), tg2 + l_foot * (dz / nrm)
                else:
                    dx, dy, dz = tg0 - ag0, tg1 - ag1, tg2 - ag2
                    nrm = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
                    tg0, tg1, tg2 = ag0 + l_foot * (dx / nrm), ag1 + l_foot * (dy / nrm), ag2 + l_foot * (dz / nrm)
                ag, tg = (ag0, ag1, ag2), (tg0, tg1, tg2)
                rows.append(ag)
                rows.append(tg)
                self.last_goals[2 * side], self.last_goals[2 * side + 1] = ag, tg
                held_w = max(wa, wt)
                weights.append(held_w)
                if held_w > 0:  # how far the body must come down for this leg to reach its locked ankle
                    hip = hips[t][side]
                    vx, vy, vz = ag0 - hip[0], ag1 - hip[1], ag2 - hip[2]
                    reach = (b[2 + side] + b[4 + side]) * cfg.max_reach
                    h2 = vx * vx + vz * vz
                    if h2 < reach * reach:
                        need = max(need, -vy - math.sqrt(reach * reach - h2))
            # lower the body (never raise it faster than max_rise) until both legs reach their locked ankles
            rise = cfg.max_rise if cfg.rise_gain <= 0 else min(cfg.max_rise, cfg.rise_gain * (self.drop - need))
            self.drop = max(need, self.drop - rise, 0.0)
            drop_list.append(self.drop)
        goals = np.array(rows, np.float64).reshape(n, 2, 2, 3)
        locked = np.array(weights, np.float64).reshape(n, 2)
        return goals, locked, np.array(drop_list, np.float64)

    def _speed(self, x: np.ndarray, last: np.ndarray | None) -> np.ndarray:
        """(T, 2, 3) toe positions and the block's previous frame (2, 3) -> (T, 2) horizontal speeds (m/s)."""
        prev = x[:1] if last is None else last[None]
        step = np.diff(np.concatenate([prev, x]), axis=0)[..., [0, 2]]  # (T, 2, 2)
        return np.linalg.norm(step, axis=-1) * self.cfg.fps

    def _reach(self, p: np.ndarray, goals: np.ndarray, locked: np.ndarray, drops: np.ndarray,
               bones: np.ndarray, prev_toes: np.ndarray | None) -> None:
        """Every frame at once: the body lowered, the floor, the legs' IK to their goals; p (T, 22, 3) in place.
        ``prev_toes`` (2, 3): the model's toes in the frame before the block (None: the first block)."""
        floor, cfg = self.cfg.floor, self.cfg
        goal_toes = goals[:, :, 1]  # (T, 2, 3) where each toe goes (locks blended in), before any lift
        lift = np.zeros((len(p), 2))  # (T, 2) the clearance each foot keeps
        free_toes = p[:, list(TOES)]  # (T, 2, 3) where the model put the toes
        if cfg.clearance > 0:
            speed = self._speed(goal_toes, self.last_toes)  # (T, 2) m/s
            if cfg.peel > 0:  # a releasing foot held in place while the model's foot swings away: it lifts
                releasing = (locked > 0.0) & (locked < 1.0)  # (T, 2)
                speed = np.where(releasing, np.maximum(speed, self._speed(free_toes, prev_toes)), speed)
            lift = cfg.clearance * np.minimum(speed / cfg.clearance_speed, 1.0) * (locked < 1.0)  # not while held
        self.last_toes = goal_toes[-1].copy()
        p[:, :, 1] -= drops[:, None]
        for side in (0, 1):
            hip, knee, ankle, toe = HIPS[side], KNEES[side], ANKLES[side], TOES[side]
            a_goal, t_goal = goals[:, side, 0].copy(), goals[:, side, 1].copy()  # (T, 3)
            if self.cfg.free_drop:
                free = locked[:, side] == 0  # a free foot moves down with the body
                a_goal[free, 1] -= drops[free]
                t_goal[free, 1] -= drops[free]
            low = np.minimum(a_goal[:, 1], t_goal[:, 1])  # (T,) the foot's lowest joint
            up = np.where(lift[:, side] > 0, np.maximum(floor + lift[:, side] - low, 0.0), 0.0)  # a free, moving
            # foot keeps its clearance
            a_goal[:, 1] += up
            t_goal[:, 1] += up
            a_goal[:, 1] = np.maximum(a_goal[:, 1], floor)  # the floor: neither foot joint below it
            t_goal[:, 1] = np.maximum(t_goal[:, 1], floor)
            l_foot = bones[:, toe][:, None]  # (T, 1)
            new_knee, a_reached = two_bone_ik(p[:, hip], p[:, knee], p[:, ankle], a_goal, bones[:, knee],
                                              bones[:, ankle], self.cfg.max_reach)
            # if the leg could not reach, the toe follows the reached ankle
            t_goal = t_goal + (a_reached - a_goal)
            t_goal = a_reached + l_foot * _normalize(t_goal - a_reached)
            dy = floor - a_reached[:, 1:2]  # (T, 1)
            # a toe below the floor: the foot turns up about the ankle until the toe is on it
            up = (t_goal[:, 1:2] < floor) & (np.abs(dy) <= l_foot)  # (T, 1)
            if up.any():
                horiz = _normalize((t_goal - a_reached) * [1.0, 0.0, 1.0])
                lifted = a_reached + horiz * np.sqrt(np.maximum(l_foot * l_foot - dy * dy, 0.0))
                lifted[:, 1:2] += dy
                t_goal = np.where(up, lifted, t_goal)
            new_knee = knee_above_floor(p[:, hip], new_knee, a_reached, floor)  # a low hip can bend it under
            p[:, knee], p[:, ankle], p[:, toe] = new_knee, a_reached, t_goal


@dataclass
class RootTracker:
    """Frame-causal horizontal correction towards a reference root path: ``process(positions, reference)``."""

    fps: float
    cfg: RootTrackConfig = field(default_factory=RootTrackConfig)
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the correction applied last frame
    last_want: np.ndarray | None = None  # the offset the last frame wanted (feed_forward)
    rate: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the (low-passed) change of the wanted offset
    last_ref: np.ndarray | None = None  # the reference root of the previous frame (snap_speed)

    def process(self, positions: np.ndarray, reference_root: np.ndarray) -> np.ndarray:
        """(T, 22, 3) positions, (T, 3) reference root (the performer's pelvis) -> translated positions."""
        out = np.array(positions, dtype=np.float64, copy=True)
        step_max = self.cfg.max_speed / self.fps
        for t in range(len(out)):
            want = np.array([reference_root[t, 0] - positions[t, 0, 0], 0.0, reference_root[t, 2] - positions[t, 0, 2]])
            ref = reference_root[t]
            rate = 0.0  # feed-forward: how the gap changes this frame (the offset follows it at once)
            if self.cfg.snap_speed > 0 and self.last_want is not None and self.last_ref is not None and \
                    math.hypot(ref[0] - self.last_ref[0], ref[2] - self.last_ref[2]) * self.fps > self.cfg.snap_speed:
                self.offset = self.offset + (want - self.last_want)  # the performer jumped: so does the avatar
                self.last_want = want
            self.last_ref = np.array(ref, dtype=np.float64)
            if self.cfg.feed_forward and self.last_want is not None:
                rate = want - self.last_want  # (3,)
                if self.cfg.ff_cutoff > 0:
                    k = 1.0 / (1.0 + self.fps / (2.0 * math.pi * self.cfg.ff_cutoff))
                    rate = self.rate + k * (rate - self.rate)
                self.rate = rate
            delta = rate + (want - self.offset - rate) * self.cfg.gain  # and a share of what then remains
            n = float(np.linalg.norm(delta))
            if n > step_max:
                delta *= step_max / n
            self.offset = self.offset + delta
            self.last_want = want
            out[t] += self.offset
        return out


def toe_skate(positions: np.ndarray, fps: float, near: float = 0.03) -> float:
    """Median horizontal speed (m/s) of each toe over the frames where it is within ``near`` metres of its own
    lowest height: how much planted feet slide. (T, 22, 3) -> float (the mean of the two toes' medians)."""
    out = []
    for toe in TOES:
        y = positions[:, toe, 1]
        v = np.linalg.norm(np.diff(positions[:, toe][:, [0, 2]], axis=0), axis=-1) * fps  # (T-1,)
        mask = (y[:-1] - y.min()) <= near
        if mask.any():
            out.append(float(np.median(v[mask])))
    return float(np.mean(out)) if out else 0.0
