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


def test_many_streams_finished_together_equal_each_alone_and_a_broken_one_fails_alone():
    """``finish_blocks`` (the worker finishes a batch's blocks in one call) equals finishing each stream
    on its own, block after block: other bodies, configs without foot locking or toe levelling, the
    performer's root, two blocks of one stream in one call; a stream whose rows are not finite fails
    alone (its later block too) and leaves the others' state and frames as they would be without it."""
    from tests_helpers import synthetic_walk

    sk = canonical_skeleton()
    walk = synthetic_walk(200)
    other = synthetic_walk(200, speed=0.9, turn=-0.3)
    other[:, [13, 14, 16, 17, 18, 19, 20, 21]] += [0.0, 0.05, 0.0]  # shoulders raised: another branch fit at spine3
    motions = [F.extract_features(w) for w in (walk, other, walk, other)]  # (199, 263) each
    ref = walk[:, 0]  # (200, 3) a performer's root
    lanky = sk.bone_lengths * np.where(np.arange(22) % 3 == 0, 1.4, 0.8)  # other proportions, not one scale
    headless = sk.bone_lengths.copy()
    headless[15] = 0.0  # a zero-length head bone: its own group (which bones have a direction differs)
    setups = [(sk, W.FinishConfig(), None), (sk.with_bone_lengths(lanky), W.FinishConfig(), None),
              (sk.with_bone_lengths(sk.bone_lengths * 0.7), W.FinishConfig(foot_lock=False, level_toes=False), None),
              (sk.with_bone_lengths(headless), W.FinishConfig(root="source"), ref)]
    blocks = [(0, 40), (40, 44), (44, 48), (48, 90)]  # (first row, end row) of each block

    def args(k, a, b, final=False):
        skel = setups[k][0]
        r = None if setups[k][2] is None else setups[k][2][a:]
        return motions[k][a:b], np.broadcast_to(skel.bone_lengths, (b - a, 22)).copy(), skel, final, r

    alone, rests = [], []
    for k, (_, cfg, _) in enumerate(setups):
        fin = W.Finisher(cfg)
        alone.append([fin.block(*args(k, a, b)) for a, b in blocks])
        rests.append(W.unit_directions(fin.rest_dirs))
    assert np.abs(rests[0] - rests[1]).max() > 1e-3  # the streams' rests really differ (a shared rest would show)
    fins = [W.Finisher(cfg) for _, cfg, _ in setups]
    broken = W.Finisher(W.FinishConfig())
    bad = motions[0][:48].copy()
    bad[20:, 5] = np.nan
    got = [[] for _ in setups]
    for j in (0, 2):  # two calls of two blocks per stream each, the broken stream in the middle
        pend, owner = [], []
        for k in range(len(setups)):
            for a, b in blocks[j : j + 2]:
                pend.append(fins[k].prepare(*args(k, a, b)))
                owner.append(k)
            if k == 1:
                for a, b in blocks[j : j + 2]:
                    if b <= len(bad):
                        pend.append(broken.prepare(bad[a:b], np.broadcast_to(sk.bone_lengths, (b - a, 22)).copy(), sk,
                                                   False))
                        owner.append(-1)
        res = W.finish_blocks(pend, return_exceptions=True)
        for k, r in zip(owner, res, strict=True):
            if k < 0:  # rows 20.. are NaN: its first block fails, and every later one with it
                assert isinstance(r, W.FinishError)
            else:
                got[k].append(r)
    for k in range(len(setups)):
        for one, many in zip(alone[k], got[k], strict=True):
            for f in ("positions", "rotations", "root", "half_yaw"):
                assert np.allclose(getattr(one, f), getattr(many, f), atol=1e-12, rtol=0), (k, f)
    with pytest.raises(W.FinishError):
        W.finish_blocks([W.Finisher().prepare(bad[20:40], np.broadcast_to(sk.bone_lengths, (20, 22)).copy(), sk,
                                              False)])


def test_the_stillness_filter_reads_the_source_rows_block_by_block_as_in_one_call():
    """With the input's rows (``source``) a clip finished in smaller blocks, its last frame from ``last_frame``, equals
    the clip finished in two; the filter holds a still performer's avatar still (a decoder's jitter on a
    standing pose goes) and leaves a walking one as it was; rows and source must match."""
    from tests_helpers import synthetic_walk

    sk = canonical_skeleton()
    rng = np.random.default_rng(3)
    walk = synthetic_walk(160)
    stand = np.repeat(walk[:1], 160, axis=0)  # (160, 22, 3) the performer stands
    for motion in (walk, stand):
        src = F.extract_features(motion)  # (159, 263) the performer's rows
        rows = F.extract_features(motion + rng.normal(0.0, 0.003, motion.shape))  # a decoder's: 3 mm of jitter
        cfg = W.FinishConfig(root="source")
        ref = motion[:, 0]
        lengths = np.broadcast_to(sk.bone_lengths, (len(rows), 22))
        def run(config, cuts, last, rows=rows, lengths=lengths, ref=ref, src=src):  # the floor and the rest come
            fin = W.Finisher(config)  # from the first block: every run's is (0, 50)
            out = [fin.block(rows[a:b], lengths[a:b], sk, b == len(rows) and not last, ref[a:], src[a:b])
                   for a, b in cuts]
            if last:
                out.append(fin.last_frame(sk, ref[len(rows):]))
            return np.concatenate([o.positions for o in out])

        whole = run(cfg, ((0, 50), (50, 159)), False)  # (160, 22, 3)
        got = run(cfg, ((0, 50), (50, 51), (51, 120), (120, 159)), True)
        assert got.shape == whole.shape and np.allclose(got, whole, atol=1e-9, rtol=0)
        raw = run(W.FinishConfig(root="source", still=False), ((0, 50), (50, 159)), False)
        acc = [float(np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).mean()) for p in (whole, raw)]
        if motion is stand:
            assert acc[0] < 0.5 * acc[1]  # the jitter of a held pose goes
        else:
            assert np.abs(whole - raw).mean() < 0.01  # a walk keeps its motion
    with pytest.raises(ValueError, match="do not match"):
        W.Finisher(cfg).block(rows, lengths, sk, True, ref, src[:-1])
