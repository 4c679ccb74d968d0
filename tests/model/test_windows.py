"""The windowing-and-finishing module on its own: plans emit every row once, in order; the cross-fade
is the identity where windows agree; a clip finished window by window has one continuous root, the
target's exact bones, FK-consistent rotations, and is on the floor."""

from __future__ import annotations

import numpy as np
import pytest

from morphostyle.model.infer import windows as W
from morphostyle.motion import features as F
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.skeleton import bone_lengths_of, canonical_skeleton


@pytest.mark.parametrize("plan", [W.WindowPlan.chunked(32, 196), W.WindowPlan.streaming(20, 8, 196),
                                  W.WindowPlan.streaming(10, 0, 196)])
def test_a_clip_plan_emits_every_row_once_in_order(plan):
    for n in (1, 5, 195, 196, 197, 360, 524, 1000):
        spans = plan.clip_spans(n)
        emitted = np.concatenate([np.arange(s.emit_from, s.emit_to) for s in spans])
        assert np.array_equal(emitted, np.arange(n)), (plan, n)
        assert spans[-1].final and not any(s.final for s in spans[:-1])
        for s in spans:
            assert 0 <= s.start <= s.emit_from and s.emit_to <= s.stop <= n and s.stop - s.start <= plan.chunk


def test_the_cross_fade_is_the_identity_where_windows_agree():
    rows = np.random.default_rng(0).normal(size=(500, F.FEATURE_DIM))
    spans = W.WindowPlan.chunked(32, 196).clip_spans(len(rows))
    stitched = W.stitch(spans, [rows[s.start : s.stop] for s in spans])
    assert np.allclose(stitched, rows, atol=1e-12)


def test_a_clip_finished_window_by_window():
    from tests_helpers import synthetic_walk

    walk = synthetic_walk(400)
    feats = F.extract_features(walk)  # (399, 263)
    skeleton = canonical_skeleton().with_bone_lengths(canonical_skeleton().bone_lengths * 1.2)
    spans = W.WindowPlan.chunked(32, 196).clip_spans(len(feats))
    rows, done = W.finish_clip(spans, [feats[s.start : s.stop] for s in spans], skeleton)
    assert rows.shape == feats.shape and done.positions.shape == walk.shape
    assert np.abs(bone_lengths_of(done.positions) - skeleton.bone_lengths).max() < 1e-9
    assert abs(done.positions[..., 1].min()) < 1e-12
    fk, _ = forward_kinematics(done.rotations, done.root, done.rest.offsets, done.rest.parents)
    assert np.abs(fk - done.positions).max() < 1e-6
    # one root trajectory: block-wise recovery is the whole-clip recovery
    whole = F.recover_all_frames(feats)[:, 0, [0, 2]]
    assert np.abs(done.root[:, [0, 2]] - whole).max() < 1e-9
