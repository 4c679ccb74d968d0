"""Stylizer (inference API) on an untrained generator of the shipped interface: windows, one
forward pass for many requests, alpha = 0 is the plain reconstruction, continuity, exact bones."""

import numpy as np
import pytest
import torch

from morphostyle.errors import ConfigError, DataError
from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig
from morphostyle.motion.kinematics import forward_kinematics
from morphostyle.motion.skeleton import bone_lengths_of


@pytest.fixture(scope="module")
def walk():
    """A long synthetic walk on the canonical skeleton (400 frames)."""
    from tests_helpers import synthetic_walk

    return synthetic_walk(400)


def test_windows_cover_every_row_with_the_configured_overlap(st):
    for n in (5, 196, 197, 400, 1000):
        spans = st.windows(n)
        covered = np.zeros(n, int)
        for a, b in spans:
            assert b - a <= st.config.chunk
            covered[a:b] += 1
        assert (covered >= 1).all() and spans[0][0] == 0 and spans[-1][1] == n
        for (_a0, b0), (a1, _) in zip(spans[:-1], spans[1:], strict=True):
            assert b0 - a1 >= st.config.overlap


def test_alpha_zero_is_the_plain_reconstruction(st, walk):
    feats = st.features_of(walk[:197])  # (196, 263)
    beta = st.body("tall").beta
    out = st.stylize_windows([feats], [st.style_code("proud")], [beta], [0.0])[0]
    plain = st.model.reconstruct(st.normalize(feats)[None], torch.tensor(beta, dtype=torch.float32)[None])
    assert np.array_equal(out, st.denormalize(plain)[0])


def test_batched_equals_unbatched(st, walk):
    feats = st.features_of(walk)
    wins = [feats[0:196], feats[100:296], feats[200:296]]
    styles = [st.style_code(s) for s in ("elderly", "proud", "exhausted")]
    betas = [st.body(b).beta for b in ("child", "tall", "neutral")]
    alphas = [0.5, 1.0, 1.5]
    together = st.stylize_windows(wins, styles, betas, alphas)
    for i in range(3):
        alone = st.stylize_windows([wins[i]], [styles[i]], [betas[i]], [alphas[i]])[0]
        assert np.allclose(together[i], alone, atol=1e-5)


def test_windows_of_other_widths_batched_equal_unbatched_and_run_at_their_width(st, walk):
    feats = st.features_of(walk)
    wins = [feats[0:196], feats[100:164], feats[200:250], feats[10:206]]
    widths = [196, 64, 64, 64]  # the last is longer than its width: it runs at its own length
    styles = [st.style_code(s) for s in ("elderly", "proud", "exhausted", "proud")]
    betas = [st.body(b).beta for b in ("child", "tall", "neutral", "tall")]
    alphas = [0.5, 1.0, 1.5, 1.0]
    together = st.stylize_windows(wins, styles, betas, alphas, widths)
    for i in range(4):
        alone = st.stylize_windows([wins[i]], [styles[i]], [betas[i]], [alphas[i]], [widths[i]])[0]
        assert alone.shape == wins[i].shape and np.allclose(together[i], alone, atol=1e-5)
    # a 64-row window at width 64 is the forward pass of exactly those rows (no edge padding) ...
    x = st.normalize(wins[1])[None]
    exact = st.model.stylize(x, styles[1][None], torch.tensor(betas[1], dtype=torch.float32)[None],
                             torch.tensor([[[1.0]]]))[0]
    assert np.allclose(together[1], st.denormalize(exact)[0], atol=1e-5)
    # ... and not the same as the window padded to the chunk (the default width)
    assert not np.allclose(together[1], st.stylize_windows([wins[1]], [styles[1]], [betas[1]], [1.0])[0], atol=1e-4)
    with pytest.raises(ConfigError, match="width"):
        st.stylize_windows(wins, styles, betas, alphas, widths[:2])


def test_batches_run_at_few_shapes_and_padding_changes_no_result(st, walk):
    from dataclasses import replace

    from morphostyle.model.infer.stylizer import Stylizer, batch_bucket

    assert [batch_bucket(n) for n in (1, 2, 3, 4, 5, 8, 9, 31, 32)] == [1, 2, 3, 4, 8, 8, 12, 32, 32]
    assert len({batch_bucket(n) for n in range(1, 33)}) == 11
    feats = st.features_of(walk)
    wins = [feats[a : a + 196] for a in (0, 20, 40, 60, 80)]  # 5 windows: padded to 8
    styles = [st.style_code("elderly")] * 5
    betas = [st.body("child").beta] * 5
    plain = Stylizer(st.model, st.presets, st.checkpoint_id, replace(st.config, batch_buckets=False))
    padded = st.stylize_windows(wins, styles, betas, [1.0] * 5)
    exact = plain.stylize_windows(wins, styles, betas, [1.0] * 5)
    assert len(padded) == 5 and all(np.allclose(a, b, atol=1e-5) for a, b in zip(padded, exact, strict=True))


def test_long_clip_is_continuous_with_exact_bones_and_rotations(st, walk):
    out = st.stylize(walk, "elderly", "child", 1.0)
    assert out.joints.shape == walk.shape and np.isfinite(out.joints).all()
    assert np.abs(bone_lengths_of(out.joints) - out.body.skeleton.bone_lengths).max() < 1e-9
    assert abs(out.joints[..., 1].min()) < 1e-12
    steps = np.linalg.norm(np.diff(out.joints[:, 0, [0, 2]], axis=0), axis=-1)
    boundaries = [a for a, _ in st.windows(len(walk) - 1)[1:]]
    inside = np.delete(steps, boundaries)
    assert steps[boundaries].max() <= inside.max() + 1e-9
    pos, _ = forward_kinematics(out.rotations, out.joints[:, 0], out.rest.offsets, out.rest.parents)
    assert np.abs(pos - out.joints).max() < 1e-6


def test_style_codes_are_cached_per_reference_and_caption(st, walk):
    before = st.cache_stats()["style_misses"]
    a = st.style_code(walk[:120])
    b = st.style_code(walk[:120])
    assert torch.equal(a, b) and st.cache_stats()["style_misses"] == before + 1
    st.style_code(walk[:121])
    assert st.cache_stats()["style_misses"] == before + 2


def test_bad_arguments_give_clear_errors(st, walk):
    with pytest.raises(ConfigError, match="unknown style preset"):
        st.stylize(walk, "sassy")
    with pytest.raises(ConfigError, match="alpha"):
        st.stylize(walk, "proud", alpha=3.0)
    with pytest.raises(DataError, match="joint positions"):
        st.stylize(walk[:, :10], "proud")
    bad = walk.copy()
    bad[3, 4, 1] = np.nan
    with pytest.raises(DataError, match="NaN"):
        st.stylize(bad, "proud")
    with pytest.raises(ConfigError, match="multiples"):
        Stylizer.untrained(config=StylizerConfig(chunk=50))


def test_text_bodies_resolve_through_s2fm(st):
    body = st.body("a 190 cm tall heavy man")
    assert body.skeleton.bone_lengths.sum() > st.body("neutral").skeleton.bone_lengths.sum()


def test_mean_std_come_from_the_backbone_and_a_mismatching_presets_file_is_refused(tmp_path):
    """A style-branch folder (style + presets) on the shipped backbone: presets without Mean/Std load
    (the backbone's buffers are used), presets made under another normalisation are a DataError."""
    import shutil

    from safetensors.numpy import load_file, save_file

    from morphostyle.model.checkpoint import WEIGHTS_DIR

    arrays = load_file(str(WEIGHTS_DIR / "presets.safetensors"))
    bare = {k: v for k, v in arrays.items() if not k.startswith("__")}
    for name, content in (("bare", bare), ("other", {**arrays, "__std__": arrays["__std__"] * 1.01})):
        folder = tmp_path / name
        folder.mkdir()
        shutil.copy(WEIGHTS_DIR / "style.safetensors", folder / "style.safetensors")
        save_file(content, str(folder / "presets.safetensors"))
    st = Stylizer.load(tmp_path / "bare", StylizerConfig(device="cpu"))
    assert np.array_equal(st.mean.numpy(), arrays["__mean__"]) and np.array_equal(st.std.numpy(), arrays["__std__"])
    assert st.mean is st.model.backbone.feat_mean  # one source: normalize() reads the backbone's buffer
    with pytest.raises(DataError, match="another normalisation"):
        Stylizer.load(tmp_path / "other", StylizerConfig(device="cpu"))


def test_one_bounded_cache_per_kind():
    from morphostyle.motion.skeleton import Skeleton, canonical_skeleton

    st = Stylizer.untrained(seed=0, config=StylizerConfig(body_cache=2))
    for spec in ("tall", "child", "tall", "neutral", "child"):
        st.body(spec)
    assert len(st.bodies) == 2 and st.cache_stats()["body_hits"] == 1  # the second "tall" only
    sk = canonical_skeleton()
    a = st.body(Skeleton(sk.names, sk.parents, sk.offsets * 1.1))  # a target skeleton is a body spec too
    assert st.body(Skeleton(sk.names, sk.parents, sk.offsets * 1.1)) is a and a.label == "skeleton"
    assert np.allclose(a.skeleton.bone_lengths, sk.bone_lengths * 1.1)


def test_bf16_precision_is_close_to_fp32_and_says_so():
    """``StylizerConfig(precision="bf16")`` runs the forward pass under bfloat16 autocast: outputs close to
    fp32's (not equal), its checkpoint id says bf16 (sessions and welcome tell what computed), and an unknown
    precision is refused."""
    fp = Stylizer.untrained(config=StylizerConfig(device="cpu"))
    bf = Stylizer.untrained(config=StylizerConfig(device="cpu", precision="bf16"))
    rng = np.random.default_rng(0)
    wins = [rng.normal(0, 1, (196, 263)).astype(np.float32) * fp.std.numpy() + fp.mean.numpy() for _ in range(3)]
    args = ([fp.presets["elderly"]] * 3, [fp.body("tall").beta] * 3, [1.0] * 3)
    a, b = fp.stylize_windows(wins, *args), bf.stylize_windows(wins, *args)
    diff = [float(np.abs((x - y) / fp.std.numpy()).mean()) for x, y in zip(a, b, strict=True)]
    assert all(0 < d < 0.05 for d in diff), diff
    assert bf.checkpoint_id == fp.checkpoint_id + "+bf16" and all(o.dtype == np.float32 for o in b)
    with pytest.raises(ConfigError, match="precision"):
        Stylizer.untrained(config=StylizerConfig(device="cpu", precision="int4"))
