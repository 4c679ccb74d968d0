"""Retargeting onto bodies: bone lengths, feet on the floor, skating, 263 features (real walks)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from morphostyle.motion.body.presets import preset
from morphostyle.motion.body.shape_model import ShapeModel
from morphostyle.motion.retarget import (
    FOOT_JOINTS,
    RetargetConfig,
    foot_skate,
    planted,
    retarget,
    retarget_features,
    shape_pair,
)
from morphostyle.motion.skeleton import bone_lengths_of

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
HML = DATA / "humanml3d-sample"
BANDAI_WALK = DATA / "bandai-namco" / "dataset-2" / "data.zip"
needs_hml = pytest.mark.skipif(not HML.exists(), reason=f"HumanML3D sample not found at {HML}")


def _walk() -> np.ndarray:
    if not BANDAI_WALK.exists():
        pytest.skip(f"Bandai Namco dataset 2 not found at {BANDAI_WALK}")
    from morphostyle.motion.convert import load_canonical

    return load_canonical(f"{BANDAI_WALK}::data/dataset-2_walk_normal_001.bvh").positions


@pytest.mark.parametrize("body", ["tall", "short", "child"])
def test_walk_retarget_bars(body):
    src = _walk()
    cfg = RetargetConfig()
    out = retarget(src, body, config=cfg)
    target_len = ShapeModel.load().bone_lengths(preset(body))[0]
    # bone lengths equal the target's within 1 mm in every frame
    assert np.abs(bone_lengths_of(out.positions)[:, 1:] - target_len[1:]).max() < 1e-3
    contacts = planted(src, cfg)
    assert contacts.mean() > 0.3  # a walk has planted feet
    # feet on the floor at contacts: planted joints at s x their source height (within 1 cm)
    got = out.positions[:, list(FOOT_JOINTS), 1][contacts]
    want = out.scale * src[:, list(FOOT_JOINTS), 1][contacts]
    assert np.abs(got - want).max() < 0.01
    assert out.positions[:, list(FOOT_JOINTS), 1].min() > -0.005
    # skating no worse than the source's (scaled) plus the documented tolerance
    assert foot_skate(out.positions, contacts) <= out.scale * foot_skate(src, contacts) + cfg.skate_tolerance
    # without pinning the tall/short walk would skate more: the pinning is doing something
    if body != "neutral":
        free = retarget(src, body, config=RetargetConfig(pin_feet=False))
        assert np.abs(free.positions - out.positions).max() > 1e-3


def test_neutral_is_identity_on_canonical_motion():
    src = _walk()
    out = retarget(src, "neutral")
    np.testing.assert_allclose(out.positions, src, atol=1e-5)


@needs_hml
def test_features_retarget_keeps_rows_lengths_and_contacts():
    from morphostyle.motion.features import CONTACTS, recover_from_ric

    feats = np.load(HML / "new_joint_vecs" / "012314.npy")
    same = retarget_features(feats, "neutral")
    assert same.shape == feats.shape
    assert np.abs(same[:-20] - feats[:-20]).max() < 5e-3  # the tail differs by the heading smoothing
    kid = retarget_features(feats, "child")
    pos = np.asarray(recover_from_ric(kid))
    target_len = ShapeModel.load().bone_lengths(preset("child"))[0]
    assert np.abs(bone_lengths_of(pos)[:, 1:] - target_len[1:]).max() < 1e-3
    np.testing.assert_array_equal(kid[:, CONTACTS], feats[:, CONTACTS])
    assert pos[:, 0, 1].mean() < np.asarray(recover_from_ric(feats))[:, 0, 1].mean() * 0.85


def test_shape_pair_and_bad_input():
    src = _walk()[:40]
    a, b = shape_pair(src, "tall")
    assert a.shape == b.shape == src.shape
    assert b[:, 15, 1].mean() > a[:, 15, 1].mean()
    from morphostyle.errors import DataError

    with pytest.raises(DataError):
        retarget(np.zeros((5, 21, 3)), "tall")
    bad = src.copy()
    bad[3, 4, 0] = np.nan
    with pytest.raises(DataError):
        retarget(bad, "tall")
