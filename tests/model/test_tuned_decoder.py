"""The style stage's own decoder (model/nets/tuned.py, mpsm.decoder_tune): it starts as the backbone's
decoder, decodes every output (alpha 0 included, so alpha 0 is still the model's plain reconstruction),
trains with the branch at its own learning-rate multiplier while the backbone stays frozen, L_plain is
in the loss, and a checkpoint carries the tuned weights."""

from __future__ import annotations

from dataclasses import replace

import torch

from morphostyle.model.checkpoint import load_module, save_checkpoint
from morphostyle.model.config import SMALL
from morphostyle.model.nets.classifiers import ConvAttentionClassifier, TransformerClassifier
from morphostyle.model.nets.generator import MorphoStyle
from morphostyle.model.train.style_step import StyleBatch, StyleTrainer
from morphostyle.motion.skeleton import BONE_LENGTHS

CFG = replace(SMALL, mpsm=replace(SMALL.mpsm, decoder_tune=True, decoder_film=True))
T = 32


def _inputs(b: int = 3):
    g = torch.Generator().manual_seed(1)
    return (torch.randn(b, T, 263, generator=g), torch.randn(b, CFG.style_dim, generator=g),
            torch.rand(b, 6, generator=g))


def _batch(b: int = 4) -> StyleBatch:
    g = torch.Generator().manual_seed(5)
    x = lambda: torch.randn(b, T, 263, generator=g)  # noqa: E731
    return StyleBatch(
        x_c=x(), x_s=x(), beta=torch.rand(b, 6, generator=g), caption_emb=torch.randn(b, 384, generator=g),
        style_label=torch.tensor([0, 0, 1, 1]), content_label=torch.tensor([2, -1, 3, 4]),
        bone_target=torch.tensor(BONE_LENGTHS[1:], dtype=torch.float32).expand(b, -1) * 1.1,
        x_target=x(), has_target=torch.tensor([True, True, False, True]), x_plain=x())


def test_starts_as_the_backbone_decoder_and_decodes_alpha_zero() -> None:
    torch.manual_seed(0)
    m = MorphoStyle(CFG).eval()
    x, s, beta = _inputs()
    with torch.no_grad():
        c = m.encode_content(x)
        assert torch.equal(m.style.tuned(c, beta), m.backbone.decode(c, beta))  # a copy at the start
        m.style.tuned.decoder.net[-1].bias.add_(0.5)  # now it differs from the frozen decoder
        plain = m.reconstruct(x, beta)
        assert torch.equal(plain, m.style.tuned(c, beta))  # the tuned decoder draws the plain output
        assert not torch.allclose(plain, m.backbone.decode(c, beta))
        assert torch.equal(m.stylize(x, s, beta, 0.0)[0], plain)  # alpha 0 = this model's reconstruction


def test_trains_the_tuned_decoder_not_the_backbone(tmp_path) -> None:
    torch.manual_seed(0)
    trainer = StyleTrainer(MorphoStyle(CFG), TransformerClassifier(CFG.style_clf_a, CFG.num_styles),
                           ConvAttentionClassifier(CFG.content_clf, CFG.num_contents), total_steps=10)
    groups = {g["name"]: g for g in trainer.optimizer.param_groups}
    assert groups["decoder"]["lr_mult"] == CFG.style_optim.lr_mult_decoder
    assert len(groups["decoder"]["params"]) == len(list(trainer.model.style.tuned.parameters()))
    frozen = {k: v.clone() for k, v in trainer.model.backbone.state_dict().items()}
    before = {k: v.clone() for k, v in trainer.model.style.tuned.state_dict().items()}
    out = trainer.step(_batch(), epoch=1.0, generator=torch.Generator().manual_seed(0))
    assert "plain" in out and out["plain"] > 0
    assert all(torch.equal(frozen[k], v) for k, v in trainer.model.backbone.state_dict().items())
    now = trainer.model.style.tuned.state_dict()
    assert any(not torch.equal(before[k], now[k]) for k in before)

    path = save_checkpoint(tmp_path / "style.safetensors", trainer.model.style, CFG, "style")
    loaded, ck = load_module(path, "style")
    assert ck.config.mpsm.decoder_tune and loaded.tuned is not None
    assert all(torch.equal(loaded.tuned.state_dict()[k], v) for k, v in now.items())


def test_without_decoder_tune_there_is_no_plain_term() -> None:
    torch.manual_seed(0)
    cfg = SMALL
    trainer = StyleTrainer(MorphoStyle(cfg), TransformerClassifier(cfg.style_clf_a, cfg.num_styles),
                           ConvAttentionClassifier(cfg.content_clf, cfg.num_contents), total_steps=10)
    assert trainer.model.style.tuned is None
    assert "decoder" not in {g["name"] for g in trainer.optimizer.param_groups}
    assert "plain" not in trainer.step(_batch(), epoch=1.0, generator=torch.Generator().manual_seed(0))
