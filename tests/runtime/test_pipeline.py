"""Runtime pipeline without sockets: source conversion and resampling, chunk and stream windows,
continuity at chunk boundaries, split invariance, crossfaded parameter changes, heading, rest recovery."""

from __future__ import annotations

import numpy as np
import pytest

from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.resample import Resampler
from morphostyle.protocol.errors import ProtocolError
from morphostyle.protocol.messages import Skeleton, Source, Style, Target, Window
from morphostyle.runtime.banks import BodyBank, StyleBank
from morphostyle.runtime.export import rest_offsets
from morphostyle.runtime.pipeline import CHUNK, Params, StreamPipeline
from morphostyle.runtime.source import SourceConverter, rig_joint_names


@pytest.fixture(scope="module")
def walk():
    from tests_helpers import synthetic_walk

    return synthetic_walk(560).astype(np.float32)  # 28 s at 20 fps


def _params(st, style="proud", body="tall", alpha=0.5):
    ref = StyleBank(st).resolve(Style(kind="preset", name=style))
    bid, b = BodyBank(st).resolve(Target(kind="preset", name=body))
    return Params(ref, bid, b, alpha)


def run(st, pipe, positions, splits, changes=None):
    """Feed positions in windows of the given sizes, run every job as the worker would; blocks."""
    blocks, jobs, first = [], [], 0
    changes = dict(changes or {})

    def do(js):
        for j in js:
            pipe.prepare(j)
            r = j.runs()
            outs = st.stylize_windows([x[0] for x in r], [x[1].style.code() for x in r], [x[1].body.beta for x in r],
                                      [x[1].alpha for x in r], [j.width] * len(r))
            b = pipe.complete(j, outs)
            jobs.append(j)
            if b is not None:
                blocks.append(b)

    sizes = iter(splits)
    while first < len(positions):
        n = next(sizes)
        if first in changes:
            changes.pop(first)(pipe)
        w = Window(stream="s", first_frame=first, positions=positions[first : first + n])
        pipe.check(w)
        do(pipe.feed(w, 0.0))
        first += w.num_frames
    do(pipe.flush(0.0))
    return blocks, jobs


def cat(blocks, name):
    return np.concatenate([getattr(b, name) for b in blocks])


def test_resampler_is_split_invariant_and_maps_source_frames():
    x = np.random.default_rng(0).normal(size=(95, 22, 3))
    whole = Resampler(30.0).push(x)
    r = Resampler(30.0)
    parts = np.concatenate([r.push(x[a:b]) for a, b in ((0, 1), (1, 8), (8, 50), (50, 95))])
    assert np.array_equal(whole, parts) and len(whole) == int(94 / 30 * 20) + 1
    assert np.allclose(whole[2], x[3]) and np.allclose(whole[1], 0.5 * (x[1] + x[2]))
    assert list(r.source_frame(np.arange(4))) == [0, 2, 3, 5]


def test_named_and_declared_rigs_map_and_unknown_rigs_are_refused(shared_data):
    from morphostyle.motion.bvh import read_bvh

    bvh = read_bvh(f"{shared_data}/bandai-namco/dataset-2/data.zip::data/dataset-2_walk_normal_001.bvh")
    glob, _ = bvh.global_positions()
    sk = Skeleton(joint_names=bvh.names, parents=bvh.parents, offsets=bvh.offsets.astype(np.float32))
    declared = SourceConverter(Source(kind="declared", skeleton=sk))
    a = declared.to_canonical(Window(stream="s", first_frame=0, positions=glob[:5].astype(np.float32)))
    names = rig_joint_names("bandai")
    named = SourceConverter(Source(kind="rig", name="bandai"))
    pick = glob[:5, [bvh.names.index(n) for n in names]].astype(np.float32)
    b = named.to_canonical(Window(stream="s", first_frame=0, positions=pick))
    assert a.shape == b.shape == (5, 22, 3) and np.allclose(a, b, atol=1e-5)
    with pytest.raises(ProtocolError, match="unknown_rig"):
        SourceConverter(Source(kind="rig", name="not-a-rig"))
    chain = Skeleton(joint_names=("a", "b", "c"), parents=(-1, 0, 1), offsets=np.ones((3, 3), np.float32))
    with pytest.raises(ProtocolError, match="unknown_rig"):
        SourceConverter(Source(kind="declared", skeleton=chain))
    with pytest.raises(ProtocolError, match="input_mismatch"):
        declared.check(Window(stream="s", first_frame=0, positions=glob[:2, :5].astype(np.float32)))


def test_chunk_mode_windows_are_196_rows_and_continuous_at_every_boundary(st, walk):
    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st))
    blocks, jobs = run(st, pipe, walk, [7] * 200)
    assert all(j.stop - j.start == CHUNK for j in jobs[:-1]) and jobs[-1].final
    idx = cat(blocks, "frame_index")
    assert np.array_equal(idx, np.arange(len(walk)))  # every frame once, in order, the last one too
    root = cat(blocks, "root")
    steps = np.linalg.norm(np.diff(root, axis=0), axis=-1)
    bounds = np.cumsum([len(b.frame_index) for b in blocks])[:-1] - 1  # step from a block's last frame
    assert len(bounds) >= 3
    assert steps[bounds].max() <= np.delete(steps, bounds).max()
    # positions are FK of the rotations on one rest skeleton, which the client recovers exactly
    pos, rot = cat(blocks, "positions"), cat(blocks, "rotations")
    off = rest_offsets(pos, rot)
    fk, _ = forward_kinematics(rot.astype(np.float64), pos[:, 0].astype(np.float64), off, pipe.converter.parents)
    assert np.abs(fk - pos).max() < 1e-4
    assert abs(np.linalg.norm(off, axis=-1)[1:] - _params(st).body.skeleton.bone_lengths[1:]).max() < 1e-4


def test_output_does_not_depend_on_how_the_input_is_split(st, walk):
    outs = []
    for splits in ([1] * 600, [30] * 30, [560]):
        pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st))
        outs.append(cat(run(st, pipe, walk, splits)[0], "positions"))
    assert np.allclose(outs[0], outs[1], atol=1e-5) and np.allclose(outs[0], outs[2], atol=1e-5)


@pytest.mark.parametrize("mode", ["chunk", "stream"])
def test_a_jobs_features_are_its_windows_whatever_was_computed_before(st, walk, mode):
    """Each frame's uniform bones are computed once and kept (``uniform_bones``); a job's features are still
    exactly those of extracting its window with its past context from scratch."""
    from morphostyle.motion import features as F

    kw = {"hop": 3, "lookahead": 2} if mode == "stream" else {}
    from morphostyle.model.infer.windows import still_padded

    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode=mode, **kw)
    positions = still_padded(walk.astype(np.float64), pipe.pad)  # the stream as the pipeline buffers it
    _, jobs = run(st, pipe, walk, [4, 1, 7] * 200)
    assert len(jobs) >= (3 if mode == "chunk" else 100)
    for j in jobs:
        if j.start == j.stop:
            continue
        c = min(j.start, pipe.past_context)
        assert np.array_equal(j.feats, F.extract_features(positions[j.start - c : j.stop + 1])[c:].astype(np.float32))


def test_stream_mode_latency_and_continuity(st, walk):
    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode="stream",
                          hop=20, lookahead=8)
    assert pipe.latency_frames == 28
    blocks, jobs = run(st, pipe, walk[:200], [5] * 40)
    for j in jobs[:-1]:  # each job is planned once its lookahead has arrived, and no earlier
        assert j.stop == j.emit_to + 8 and j.stop - j.start <= CHUNK
    assert np.array_equal(cat(blocks, "frame_index"), np.arange(200))
    root = cat(blocks, "root")
    steps = np.linalg.norm(np.diff(root, axis=0), axis=-1)
    assert steps.max() < 0.2


def test_a_short_stream_window_spans_its_rows_runs_at_its_width_and_is_continuous(st, walk):
    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode="stream",
                          hop=4, lookahead=2, stream_window=64)
    assert pipe.latency_frames == 6
    blocks, jobs = run(st, pipe, walk[:200], [3] * 67)
    full = [j for j in jobs[:-1] if j.start > 0]
    assert full and all(j.stop - j.start == 64 and j.width == 64 and j.stop == j.emit_to + 2 for j in full)
    assert all(j.stop - j.start <= 64 for j in jobs)
    wide = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode="stream",
                          hop=40, lookahead=30, stream_window=64)
    assert wide.plan.chunk == 70  # at least hop + lookahead
    assert np.array_equal(cat(blocks, "frame_index"), np.arange(200))
    steps = np.linalg.norm(np.diff(cat(blocks, "root"), axis=0), axis=-1)
    assert steps.max() < 0.2
    # 196-row windows are other windows, so other rows (the window length is what changed)
    long = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode="stream",
                          hop=4, lookahead=2, stream_window=CHUNK)
    other = cat(run(st, long, walk[:200], [3] * 67)[0], "positions")
    assert not np.allclose(other, cat(blocks, "positions"), atol=1e-4)


@pytest.mark.parametrize("mode", ["chunk", "stream"])
def test_jobs_finished_together_as_the_worker_does_equal_jobs_finished_one_by_one(st, walk, mode):
    """The worker begins every job of a batch (``complete_begin``), finishes their blocks in one call
    (``finish_blocks``) and only then ends them: two streams, several jobs of each per batch, the root
    following the performer (it reads the performer's root for each block's frames), equal to completing
    each job on its own."""
    from morphostyle.model.infer.windows import FinishConfig, finish_blocks

    kw = {"mode": mode, "hop": 4, "lookahead": 2} if mode == "stream" else {}

    def pipes():
        return [StreamPipeline(f"s{i}", SourceConverter(Source(kind="canonical")), 20.0, _params(st, body=b),
                               finish=FinishConfig(root="source"), **kw) for i, b in enumerate(("tall", "child"))]

    alone = [cat(run(st, p, walk, [40] * 14)[0], "positions") for p in pipes()]
    together, out = pipes(), [[], []]

    def batch(jobs):
        for j in jobs:
            j.pipe.prepare(j)
        outs = [st.stylize_windows([x[0] for x in j.runs()], [x[1].style.code() for x in j.runs()],
                                   [x[1].body.beta for x in j.runs()], [x[1].alpha for x in j.runs()],
                                   [j.width] * len(j.runs())) for j in jobs]
        begun = [(j, j.pipe.complete_begin(j, o)) for j, o in zip(jobs, outs, strict=True)]
        done = iter(finish_blocks([b for _, b in begun if b is not None]))
        for j, b in begun:
            if b is not None:
                blk = j.pipe.complete_end(j, next(done))
                if blk is not None:  # (None: the stream's still padding only)
                    out[together.index(j.pipe)].append(blk)

    for first in range(0, len(walk), 40):
        jobs = []
        for p in together:
            w = Window(stream=p.stream, first_frame=first, positions=walk[first : first + 40])
            p.check(w)
            jobs += p.feed(w, 0.0)
        assert mode == "chunk" or len([j for j in jobs if j.pipe is together[0]]) > 1
        batch(jobs)
    batch([j for p in together for j in p.flush(0.0)])
    for a, blocks in zip(alone, out, strict=True):
        assert np.allclose(a, cat(blocks, "positions"), atol=1e-9)


def test_heading_and_positions_follow_the_input_through_an_identity_model(st, walk):
    """With the model replaced by the identity (outputs = content features) the stream reproduces its
    input: the root path, and a heading that turns with the body's facing."""
    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st, body="neutral"))
    blocks = []
    for i in range(0, 400, 40):
        w = Window(stream="s", first_frame=i, positions=walk[i : i + 40])
        pipe.check(w)
        for j in pipe.feed(w, 0.0) + (pipe.flush(0.0) if i + 40 >= 400 else []):
            pipe.prepare(j)
            blocks.append(pipe.complete(j, [np.asarray(j.feats, np.float64)] * len(j.runs())))
    pos, heading = cat(blocks, "positions"), cat(blocks, "heading")
    truth = walk[:400].astype(np.float64)
    travel = np.linalg.norm(truth[-1, 0, [0, 2]] - truth[0, 0, [0, 2]])
    got = np.linalg.norm(pos[-1, 0, [0, 2]] - pos[0, 0, [0, 2]])
    assert abs(got - travel) / travel < 0.1  # same distance covered (up to the uniform skeleton's scaling)
    across = (pos[:, 1] - pos[:, 2]) + (pos[:, 16] - pos[:, 17])  # right-to-left vector
    fwd = np.cross(across, np.array([0.0, 1.0, 0.0]))  # left x up = forward
    body = np.unwrap(np.arctan2(fwd[:, 0], fwd[:, 2]))
    err = np.angle(np.exp(1j * (body - heading)))
    assert np.unwrap(heading)[-1] - np.unwrap(heading)[0] > 2.0  # the walk turns by 0.2 rad/s for 20 s
    assert np.abs(err - np.median(err)).max() < 0.3 and abs(np.median(err)) < 0.3


def test_set_style_applies_from_the_next_window_and_crossfades(st, walk):
    base = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st))
    plain = cat(run(st, base, walk, [20] * 30)[0], "positions")
    new_style = StyleBank(st).resolve(Style(kind="preset", name="elderly"))
    effective = []

    def change(p):
        effective.append(p.change(style=new_style, crossfade=40))

    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st))
    blocks, jobs = run(st, pipe, walk, [20] * 30, changes={200: change})
    out = cat(blocks, "positions")
    eff = effective[0]
    # 200 frames had arrived (after the still lead of ``pipe.lead`` frames): window 0 was planned, window 1 (rows
    # 164..360 of the padded stream) is next, and its first row is the stream's frame 164 - lead
    assert eff == CHUNK - 32 - pipe.lead
    assert np.allclose(out[:eff], plain[:eff], atol=1e-5)  # nothing before the effective frame changes
    assert np.abs(out[eff + 60 :] - plain[eff + 60 :]).max() > 1e-3  # the new style is in use after the fade
    faded = [j for j in jobs if j.weights is not None]
    assert faded and faded[0].start == eff + pipe.lead
    steps = np.linalg.norm(np.diff(cat(blocks, "root"), axis=0), axis=-1)
    assert steps[eff - 1 : eff + 41].max() <= steps.max()


def test_set_body_changes_bone_lengths_through_a_crossfade_and_set_alpha_zero_is_reconstruction(st, walk):
    from morphostyle.motion.skeleton import bone_lengths_of

    child = BodyBank(st).resolve(Target(kind="preset", name="child"))
    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st, body="tall"))
    effective = []
    blocks, _ = run(st, pipe, walk, [20] * 30, changes={200: lambda p: effective.append(
        p.change(body=child, crossfade=30))})
    lengths = bone_lengths_of(cat(blocks, "positions").astype(np.float64))  # (T, 22)
    eff = effective[0]
    tall = _params(st, body="tall").body.skeleton.bone_lengths
    assert np.abs(lengths[:eff] - tall).max() < 1e-4
    assert np.abs(lengths[eff + 31 :] - child[1].skeleton.bone_lengths).max() < 1e-4
    mid = lengths[eff + 15, 4]  # the thigh half way through the fade lies between the two bodies
    assert min(tall[4], child[1].skeleton.bone_lengths[4]) < mid < max(tall[4], child[1].skeleton.bone_lengths[4])

    zero = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st, alpha=1.0))
    a0 = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st, alpha=0.0))
    changed = cat(run(st, zero, walk[:300], [30] * 10, changes={0: lambda p: p.change(alpha=0.0, crossfade=0)})[0],
                  "positions")
    assert np.allclose(changed, cat(run(st, a0, walk[:300], [30] * 10)[0], "positions"), atol=1e-5)


def test_the_last_frame_goes_out_even_when_every_row_already_did(st, walk):
    # stream mode without lookahead, 201 frames: the jobs emit rows 0..199, the flush sends frame 200 alone
    from morphostyle.model.infer.windows import FinishConfig

    # (unpadded, as a features stream is: a padded stream's last frame has rows after it)
    pipe = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode="stream",
                          hop=10, lookahead=0, finish=FinishConfig(still_pad=0))
    blocks, jobs = run(st, pipe, walk[:201], [10] * 21)
    assert jobs[-1].final and jobs[-1].start == jobs[-1].stop == 200
    assert np.array_equal(cat(blocks, "frame_index"), np.arange(201)) and blocks[-1].final
    root = cat(blocks, "root")
    steps = np.linalg.norm(np.diff(root, axis=0), axis=-1)
    assert steps[-1] <= 2 * steps[:-1].max()


@pytest.mark.parametrize(("mode", "kw"), [("chunk", {}), ("stream", {"hop": 2, "lookahead": 2}),
                                          ("stream", {"hop": 10, "lookahead": 10})])
def test_a_padded_stream_sends_its_own_frames_as_an_unpadded_stream_of_the_padded_clip_would(st, walk, mode, kw):
    """``still_pad``: the pipeline holds the first frame for ``pad`` frames before a positions stream and the last
    for ``pad`` frames after it. It sends exactly the stream's frames (0..T-1, the last one final, no empty block);
    every window it runs sees what an unpadded pipeline's window over the padded clip sees, and windows that would
    emit padding only are not run. In chunk mode (hop > pad: no window skipped) its frames are the unpadded
    pipeline's frames of the padded clip, cut to the stream's own."""
    from morphostyle.model.infer.windows import FinishConfig, still_padded

    clip = walk[:250]
    pad = FinishConfig().still_pad
    assert pad > 0  # the default pads
    padded = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode=mode, **kw)
    blocks, jobs = run(st, padded, clip, [7] * 40)
    assert all(len(b.frame_index) for b in blocks) and blocks[-1].final and not any(b.final for b in blocks[:-1])
    assert np.array_equal(cat(blocks, "frame_index"), np.arange(len(clip)))
    plain = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode=mode,
                           finish=FinishConfig(still_pad=0), **kw)
    long = still_padded(clip.astype(np.float64), pad).astype(np.float32)
    ref, ref_jobs = run(st, plain, long, [7] * 60)
    by_index = {j.index: j for j in ref_jobs}
    skipped = pad // padded.hop
    assert jobs[0].index == skipped and jobs[0].emit_to > pad  # the first window run emits stream frames
    for j in jobs:  # the same windows, over the same rows, with the same features (the padding as context)
        r = by_index[j.index]
        assert (j.start, j.stop, j.emit_from) == (r.start, r.stop, r.emit_from)
        if j.start < j.stop and not j.final:
            assert np.array_equal(j.feats, r.feats)
    assert padded.flush(0.0) == []  # a second flush plans nothing
    early = StreamPipeline("s", SourceConverter(Source(kind="canonical")), 20.0, _params(st), mode=mode, **kw)
    assert early.change(style=StyleBank(st).resolve(Style(kind="preset", name="elderly")), crossfade=32) == 0
    w = Window(stream="s", first_frame=0, positions=clip[:3])
    early.check(w)
    early.feed(w, 0.0)
    assert early.fade is not None and early.fade.start == early.lead  # the fade begins at the stream's first frame
    if skipped == 0:
        for name in ("positions", "rotations", "root"):
            np.testing.assert_allclose(cat(blocks, name), cat(ref, name)[pad : pad + len(clip)], atol=1e-5)
