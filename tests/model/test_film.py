"""Decoder FiLM (model/film.py, mpsm.decoder_film): identity at initialisation and at alpha = 0, the decoder's
weights stay frozen while the FiLM head trains, batched equals unbatched, and a checkpoint remembers it."""

from __future__ import annotations

from dataclasses import replace

import torch

from morphostyle.model.checkpoint import load_module, save_checkpoint
from morphostyle.model.config import SMALL
from morphostyle.model.nets.generator import MorphoStyle

CFG = replace(SMALL, mpsm=replace(SMALL.mpsm, decoder_film=True))
T = 32


def _model() -> MorphoStyle:
    torch.manual_seed(0)
    return MorphoStyle(CFG).eval()


def _inputs(b: int = 3):
    g = torch.Generator().manual_seed(1)
    return (torch.randn(b, T, 263, generator=g), torch.randn(b, CFG.style_dim, generator=g),
            torch.rand(b, 6, generator=g))


def test_identity_at_init_and_alpha_zero() -> None:
    m = _model()
    x, s, beta = _inputs()
    plain = m.reconstruct(x, beta)
    assert torch.equal(m.stylize(x, s, beta, 0.0)[0], plain)  # alpha 0: the hook is not even called
    with torch.no_grad():  # zero-initialised head: the modulation is the identity
        c = m.encode_content(x)
        c_prime, gate = m.style.inject(c, s, 1.0)
        assert torch.allclose(m.backbone.decode(c_prime, beta, m.style.film.hook(s, gate, 1.0)),
                              m.backbone.decode(c_prime, beta), atol=1e-6)


def test_film_changes_output_and_trains_only_the_branch() -> None:
    m = _model()
    with torch.no_grad():
        m.style.film.net[-1].weight.normal_(0, 0.05)
    x, s, beta = _inputs()
    with torch.no_grad():
        c = m.encode_content(x)
        c_prime, gate = m.style.inject(c, s, 1.0)
        assert not torch.allclose(m.backbone.decode(c_prime, beta, m.style.film.hook(s, gate, 1.0)),
                                  m.backbone.decode(c_prime, beta), atol=1e-4)
    out = m.stylize(x, s, beta, 1.0)[0]
    out.square().mean().backward()
    assert m.style.film.net[-1].weight.grad is not None and m.style.film.net[-1].weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in m.backbone.parameters())  # the decoder stays frozen
    assert m.backbone.decoder.n_blocks == CFG.backbone.down_t * CFG.backbone.depth


def test_batched_equals_unbatched_with_per_sample_alpha() -> None:
    m = _model()
    with torch.no_grad():
        m.style.film.net[-1].weight.normal_(0, 0.05)
    x, s, beta = _inputs()
    alpha = torch.tensor([0.0, 0.5, 1.0])
    with torch.no_grad():
        batched = m.stylize(x, s, beta, alpha)[0]
        for i in range(3):
            one = m.stylize(x[i:i + 1], s[i:i + 1], beta[i:i + 1], float(alpha[i]))[0]
            assert torch.allclose(batched[i:i + 1], one, atol=1e-5)


def test_checkpoint_round_trip(tmp_path) -> None:
    m = _model()
    with torch.no_grad():
        m.style.film.net[-1].bias.fill_(0.1)
    path = save_checkpoint(tmp_path / "style.safetensors", m.style, CFG, "style")
    loaded, ck = load_module(path, "style")
    assert ck.config.mpsm.decoder_film and loaded.film is not None
    assert torch.equal(loaded.film.net[-1].bias, m.style.film.net[-1].bias)
