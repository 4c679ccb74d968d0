"""The paper's ablation variants of the style branch (model/injection.py, MPSMConfig.use_gate,
RoutingConfig.enabled, routing.k = 22): each builds, keeps alpha = 0 exact, trains only its style
branch through the one trainer, and round-trips through a checkpoint that remembers the variant."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from morphostyle.errors import ConfigError
from morphostyle.model.checkpoint import load_module, save_checkpoint
from morphostyle.model.config import SMALL, ModelConfig
from morphostyle.model.nets.classifiers import ConvAttentionClassifier, TransformerClassifier
from morphostyle.model.nets.generator import MorphoStyle
from morphostyle.model.nets.injection import AdaINInjection, ConcatInjection
from morphostyle.model.nets.mpsm import MPSM
from morphostyle.model.train.style_step import StyleBatch, StyleTrainer
from morphostyle.motion.skeleton import BONE_LENGTHS

T = 32


def variant(name: str) -> ModelConfig:
    if name == "concat":
        return replace(SMALL, mpsm=replace(SMALL.mpsm, injection="concat"))
    if name == "adain":
        return replace(SMALL, mpsm=replace(SMALL.mpsm, injection="adain"))
    if name == "no-gate":
        return replace(SMALL, mpsm=replace(SMALL.mpsm, use_gate=False))
    if name == "no-routing":
        return replace(SMALL, routing=replace(SMALL.routing, enabled=False))
    if name == "k22":
        return replace(SMALL, routing=replace(SMALL.routing, k=22))
    raise KeyError(name)


VARIANTS = ["concat", "adain", "no-gate", "no-routing", "k22"]


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _inputs(b: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(b, T, 263, generator=g), torch.randn(b, T, 263, generator=g),
            F.normalize(torch.randn(b, 384, generator=g), dim=-1), torch.rand(b, 6, generator=g))


def _batch(b: int = 4) -> StyleBatch:
    x_c, x_s, cap, beta = _inputs(b)
    g = torch.Generator().manual_seed(100)
    return StyleBatch(
        x_c=x_c, x_s=x_s, beta=beta, caption_emb=cap, style_label=torch.tensor([0, 0, 1, 1]),
        content_label=torch.tensor([2, -1, 3, 4]),
        bone_target=torch.tensor(BONE_LENGTHS[1:], dtype=torch.float32).expand(b, -1) * 1.1,
        x_target=torch.randn(b, T, 263, generator=g), has_target=torch.tensor([True, True, False, True]))


def test_injection_modules_are_the_identity_at_alpha_zero_and_at_initialisation():
    g = torch.Generator().manual_seed(3)
    c, s = torch.randn(2, 8, 128, generator=g), torch.randn(2, 128, generator=g)
    for cls in (ConcatInjection, AdaINInjection):
        inj = cls(SMALL.mpsm, 128, 128)
        out0, gate = inj(c, s, 0.0)
        assert out0 is c and gate.shape == (2, 8, 1) and bool((gate == 1).all())
        out1, _ = inj(c, s, 1.0)  # zero-initialised heads: the identity until trained
        assert torch.allclose(out1, c, atol=1e-5)
        with torch.no_grad():
            for p in inj.parameters():
                p.normal_(0, 0.1, generator=g)
        o1, _ = inj(c, s, 1.0)
        o2, _ = inj(c, s, 2.0)
        assert not torch.allclose(o1, c, atol=1e-3)
        assert torch.allclose(o2 - c, 2 * (o1 - c), atol=1e-5)  # alpha scales the change linearly
        ob, _ = inj(c, s, torch.tensor([1.0, 2.0]))
        assert torch.allclose(ob[0], o1[0], atol=1e-6) and torch.allclose(ob[1], o2[1], atol=1e-6)


def test_adain_sets_the_codes_statistics_from_the_style():
    inj = AdaINInjection(SMALL.mpsm, 16, 4)
    with torch.no_grad():
        inj.gamma.bias.fill_(float(torch.log(torch.tensor(2.0))))  # double the std
        inj.beta.bias.fill_(3.0)  # shift the mean by 3
    g = torch.Generator().manual_seed(0)
    c = torch.randn(1, 40, 16, generator=g) * 0.5 + 1.0
    out, _ = inj(c, torch.zeros(1, 4), 1.0)
    assert torch.allclose(out.mean(1), c.mean(1) + 3.0, atol=1e-4)
    assert torch.allclose(out.std(1, unbiased=False), 2 * c.std(1, unbiased=False), atol=1e-3)


def test_mpsm_without_gate_has_no_gate_network():
    m = MPSM(replace(SMALL.mpsm, use_gate=False), 128, 128)
    assert len(m.gate_net) == 0
    c, s = torch.randn(2, 8, 128), torch.randn(2, 128)
    out, gate = m(c, s, 1.0)
    assert bool((gate == 1).all())
    assert torch.allclose(out, c + m.offset(s)[:, None, :], atol=1e-6)


def test_unknown_injection_is_a_config_error():
    with pytest.raises(ConfigError, match="mpsm.injection"):
        replace(SMALL, mpsm=replace(SMALL.mpsm, injection="film"))


@pytest.mark.parametrize("name", VARIANTS)
def test_variant_runs_trains_only_its_branch_and_round_trips(name, tmp_path):
    cfg = variant(name)
    model = MorphoStyle(cfg).eval()
    x_c, x_s, cap, beta = _inputs(2)
    with torch.no_grad():
        sc = model.encode_style(x_s, cap)
        plain = model.reconstruct(x_c, beta)
        zero = model.stylize(x_c, sc, beta, 0.0)[0]
        x_hat, c_prime, gate = model.stylize(x_c, sc, beta, 1.0)
    assert torch.equal(zero, plain)
    assert x_hat.shape == (2, T, 263) and c_prime.shape == (2, T // 4, cfg.backbone.width)
    assert gate.shape == (2, T // 4, 1) and sc.s.shape == (2, cfg.style_dim)
    if name == "no-routing":
        assert model.style.router is None and model.style.fusion is None
        assert sc.joints.shape == (2, 0) and torch.equal(sc.s, sc.s_g)
    else:
        assert sc.joints.shape == (2, cfg.routing.k)
    if name == "k22":
        assert sc.joints[0].tolist() == list(range(22))

    trainer = StyleTrainer(MorphoStyle(cfg), TransformerClassifier(cfg.style_clf_a, cfg.num_styles),
                           ConvAttentionClassifier(cfg.content_clf, cfg.num_contents), total_steps=10)
    frozen = {k: v.clone() for k, v in trainer.model.backbone.state_dict().items()}
    before = {k: v.clone() for k, v in trainer.model.style.state_dict().items()}
    out = trainer.step(_batch(), epoch=1.0, generator=torch.Generator().manual_seed(0))
    assert all(torch.isfinite(torch.tensor(v)) for v in out.values())
    assert all(torch.equal(frozen[k], v) for k, v in trainer.model.backbone.state_dict().items())
    now = trainer.model.style.state_dict()
    changed = {k for k in before if not torch.equal(before[k], now[k])}
    assert any(k.startswith("mpsm.") for k in changed)
    assert any(k.startswith("encoder.") for k in changed)

    path = save_checkpoint(tmp_path / "style.safetensors", trainer.model.style, cfg, "style")
    loaded, ck = load_module(path, "style", None)
    assert ck.config == cfg
    assert set(loaded.state_dict()) == set(now)
    assert all(torch.equal(loaded.state_dict()[k], now[k]) for k in now)
    with pytest.raises(ConfigError):  # the shipped configuration refuses an ablation's weights
        load_module(path, "style", SMALL)
