"""The shape vector beta: six Anny phenotype parameters, their meaning, and the named presets.

beta in MorphoStyle is the phenotype vector of the Anny body model (PyPI ``anny`` 0.6.2, default
phenotype set), in this order, every entry in [0, 1] (values outside are clipped, as Anny does):

==============  ==========================================================================
``gender``      0 = male, 1 = female, 0.5 = androgynous blend
``age``         Anny's non-linear age axis: 0 = baby (~1 y), 0.215 = 4 y, 0.415 = 11 y,
                0.67 = 16 y, 0.77 = 18 y, 0.8 = ~41 y, 0.83 = 64 y, 1 = 110 y
                (piecewise linear; ``age_to_years`` / ``years_to_age`` convert)
``muscle``      0 = minimal muscle tone, 0.5 = average, 1 = maximal
``weight``      0 = minimal body fat / weight, 0.5 = average, 1 = maximal
``height``      0 = shortest, 1 = tallest for the given age and gender (a relative axis:
                at adult age it spans roughly 1.45 m to 2.2 m, the presets list actual heights)
``proportions`` 0 = "ideal" (long-legged) proportions, 1 = "uncommon" (shorter limbs)
==============  ==========================================================================

The geometry of Anny (every vertex and joint) is piecewise multilinear in these six numbers
(knots at age 0, 1/3, 2/3, 1 and muscle/weight 0, 0.5, 1), which the compact shape model in
``shape_model.py`` exploits. ``neutral`` is, by construction of that model, exactly the canonical
HumanML3D skeleton of ``skeleton.py``. Conventions: metres, Y up, +Z forward. Numpy only; this
module never imports Anny.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphostyle.canonical import BETA_DIM as CANONICAL_BETA_DIM
from morphostyle.errors import ConfigError

BETA_NAMES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
BETA_DIM = len(BETA_NAMES)
assert BETA_DIM == CANONICAL_BETA_DIM, "morphostyle.canonical.BETA_DIM names these phenotype values"

# Anny's "morphological age" mapping (anny/data/shape_calibration, identical for boys and girls):
# the anny age parameter at these anchors corresponds to these ages in years (piecewise linear).
AGE_ANCHORS_ANNY = np.array([0.0, 0.05, 0.215, 0.415, 0.67, 0.77, 0.83, 1.0])
AGE_ANCHORS_YEARS = np.array([0.0, 1.0, 4.0, 11.0, 16.0, 18.0, 64.0, 110.0])


def age_to_years(age: np.ndarray | float) -> np.ndarray:
    """Anny age parameter(s) in [0, 1] -> age in years (Anny's morphological age mapping)."""
    return np.interp(np.asarray(age, dtype=np.float64), AGE_ANCHORS_ANNY, AGE_ANCHORS_YEARS)


def years_to_age(years: np.ndarray | float) -> np.ndarray:
    """Age in years -> Anny age parameter in [0, 1] (inverse of ``age_to_years``, clipped)."""
    return np.interp(np.asarray(years, dtype=np.float64), AGE_ANCHORS_YEARS, AGE_ANCHORS_ANNY)


def make_beta(**values: float) -> np.ndarray:
    """A beta (6,) from named entries; missing entries are those of ``neutral``."""
    unknown = set(values) - set(BETA_NAMES)
    if unknown:
        raise ConfigError(
            f"unknown shape parameter(s) {sorted(unknown)}", hint=f"use {', '.join(BETA_NAMES)}"
        )
    beta = NEUTRAL_BETA.copy()
    for name, v in values.items():
        beta[BETA_NAMES.index(name)] = float(v)
    return np.clip(beta, 0.0, 1.0)


def as_beta(beta: np.ndarray | list[float] | dict[str, float]) -> np.ndarray:
    """Validate a beta (..., 6) (array, list or name -> value dict) and clip it to [0, 1]."""
    if isinstance(beta, dict):
        return make_beta(**beta)
    arr = np.asarray(beta, dtype=np.float64)
    if arr.shape[-1:] != (BETA_DIM,):
        raise ConfigError(
            f"a shape vector beta has {BETA_DIM} entries ({', '.join(BETA_NAMES)}), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ConfigError("shape vector beta contains NaN or infinity")
    return np.clip(arr, 0.0, 1.0)


# The neutral body: an androgynous adult of about 30 with average muscle, weight and proportions;
# its height entry was solved once (``python -m morphostyle.motion.body.shape_build --solve-neutral``)
# so that Anny's raw 22-joint skeleton has the canonical skeleton's total bone length, which keeps
# the per-bone calibration factors close to 1.
NEUTRAL_AGE = float(years_to_age(30.0))
NEUTRAL_HEIGHT = 0.3781
NEUTRAL_BETA = np.array([0.5, NEUTRAL_AGE, 0.5, 0.5, NEUTRAL_HEIGHT, 0.5])


@dataclass(frozen=True)
class Preset:
    """A named body: its beta and a one-line description (heights are in the preset table)."""

    name: str
    beta: tuple[float, ...]  # (6,) in BETA_NAMES order
    description: str

    @property
    def array(self) -> np.ndarray:
        return np.array(self.beta, dtype=np.float64)


def _preset(name: str, description: str, **values: float) -> Preset:
    return Preset(name, tuple(float(v) for v in make_beta(**values)), description)


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        _preset("neutral", "the canonical body: androgynous adult of 30, average build (= HumanML3D skeleton)"),
        _preset("thin", "a slim adult with little body fat and light muscle", weight=0.0, muscle=0.3),
        _preset("heavy", "a heavy adult with high body weight and soft build", weight=1.0, muscle=0.2),
        _preset("tall", "a tall adult of average build", height=0.56),
        _preset("short", "a short adult of average build", height=0.24),
        _preset("child", "a child of about eight", age=float(years_to_age(8.0)), height=0.35),
        _preset(
            "elderly", "an elderly person of about 80, a little shorter and softer, less muscle",
            age=float(years_to_age(80.0)), muscle=0.3, weight=0.6, height=0.33,
        ),
        _preset("woman", "an adult woman of 30, average build", gender=1.0, height=0.39),
        _preset("man", "an adult man of 30, average build", gender=0.0, height=0.39),
    )
}


def preset(name: str) -> np.ndarray:
    """The beta (6,) of a named preset."""
    key = name.strip().lower()
    if key not in PRESETS:
        raise ConfigError(f"unknown body preset {name!r}", hint=f"choose one of {', '.join(PRESETS)}")
    return PRESETS[key].array


def resolve_body(spec: str | np.ndarray | list[float] | dict[str, float]) -> np.ndarray:
    """A preset name, a beta array/list, or a name -> value dict -> beta (6,)."""
    if isinstance(spec, str):
        return preset(spec)
    return as_beta(spec)


# Anny's height-given-age Beta distributions (anny/data/shape_calibration/{boys,girls}.pth,
# fitted by Anny's authors to WHO height-for-age data): Beta(alpha(age), beta(age)) with
# alpha, beta linear in the anny age between these anchors and constant after the last one.
HEIGHT_AGE_ANCHORS = np.array([0.0, 0.05, 0.215, 0.415, 0.67])
HEIGHT_BETA_PARAMS = {
    "male": (np.array([21.5957, 51.9783, 22.1473, 13.4045, 16.4956]),
             np.array([58.6005, 57.36, 45.8586, 22.105, 25.6562])),
    "female": (np.array([29.5207, 66.282, 31.8161, 21.2642, 13.6839]),
               np.array([96.7224, 74.5405, 59.4907, 23.9753, 25.7476])),
}


@dataclass(frozen=True)
class BetaSampler:
    """A realistic distribution of bodies for training (shape-paired motions, S2FM data).

    * gender ~ Beta(0.4, 0.4): mostly clearly male or female, some androgynous blends;
    * age: with probability ``child_fraction`` uniform in ``child_years``, else uniform in
      ``adult_years`` (years, mapped through Anny's age mapping);
    * height ~ Anny's own height-for-age Beta distribution (WHO-calibrated), chosen by gender
      (gender < 0.5 uses the male table), so statures follow real populations;
    * weight ~ Beta(2.5, 2.5), muscle ~ Beta(2.5, 2.5), proportions ~ Beta(2, 2): centred on
      average with a standard deviation of about 0.19 (Anny's own weight and muscle tables are
      U-shaped at adult ages, alpha and beta < 1, so we do not use them).
    """

    child_fraction: float = 0.15  # share of children and teenagers
    child_years: tuple[float, float] = (5.0, 17.0)  # age range of the young share, years
    adult_years: tuple[float, float] = (18.0, 80.0)  # age range of adults, years
    gender_ab: tuple[float, float] = (0.4, 0.4)  # Beta parameters of gender
    weight_ab: tuple[float, float] = (2.5, 2.5)  # Beta parameters of weight
    muscle_ab: tuple[float, float] = (2.5, 2.5)  # Beta parameters of muscle
    proportions_ab: tuple[float, float] = (2.0, 2.0)  # Beta parameters of proportions

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 6) betas."""
        gender = rng.beta(*self.gender_ab, size=n)
        young = rng.uniform(size=n) < self.child_fraction
        years = np.where(young, rng.uniform(*self.child_years, size=n), rng.uniform(*self.adult_years, size=n))
        age = years_to_age(years)
        height = np.empty(n)
        for key, mask in (("male", gender < 0.5), ("female", gender >= 0.5)):
            a_tab, b_tab = HEIGHT_BETA_PARAMS[key]
            a = np.interp(age[mask], HEIGHT_AGE_ANCHORS, a_tab)
            b = np.interp(age[mask], HEIGHT_AGE_ANCHORS, b_tab)
            height[mask] = rng.beta(a, b)
        beta = np.stack(
            [gender, age, rng.beta(*self.muscle_ab, size=n), rng.beta(*self.weight_ab, size=n), height,
             rng.beta(*self.proportions_ab, size=n)],
            axis=1,
        )
        return np.clip(beta, 0.0, 1.0)


def sample_betas(n: int, rng: np.random.Generator | int = 0, sampler: BetaSampler = BetaSampler()) -> np.ndarray:
    """``n`` realistic betas (n, 6) from ``BetaSampler`` (seeded by ``rng``)."""
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    return sampler.sample(n, rng)
