"""Fitting beta to what a user knows: measurements, or a target avatar's skeleton.

``fit_measurements`` finds the beta whose shape-model measurements (``shape_model.py``) match
stated values (any subset of height, chest, waist, hip, arm_length, leg_length in metres and mass
in kg), with some beta entries fixed (age, gender) and a weak pull towards a prior beta for the
entries the targets do not determine. ``fit_bone_lengths`` fits beta by least squares on the 21
bone lengths of a skeleton and reports the residual per bone; ``fit_bvh`` reads a BVH's rest pose
through a joint map (``bvh.py`` / ``rigs.py``) and fits it ("fit my character").

Residual units: centimetres for lengths, kilograms for mass (so 1 kg weighs like 1 cm).
Conventions: metres, Y up, +Z forward. Numpy + scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from morphostyle.errors import ConfigError, DataError
from morphostyle.motion.body.presets import BETA_DIM, BETA_NAMES, NEUTRAL_BETA, PRESETS, years_to_age
from morphostyle.motion.body.shape_model import MEASUREMENT_NAMES, ShapeModel
from morphostyle.motion.skeleton import JOINT_NAMES, PARENTS, bone_lengths_of


@dataclass(frozen=True)
class FitConfig:
    """Settings of the least-squares fits."""

    prior_weight: float = 0.05  # pull (per unit of beta) towards the prior for free entries
    restarts: int = 4  # extra starts from presets, to avoid local minima
    max_evals: int = 400  # function evaluations per start


@dataclass(frozen=True)
class SkeletonFit:
    """Result of ``fit_bone_lengths``: beta (6,), the fitted and the given bone lengths (22,),
    the residual per bone (22,) in metres (fitted - given; entry 0 unused) and its RMS."""

    beta: np.ndarray
    fitted: np.ndarray
    given: np.ndarray
    residual: np.ndarray
    rms: float

    def table(self) -> list[tuple[str, float, float, float]]:
        """(bone name 'parent->child', given cm, fitted cm, residual cm) for bones 1..21."""
        return [
            (f"{JOINT_NAMES[PARENTS[j]]}->{JOINT_NAMES[j]}", self.given[j] * 100, self.fitted[j] * 100,
             self.residual[j] * 100)
            for j in range(1, len(JOINT_NAMES))
        ]


def _solve(residual, x0s: list[np.ndarray], free: np.ndarray, config: FitConfig,
           lower: np.ndarray | None = None, upper: np.ndarray | None = None) -> np.ndarray:
    lo = np.zeros(int(free.sum())) if lower is None else lower[free]
    hi = np.ones(int(free.sum())) if upper is None else upper[free]
    best, best_cost = None, np.inf
    for x0 in x0s:
        res = least_squares(
            residual, np.clip(x0[free], lo + 1e-4, hi - 1e-4), bounds=(lo, hi), max_nfev=config.max_evals,
            diff_step=1e-4,
        )
        if res.cost < best_cost:
            best, best_cost = res.x, res.cost
    return best


def fit_measurements(
    targets: dict[str, float],
    fixed: dict[str, float] | None = None,
    prior: np.ndarray | None = None,
    config: FitConfig = FitConfig(),
) -> np.ndarray:
    """beta (6,) matching ``targets`` (measurement name -> metres / kg), with ``fixed`` beta entries."""
    model = ShapeModel.load()
    fixed = dict(fixed or {})
    for k in targets:
        if k not in MEASUREMENT_NAMES:
            raise ConfigError(f"unknown measurement {k!r}", hint=f"use {', '.join(MEASUREMENT_NAMES)}")
    for k in fixed:
        if k not in BETA_NAMES:
            raise ConfigError(f"unknown shape parameter {k!r}", hint=f"use {', '.join(BETA_NAMES)}")
    prior = NEUTRAL_BETA.copy() if prior is None else np.asarray(prior, dtype=np.float64).copy()
    for k, v in fixed.items():
        prior[BETA_NAMES.index(k)] = float(np.clip(v, 0.0, 1.0))
    if not targets:
        return prior
    free = np.array([n not in fixed for n in BETA_NAMES])
    cols = [MEASUREMENT_NAMES.index(k) for k in targets]
    want = np.array([targets[k] for k in targets], dtype=np.float64)
    scale = np.array([1.0 if k == "mass" else 100.0 for k in targets])

    def residual(x: np.ndarray) -> np.ndarray:
        beta = prior.copy()
        beta[free] = x
        got = model.evaluate(beta[None])["measurements"][0, cols].astype(np.float64)
        return np.concatenate([(got - want) * scale, config.prior_weight * (x - prior[free])])

    starts = [prior] + [PRESETS[n].array for n in ("tall", "short", "heavy", "thin")][: config.restarts]
    starts = [np.where(free, s, prior) for s in starts]
    beta = prior.copy()
    beta[free] = _solve(residual, starts, free, config)
    return beta


# Weight of each bone in the skeleton fit. Rigs disagree on where the three spine joints and the
# collars sit along the torso (a rig map interpolates them), so those bones count little one by
# one; their sums (pelvis -> neck, spine3 -> shoulder, see ``_segments``) count fully instead.
BONE_WEIGHTS = tuple(
    0.0 if j == 0 else 0.25 if JOINT_NAMES[j] in ("spine1", "spine2", "spine3", "neck", "left_collar",
                                                   "right_collar", "left_shoulder", "right_shoulder")
    else 1.0
    for j in range(len(JOINT_NAMES))
)


def _segments(lengths: np.ndarray) -> np.ndarray:
    """(N, 22) bone lengths -> (N, 3): pelvis->neck, left and right spine3->shoulder."""
    return np.stack([
        lengths[:, 3] + lengths[:, 6] + lengths[:, 9] + lengths[:, 12],
        lengths[:, 13] + lengths[:, 16],
        lengths[:, 14] + lengths[:, 17],
    ], axis=1)


def fit_bone_lengths(
    lengths: np.ndarray, prior: np.ndarray | None = None, config: FitConfig = FitConfig(),
    age_years: tuple[float, float] = (18.0, 80.0),
) -> SkeletonFit:
    """Least-squares beta for a skeleton's bone lengths (22,) in metres (entry 0 ignored).

    Bone lengths say little about age, so the age entry is bounded to ``age_years`` (adults by
    default; pass (1, 110) to allow any)."""
    given = np.asarray(lengths, dtype=np.float64)
    if given.shape != (len(JOINT_NAMES),) or not np.isfinite(given).all():
        raise DataError(f"expected 22 finite bone lengths, got shape {given.shape}")
    model = ShapeModel.load()
    prior = NEUTRAL_BETA if prior is None else np.asarray(prior, dtype=np.float64)
    free = np.ones(BETA_DIM, dtype=bool)

    weights = np.array(BONE_WEIGHTS)[1:]
    want_seg = _segments(given[None])[0]

    def residual(x: np.ndarray) -> np.ndarray:
        got = model.bone_lengths(x[None]).astype(np.float64)
        return np.concatenate([
            (got[0, 1:] - given[1:]) * 100.0 * weights,
            (_segments(got)[0] - want_seg) * 100.0,
            config.prior_weight * 10.0 * (x - prior),
        ])

    starts = [prior] + [p.array for p in PRESETS.values() if p.name != "child"][: config.restarts + 4]
    lower, upper = np.zeros(BETA_DIM), np.ones(BETA_DIM)
    lower[1], upper[1] = years_to_age(age_years[0]), years_to_age(age_years[1])
    beta = _solve(residual, starts, free, config, lower, upper)
    fitted = model.bone_lengths(beta[None])[0].astype(np.float64)
    resid = fitted - given
    resid[0] = 0.0
    return SkeletonFit(beta=beta, fitted=fitted, given=given, residual=resid,
                       rms=float(np.sqrt(np.mean(resid[1:] ** 2))))


def bvh_rest_joints(path: str, rig: str | None = None) -> np.ndarray:
    """The rest pose (BVH offsets, no motion) of a BVH through its joint map: (22, 3) metres."""
    from morphostyle.motion.bvh import read_bvh
    from morphostyle.motion.rigs import detect_rig, load_rig

    bvh = read_bvh(path)
    rig_map = detect_rig(bvh.names, bvh.source) if rig is None else load_rig(rig)
    rest = bvh.skeleton().rest_positions()  # (J, 3)
    return rig_map.resolve(bvh.names, bvh.parents, bvh.source).apply(rest[None])[0]


def fit_bvh(path: str, rig: str | None = None, config: FitConfig = FitConfig()) -> SkeletonFit:
    """Fit beta to the skeleton of a BVH file (or ``archive.zip::member``)."""
    joints = bvh_rest_joints(path, rig)
    return fit_bone_lengths(bone_lengths_of(joints[None])[0], config=config)
