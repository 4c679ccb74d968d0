"""The generator and its parts on tiny shapes: shapes and dtypes for both configurations, alpha = 0
exactness, the null style token, routing, batched == unbatched, the frozen-weight training step,
seeded determinism and the causal padding variant."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from morphostyle.errors import DataError
from morphostyle.model.config import PAPER, SMALL, BackboneConfig, StyleEncoderConfig
from morphostyle.model.nets.backbone import Backbone
from morphostyle.model.nets.classifiers import ConvAttentionClassifier, TransformerClassifier
from morphostyle.model.nets.generator import MorphoStyle
from morphostyle.model.nets.routing import JointRouter, joint_channel_table, joint_masks
from morphostyle.model.seeding import seeded
from morphostyle.model.train.style_step import StyleBatch, StyleTrainer
from morphostyle.motion.skeleton import BONE_LENGTHS

T = 32  # short windows: a multiple of 4 (and of the style encoder's 8)


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def small() -> MorphoStyle:
    return MorphoStyle(SMALL).eval()


def _inputs(b: int, t: int = T, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(b, t, 263, generator=g), torch.randn(b, t, 263, generator=g),
            F.normalize(torch.randn(b, 384, generator=g), dim=-1), torch.rand(b, 6, generator=g))


@pytest.mark.parametrize("name", ["small", "paper"])
def test_shapes_and_dtypes(name, small):
    cfg = SMALL if name == "small" else PAPER
    model = small if name == "small" else MorphoStyle(PAPER).eval()
    b = 2 if name == "small" else 1
    t = T if name == "small" else 16
    x_c, x_s, cap, beta = _inputs(b, t)
    with torch.no_grad():
        sc = model.encode_style(x_s, cap)
        x_hat, c_prime, gate = model.stylize(x_c, sc, beta, 1.0)
        plain, idx = model.backbone(x_c, beta)
    w, s = cfg.backbone.width, cfg.style_dim
    assert sc.s.shape == (b, s) and sc.s_g.shape == (b, s) and sc.s_j.shape == (b, cfg.routing.joint_dim)
    assert sc.joints.shape == (b, cfg.routing.k) and sc.scores.shape == (b, 22)
    assert x_hat.shape == (b, t, 263) and x_hat.dtype == torch.float32
    assert c_prime.shape == (b, t // 4, w) and gate.shape == (b, t // 4, 1)
    assert bool((gate > 0).all() and (gate < 1).all())
    assert idx.shape == (b, t // 4) and idx.dtype == torch.int64 and int(idx.max()) < math.prod(cfg.backbone.fsq.levels)
    assert plain.shape == (b, t, 263)
    # decoder input is [code; phi(beta)]: W + 32 channels (544 for the paper configuration)
    assert model.backbone.decoder.net[0].in_channels == w + 32
    if name == "paper":
        assert model.backbone.decoder.net[0].in_channels == 544
        assert model.style.mpsm.gate_net[0].in_channels == 768
    # aux models
    z = model.alignment.encode_motion(x_c)
    assert z.shape == (b, cfg.alignment.embed_dim) and torch.allclose(z.norm(dim=-1), torch.ones(b), atol=1e-5)
    if name == "small":
        for clf, n in [(TransformerClassifier(cfg.style_clf_a, cfg.num_styles), cfg.num_styles),
                       (ConvAttentionClassifier(cfg.style_clf_b, cfg.num_styles), cfg.num_styles),
                       (ConvAttentionClassifier(cfg.content_clf, cfg.num_contents), cfg.num_contents)]:
            assert clf.eval()(x_c).shape == (b, n)


def test_alpha_zero_is_exactly_the_plain_reconstruction(small):
    x_c, x_s, cap, beta = _inputs(3)
    with torch.no_grad():
        sc = small.encode_style(x_s, cap)
        plain = small.reconstruct(x_c, beta)
        zero = small.stylize(x_c, sc, beta, 0.0)[0]
        zero_t = small.stylize(x_c, sc, beta, torch.zeros(3))[0]
        one = small.stylize(x_c, sc, beta, 1.0)[0]
        c = small.encode_content(x_c)
        c1 = small.stylize(x_c, sc, beta, 1.0)[1]
        c2 = small.stylize(x_c, sc, beta, 2.0)[1]
    assert torch.equal(zero, plain)
    assert torch.equal(zero_t, plain)
    assert not torch.allclose(one, plain)  # the style does something
    assert torch.allclose(c2 - c, 2 * (c1 - c), atol=1e-6)  # alpha scales the gated offset linearly


def test_null_style_token_path():
    cfg = replace(SMALL, style_encoder=replace(SMALL.style_encoder, dropout_p=1.0))
    model = MorphoStyle(cfg).train()
    x_c, x_s, cap, beta = _inputs(3)
    sc = model.encode_style(x_s, cap)
    assert bool(sc.dropped.all())
    assert torch.equal(sc.s, model.style.null.token[None].expand(3, -1))
    # in eval mode no style is dropped
    assert not bool(model.eval().encode_style(x_s, cap).dropped.any())
    # p = 0 never drops, even in training
    cfg0 = replace(SMALL, style_encoder=StyleEncoderConfig(**{**SMALL.style_encoder.__dict__, "dropout_p": 0.0}))
    assert not bool(MorphoStyle(cfg0).train().encode_style(x_s, cap).dropped.any())


def test_routing_channel_table():
    table = joint_channel_table()
    assert table.shape == (22, 12)
    masks = joint_masks()
    assert masks.sum(dim=1).tolist() == [7.0] + [12.0] * 21
    # every non-contact channel belongs to exactly one joint
    assert masks[:, :259].sum(dim=0).eq(1).all() and masks[:, 259:].sum() == 0


def test_routing_picks_the_k_least_aligned_joints():
    router = JointRouter(SMALL.routing)
    proj = joint_masks().T  # (263, 22): channel -> its joint

    def encoder(x):  # a stub M: which joint's channels move, as a unit vector in R^22
        return F.normalize(x.abs().mean(dim=1) @ proj, dim=-1)

    g = torch.Generator().manual_seed(1)
    x_s = torch.randn(2, 16, 263, generator=g)
    w = torch.rand(2, 22, generator=g)  # caption explains joint j with weight w_j
    scores = router.scores(x_s, F.normalize(w, dim=-1), encoder)
    assert torch.allclose(scores, F.normalize(w, dim=-1), atol=1e-5)
    joints = router.select(scores)
    assert joints.shape == (2, 8)
    for b in range(2):
        assert joints[b].unique().numel() == 8
        assert set(joints[b].tolist()) == set(torch.argsort(w[b])[:8].tolist())
        assert joints[b].tolist() == sorted(joints[b].tolist())


def test_batched_equals_unbatched(small):
    x_c, x_s, cap, beta = _inputs(3, seed=5)
    with torch.no_grad():
        sc = small.encode_style(x_s, cap)
        batched = small.stylize(x_c, sc, beta, 0.7)[0]
        for i in range(3):
            sci = small.encode_style(x_s[i:i + 1], cap[i:i + 1])
            assert torch.equal(sci.joints, sc.joints[i:i + 1])
            assert torch.allclose(sci.s, sc.s[i:i + 1], atol=1e-5)
            one = small.stylize(x_c[i:i + 1], sci, beta[i:i + 1], 0.7)[0]
            assert torch.allclose(one, batched[i:i + 1], atol=1e-5)


def _batch(b: int = 4, seed: int = 0) -> StyleBatch:
    x_c, x_s, cap, beta = _inputs(b, seed=seed)
    g = torch.Generator().manual_seed(seed + 100)
    return StyleBatch(
        x_c=x_c, x_s=x_s, beta=beta, caption_emb=cap,
        style_label=torch.tensor([0, 0, 1, 1]), content_label=torch.tensor([2, -1, 3, 4]),
        bone_target=torch.tensor(BONE_LENGTHS[1:], dtype=torch.float32).expand(b, -1) * 1.1,
        x_target=torch.randn(b, T, 263, generator=g), has_target=torch.tensor([True, True, False, True]),
    )


def _trainer(seed: int = 0) -> StyleTrainer:
    cfg = replace(SMALL, seed=seed)
    model = MorphoStyle(cfg)
    return StyleTrainer(model, TransformerClassifier(cfg.style_clf_a, cfg.num_styles),
                        ConvAttentionClassifier(cfg.content_clf, cfg.num_contents), total_steps=10)


def test_training_step_changes_only_the_style_branch():
    tr = _trainer()
    frozen = {**{f"m.{k}": v.clone() for k, v in tr.model.backbone.state_dict().items()},
              **{f"a.{k}": v.clone() for k, v in tr.model.alignment.state_dict().items()},
              **{f"s.{k}": v.clone() for k, v in tr.style_classifier.state_dict().items()},
              **{f"c.{k}": v.clone() for k, v in tr.content_classifier.state_dict().items()}}
    before = {k: v.clone() for k, v in tr.model.style.state_dict().items()}
    out = tr.step(_batch(), epoch=1.0, generator=torch.Generator().manual_seed(0))
    assert all(torch.isfinite(torch.tensor(v)) for v in out.values())
    assert out["w_style"] > 0 and out["lr"] > 0
    after = {**{f"m.{k}": v for k, v in tr.model.backbone.state_dict().items()},
             **{f"a.{k}": v for k, v in tr.model.alignment.state_dict().items()},
             **{f"s.{k}": v for k, v in tr.style_classifier.state_dict().items()},
             **{f"c.{k}": v for k, v in tr.content_classifier.state_dict().items()}}
    assert all(torch.equal(frozen[k], after[k]) for k in frozen)
    now = tr.model.style.state_dict()
    changed = {k for k in before if not torch.equal(before[k], now[k])}
    for part in ("encoder.", "router.f_j.", "router.identity", "fusion.mlp.", "mpsm.down", "mpsm.up",
                 "mpsm.gate_net."):
        assert any(k.startswith(part) for k in changed), part
    assert not tr.amp  # no mixed precision on CPU
    # lr multipliers: routing and fusion at 5x
    lrs = {g["name"]: g["lr"] for g in tr.optimizer.param_groups}
    assert abs(lrs["boosted"] - 5 * lrs["base"]) < 1e-15


def test_seeded_determinism():
    a, b = _trainer(), _trainer()
    for k, v in a.model.state_dict().items():
        assert torch.equal(v, b.model.state_dict()[k]), k
    ra = a.step(_batch(), generator=torch.Generator().manual_seed(7))
    rb = b.step(_batch(), generator=torch.Generator().manual_seed(7))
    assert ra == rb
    c = _trainer(seed=1)
    assert not torch.equal(c.model.style.encoder.mlp[0].weight, a.model.style.encoder.mlp[0].weight)


def test_backbone_padding_modes_and_window_check():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, 64, 263, generator=g)
    beta = torch.rand(1, 6, generator=g)
    x2 = x.clone()
    x2[:, 40:] += 1.0  # change the future, from frame 40 on
    cfg = BackboneConfig(width=32, padding="causal")
    with seeded(0):
        causal = Backbone(cfg).eval()
    with seeded(0):
        same = Backbone(replace(cfg, padding="same")).eval()
    with torch.no_grad():
        # encoder latents (B, 16, 4): code t covers frames 4t..4t+3
        zc, zc2 = causal.encode_latent(x), causal.encode_latent(x2)
        zs, zs2 = same.encode_latent(x), same.encode_latent(x2)
        assert torch.equal(zc[:, :10], zc2[:, :10])  # causal: the past does not see the future
        assert not torch.allclose(zs[:, :9], zs2[:, :9])  # symmetric: it does
        # decoder: codes changed from position 10 on leave causal output frames < 40 untouched
        c = causal.encode(x)
        c2 = c.clone()
        c2[:, 10:] += 1.0
        assert torch.equal(causal.decode(c, beta)[:, :40], causal.decode(c2, beta)[:, :40])
        assert not torch.allclose(same.decode(c, beta)[:, :36], same.decode(c2, beta)[:, :36])
        # the shape vector conditions the decoder
        assert not torch.allclose(same(x, beta)[0], same(x, torch.rand(1, 6, generator=g))[0])
    with pytest.raises(DataError, match="multiple of 4"):
        same(torch.zeros(1, 30, 263), beta)


def test_cached_routing_gives_the_same_style_code(small):
    x_c, x_s, cap, beta = _inputs(2, seed=9)
    with torch.no_grad():
        direct = small.encode_style(x_s, cap)
        routed = small.route(x_s, cap)
        cached = small.encode_style(x_s, cap, routed=routed)
        no_caption = small.encode_style(x_s, None)
    assert torch.equal(direct.joints, cached.joints) and torch.equal(direct.s, cached.s)
    assert no_caption.joints.shape == direct.joints.shape  # falls back to M(x_s) as the target
