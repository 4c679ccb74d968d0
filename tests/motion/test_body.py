"""Shape vector, presets and the compact shape model (against the real Anny when it is installed)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

import numpy as np
import pytest

from morphostyle.errors import ConfigError
from morphostyle.motion.body.presets import (
    BETA_NAMES,
    NEUTRAL_BETA,
    PRESETS,
    age_to_years,
    as_beta,
    preset,
    sample_betas,
    years_to_age,
)
from morphostyle.motion.body.shape_model import ASSET, ShapeModel
from morphostyle.motion.skeleton import BONE_LENGTHS, canonical_skeleton

HAS_ANNY = importlib.util.find_spec("anny") is not None


def test_age_mapping_matches_anny_anchors():
    assert abs(float(age_to_years(0.8)) - 41.0) < 0.01
    assert abs(float(years_to_age(age_to_years(0.37))) - 0.37) < 1e-9


def test_presets_are_complete_and_valid():
    for name in ("neutral", "thin", "heavy", "tall", "short", "child", "elderly", "woman", "man"):
        beta = preset(name)
        assert beta.shape == (len(BETA_NAMES),) and np.all((beta >= 0) & (beta <= 1))
        assert PRESETS[name].description
    with pytest.raises(ConfigError):
        preset("giant")
    with pytest.raises(ConfigError):
        as_beta([0.5, 0.5])


def test_neutral_is_the_canonical_skeleton():
    sk = ShapeModel.load().skeleton(NEUTRAL_BETA)
    np.testing.assert_allclose(sk.bone_lengths[1:], BONE_LENGTHS[1:], atol=1e-6)
    np.testing.assert_allclose(sk.offsets, canonical_skeleton().offsets, atol=1e-6)


def test_asset_small_and_accurate_on_heldout():
    assert ASSET.stat().st_size <= 2_000_000
    from morphostyle.motion.body.shape_model import accuracy_report

    rep = accuracy_report()
    assert rep["joint_err_mean_mm"] <= 3.0
    for name in ("height", "chest", "waist", "hip", "arm_length", "leg_length"):
        assert rep[f"{name}_err_mean_cm"] <= 1.0, name
    assert rep["mass_err_mean_kg"] <= 2.0


def test_thousand_bodies_batched_equals_one_by_one():
    """Speed is a benchmark (python -m morphostyle.motion.body.shape_model --report), not a unit test."""
    model = ShapeModel.load()
    batch = np.random.default_rng(1).uniform(size=(1000, 6))
    out = model.evaluate(batch)
    for i in (0, 499, 999):
        one = model.evaluate(batch[i : i + 1])
        for key, value in out.items():
            assert np.allclose(value[i], one[key][0]), key


def test_preset_orderings():
    model = ShapeModel.load()
    names = list(PRESETS)
    m = model.measurements(np.stack([preset(n) for n in names]))
    h = dict(zip(names, m["height"], strict=True))
    mass = dict(zip(names, m["mass"], strict=True))
    assert h["tall"] > h["neutral"] > h["short"] > h["child"]
    assert h["child"] < 1.40 and h["tall"] > 1.85
    assert mass["heavy"] > mass["neutral"] > mass["thin"]
    assert h["man"] > h["woman"]


def test_sampler_realistic_and_seeded():
    a, b = sample_betas(2000, 3), sample_betas(2000, 3)
    np.testing.assert_array_equal(a, b)
    years = age_to_years(a[:, 1])
    assert 0.1 < np.mean(years < 18) < 0.2
    h = ShapeModel.load().measurements(a)["height"]
    adult = years >= 18
    assert 1.55 < np.median(h[adult]) < 1.85
    assert h[adult].std() > 0.04


def test_importing_core_packages_does_not_import_anny():
    code = (
        "import sys, morphostyle.motion, morphostyle.model, morphostyle.motion.body.shape_model, "
        "morphostyle.motion.body.presets\n"
        "import importlib.util\n"
        "for name in ('morphostyle.runtime', 'morphostyle.motion.retarget', 'morphostyle.motion.body.describe'):\n"
        "    if importlib.util.find_spec(name) is not None: __import__(name)\n"
        "from morphostyle.motion.body.shape_model import ShapeModel; ShapeModel.load().evaluate([0.5] * 6)\n"
        "assert 'anny' not in sys.modules, 'anny was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.skipif(not HAS_ANNY, reason="anny is not installed (pip install 'morphostyle[body]')")
def test_against_live_anny_on_fresh_phenotypes():
    os.environ.setdefault("ANNY_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", "..", ".cache", "anny"))
    from morphostyle.motion.body.shape_build import AnnyBodies, raw_bone_lengths

    rng = np.random.default_rng(12345)
    betas = np.concatenate([rng.uniform(size=(4, 6)), sample_betas(4, rng)])
    ev = AnnyBodies().evaluate(betas)
    model = ShapeModel.load()
    np.testing.assert_allclose(model.raw_joints(betas), ev["joints"], atol=1e-4)
    ref_len = raw_bone_lengths(ev["joints"]) * model.calibration
    np.testing.assert_allclose(model.bone_lengths(betas), ref_len, atol=1e-4)
    err = np.abs(model.evaluate(betas)["measurements"] - ev["meas"])
    assert err[:, :6].mean() < 0.01 and err[:, 6].mean() < 2.0
