"""Clip cache: deterministic stratified splits by take, a real build from a handful of clips,
incremental rebuilds, Mean/Std from train only, and clear errors for a bad cache or root."""

import json
import shutil
from collections import Counter

import numpy as np
import pytest

from morphostyle.errors import DataError
from morphostyle.motion.data import dataset as D
from morphostyle.motion.features import compute_mean_std, recover_from_ric


def _specs():
    specs = []
    for style in ("normal", "elderly", "active"):
        for take in range(1, 21):  # a big group (dataset-2 like)
            specs.append(D.ClipSpec(f"bandai-2/walk_{style}_{take:03d}", "bandai-2", "a.zip", "m",
                                    f"walk_{style}_{take}", "walk", style))
        for content in ("bow", "bye", "guide", "respond", "kick", "punch", "call", "slash", "dash", "run"):
            specs.append(D.ClipSpec(f"bandai-1/{content}_{style}_001", "bandai-1", "b.zip", "m",
                                    f"{content}_{style}_001", content, style))
    return specs


def test_splits_are_deterministic_stratified_and_disjoint():
    specs = _specs()
    a, b = D.assign_splits(specs), D.assign_splits(list(reversed(specs)))
    assert a == b
    assert set(a) == {s.clip_id for s in specs}
    per_group = Counter((s.dataset, s.content, s.style, a[s.clip_id]) for s in specs if s.dataset == "bandai-2")
    for style in ("normal", "elderly", "active"):
        assert per_group[("bandai-2", "walk", style, "test")] == 2
        assert per_group[("bandai-2", "walk", style, "val")] == 2
        assert per_group[("bandai-2", "walk", style, "train")] == 16
    pooled = Counter((s.style, a[s.clip_id]) for s in specs if s.dataset == "bandai-1")
    for style in ("normal", "elderly", "active"):  # single takes pooled per style: each style has test clips
        assert pooled[(style, "test")] >= 1 and pooled[(style, "val")] >= 1


def test_missing_root_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        D.discover(tmp_path / "nope")
    with pytest.raises(DataError, match="no dataset archive"):
        D.discover(tmp_path)
    with pytest.raises(DataError, match="not a clip cache"):
        D.ClipCache(tmp_path)


@pytest.fixture(scope="module")
def small_cache(shared_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("cache")
    report = D.build_cache(shared_data, out, jobs=1, limit_per_dataset=3, progress=False)
    return out, report


def test_build_from_real_clips(small_cache):
    out, report = small_cache
    assert report.converted == report.total == 9, report.failures
    cache = D.ClipCache(out)
    assert {c["dataset"] for c in cache.clips} == {"bandai-1", "bandai-2", "cmu"}
    for clip in cache.clips:
        arrays = cache.load(clip["clip_id"])
        joints, feats = arrays["joints"], arrays["features"]
        assert joints.shape == (clip["frames"], 22, 3) and feats.shape == (clip["frames"] - 1, 263)
        assert np.abs(recover_from_ric(feats.astype(np.float64)) - joints[:-1]).max() < 1e-4
        # On the canonical skeleton the head stands about 1.6 m above the lower foot (per-frame median).
        height = np.median(joints[:, 15, 1] - joints[:, [10, 11], 1].min(axis=1))
        assert 1.2 < height < 1.8, (clip["clip_id"], height)
        assert clip["captions"] and clip["split"] in D.SPLITS
        if clip["dataset"] != "cmu":
            assert clip["content"] and clip["style"]
    mean, std = cache.stats()
    train = [cache.load(c["clip_id"])["features"] for c in cache.split("train")]
    ref_mean, ref_std = compute_mean_std(train)
    assert np.allclose(mean, ref_mean) and np.allclose(std, ref_std)
    summary = cache.summary()
    assert "split" in summary and "style" in summary


def test_rebuild_is_a_no_op_and_changes_are_picked_up(small_cache, shared_data):
    out, _ = small_cache
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    again = D.build_cache(shared_data, out, jobs=1, limit_per_dataset=3, progress=False)
    assert again.up_to_date and again.converted == 0
    assert before == {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    # Forget one clip's fingerprint: exactly that clip is converted again.
    index = json.loads((out / "index.json").read_text())
    index["clips"][0]["fingerprint"] = "stale"
    (out / "index.json").write_text(json.dumps(index))
    third = D.build_cache(shared_data, out, jobs=1, limit_per_dataset=3, progress=False)
    assert third.converted == 1 and third.reused == 8


def test_corrupt_clip_file_is_reported_not_lost(small_cache, tmp_path):
    out, _ = small_cache
    copy = tmp_path / "c"
    shutil.copytree(out, copy)
    (copy / "index.json").write_text("{broken")
    with pytest.raises(DataError, match="corrupt index"):
        D.ClipCache(copy)
